"""Lanelet2 maps (``.osm``) as a `LaneMap` (docs/lanelet2.md).

The map is read with the ``lanelet2`` package (PyPI ``lanelet2==1.2.3``, imported only here and only
when a map is read, so the rest of the package works without it) and projected with
``lanelet2.projection.UtmProjector(lanelet2.io.Origin(latitude, longitude))``: the lane map's frame
(``map``) is that projector's local metric frame, x east and y north in metres from the origin.

What is read:

* the lanes: the lanelets a vehicle drives in -- subtype ``road`` or ``highway``, or no subtype but
  ``participant:vehicle=yes`` -- that the German vehicle traffic rules of lanelet2 let a vehicle pass
  (so ``participant:vehicle=no`` leaves a road out). Walkways, crosswalks, bicycle and bus lanes, road
  shoulders, play streets and other subtypes are not lanes here. A two-way lanelet (``one_way=no``) is
  left out (`LaneMap.dropped`): a lane of this map has one driving direction;
* a lane's id is the lanelet's id (as a string); its left / right bound are the lanelet's bounds (x, y;
  the height is dropped);
* left / right neighbours from the routing graph (``lanelet2.routing.RoutingGraph`` with
  ``traffic_rules.create(Locations.Germany, Participants.Vehicle)``): the lanelet a vehicle may change
  to (``left`` / ``right``) or, where the line may not be crossed, the adjacent one (``adjacentLeft`` /
  ``adjacentRight``): a vehicle crossing a solid line still changes lane;
* where the routing graph has no neighbour on a side -- lanelet2 knows one only where two lanelets
  share their whole bound, so lanes split at different places have none -- the lanelet beside it: the
  one of the same direction whose opposite bound runs along this side for the longest stretch, at
  least `ALONGSIDE_MIN_M` m within `ALONGSIDE_M` m (`side_by_side`). With the lane relations of
  lanes.py (successor chains are one lane) the pieces of a lane split elsewhere than its neighbour's
  are all beside it;
* successors / predecessors from the routing graph (``following`` / ``previous``), among the lanes read.

The lanelet2 parser's complaints (a lanelet referencing a missing way, ...) are kept: with the
lanelet's repair note, or with the reason it was left out (a bound without points), or as a note
about the file in `LaneMap.dropped`. The lanes then go through `LaneMap` like every other source:
repairs and lanes left out are listed in `LaneMap.repairs` / `LaneMap.dropped`.

`lane_map_from_lanelet_map` is this reading for any lanelet2 ``LaneletMap`` whose points are in the map
frame: read_lanelet2 and the Autoware readers (maps/autoware.py: map folders, LaneletMapBin) share it.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from .lanes import MAX_MAP_M, Lane, LaneMap, LaneMapError, MapNote

VEHICLE_SUBTYPES = ("road", "highway")
LANELET2_MAX_M = 1e6      # a map point this far from the origin: the origin is not the map's (or a corrupt file)
LANELET2_PIN = "lanelet2==1.2.3"
ALONGSIDE_M = 0.5         # a bound this close to another lanelet's opposite bound runs along it (NEIGHBOUR_MEET_M)
ALONGSIDE_MIN_M = 5.0     # ... for at least this long a stretch: the two lanelets lie side by side
ALONGSIDE_COS = math.cos(math.radians(20.0))   # ... where the two bounds run the same way, within 20 degrees
ALONGSIDE_CELL_M = 50.0   # grid of the search for lanelets side by side


def check_origin(origin) -> tuple[float, float]:
    """(latitude, longitude) as two floats; LaneMapError unless they are 2 finite numbers with the
    latitude in [-90, 90] and the longitude in [-180, 180]."""
    try:
        vals = [float(v) for v in origin]
        bad_type = any(isinstance(v, bool) for v in origin)
    except (TypeError, ValueError):
        vals, bad_type = [], True
    if bad_type or len(vals) != 2 or not all(math.isfinite(v) for v in vals):
        raise LaneMapError(f"a Lanelet2 origin must be 2 finite numbers [latitude, longitude], got {origin!r}")
    lat, lon = vals
    if not -90.0 <= lat <= 90.0:
        raise LaneMapError(f"the Lanelet2 origin's latitude must be in [-90, 90], got {lat!r}")
    if not -180.0 <= lon <= 180.0:
        raise LaneMapError(f"the Lanelet2 origin's longitude must be in [-180, 180], got {lon!r}")
    return lat, lon


def _lanelet2():
    try:
        import lanelet2  # noqa: F401
        from lanelet2 import io, projection, routing, traffic_rules  # noqa: F401
    except ImportError as exc:
        raise LaneMapError(f"reading a Lanelet2 map needs the Python package lanelet2 ({LANELET2_PIN}, in "
                           f"requirements.txt; pip install {LANELET2_PIN}): {exc}") from None
    return lanelet2


def _node_centre(path: Path) -> tuple[float, float] | None:
    """The median latitude / longitude of the map's nodes (the first 20000 in its first 4 MB), if any."""
    try:
        with open(path, "r", errors="replace") as f:
            text = f.read(4_000_000)
    except OSError:
        return None
    lat, lon = [], []
    for tag in re.findall(r"<node\b[^>]*>", text)[:20000]:        # lat / lon in either order, ' or "
        a = re.search(r"""\blat\s*=\s*["']([^"']+)["']""", tag)
        b = re.search(r"""\blon\s*=\s*["']([^"']+)["']""", tag)
        try:
            la, lo = (float(a.group(1)), float(b.group(1))) if a and b else (None, None)
        except ValueError:
            continue
        if la is not None:
            lat.append(la)
            lon.append(lo)
    lat, lon = np.array(lat), np.array(lon)
    if lat.size == 0:
        return None
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        return None
    return float(np.median(lat[ok])), float(np.median(lon[ok]))


def _distance_m(a: tuple[float, float], b: tuple[float, float]) -> float:
    """Great-circle distance (haversine, spherical earth) [m]."""
    la1, lo1, la2, lo2 = map(math.radians, (*a, *b))
    h = math.sin((la2 - la1) / 2) ** 2 + math.cos(la1) * math.cos(la2) * math.sin((lo2 - lo1) / 2) ** 2
    return 2 * 6_371_000.0 * math.asin(min(1.0, math.sqrt(h)))


def _sniff(path: Path) -> None:
    """A clear message for what is not an OSM XML file at all (before lanelet2's own)."""
    try:
        with open(path, "rb") as f:
            head = f.read(65536)
    except OSError as exc:
        raise LaneMapError(f"{path}: cannot read ({exc})") from None
    text = head.decode("utf-8", errors="replace").lstrip("\ufeff \t\r\n")
    if not text.startswith("<") or b"<osm" not in head:
        raise LaneMapError(f"{path}: not a Lanelet2 map (an OSM XML file with an <osm> element)")


def is_vehicle_lanelet(attributes) -> bool:
    """The lanelets read as lanes (module docstring), from their tags."""
    sub = attributes["subtype"] if "subtype" in attributes else None
    vehicle = attributes["participant:vehicle"] if "participant:vehicle" in attributes else None
    if vehicle == "no":
        return False
    return sub in VEHICLE_SUBTYPES or (sub is None and vehicle == "yes")


def _parser_notes(errors) -> tuple[dict[str, list[str]], list[str]]:
    """lanelet2's parse errors, by the id of the primitive they name (and those that name none)."""
    by_id: dict[str, list[str]] = {}
    other = []
    for line in errors or []:
        text = " ".join(str(line).split()).lstrip("- ").strip()
        if not text or text.lower().startswith("errors ocurred") or text.lower().startswith("errors occurred"):
            continue
        m = re.search(r"primitive (?:with id )?(-?\d+)", text)
        if m:
            by_id.setdefault(m.group(1), []).append(f"Lanelet2 parser: {text}")
        else:
            other.append(f"Lanelet2 parser: {text}")
    return by_id, other


def _xy(linestring) -> np.ndarray:
    pts = [(p.x, p.y) for p in linestring]
    return np.array(pts, dtype=np.float64).reshape(-1, 2)


def read_lanelet2(path: str | Path, origin, name: str | None = None, frame_id: str = "map") -> LaneMap:
    """The vehicle lanes of the Lanelet2 map ``path`` in the local metric frame of the UTM projector at
    ``origin`` = (latitude, longitude); LaneMapError for a file that is not a Lanelet2 map, a missing or
    invalid origin, a map without vehicle lanelets (or none usable), or points beyond LANELET2_MAX_M."""
    path = Path(path)
    if not path.is_file():
        raise LaneMapError(f"lane map file not found: {path}")
    _sniff(path)
    centre = _node_centre(path)
    near = "" if centre is None else f" (its nodes lie around latitude {centre[0]:.5f}, longitude {centre[1]:.5f})"
    if origin is None:
        raise LaneMapError(f"{path} is a Lanelet2 map: it needs the origin of its projection, [latitude, "
                           f"longitude] (node parameter lanelet2_origin, lanemap --origin){near}")
    try:
        lat, lon = check_origin(origin)
    except LaneMapError as exc:
        raise LaneMapError(f"{path}: {exc}") from None
    if centre is not None and _distance_m((lat, lon), centre) > LANELET2_MAX_M:
        raise LaneMapError(f"{path}: the map lies {_distance_m((lat, lon), centre) / 1000:.0f} km from the origin "
                           f"({lat:g}, {lon:g}){near}: is that the map's origin?")
    _lanelet2()
    from lanelet2 import io, projection

    projector = projection.UtmProjector(io.Origin(lat, lon))
    try:
        lmap, errors = io.loadRobust(str(path), projector)
    except RuntimeError as exc:
        raise LaneMapError(f"{path}: not a readable Lanelet2 map ({' '.join(str(exc).split())})") from None
    return lane_map_from_lanelet_map(lmap, name if name is not None else f"Lanelet2 {path.stem}", frame_id, errors,
                                     where=str(path), no_lanelets=" (an OSM file, but not a Lanelet2 map?)",
                                     max_m=(LANELET2_MAX_M, f"origin ({lat:g}, {lon:g})"))


# ====================================================================== a lanelet2 LaneletMap -> LaneMap
def _signed_side(line: np.ndarray, p: np.ndarray) -> float:
    """> 0 when the point ``p`` lies left of the polyline ``line`` (at its nearest segment), < 0 right."""
    a, b = line[:-1], line[1:]
    ab = b - a
    with np.errstate(all="ignore"):                    # absurd coordinates: LaneMap refuses them later
        ll = np.einsum("ij,ij->i", ab, ab)
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(ll > 0, ll, 1.0), 0.0, 1.0)
        near = a + t[:, None] * ab
        d = np.hypot(*(p - near).T)
        k = int(np.argmin(np.where(np.isnan(d), np.inf, d)))
        return float(ab[k, 0] * (p[1] - a[k, 1]) - ab[k, 1] * (p[0] - a[k, 0]))


def _middle(line: np.ndarray) -> np.ndarray:
    return line[len(line) // 2] if len(line) > 2 else 0.5 * (line[0] + line[-1])


def align_bounds(ll, left: np.ndarray, right: np.ndarray) -> None:
    """Orient the bounds the way the lanelet goes (the right bound's middle point right of the left
    bound, the left bound's left of the right one; inverting a bound where not). lanelet2's parser does
    this when it reads a map, but with the coordinates it had then: for a Local map (lat / lon absent or
    of another frame) those say nothing, so Autoware's loader aligns again once the local coordinates
    are in, and so do the Autoware readers. A bound drawn against the lanelet is not a defect of the map."""
    if len(left) >= 2 and len(right) >= 1 and _signed_side(left, _middle(right)) >= 0:
        ll.leftBound = ll.leftBound.invert()
        left = left[::-1]
    if len(right) >= 2 and len(left) >= 1 and _signed_side(right, _middle(left)) <= 0:
        ll.rightBound = ll.rightBound.invert()


def _pieces(b: np.ndarray, step: float = 1.0, most: int = 20_000) -> np.ndarray:
    """The polyline ``b`` with points added so that no piece is longer than ``step`` (or, on a bound longer
    than ``most`` steps, than its length / ``most``)."""
    seg = np.diff(b, axis=0)
    slen = np.hypot(seg[:, 0], seg[:, 1])
    step = max(step, float(slen.sum()) / most)
    n = np.maximum(1, np.ceil(slen / step).astype(np.int64))
    idx = np.repeat(np.arange(len(seg)), n)
    frac = (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)) / np.repeat(n, n)
    return np.concatenate([b[idx] + seg[idx] * frac[:, None], b[-1:]])


def _nearest(p: np.ndarray, q: np.ndarray, block: int = 256):
    """For each point of ``p``: its distance to the polyline ``q``, whether its foot lies within ``q``, and
    the unit direction of ``q``'s segment nearest to it."""
    a, e = q[:-1], np.diff(q, axis=0)
    l2 = np.maximum(np.einsum("ij,ij->i", e, e), 1e-18)
    u = e / np.sqrt(l2)[:, None]
    dist = np.empty(len(p))
    inside = np.empty(len(p), bool)
    direction = np.empty((len(p), 2))
    block = max(1, min(block, 1_000_000 // max(1, len(a))))          # (points x segments per block)
    for s0 in range(0, len(p), block):
        pts = p[s0:s0 + block]
        t = np.einsum("pij,ij->pi", pts[:, None, :] - a[None], e) / l2[None]
        foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * e[None]
        d = np.hypot(*(pts[:, None, :] - foot).transpose(2, 0, 1))
        k = np.argmin(d, axis=1)
        r = np.arange(len(pts))
        dist[s0:s0 + block] = d[r, k]
        tk = t[r, k]
        inside[s0:s0 + block] = ~(((k == 0) & (tk < -1e-9)) | ((k == len(a) - 1) & (tk > 1 + 1e-9)))
        direction[s0:s0 + block] = u[k]
    return dist, inside, direction


def alongside_m(p: np.ndarray, q: np.ndarray) -> tuple[float, float]:
    """How much of the bound ``p`` [m] runs along the bound ``q`` -- its pieces (of at most 1 m) whose ends
    both lie within ALONGSIDE_M of ``q`` (and beside it, not beyond its ends) where ``q`` runs the same way
    -- and where along ``p`` the first of them begins [m] (inf: none)."""
    if len(p) < 2 or len(q) < 2:
        return 0.0, math.inf
    d = _pieces(p)
    dist, inside, direction = _nearest(d, q)
    near = (dist <= ALONGSIDE_M) & inside
    seg = np.diff(d, axis=0)
    slen = np.hypot(seg[:, 0], seg[:, 1])
    same_way = np.einsum("ij,ij->i", seg, direction[:-1]) >= ALONGSIDE_COS * slen
    run = near[:-1] & near[1:] & same_way
    if not run.any():
        return 0.0, math.inf
    return float(slen[run].sum()), float(slen[:int(np.argmax(run))].sum())


def side_by_side(bounds: dict, need: list) -> dict:
    """The lanelet beside each side that needs a neighbour: ``bounds`` is lanelet id -> (left, right) arrays
    in the map frame, ``need`` a list of (id, "left" / "right"). For (a, "left"): the lanelet b (not a)
    whose right bound runs along a's left bound for the longest stretch (`alongside_m`, at least
    ALONGSIDE_MIN_M; on a tie to the centimetre the one beside a's earlier part, then the smaller id);
    likewise on the right. Returns {(id, side): neighbour id}."""
    cell = ALONGSIDE_CELL_M
    grid: dict = {"left": {}, "right": {}}

    def cells(b):
        lo = np.floor((b.min(axis=0) - ALONGSIDE_M) / cell).astype(np.int64)
        hi = np.floor((b.max(axis=0) + ALONGSIDE_M) / cell).astype(np.int64)
        if np.prod(hi - lo + 1) > 10_000:            # an absurdly long straight bound: no search (LaneMap judges it)
            return []
        return [(i, j) for i in range(lo[0], hi[0] + 1) for j in range(lo[1], hi[1] + 1)]

    usable = {k: v for k, v in bounds.items()       # (absurd coordinates: LaneMap refuses the map or the lane)
              if all(len(b) >= 2 and np.all(np.isfinite(b)) and np.all(np.abs(b) <= MAX_MAP_M) for b in v)}
    box = {}                                        # (lanelet, side) -> the bound's box, grown by ALONGSIDE_M
    for lid, (left, right) in usable.items():
        for side, b in (("left", left), ("right", right)):
            (x0, y0), (x1, y1) = b.min(axis=0) - ALONGSIDE_M, b.max(axis=0) + ALONGSIDE_M
            box[lid, side] = (float(x0), float(y0), float(x1), float(y1))
            for c in cells(b):
                grid[side].setdefault(c, set()).add(lid)
    out = {}
    for lid, side in need:
        if lid not in usable:
            continue
        mine = usable[lid][0 if side == "left" else 1]
        other = "right" if side == "left" else "left"
        cand = set()
        for c in cells(mine):
            cand |= grid[other].get(c, set())
        cand.discard(lid)
        x0, y0, x1, y1 = box[lid, side]
        best, best_key = None, None
        for b in sorted(cand):
            bx0, by0, bx1, by1 = box[b, other]
            if bx0 > x1 or by0 > y1 or x0 > bx1 or y0 > by1:        # the two bounds' boxes do not meet
                continue
            m, at = alongside_m(mine, usable[b][1 if side == "left" else 0])
            key = (round(m, 2), -at)
            if m >= ALONGSIDE_MIN_M and (best_key is None or key > best_key):
                best, best_key = b, key
        if best is not None:
            out[(lid, side)] = best
    return out


def lane_map_from_lanelet_map(lmap, name: str, frame_id: str = "map", errors=None, point_issues: dict | None = None,
                              notes: list | None = None, align: bool = False, where: str | None = None,
                              no_lanelets: str = "", max_m: tuple | None = None) -> LaneMap:
    """The vehicle lanes of a lanelet2 ``LaneletMap`` whose points are in the map frame (module docstring:
    which lanelets, their neighbours and successors), as a LaneMap named ``name``.

    ``errors``: lanelet2's parser messages; ``point_issues``: point id -> why it has no coordinates (NaN;
    its lanes are left out with the reason); ``notes``: notes about the file; ``align``: orient the bounds
    in the map frame first (`align_bounds`); ``where``: what the messages name (default ``name``);
    ``no_lanelets``: added to the message of a map without lanelets; ``max_m``: (limit, what it is measured
    from): a lanelet farther than that is a LaneMapError."""
    _lanelet2()
    from lanelet2 import routing, traffic_rules
    from lanelet2.core import createSubmapFromLanelets

    where = name if where is None else where
    by_id, other = _parser_notes(errors or [])
    point_issues = point_issues or {}
    rules = traffic_rules.create(traffic_rules.Locations.Germany, traffic_rules.Participants.Vehicle)
    lanelets = list(lmap.laneletLayer)
    if not lanelets:
        raise LaneMapError(f"{where}: no lanelets{no_lanelets}" + (f"; {other[0]}" if other else ""))
    chosen, dropped = [], [n if isinstance(n, MapNote) else MapNote("", str(n)) for n in (notes or [])]
    for ll in lanelets:
        if not is_vehicle_lanelet(ll.attributes) or not rules.canPass(ll):
            continue
        if not rules.isOneWay(ll):
            dropped.append(MapNote(str(ll.id), "left out: a two-way lanelet (one_way=no); a lane of this map has "
                                               "one driving direction"))
            continue
        chosen.append(ll)
    chosen.sort(key=lambda ll: ll.id)     # the lanes in id order, whatever order the file has
    if not chosen:
        raise LaneMapError(f"{where}: none of its {len(lanelets)} lanelets is a vehicle lane (subtype "
                           f"{' / '.join(VEHICLE_SUBTYPES)}, or participant:vehicle=yes, one-way)")
    # the routing graph over the lanes with two usable bounds only (lanelet2 1.2.3's RoutingGraph crashes on a
    # lanelet whose bound has no points, e.g. when the parser left out a missing way)
    repairs: dict[str, list[str]] = {}
    usable = []
    for ll in chosen:
        lid = str(ll.id)
        notes_ll = list(by_id.get(lid, []))
        missing = []
        for side, bound in (("left", ll.leftBound), ("right", ll.rightBound)):
            for k, pt in enumerate(bound):
                if pt.id in point_issues:
                    missing.append(f"point {k} of its {side} bound: {point_issues[pt.id]}")
        left, right = _xy(ll.leftBound), _xy(ll.rightBound)
        if missing:
            notes_ll += missing[:3] + ([f"and {len(missing) - 3} more points without coordinates"]
                                       if len(missing) > 3 else [])
        elif len(left) >= 2 and len(right) >= 2 and np.all(np.isfinite(left)) and np.all(np.isfinite(right)):
            if align:
                align_bounds(ll, left, right)
            usable.append(ll)
        repairs[lid] = notes_ll
    ids = {ll.id for ll in usable}
    graph = routing.RoutingGraph(createSubmapFromLanelets(usable), rules) if usable else None

    def one(*options):
        for o in options:
            if o is not None and not o.inverted() and o.id in ids:
                return str(o.id)
        return None

    def many(items):
        return sorted({str(o.id) for o in items if not o.inverted() and o.id in ids}, key=int)

    lanes = []
    for ll in chosen:
        left, right = _xy(ll.leftBound), _xy(ll.rightBound)
        if max_m is not None:
            for b in (left, right):
                if b.size and np.any(np.abs(b[np.isfinite(b)]) > max_m[0]):
                    raise LaneMapError(f"{where}: lanelet {ll.id} lies more than {max_m[0] / 1000:g} km from the "
                                       f"{max_m[1]}: is that the map's origin?")
        if ll.id not in ids:
            lanes.append(Lane(str(ll.id), left, right))      # LaneMap leaves it out, with the reason
            continue
        lanes.append(Lane(str(ll.id), left, right,
                          one(graph.left(ll), graph.adjacentLeft(ll)), one(graph.right(ll), graph.adjacentRight(ll)),
                          many(graph.following(ll, False)), many(graph.previous(ll))))
    # a side without a neighbour in the routing graph: the lanelet beside it, if one is (module docstring)
    need = [(lane.lane_id, side) for lane in lanes if int(lane.lane_id) in ids
            for side, nb in (("left", lane.left_neighbour), ("right", lane.right_neighbour)) if nb is None]
    if need:
        found = side_by_side({lane.lane_id: (lane.left, lane.right) for lane in lanes if int(lane.lane_id) in ids},
                             need)
        for lane in lanes:
            for side in ("left", "right"):
                nb = found.get((lane.lane_id, side))
                if nb is not None:
                    setattr(lane, f"{side}_neighbour", nb)
    known = {str(ll.id) for ll in lanelets}
    for pid, texts in by_id.items():
        if pid not in known:
            other += texts            # about a way, a node, a regulatory element: the primitive is left out
    dropped += [MapNote("", f"{t} (that primitive is left out)") for t in other]
    try:
        return LaneMap(lanes, frame_id=frame_id, name=name, source_repairs=repairs, source_dropped=dropped)
    except LaneMapError as exc:
        raise LaneMapError(f"{where}: {exc}") from None
