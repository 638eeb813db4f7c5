#!/usr/bin/env python3
"""Markdown tables of a benchmark run (driving-intention bench --json FILE) for README.md.

    .venv/bin/python scripts/bench_table.py [docs/bench/bench.json]

Prints the performance table (figure, target, measured) and the scoring table; the README's
performance section is this script's output.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path


def main() -> int:
    path = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/bench/bench.json")
    d = json.loads(path.read_text())
    m = d["machine"]
    print(f"Machine: {m['cpu']}, {m['cpus']} cores, {m['mem_gib']} GiB, Python {m['python']}, numpy {m['numpy']} "
          f"({', '.join(m.get('blas') or [])}); run {d['started']}{' (--quick)' if d.get('quick') else ''}, "
          f"{d['seconds']:.0f} s.\n")
    sc = {(r["model"], r["n"]): r for r in d["scoring"]}
    nc = {r["n"]: r for r in d["node_cycle"]}
    e = d["e2e"]
    mem = d["memory"]
    rows = [("| benchmark | target | measured |", None), ("|---|---|---|", None)]

    def ok(c):
        return "met" if c else "**not met**"
    for model in dict.fromkeys(r["model"] for r in d["scoring"]):
        r = sc.get((model, 200))
        if r:
            rows.append((f"| scoring, N = 200, {model}: batch vs hmmlearn `score` per vehicle and HMM | >= 100x | "
                         f"{r['batch_ms']:.2f} ms vs {r['hmmlearn_ms']:.0f} ms = **{r['ratio']:.0f}x** "
                         f"({ok(r['ratio'] >= 100)}); with suffixes + decision {r['batch_with_decision_ms']:.2f} ms "
                         f"= {r['ratio_with_decision']:.0f}x |", None))
    for n in (10, 50, 200):
        r = nc[n]
        tgt = "p99 <= 5 ms" if n == 200 else "-"
        side = (f"; portable model side by side {r['portable_p50_ms']:.2f} / {r['portable_p99_ms']:.2f} ms"
                if "portable_p50_ms" in r else "")
        rows.append((f"| node cycle, N = {n} (p50 / p99 / max) | {tgt} | {r['p50_ms']:.2f} / **{r['p99_ms']:.2f}** / "
                     f"{r['max_ms']:.2f} ms{' (' + ok(r['p99_ms'] <= 5) + ')' if n == 200 else ''}{side} |", None))
    rows.append((f"| end to end over DDS, N = {e['n']} at {e['rate_hz']:g} Hz for {e['duration_s']:g} s (p50 / p99) | "
                 f"p99 <= 10 ms, no loss | {e['p50_ms']:.1f} / **{e['p99_ms']:.1f}** ms ({ok(e['p99_ms'] <= 10)}); "
                 f"{e['answered']} of {e['sent']} answered ({ok(e['answered'] == e['sent'])}) |", None))
    if d.get("training_s") is not None:
        rows.append((f"| training the default on all shared data | <= 60 s | **{d['training_s']:.0f} s** "
                     f"({ok(d['training_s'] <= 60)}) |", None))
    if d.get("offline_x_realtime") is not None:
        rows.append((f"| offline evaluation (46 CommonRoad scenes, parsing included) | >= 50x real time | "
                     f"**{d['offline_x_realtime']:.0f}x** ({ok(d['offline_x_realtime'] >= 50)}) |", None))
        rows.append((f"| live replay of a bag through the node (`--fast`, no message lost) | - | "
                     f"**{d['replay_x_realtime']:.0f}x** real time |", None))
    rows.append((f"| node memory (RSS) | - | {mem['rss_mb_idle']:.0f} MB idle, {mem['rss_mb']:.0f} MB with "
                 f"{mem['vehicles']} vehicles ({mem['per_vehicle_kb']:.0f} kB per vehicle) |", None))
    print("\n".join(r for r, _ in rows))
    print("\n| scoring: model | " + " | ".join(f"N = {n}" for n in sorted({r['n'] for r in d['scoring']})) + " |")
    ns = sorted({r["n"] for r in d["scoring"]})
    print("|---|" + "---|" * len(ns))
    for model in dict.fromkeys(r["model"] for r in d["scoring"]):
        cells = []
        for n in ns:
            r = sc.get((model, n))
            cells.append(f"{r['batch_ms']:.2f} / {r['hmmlearn_ms']:.1f} ms = {r['ratio']:.0f}x" if r else "-")
        print(f"| {model} (batch / hmmlearn) | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
