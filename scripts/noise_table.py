#!/usr/bin/env python3
"""The noisy-positions study's table and plot from `driving-intention feeds` runs (JSON, through the live node)
or `driving-intention cv --noise` runs (JSON, offline through the same cycle's code).

    .venv/bin/python scripts/noise_table.py --run LABEL=REPORT.json [--run ...] --out-dir docs/noise [--name NAME]
    .venv/bin/python scripts/noise_table.py --paths LABEL=PATHS.json [--paths ...] --out-dir docs/noise --name paths

For every run (a data set and a model configuration) and feed variant: macro-F1 per prediction time (mean of
the folds), the samples scored / all, and the largest shortfall against the run's clean (``exact``) feed at
h <= 1.5 s. With ``--paths`` (`driving-intention paths [--noise LEVEL]` reports): per run the final displacement error of
the most probable intention's path and of constant velocity at 1 / 2 / 3 s (all windows, lane-change windows)
and the time to lane change's mean absolute error per h, into ``NAME.md`` (no plot).
Writes ``NAME.md`` (default ``table``; one row per run and feed) and ``NAME.png`` (macro-F1 at h = 0.5
and 1.0 s against the error level, white and drifting, one panel per run, the clean feed as a line).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path


def as_feeds(rep: dict) -> dict:
    """A cv report (``tests`` per --noise level) in the shape of a feeds report: its clean figures as ``exact``."""
    if "feeds" in rep:
        return rep

    def one(r: dict, error: dict | None) -> dict:
        n = sum(r["n"][c][0] for c in ("left", "right", "keep"))     # the windows scored at h = 0
        return {"macro_f1": r["macro_f1"], "feed": {"error": error}, "samples_scored": n,
                "samples": n + int(r.get("n_unanswered") or 0)}
    feeds = {"exact": one(rep, None)}
    for name, r in (rep.get("tests") or {}).items():
        feeds[name] = one(r, r.get("noise"))
    return {"horizons_s": rep["horizons_s"], "feeds": feeds}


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
        ax.set_ylabel("macro-F1 (5-fold CV)")
        ax.set_ylim(0.3, 1.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def path_rows(label: str, rep: dict) -> list[str]:
    p = rep["paths"]
    cells = []
    for part in ("all", "lane_change"):
        for kind in ("most_probable", "constant_velocity"):
            cells.append(" / ".join(f"{v:.2f}" for v in p[part][kind]["mean_m"]))
    tt = rep["time_to_lane_change"]["model"]["mae_s"]
    hs = rep["time_to_lane_change"]["horizons_s"]
    ttlc = " / ".join(f"{v:.2f}" for v, h in zip(tt, hs) if 0.5 <= h <= 2.0 + 1e-9)
    return [f"| {label} | " + " | ".join(cells) + f" | {ttlc} |"]


def paths_table(runs: list[tuple[str, dict]]) -> list[str]:
    head = ("| run | FDE all windows, ours, 1 / 2 / 3 s [m] | constant velocity | FDE lane-change windows, ours | "
            "constant velocity | time to lane change MAE, h = 0.5 / 1 / 1.5 / 2 s [s] |")
    lines = [head, "|---|---|---|---|---|---|"]
    for label, rep in runs:
        lines += path_rows(label, rep)
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", action="append", default=[], metavar="LABEL=REPORT.json")
    ap.add_argument("--paths", action="append", default=[], metavar="LABEL=PATHS.json")
    ap.add_argument("--out-dir", type=Path, required=True)
    ap.add_argument("--name", default="table", help="file names NAME.md and NAME.png (default table)")
    a = ap.parse_args()
    if a.paths:
        runs = []
        for item in a.paths:
            label, _, path = item.partition("=")
            runs.append((label, json.loads(Path(path).read_text())))
        lines = paths_table(runs)
        a.out_dir.mkdir(parents=True, exist_ok=True)
        (a.out_dir / f"{a.name}.md").write_text("\n".join(lines) + "\n")
        print("\n".join(lines))
        print(f"wrote {a.out_dir / (a.name + '.md')}")
        return 0
    if not a.run:
        ap.error("give --run or --paths")
    runs = []
    for item in a.run:
        label, _, path = item.partition("=")
        runs.append((label, as_feeds(json.loads(Path(path).read_text()))))
    hs = runs[0][1]["horizons_s"]
    head = ("| run | feed | samples scored / all | " + " | ".join(f"h={h:g}" for h in hs)
            + " | largest shortfall vs clean, h <= 1.5 s |")
    lines = [head, "|" + "---|" * (4 + len(hs))]
    for label, rep in runs:
        lines += rows(label, rep)
    a.out_dir.mkdir(parents=True, exist_ok=True)
    (a.out_dir / f"{a.name}.md").write_text("\n".join(lines) + "\n")
    plot(runs, a.out_dir / f"{a.name}.png")
    print("\n".join(lines))
    print(f"wrote {a.out_dir / (a.name + '.md')} and {a.out_dir / (a.name + '.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
