"""driving-intention train-default (default_model.py): the bundled default's recipe, end to end on a small
scale -- a real NGSIM set found under --data-root, a simulated corpus built (and then found cached), the
default's settings: the v-reading part on the real windows only, the fallback on all of them."""
from __future__ import annotations

import json

import numpy as np

from driving_intention import default_model
from driving_intention.cli import main
from driving_intention.models import load_model


def test_train_default_builds_the_corpus_and_trains_the_gated_default(commonroad_dir, tmp_path, monkeypatch, capsys):
    root = tmp_path / "data"
    root.mkdir()
    (root / "ngsim_us101_commonroad").symlink_to(commonroad_dir)        # the CSV set absent: skipped
    monkeypatch.setattr(default_model, "CORPUS", {"roads": 2, "minutes": 0.5, "seed": 7})
    monkeypatch.setattr(default_model, "MAX_SIM_WINDOWS", 1500)
    out, corpus = tmp_path / "default.npz", tmp_path / "corpus"
    args = ["train-default", "--data-root", str(root), "--corpus", str(corpus), "--out", str(out), "--jobs", "1"]
    assert main(args) == 0
    said = capsys.readouterr().out
    m = load_model(out)
    data = m.meta["training"]["data"]
    assert [d["kind"] for d in data] == ["commonroad", "sumo_corpus"]
    real = data[0]["samples"]
    sim = data[1]["samples"]
    assert 0 < sim <= 1500 and real > 300
    # the decision reads v only within the real windows' speeds, learnt on them alone; the fallback on all
    assert m.decision["context_names"] == ["v"] and m.decision["context_range"] == [0.0, 0.995]
    fit = m.meta["decision_fit"]
    assert real <= fit["context_windows"] < fit["fallback"]["windows"]       # (+ their after-change windows)
    assert m.decision_arrays["fb_W"].shape[0] == 3
    assert f"its speed-reading part on {fit['context_windows']} real windows" in said
    # the HMMs saw no simulated window (sim_hmm_share 0)
    assert sum(m.meta["training"]["windows_simulated"]["hmm"].values()) == 0
    assert np.isfinite(m.decision_arrays["ctx_hi"]).all()
    # a second run finds the corpus's roads cached and trains the same model
    assert not any(e["cached"] for e in json.loads((corpus / "corpus.json").read_text())["roads"])
    model2, _ = default_model.train_default(root, corpus_dir=corpus, jobs=1, progress=False)
    assert all(e["cached"] for e in json.loads((corpus / "corpus.json").read_text())["roads"])
    assert model2.model_id() == m.model_id()
