#!/usr/bin/env python3
"""Markdown tables of the cross-domain experiment (scripts/cross_domain.sh -> docs/results/cross_domain/).

    .venv/bin/python scripts/cross_domain_table.py [docs/results/cross_domain] [--metric macro_f1]

One table per test set: (a) the shared per-vehicle CSV set, (b) the shared CommonRoad set (5-fold CV:
the pooled out-of-fold figure, so that it compares with a model trained on simulation only, which is
scored on all of the set; ``--cv-figure mean`` for the fold means), (c) unseen simulated roads; one row
per configuration and training data, the metric per prediction time h = 0 ... 3 s, and for the CV
rows the opposite share just after a lane change (pooled).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

CONFIGS = (("gated", "gated = the default since issue 17 (reads v within the real speeds, else a fallback)"),
           ("default", "v everywhere (the default until issue 17)"), ("portable", "portable (no v)"),
           ("relative", "relative (decision reads v - its window mean)"))
# rows of the "default" config's files that are gated models (scripts/cross_domain.sh): their own label
GATED = {"g05r": "NGSIM + simulation, gated, v read from the 0.5th to the 99.5th percentile of the real speeds",
         "g02r": "NGSIM + simulation, gated, v read from the 0.2nd to the 99.8th percentile of the real speeds",
         "g05r_w30": "NGSIM + simulation, gated, the simulated windows x0.3 in the fallback",
         **{k: f"NGSIM + simulation, gated, the simulated windows within the real speeds also train the v-reading "
               f"part at {w}" for k, w in (("gi100", "x1"), ("gi30_lc30", "keep x0.3 / lane change x0.09"),
                                           ("gi10_lc50", "keep x0.1 / lane change x0.05"),
                                           ("gi30_lc50", "keep x0.3 / lane change x0.15"),
                                           ("gi20_lc50", "keep x0.2 / lane change x0.1"),
                                           ("gi50_lc30", "keep x0.5 / lane change x0.15"),
                                           ("gi20_lc50_h15", "keep x0.2 / lane change x0.1, lane changes up to "
                                                             "1.5 s ahead"))}}


def _weighted(keep: float, lc: float | None = None, hmm: str = "NGSIM only") -> str:
    """Label of a row weighted by source (scripts/cross_domain.sh SRC; 20,000 simulated windows): the weight of
    the simulated keep (and lane-change) windows in the decision's fit (real windows: 1) and what the HMMs see."""
    w = f"x{keep:g}" if lc is None else f"keep x{keep:g} / lane change x{lc:g}"
    return f"NGSIM + simulation, simulated {w} in the decision, HMMs: {hmm}"


TRAINING = (("ngsim", "NGSIM"), ("sim", "simulation"), ("both", "NGSIM + simulation"),
            ("even", "NGSIM + simulation, 6,500 simulated windows"),
            ("w30", _weighted(0.3, hmm="all windows")), ("w10", _weighted(0.1, hmm="all windows")),
            ("w30h30", _weighted(0.3, hmm="NGSIM + 30 % of the simulated")),
            ("w100r", _weighted(1)), ("w30r", _weighted(0.3)), ("w5r", _weighted(0.05)),
            ("w30r_lc50", _weighted(0.3, 0.15)), ("w30r_lc30", _weighted(0.3, 0.09)),
            ("w20r_lc30", _weighted(0.2, 0.06)), ("w10r_lc50", _weighted(0.1, 0.05)),
            ("w10r_lc25", _weighted(0.1, 0.025)), ("w5r_lc50", _weighted(0.05, 0.025)),
            *GATED.items())
TESTS = (("vehicles", "(a) shared per-vehicle CSV set"), ("commonroad", "(b) shared CommonRoad set"),
         ("sim_test", "(c) unseen simulated roads (6 roads, corpus seed 200)"))


def _vals(d: dict, metric: str, cv_figure: str):
    """A CV report's pooled out-of-fold figure (one metric over every window, like a model scored on all of
    a set it never saw) or its fold mean; a plain report's figure."""
    v = d[metric]
    if not isinstance(v, dict):
        return v
    return d["pooled"][metric] if cv_figure == "pooled" else v["mean"]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("root", nargs="?", default="docs/results/cross_domain", type=Path)
    ap.add_argument("--metric", default="macro_f1")
    ap.add_argument("--cv-figure", choices=("pooled", "mean"), default="pooled",
                    help="CV rows: the pooled out-of-fold figure (default; comparable with the rows scored on all "
                         "of a set) or the mean over folds")
    a = ap.parse_args()
    for key, title in TESTS:
        rows = []
        for c, clabel in CONFIGS:
            for t, tlabel in TRAINING:
                p = a.root / f"{c}_{t}_on_{key}.json"
                if not p.exists():
                    continue
                d = json.loads(p.read_text())
                vals = _vals(d, a.metric, a.cv_figure)
                ac = d.get("after_change") or {}
                # the share of all after-change windows called a change back (CV: out of fold, pooled)
                pooled = (ac.get("pooled") or {}).get("pooled", {}).get("opposite") if "pooled_over_k" in ac else \
                    (ac.get("pooled") or {}).get("opposite")
                how = ("CV, pooled out of fold" if a.cv_figure == "pooled" else "CV, fold mean") \
                    if isinstance(d[a.metric], dict) else "all windows"
                label = CONFIGS[0][1].split(" (")[0] if t in GATED else clabel
                rows.append(f"| {label} | {tlabel} ({how}) | " + " | ".join("-" if v is None else f"{v:.3f}" for v in vals)
                            + f" | {'-' if pooled is None else f'{pooled:.3f}'} |")
        if not rows:
            continue
        print(f"{title}, {a.metric}:\n")
        print("| model | trained on | " + " | ".join(f"{h:.1f} s" for h in (0, .5, 1, 1.5, 2, 2.5, 3))
              + " | opposite after a change |")
        print("|---|---|" + "---|" * 8)
        print("\n".join(rows))
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
