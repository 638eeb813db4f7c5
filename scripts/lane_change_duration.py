#!/usr/bin/env python3
"""How long a lane change takes on the shared sets: from the line crossing to settling in the new lane.

For every lane change (the first 10 Hz sample in a new lane, as EVALUATION.md's t_c) of a track that
stays in the new lane for 3 s: the time until the vehicle's centre is within 0.3 m of the new lane's
centre line (d1 = d2 within 0.6 m), and the time before t_c since it was last within 0.3 m of the
old lane's centre. The median after-crossing time is predicted_paths.PathSettings.lc_half_s.

    .venv/bin/python scripts/lane_change_duration.py [--data DIR ...] [--json docs/paths/lane_change_duration.json]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from driving_intention.datasets import load_folder  # noqa: E402
from driving_intention.lanes import REL_LEFT, REL_RIGHT, REL_SAME  # noqa: E402

TOL = 0.3
VLAT_STILL = 0.2


def durations(scenes):
    post, pre, still = [], [], []
    for sc in scenes:
        for tr in sc.tracks:
            loc = sc.lane_map.locate(tr.x, tr.y)
            lane = loc.lane
            off = 0.5 * (loc.d1 - loc.d2)            # lateral offset from the centre line (left positive)
            dt = float(np.median(np.diff(tr.t))) if len(tr.t) > 1 else 0.1
            for i in range(1, len(lane)):
                if lane[i] < 0 or lane[i - 1] < 0 or lane[i] == lane[i - 1] or \
                        sc.lane_map.relation(int(lane[i - 1]), int(lane[i])) not in (REL_LEFT, REL_RIGHT):
                    continue                          # no change, off the map, or on along the road
                stay = int(round(3.0 / dt))
                same = np.array([sc.lane_map.relation(int(lane[i]), int(b)) == REL_SAME if b >= 0 else False
                                 for b in lane[i:i + stay]])
                if i + stay >= len(lane) or not same.all():
                    continue
                a = np.flatnonzero(np.abs(off[i:i + stay]) < TOL)
                if a.size:
                    post.append(a[0] * dt)
                # lateral motion over: the lateral speed (0.5 s differences) below 0.2 m/s for 0.5 s
                k = int(round(0.5 / dt))
                seg = off[i:i + stay]
                vl = (seg[k:] - seg[:-k]) / (k * dt)
                calm = np.abs(vl) < VLAT_STILL
                run = np.convolve(calm.astype(int), np.ones(k, int), "valid") == k
                c = np.flatnonzero(run)
                if c.size:
                    still.append(c[0] * dt)
                old = np.array([b >= 0 and sc.lane_map.relation(int(lane[i - 1]), int(b)) == REL_SAME for b in lane[:i]])
                b = np.flatnonzero(old & (np.abs(off[:i]) < TOL))
                if b.size and old[b[-1]:i].all():
                    pre.append((i - b[-1]) * dt)
    return np.array(post), np.array(pre), np.array(still)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", action="append", type=Path)
    p.add_argument("--json", type=Path, default=REPO / "docs/paths/lane_change_duration.json")
    a = p.parse_args()
    data = a.data or [REPO.parent / "shared/data/ngsim_us101_vehicles", REPO.parent / "shared/data/ngsim_us101_commonroad"]
    out = {}
    allpost, allpre, allstill = [], [], []
    for d in data:
        post, pre, still = durations(load_folder(d, progress=False).scenes)
        allstill.append(still)
        allpost.append(post)
        allpre.append(pre)
        out[d.name] = {"changes_after": int(post.size), "after_crossing_s_median": round(float(np.median(post)), 2),
                       "after_crossing_s_p25_p75": [round(float(q), 2) for q in np.percentile(post, [25, 75])],
                       "changes_before": int(pre.size), "before_crossing_s_median": round(float(np.median(pre)), 2),
                       "before_crossing_s_p25_p75": [round(float(q), 2) for q in np.percentile(pre, [25, 75])],
                       "changes_still": int(still.size),
                       "lateral_motion_over_s_median": round(float(np.median(still)), 2),
                       "lateral_motion_over_s_p25_p75": [round(float(q), 2) for q in np.percentile(still, [25, 75])]}
        print(d.name, out[d.name])
    post, pre, still = np.concatenate(allpost), np.concatenate(allpre), np.concatenate(allstill)
    out["all"] = {"changes_after": int(post.size), "after_crossing_s_median": round(float(np.median(post)), 2),
                  "changes_still": int(still.size), "lateral_motion_over_s_median": round(float(np.median(still)), 2),
                  "changes_before": int(pre.size), "before_crossing_s_median": round(float(np.median(pre)), 2)}
    print("all", out["all"])
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(out, indent=1))
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
