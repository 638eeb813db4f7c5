#!/usr/bin/env python3
"""End to end over DDS at 200 vehicles, 10 Hz: the node's executors with and without ``cpu_affinity``, in
rotation, several rounds (the VM's speed drifts by 20-40 % within minutes: one run of each is not a
comparison). Each run is `bench --only e2e`'s (driving_intention.bench.bench_e2e, 20 s of messages): the
installed predictor in its own process, the serialized input published raw, the answer's bytes received raw.
Pinned runs: the node's prediction thread on the last core (its middleware threads on the others), this
client kept off that core.

    .venv/bin/python scripts/e2e_alternating.py [--rounds 3] [--vehicles 200] [--json docs/bench/e2e_alternating.json]

Prints each run and, per variant, the median over the rounds of p50 / p99 / the node's callback mean, and the
ratio of each variant's median p99 to the unpinned single-threaded one. Loopback only (ros_env).
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from driving_intention import bench  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--vehicles", type=int, default=200)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    core = bench.pinned_core()
    variants = [("single_threaded", "single_threaded", None), ("events", "events", None)]
    if core is not None:
        variants += [("single_threaded_pinned", "single_threaded", core), ("events_pinned", "events", core)]
    else:
        print("one core (or no thread affinity here): the pinned variants are left out", flush=True)
    runs: dict = {name: [] for name, _, _ in variants}
    t0 = time.time()
    for r in range(a.rounds):
        order = variants[r % len(variants):] + variants[:r % len(variants)]
        for name, ex, pin in order:
            e2e, _ = bench.bench_e2e(True, n=a.vehicles, executor=ex, pin=pin)
            runs[name].append(e2e)
    out = {"machine": bench.machine(), "vehicles": a.vehicles, "rounds": a.rounds, "pinned_core": core,
           "started": time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(t0)), "runs": runs, "median": {}}
    print(f"\n{a.vehicles} vehicles at 10 Hz, {a.rounds} rounds in rotation, medians:")
    base = None
    for name, rs in runs.items():
        med = {k: round(statistics.median(r[k] for r in rs if r.get(k) is not None), 3)
               for k in ("p50_ms", "p99_ms", "node_callback_ms_mean", "node_callback_ms_p99")}
        base = base or med["p99_ms"]
        med["p99_vs_single_threaded"] = round(med["p99_ms"] / base, 3)
        out["median"][name] = med
        each = ", ".join("%.2f" % r["p99_ms"] for r in rs)
        print(f"  {name:<24} p50 {med['p50_ms']:6.2f} ms  p99 {med['p99_ms']:6.2f} ms  (runs: {each})  "
              f"callback mean {med['node_callback_ms_mean']:.2f} ms  p99 ratio {med['p99_vs_single_threaded']:.2f}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(out, indent=1))
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
