#!/usr/bin/env python3
"""Markdown tables of the after-change experiments (docs/results/after_change/*.json) for README.md.

    .venv/bin/python scripts/after_change_table.py [docs/results/after_change]

1. per set, the default (after_change_keep: true) against the same configuration without it: the
   opposite / same-direction shares of the windows 0.5 ... 2.0 s after a lane change (fold means, pooled
   = fold mean of the pooled share), the share of ordinary keep windows called a change, macro-F1 per h;
2. the lane changes that follow another change of the same vehicle within 10 s (overtaking): recall
   (out of fold) per h, with and without;
3. the CommonRoad set over training seeds 0 ... 4 (seeds/, `scripts/after_change_seeds.sh`): macro-F1
   per h as mean over seeds, with and without, and their difference.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

SETS = (("vehicles", "CSV"), ("commonroad", "CommonRoad"))
RUNS = (("default", "default (`after_change_keep: true`)"), ("without", "without (`--set after_change_keep=false`)"))


def f3(v):
    return "-" if v is None else f"{v:.3f}".lstrip("0") if v >= 0 else f"{v:.3f}"


def reports(root: Path):
    """(set name, run label, CV report) of every run present, sets and runs in table order."""
    for key, name in SETS:
        for run, label in RUNS:
            p = root / f"{run}_cv_{key}.json"
            if p.exists():
                yield name, label, json.loads(p.read_text())


def main(root: Path) -> int:
    print("| set, model | opposite direction at 0.5 / 1.0 / 1.5 / 2.0 s (pooled) | same direction (pooled) | "
          "keep windows called a change | macro-F1 h = 0 ... 3 s |")
    print("|---|---|---|---|---|")
    for name, label, d in reports(root):
        a = d["after_change"]
        po = a["pooled_over_k"]
        print(f"| {name}, {label} | " + " / ".join(f3(v) for v in a["opposite"]["mean"])
              + f" ({f3(po['opposite']['mean'])}) | " + " / ".join(f3(v) for v in a["same"]["mean"])
              + f" ({f3(po['same']['mean'])}) | {f3(a['keep_change_share']['mean'])} | "
              + " ".join(f3(v) for v in d["macro_f1"]["mean"]) + " |")
    print()
    print("| set, model | second changes: recall at h = 0 ... 3 s (pooled) | n | other changes (pooled) |")
    print("|---|---|---|---|")
    for name, label, d in reports(root):
        sc = d.get("second_change")
        if not sc:
            continue
        s, o = sc["second"], sc["other"]
        print(f"| {name}, {label} | " + " ".join(f3(v) for v in s["recall"]) + f" ({f3(s['pooled']['recall'])}) | "
              + "/".join(str(n) for n in s["n"]) + f" | {f3(o['pooled']['recall'])} |")
    seeds = root / "seeds"
    rows = {}
    for run, _ in RUNS:
        vals = []
        for sd in range(5):
            p = root / f"{run}_cv_commonroad.json" if sd == 0 else seeds / f"{run}_cv_commonroad_seed{sd}.json"
            if p.exists():
                vals.append([np.nan if v is None else v for v in json.loads(p.read_text())["macro_f1"]["mean"]])
        if vals:
            rows[run] = np.array(vals)
    if len(rows) == 2:
        print()
        print("| CommonRoad, macro-F1 over training seeds | " + " | ".join(f"{h:.1f} s" for h in np.arange(0, 3.01, 0.5))
              + " |")
        print("|---|" + "---|" * 7)
        for run, label in RUNS:
            r = rows[run]
            print(f"| {label}, mean of {r.shape[0]} seeds | " + " | ".join(f3(v) for v in r.mean(0)) + " |")
        diff = rows["default"].mean(0) - rows["without"].mean(0)
        print("| difference | " + " | ".join(f"{v:+.3f}" for v in diff) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/results/after_change")))
