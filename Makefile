# driving_intention — the two commands are `make demo` and `make test`; both set up first.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
DATA ?= ../shared/data
OUT ?= out

.PHONY: setup demo test clean default-model portable-model

# The bundled models (config/models/default.npz, portable.npz): trained on all shared data.
PORTABLE_CONFIG ?= config/train/portable.yaml

setup:
	@./scripts/setup.sh

demo: setup
	@./scripts/demo.sh

test: setup
	@./scripts/test.sh

clean:
	rm -rf build install log $(OUT) .pytest_cache

# the default: both NGSIM sets + a simulated corpus of 12 varied roads (built once into .cache/, ~2 min)
default-model: setup
	.venv/bin/driving-intention train-default --data-root $(DATA) --out config/models/default.npz

portable-model: setup
	.venv/bin/driving-intention train --data $(DATA)/ngsim_us101_vehicles --data $(DATA)/ngsim_us101_commonroad \
		--config $(PORTABLE_CONFIG) --out config/models/portable.npz
