#!/usr/bin/env python3
"""The noisy-positions study's table and plot from `driving-intention feeds` runs (JSON), through the live node.

    .venv/bin/python scripts/noise_table.py --run LABEL=FEEDS.json [--run ...] --out-dir docs/noise

For every run (a data set and a model configuration) and feed variant: macro-F1 per prediction time (mean of
the folds), the samples scored / all, and the largest shortfall against the run's clean (``exact``) feed at
h <= 1.5 s. Writes ``table.md`` (one row per run and feed) and ``macro_f1_vs_error.png`` (macro-F1 at h = 0.5
and 1.0 s against the error level, white and drifting, one panel per run, the clean feed as a line).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path


def _f1(feed: dict) -> list:
    return feed["macro_f1"]["mean"]


def rows(label: str, rep: dict) -> list[str]:
    hs = rep["horizons_s"]
    feeds = rep["feeds"]
    clean = _f1(feeds["exact"]) if "exact" in feeds else None
    out = []
    for name, f in feeds.items():
        m = _f1(f)
        gap = ""
        if clean is not None and name != "exact":
            d = [c - v for c, v, h in zip(clean, m, hs) if h <= 1.5 + 1e-9 and c is not None and v is not None]
            gap = f"{max(d):+.3f}" if d else ""
        cells = " | ".join("-" if v is None else f"{v:.3f}" for v in m)
        out.append(f"| {label} | {name} | {f['samples_scored']} / {f['samples']} | {cells} | {gap} |")
    return out


def level_of(feed: dict) -> tuple[str, float] | None:
    e = (feed.get("feed") or {}).get("error") or {}
    if e.get("drift_m"):
        return "drift", float(e["drift_m"])
    if e.get("white_m"):
        return "white", float(e["white_m"])
    return None


def plot(runs: list[tuple[str, dict]], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(runs), figsize=(5.2 * len(runs), 4.2), squeeze=False)
    for ax, (label, rep) in zip(axes[0], runs):
        hs = rep["horizons_s"]
        feeds = rep["feeds"]
        for h, color in ((0.5, "tab:blue"), (1.0, "tab:orange")):
            j = hs.index(h)
            if "exact" in feeds:
                ax.axhline(_f1(feeds["exact"])[j], color=color, lw=0.8, ls=":", label=f"clean, h = {h:g} s")
            for kind, style in (("white", "o-"), ("drift", "s--")):
                pts = sorted((level_of(f)[1], _f1(f)[j]) for n, f in feeds.items()
                             if level_of(f) and level_of(f)[0] == kind and f["feed"]["error"].get("covariance", True))
                if pts:
                    ax.plot([p[0] for p in pts], [p[1] for p in pts], style, color=color,
                            label=f"{kind}, h = {h:g} s")
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("position error std [m]")
        ax.set_ylabel("macro-F1 (5-fold CV through the node)")
        ax.set_ylim(0.3, 1.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", action="append", required=True, metavar="LABEL=FEEDS.json")
    ap.add_argument("--out-dir", type=Path, required=True)
    a = ap.parse_args()
    runs = []
    for item in a.run:
        label, _, path = item.partition("=")
        runs.append((label, json.loads(Path(path).read_text())))
    hs = runs[0][1]["horizons_s"]
    head = ("| run | feed | samples scored / all | " + " | ".join(f"h={h:g}" for h in hs)
            + " | largest shortfall vs clean, h <= 1.5 s |")
    lines = [head, "|" + "---|" * (4 + len(hs))]
    for label, rep in runs:
        lines += rows(label, rep)
    a.out_dir.mkdir(parents=True, exist_ok=True)
    (a.out_dir / "table.md").write_text("\n".join(lines) + "\n")
    plot(runs, a.out_dir / "macro_f1_vs_error.png")
    print("\n".join(lines))
    print(f"wrote {a.out_dir / 'table.md'} and {a.out_dir / 'macro_f1_vs_error.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
