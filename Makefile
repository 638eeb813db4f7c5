# driving_intention — the two commands are `make demo` and `make test`; both set up first.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
DATA ?= ../shared/data
OUT ?= out

.PHONY: setup demo test clean default-model portable-model v2x-model tracker-model

# The bundled models (config/models/default.npz, tracker.npz, v2x.npz, portable.npz): trained on all shared data.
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

# the V2X model: the default's recipe on windows re-observed with a GNSS-grade drifting position error
v2x-model: setup
	.venv/bin/driving-intention train-default --data-root $(DATA) --config config/train/v2x.yaml --out config/models/v2x.npz

# the tracker model: the default's recipe on the clean windows and on copies with a white position error
tracker-model: setup
	.venv/bin/driving-intention train-default --data-root $(DATA) --config config/train/tracker.yaml --out config/models/tracker.npz

portable-model: setup
	.venv/bin/driving-intention train --data $(DATA)/ngsim_us101_vehicles --data $(DATA)/ngsim_us101_commonroad \
		--config $(PORTABLE_CONFIG) --out config/models/portable.npz
