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
    e = d["e2e"]
    assert e["n"] == 20 and e["sent"] == e["answered"] == 200 and e["lost"] == 0
    assert 0 < e["p50_ms"] <= e["p99_ms"]
    assert d["machine"]["cpus"] >= 1 and d["memory"]["rss_mb"] > d["memory"]["rss_mb_idle"] > 0
