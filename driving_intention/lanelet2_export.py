"""A `LaneMap` as a Lanelet2 map, and that map as the bytes of Autoware's ``LaneletMapBin``.

``driving-intention bag --autoware`` (ros/bag.py) publishes the lane map the way Autoware's map loader
does: an autoware_map_msgs/LaneletMapBin on ``/map/vector_map`` whose ``data`` is Lanelet2's boost binary
archive of the map -- here the bytes ``lanelet2.io.write`` writes to a ``.bin`` file (the ``lanelet2``
wheel of lanelet2_map.py, imported only when a map is built).

Lanelet2 has no lane "neighbour" or "successor" fields: its routing graph derives them from shared
geometry. A lane's left neighbour is the lanelet whose right bound IS its left bound (the same line
string), and a successor is a lanelet whose bounds start at the very points where the lane's bounds end.
So, per lane (one Lanelet, id 1, 2, ... in the lane map's order; its ``driving_intention:lane_id``
attribute keeps the lane's id):

* mutual neighbours (A.right_neighbour = B and B.left_neighbour = A) share one line string when their
  facing bounds lie within `SHARE_TOL_M` of each other (same number of points): A's right bound is used,
  type ``line_thin`` subtype ``dashed`` (a lane change is allowed); every other bound is its own
  ``line_thin`` ``solid`` line string;
* a successor's bounds start at the same Point3d objects as its predecessor's end, when within
  `SHARE_TOL_M` (the points are merged at their mean);
* the lanelets are ``subtype=road``, ``one_way=yes``, ``participant:vehicle=yes``, ``location=urban``.

Neighbours or successors whose geometry does not meet within the tolerance cannot be expressed and are
listed in `Lanelet2Export.notes`. Coordinates are the lane map's frame (x, y in metres; z 0), which
is what a binary archive stores (no projection: a .bin keeps local coordinates).
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .lanes import LaneMap

SHARE_TOL_M = 0.5          # bounds / end points this close are taken to be one line / one point
LANE_ID_TAG = "driving_intention:lane_id"


class Lanelet2ExportError(RuntimeError):
    """lanelet2 is missing or the map cannot be written."""


@dataclass
class Lanelet2Export:
    lanelet_map: object                      # lanelet2.core.LaneletMap
    lanelet_ids: dict                        # lane id -> lanelet id
    shared_bounds: int = 0                   # neighbour pairs sharing a line string
    shared_ends: int = 0                     # successor links with shared end points
    notes: list = field(default_factory=list)


class _Union:
    def __init__(self):
        self.parent: dict = {}

    def find(self, a):
        self.parent.setdefault(a, a)
        while self.parent[a] != a:
            self.parent[a] = self.parent[self.parent[a]]
            a = self.parent[a]
        return a

    def union(self, a, b) -> None:
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.parent[max(ra, rb)] = min(ra, rb)


def _close(p: np.ndarray, q: np.ndarray, tol: float) -> bool:
    return p.shape == q.shape and bool(np.all(np.hypot(*(p - q).T) <= tol))


def build_lanelet_map(lane_map: LaneMap, tol: float = SHARE_TOL_M) -> Lanelet2Export:
    """The Lanelet2 map of ``lane_map`` (module docstring); Lanelet2ExportError without lanelet2."""
    try:
        from lanelet2.core import AttributeMap, Lanelet, LaneletMap, LineString3d, Point3d
    except ImportError as exc:
        raise Lanelet2ExportError(f"the lanelet2 package is not importable ({exc})") from None
    lanes = lane_map.lanes
    by_id = {ln.lane_id: i for i, ln in enumerate(lanes)}
    bound = {}                                   # (lane index, "left"/"right") -> (n, 2) polyline
    for i, ln in enumerate(lanes):
        bound[(i, "left")] = np.asarray(ln.left, dtype=np.float64)[:, :2]
        bound[(i, "right")] = np.asarray(ln.right, dtype=np.float64)[:, :2]
    notes = []
    # 1. line strings: a neighbour pair's facing bounds become one
    lines = _Union()
    shared = 0
    for i, ln in enumerate(lanes):
        lines.find((i, "left"))
        lines.find((i, "right"))
        j = by_id.get(ln.right_neighbour) if ln.right_neighbour else None
        if j is None:
            continue
        if lanes[j].left_neighbour != ln.lane_id:
            notes.append(f"lanes {ln.lane_id} / {lanes[j].lane_id}: not mutual neighbours, not linked")
            continue
        if _close(bound[(i, "right")], bound[(j, "left")], tol):
            lines.union((i, "right"), (j, "left"))
            shared += 1
        else:
            notes.append(f"lanes {ln.lane_id} / {lanes[j].lane_id}: their facing bounds do not coincide (point for "
                         f"point within {tol:g} m; Lanelet2 links neighbours by a shared bound): not neighbours in "
                         "the Lanelet2 map")
    for i, ln in enumerate(lanes):               # a left neighbour that names no right one back
        j = by_id.get(ln.left_neighbour) if ln.left_neighbour else None
        if j is not None and lanes[j].right_neighbour != ln.lane_id:
            notes.append(f"lanes {lanes[j].lane_id} / {ln.lane_id}: not mutual neighbours, not linked")
    # the geometry of each line string: its first member's (A's right bound for a shared pair)
    members: dict = {}
    for key in bound:
        members.setdefault(lines.find(key), []).append(key)
    # 2. end points: a successor's start points are its predecessor's end points
    ends = _Union()
    n_ends = 0
    for i, ln in enumerate(lanes):
        for s in ln.successors:
            j = by_id.get(s)
            if j is None:
                continue
            ok = all(float(np.hypot(*(bound[(i, side)][-1] - bound[(j, side)][0]))) <= tol
                     for side in ("left", "right"))
            if ok:
                for side in ("left", "right"):
                    ends.union((lines.find((i, side)), "end"), (lines.find((j, side)), "start"))
                n_ends += 1
            else:
                notes.append(f"lanes {ln.lane_id} -> {s}: the successor does not start within {tol:g} m of the "
                             "lane's end: not a successor in the Lanelet2 map")
    # 3. Lanelet2 objects
    next_id = [0]

    def new_id() -> int:
        next_id[0] += 1
        return next_id[0]

    lanelet_ids = {ln.lane_id: i + 1 for i, ln in enumerate(lanes)}
    next_id[0] = len(lanes)
    end_xy: dict = {}
    for root, keys in members.items():
        g = bound[min(keys)]
        end_xy.setdefault(ends.find((root, "start")), []).append(g[0])
        end_xy.setdefault(ends.find((root, "end")), []).append(g[-1])
    end_points = {}
    for k in sorted(end_xy, key=str):
        x, y = np.mean(np.array(end_xy[k]), axis=0)
        end_points[k] = Point3d(new_id(), float(x), float(y), 0.0)
    line_of = {}
    for root in sorted(members, key=str):
        keys = members[root]
        g = bound[min(keys)]
        pts = [end_points[ends.find((root, "start"))]]
        pts += [Point3d(new_id(), float(x), float(y), 0.0) for x, y in g[1:-1]]
        pts.append(end_points[ends.find((root, "end"))])
        attrs = AttributeMap({"type": "line_thin", "subtype": "dashed" if len(keys) > 1 else "solid"})
        line_of[root] = LineString3d(new_id(), pts, attrs)
    lmap = LaneletMap()
    for i, ln in enumerate(lanes):
        attrs = AttributeMap({"type": "lanelet", "subtype": "road", "location": "urban", "one_way": "yes",
                              "participant:vehicle": "yes", LANE_ID_TAG: str(ln.lane_id)})
        lmap.add(Lanelet(lanelet_ids[ln.lane_id], line_of[lines.find((i, "left"))], line_of[lines.find((i, "right"))],
                         attrs))
    return Lanelet2Export(lmap, lanelet_ids, shared, n_ends, notes)


def lanelet_map_bin(lane_map: LaneMap, tol: float = SHARE_TOL_M) -> tuple[bytes, Lanelet2Export]:
    """(the bytes of ``lanelet2.io.write`` of the map to a .bin file, the export)."""
    exp = build_lanelet_map(lane_map, tol)
    from lanelet2.io import Origin, write
    from lanelet2.projection import UtmProjector
    with tempfile.TemporaryDirectory(prefix="lanelet2-") as d:
        path = Path(d) / "map.bin"
        try:
            write(str(path), exp.lanelet_map, UtmProjector(Origin(0.0, 0.0)))   # .bin: no projection used
        except Exception as exc:  # noqa: BLE001 - lanelet2's own errors
            raise Lanelet2ExportError(f"lanelet2 could not write the map ({type(exc).__name__}: {exc})") from None
        return path.read_bytes(), exp
