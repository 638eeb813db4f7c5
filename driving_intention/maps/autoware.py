"""Autoware maps as a `LaneMap`: map folders (``lanelet2_map.osm`` + ``map_projector_info.yaml``) and
the LaneletMapBin archives Autoware's map loader publishes on ``/map/vector_map``.

Pure Python (numpy, PyYAML, the ``lanelet2`` wheel of lanelet2_map.py); never imports rclpy or ROS
messages. The lane map's frame is ``map``: Autoware's map frame.

**Map folders** (`read_autoware_map_folder`). The Lanelet2 map is ``lanelet2_map.osm`` (or the single
``*.osm`` of the folder; a ``lanelet2_map.osm`` *folder* -- Autoware's divided map -- is read as the
union of its ``*.osm`` files, the first file's element for a repeated id); ``map_projector_info.yaml``
says how Autoware turns the nodes into its ``map`` frame (x east, y north, metres), and this reader
does the same:

* ``MGRS`` (with ``mgrs_grid``, e.g. ``54SUE``): UTM easting / northing less the south-west corner of
  that 100 km MGRS square, i.e. the coordinates inside the square, as Autoware's MGRSProjector gives
  them (``fmod(utm, 100 km)``). A node's ``local_x`` / ``local_y`` tags are used where it has them
  (Autoware's sample maps carry them on every node, equal to the projection; older Autoware parsers
  read them for every projector type), and checked against its latitude / longitude: more than
  `CROSSCHECK_M` apart is a LaneMapError, and so is a map whose nodes lie far outside the square.
  Points beyond the square's edge continue its frame (Autoware's projector would jump by 100 km).
* ``LocalCartesianUTM`` (with ``map_origin``): UTM in the zone of ``map_origin`` (as lanelet2's
  UtmProjector, which Autoware uses) less the UTM coordinates of ``map_origin``.
* ``TransverseMercator`` (with ``map_origin``, optional ``scale_factor``, default 0.9996): a transverse
  Mercator projection on the meridian of ``map_origin``, northing less the origin's (Autoware's
  TransverseMercatorProjector); not UTM's zone meridian, so the frame is rotated against UTM's by the
  meridian convergence.
* ``LocalCartesian`` (with ``map_origin``): east / north in the tangent plane at ``map_origin``
  (altitude 0, as Autoware's loader sets it; a node's height is its ``ele``).
* ``Local``: the nodes' ``local_x`` / ``local_y`` tags as they are (``local`` is read as ``Local``,
  like Autoware).

Only latitude / longitude are projected for LocalCartesianUTM, TransverseMercator and LocalCartesian
(what Autoware does); ``local_x`` / ``local_y`` are not used there. A node at latitude = longitude = 0
counts as one without them (Autoware's convention for local maps). A folder without
``map_projector_info.yaml`` is read as ``Local`` when its nodes carry ``local_x`` / ``local_y``, else
refused (Autoware's deprecated fallback guesses MGRS from the map; the message names the square to
write into the file instead). A node whose coordinates cannot be had (``Local`` without the tags, an
invalid latitude) leaves the lanes through it out, with the reason. The projections are implemented
here (numpy; WGS84; the transverse Mercator by Krueger's series to sixth order in n, as in Karney
2011: nanometres from GeographicLib within a UTM zone) and checked in test/test_autoware_map.py
against lanelet2's GeographicLib-based UtmProjector and LocalCartesianProjector and against published
MGRS references.

**Autoware's own regulatory elements** (``crosswalk``, ``detection_area``, ``no_stopping_area``,
``virtual_traffic_light``, ``road_marking``, ``speed_bump``, ``bus_stop_area``, ...). The PyPI
``lanelet2`` 1.2.3 knows only `LANELET2_REGELEMS`. On an ``.osm`` its parser drops an unknown one
("No regulatory element found that implements rule crosswalk"), keeps the lanelets, and then
complains about every lanelet that refers to it ("Failed to get id ... from map"); the plain
``lanelet2.io.load`` raises on the same map. So the document is rewritten in memory before lanelet2
reads it (a temporary file): a ``type=regulatory_element`` relation whose ``subtype`` lanelet2 does not
know gets ``subtype=regulatory_element`` (lanelet2's generic regulatory element, which takes any
members; the original subtype is kept in the tag ``autoware:subtype``), and one of a rule lanelet2
knows that it still refuses (e.g. a ``traffic_sign`` without a sign) is rewritten the same way in a
second pass. Nothing is lost for this reader (it does not use regulatory elements), the lanelets keep
their links to them, and lanelet2 reports no false complaints.

**LaneletMapBin** (`read_lanelet_map_bin`). ``data`` is Lanelet2's boost binary archive of the
``LaneletMap`` (lanelet2_io/io_handlers/Serialize.h; Autoware appends its id counter, an int64). The
PyPI wheel is built with boost 1.81 (archive library version 19) and reads the archives of boost <=
1.83 (Humble's 1.74 writes 18, Jazzy's 1.83 writes 19). A regulatory element is re-created on loading
through lanelet2's factory by its ``subtype``, so an archive that holds one of Autoware's own (any
Autoware map with a crosswalk) cannot be loaded whole: ``lanelet2.io.load`` and ``loadRobust`` raise
"No regulatory element found that implements rule crosswalk", the whole map is lost. This module
therefore decodes the archive itself first (`decode_lanelet_map_bin`: every layer, object references,
regulatory elements, centre lines, bounds checked against the bytes left, so garbage is refused before
lanelet2 sees it), then rewrites the ``subtype`` value of every regulatory element lanelet2 does not
know to ``regulatory_element`` inside the archive (a length-prefixed string; the archive has no
offsets or checksums) and lets lanelet2 load that. Should lanelet2 still refuse it (an element of a
rule it knows that it rejects), every regulatory element is made generic and it tries once more;
where that fails too, or the archive is newer than the wheel reads (library version above 19), the
lanelet map is built from the decoded points, lines and lanelets (without regulatory elements), with
a note. Empty data, more than `MAX_BIN_BYTES`, or data that is not such an archive: LaneMapError
before lanelet2 is touched. The decoder reads about 13 MB/s (pure Python).

Both readers give lanes as lanelet2_map.read_lanelet2 does, through the same function
(lanelet2_map.lane_map_from_lanelet_map: vehicle lanelets subtype road / highway, one-way, neighbours
and successors from lanelet2's routing graph with the German vehicle rules, the lanelet beside a side
the graph leaves without a neighbour), the bounds first oriented along the lanelet in the map frame, as lanelet2's parser and Autoware's loader
orient them (a way may be drawn against the lanelet it bounds; lanelet2's parser turns it with the
coordinates it sees, which for a Local map are not the map's).
"""
from __future__ import annotations

import math
import re
import struct
import sys
import tempfile
import xml.etree.ElementTree as ET
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..lanes import Lane, LaneMap, LaneMapError, MapNote

PROJECTOR_FILE = "map_projector_info.yaml"
MAP_FILE = "lanelet2_map.osm"
MAX_BIN_BYTES = 256 * 1024 * 1024       # a LaneletMapBin larger than this is refused
CROSSCHECK_M = 1.0                      # local_x / local_y vs the projected latitude / longitude
MAX_FROM_ORIGIN_M = 1e6                 # a node this far from map_origin: the wrong origin (as lanelet2_map)
PROJECTOR_TYPES = ("MGRS", "LocalCartesianUTM", "LocalCartesian", "TransverseMercator", "Local")
# the regulatory element rules the PyPI lanelet2 1.2.3 registers (test_autoware_map checks each)
LANELET2_REGELEMS = ("regulatory_element", "traffic_light", "traffic_sign", "speed_limit", "right_of_way",
                     "all_way_stop")
GENERIC_REGELEM = "regulatory_element"
ORIGINAL_SUBTYPE_TAG = "autoware:subtype"

# ====================================================================== geodesy (WGS84)
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
UTM_K0 = 0.9996
UTM_FALSE_EASTING = 500_000.0
UTM_FALSE_NORTHING_SOUTH = 10_000_000.0
MGRS_SQUARE_M = 100_000.0
MGRS_BANDS = "CDEFGHJKLMNPQRSTUVWX"           # 8 degree latitude bands from 80 S (X: 72 N - 84 N)
MGRS_COLUMNS = ("ABCDEFGH", "JKLMNPQR", "STUVWXYZ")  # 100 km column letters, by zone number mod 3
MGRS_ROWS = "ABCDEFGHJKLMNPQRSTUV"            # 100 km row letters, a 2000 km cycle


def _kruger_coefficients():
    n = WGS84_F / (2.0 - WGS84_F)
    n2, n3, n4, n5, n6 = n ** 2, n ** 3, n ** 4, n ** 5, n ** 6
    rect = WGS84_A / (1.0 + n) * (1.0 + n2 / 4 + n4 / 64 + n6 / 256)     # the rectifying radius
    alpha = np.array([
        n / 2 - 2 * n2 / 3 + 5 * n3 / 16 + 41 * n4 / 180 - 127 * n5 / 288 + 7891 * n6 / 37800,
        13 * n2 / 48 - 3 * n3 / 5 + 557 * n4 / 1440 + 281 * n5 / 630 - 1983433 * n6 / 1935360,
        61 * n3 / 240 - 103 * n4 / 140 + 15061 * n5 / 26880 + 167603 * n6 / 181440,
        49561 * n4 / 161280 - 179 * n5 / 168 + 6601661 * n6 / 7257600,
        34729 * n5 / 80640 - 3418889 * n6 / 1995840,
        212378941 * n6 / 319334400,
    ])
    beta = np.array([
        n / 2 - 2 * n2 / 3 + 37 * n3 / 96 - n4 / 360 - 81 * n5 / 512 + 96199 * n6 / 604800,
        n2 / 48 + n3 / 15 - 437 * n4 / 1440 + 46 * n5 / 105 - 1118711 * n6 / 3870720,
        17 * n3 / 480 - 37 * n4 / 840 - 209 * n5 / 4480 + 5569 * n6 / 90720,
        4397 * n4 / 161280 - 11 * n5 / 504 - 830251 * n6 / 7257600,
        4583 * n5 / 161280 - 108847 * n6 / 3991680,
        20648693 * n6 / 638668800,
    ])
    ecc = math.sqrt(WGS84_F * (2.0 - WGS84_F))
    return rect, alpha, beta, ecc


_RECT, _ALPHA, _BETA, _ECC = _kruger_coefficients()
_J2 = 2.0 * np.arange(1, 7)


def tm_forward(lat, lon, lon0: float, k0: float):
    """Transverse Mercator on the meridian ``lon0`` [deg] with scale ``k0``: (x, y) [m] of latitude /
    longitude [deg] (arrays), x from the meridian, y from the equator (no false easting / northing)."""
    lat = np.asarray(lat, dtype=np.float64)
    lam = np.radians((np.asarray(lon, dtype=np.float64) - lon0 + 180.0) % 360.0 - 180.0)
    phi = np.radians(lat)
    s = np.sin(phi)
    t = np.sinh(np.arctanh(s) - _ECC * np.arctanh(_ECC * s))          # tan of the conformal latitude
    xi_p = np.arctan2(t, np.cos(lam))
    eta_p = np.arctanh(np.sin(lam) / np.sqrt(1.0 + t * t))
    a2 = _J2[:, None] * xi_p.reshape(1, -1)
    b2 = _J2[:, None] * eta_p.reshape(1, -1)
    xi = xi_p.reshape(-1) + np.sum(_ALPHA[:, None] * np.sin(a2) * np.cosh(b2), axis=0)
    eta = eta_p.reshape(-1) + np.sum(_ALPHA[:, None] * np.cos(a2) * np.sinh(b2), axis=0)
    return (k0 * _RECT * eta).reshape(lat.shape), (k0 * _RECT * xi).reshape(lat.shape)


def tm_inverse(x, y, lon0: float, k0: float):
    """The inverse of `tm_forward`: (latitude, longitude) [deg] of (x, y) [m]."""
    x = np.asarray(x, dtype=np.float64)
    shape = x.shape
    xi = (np.asarray(y, dtype=np.float64) / (k0 * _RECT)).reshape(-1)
    eta = (x / (k0 * _RECT)).reshape(-1)
    a2, b2 = _J2[:, None] * xi[None], _J2[:, None] * eta[None]
    xi_p = xi - np.sum(_BETA[:, None] * np.sin(a2) * np.cosh(b2), axis=0)
    eta_p = eta - np.sum(_BETA[:, None] * np.cos(a2) * np.sinh(b2), axis=0)
    tau_p = np.sin(xi_p) / np.sqrt(np.sinh(eta_p) ** 2 + np.cos(xi_p) ** 2)
    lam = np.arctan2(np.sinh(eta_p), np.cos(xi_p))
    e2 = _ECC ** 2
    tau = tau_p.copy()
    for _ in range(6):                   # Newton on tau' = tau sqrt(1 + sigma^2) - sigma sqrt(1 + tau^2)
        sigma = np.sinh(_ECC * np.arctanh(_ECC * tau / np.sqrt(1.0 + tau * tau)))
        tp = tau * np.sqrt(1.0 + sigma * sigma) - sigma * np.sqrt(1.0 + tau * tau)
        tau = tau + (tau_p - tp) / np.sqrt(1.0 + tp * tp) * (1.0 + (1.0 - e2) * tau * tau) / (
            (1.0 - e2) * np.sqrt(1.0 + tau * tau))
    lat = np.degrees(np.arctan(tau))
    lon = (lon0 + np.degrees(lam) + 180.0) % 360.0 - 180.0
    return lat.reshape(shape), lon.reshape(shape)


def utm_zone(lat: float, lon: float) -> int:
    """The standard UTM zone of a point (with the Norway and Svalbard exceptions, as GeographicLib)."""
    lon = (float(lon) + 180.0) % 360.0 - 180.0
    zone = min(int((lon + 180.0) // 6.0) + 1, 60)
    if 56.0 <= lat < 64.0 and 3.0 <= lon < 12.0:
        zone = 32
    if 72.0 <= lat < 84.0 and 0.0 <= lon < 42.0:
        zone = 31 if lon < 9.0 else 33 if lon < 21.0 else 35 if lon < 33.0 else 37
    return zone


def utm_meridian(zone: int) -> float:
    return 6.0 * zone - 183.0


def utm_forward(lat, lon, zone: int, north: bool):
    """UTM easting / northing [m] of latitude / longitude [deg] (arrays) in ``zone``, with the false
    northing of the northern (``north``) or southern hemisphere for every point."""
    x, y = tm_forward(lat, lon, utm_meridian(zone), UTM_K0)
    return x + UTM_FALSE_EASTING, y + (0.0 if north else UTM_FALSE_NORTHING_SOUTH)


def utm_inverse(easting, northing, zone: int, north: bool):
    return tm_inverse(np.asarray(easting, dtype=np.float64) - UTM_FALSE_EASTING,
                      np.asarray(northing, dtype=np.float64) - (0.0 if north else UTM_FALSE_NORTHING_SOUTH),
                      utm_meridian(zone), UTM_K0)


def _mgrs_band(lat: float) -> str:
    return MGRS_BANDS[min(max(int((lat + 80.0) // 8.0), 0), len(MGRS_BANDS) - 1)]


def mgrs_square(lat: float, lon: float) -> str:
    """The 100 km MGRS square (e.g. ``54SUE``) of a point (latitude 80 S to 84 N)."""
    if not -80.0 <= lat <= 84.0:
        raise LaneMapError(f"latitude {lat:g} is outside MGRS's UTM area (80 S to 84 N)")
    zone = utm_zone(lat, lon)
    e, n = utm_forward(lat, lon, zone, lat >= 0.0)
    col = MGRS_COLUMNS[(zone - 1) % 3][int(float(e) // MGRS_SQUARE_M) - 1]
    row = MGRS_ROWS[(int(float(n) // MGRS_SQUARE_M) + (5 if zone % 2 == 0 else 0)) % 20]
    return f"{zone:02d}{_mgrs_band(lat)}{col}{row}"


@dataclass(frozen=True)
class MgrsSquare:
    """A 100 km MGRS square: its UTM zone and hemisphere and its south-west corner (easting, northing)."""

    name: str
    zone: int
    north: bool
    easting: float
    northing: float


def parse_mgrs_square(grid) -> MgrsSquare:
    """The square of an MGRS 100 km grid code such as ``54SUE`` (zone, latitude band, column and row
    letter); LaneMapError for anything else (the polar UPS squares A, B, Y, Z are not supported)."""
    text = re.sub(r"\s+", "", str(grid)).upper() if isinstance(grid, str) else None
    m = re.fullmatch(r"(\d{1,2})([A-Z])([A-Z])([A-Z])", text or "")
    if not m:
        raise LaneMapError(f"mgrs_grid must be a 100 km MGRS square: zone, latitude band and two letters, "
                           f"e.g. 54SUE; got {grid!r}")
    zone, band, col, row = int(m.group(1)), m.group(2), m.group(3), m.group(4)
    if not 1 <= zone <= 60:
        raise LaneMapError(f"mgrs_grid {grid!r}: zone {zone} is not a UTM zone (1-60)")
    if band not in MGRS_BANDS:
        raise LaneMapError(f"mgrs_grid {grid!r}: {band!r} is not a latitude band of the UTM area "
                           f"({MGRS_BANDS[0]}-{MGRS_BANDS[-1]} without I and O; the polar squares are not supported)")
    letters = MGRS_COLUMNS[(zone - 1) % 3]
    if col not in letters:
        raise LaneMapError(f"mgrs_grid {grid!r}: column letter {col!r} does not occur in zone {zone} "
                           f"(its columns are {letters})")
    if row not in MGRS_ROWS:
        raise LaneMapError(f"mgrs_grid {grid!r}: {row!r} is not an MGRS row letter")
    easting = (letters.index(col) + 1) * MGRS_SQUARE_M
    row_n = ((MGRS_ROWS.index(row) - (5 if zone % 2 == 0 else 0)) % 20) * MGRS_SQUARE_M
    lat0 = -80.0 + 8.0 * MGRS_BANDS.index(band)
    lat1 = 84.0 if band == "X" else lat0 + 8.0
    north = lat0 >= 0.0
    cm = utm_meridian(zone)
    # the band's northings: the parallels bend poleward away from the meridian (20 km cover 6 degrees)
    _, n_low = utm_forward(lat0, cm, zone, north)
    _, n_high = utm_forward(lat1, cm + 6.0 * (1.0 if north else 0.0), zone, north)
    n_low, n_high = float(n_low) - 20_000.0, float(n_high) + 20_000.0
    northing = row_n + 2_000_000.0 * math.ceil((n_low - MGRS_SQUARE_M - row_n) / 2_000_000.0)
    if northing >= n_high:
        raise LaneMapError(f"mgrs_grid {grid!r}: row {row!r} does not occur in latitude band {band} of zone {zone}")
    return MgrsSquare(f"{zone:02d}{band}{col}{row}", zone, north, easting, northing)


def local_cartesian(lat, lon, h, lat0: float, lon0: float, h0: float = 0.0):
    """East / north [m] of latitude / longitude [deg] and height h [m] in the tangent plane at (lat0,
    lon0, h0) (as GeographicLib's LocalCartesian and lanelet2's LocalCartesianProjector)."""
    e2 = WGS84_F * (2.0 - WGS84_F)

    def ecef(la, lo, hh):
        la, lo = np.radians(la), np.radians(lo)
        nu = WGS84_A / np.sqrt(1.0 - e2 * np.sin(la) ** 2)
        return ((nu + hh) * np.cos(la) * np.cos(lo), (nu + hh) * np.cos(la) * np.sin(lo),
                (nu * (1.0 - e2) + hh) * np.sin(la))

    x, y, z = ecef(np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64),
                   np.asarray(h, dtype=np.float64))
    x0, y0, z0 = ecef(lat0, lon0, h0)
    dx, dy, dz = x - x0, y - y0, z - z0
    p0, l0 = math.radians(lat0), math.radians(lon0)
    east = -math.sin(l0) * dx + math.cos(l0) * dy
    north = -math.sin(p0) * math.cos(l0) * dx - math.sin(p0) * math.sin(l0) * dy + math.cos(p0) * dz
    return east, north


# ====================================================================== map_projector_info.yaml
@dataclass(frozen=True)
class ProjectorInfo:
    """Autoware's MapProjectorInfo as read from map_projector_info.yaml (Autoware's spelling of
    ``projector_type``; ``origin`` = (latitude, longitude, altitude) where the type uses one)."""

    projector_type: str
    vertical_datum: str = ""
    mgrs_grid: str = ""
    origin: tuple[float, float, float] | None = None
    scale_factor: float = 1.0
    source: str = ""

    def project(self, lat, lon, ele=None):
        """(x, y) in Autoware's map frame of latitude / longitude [deg] (and height, for LocalCartesian)."""
        lat = np.asarray(lat, dtype=np.float64)
        lon = np.asarray(lon, dtype=np.float64)
        t = self.projector_type
        if t == "MGRS":
            sq = parse_mgrs_square(self.mgrs_grid)
            e, n = utm_forward(lat, lon, sq.zone, sq.north)
            return e - sq.easting, n - sq.northing
        if t == "LocalCartesianUTM":
            lat0, lon0, _ = self.origin
            zone, north = utm_zone(lat0, lon0), lat0 >= 0.0
            e, n = utm_forward(lat, lon, zone, north)
            e0, n0 = utm_forward(lat0, lon0, zone, north)
            return e - e0, n - n0
        if t == "TransverseMercator":
            lat0, lon0, _ = self.origin
            x, y = tm_forward(lat, lon, lon0, self.scale_factor)
            _, y0 = tm_forward(lat0, lon0, lon0, self.scale_factor)
            return x, y - y0
        if t == "LocalCartesian":
            lat0, lon0, _ = self.origin
            return local_cartesian(lat, lon, np.zeros_like(lat) if ele is None else ele, lat0, lon0, 0.0)
        raise LaneMapError(f"projector_type {t!r} does not project latitude / longitude (the map frame is the "
                           "nodes' local_x / local_y)")


def _number(value, what: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise LaneMapError(f"{source}: {what} must be a finite number, got {value!r}")
    return float(value)


def parse_projector_info(d, source: str = PROJECTOR_FILE) -> ProjectorInfo:
    """ProjectorInfo from the mapping of a map_projector_info.yaml; LaneMapError for a missing or unknown
    projector_type and for what that type needs missing or invalid (mgrs_grid, map_origin, scale_factor)."""
    if not isinstance(d, dict):
        raise LaneMapError(f"{source}: expected a mapping with projector_type (Autoware's map_projector_info.yaml), "
                           f"got {type(d).__name__}")
    if "projector_type" not in d:
        raise LaneMapError(f"{source}: no projector_type (one of {', '.join(PROJECTOR_TYPES)})")
    ptype = d["projector_type"]
    if ptype == "local":                       # Autoware's deprecated spelling
        ptype = "Local"
    if ptype not in PROJECTOR_TYPES:
        hint = next((p for p in PROJECTOR_TYPES if isinstance(ptype, str) and p.lower() == ptype.strip().lower()), None)
        raise LaneMapError(f"{source}: unknown projector_type {ptype!r} (Autoware knows {', '.join(PROJECTOR_TYPES)}"
                           + (f"; did you mean {hint!r}?" if hint else "") + ")")
    datum = d.get("vertical_datum", "")
    if not isinstance(datum, str):
        raise LaneMapError(f"{source}: vertical_datum must be a string (WGS84 or EGM2008), got {datum!r}")
    if ptype == "MGRS":
        if "mgrs_grid" not in d:
            raise LaneMapError(f"{source}: projector_type MGRS needs mgrs_grid (the 100 km square, e.g. 54SUE)")
        try:
            sq = parse_mgrs_square(d["mgrs_grid"])
        except LaneMapError as exc:
            raise LaneMapError(f"{source}: {exc}") from None
        return ProjectorInfo(ptype, datum, sq.name, None, UTM_K0, source)
    if ptype == "Local":
        return ProjectorInfo(ptype, datum, "", None, 1.0, source)
    mo = d.get("map_origin")
    if not isinstance(mo, dict) or "latitude" not in mo or "longitude" not in mo:
        raise LaneMapError(f"{source}: projector_type {ptype} needs map_origin with latitude and longitude "
                           f"[deg], got {mo!r}")
    lat = _number(mo["latitude"], "map_origin.latitude", source)
    lon = _number(mo["longitude"], "map_origin.longitude", source)
    if not -90.0 < lat < 90.0:
        raise LaneMapError(f"{source}: map_origin.latitude must be in (-90, 90), got {lat:g}")
    if not -180.0 <= lon <= 180.0:
        raise LaneMapError(f"{source}: map_origin.longitude must be in [-180, 180], got {lon:g}")
    if ptype == "LocalCartesianUTM" and not -80.0 <= lat <= 84.0:
        raise LaneMapError(f"{source}: map_origin.latitude {lat:g} is outside UTM (80 S to 84 N)")
    alt = _number(mo.get("altitude", 0.0), "map_origin.altitude", source)
    scale = UTM_K0 if ptype == "LocalCartesianUTM" else 1.0
    if ptype == "TransverseMercator":
        scale = _number(d.get("scale_factor", UTM_K0), "scale_factor", source)
        if not 0.0 < scale <= 2.0:
            raise LaneMapError(f"{source}: scale_factor must be in (0, 2], got {scale:g}")
    return ProjectorInfo(ptype, datum, "", (lat, lon, alt), scale, source)


def read_projector_info(path: str | Path) -> ProjectorInfo:
    """ProjectorInfo of a map_projector_info.yaml file (LaneMapError for what is not one)."""
    import yaml

    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise LaneMapError(f"{path}: cannot read ({exc})") from None
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise LaneMapError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None
    return parse_projector_info(d, str(path))


# ====================================================================== a lanelet2 map -> LaneMap
def _lanelet2():
    from ..lanelet2_map import _lanelet2 as need
    return need()


def lane_map_from_lanelet_map(lmap, name: str, frame_id: str = "map", errors=None,
                              point_issues: dict | None = None, notes: list | None = None) -> LaneMap:
    """The vehicle lanes of a lanelet2 ``LaneletMap`` whose points are already in the map frame: the
    reading of lanelet2_map.read_lanelet2 (lanelet2_map.lane_map_from_lanelet_map, shared), the bounds
    first oriented in the map frame (lanelet2_map.align_bounds). ``errors``: lanelet2's parser messages;
    ``point_issues``: point id -> why it has no coordinates (NaN; its lanes are left out with the reason);
    ``notes``: notes about the file."""
    from ..lanelet2_map import lane_map_from_lanelet_map as read
    return read(lmap, name, frame_id, errors, point_issues, notes, align=True)


# ====================================================================== Autoware map folders
def _float(text) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return math.nan
    return v if math.isfinite(v) else math.nan


@dataclass
class _Nodes:
    ids: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    ele: np.ndarray
    local_x: np.ndarray
    local_y: np.ndarray


def _divided(folder: Path) -> list[Path]:
    """The parts of Autoware's divided map: the .osm files of a folder named like one."""
    parts = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".osm" and p.is_file())
    if not parts:
        raise LaneMapError(f"{folder}: a folder without .osm files (a divided Lanelet2 map holds its parts there)")
    return parts


def _osm_files(folder: Path) -> list[Path]:
    main = folder / MAP_FILE
    if main.is_file():
        return [main]
    if main.is_dir():
        return _divided(main)
    osm = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".osm" and p.is_file())
    if len(osm) == 1:
        return osm
    if not osm:
        raise LaneMapError(f"{folder}: no Lanelet2 map ({MAP_FILE}, or one *.osm file) in this folder")
    raise LaneMapError(f"{folder}: {len(osm)} .osm files ({', '.join(p.name for p in osm[:5])}) and none named "
                       f"{MAP_FILE}: which is the map?")


def _parse_osm(paths: list[Path]) -> ET.Element:
    """The (merged) OSM document: the nodes, ways and relations of every file, the first of a repeated id."""
    from ..lanelet2_map import _sniff

    root = None
    seen: set[tuple[str, str]] = set()
    for path in paths:
        _sniff(path)
        try:
            doc = ET.parse(path).getroot()
        except ET.ParseError as exc:
            raise LaneMapError(f"{path}: not a readable OSM XML file ({exc})") from None
        if doc.tag != "osm":
            raise LaneMapError(f"{path}: not a Lanelet2 map (its root element is <{doc.tag}>, not <osm>)")
        if root is None:
            root = doc
            seen = {(e.tag, e.get("id", "")) for e in doc if e.tag in ("node", "way", "relation")}
            continue
        for e in doc:
            key = (e.tag, e.get("id", ""))
            if e.tag in ("node", "way", "relation") and key not in seen:
                seen.add(key)
                root.append(e)
    return root


def _nodes(root: ET.Element) -> _Nodes:
    ids, lat, lon, ele, lx, ly = [], [], [], [], [], []
    for node in root.iter("node"):
        try:
            nid = int(node.get("id", ""))
        except ValueError:
            continue                                   # lanelet2's parser reports it
        tags = {t.get("k"): t.get("v") for t in node.findall("tag")}
        ids.append(nid)
        lat.append(_float(node.get("lat")))
        lon.append(_float(node.get("lon")))
        ele.append(_float(tags.get("ele", 0.0)))
        lx.append(_float(tags.get("local_x")))
        ly.append(_float(tags.get("local_y")))
    f = np.array
    return _Nodes(f(ids, dtype=np.int64), f(lat, float), f(lon, float), np.nan_to_num(f(ele, float)), f(lx, float),
                  f(ly, float))


def _node_coordinates(nodes: _Nodes, info: ProjectorInfo, source: str) -> tuple[np.ndarray, np.ndarray, dict]:
    """x, y of every node in Autoware's map frame (NaN where it cannot be had) and the reason per node id."""
    n = len(nodes.ids)
    x, y = np.full(n, np.nan), np.full(n, np.nan)
    issues: dict[int, str] = {}
    has_local = np.isfinite(nodes.local_x) & np.isfinite(nodes.local_y)
    t = info.projector_type
    if t == "Local":
        x[has_local], y[has_local] = nodes.local_x[has_local], nodes.local_y[has_local]
        for i in np.flatnonzero(~has_local)[:100_000]:
            issues[int(nodes.ids[i])] = f"node {nodes.ids[i]} has no local_x / local_y tags (projector_type Local)"
        return x, y, issues
    lat_ok = (np.isfinite(nodes.lat) & np.isfinite(nodes.lon) & (np.abs(nodes.lat) < 90.0)
              & (np.abs(nodes.lon) <= 180.0) & ~((nodes.lat == 0.0) & (nodes.lon == 0.0)))
    if t in ("MGRS", "LocalCartesianUTM"):
        lat_ok &= (nodes.lat >= -80.0) & (nodes.lat <= 84.0)
    px, py = np.full(n, np.nan), np.full(n, np.nan)
    if lat_ok.any():
        px[lat_ok], py[lat_ok] = info.project(nodes.lat[lat_ok], nodes.lon[lat_ok], nodes.ele[lat_ok])
    if t == "MGRS":
        if lat_ok.any():
            mx, my = float(np.median(px[lat_ok])), float(np.median(py[lat_ok]))
            lo, hi = -0.5 * MGRS_SQUARE_M, 1.5 * MGRS_SQUARE_M     # half a square around it
            if not (lo <= mx <= hi and lo <= my <= hi):
                mlat, mlon = float(np.median(nodes.lat[lat_ok])), float(np.median(nodes.lon[lat_ok]))
                km = math.hypot(mx - 0.5 * MGRS_SQUARE_M, my - 0.5 * MGRS_SQUARE_M) / 1000
                raise LaneMapError(f"{source}: the map's nodes lie in MGRS square {mgrs_square(mlat, mlon)} (around "
                                   f"latitude {mlat:.5f}, longitude {mlon:.5f}), {km:.0f} km from mgrs_grid "
                                   f"{info.mgrs_grid}: is mgrs_grid the map's square?")
        both = has_local & lat_ok
        if both.any():
            d = np.hypot(nodes.local_x[both] - px[both], nodes.local_y[both] - py[both])
            bad = d > CROSSCHECK_M
            if bad.any():
                k = int(np.flatnonzero(both)[int(np.argmax(d))])
                raise LaneMapError(
                    f"{source}: node {nodes.ids[k]}: its local_x / local_y ({nodes.local_x[k]:.3f}, "
                    f"{nodes.local_y[k]:.3f}) and its latitude / longitude ({nodes.lat[k]:.9f}, {nodes.lon[k]:.9f}), "
                    f"which MGRS square {info.mgrs_grid} puts at ({px[k]:.3f}, {py[k]:.3f}), are {d.max():.2f} m apart "
                    f"({int(bad.sum())} of the {int(both.sum())} nodes with both differ by more than {CROSSCHECK_M:g} "
                    "m): the map's local coordinates and its latitude / longitude disagree (is mgrs_grid the map's "
                    "square?)")
        x = np.where(has_local, nodes.local_x, px)
        y = np.where(has_local, nodes.local_y, py)
        for i in np.flatnonzero(~(has_local | lat_ok))[:100_000]:
            issues[int(nodes.ids[i])] = (f"node {nodes.ids[i]} has neither local_x / local_y nor a valid latitude / "
                                         "longitude")
        return x, y, issues
    x, y = px, py
    if lat_ok.any():
        far = np.hypot(px[lat_ok], py[lat_ok])
        if far.max() > MAX_FROM_ORIGIN_M:
            k = int(np.flatnonzero(lat_ok)[int(np.argmax(far))])
            raise LaneMapError(f"{source}: node {nodes.ids[k]} (latitude {nodes.lat[k]:.5f}, longitude "
                               f"{nodes.lon[k]:.5f}) lies {far.max() / 1000:.0f} km from map_origin {info.origin[:2]}: "
                               "is that the map's origin?")
    for i in np.flatnonzero(~lat_ok)[:100_000]:
        issues[int(nodes.ids[i])] = f"node {nodes.ids[i]} has no valid latitude / longitude (projector_type {t})"
    return x, y, issues


def _regelem_relations(root: ET.Element) -> dict[str, ET.Element]:
    out = {}
    for rel in root.iter("relation"):
        tags = {t.get("k"): t for t in rel.findall("tag")}
        if "type" in tags and tags["type"].get("v") == "regulatory_element":
            out[rel.get("id", "")] = rel
    return out


def _make_generic(rel: ET.Element) -> bool:
    """Rewrite a regulatory element relation to lanelet2's generic one; False if it already is."""
    sub = next((t for t in rel.findall("tag") if t.get("k") == "subtype"), None)
    if sub is not None and sub.get("v") == GENERIC_REGELEM:
        return False
    if sub is None:
        sub = ET.SubElement(rel, "tag", {"k": "subtype", "v": GENERIC_REGELEM})
    else:
        if not any(t.get("k") == ORIGINAL_SUBTYPE_TAG for t in rel.findall("tag")):
            ET.SubElement(rel, "tag", {"k": ORIGINAL_SUBTYPE_TAG, "v": sub.get("v", "")})
        sub.set("v", GENERIC_REGELEM)
    return True


_REFUSED_REGELEM = re.compile(r"primitive (-?\d+): (?:Creating a regulatory element of type .* failed|Regulatory "
                              r"element has no 'subtype' tag)")


def _load_osm(root: ET.Element, original: Path | None, folder: Path):
    """lanelet2's LaneletMap of the document (Autoware's regulatory elements made generic; module
    docstring) and its parser messages."""
    _lanelet2()
    import lanelet2
    from lanelet2.io import Origin
    from lanelet2.projection import MercatorProjector

    regelems = _regelem_relations(root)
    changed = False
    for rel in regelems.values():
        sub = next((t.get("v") for t in rel.findall("tag") if t.get("k") == "subtype"), None)
        if sub not in LANELET2_REGELEMS:
            changed |= _make_generic(rel)
    projector = MercatorProjector(Origin(0.0, 0.0))    # the coordinates are replaced afterwards
    with tempfile.TemporaryDirectory(prefix="autoware_map_") as tmp:
        def load(path: Path | None):
            if path is None:
                path = Path(tmp) / "lanelet2_map.osm"
                ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
            try:
                return lanelet2.io.loadRobust(str(path), projector)
            except RuntimeError as exc:
                raise LaneMapError(f"{folder}: not a readable Lanelet2 map ({' '.join(str(exc).split())})") from None

        lmap, errors = load(None if changed or original is None else original)
        refused = {m.group(1) for e in errors for m in [_REFUSED_REGELEM.search(str(e))] if m}
        if any([_make_generic(regelems[r]) for r in sorted(refused) if r in regelems]):
            lmap, errors = load(None)                     # the second pass (module docstring)
    return lmap, errors


def read_autoware_map_folder(path: str | Path, name: str | None = None) -> LaneMap:
    """The vehicle lanes of an Autoware map folder (``lanelet2_map.osm`` + ``map_projector_info.yaml``) in
    Autoware's ``map`` frame (module docstring). LaneMapError for a folder without a map, a missing or
    invalid projector file where one is needed, an unknown projector_type, local_x / local_y that
    disagree with the latitude / longitude, and everything lanelet2_map.read_lanelet2 refuses."""
    folder = Path(path)
    if not folder.is_dir():
        raise LaneMapError(f"Autoware map folder not found: {folder}")
    if folder.suffix.lower() == ".osm":                # the lanelet2_map.osm folder of a divided map itself
        files = _divided(folder)
        info_path = folder.parent / PROJECTOR_FILE
    else:
        files = _osm_files(folder)
        info_path = folder / PROJECTOR_FILE
    root = _parse_osm(files)
    nodes = _nodes(root)
    if info_path.is_file():
        info = read_projector_info(info_path)
    elif (np.isfinite(nodes.local_x) & np.isfinite(nodes.local_y)).any():
        info = ProjectorInfo("Local", source=f"{folder} (no {PROJECTOR_FILE}: the nodes' local_x / local_y)")
    else:
        ok = np.isfinite(nodes.lat) & np.isfinite(nodes.lon) & (np.abs(nodes.lat) <= 80)
        hint = ""
        if ok.any():
            mlat, mlon = float(np.median(nodes.lat[ok])), float(np.median(nodes.lon[ok]))
            hint = (f"; its nodes lie in MGRS square {mgrs_square(mlat, mlon)} (latitude {mlat:.5f}, longitude "
                    f"{mlon:.5f}): for an MGRS map write 'projector_type: MGRS', 'vertical_datum: WGS84', "
                    f"'mgrs_grid: {mgrs_square(mlat, mlon)}'")
        raise LaneMapError(f"{folder}: no {PROJECTOR_FILE} and its nodes carry no local_x / local_y tags: the map "
                           f"frame is unknown (add {PROJECTOR_FILE} with projector_type MGRS, LocalCartesianUTM, "
                           f"TransverseMercator, LocalCartesian or Local){hint}")
    x, y, issues = _node_coordinates(nodes, info, str(info_path if info_path.is_file() else folder))
    xy = dict(zip(nodes.ids.tolist(), zip(x.tolist(), y.tolist())))
    lmap, errors = _load_osm(root, files[0] if len(files) == 1 else None, folder)
    for p in lmap.pointLayer:
        px, py = xy.get(p.id, (math.nan, math.nan))
        p.x, p.y = px, py
        if p.id not in xy:
            issues[p.id] = f"node {p.id} is not a node of the file"
    label = name if name is not None else f"Autoware map {folder.name} ({info.projector_type})"
    return lane_map_from_lanelet_map(lmap, label, "map", errors, issues)


# ====================================================================== Lanelet2's boost binary archive
BOOST_SIGNATURE = b"serialization::archive"
BOOST_MIN_VERSION = 10          # boost 1.54; the widths below hold from library version 8 on
WHEEL_ARCHIVE_VERSION = 19      # what the PyPI lanelet2 wheel's boost (1.81) writes and reads at most
_VARIANT = ("point", "linestring", "polygon", "lanelet", "area")   # lanelet::RuleParameter's alternatives


class ArchiveError(LaneMapError):
    """Data that is not a Lanelet2 map archive (or one this decoder does not understand)."""


@dataclass
class DecodedMap:
    """A Lanelet2 map archive as decoded by `decode_lanelet_map_bin`: the layers (lists of primitives,
    each a dict: ``id``, ``attributes`` and ``points`` / ``left`` / ``right`` / ``parameters`` ...; a
    line reference is ``(line, inverted)``), the archive's boost library version, and where the
    ``subtype`` of each regulatory element sits in the bytes (``subtype_spans``: regulatory element id
    -> (offset of the value's length field, the value)), and the bytes after the map."""

    version: int
    points: list = field(default_factory=list)
    linestrings: list = field(default_factory=list)
    polygons: list = field(default_factory=list)
    areas: list = field(default_factory=list)
    lanelets: list = field(default_factory=list)
    regulatory_elements: list = field(default_factory=list)
    subtype_spans: dict = field(default_factory=dict)
    trailing: bytes = b""


class _Decoder:
    """Reads what lanelet2_io/io_handlers/Serialize.h (lanelet2 1.2.3) writes through a boost
    binary_oarchive.

    boost's binary format (library versions 8 and up): the first object of a class saved *by value*
    is preceded by the class's tracking flag (1 byte) and version (uint32); a pointer starts with the
    class id (int16, -1 = null; a class not met before: then tracking flag + version). An object of a
    tracked class (by value or through a pointer) then has its object id (uint32): the next new id is
    followed by the object's data, an earlier id is a reference to that object. Class ids count every
    class in the order first met, object ids every tracked object. A collection is its count (uint64)
    and item version (uint32), then the items; a string its length (uint64) and bytes; a size_t 8
    bytes. Which classes are tracked is read from the archive (boost decides it per program)."""

    def __init__(self, data: bytes):
        self.d = data
        self.p = 0
        self.class_ids: dict[str, int] = {}
        self.tracked: dict[str, bool] = {}
        self.objects: list = []
        self.regelems: dict[int, dict] = {}
        self.spans: dict[int, tuple[int, str]] = {}
        self._fast_points = None            # the class id of PointData once a point's classes are all known

    # ------------------------------------------------------------ primitives
    def fail(self, what: str):
        raise ArchiveError(f"{what} (at byte {self.p} of {len(self.d)})")

    def take(self, n: int) -> int:
        p = self.p
        if n > len(self.d) - p:
            self.fail(f"the data ends inside the archive ({n} more bytes needed, {len(self.d) - p} left)")
        self.p = p + n
        return p

    def u8(self) -> int:
        return self.d[self.take(1)]

    def flag(self, what: str) -> bool:
        v = self.u8()
        if v > 1:
            self.p -= 1
            self.fail(f"{what}: expected a boolean (0 or 1), got {v}")
        return bool(v)

    def i16(self) -> int:
        return struct.unpack_from("<h", self.d, self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack_from("<I", self.d, self.take(4))[0]

    def i32(self) -> int:
        return struct.unpack_from("<i", self.d, self.take(4))[0]

    def i64(self) -> int:
        return struct.unpack_from("<q", self.d, self.take(8))[0]

    def f64x3(self) -> tuple[float, float, float]:
        return struct.unpack_from("<3d", self.d, self.take(24))

    def count(self, what: str, min_bytes: int) -> int:
        """A uint64 count of items of at least ``min_bytes`` each, which must fit in the bytes left."""
        n = struct.unpack_from("<Q", self.d, self.take(8))[0]
        if n * min_bytes > len(self.d) - self.p:
            self.p -= 8
            self.fail(f"{what}: a count of {n} cannot fit in the {len(self.d) - self.p - 8} bytes left")
        return n

    def string(self, what: str) -> str:
        n = self.count(what, 1)
        p = self.take(n)
        return self.d[p:p + n].decode("utf-8", errors="replace")

    # ------------------------------------------------------------ boost object framing
    def _class(self, cls: str) -> None:
        self.class_ids[cls] = len(self.class_ids)
        self.tracked[cls] = self.flag(f"the tracking flag of class {cls}")
        self.u32()                                             # the class version

    def _object(self, cls: str, load):
        """The object id of a tracked object, then a reference or the new object filled by ``load``."""
        oid = self.u32()
        if oid < len(self.objects):
            found = self.objects[oid]
            if found[0] != cls:
                self.p -= 4
                self.fail(f"a {cls} refers to object {oid}, which is a {found[0]}")
            return found[1]
        if oid != len(self.objects):
            self.p -= 4
            self.fail(f"a {cls} with object id {oid}: expected the new id {len(self.objects)} or an earlier one")
        slot = [cls, {}]                      # registered before its data, as boost does (cycles)
        self.objects.append(slot)
        slot[1] = value = load()
        return value

    def value(self, cls: str, load):
        """An object saved by value: ``load()`` decodes its data."""
        if cls not in self.class_ids:
            self._class(cls)
        return self._object(cls, load) if self.tracked[cls] else load()

    def pointer(self, cls: str, load):
        """A pointer to a ``cls``: None, an object decoded before, or a new one filled by ``load(obj)``
        (an object that another one may refer to while it is being filled)."""
        cid = self.i16()
        if cid == -1:
            return None
        if cls in self.class_ids:
            if cid != self.class_ids[cls]:
                self.p -= 2
                self.fail(f"a pointer to {cls} with class id {cid}, but that class has id {self.class_ids[cls]}")
        else:
            if cid != len(self.class_ids):
                self.p -= 2
                self.fail(f"a pointer to {cls} with class id {cid}, expected the new id {len(self.class_ids)}")
            self._class(cls)
        if not self.tracked[cls]:
            obj: dict = {}
            load(obj)
            return obj
        oid = self.u32()
        if oid < len(self.objects):
            found = self.objects[oid]
            if found[0] != cls:
                self.p -= 4
                self.fail(f"a pointer to {cls} refers to object {oid}, which is a {found[0]}")
            return found[1]
        if oid != len(self.objects):
            self.p -= 4
            self.fail(f"a pointer to {cls} with object id {oid}: expected the new id {len(self.objects)} "
                      "or an earlier one")
        obj = {}
        self.objects.append([cls, obj])
        load(obj)
        return obj

    def shared(self, cls: str, load):
        """A std::shared_ptr<cls> (by value; lanelet2 saves none null)."""
        def ptr():
            obj = self.pointer(cls, load)
            if obj is None:
                self.fail(f"a null shared_ptr<{cls}> (lanelet2 writes none)")
            return obj
        return self.value(f"shared_ptr<{cls}>", ptr)

    def vector(self, cls: str, item, min_bytes: int) -> list:
        def load():
            n = self.count(cls, min_bytes)
            self.u32()                                         # item version
            return [item() for _ in range(n)]
        return self.value(cls, load)

    # ------------------------------------------------------------ lanelet2's types
    def attributes(self, owner: str) -> dict:
        """An AttributeMap: name -> value; where each value sits in the bytes under key '\\0spans'."""
        def pair():
            key = self.string(f"an attribute name of {owner}")
            at = self.p
            val = self.value("Attribute", lambda: self.string(f"attribute {key!r} of {owner}"))
            return key, val, at

        def load():
            n = self.count(f"the attributes of {owner}", 16)
            self.u32()
            out, spans = {}, {}
            for _ in range(n):
                key, val, at = self.value("pair<string,Attribute>", pair)
                out[key] = val
                spans[key] = at
            out["\0spans"] = spans
            return out
        return self.value("AttributeMap", load)

    _POINT_CLASSES = ("Point3d", "shared_ptr<PointData>", "PointData", "AttributeMap", "pair<string,Attribute>",
                      "Attribute")

    def point(self):
        if self._fast_points:
            return self._point_fast()

        def load(o):
            o["id"] = self.i64()
            o["attributes"] = self.attributes(f"point {o['id']}")
            o["x"], o["y"], o["z"] = self.f64x3()
        out = self.value("Point3d", lambda: self.shared("PointData", load))
        ids, tr = self.class_ids, self.tracked
        if all(c in ids for c in self._POINT_CLASSES) and tr["PointData"] and not any(
                tr[c] for c in self._POINT_CLASSES if c != "PointData"):
            self._fast_points = ids["PointData"]        # every class of a point is known: the fast path
        return out

    def _point_fast(self):
        """`point` once its classes are known (points are most of a map): the same checks, inline."""
        d, p, end = self.d, self.p, len(self.d)
        if p + 6 > end:
            return self._point_slow_tail()
        cid, oid = struct.unpack_from("<hI", d, p)
        if cid != self._fast_points:
            return self._point_slow_tail()
        objects = self.objects
        if oid < len(objects):
            if objects[oid][0] != "PointData":
                return self._point_slow_tail()
            self.p = p + 6
            return objects[oid][1]
        if oid != len(objects) or p + 26 > end:
            return self._point_slow_tail()
        pid, n = struct.unpack_from("<qQ", d, p + 6)
        p += 26                                          # ids, count and the item version
        attrs = {}
        for _ in range(n):
            if p + 8 > end:
                return self._point_slow_tail()
            k = struct.unpack_from("<Q", d, p)[0]
            if k > end - p - 16:
                return self._point_slow_tail()
            key = d[p + 8:p + 8 + k].decode("utf-8", errors="replace")
            p += 8 + k
            v = struct.unpack_from("<Q", d, p)[0]
            if v > end - p - 8:
                return self._point_slow_tail()
            attrs[key] = d[p + 8:p + 8 + v].decode("utf-8", errors="replace")
            p += 8 + v
        if p + 24 > end:
            return self._point_slow_tail()
        x, y, z = struct.unpack_from("<3d", d, p)
        o = {"id": pid, "attributes": attrs, "x": x, "y": y, "z": z}
        objects.append(["PointData", o])
        self.p = p + 24
        return o

    def _point_slow_tail(self):
        """Something unusual at a point: decode it the general way (which names what is wrong)."""
        def load(o):
            o["id"] = self.i64()
            o["attributes"] = self.attributes(f"point {o['id']}")
            o["x"], o["y"], o["z"] = self.f64x3()
        return self.value("Point3d", lambda: self.shared("PointData", load))

    def _line_data(self, o):
        o["id"] = self.i64()
        o["attributes"] = self.attributes(f"line string {o['id']}")
        o["points"] = self.vector("vector<Point3d>", self.point, 3)

    def linestring(self, cls: str = "LineString3d"):
        """(line data, inverted) of a LineString3d (or Polygon3d)."""
        def load():
            inv = self.flag(f"the inversion flag of a {cls}")
            return self.shared("LineStringData", self._line_data), inv
        return self.value(cls, load)

    def polygon(self):
        return self.linestring("Polygon3d")

    def lines(self):
        return self.vector("vector<LineString3d>", self.linestring, 3)

    def area(self):
        def load(o):
            o["id"] = self.i64()
            o["attributes"] = self.attributes(f"area {o['id']}")
            o["inner"] = self.vector("vector<vector<LineString3d>>", self.lines, 12)
            o["outer"] = self.lines()
            o["regulatory_elements"] = self.regulatory_elements(f"area {o['id']}")
        return self.value("Area", lambda: self.shared("AreaData", load))

    def lanelet(self):
        """(lanelet data, inverted)."""
        def data(o):
            o["id"] = self.i64()
            o["attributes"] = self.attributes(f"lanelet {o['id']}")
            o["left"] = self.linestring()
            o["right"] = self.linestring()
            o["regulatory_elements"] = self.regulatory_elements(f"lanelet {o['id']}")
            o["centerline"] = self.linestring() if self.flag("the centre line flag of a lanelet") else None

        def load():
            inv = self.flag("the inversion flag of a lanelet")
            return self.shared("LaneletData", data), inv
        return self.value("Lanelet", load)

    def regulatory_elements(self, owner: str) -> list:
        n = self.count(f"the regulatory elements of {owner}", 8)
        return [self.regulatory_element() for _ in range(n)]

    def regulatory_element(self):
        def load():
            rid = self.i64()
            if rid in self.regelems:          # written once, then by its id only
                return self.regelems[rid]
            elem: dict = {"id": rid}
            self.regelems[rid] = elem

            def fill(o):
                o["id"] = self.i64()
                if o["id"] != rid:
                    self.fail(f"regulatory element {rid} holds the data of id {o['id']}")
                o["attributes"] = self.attributes(f"regulatory element {rid}")
                o["parameters"] = self.parameters(rid)
            data = self.shared("RegulatoryElementData", fill)
            elem.update(data)
            attrs = data.get("attributes", {})
            if "subtype" in attrs:
                self.spans[rid] = (attrs["\0spans"]["subtype"], attrs["subtype"])
            return elem
        return self.value("RegulatoryElementPtr", load)

    def parameters(self, rid: int) -> dict:
        def pair():
            role = self.string(f"a role of regulatory element {rid}")
            return role, self.vector("vector<RuleParameter>", self.rule_parameter, 5)

        def load():
            n = self.count(f"the parameters of regulatory element {rid}", 16)
            self.u32()
            out = {}
            for _ in range(n):                 # a plain loop: no C frames between nested elements
                role, params = self.value("pair<string,RuleParameters>", pair)
                out[role] = params
            return out
        return self.value("RuleParameterMap", load)

    def rule_parameter(self):
        def load():
            which = self.i32()
            if not 0 <= which < len(_VARIANT):
                self.p -= 4
                self.fail(f"a rule parameter of kind {which} (lanelet2 has {len(_VARIANT)})")
            kind = _VARIANT[which]
            if kind == "point":
                return kind, self.point()
            if kind == "linestring":
                return kind, self.linestring()
            if kind == "polygon":
                return kind, self.polygon()
            if kind == "lanelet":
                return kind, self.value("WeakLanelet", self.lanelet)
            return kind, self.value("WeakArea", self.area)
        return self.value("RuleParameter", load)

    # ------------------------------------------------------------ the archive
    def header(self) -> int:
        if len(self.d) < 8 + len(BOOST_SIGNATURE) + 2 + 4 + 4:
            raise ArchiveError(f"{len(self.d)} bytes: too short for a boost binary archive")
        n = struct.unpack_from("<Q", self.d, 0)[0]
        if n != len(BOOST_SIGNATURE) or self.d[8:8 + n] != BOOST_SIGNATURE:
            raise ArchiveError("not a boost binary archive (no 'serialization::archive' signature at the start)")
        self.p = 8 + n
        version = struct.unpack_from("<H", self.d, self.take(2))[0]
        sizes = tuple(self.d[self.take(4):self.p])
        if sizes != (4, 8, 4, 8):
            self.fail(f"an archive of a platform with other type sizes (int, long, float, double: {sizes}; "
                      "this reads 4, 8, 4, 8)")
        if self.i32() != 1:
            self.fail("an archive of the other byte order")
        if version < BOOST_MIN_VERSION:
            raise ArchiveError(f"a boost archive of library version {version} (older than boost 1.54); this "
                               f"reads {BOOST_MIN_VERSION} and up")
        return version

    def lanelet_map(self) -> DecodedMap:
        out = DecodedMap(self.header())

        def layer(what, item, min_bytes):
            return [item() for _ in range(self.count(what, min_bytes))]

        def load():
            out.points = layer("the point layer", self.point, 30)
            out.linestrings = layer("the line string layer", self.linestring, 7)
            out.polygons = layer("the polygon layer", self.polygon, 7)
            out.areas = layer("the area layer", self.area, 6)
            out.lanelets = layer("the lanelet layer", self.lanelet, 7)
            out.regulatory_elements = layer("the regulatory element layer", self.regulatory_element, 8)
        self.value("LaneletMap", load)
        out.subtype_spans = dict(self.spans)
        out.trailing = bytes(self.d[self.p:])
        return out


@contextmanager
def _deep_recursion(limit: int = 200_000):
    """Regulatory elements nest lanelets that nest regulatory elements: the decoder recurses as deep as
    the archive does (Python 3.11's Python-to-Python calls use no C stack)."""
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, limit))
    try:
        yield
    finally:
        sys.setrecursionlimit(old)


def _as_bytes(data) -> bytes:
    if isinstance(data, (bytes, bytearray, memoryview)):
        return bytes(data)
    if isinstance(data, str):
        raise LaneMapError("a LaneletMapBin's data must be bytes (the uint8[] field), got a str")
    try:
        view = memoryview(data)               # array.array('B'), numpy uint8 arrays
    except TypeError:
        view = None
    if view is not None:
        if view.itemsize != 1:
            raise LaneMapError(f"a LaneletMapBin's data must be bytes (uint8), got items of {view.itemsize} bytes")
        return view.tobytes()
    try:
        return bytes(data)                    # a list of ints 0..255
    except (TypeError, ValueError) as exc:
        raise LaneMapError(f"a LaneletMapBin's data must be bytes (uint8[]), got {type(data).__name__} "
                           f"({exc})") from None


def decode_lanelet_map_bin(data) -> DecodedMap:
    """The archive decoded (`DecodedMap`); ArchiveError (a LaneMapError) for data that is not a
    Lanelet2 map archive, naming the first thing wrong and the byte offset."""
    data = _as_bytes(data)
    dec = _Decoder(data)
    try:
        with _deep_recursion():
            return dec.lanelet_map()
    except RecursionError:
        raise ArchiveError("the archive nests deeper than this decoder follows") from None


def _patch_subtypes(data: bytes, spans: dict) -> bytes:
    """``data`` with the subtype of the given regulatory elements (id -> (offset, subtype)) set to
    lanelet2's generic one: each is a uint64 length and the bytes, which this splices."""
    out, last = bytearray(), 0
    new = GENERIC_REGELEM.encode()
    for at, _ in sorted(spans.values()):
        n = struct.unpack_from("<Q", data, at)[0]
        out += data[last:at]
        out += struct.pack("<Q", len(new)) + new
        last = at + 8 + n
    out += data[last:]
    return bytes(out)


def _load_bin(data: bytes):
    _lanelet2()
    import lanelet2

    with tempfile.TemporaryDirectory(prefix="lanelet_map_bin_") as tmp:
        path = Path(tmp) / "map.bin"
        path.write_bytes(data)
        return lanelet2.io.load(str(path))


def _clean(attrs: dict) -> dict:
    return {k: v for k, v in attrs.items() if not k.startswith("\0")}


def _map_from_decoded(dec: DecodedMap):
    """A lanelet2 LaneletMap of the decoded lanelets (their bounds and points; no regulatory elements)."""
    _lanelet2()
    from lanelet2.core import AttributeMap, Lanelet, LaneletMap, LineString3d, Point3d

    points: dict[int, object] = {}
    lines: dict[int, object] = {}

    def point(o):
        key = id(o)
        if key not in points:
            points[key] = Point3d(o["id"], o["x"], o["y"], o["z"], AttributeMap(_clean(o["attributes"])))
        return points[key]

    def line(ref):
        data, inv = ref
        key = id(data)
        if key not in lines:
            lines[key] = LineString3d(data["id"], [point(p) for p in data["points"]],
                                      AttributeMap(_clean(data["attributes"])))
        return lines[key].invert() if inv else lines[key]

    lmap = LaneletMap()
    for data, inv in dec.lanelets:
        ll = Lanelet(data["id"], line(data["left"]), line(data["right"]), AttributeMap(_clean(data["attributes"])))
        lmap.add(ll.invert() if inv else ll)
    return lmap


def read_lanelet_map_bin(data, name: str = "LaneletMapBin", frame_id: str = "map") -> LaneMap:
    """The vehicle lanes of a LaneletMapBin's ``data`` (Lanelet2's boost binary archive of the map, as
    Autoware's map loader publishes it on /map/vector_map), in that map's frame (module docstring).
    LaneMapError for empty data, more than `MAX_BIN_BYTES`, data that is not a Lanelet2 map archive, or a
    map without usable vehicle lanes."""
    try:
        size = memoryview(data).nbytes                 # before any copy
    except TypeError:
        size = len(data) if hasattr(data, "__len__") else 0
    if size > MAX_BIN_BYTES:
        raise LaneMapError(f"{name}: {size / 2 ** 20:.0f} MiB of map data, more than the {MAX_BIN_BYTES / 2 ** 20:.0f} "
                           "MiB a LaneletMapBin may hold here")
    try:
        data = _as_bytes(data)
    except LaneMapError as exc:
        raise LaneMapError(f"{name}: {exc}") from None
    if not data:
        raise LaneMapError(f"{name}: the LaneletMapBin holds no data (an empty map message)")
    try:
        dec = decode_lanelet_map_bin(data)
    except ArchiveError as exc:
        raise LaneMapError(f"{name}: not a Lanelet2 map archive: {exc}") from None
    if not dec.lanelets:
        raise LaneMapError(f"{name}: the map archive holds no lanelets ({len(dec.points)} points, "
                           f"{len(dec.linestrings)} line strings)")
    _lanelet2()
    notes = []
    if len(dec.trailing) not in (0, 8):
        notes.append(MapNote("", f"Lanelet2 binary: {len(dec.trailing)} bytes after the map (Autoware appends 8, its "
                                 "id counter) were not read"))
    lmap, reason = None, ""
    if dec.version <= WHEEL_ARCHIVE_VERSION:
        unknown = {r: s for r, s in dec.subtype_spans.items() if s[1] not in LANELET2_REGELEMS}
        attempts = [unknown] + ([dec.subtype_spans] if len(unknown) < len(dec.subtype_spans) else [])
        for spans in attempts:
            try:
                lmap = _load_bin(_patch_subtypes(data, spans) if spans else data)
                break
            except (RuntimeError, MemoryError, ValueError, IndexError) as exc:   # boost.python's translations
                reason = f"lanelet2 refuses it: {' '.join(str(exc).split())}"
    else:
        reason = (f"its boost archive version {dec.version} is newer than the {WHEEL_ARCHIVE_VERSION} the lanelet2 "
                  "wheel reads")
    if lmap is None:
        lmap = _map_from_decoded(dec)
        notes.append(MapNote("", f"Lanelet2 binary: read by this module's own decoder, without regulatory elements "
                                 f"({reason})"))
    return lane_map_from_lanelet_map(lmap, name, frame_id, None, None, notes)
