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
