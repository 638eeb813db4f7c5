"""Replaying bags through the installed predictor over real DDS (loopback, this run's domain id):
the replay's score equals the offline evaluation of the same data and model."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from driving_intention.datasets import load_folder
from driving_intention.evaluation import predict, report
from driving_intention.features import RegionParams
from driving_intention.lanes import LaneMap
from driving_intention.models import load_model
from driving_intention.paths import default_model_path
from driving_intention.ros.bag import write_bag
from driving_intention.samples import build_samples
from test_bag import NGSIM_MAP, assert_same_samples, copy_commonroad, run_cli, write_odometry_bag

pytestmark = pytest.mark.ros
REPORT_KEYS = ("horizons_s", "accuracy", "macro_f1", "balanced_accuracy", "recall", "n", "confusion", "brier", "ece",
               "reliability", "model", "feature_set", "n_samples")


def offline(model, scenes):
    s = model.meta.get("settings", {})
    samples = build_samples(scenes, model.feature_set, RegionParams(**(s.get("region") or {})), s.get("smooth_s", 0.5))
    return samples, predict(model, samples)


def assert_same_report(a: dict, b: dict, tol=1e-6):
    for k in ("accuracy", "macro_f1", "balanced_accuracy"):
        assert a[k] == pytest.approx(b[k], abs=1e-12, nan_ok=True), k
    for k in ("brier", "ece"):
        assert a[k] == pytest.approx(b[k], abs=tol, nan_ok=True), k
    assert a["confusion"] == b["confusion"] and a["n"] == b["n"] and a["recall"] == b["recall"]


def test_replay_of_commonroad_scenes_equals_offline_evaluate(commonroad_dir, tmp_path):
    from driving_intention.ros.replay import replay_bag

    src = copy_commonroad(commonroad_dir, tmp_path / "src", n=4)
    scenes = load_folder(src).scenes
    bag = tmp_path / "bag"
    summary = write_bag(scenes, bag, source={"path": str(src), "kind": "commonroad"})
    model_path = default_model_path()
    model = load_model(model_path)
    samples, prob = offline(model, scenes)
    assert len(samples) > 100 and {0, 1} <= set(samples.y)

    res = replay_bag(bag, model_path, domain_id=int(os.environ["ROS_DOMAIN_ID"]))
    f = res.facts
    assert res.ok, ({k: f[k] for k in ("missing_answers", "missing_vehicle_answers", "missing_examples")},
                    f["node"]["warnings"])
    assert f["messages_published"] == {"frames": summary["frames"], "lane_maps": len(scenes),
                                       "total": summary["frames"] + len(scenes)}
    assert f["answers_received"] == summary["frames"] and f["missing_answers"] == 0
    assert f["answered_vehicles"] == f["vehicles_published"] == summary["vehicle_observations"]
    changes = sum(1 for a, b in zip(scenes[:-1], scenes[1:]) if a.lane_map.digest() != b.lane_map.digest())
    assert f["lane_map_changes_applied"] == changes > 0
    assert f["replay_speed_x"] > 1 and f["node"]["exit_code"] == 0
    # same samples, same probabilities (the node publishes float32), same scores
    assert_same_samples(samples, res.samples)
    assert res.answered.all()
    np.testing.assert_allclose(res.prob, prob, rtol=0, atol=1e-6)
    assert_same_report(res.report, report(samples, prob))
    assert res.report["n_samples"] == len(samples) and res.report["replay"]["samples_scored"] == len(samples)
    # the windows just after a lane change: rebuilt from the bag's scenes, scored by the same answer rule,
    # reported apart exactly as evaluate reports them
    from driving_intention.evaluation import after_change_report
    from driving_intention.samples import build_after_change
    s = model.meta.get("settings", {})
    ac = build_after_change(scenes, model.feature_set, RegionParams(**(s.get("region") or {})), s.get("smooth_s", 0.5))
    assert len(ac) > 0 and len(res.after_change) == len(ac)
    assert np.array_equal(res.after_change.t_end, ac.t_end) and np.array_equal(res.after_change.after_k, ac.after_k)
    np.testing.assert_allclose(res.after_change_prob, predict(model, ac), rtol=0, atol=1e-6)
    want = after_change_report(ac, predict(model, ac), samples.y, prob)
    got = res.report["after_change"]
    assert got["n"] == want["n"] and got["opposite"] == want["opposite"] and got["same"] == want["same"]
    assert got["n_unscored"] == got["n_without_answer"] == 0 and f["after_change_scored"] == len(ac)
    from driving_intention.evaluation import second_change_report
    assert res.report["second_change"] == second_change_report(samples, prob)


def _odometry_bag(tmp_path, base_s):
    odom = tmp_path / "odom"
    write_odometry_bag(odom, base_s=base_s, late={"car5": 7.3})
    bag = tmp_path / "bag"
    run_cli("bag", "--data", odom, "--out", bag, "--lane-map", NGSIM_MAP)
    return bag


def _replay_cli_equals_evaluate(tmp_path, bag):
    out = tmp_path / "replay.json"
    r = run_cli("replay", bag, "--json", out, "--rate", "25", "--plots", tmp_path / "plots",
                "--domain-id", os.environ["ROS_DOMAIN_ID"])
    assert "x real time" in r.stdout and "macro_f1" in r.stdout
    rep = json.loads(out.read_text())
    for k in REPORT_KEYS:
        assert k in rep, k
    f = rep["replay"]
    assert f["mode"] == "rate" and f["rate"] == 25
    assert f["missing_answers"] == f["missing_vehicle_answers"] == f["missing_sample_predictions"] == 0
    assert f["answers_received"] == f["messages_published"]["frames"] == 401
    assert 10 < f["replay_speed_x"] < 30                     # paced by the stamps
    for png in ("scores_vs_horizon.png", "confusion.png", "reliability.png"):
        assert (tmp_path / "plots" / png).stat().st_size > 1000
    ev = tmp_path / "ev.json"
    run_cli("evaluate", "--data", bag, "--json", ev)
    off = json.loads(ev.read_text())
    assert rep["n_samples"] == off["n_samples"] > 0
    assert_same_report(rep, off)


def test_replay_of_a_converted_odometry_bag(tmp_path):
    """A V2V Odometry bag from another program, converted with a lane map file, replayed via the CLI."""
    bag = _odometry_bag(tmp_path, base_s=1_000_000.0)
    scenes = load_folder(bag).scenes
    assert LaneMap.load(NGSIM_MAP).digest() == scenes[0].lane_map.digest()
    _replay_cli_equals_evaluate(tmp_path, bag)


def test_replay_at_epoch_stamps_equals_offline_evaluate(tmp_path):
    bag = _odometry_bag(tmp_path, base_s=1_700_000_000.0)
    _replay_cli_equals_evaluate(tmp_path, bag)


def test_replay_refuses_an_unconverted_odometry_bag(tmp_path):
    odom = tmp_path / "odom"
    write_odometry_bag(odom)
    r = run_cli("replay", odom, "--json", tmp_path / "r.json", check=False)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "--lane-map" in r.stderr and not (tmp_path / "r.json").exists()
