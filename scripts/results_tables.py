#!/usr/bin/env python3
"""Markdown tables of the sweep results (docs/results/*.json) for README.md.

    .venv/bin/python scripts/results_tables.py [docs/results] [--experiment NAME] [--metric macro_f1]

Prints, per experiment and data set, one row per run: the metric's fold mean (and spread) at each
prediction time. The README's result tables are this script's output.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path


def fmt(m, s, spread):
    if m is None:
        return "-"
    return f"{m:.3f}" + (f" ±{s:.2f}" if spread and s is not None else "")


def table(exp: dict, data: str, metric: str, spread: bool) -> str:
    reps = exp["results"].get(data, [])
    if not reps:
        return ""
    hs = reps[0]["horizons_s"]
    lines = ["| run | " + " | ".join(f"{h:.1f} s" for h in hs) + " |", "|---|" + "---|" * len(hs)]
    for r in reps:
        v = r[metric]
        lines.append(f"| {r['label']} | " + " | ".join(fmt(m, s, spread) for m, s in zip(v["mean"], v["std"])) + " |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("folder", nargs="?", default="docs/results")
    ap.add_argument("--experiment", action="append")
    ap.add_argument("--metric", default="macro_f1")
    ap.add_argument("--data", action="append")
    ap.add_argument("--spread", action="store_true")
    a = ap.parse_args()
    for p in sorted(Path(a.folder).glob("*.json")):
        if p.name == "summary.json" or (a.experiment and p.stem not in a.experiment):
            continue
        exp = json.loads(p.read_text())
        for data in exp["results"]:
            if a.data and data not in a.data:
                continue
            t = table(exp, data, a.metric, a.spread)
            if t:
                print(f"### {p.stem} - {data} - {a.metric} ({exp['folds']}-fold CV mean" +
                      (" ± spread" if a.spread else "") + ")\n")
                print(t + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
