"""The benchmark command runs and writes the figures the README's performance table reads (a smoke
test: no timing is asserted; the figures themselves are for `driving-intention bench`)."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros


def test_bench_quick_node_cycle_and_e2e(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "driving_intention", "bench", "--quick", "--only", "node_cycle",
                        "--only", "e2e", "--e2e-vehicles", "20", "--json", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    d = json.loads(out.read_text())
    assert [row["n"] for row in d["node_cycle"]] == [10, 50, 200]
    for row in d["node_cycle"]:
        assert 0 < row["p50_ms"] <= row["p99_ms"] <= row["max_ms"] and row["predictions"] > 0
        assert 0 < row["portable_p50_ms"] <= row["portable_p99_ms"]
        assert 0 < row["previous_p50_ms"] <= row["previous_p99_ms"] and row["p99_vs_previous"] > 0
        assert 0 < row["numpy_recursion_p50_ms"] <= row["numpy_recursion_p99_ms"]
        assert 0 < row["numpy_paths_p50_ms"] <= row["numpy_paths_p99_ms"]
    e = d["e2e"]
    assert e["n"] == 20 and e["sent"] == e["answered"] == 200 and e["lost"] == 0
    assert 0 < e["p50_ms"] <= e["p99_ms"]
    # the node's own callback time, read from its diagnostics during the run
    assert 0 < e["node_callback_ms_mean"] and 0 < e["node_callback_ms_p99"]
    assert d["machine"]["cpus"] >= 1 and d["memory"]["rss_mb"] > d["memory"]["rss_mb_idle"] > 0
    import os
    if len(os.sched_getaffinity(0)) >= 2:          # the pinned run (cpu_affinity) next to the unpinned ones
        p = d["e2e_pinned"]
        assert p["cpu_affinity"] == str(max(os.sched_getaffinity(0))) and p["sent"] == p["answered"] == 200
        assert 0 < p["p50_ms"] <= p["p99_ms"]


def test_cycle_profile_times_every_stage_of_the_real_cycle():
    # every timed stage is a function the cycle really calls (a renamed one would show 0 calls), and
    # the stages' times nest: a child never takes longer than its parent
    from driving_intention.cycle_profile import STAGES, profile_cycle
    out = profile_cycle(n=20, cycles=10, warm=60, top=5)
    rows = {r["stage"]: r for r in out["stages"]}
    assert list(rows) == [s[0] for s in STAGES]
    for label, _, _, parent in STAGES:
        assert rows[label]["calls_per_cycle"] >= 1, label
        if parent is not None:
            assert rows[label]["p50_ms"] <= rows[parent]["p50_ms"] + 1e-3, label
    assert 0 < out["cycle_p50_ms"] <= out["cycle_p99_ms"] and len(out["cprofile_top"]) == 5
    assert isinstance(out["gc_during_timed_cycles"], dict)


def test_cycle_profile_counts_the_garbage_collections_it_sees():
    import gc

    from driving_intention.cycle_profile import _Collections
    c = _Collections()
    try:
        gc.collect(0)
        gc.collect(2)
    finally:
        c.close()
    gc.collect(1)                                           # after close: not counted
    s = c.summary()
    assert s["0"]["count"] == 1 and s["2"]["count"] == 1 and "1" not in s
    assert s["2"]["max_ms"] >= 0 and c._cb not in gc.callbacks


def test_paced_cycle_measures_both_paces():
    from driving_intention.bench import bench_paced
    out = bench_paced(True, n=20)
    assert out["cycles"] == {"paced": 80, "back_to_back": 60}      # 4 blocks each; 5 per back-to-back block cold
    for m in ("paced", "back_to_back"):
        assert 0 < out[f"{m}_p50_ms"] <= out[f"{m}_p99_ms"]
    assert out["paced_vs_back_to_back_p50"] > 0


def test_partition_update_times_reports_the_whole_and_both_halves():
    from rclpy.serialization import serialize_message

    from driving_intention.bench import partition_update_times
    from driving_intention.cycle_profile import synthetic_messages
    msgs = [serialize_message(m) for m in synthetic_messages(40, 16)]
    res = partition_update_times(msgs, 40)
    assert all(res[f"update_p50_ms_{k}"] > 0 for k in ("0_of_1", "0_of_2", "1_of_2"))
    assert res["half_over_whole"] > 0


def test_autoware_cycle_answers_every_object_side_by_side_with_tracked_vehicles():
    # the Autoware mode's cycle (TrackedObjects -> PredictedObjects + intentions) next to today's on the same
    # traffic, in a quick run: its figures, every object of every PredictedObjects answered, the same answers
    from driving_intention.ros import autoware_msgs
    if not autoware_msgs.available():
        pytest.skip("Autoware messages not importable (autoware_perception_msgs): run `make setup`")
    from driving_intention.bench import bench_autoware_cycle
    out = bench_autoware_cycle(True, ns=(10,), warm=60, meas=12, check_every=1)
    assert out["target_ratio"] == 1.3 and "ratio_p50_at_200" not in out       # no 200-vehicle row in this run
    (row,) = out["rows"]
    assert row["n"] == 10 and row["cycles"] == 12
    for k in ("autoware", "tracked_vehicles"):
        assert 0 < row[f"{k}_p50_ms"] <= row[f"{k}_p99_ms"]
    assert row["ratio_p50"] > 0 and row["ratio_p99"] > 0 and row["ratio_p50_same_update"] > 0
    assert set(row["autoware_stages_p50_ms"]) == {"read_take", "update", "predicted_objects", "answer"}
    assert set(row["tracked_vehicles_stages_p50_ms"]) == {"decode", "update", "answer"}
    # every PredictedObjects holds every object (all 12 deserialized and checked uuid by uuid)
    assert row["objects_in"] == row["objects_answered"] == 120 and row["every_object_answered"]
    assert row["messages_checked_by_rclpy"] == 12
    assert row["vehicle_predictions"] > 0 and row["checked_objects_with_lane_paths"] > 0
    assert row["answers_same_as_tracked_vehicles"] == 1.0


def test_predicted_objects_check_refuses_a_missing_object():
    from driving_intention.ros import autoware_msgs
    if not autoware_msgs.available():
        pytest.skip("Autoware messages not importable (autoware_perception_msgs): run `make setup`")
    from rclpy.serialization import serialize_message

    from driving_intention.bench import check_predicted_objects, predicted_objects_count
    from driving_intention.cycle_profile import synthetic_objects
    aw = autoware_msgs.require()
    (msg,) = synthetic_objects(3, 1, aw=aw)
    po = aw.PredictedObjects(header=msg.header)
    for o in msg.objects[:2]:                                  # one object left out
        p = aw.PredictedObject()
        p.object_id = o.object_id
        p.kinematics.predicted_paths = [aw.PredictedPath(path=[o.kinematics.pose_with_covariance.pose])]
        po.objects.append(p)
    raw = serialize_message(po)
    assert predicted_objects_count(raw) == 2
    with pytest.raises(AssertionError):
        check_predicted_objects(raw, msg, aw.PredictedObjects)
    po.objects.append(po.objects[0].__class__(object_id=msg.objects[2].object_id,
                                              kinematics=po.objects[0].kinematics))
    assert check_predicted_objects(serialize_message(po), msg, aw.PredictedObjects) == (3, 0)
