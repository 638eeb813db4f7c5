"""Does a road fit a model? ``driving-intention fit-check --data DIR [--model M.npz] [--json OUT]``

Feeds the tracks of a dataset (any folder `datasets.load_folder` reads: NGSIM CSV, CommonRoad,
SUMO output, rosbag2) at their own time steps through the node's core (online.OnlinePredictor,
no ROS) and reports what the node's input monitor would (online/input_monitor.py): per feature the
model reads, its training range and the share of vehicle answers below / above it, and the share of
answers with any feature outside. Run it on a recording of a new road before trusting the model
there; the live node reports the same shares in its diagnostics.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def scene_frames(scene):
    """(stamp, Batch) of a scene: one batch per distinct observation time, vehicles sorted by id."""
    from .online import Batch
    rows = []
    for tr in scene.tracks:
        for i in range(len(tr.t)):
            rows.append((round(float(tr.t[i]), 6), tr.vehicle_id, tr.x[i], tr.y[i], tr.heading[i], tr.speed[i],
                         tr.length, tr.width))
    rows.sort(key=lambda r: (r[0], r[1]))
    out, i = [], 0
    while i < len(rows):
        j = i
        while j < len(rows) and rows[j][0] == rows[i][0]:
            j += 1
        part = rows[i:j]
        col = lambda k: np.array([r[k] for r in part], dtype=np.float64)  # noqa: E731
        out.append((rows[i][0], Batch([r[1] for r in part], col(2), col(3), col(4), col(5), col(6), col(7))))
        i = j
    return out


def fit_check(scenes, model, progress: bool = False) -> dict:
    from .models.input_ranges import InputRanges
    from .online import OnlineConfig, OnlinePredictor

    ranges = InputRanges.from_model(model)
    if ranges is None:
        raise ValueError("the model file records no training input ranges (retrain it with this version)")
    K = len(ranges.names)
    tot = {"answers": 0, "outside": 0, "below": np.zeros(K, np.int64), "above": np.zeros(K, np.int64),
           "predictions": 0, "without_context": 0}
    it = scenes
    if progress:
        from .progress import bar as tqdm
        it = tqdm(scenes, desc="fit-check", unit="scene", leave=False)
    for sc in it:
        pred = OnlinePredictor(model, sc.lane_map, OnlineConfig())
        for t, b in scene_frames(sc):
            pred.update(t, b)
        m = pred.monitor
        tot["answers"] += m.total_answers
        tot["outside"] += m.total_outside
        tot["below"] += m.total_below
        tot["above"] += m.total_above
        tot["predictions"] += pred.counters["predictions"]
        tot["without_context"] += pred.counters["decided_without_context"]
    n = max(tot["answers"], 1)
    # a decision that reads its context (v) only within a range: the share of answers its fallback gave
    gated = model.decision.get("context_range") is not None
    without = {"decided_without": model.decision.get("context_names", []),
               "decided_without_share": tot["without_context"] / max(tot["predictions"], 1)} if gated else {}
    return {"model": model.model_id(), "trained_on": ranges.data, "answers": tot["answers"],
            "outside_share": tot["outside"] / n,
            "features": [{"name": name, "training_p01": float(ranges.p_lo[j]), "training_p99": float(ranges.p_hi[j]),
                          "below_share": float(tot["below"][j] / n), "above_share": float(tot["above"][j] / n)}
                         for j, name in enumerate(ranges.names)], **without}


def format_fit(rep: dict) -> str:
    from .models.input_ranges import data_names
    lines = [f"model {rep['model']}, trained on {data_names(rep['trained_on'])}; {rep['answers']} vehicle answers",
             f"{'feature':<10}{'training 1-99 %':>22}{'below':>9}{'above':>9}"]
    for f in rep["features"]:
        rng = f"{f['training_p01']:.3g} .. {f['training_p99']:.3g}"
        lines.append(f"{f['name']:<10}{rng:>22}{f['below_share']:>9.3f}{f['above_share']:>9.3f}")
    lines.append(f"answers with any feature outside its training range: {rep['outside_share']:.3f}")
    if "decided_without" in rep:
        lines.append(f"answers decided without {', '.join(rep['decided_without'])} (outside the speeds the decision "
                     f"reads it on: its fallback): {rep['decided_without_share']:.3f}")
    return "\n".join(lines)


def cmd_fit_check(a) -> int:
    from .datasets import load_folder
    from .models import load_model
    from .paths import default_model_path

    model = load_model(a.model or default_model_path())
    scenes = []
    for d in a.data:
        scenes += load_folder(d, progress=True).scenes
    try:
        rep = fit_check(scenes, model, progress=True)
    except ValueError as exc:
        print(f"driving-intention fit-check: error: {exc}", file=sys.stderr)
        return 2
    rep["data"] = [str(d) for d in a.data]
    print(format_fit(rep))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rep, indent=1))
        print(f"wrote {a.json}")
    return 0
