"""driving-intention sweep: results cached per run, a re-run computes only what changed (real
training on the shared CommonRoad scenes)."""
from __future__ import annotations

import argparse
import json

from driving_intention import sweep


def _tiny(k):
    return {"tiny": {"title": "tiny", "data": [sweep.COMMONROAD], "runs": [
        {"label": "heuristic", "type": "heuristic"},
        sweep._hmm(f"discrete K = {k}", kind="discrete", feature_set="target", states=2, codebook=k, n_iter=3,
                   keep_max=200)]}}


def _run(tmp_path, capsys, **kw):
    a = argparse.Namespace(out=tmp_path / "out", data=tmp_path / "data", only=None, folds=2,
                           cache=tmp_path / "cache", fresh=False, **kw)
    assert sweep.cmd_sweep(a) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "macro-F1" in ln]
    return lines, json.loads((tmp_path / "out" / "tiny.json").read_text())


def test_sweep_caches_each_run(commonroad_dir, tmp_path, capsys, monkeypatch):
    part = tmp_path / "data" / sweep.COMMONROAD
    part.mkdir(parents=True)
    for p in sorted(commonroad_dir.glob("*.xml")):
        (part / p.name).symlink_to(p)
    monkeypatch.setattr(sweep, "experiments", lambda: _tiny(8))
    first, res1 = _run(tmp_path, capsys)
    assert len(first) == 2 and not any("(cached)" in ln for ln in first)
    # every run also reports the windows just after a lane change (EVALUATION.md), apart from the metrics
    assert all("after a change: opposite" in ln for ln in first)
    for rep in res1["results"][sweep.COMMONROAD]:
        ac = rep["after_change"]
        assert ac["pooled"]["pooled"]["n"] == sum(ac["n"]) > 0 and len(ac["opposite"]["mean"]) == 4
    summ = json.loads((tmp_path / "out" / "summary.json").read_text())["tiny"]["runs"][sweep.COMMONROAD]
    assert all(0 <= r["after_change_opposite"] <= 1 and r["after_change_n"] > 0 for r in summ.values())
    second, res2 = _run(tmp_path, capsys)
    assert all("(cached)" in ln for ln in second)
    assert res2 == res1
    assert (tmp_path / "out" / "tiny.png").stat().st_size > 10_000
    # another codebook size: only that run is computed again
    monkeypatch.setattr(sweep, "experiments", lambda: _tiny(4))
    third, res3 = _run(tmp_path, capsys)
    assert "(cached)" in third[0] and "(cached)" not in third[1]
    assert res3["results"][sweep.COMMONROAD][0] == res1["results"][sweep.COMMONROAD][0]
    assert len(list((tmp_path / "cache").glob("*.json"))) == 3


def test_sweep_run_trains_on_after_change_windows_when_the_setting_says_so(commonroad_dir, monkeypatch):
    """``after_change_keep: true`` in a run's config: each fold trains on its own groups' after-change
    windows as keep (never a held-out fold's); without it, on the headline samples only."""
    from driving_intention.models import train as train_mod

    seen = []
    real = train_mod.train
    monkeypatch.setattr(train_mod, "train", lambda tr, s: seen.append(tr) or real(tr, s))
    cfg = dict(kind="discrete", feature_set="target", states=2, codebook=4, n_iter=2, keep_max=200)
    for ack in (False, True):
        seen.clear()
        rep = sweep.run_one(sweep._hmm("r", **cfg, after_change_keep=ack), commonroad_dir, 2)
        assert len(seen) == 2 and rep["after_change"]["pooled"]["pooled"]["n"] > 0
        added = [tr.meta.get("after_change_keep", 0) for tr in seen]
        assert (min(added) > 0) if ack else (added == [0, 0]), added
        samples, ac = sweep._samples(commonroad_dir, "target")
        for tr in seen:       # never a window of a group outside the training fold
            assert set(tr.group.tolist()) < set(samples.group.tolist())
