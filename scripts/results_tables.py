#!/usr/bin/env python3
"""Markdown tables of the sweep results (docs/results/*.json) for README.md.

    .venv/bin/python scripts/results_tables.py [docs/results] [--experiment NAME] [--metric macro_f1]
                                               [--after-change]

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


def after_change_table(exp: dict, data: str) -> str:
    """Per run: the windows 0.5-2.0 s after a lane change (EVALUATION.md) called a change in the opposite /
    the same direction (fold means at 0.5 / 1.0 / 1.5 / 2.0 s and pooled), runs without them left out."""
    reps = [r for r in exp["results"].get(data, []) if r.get("after_change")]
    if not reps:
        return ""
    lines = ["| run | opposite direction at 0.5 / 1.0 / 1.5 / 2.0 s (pooled) | same direction (pooled) |",
             "|---|---|---|"]
    for r in reps:
        a = r["after_change"]
        po = a["pooled_over_k"]
        cell = lambda key: " / ".join(fmt(v, None, False) for v in a[key]["mean"]) + \
            f" ({fmt(po[key]['mean'], None, False)})"  # noqa: E731
        lines.append(f"| {r['label']} | {cell('opposite')} | {cell('same')} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("folder", nargs="?", default="docs/results")
    ap.add_argument("--experiment", action="append")
    ap.add_argument("--metric", default="macro_f1")
    ap.add_argument("--data", action="append")
    ap.add_argument("--spread", action="store_true")
    ap.add_argument("--after-change", action="store_true", help="the after-change table of each run instead")
    a = ap.parse_args()
    for p in sorted(Path(a.folder).glob("*.json")):
        if p.name == "summary.json" or (a.experiment and p.stem not in a.experiment):
            continue
        exp = json.loads(p.read_text())
        for data in exp["results"]:
            if a.data and data not in a.data:
                continue
            if a.after_change:
                t = after_change_table(exp, data)
                if t:
                    print(f"### {p.stem} - {data} - just after a lane change ({exp['folds']}-fold CV mean)\n")
                    print(t + "\n")
                continue
            t = table(exp, data, a.metric, a.spread)
            if t:
                print(f"### {p.stem} - {data} - {a.metric} ({exp['folds']}-fold CV mean" +
                      (" ± spread" if a.spread else "") + ")\n")
                print(t + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
