"""Which lane is a vehicle in, when its position is noisy? A lane assignment that does not flip when a noisy
position crosses a line and comes back, and that keeps a vehicle on the map when its error carries it past
the road's edge -- the same rule offline (windows.py) and in the live cycle (online/).

The point query (lanes.LaneMap.locate) answers for one point. A vehicle's steps are assigned in time order,
each from its estimated position and the lane of its previous step (``step_s`` earlier):

* **sticky lane**: a step whose position lies in a side neighbour of the previous step's lane, less than the
  margin past the line between them, stays in the previous lane (in its lanelet beside the position: the
  lane across the line from the position's, when that is the same lane as the previous step's); its line
  offsets are taken against that lane (the one crossed goes negative: ``-beyond``; the other is the
  previous step's lane width plus it).
  A vehicle that really changes lanes moves on past the margin and is assigned the new lane then; one
  whose noisy position wanders over the line and back keeps its lane and the lane-relative features move
  smoothly instead of jumping by a lane width.
* **on the map**: a step off every lane but within the margin of one (beyond `lanes.LaneMap.tolerance`) is
  assigned the nearest, its offsets negative on the side it lies beyond.

The margin grows with the track's estimated error (estimation/noise.py): ``min(MAX_MARGIN_M, 2 x white +
0.5 x (drift - 0.3 m))`` -- about 0 on clean data, 0.6 m for a tracker's 0.3 m white error, 0.45 m for a GNSS
unit's 1 m drift. The drift counts only where the messages report it in their covariance (and only beyond
`DRIFT_FLOOR_M`: a slower error moves the position too little to flip a lane back and forth): estimated from
the track alone it is the part of the position's motion the headings do not show, which a lane change with
lagging or poor headings shows too, and a margin there would hold a vehicle in its old lane as it changes. A step without a previous step (a track's first, or after a gap) takes the
point query's lane.
"""
from __future__ import annotations

import numpy as np

from ..lanes import REL_LEFT, REL_RIGHT, REL_SAME, LaneMap, Location

MAX_MARGIN_M = 0.75
WHITE_FACTOR = 2.0
DRIFT_FACTOR = 0.5
DRIFT_FLOOR_M = 0.3


def margin(white: np.ndarray, drift: np.ndarray, reported: np.ndarray) -> np.ndarray:
    """The assignment's margin [m] for noise estimates (estimation.noise.Noise's white, drift, reported; NaN:
    none, no margin from it)."""
    w = np.asarray(white, dtype=np.float64)
    m = WHITE_FACTOR * np.where(np.isnan(w), 0.0, w)
    rep = np.isfinite(reported)
    if rep.any():                          # (most feeds report no covariance: no drift term to add)
        d = np.asarray(drift, dtype=np.float64)
        m = m + DRIFT_FACTOR * np.maximum(np.where(rep & ~np.isnan(d), d, 0.0) - DRIFT_FLOOR_M, 0.0)
    return np.minimum(m, MAX_MARGIN_M)


def locate(lane_map: LaneMap, x: np.ndarray, y: np.ndarray, m: np.ndarray) -> tuple[Location, np.ndarray]:
    """The point query with a point's margin added to the map's tolerance where the point is off every lane:
    (its location, the plain point query's lane)."""
    loc = lane_map.locate(x, y)
    point_lane = loc.lane.copy()
    off = np.flatnonzero((loc.lane < 0) & (np.asarray(m) > 0) & np.isfinite(x) & np.isfinite(y))
    if off.size:
        # (a few points: one query per distinct margin would cost more than the points' own queries)
        for i in off.tolist():
            got = lane_map.locate(x[i:i + 1], y[i:i + 1], tolerance=lane_map.tolerance + float(m[i]))
            if got.lane[0] >= 0:
                loc.lane[i], loc.d1[i], loc.d2[i] = got.lane[0], got.d1[0], got.d2[0]
                loc.direction[i], loc.s[i] = got.direction[0], got.s[0]
    return loc, point_lane


def stick(lane_map: LaneMap, lane: np.ndarray, d1: np.ndarray, d2: np.ndarray, prev_lane: np.ndarray,
          prev_width: np.ndarray, m: np.ndarray):
    """The sticky-lane rule for steps whose previous step had lane ``prev_lane`` (-1: none) of width
    ``prev_width``: (lane, d1, d2), new arrays, the steps kept in their previous lane changed."""
    lane = np.array(lane, dtype=np.int64)
    d1 = np.array(d1, dtype=np.float64)
    d2 = np.array(d2, dtype=np.float64)
    prev_lane = np.asarray(prev_lane, dtype=np.int64)
    cand = (prev_lane >= 0) & (lane >= 0) & (lane != prev_lane) & (np.asarray(m) > 0) & np.isfinite(prev_width)
    if not cand.any():
        return lane, d1, d2
    i = np.flatnonzero(cand)
    rel = lane_map.relation_matrix[prev_lane[i], lane[i]]
    w = np.asarray(prev_width, dtype=np.float64)[i]
    mm = np.asarray(m, dtype=np.float64)[i]
    to_left = (rel == REL_LEFT) & (d2[i] < mm)          # past the previous lane's left line by d2 of the new one
    to_right = (rel == REL_RIGHT) & (d1[i] < mm)
    a, b = i[to_left], i[to_right]
    beyond_l, beyond_r = d2[a].copy(), d1[b].copy()
    d1[a], d2[a] = -beyond_l, w[to_left] + beyond_l
    d2[b], d1[b] = -beyond_r, w[to_right] + beyond_r
    # kept in the previous lane: in its piece beside the point (the lane across the line crossed, when that is
    # the same lane as the previous step's: a lane split into lanelets keeps its vehicles' lanelet in step)
    lane[a] = _beside(lane_map, lane_map.right_index, lane[a], prev_lane[a])
    lane[b] = _beside(lane_map, lane_map.left_index, lane[b], prev_lane[b])
    return lane, d1, d2


def _beside(lane_map: LaneMap, side_index: np.ndarray, point_lane: np.ndarray, prev_lane: np.ndarray) -> np.ndarray:
    """The lane on the ``side_index`` side of ``point_lane`` where it is the same lane as ``prev_lane``, else
    ``prev_lane``."""
    across = side_index[point_lane]
    ok = across >= 0
    ok[ok] = lane_map.relation_matrix[prev_lane[ok], across[ok]] == REL_SAME
    return np.where(ok, across, prev_lane)


def stick_series(lane_map: LaneMap, k: np.ndarray, lane: np.ndarray, d1: np.ndarray, d2: np.ndarray,
                 m: np.ndarray, step: int):
    """The rule along one vehicle's steps at grid indices ``k`` (increasing): a step's previous step is the
    one ``step`` grid indices earlier, when there is one. Returns (lane, d1, d2), new arrays."""
    lane = np.array(lane, dtype=np.int64)
    d1 = np.array(d1, dtype=np.float64)
    d2 = np.array(d2, dtype=np.float64)
    pos = {int(kk): j for j, kk in enumerate(np.asarray(k).tolist())}
    m = np.asarray(m, dtype=np.float64)
    for j, kk in enumerate(np.asarray(k).tolist()):
        p = pos.get(kk - step)
        if p is None or lane[p] < 0 or lane[j] < 0 or lane[j] == lane[p] or not m[j] > 0:
            continue
        nl, n1, n2 = stick(lane_map, lane[j:j + 1], d1[j:j + 1], d2[j:j + 1], lane[p:p + 1],
                           np.array([d1[p] + d2[p]]), m[j:j + 1])
        lane[j], d1[j], d2[j] = nl[0], n1[0], n2[0]
    return lane, d1, d2
