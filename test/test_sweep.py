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
