"""Lane map: lanes with left/right boundary polylines, neighbours, and vectorised point queries.

A lane is described in its driving direction: ``left`` / ``right`` are its boundary polylines (as
seen by a driver in it), ``left_neighbour`` / ``right_neighbour`` the lanes across those lines,
``successors`` / ``predecessors`` the lanes it continues into / from (a CommonRoad lanelet split,
a SUMO edge boundary). Moving into a successor is not a lane change.

Relations (`LaneMap.relation`, ``relation_matrix``; what labels, features and the lane assignment read):
lane b is the *same* lane as a (REL_SAME) when it is a, or a leads into b through successors only, or b
into a, with at most `ALONG_M` m of other lanes in between -- a road whose lanes are split into lanelets
of any length is one lane per lane, however short the pieces; two lanes that only meet at a diverge or a
merge (siblings of one lanelet) are not the same. b is *left* (REL_LEFT) / *right* (REL_RIGHT) of a when
it is, and is not the same lane, a successor or predecessor of (or the lane itself) the left / right
neighbour of a, of a successor or of a predecessor of a; or the same, with a chain of lanelets that
neither merge nor diverge (at most `ALONG_M` m between) in place of the successor or predecessor on both
sides. So a vehicle driving on through lanelet boundaries stays in its lane and its neighbours do not
change at a boundary; a lane that ends (no successor) while its neighbour goes on hands its vehicles to
that neighbour by a lane change. A map of at most `MAX_LANES` lanes (the relations are a dense matrix).

Internally each lane is cut into quadrilaterals between consecutive boundary points; a point query
finds the quad that contains the point (through a uniform grid index, so large maps stay fast) and
returns, per point:

* ``lane``: index into ``LaneMap.lanes`` (-1 when no lane holds the point within ``tolerance``),
* ``d1`` / ``d2``: signed distance to the left / right lane line, positive inside the lane (so
  ``d1 + d2`` is the lane width there, and a point 0.3 m beyond the left line has ``d1 = -0.3``),
* ``direction``: the lane's driving direction at the point (radians, counter-clockwise from +x),
* ``s``: arc length along the lane's centre line.

Maps come from CommonRoad lanelets (datasets/commonroad.py), from the NGSIM 12 ft lane rule
(`ngsim_lane_map`), from SUMO networks, from Lanelet2 ``.osm`` files (lanelet2_map.py) or from the
documented YAML format (`LaneMap.load`, `LaneMap.to_yaml`; see config/lanes/README.md).

Map defects are repaired or isolated, whatever the source (`LaneMap.__init__`):

* repaired, with one note per lane in ``LaneMap.repairs`` naming what changed: repeated consecutive
  points (removed), a bound folding back by less than `FOLD_REPAIR_M` (the fold's tip removed), a
  neighbour link given on one side only (the reverse link added when the two lines meet), links to a
  lane that was left out (removed);
* left out, with the reason in ``LaneMap.dropped``: a lane whose geometry cannot be repaired (a deeper
  fold, bounds crossing, swapped or reversed bounds, zero width or length, non-finite coordinates, fewer
  than 2 points). A vehicle there is off the map;
* refused (LaneMapError): what is not a lane map at all -- wrong types or fields, repeated ids, links
  to lanes the file does not have, coordinates beyond `MAX_MAP_M` (wrong units), a degenerate grid, or
  no lane left.
"""
from __future__ import annotations

import hashlib
import heapq
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

LANE_MAP_FORMAT = "driving_intention/lane_map"
LANE_MAP_VERSION = 1

try:
    from . import _lanes                   # the compiled search of locate (optional)
except ImportError:                        # pragma: no cover - a build without a C compiler
    _lanes = None

# relation codes of LaneMap.relation / relation_matrix
REL_OTHER, REL_SAME, REL_LEFT, REL_RIGHT = 0, 1, 2, 3

NGSIM_LANE_WIDTH_M = 3.6576  # 12 ft
MAX_MAP_M = 1e8              # |coordinate| of a lane map point (a larger one is a unit or parsing error)
MAX_QUERY_M = 1e15           # query points beyond this are off every map (and off the integer grid)
MAX_GRID_CELLS = 5_000_000   # grid cells the quads may cover (a bigger index is a degenerate map, not a road)
CROSSING_TOL_M = 0.05        # bounds that cross each other by less than this are taken as touching
FOLD_REPAIR_M = 0.5          # a bound folding back by less than this is repaired (its tip removed); deeper: left out
NEIGHBOUR_MEET_M = 0.5       # a one-sided neighbour link is completed when the two lines lie this close (median)
ALONG_M = 100.0              # lanes joined by successors through at most this much of other lanes are one lane
MAX_LANES = 10_000           # lanes a map may hold (the relation matrix is lanes x lanes bytes)


class LaneMapError(ValueError):
    """A lane map that cannot be used (missing fields, wrong types, no usable lane, absurd coordinates)."""


class LaneDefect(LaneMapError):
    """A defect of one lane that the lane cannot be repaired from: the lane is left out of the map
    (`LaneMap.dropped`), the other lanes are kept. The message does not name the lane."""


class MapNote(NamedTuple):
    """One lane's repairs or the reason it was left out (``lane_id`` empty: a note about the file)."""

    lane_id: str
    text: str

    def __str__(self) -> str:
        return f"lane {self.lane_id!r}: {self.text}" if self.lane_id else self.text


@dataclass
class Lane:
    lane_id: str
    left: np.ndarray
    right: np.ndarray
    left_neighbour: str | None = None
    right_neighbour: str | None = None
    successors: list[str] = field(default_factory=list)
    predecessors: list[str] = field(default_factory=list)


@dataclass
class Location:
    """Result of `LaneMap.locate` for N points (all arrays of shape (N,))."""

    lane: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    direction: np.ndarray
    s: np.ndarray

    @property
    def on_map(self) -> np.ndarray:
        return self.lane >= 0


def _polyline(name: str, value, lane_id: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """A bound as an (n, 2) array without repeated consecutive points, the indices its points had in
    the input, and the notes of what was removed. LaneMapError for what is not a list of points or lies
    beyond MAX_MAP_M (the whole file is wrong), LaneDefect for a bound the lane cannot be used with."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LaneMapError(f"lane {lane_id!r}: {name} is not a list of [x, y] points ({exc})") from None
    if a.ndim != 2 or a.shape[1] != 2:
        raise LaneMapError(f"lane {lane_id!r}: {name} must be a list of [x, y] points, got shape {a.shape}")
    if a.shape[0] < 2:
        raise LaneDefect(f"its {name} needs at least 2 points, got {a.shape[0]}")
    if not np.all(np.isfinite(a)):
        k = int(np.flatnonzero(~np.all(np.isfinite(a), axis=1))[0])
        raise LaneDefect(f"its {name} has non-finite coordinates (point {k}: {a[k].tolist()})")
    if np.any(np.abs(a) > MAX_MAP_M):
        k = int(np.flatnonzero(np.any(np.abs(a) > MAX_MAP_M, axis=1))[0])
        raise LaneMapError(f"lane {lane_id!r}: {name} point {k} {a[k].tolist()} is beyond +-{MAX_MAP_M:g} m "
                           "(wrong units or a corrupt file?)")
    # drop consecutive duplicates (common in OSM-derived maps)
    keep = np.ones(len(a), bool)
    keep[1:] = np.any(np.abs(np.diff(a, axis=0)) > 1e-9, axis=1)
    notes = []
    if not keep.all():
        n = int((~keep).sum())
        notes.append(f"{name}: {n} repeated point{'s' if n > 1 else ''} removed")
    orig = np.flatnonzero(keep)
    a = a[keep]
    if a.shape[0] < 2:
        raise LaneDefect(f"its {name} has zero length")
    return a, orig, notes


def _pt(p) -> list[float]:
    """A point for a message (millimetres)."""
    return [round(float(v), 3) for v in p]


def _first_fold(b: np.ndarray):
    """The first place where the bound ``b`` folds back on itself: (segment before, segment after) among
    the segments longer than 0.1 m that turn by more than 150 degrees, else None."""
    seg = np.diff(b, axis=0)
    slen = np.hypot(seg[:, 0], seg[:, 1])
    use = np.flatnonzero(slen > 0.1)              # tiny segments are noise, their direction means nothing
    if use.size < 2:
        return None
    u = seg[use] / slen[use, None]
    turn = np.einsum("ij,ij->i", u[:-1], u[1:])
    bad = turn < math.cos(math.radians(150))
    if not bad.any():
        return None
    j = int(np.argmax(bad))
    return int(use[j]), int(use[j + 1]), float(min(slen[use[j]], slen[use[j + 1]]))


def _repair_folds(name: str, b: np.ndarray, orig: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Remove the tips of folds shallower than FOLD_REPAIR_M (the points between the segment going
    forward and the one coming back); LaneDefect for a deeper fold."""
    notes = []
    for _ in range(len(b)):
        fold = _first_fold(b)
        if fold is None:
            break
        s_in, s_out, depth = fold
        k = s_out                                  # the point the bound turns back at (as reported before)
        if depth >= FOLD_REPAIR_M:
            raise LaneDefect(f"its {name} folds back on itself at point {int(orig[k])} {_pt(b[k])} "
                             f"(by {depth:.2f} m; at most {FOLD_REPAIR_M:g} m are repaired)")
        tip = np.arange(s_in + 1, s_out + 1)       # the fold's tip: the end of s_in up to the start of s_out
        notes.append(f"{name}: a {depth:.2f} m fold-back at point {int(orig[k])} {_pt(b[k])} removed "
                     f"({tip.size} point{'s' if tip.size > 1 else ''})")
        b = np.delete(b, tip, axis=0)
        orig = np.delete(orig, tip)
    else:
        fold = _first_fold(b)
        if fold is not None:
            raise LaneDefect(f"its {name} folds back on itself at point {int(orig[fold[1]])}")
    if len(b) < 2:
        raise LaneDefect(f"its {name} has zero length once its fold-backs are removed")
    return b, notes


def _resample_pair(left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Give both bounds the same number of points, paired by normalised arc length."""
    if len(left) == len(right):
        return left, right

    def frac(p):
        d = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
        return d / d[-1]

    fl, fr = frac(left), frac(right)
    f = np.unique(np.r_[fl, fr])

    def at(p, fp):
        return np.c_[np.interp(f, fp, p[:, 0]), np.interp(f, fp, p[:, 1])]

    return at(left, fl), at(right, fr)


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def _first_crossing(poly: np.ndarray, tol: float = CROSSING_TOL_M, block: int = 256):
    """The first pair (i, j) of non-adjacent edges of the closed polygon ``poly`` (n, 2) that properly
    cross (each edge's ends more than ``tol`` on either side of the other), else None."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    e = b - a
    ln = np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-12)
    n = len(a)
    for start in range(0, n, block):
        i = np.arange(start, min(n, start + block))[:, None]
        j = np.arange(n)[None, :]

        def side(k, pt):   # signed distance of points pt (from edges j) to edge k
            return _cross(e[k, 0], e[k, 1], pt[..., 0] - a[k, 0], pt[..., 1] - a[k, 1]) / ln[k]

        d1 = side(i, a[j])
        d2 = side(i, b[j])
        d3 = side(j, a[i])
        d4 = side(j, b[i])
        proper = (((d1 > tol) & (d2 < -tol)) | ((d1 < -tol) & (d2 > tol))) & \
                 (((d3 > tol) & (d4 < -tol)) | ((d3 < -tol) & (d4 > tol)))
        gap = np.abs(i - j)
        proper &= (j > i) & (gap > 1) & (gap < n - 1)
        hit = np.argwhere(proper)
        if hit.size:
            return int(i[hit[0, 0], 0]), int(hit[0, 1])
    return None


def _check_lane_outline(left: np.ndarray, right: np.ndarray) -> None:
    """Degenerate lane geometry that the quads would silently turn into wrong answers (LaneDefect); the
    bounds are already free of repeated points and fold-backs (_polyline, _repair_folds)."""
    outline = np.concatenate([left, right[::-1]])
    hit = _first_crossing(outline)
    if hit is not None:
        nl_pts = len(left)
        def where(k):
            return f"left bound segment {k}" if k < nl_pts - 1 else (
                f"right bound segment {len(outline) - 2 - k}" if nl_pts - 1 < k < len(outline) - 1 else "its end")
        raise LaneDefect(f"the lane outline intersects itself ({where(hit[0])} crosses {where(hit[1])}): bounds "
                         "crossing each other or a bound folding back")
    # what the quads need: a width, the left bound on the left, a length
    lp, rp = _resample_pair(left, right)
    centre = 0.5 * (lp + rp)
    clen = np.hypot(*np.diff(centre, axis=0).T)
    if np.all(np.hypot(*(lp - rp).T) < 0.1):
        raise LaneDefect("left and right bounds coincide (width < 0.1 m)")
    d = np.diff(centre, axis=0)
    side = _cross(d[:, 0], d[:, 1], (lp - centre)[:-1, 0], (lp - centre)[:-1, 1])
    if np.sum(side) < 0:
        raise LaneDefect("the left bound lies to the right of the driving direction (bounds swapped or polyline "
                         "reversed)")
    if not np.any(clen >= 1e-6):
        raise LaneDefect("zero length (its centre line is shorter than 1 um)")


def _lane_geometry(lane_id: str, left_in, right_in) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """A lane's bounds, repaired where they can be (and the notes of what changed); LaneDefect when the
    lane cannot be used, LaneMapError when the file is wrong."""
    left, lo, notes = _polyline("left bound", left_in, lane_id)
    right, ro, more = _polyline("right bound", right_in, lane_id)
    notes += more
    dl, dr = left[-1] - left[0], right[-1] - right[0]
    nl, nr = np.hypot(*dl), np.hypot(*dr)
    if nl > 1e-6 and nr > 1e-6 and float(dl @ dr) < -0.5 * nl * nr:   # a reversed bound is not to be repaired
        raise LaneDefect("its left and right bounds run in opposite directions (one of them is reversed)")
    left, more = _repair_folds("left bound", left, lo)
    notes += more
    right, more = _repair_folds("right bound", right, ro)
    notes += more
    _check_lane_outline(left, right)
    return left, right, notes


def _to_polyline(p: np.ndarray, q: np.ndarray, block: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point of ``p`` to the polyline ``q``, and whether its foot lies within ``q``
    (not before its start or after its end)."""
    a, e = q[:-1], np.diff(q, axis=0)
    l2 = np.maximum(np.einsum("ij,ij->i", e, e), 1e-18)
    dist = np.empty(len(p))
    inside = np.empty(len(p), bool)
    for s in range(0, len(p), block):
        pts = p[s:s + block]
        t = np.einsum("pij,ij->pi", pts[:, None, :] - a[None], e) / l2[None]
        foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * e[None]
        d = np.hypot(*(pts[:, None, :] - foot).transpose(2, 0, 1))
        k = np.argmin(d, axis=1)
        r = np.arange(len(pts))
        dist[s:s + block] = d[r, k]
        tk = t[r, k]
        inside[s:s + block] = ~(((k == 0) & (tk < -1e-9)) | ((k == len(a) - 1) & (tk > 1 + 1e-9)))
    return dist, inside


def _lines_meet(p: np.ndarray, q: np.ndarray) -> tuple[bool, str]:
    """Do two lane lines run together (the left line of one lane and the right line of its neighbour)?
    Their common stretch (points whose foot lies within the other line) must hold at least 2 points, the
    median distance there be at most NEIGHBOUR_MEET_M and both run the same way."""
    dp, dq = p[-1] - p[0], q[-1] - q[0]
    if float(dp @ dq) <= 0:
        return False, "they run in opposite directions"
    d1, in1 = _to_polyline(p, q)
    d2, in2 = _to_polyline(q, p)
    d = np.r_[d1[in1], d2[in2]]
    if d.size < 2:
        return False, "they have no common stretch"
    med = float(np.median(d))
    if med > NEIGHBOUR_MEET_M:
        return False, f"they lie {med:.2f} m apart"
    return True, f"{med:.2f} m apart"


class LaneMap:
    """Lanes plus a grid index of their quads; see the module docstring for the queries."""

    def __init__(self, lanes: list[Lane], frame_id: str = "map", name: str = "",
                 cell_size: float = 25.0, tolerance: float = 0.5,
                 source_repairs: dict[str, list[str]] | None = None, source_dropped: list | None = None):
        """``source_repairs`` / ``source_dropped``: what the reader of a file already changed per lane /
        left out (merged into `repairs` / `dropped`). Raises LaneMapError for a file that is not a lane
        map or keeps no lane; see the module docstring for what is repaired and what is left out."""
        if not lanes:
            raise LaneMapError("a lane map needs at least one lane")
        if len(lanes) > MAX_LANES:
            raise LaneMapError(f"{len(lanes)} lanes: more than the {MAX_LANES} a lane map may hold here (its lane "
                               f"relations take lanes x lanes bytes)")
        self.frame_id = str(frame_id)
        self.name = str(name)
        self.tolerance = float(tolerance)
        ids = [str(l.lane_id) for l in lanes]
        if len(set(ids)) != len(ids):
            dup = sorted({i for i in ids if ids.count(i) > 1})
            raise LaneMapError(f"repeated lane ids: {dup}")
        given = set(ids)
        for lane, lid in zip(lanes, ids):       # links to lanes the file does not have: a broken file
            for ref_name in ("left_neighbour", "right_neighbour"):
                ref = getattr(lane, ref_name)
                if ref is not None and str(ref) not in given:
                    raise LaneMapError(f"lane {lid!r}: {ref_name} {ref!r} is not a lane of the map")
                if ref is not None and str(ref) == lid:
                    raise LaneMapError(f"lane {lid!r}: {ref_name} is the lane itself")
            for ref in list(lane.successors) + list(lane.predecessors):
                if str(ref) not in given:
                    raise LaneMapError(f"lane {lid!r}: successor/predecessor {ref!r} is not a lane of the map")
        notes = {lid: list((source_repairs or {}).get(lid, [])) for lid in ids}
        self.dropped: list[MapNote] = [d if isinstance(d, MapNote) else MapNote("", str(d))
                                       for d in (source_dropped or [])]
        kept: list[Lane] = []
        for lane, lid in zip(lanes, ids):
            try:
                left, right, fixed = _lane_geometry(lid, lane.left, lane.right)
            except LaneDefect as exc:
                self.dropped.append(MapNote(lid, f"left out: {'; '.join([str(exc)] + notes[lid])}"))
                continue
            notes[lid] += fixed
            kept.append(Lane(lid, left, right,
                             None if lane.left_neighbour is None else str(lane.left_neighbour),
                             None if lane.right_neighbour is None else str(lane.right_neighbour),
                             [str(x) for x in lane.successors], [str(x) for x in lane.predecessors]))
        if not kept:
            first = sorted(self.dropped, key=lambda d: d.lane_id == "")     # the lanes' own reasons first
            shown = "; ".join(str(d) for d in first[:5])
            more = f" (and {len(self.dropped) - 5} more)" if len(self.dropped) > 5 else ""
            raise LaneMapError(f"no usable lane: all {len(lanes)} lanes have defects: {shown}{more}")
        self.index = {l.lane_id: i for i, l in enumerate(kept)}
        self.lanes = kept
        self._link_repairs(notes)
        self.repairs: list[MapNote] = [MapNote(lid, "repaired: " + "; ".join(notes[lid]))
                                       for lid in ids if lid in self.index and notes[lid]]
        self._build_quads()
        self._build_grid(float(cell_size))
        self._build_relations()

    def _link_repairs(self, notes: dict[str, list[str]]) -> None:
        """Links to lanes left out are removed; a neighbour link given on one side only is completed when
        the two lane lines meet (NEIGHBOUR_MEET_M), else kept one-sided."""
        idx = self.index
        for lane in self.lanes:
            for ref_name, what in (("left_neighbour", "left neighbour"), ("right_neighbour", "right neighbour")):
                ref = getattr(lane, ref_name)
                if ref is not None and ref not in idx:
                    notes[lane.lane_id].append(f"{what} {ref!r} removed (that lane is left out)")
                    setattr(lane, ref_name, None)
            for attr, what in (("successors", "successor"), ("predecessors", "predecessor")):
                refs = getattr(lane, attr)
                gone = [r for r in refs if r not in idx]
                if gone:
                    notes[lane.lane_id].append(f"{what}{'s' if len(gone) > 1 else ''} {', '.join(map(repr, gone))} "
                                               "removed (left out)")
                    setattr(lane, attr, [r for r in refs if r in idx])
        for lane in self.lanes:   # neighbour links are often given on one side only
            for ref_name, back_name, mine, theirs, side, other in (
                    ("left_neighbour", "right_neighbour", "left", "right", "left", "right"),
                    ("right_neighbour", "left_neighbour", "right", "left", "right", "left")):
                ref = getattr(lane, ref_name)
                if ref is None:
                    continue
                nb = self.lanes[idx[ref]]
                back = getattr(nb, back_name)
                if back is not None:
                    continue          # linked back (or to another lane: kept as given)
                ok, how = _lines_meet(getattr(lane, mine), getattr(nb, theirs))
                if ok:
                    setattr(nb, back_name, lane.lane_id)
                    notes[ref].append(f"{other} neighbour {lane.lane_id!r} added (that lane names this one as its "
                                      f"{side} neighbour; their lines meet, {how})")
                else:
                    notes[lane.lane_id].append(f"{side} neighbour {ref!r} does not name this lane as its {other} "
                                               f"neighbour and their lines do not meet ({how}): the link stays "
                                               "one-sided")

    # ------------------------------------------------------------------ construction
    def _build_quads(self) -> None:
        L0, L1, R0, R1, lane_of, s0, seg_len = [], [], [], [], [], [], []
        for li, lane in enumerate(self.lanes):      # the lanes' geometry is checked (_lane_geometry)
            left, right = _resample_pair(lane.left, lane.right)
            centre = 0.5 * (left + right)
            clen = np.hypot(*np.diff(centre, axis=0).T)
            cum = np.r_[0.0, np.cumsum(clen)]
            for i in range(len(left) - 1):
                if clen[i] < 1e-6:
                    continue
                L0.append(left[i]); L1.append(left[i + 1]); R0.append(right[i]); R1.append(right[i + 1])
                lane_of.append(li); s0.append(cum[i]); seg_len.append(clen[i])
        if not L0:
            raise LaneMapError("the lane map has no usable geometry")
        self.q_l0 = np.array(L0); self.q_l1 = np.array(L1)
        self.q_r0 = np.array(R0); self.q_r1 = np.array(R1)
        self.q_lane = np.array(lane_of, dtype=np.int64)
        self.q_s0 = np.array(s0); self.q_len = np.array(seg_len)
        c0 = 0.5 * (self.q_l0 + self.q_r0)
        c1 = 0.5 * (self.q_l1 + self.q_r1)
        self.q_c0 = c0
        self.q_dir = np.arctan2(c1[:, 1] - c0[:, 1], c1[:, 0] - c0[:, 0])
        # the four edges (CCW: R0->R1->L1->L0->R0) of every quad as one table (Q, 4, [a_x a_y e_x e_y |e|]):
        # start point, edge vector and length; one gather per query point in locate
        def edge(a, b):
            e = b - a
            return np.column_stack([a, e, np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-9)])
        self._edge_tab = np.stack([edge(self.q_r0, self.q_r1), edge(self.q_r1, self.q_l1),
                                   edge(self.q_l1, self.q_l0), edge(self.q_l0, self.q_r0)], axis=1)
        self.q_cos, self.q_sin = np.cos(self.q_dir), np.sin(self.q_dir)

    def _build_grid(self, cell: float) -> None:
        pts = np.stack([self.q_l0, self.q_l1, self.q_r0, self.q_r1], axis=1)  # (Q,4,2)
        lo = pts.min(axis=1) - self.tolerance - 1e-6
        hi = pts.max(axis=1) + self.tolerance + 1e-6
        self._origin = lo.min(axis=0)
        self._cell = cell
        ij_lo = np.floor((lo - self._origin) / cell).astype(np.int64)
        ij_hi = np.floor((hi - self._origin) / cell).astype(np.int64)
        self._shape = (int(ij_hi[:, 0].max()) + 1, int(ij_hi[:, 1].max()) + 1)
        per_quad = (ij_hi - ij_lo + 1).prod(axis=1)
        if per_quad.sum() > MAX_GRID_CELLS:
            q = int(np.argmax(per_quad))
            raise LaneMapError(f"lane {self.lanes[self.q_lane[q]].lane_id!r}: a segment spans {int(per_quad[q])} "
                               f"grid cells of {cell:g} m (the whole map {int(per_quad.sum())}, at most "
                               f"{MAX_GRID_CELLS}); split long diagonal segments into shorter ones")
        cells: dict[int, list[int]] = {}
        for q in range(len(pts)):
            for ix in range(ij_lo[q, 0], ij_hi[q, 0] + 1):
                for iy in range(ij_lo[q, 1], ij_hi[q, 1] + 1):
                    cells.setdefault(ix * self._shape[1] + iy, []).append(q)
        kmax = max(len(v) for v in cells.values())
        self._cell_keys = np.array(sorted(cells), dtype=np.int64)
        table = np.full((len(self._cell_keys) + 1, kmax), -1, dtype=np.int64)  # last row: empty cell
        for r, key in enumerate(self._cell_keys):
            table[r, :len(cells[key])] = cells[key]
        self._cell_table = table

    def _build_relations(self) -> None:
        n = len(self.lanes)
        idx = self.index
        succ = [{idx[s] for s in l.successors} for l in self.lanes]
        pred = [{idx[p] for p in l.predecessors} for l in self.lanes]
        # successor links are often given on one side only: make them symmetric
        for a in range(n):
            for b in list(succ[a]):
                pred[b].add(a)
            for b in list(pred[a]):
                succ[b].add(a)
        # (one-sided neighbour links are completed in _link_repairs, where the geometry agrees)
        left = [idx.get(l.left_neighbour) if l.left_neighbour else None for l in self.lanes]
        right = [idx.get(l.right_neighbour) if l.right_neighbour else None for l in self.lanes]
        self.left_index = np.array([-1 if v is None else v for v in left], dtype=np.int64)
        self.right_index = np.array([-1 if v is None else v for v in right], dtype=np.int64)
        rel = np.zeros((n, n), dtype=np.int8)
        length = np.bincount(self.q_lane, weights=self.q_len, minlength=n)    # centre line of each lane [m]

        def reach(a: int, links: list) -> set:
            """The lanes reached from a through ``links`` only (successors, or predecessors) with at most
            ALONG_M of other lanes in between (the nearest way first)."""
            out: set = set()
            heap = [(0.0, b) for b in sorted(links[a])]
            heapq.heapify(heap)
            while heap:
                gap, b = heapq.heappop(heap)
                if b in out:
                    continue
                out.add(b)
                gap_b = gap + float(length[b])
                if gap_b <= ALONG_M:
                    for c in links[b]:
                        if c not in out:
                            heapq.heappush(heap, (gap_b, c))
            return out

        # the same lane: a successor chain either way (merges and diverges included)
        for a in range(n):
            for b in {a} | reach(a, succ) | reach(a, pred):
                rel[a, b] = REL_SAME
        # the sides: through a successor or predecessor (the rule of one-lanelet lanes) or through a chain of
        # lanelets that neither merge nor diverge (a lane's pieces); a chain through a merge or a diverge would
        # carry one branch's neighbours over to the other branch
        near = [{a} | succ[a] | pred[a] for a in range(n)]
        on_s = [set(b for b in succ[a] if len(succ[a]) == 1 and len(pred[b]) == 1) for a in range(n)]
        on_p = [set(b for b in pred[a] if len(pred[a]) == 1 and len(succ[b]) == 1) for a in range(n)]
        chain = [{a} | reach(a, on_s) | reach(a, on_p) for a in range(n)]
        for a in range(n):
            for side, code in ((left, REL_LEFT), (right, REL_RIGHT)):
                targets = set()
                for x in near[a]:
                    if side[x] is not None:
                        targets |= near[side[x]]
                for x in chain[a]:
                    if side[x] is not None:
                        targets |= chain[side[x]]
                for b in targets:
                    if rel[a, b] == REL_OTHER:
                        rel[a, b] = code
        self.relation_matrix = rel
        self.has_left = (rel == REL_LEFT).any(axis=1)
        self.has_right = (rel == REL_RIGHT).any(axis=1)

    # ------------------------------------------------------------------ queries
    def lane_ids(self, lane_index: np.ndarray) -> list[str]:
        return ["" if i < 0 else self.lanes[i].lane_id for i in np.asarray(lane_index).ravel()]

    def relation(self, a: int, b: int) -> int:
        """REL_SAME / REL_LEFT / REL_RIGHT / REL_OTHER of lane b as seen from lane a."""
        if a < 0 or b < 0:
            return REL_OTHER
        return int(self.relation_matrix[a, b])

    def locate(self, x, y, tolerance: float | None = None) -> Location:
        """Lane, signed line offsets, direction and arc length of N points (vectorised; compiled when the
        optional extension _lanes.c is built, the same results to the last bit: test/test_lanes_kernel.py)."""
        x = np.asarray(x, dtype=np.float64).ravel()
        y = np.asarray(y, dtype=np.float64).ravel()
        tol = self.tolerance if tolerance is None else float(tolerance)
        if _lanes is not None and x.size == y.size:
            return self._locate_compiled(x, y, tol)
        return self._locate_numpy(x, y, tol)

    def _kernel_tables(self):
        """The grid, cell and quad tables as _lanes.locate reads them (built once per map)."""
        kt = self.__dict__.get("_kernel_tabs")
        if kt is None:
            grid = np.array([self._origin[0], self._origin[1], self._cell, self._shape[0], self._shape[1]],
                            dtype=np.float64)
            quads = np.ascontiguousarray(np.stack([self.q_lane.astype(np.float64), self.q_dir, self.q_c0[:, 0],
                                                   self.q_c0[:, 1], self.q_cos, self.q_sin, self.q_s0]))
            kt = self.__dict__["_kernel_tabs"] = (
                grid, np.ascontiguousarray(self._cell_keys, dtype=np.int64),
                np.ascontiguousarray(self._cell_table, dtype=np.int64),
                np.ascontiguousarray(self._edge_tab, dtype=np.float64), quads)
        return kt

    def _locate_compiled(self, x: np.ndarray, y: np.ndarray, tol: float) -> Location:
        n = x.size
        grid, keys, table, edges, quads = self._kernel_tables()
        lane = np.empty(n, dtype=np.int64)
        out = np.empty((4, n))
        _lanes.locate(np.ascontiguousarray(x), np.ascontiguousarray(y), grid, keys, table, edges, quads, tol, lane,
                      out, n, keys.size, table.shape[1], edges.shape[0])
        return Location(lane, out[0], out[1], out[2], out[3])

    def _locate_numpy(self, x: np.ndarray, y: np.ndarray, tol: float) -> Location:
        n = x.size
        lane = np.full(n, -1, dtype=np.int64)
        nan = np.full(n, np.nan)
        out = Location(lane, nan.copy(), nan.copy(), nan.copy(), nan.copy())
        if n == 0:
            return out
        # points beyond MAX_QUERY_M are off any map (and would overflow the integer grid index)
        finite = np.isfinite(x) & np.isfinite(y) & (np.abs(x) < MAX_QUERY_M) & (np.abs(y) < MAX_QUERY_M)
        x = np.where(finite, x, np.nan)
        y = np.where(finite, y, np.nan)
        ix = np.floor((np.where(finite, x, 0.0) - self._origin[0]) / self._cell).astype(np.int64)
        iy = np.floor((np.where(finite, y, 0.0) - self._origin[1]) / self._cell).astype(np.int64)
        inside_grid = finite & (ix >= 0) & (iy >= 0) & (ix < self._shape[0]) & (iy < self._shape[1])
        key = ix * self._shape[1] + iy
        pos = np.searchsorted(self._cell_keys, key)
        pos = np.clip(pos, 0, len(self._cell_keys) - 1)
        hit = inside_grid & (self._cell_keys[pos] == key)
        row = np.where(hit, pos, len(self._cell_keys))         # empty row for misses
        cand = self._cell_table[row]                            # (N, K)
        valid = cand >= 0
        q = np.where(valid, cand, 0)
        px = x[:, None, None]
        py = y[:, None, None]
        # signed distances to the four edges (positive inside; NaN for the points off the grid): (N, K, 4)
        et = self._edge_tab.take(q, axis=0)                    # (N, K, 4, 5)
        with np.errstate(invalid="ignore"):
            dist = _cross(et[..., 2], et[..., 3], px - et[..., 0], py - et[..., 1]) / et[..., 4]
        d_right, d_left = dist[..., 0], dist[..., 2]
        outside = np.maximum(-dist, 0.0).max(axis=2)
        outside = np.where(valid, outside, np.inf)
        centrality = np.minimum(d_left, d_right)
        # rank: smallest outside distance first, then most central
        score = np.where(outside <= 1e-9, -centrality, 1e6 + outside)
        score = np.where(valid & (outside <= tol), score, np.inf)
        best = np.argmin(score, axis=1)
        rows = np.arange(n)
        ok = np.isfinite(score[rows, best])
        qb = q[rows, best]
        lane[ok] = self.q_lane[qb[ok]]
        out.d1[ok] = d_left[rows, best][ok]
        out.d2[ok] = d_right[rows, best][ok]
        out.direction[ok] = self.q_dir[qb[ok]]
        c0 = self.q_c0[qb]
        along = (x - c0[:, 0]) * self.q_cos[qb] + (y - c0[:, 1]) * self.q_sin[qb]
        out.s[ok] = (self.q_s0[qb] + along)[ok]
        return out

    # ------------------------------------------------------------------ (de)serialisation
    def to_dict(self) -> dict:
        return {
            "format": LANE_MAP_FORMAT,
            "version": LANE_MAP_VERSION,
            "name": self.name,
            "frame_id": self.frame_id,
            "lanes": [
                {
                    "id": l.lane_id,
                    "left_bound": l.left.tolist(),
                    "right_bound": l.right.tolist(),
                    "left": l.left_neighbour,
                    "right": l.right_neighbour,
                    "successors": list(l.successors),
                    "predecessors": list(l.predecessors),
                }
                for l in self.lanes
            ],
        }

    def to_yaml(self, path: str | Path) -> None:
        import yaml

        class _Flow(list):
            pass

        def flow_repr(dumper, data):
            return dumper.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True)

        yaml.add_representer(_Flow, flow_repr, Dumper=yaml.SafeDumper)
        d = self.to_dict()
        for lane in d["lanes"]:
            lane["left_bound"] = [_Flow(p) for p in lane["left_bound"]]
            lane["right_bound"] = [_Flow(p) for p in lane["right_bound"]]
            lane["successors"] = _Flow(lane["successors"])
            lane["predecessors"] = _Flow(lane["predecessors"])
        header = ("# driving_intention lane map (format driving_intention/lane_map, version 1);\n"
                  "# see config/lanes/README.md for the fields.\n")
        Path(path).write_text(header + yaml.dump(d, sort_keys=False, Dumper=yaml.SafeDumper))

    @classmethod
    def from_dict(cls, d, source: str = "lane map") -> "LaneMap":
        if not isinstance(d, dict):
            raise LaneMapError(f"{source}: expected a mapping at the top level, got {type(d).__name__}")
        fmt = d.get("format")
        if fmt != LANE_MAP_FORMAT:
            raise LaneMapError(f"{source}: 'format' must be {LANE_MAP_FORMAT!r}, got {fmt!r}")
        version = d.get("version")
        if version != LANE_MAP_VERSION:
            raise LaneMapError(f"{source}: unsupported lane map version {version!r} (this build reads {LANE_MAP_VERSION})")
        lanes_in = d.get("lanes")
        if not isinstance(lanes_in, list) or not lanes_in:
            raise LaneMapError(f"{source}: 'lanes' must be a non-empty list")
        lanes = []
        for k, item in enumerate(lanes_in):
            if not isinstance(item, dict):
                raise LaneMapError(f"{source}: lanes[{k}] must be a mapping")
            for req in ("id", "left_bound", "right_bound"):
                if req not in item:
                    raise LaneMapError(f"{source}: lanes[{k}] misses the field {req!r}")
            lid = item["id"]
            if not isinstance(lid, (str, int)) or isinstance(lid, bool) or str(lid) == "":
                raise LaneMapError(f"{source}: lanes[{k}].id must be a non-empty string or integer")
            for opt in ("left", "right"):
                v = item.get(opt)
                if v is not None and (not isinstance(v, (str, int)) or isinstance(v, bool)):
                    raise LaneMapError(f"{source}: lanes[{k}].{opt} must be a lane id or null")
            for opt in ("successors", "predecessors"):
                v = item.get(opt, [])
                if not isinstance(v, list):
                    raise LaneMapError(f"{source}: lanes[{k}].{opt} must be a list of lane ids")
            lanes.append(Lane(str(lid), item["left_bound"], item["right_bound"],
                              None if item.get("left") is None else str(item["left"]),
                              None if item.get("right") is None else str(item["right"]),
                              [str(s) for s in item.get("successors", [])],
                              [str(p) for p in item.get("predecessors", [])]))
        frame = d.get("frame_id", "map")
        if not isinstance(frame, str):
            raise LaneMapError(f"{source}: 'frame_id' must be a string")
        try:
            return cls(lanes, frame_id=frame, name=str(d.get("name", "")))
        except LaneMapError as exc:
            raise LaneMapError(f"{source}: {exc}") from None

    @classmethod
    def load(cls, path: str | Path) -> "LaneMap":
        """Load a lane map file, YAML or JSON in the documented format (a Lanelet2 ``.osm`` map and any
        other kind: lane_maps.load_lane_map)."""
        import yaml

        path = Path(path)
        if not path.is_file():
            raise LaneMapError(f"lane map file not found: {path}")
        if path.suffix.lower() == ".osm":
            raise LaneMapError(f"{path}: a Lanelet2 map; read it with lane_maps.load_lane_map(path, origin)")
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise LaneMapError(f"{path}: cannot read ({exc})") from None
        try:
            d = json.loads(text) if path.suffix.lower() == ".json" else yaml.safe_load(text)
        except (yaml.YAMLError, json.JSONDecodeError) as exc:
            raise LaneMapError(f"{path}: not valid YAML/JSON ({exc})") from None
        except RecursionError:
            raise LaneMapError(f"{path}: not valid YAML/JSON (nested too deeply)") from None
        return cls.from_dict(d, source=str(path))

    def notes(self) -> list[MapNote]:
        """Every repair and every lane left out (one note per lane; what the node logs at start-up)."""
        return list(self.repairs) + list(self.dropped)

    def digest(self) -> str:
        """Short content hash (geometry and topology), to tie models / bags to a map."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]


def ngsim_lane_map(n_lanes: int = 8, width: float = NGSIM_LANE_WIDTH_M, x_min: float = -50.0,
                   x_max: float = 700.0, name: str = "NGSIM US-101, 12 ft lane rule") -> LaneMap:
    """Straight lanes of the NGSIM per-vehicle CSV set in its map frame.

    Map frame of that set (datasets/ngsim_csv.py): x = local_y (along the road), y = -local_x
    (local_x grows to the right of the driving direction). Lane i (1 = leftmost) spans
    local_x in [(i-1) w, i w), i.e. y in (-i w, -(i-1) w].
    """
    lanes = []
    for i in range(1, n_lanes + 1):
        y_left = -(i - 1) * width
        y_right = -i * width
        lanes.append(Lane(str(i), [[x_min, y_left], [x_max, y_left]], [[x_min, y_right], [x_max, y_right]],
                          left_neighbour=str(i - 1) if i > 1 else None,
                          right_neighbour=str(i + 1) if i < n_lanes else None))
    return LaneMap(lanes, frame_id="map", name=name, cell_size=50.0)


def wrap_angle(a):
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi
