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
* successors / predecessors from the routing graph (``following`` / ``previous``), among the lanes read.

The lanelet2 parser's complaints (a lanelet referencing a missing way, ...) are kept: with the
lanelet's repair note, or with the reason it was left out (a bound without points), or as a note
about the file in `LaneMap.dropped`. The lanes then go through `LaneMap` like every other source:
repairs and lanes left out are listed in `LaneMap.repairs` / `LaneMap.dropped`.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from .lanes import Lane, LaneMap, LaneMapError, MapNote

VEHICLE_SUBTYPES = ("road", "highway")
LANELET2_MAX_M = 1e6      # a map point this far from the origin: the origin is not the map's (or a corrupt file)
LANELET2_PIN = "lanelet2==1.2.3"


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
    from lanelet2 import io, projection, routing, traffic_rules
    from lanelet2.core import createSubmapFromLanelets

    projector = projection.UtmProjector(io.Origin(lat, lon))
    try:
        lmap, errors = io.loadRobust(str(path), projector)
    except RuntimeError as exc:
        raise LaneMapError(f"{path}: not a readable Lanelet2 map ({' '.join(str(exc).split())})") from None
    by_id, other = _parser_notes(errors)
    rules = traffic_rules.create(traffic_rules.Locations.Germany, traffic_rules.Participants.Vehicle)
    lanelets = list(lmap.laneletLayer)
    if not lanelets:
        raise LaneMapError(f"{path}: no lanelets (an OSM file, but not a Lanelet2 map?)"
                           + (f"; {other[0]}" if other else ""))
    chosen, dropped = [], []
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
        raise LaneMapError(f"{path}: none of its {len(lanelets)} lanelets is a vehicle lane (subtype "
                           f"{' / '.join(VEHICLE_SUBTYPES)}, or participant:vehicle=yes, one-way)")
    # the routing graph over the lanes only, and only those with two bounds (lanelet2 1.2.3's RoutingGraph
    # crashes on a lanelet whose bound has no points, e.g. when the parser left out a missing way)
    routable = [ll for ll in chosen if len(ll.leftBound) >= 2 and len(ll.rightBound) >= 2]
    ids = {ll.id for ll in routable}
    graph = routing.RoutingGraph(createSubmapFromLanelets(routable), rules) if routable else None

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
        for b in (left, right):
            if b.size and np.any(np.abs(b[np.isfinite(b)]) > LANELET2_MAX_M):
                raise LaneMapError(f"{path}: lanelet {ll.id} lies more than {LANELET2_MAX_M / 1000:g} km from the "
                                   f"origin ({lat:g}, {lon:g}): is that the map's origin?")
        if ll.id not in ids:
            lanes.append(Lane(str(ll.id), left, right))      # LaneMap leaves it out (a bound without points)
            continue
        lanes.append(Lane(str(ll.id), left, right,
                          one(graph.left(ll), graph.adjacentLeft(ll)), one(graph.right(ll), graph.adjacentRight(ll)),
                          many(graph.following(ll, False)), many(graph.previous(ll))))
    known = {str(ll.id) for ll in lanelets}
    for pid, texts in by_id.items():
        if pid not in known:
            other += texts            # about a way, a node, a regulatory element: the primitive is left out
    dropped += [MapNote("", f"{t} (that primitive is left out)") for t in other]
    repairs = {lane.lane_id: by_id.get(lane.lane_id, []) for lane in lanes}
    try:
        return LaneMap(lanes, frame_id=frame_id, name=name if name is not None else f"Lanelet2 {path.stem}",
                       source_repairs=repairs, source_dropped=dropped)
    except LaneMapError as exc:
        raise LaneMapError(f"{path}: {exc}") from None
