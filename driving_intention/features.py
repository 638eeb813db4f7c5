"""Feature rows: one row per vehicle per time step, for all vehicles seen at that time at once.

Feature sets (name = what is in it, ``.vN`` = its version; a model file records the name and the
node refuses a model whose set it does not know):

``target.v1`` (4 columns) -- the target alone, against the lane map:
    v      speed [m/s]
    theta  heading minus the lane direction at the target, wrapped to [-pi, pi) [rad], + = left
    d1     signed distance to the left lane line, + inside the lane [m]
    d2     signed distance to the right lane line, + inside the lane [m]

``target+surround.v1`` (4 + 16 columns) -- plus, for each of 8 regions around the target, the
position of the nearest other vehicle in the target's lane frame (x along the lane direction at
the target, y to its left): ``<region>_dlon``, ``<region>_dlat`` for the regions
front, rear, left_front, left, left_rear, right_front, right, right_rear.

``target+surround+speed.v1`` (4 + 16 + 2 columns) -- plus ``speed_ratio_left`` /
``speed_ratio_right``: mean speed on the adjacent lane over the mean speed on the current lane.

Version 2 of each set (``target.v2``, ``target+surround.v2``, ``target+surround+speed.v2``) adds
after the target columns ``vlat = v * sin(theta)``, the lateral speed towards the left line
[m/s]: the same information as (v, theta), but as one number a diagonal Gaussian can use.

Region geometry (our reading of the paper's sizes; all are `RegionParams` fields):

* lateral bands, by the other vehicle's lateral offset ``dlat`` from the target:
  own band ``|dlat| <= l1 / 2`` (l1 = 4 m, about one lane); left band ``l1/2 < dlat <= l2``,
  right band ``-l2 <= dlat < -l1/2`` (l2 = 6 m reaches over the adjacent lane's far line but
  not to the centre of the lane beyond it, 2 x 3.66 m away).
* longitudinal, in the side bands: the "alongside" zone reaches from ``l3`` (1 m) behind the
  target's rear bumper to ``l4`` (1.5 m) ahead of its front bumper, i.e.
  ``-(length/2 + l3) <= dlon <= length/2 + l4``; ahead of it is *_front, behind it *_rear.
  In the own band, ``dlon >= 0`` is front and ``dlon < 0`` rear.
* vehicles further than ``range_m`` (60 m) along the lane are not considered.
* the nearest vehicle of a region is the one at the smallest Euclidean distance.

Empty regions carry a *virtual vehicle* rather than a constant sentinel (a constant would give a
Gaussian component zero variance and unbounded densities): for front / rear type regions it sits
``range_m + v * tau_s`` ahead / behind (tau_s = 1 s) at the centre of that band's lane
(``0``, ``+W`` or ``-W`` from the target's lane centre, W = lane width at the target); an empty
alongside region holds one abeam of the target (square to its heading) on the outer edge of
the band, ``l2`` left (right) of the target's lane centre: ``(-l2 sin(theta), l2 - offset)``,
mirrored on the right (offset = the target's lateral position relative to its lane centre). All of these move with the target's speed, heading or lateral position,
so the values of an empty region vary like those of an occupied one.

Speed ratio: vehicles on the lane map's left (right) neighbour lane of the target's lane within
``range_m`` along the lane, against vehicles on the target's own lane within the same range. Each
mean counts the target's own speed once as a prior observation, so a lane with nobody on it (or
no lane at all) gives ``v_target / mean_current`` instead of a division by zero; both means are
floored at ``min_speed`` (0.5 m/s) so a standing queue does not produce huge ratios.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .lanes import REL_LEFT, REL_RIGHT, REL_SAME, LaneMap, wrap_angle

TARGET_COLUMNS = ("v", "theta", "d1", "d2")
REGIONS = ("front", "rear", "left_front", "left", "left_rear", "right_front", "right", "right_rear")
SURROUND_COLUMNS = tuple(f"{r}_{c}" for r in REGIONS for c in ("dlon", "dlat"))
SPEED_COLUMNS = ("speed_ratio_left", "speed_ratio_right")

TARGET2_COLUMNS = TARGET_COLUMNS + ("vlat",)
FEATURE_SETS = {
    "target.v1": TARGET_COLUMNS,
    "target+surround.v1": TARGET_COLUMNS + SURROUND_COLUMNS,
    "target+surround+speed.v1": TARGET_COLUMNS + SURROUND_COLUMNS + SPEED_COLUMNS,
    "target.v2": TARGET2_COLUMNS,
    "target+surround.v2": TARGET2_COLUMNS + SURROUND_COLUMNS,
    "target+surround+speed.v2": TARGET2_COLUMNS + SURROUND_COLUMNS + SPEED_COLUMNS,
}
# short names accepted on the command line and in configs
ALIASES = {"target": "target.v1", "surround": "target+surround.v1", "speed": "target+surround+speed.v1",
           "full": "target+surround+speed.v1"}


class FeatureError(ValueError):
    pass


def resolve_feature_set(name: str) -> str:
    name = ALIASES.get(name, name)
    if name not in FEATURE_SETS:
        raise FeatureError(f"unknown feature set {name!r}; known: {', '.join(FEATURE_SETS)} "
                           f"(or {', '.join(ALIASES)})")
    return name


def columns(feature_set: str) -> tuple[str, ...]:
    return FEATURE_SETS[resolve_feature_set(feature_set)]


@dataclass(frozen=True)
class RegionParams:
    l1: float = 4.0        # m, lateral width of the target's own band (|dlat| <= l1/2)
    l2: float = 6.0        # m, lateral reach of the side bands
    l3: float = 1.0        # m, alongside zone: margin behind the target's rear bumper
    l4: float = 1.5        # m, alongside zone: margin ahead of its front bumper
    range_m: float = 60.0  # m, longitudinal range of the neighbour search
    tau_s: float = 1.0     # s, speed term of the empty-region virtual vehicle
    min_speed: float = 0.5  # m/s, floor of the lane mean speeds of the speed ratio
    lane_width_default: float = 3.66  # m, when the target is off the map

    def validate(self) -> "RegionParams":
        for k, v in asdict(self).items():
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise FeatureError(f"region parameter {k} must be a positive number, got {v!r}")
        if self.l2 <= self.l1 / 2:
            raise FeatureError(f"region parameter l2 ({self.l2}) must exceed l1/2 ({self.l1 / 2})")
        return self

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Snapshot:
    """All vehicles observed at one time (arrays of shape (N,))."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    # (N,) the lane assignment's margin of each vehicle [m] (estimation/map_matching.py: a vehicle off every
    # lane by less than it is put on the nearest); None = the plain point query
    margin: np.ndarray | None = None

    def __len__(self) -> int:
        return int(np.asarray(self.x).size)


@dataclass
class Rows:
    """Feature rows of a snapshot and where each vehicle is on the map."""

    values: np.ndarray      # (N, F)
    lane: np.ndarray        # (N,) lane index, -1 off the map (within a vehicle's margin of a lane: that lane)
    direction: np.ndarray   # (N,) lane direction [rad] (heading where off the map)
    point_lane: np.ndarray | None = None   # (N,) the lane holding the point itself (-1: none), EVALUATION.md's


def compute_rows(lane_map: LaneMap, snap: Snapshot, feature_set: str,
                 params: RegionParams = RegionParams(), chunk: int = 512) -> Rows:
    """Feature rows of every vehicle of a snapshot (vectorised; neighbours in chunks of targets)."""
    fs = resolve_feature_set(feature_set)
    x = np.asarray(snap.x, float); y = np.asarray(snap.y, float)
    heading = np.asarray(snap.heading, float); v = np.asarray(snap.speed, float)
    length = np.asarray(snap.length, float)
    n = x.size
    if snap.margin is None:
        loc = lane_map.locate(x, y)
        point_lane = loc.lane
    else:
        from .estimation.map_matching import locate
        loc, point_lane = locate(lane_map, x, y, np.asarray(snap.margin, float))
    direction = np.where(loc.lane >= 0, loc.direction, heading)
    theta = wrap_angle(heading - loc.direction)            # NaN off the map
    out = [v, theta, loc.d1, loc.d2]
    if fs.endswith(".v2"):
        out.append(v * np.sin(theta))
    if fs in ("target.v1", "target.v2"):
        return Rows(np.stack(out, axis=1) if n else np.zeros((0, len(out))), loc.lane, direction, point_lane)

    width_lane = np.where(np.isfinite(loc.d1 + loc.d2), loc.d1 + loc.d2, params.lane_width_default)
    offset_c = np.where(np.isfinite(loc.d1 + loc.d2), 0.5 * (loc.d2 - loc.d1), 0.0)  # + = left of centre
    surround = np.empty((n, 16))
    speed_cols = np.empty((n, 2))
    want_speed = fs.startswith("target+surround+speed.")
    vel = np.where(np.isfinite(v), v, 0.0)
    for a in range(0, n, chunk):
        b = min(n, a + chunk)
        s_rows, r_rows = _neighbours(lane_map, x, y, vel, length, loc.lane, direction, theta, width_lane,
                                     offset_c, params, a, b, want_speed)
        surround[a:b] = s_rows
        if want_speed:
            speed_cols[a:b] = r_rows
    cols = [np.stack(out, axis=1), surround]
    if want_speed:
        cols.append(speed_cols)
    return Rows(np.concatenate(cols, axis=1), loc.lane, direction, point_lane)


def _neighbours(lane_map, x, y, v, length, lane, direction, theta, width_lane, offset_c, p: RegionParams,
                a: int, b: int, want_speed: bool):
    c = np.cos(direction[a:b])[:, None]
    s = np.sin(direction[a:b])[:, None]
    dx = x[None, :] - x[a:b, None]
    dy = y[None, :] - y[a:b, None]
    dlon = dx * c + dy * s
    dlat = -dx * s + dy * c
    m = b - a
    others = np.ones((m, x.size), bool)
    others[np.arange(m), np.arange(a, b)] = False
    finite = np.isfinite(dlon) & np.isfinite(dlat)
    near = others & finite & (np.abs(dlon) <= p.range_m)
    half = p.l1 / 2
    own = near & (np.abs(dlat) <= half)
    left = near & (dlat > half) & (dlat <= p.l2)
    right = near & (dlat < -half) & (dlat >= -p.l2)
    front_edge = (length[a:b] / 2 + p.l4)[:, None]
    rear_edge = -(length[a:b] / 2 + p.l3)[:, None]
    ahead = dlon > front_edge
    behind = dlon < rear_edge
    beside = ~ahead & ~behind
    masks = (own & (dlon >= 0), own & (dlon < 0),
             left & ahead, left & beside, left & behind,
             right & ahead, right & beside, right & behind)
    dist = np.hypot(dlon, dlat)
    va = v[a:b]
    far = p.range_m + np.maximum(va, 0.0) * p.tau_s
    wl = width_lane[a:b]
    oc = offset_c[a:b]
    th = theta[a:b]
    abeam = p.l2 * np.sin(th)
    virtual = (
        (far, -oc), (-far, -oc),
        (far, wl - oc), (-abeam, p.l2 - oc), (-far, wl - oc),
        (far, -wl - oc), (abeam, -p.l2 - oc), (-far, -wl - oc),
    )
    rows = np.empty((m, 16))
    idx = np.arange(m)
    for r, mask in enumerate(masks):
        d = np.where(mask, dist, np.inf)
        j = np.argmin(d, axis=1)
        has = np.isfinite(d[idx, j])
        rows[:, 2 * r] = np.where(has, dlon[idx, j], virtual[r][0])
        rows[:, 2 * r + 1] = np.where(has, dlat[idx, j], virtual[r][1])
    ratios = None
    if want_speed:
        la = lane[a:b]
        on = (la[:, None] >= 0) & (lane[None, :] >= 0)
        rel = np.where(on, lane_map.relation_matrix[np.maximum(la, 0)[:, None], np.maximum(lane, 0)[None, :]], -1)
        inrange = others & finite & (np.abs(dlon) <= p.range_m)

        def lane_mean(code):
            sel = inrange & (rel == code)
            return (np.where(sel, v[None, :], 0.0).sum(axis=1) + va) / (sel.sum(axis=1) + 1)

        cur = np.maximum(lane_mean(REL_SAME), p.min_speed)
        ratios = np.stack([np.maximum(lane_mean(REL_LEFT), p.min_speed) / cur,
                           np.maximum(lane_mean(REL_RIGHT), p.min_speed) / cur], axis=1)
    return rows, ratios
