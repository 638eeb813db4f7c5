"""Autoware map folders and LaneletMapBin archives as lane maps (driving_intention/maps/autoware.py).

The maps are Autoware-shaped and written here: nodes with lat / lon and local_x / local_y / ele tags,
line_thin dashed / solid ways, one-way road lanelets of a three-lane road whose right lane ends (a lane
drop) and whose lanes are split into consecutive lanelets, a crosswalk lanelet with Autoware's
``crosswalk`` regulatory element, a ``detection_area`` and an Autoware-style ``traffic_light``. The
latitudes / longitudes are made with lanelet2's own (GeographicLib) projectors where lanelet2 has one,
so the projections of maps/autoware.py are checked against an independent implementation; MGRS is also
checked against published reference points.
"""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from driving_intention.lane_maps import load_lane_map
from driving_intention.lanes import LaneMapError

lanelet2 = pytest.importorskip("lanelet2", reason="the lanelet2 wheel (requirements.txt) is not installed")
from lanelet2.core import (AttributeMap, BasicPoint3d, GPSPoint, Lanelet, LaneletMap, LineString3d,  # noqa: E402
                           Point3d, Polygon3d, RightOfWay, TrafficLight)
from lanelet2.io import Origin  # noqa: E402
from lanelet2.projection import LocalCartesianProjector, UtmProjector  # noqa: E402

from driving_intention.maps import autoware  # noqa: E402
from driving_intention.maps.autoware import (LANELET2_REGELEMS, MAX_BIN_BYTES, ProjectorInfo,  # noqa: E402
                                             decode_lanelet_map_bin, mgrs_square, parse_mgrs_square,
                                             read_autoware_map_folder, read_lanelet_map_bin, tm_forward, tm_inverse,
                                             utm_forward)

W = 3.5                                   # lane width [m]
TOKYO = (35.6762, 139.6503)               # Autoware's example map_origin
SQUARE_54SUE = (300_000.0, 3_900_000.0)   # by hand: zone 54 columns S-Z -> U = 3rd (300 km); rows of an even
#                                           zone start at F -> E is the 19th row of the 2000 km cycle: 1900 km
#                                           + 2000 km (Tokyo lies near 3950 km north)


# ---------------------------------------------------------------------- an Autoware-shaped road
class Road:
    """Nodes (local metric x, y, ele), ways and relations of a small Autoware map, and what it should give.

    Three lanes L (left), M, R between y = 0 and y = -3W, in sections a (x 0-100), b (100-160) and c
    (160-260): every lane is split into one lanelet per section (L_a -> L_b -> L_c); R ends after b
    (a lane drop: R_b has no successor, its neighbour M_b goes on into M_c). In c, M's right line is
    solid (the road edge). A crosswalk lanelet crosses section c, with Autoware's crosswalk regulatory
    element (referred to by L_c and M_c); M_a has a detection_area, L_b an Autoware traffic light."""

    def __init__(self, base=(0.0, 0.0)):
        self.base = np.asarray(base, dtype=float)
        self.nodes: dict[int, tuple[float, float, float]] = {}
        self._node_at: dict[tuple[float, float], int] = {}
        self.ways: list[tuple[int, list[int], dict]] = []
        self.relations: list[tuple[int, list[tuple[str, int, str]], dict]] = []
        self.lanelets: dict[str, int] = {}
        self.geometry: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._next = 100
        self.build()

    def _id(self) -> int:
        self._next += 1
        return self._next

    def node(self, x, y, ele=None) -> int:
        key = (round(float(x), 6), round(float(y), 6))
        if key not in self._node_at:
            nid = self._id()
            self._node_at[key] = nid
            self.nodes[nid] = (float(x) + self.base[0], float(y) + self.base[1],
                               12.5 + 0.01 * float(x) if ele is None else ele)
        return self._node_at[key]

    def way(self, xy, **tags) -> int:
        wid = self._id()
        self.ways.append((wid, [self.node(x, y) for x, y in xy], tags))
        return wid

    def xy(self, wid) -> np.ndarray:
        refs = next(r for w, r, _ in self.ways if w == wid)
        return np.array([self.nodes[n][:2] for n in refs])

    def relation(self, members, **tags) -> int:
        rid = self._id()
        self.relations.append((rid, members, tags))
        return rid

    def lanelet(self, name, left, right, regelems=(), **tags) -> int:
        attrs = {"type": "lanelet", "subtype": "road", "one_way": "yes", "location": "urban", "speed_limit": "50",
                 **tags}
        members = [("way", left, "left"), ("way", right, "right")] + [("relation", r, "regulatory_element")
                                                                       for r in regelems]
        rid = self.relation(members, **attrs)
        self.lanelets[name] = rid
        self.geometry[name] = (self.xy(left), self.xy(right))
        return rid

    def build(self):
        sections = {"a": (0.0, 100.0), "b": (100.0, 160.0), "c": (160.0, 260.0)}
        lines = {}
        for s, (x0, x1) in sections.items():
            xs = np.linspace(x0, x1, 5)
            for k in range(4 if s != "c" else 3):
                sub = "dashed" if k in (1, 2) and not (s == "c" and k == 2) else "solid"
                lines[s, k] = self.way([(x, -k * W) for x in xs], type="line_thin", subtype=sub)
        stop_a = self.way([(90.0, -W), (90.0, -2 * W)], type="stop_line")
        area = self.way([(92.0, -W - 0.3), (98.0, -W - 0.3), (98.0, -2 * W + 0.3), (92.0, -2 * W + 0.3),
                         (92.0, -W - 0.3)], type="detection_area", area="yes")
        area_ways = [w for w in self.ways if w[0] == area][0]
        area_ways[1][-1] = area_ways[1][0]              # a closed way
        self.detection_area = self.relation([("way", area, "refers"), ("way", stop_a, "ref_line")],
                                            type="regulatory_element", subtype="detection_area")
        light = self.way([(158.0, 4.0), (158.0, 4.5)], type="traffic_light", subtype="red_yellow_green", height="0.5")
        bulbs = self.way([(158.0, 4.05), (158.0, 4.25), (158.0, 4.45)], type="light_bulbs")
        stop_b = self.way([(155.0, 0.0), (155.0, -W)], type="stop_line")
        self.traffic_light = self.relation([("way", light, "refers"), ("way", stop_b, "ref_line"),
                                            ("way", bulbs, "light_bulbs")],
                                           type="regulatory_element", subtype="traffic_light")
        cw_left = self.way([(200.0, -2 * W - 1.0), (200.0, 1.0)], type="line_thin", subtype="solid")
        cw_right = self.way([(204.0, -2 * W - 1.0), (204.0, 1.0)], type="line_thin", subtype="solid")
        cw_poly = self.way([(200.0, 1.0), (204.0, 1.0), (204.0, -2 * W - 1.0), (200.0, -2 * W - 1.0), (200.0, 1.0)],
                           type="crosswalk_polygon", area="yes")
        cw_ways = [w for w in self.ways if w[0] == cw_poly][0]
        cw_ways[1][-1] = cw_ways[1][0]
        stop_c = self.way([(196.0, 0.0), (196.0, -2 * W)], type="stop_line")
        crosswalk = self.relation([("way", cw_right, "left"), ("way", cw_left, "right")], type="lanelet",
                                  subtype="crosswalk", one_way="no", **{"participant:pedestrian": "yes"})
        self.lanelets["crosswalk"] = crosswalk
        self.crosswalk = self.relation([("relation", crosswalk, "refers"), ("way", stop_c, "ref_line"),
                                        ("way", cw_poly, "crosswalk_polygon")],
                                       type="regulatory_element", subtype="crosswalk")
        for s in sections:
            regs = {"a": {"M": [self.detection_area]}, "b": {"L": [self.traffic_light]},
                    "c": {"L": [self.crosswalk], "M": [self.crosswalk]}}[s]
            self.lanelet(f"L_{s}", lines[s, 0], lines[s, 1], regs.get("L", ()))
            self.lanelet(f"M_{s}", lines[s, 1], lines[s, 2], regs.get("M", ()))
            if s != "c":
                self.lanelet(f"R_{s}", lines[s, 2], lines[s, 3], regs.get("R", ()))

    # the lanes' topology: name -> (left, right, successors)
    TOPOLOGY = {
        "L_a": (None, "M_a", ["L_b"]), "M_a": ("L_a", "R_a", ["M_b"]), "R_a": ("M_a", None, ["R_b"]),
        "L_b": (None, "M_b", ["L_c"]), "M_b": ("L_b", "R_b", ["M_c"]), "R_b": ("M_b", None, []),
        "L_c": (None, "M_c", []), "M_c": ("L_c", None, []),
    }

    def osm(self, latlon, local=True, lat_digits=12, drop_local=(), shift_local=None, extra="") -> str:
        """The .osm text; ``latlon(x, y, ele)`` -> (lat, lon) arrays (None: no lat / lon attributes)."""
        ids = sorted(self.nodes)
        xyz = np.array([self.nodes[i] for i in ids])
        ll = latlon(xyz[:, 0], xyz[:, 1], xyz[:, 2]) if latlon is not None else None
        out = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="test_autoware_map">',
               '  <MetaInfo format_version="1" map_version="7"/>']
        for k, nid in enumerate(ids):
            x, y, ele = (float(v) for v in xyz[k])
            pos = f' lat="{ll[0][k]:.{lat_digits}f}" lon="{ll[1][k]:.{lat_digits}f}"' if ll is not None else ""
            tags = []
            if local and nid not in drop_local:
                lx, ly = (x, y) if shift_local is None or nid != shift_local[0] else (x + shift_local[1], y)
                tags += [f'<tag k="local_x" v="{lx!r}"/>', f'<tag k="local_y" v="{ly!r}"/>']
            tags.append(f'<tag k="ele" v="{ele!r}"/>')
            out.append(f'  <node id="{nid}"{pos}>{"".join(tags)}</node>')
        for wid, refs, tags in self.ways:
            nds = "".join(f'<nd ref="{r}"/>' for r in refs)
            tg = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
            out.append(f'  <way id="{wid}">{nds}{tg}</way>')
        for rid, members, tags in self.relations:
            ms = "".join(f'<member type="{t}" ref="{r}" role="{role}"/>' for t, r, role in members)
            tg = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
            out.append(f'  <relation id="{rid}">{ms}{tg}</relation>')
        out.append(extra)
        out.append("</osm>")
        return "\n".join(out) + "\n"

    def folder(self, path, latlon, projector: str | None, **kw):
        path.mkdir(parents=True, exist_ok=True)
        (path / "lanelet2_map.osm").write_text(self.osm(latlon, **kw))
        if projector is not None:
            (path / "map_projector_info.yaml").write_text(projector)
        return path


def check_lanes(lm, road: Road, atol=1e-3):
    """The lane map holds the road's 8 lanes with their geometry (in the road's frame) and topology."""
    ids = {name: str(rid) for name, rid in road.lanelets.items()}
    names = {v: k for k, v in ids.items()}
    assert lm.frame_id == "map"
    assert sorted(names[lane.lane_id] for lane in lm.lanes) == sorted(Road.TOPOLOGY)
    for name, (left, right, succ) in Road.TOPOLOGY.items():
        lane = lm.lanes[lm.index[ids[name]]]
        assert lane.left_neighbour == (ids[left] if left else None), name
        assert lane.right_neighbour == (ids[right] if right else None), name
        assert lane.successors == [ids[s] for s in succ], name
        gl, gr = road.geometry[name]
        np.testing.assert_allclose(lane.left, gl, atol=atol, rtol=0)
        np.testing.assert_allclose(lane.right, gr, atol=atol, rtol=0)


def utm_latlon(origin, base_utm=None):
    """lat / lon from local metres with lanelet2's UtmProjector: relative to ``origin`` or, with
    ``base_utm``, absolute UTM coordinates (x + base_utm) in the origin's zone."""
    proj = UtmProjector(Origin(*origin), base_utm is None, False)
    bx, by = (0.0, 0.0) if base_utm is None else base_utm

    def f(x, y, ele):
        g = [proj.reverse(BasicPoint3d(float(a) + bx, float(b) + by, 0.0)) for a, b in zip(x, y)]
        return np.array([p.lat for p in g]), np.array([p.lon for p in g])
    return f


def mgrs_yaml(grid="54SUE"):
    return f"projector_type: MGRS\nvertical_datum: WGS84\nmgrs_grid: {grid}\n"


def origin_yaml(kind, lat, lon, extra=""):
    return (f"projector_type: {kind}\nvertical_datum: WGS84\nmap_origin:\n  latitude: {lat!r}\n"
            f"  longitude: {lon!r}\n  altitude: 0.0\n{extra}")


# ---------------------------------------------------------------------- projections
def test_mgrs_matches_published_reference_points():
    # Palantir's MGRS docs: 4Q FJ 12345 67890 <-> (21.409796671597924, -157.91608117421092)
    # the mgrs package (GeoTrans) docs: (42.0, -93.0) -> 15TWG 00000 49776 (truncated to metres)
    # Autoware's own projector test: (35.652832, 139.839478) is 54SUE 94946 46063 (truncated)
    cases = [((21.409796671597924, -157.91608117421092), "04QFJ", (12345.0, 67890.0), 0.01),
             ((42.0, -93.0), "15TWG", (0.0, 49776.0), None),
             ((35.652832, 139.839478), "54SUE", (94946.0, 46063.0), None)]
    for (lat, lon), grid, (ex, ey), tol in cases:
        assert mgrs_square(lat, lon) == grid
        x, y = ProjectorInfo("MGRS", mgrs_grid=grid).project(lat, lon)
        if tol is not None:
            assert abs(x - ex) < tol and abs(y - ey) < tol
        else:                                    # the references truncate to whole metres
            assert math.floor(x + 1e-6) == ex and math.floor(y) == ey
    sq = parse_mgrs_square("54SUE")
    assert (sq.zone, sq.north, sq.easting, sq.northing) == (54, True, *SQUARE_54SUE)
    assert parse_mgrs_square("4qfj ").name == "04QFJ"


def test_mgrs_squares_contain_their_points():
    rng = np.random.default_rng(7)
    for lat, lon in zip(rng.uniform(-79.9, 83.9, 400), rng.uniform(-180, 180, 400)):
        sq = parse_mgrs_square(mgrs_square(lat, lon))
        e, n = utm_forward(lat, lon, sq.zone, sq.north)
        assert 0 <= e - sq.easting < 1e5 and 0 <= n - sq.northing < 1e5, (lat, lon, sq)


@pytest.mark.parametrize("origin", [TOKYO, (49.0, 8.4), (-33.87, 151.21), (61.0, 5.5), (78.2, 15.6), (0.3, -78.5)])
def test_utm_and_local_cartesian_match_lanelet2(origin):
    rng = np.random.default_rng(3)
    lat = origin[0] + rng.uniform(-0.3, 0.3, 40)
    lon = origin[1] + rng.uniform(-0.6, 0.6, 40)
    ele = rng.uniform(-10, 300, 40)
    utm = UtmProjector(Origin(*origin))
    ref = np.array([[utm.forward(GPSPoint(a, b, 0)).x, utm.forward(GPSPoint(a, b, 0)).y] for a, b in zip(lat, lon)])
    x, y = ProjectorInfo("LocalCartesianUTM", origin=(*origin, 0.0)).project(lat, lon)
    assert np.hypot(x - ref[:, 0], y - ref[:, 1]).max() < 1e-3
    lc = LocalCartesianProjector(Origin(*origin, 0.0))
    ref = np.array([[lc.forward(GPSPoint(a, b, h)).x, lc.forward(GPSPoint(a, b, h)).y]
                    for a, b, h in zip(lat, lon, ele)])
    x, y = ProjectorInfo("LocalCartesian", origin=(*origin, 0.0)).project(lat, lon, ele)
    assert np.hypot(x - ref[:, 0], y - ref[:, 1]).max() < 1e-3


def test_transverse_mercator():
    # on a UTM zone's meridian with UTM's scale it is UTM (less the false easting and the origin's northing)
    lat0, lon0 = 35.5, 141.0                     # zone 54's meridian
    utm = UtmProjector(Origin(lat0, lon0))
    rng = np.random.default_rng(5)
    lat, lon = lat0 + rng.uniform(-0.5, 0.5, 30), lon0 + rng.uniform(-2.5, 2.5, 30)
    x, y = ProjectorInfo("TransverseMercator", origin=(lat0, lon0, 0.0), scale_factor=0.9996).project(lat, lon)
    ref = np.array([[utm.forward(GPSPoint(a, b, 0)).x, utm.forward(GPSPoint(a, b, 0)).y] for a, b in zip(lat, lon)])
    assert np.hypot(x - ref[:, 0], y - ref[:, 1]).max() < 1e-3
    # the inverse, anywhere
    for k0, cm in ((0.9996, 139.6503), (1.0, -71.2), (0.9999, 8.4)):
        la, lo = 30 + rng.uniform(-40, 40, 50), cm + rng.uniform(-5, 5, 50)
        bx, by = tm_forward(la, lo, cm, k0)
        la2, lo2 = tm_inverse(bx, by, cm, k0)
        assert np.abs(la2 - la).max() < 1e-10 and np.abs(lo2 - lo).max() < 1e-10
    # Autoware's own test: the origin projects to (0, 0)
    x, y = ProjectorInfo("TransverseMercator", origin=(35.652832, 139.839478, 0.0), scale_factor=0.9996).project(
        35.652832, 139.839478)
    assert abs(x) < 1e-6 and abs(y) < 1e-6


# ---------------------------------------------------------------------- map folders, per projector type
def test_local_folder(tmp_path):
    road = Road(base=(1234.5, -6789.25))
    unrelated = utm_latlon(TOKYO)                # Local: whatever the lat / lon, the local tags are the frame
    folder = road.folder(tmp_path / "map", unrelated, "projector_type: Local\n")
    lm = read_autoware_map_folder(folder)
    check_lanes(lm, road, atol=0.0)
    assert lm.notes() == []
    assert "Local" in lm.name
    # Autoware's deprecated spelling; and the dispatch of load_lane_map for a directory
    (folder / "map_projector_info.yaml").write_text("projector_type: local\n")
    lm2 = load_lane_map(folder)
    check_lanes(lm2, road, atol=0.0)
    assert lm2.digest() == lm.digest()


def test_no_projector_file(tmp_path):
    road = Road(base=(10.0, 20.0))
    folder = road.folder(tmp_path / "local", utm_latlon(TOKYO), None)
    check_lanes(read_autoware_map_folder(folder), road, atol=0.0)      # local_x / local_y: read as Local
    folder = road.folder(tmp_path / "latlon", utm_latlon(TOKYO), None, local=False)
    with pytest.raises(LaneMapError, match=r"no map_projector_info\.yaml and its nodes carry no local_x / local_y.*"
                                           r"MGRS square 54SUE"):
        read_autoware_map_folder(folder)


def test_mgrs_folder(tmp_path):
    base = (45_123.25, 62_345.5)                 # inside 54SUE (Tokyo)
    road = Road(base=base)
    latlon = utm_latlon(TOKYO, base_utm=SQUARE_54SUE)   # absolute UTM of zone 54 by lanelet2
    lm = read_autoware_map_folder(road.folder(tmp_path / "tags", latlon, mgrs_yaml()))
    check_lanes(lm, road, atol=0.0)              # the local_x / local_y tags, checked against the lat / lon
    lm2 = read_autoware_map_folder(road.folder(tmp_path / "latlon", latlon, mgrs_yaml(), local=False))
    check_lanes(lm2, road, atol=1e-3)            # from lat / lon alone: the same frame
    assert lm.notes() == [] and lm2.notes() == []


def test_mgrs_local_tags_must_agree_with_lat_lon(tmp_path):
    base = (45_000.0, 62_000.0)
    road = Road(base=base)
    node = sorted(road.nodes)[7]
    latlon = utm_latlon(TOKYO, base_utm=SQUARE_54SUE)
    folder = road.folder(tmp_path / "ok", latlon, mgrs_yaml(), shift_local=(node, 0.6))
    read_autoware_map_folder(folder)             # 0.6 m: within CROSSCHECK_M
    folder = road.folder(tmp_path / "bad", latlon, mgrs_yaml(), shift_local=(node, 2.5))
    with pytest.raises(LaneMapError, match=rf"node {node}: its local_x / local_y .* are 2\.50 m apart .*disagree"):
        read_autoware_map_folder(folder)
    folder = road.folder(tmp_path / "square", latlon, mgrs_yaml("54SVE"), local=False)
    with pytest.raises(LaneMapError, match=r"nodes lie in MGRS square 54SUE .*is mgrs_grid the map's square"):
        read_autoware_map_folder(folder)


def test_local_cartesian_utm_folder(tmp_path):
    road = Road(base=(35.0, -22.0))
    lat0, lon0 = TOKYO
    folder = road.folder(tmp_path / "map", utm_latlon(TOKYO), origin_yaml("LocalCartesianUTM", lat0, lon0),
                         local=False)
    lm = read_autoware_map_folder(folder)
    check_lanes(lm, road, atol=1e-3)             # the frame of lanelet2's UtmProjector at map_origin
    assert lm.notes() == []
    # local_x / local_y are not used for this type (Autoware projects lat / lon): wrong tags change nothing
    folder = road.folder(tmp_path / "tags", utm_latlon(TOKYO), origin_yaml("LocalCartesianUTM", lat0, lon0),
                         shift_local=(sorted(road.nodes)[3], 50.0))
    check_lanes(read_autoware_map_folder(folder), road, atol=1e-3)


def test_transverse_mercator_folder(tmp_path):
    road = Road(base=(-40.0, 15.0))
    lat0, lon0 = TOKYO                           # not a UTM meridian: TM differs from UTM here

    def tm_latlon(x, y, ele):
        _, y0 = tm_forward(lat0, lon0, lon0, 0.9996)
        return tm_inverse(x, y + y0, lon0, 0.9996)
    folder = road.folder(tmp_path / "map", tm_latlon, origin_yaml("TransverseMercator", lat0, lon0), local=False)
    lm = read_autoware_map_folder(folder)
    check_lanes(lm, road, atol=1e-3)
    # the same nodes read as LocalCartesianUTM: rotated by the meridian convergence (~0.6 deg here)
    (folder / "map_projector_info.yaml").write_text(origin_yaml("LocalCartesianUTM", lat0, lon0))
    utm = read_autoware_map_folder(folder)
    far = lm.lanes[-1].left[-1], utm.lanes[-1].left[-1]
    assert np.hypot(*(far[0] - far[1])) > 1.0
    # scale_factor is TransverseMercator's
    (folder / "map_projector_info.yaml").write_text(origin_yaml("TransverseMercator", lat0, lon0,
                                                                "scale_factor: 1.0\n"))
    one = read_autoware_map_folder(folder)
    np.testing.assert_allclose(one.lanes[0].left, lm.lanes[0].left / 0.9996, atol=2e-3)


def test_local_cartesian_folder(tmp_path):
    road = Road(base=(5.0, 5.0))
    proj = LocalCartesianProjector(Origin(*TOKYO, 0.0))

    def lc_latlon(x, y, ele):
        g = [proj.reverse(BasicPoint3d(a, b, h)) for a, b, h in zip(x, y, ele)]
        return np.array([p.lat for p in g]), np.array([p.lon for p in g])
    folder = road.folder(tmp_path / "map", lc_latlon, origin_yaml("LocalCartesian", *TOKYO), local=False)
    check_lanes(read_autoware_map_folder(folder), road, atol=1e-3)


# ---------------------------------------------------------------------- bad projector files, bad folders
@pytest.mark.parametrize("text, message", [
    ("vertical_datum: WGS84\n", r"no projector_type \(one of MGRS, LocalCartesianUTM"),
    ("projector_type: UTM\n", r"unknown projector_type 'UTM' \(Autoware knows MGRS"),
    ("projector_type: mgrs\nmgrs_grid: 54SUE\n", r"unknown projector_type 'mgrs' .*did you mean 'MGRS'"),
    ("projector_type: MGRS\nvertical_datum: WGS84\n", r"projector_type MGRS needs mgrs_grid"),
    ("projector_type: MGRS\nmgrs_grid: 54SAE\n", r"column letter 'A' does not occur in zone 54"),
    ("projector_type: MGRS\nmgrs_grid: 54SUE1234\n", r"mgrs_grid must be a 100 km MGRS square"),
    ("projector_type: MGRS\nmgrs_grid: 54ZUE\n", r"'Z' is not a latitude band"),
    ("projector_type: TransverseMercator\nvertical_datum: WGS84\n", r"TransverseMercator needs map_origin"),
    ("projector_type: LocalCartesianUTM\nmap_origin: {latitude: 95.0, longitude: 139.0}\n",
     r"map_origin.latitude must be in \(-90, 90\)"),
    ("projector_type: LocalCartesianUTM\nmap_origin: {latitude: 35.0, longitude: east}\n",
     r"map_origin.longitude must be a finite number"),
    ("projector_type: TransverseMercator\nmap_origin: {latitude: 35.0, longitude: 139.0}\nscale_factor: 0\n",
     r"scale_factor must be in \(0, 2\]"),
    ("- projector_type: MGRS\n", r"expected a mapping with projector_type"),
    ("projector_type: [MGRS\n", r"not valid YAML"),
])
def test_bad_projector_files(tmp_path, text, message):
    road = Road()
    folder = road.folder(tmp_path / "map", utm_latlon(TOKYO), text)
    with pytest.raises(LaneMapError, match=message):
        read_autoware_map_folder(folder)


def test_bad_folders(tmp_path):
    with pytest.raises(LaneMapError, match="Autoware map folder not found"):
        read_autoware_map_folder(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "map_projector_info.yaml").write_text("projector_type: Local\n")
    with pytest.raises(LaneMapError, match=r"no Lanelet2 map \(lanelet2_map.osm, or one \*.osm file\)"):
        read_autoware_map_folder(tmp_path / "empty")
    road = Road()
    two = tmp_path / "two"
    two.mkdir()
    for n in ("a.osm", "b.osm"):
        (two / n).write_text(road.osm(utm_latlon(TOKYO)))
    with pytest.raises(LaneMapError, match="2 .osm files .* none named lanelet2_map.osm"):
        read_autoware_map_folder(two)
    (two / "b.osm").unlink()                     # a single .osm of another name is the map
    check_lanes(read_autoware_map_folder(two), road, atol=0.0)
    (two / "a.osm").write_text("this is not xml")
    with pytest.raises(LaneMapError, match="not a Lanelet2 map"):
        read_autoware_map_folder(two)


def test_divided_map_folder(tmp_path):
    road = Road(base=(100.0, 200.0))
    text = road.osm(utm_latlon(TOKYO)).splitlines()
    head, body, tail = text[:3], text[3:-1], text[-1:]
    parts = tmp_path / "map" / "lanelet2_map.osm"
    parts.mkdir(parents=True)
    half = len(body) // 2                        # the parts share the nodes of their common ways
    (parts / "part1.osm").write_text("\n".join(head + body[:half + 40] + tail))
    (parts / "part2.osm").write_text("\n".join(head + body[half - 40:] + tail))
    (tmp_path / "map" / "map_projector_info.yaml").write_text("projector_type: Local\n")
    lm = read_autoware_map_folder(tmp_path / "map")
    check_lanes(lm, road, atol=0.0)
    assert lm.notes() == []
    assert read_autoware_map_folder(parts).to_dict()["lanes"] == lm.to_dict()["lanes"]


def test_nodes_without_coordinates_leave_their_lanes_out(tmp_path):
    road = Road()
    gone = road.lanelets["R_a"]
    right_way = next(m for m in road.relations if m[0] == gone)[1][1][1]
    node = next(r for w, r, _ in road.ways if w == right_way)[2]   # a node of R_a's right line only
    folder = road.folder(tmp_path / "map", None, "projector_type: Local\n", drop_local={node})
    lm = read_autoware_map_folder(folder)
    assert str(gone) not in lm.index and len(lm.lanes) == 7
    [note] = [n for n in lm.dropped if n.lane_id == str(gone)]
    assert f"node {node} has no local_x / local_y tags" in note.text
    ids = {k: str(v) for k, v in road.lanelets.items()}
    assert lm.lanes[lm.index[ids["M_a"]]].right_neighbour is None      # the link to it is removed


def test_bounds_are_oriented_in_the_map_frame(tmp_path):
    road = Road()
    rid = road.lanelets["M_c"]
    rel = next(r for r in road.relations if r[0] == rid)
    right_way = rel[1][1][1]
    for w in road.ways:
        if w[0] == right_way:
            w[1].reverse()                         # M_c's right line drawn the other way
    for latlon in (None, utm_latlon(TOKYO)):      # parsed by lanelet2 with no / with meaningful coordinates
        lm = read_autoware_map_folder(road.folder(tmp_path / "map", latlon, "projector_type: Local\n"))
        check_lanes(lm, road, atol=0.0)
        assert lm.notes() == []                   # a way drawn against its lanelet is no defect


# ---------------------------------------------------------------------- Autoware's regulatory elements
def regelem_osm(subtype: str, members: str) -> str:
    return f"""<?xml version="1.0"?>
<osm version="0.6">
  <node id="1" lat="35.0" lon="139.0"/><node id="2" lat="35.0" lon="139.001"/>
  <node id="3" lat="34.99997" lon="139.0"/><node id="4" lat="34.99997" lon="139.001"/>
  <node id="5" lat="34.99999" lon="139.0009"/><node id="6" lat="34.99998" lon="139.0009"/>
  <way id="10"><nd ref="1"/><nd ref="2"/><tag k="type" v="line_thin"/><tag k="subtype" v="solid"/></way>
  <way id="11"><nd ref="3"/><nd ref="4"/><tag k="type" v="line_thin"/><tag k="subtype" v="solid"/></way>
  <way id="12"><nd ref="5"/><nd ref="6"/><tag k="type" v="stop_line"/></way>
  <relation id="20"><member type="way" role="left" ref="10"/><member type="way" role="right" ref="11"/>
    <member type="relation" role="regulatory_element" ref="30"/>
    <tag k="type" v="lanelet"/><tag k="subtype" v="road"/><tag k="one_way" v="yes"/></relation>
  <relation id="30">{members}<tag k="type" v="regulatory_element"/><tag k="subtype" v="{subtype}"/></relation>
</osm>
"""


def test_what_the_lanelet2_wheel_knows(tmp_path):
    """The rules of LANELET2_REGELEMS are registered in the wheel (lanelet2 may still refuse an element
    of theirs for its members); Autoware's own are not, and their relations break the plain load."""
    proj = UtmProjector(Origin(35.0, 139.0))
    members = '<member type="way" role="refers" ref="12"/><member type="way" role="ref_line" ref="12"/>'
    for sub in LANELET2_REGELEMS + ("crosswalk", "detection_area", "no_stopping_area", "virtual_traffic_light",
                                    "road_marking", "speed_bump", "bus_stop_area", "no_parking_area"):
        path = tmp_path / f"{sub}.osm"
        path.write_text(regelem_osm(sub, members))
        lmap, errors = lanelet2.io.loadRobust(str(path), proj)
        assert len(lmap.laneletLayer) == 1
        unknown = any(f"No regulatory element found that implements rule {sub}" in e for e in errors)
        assert unknown == (sub not in LANELET2_REGELEMS), (sub, errors)
        if unknown:
            assert any("Failed to get id 30 from map" in e for e in errors)
            with pytest.raises(RuntimeError, match=f"implements rule {sub}"):
                lanelet2.io.load(str(path), proj)


def test_autoware_regulatory_elements_keep_every_lanelet(tmp_path):
    road = Road(base=(500.0, 500.0))
    folder = road.folder(tmp_path / "map", utm_latlon(TOKYO), "projector_type: Local\n")
    # lanelet2 alone: the lanelets stay, with false complaints about each lanelet that refers to them
    lmap, errors = lanelet2.io.loadRobust(str(folder / "lanelet2_map.osm"), UtmProjector(Origin(*TOKYO)))
    assert len(lmap.laneletLayer) == 9
    assert any("implements rule crosswalk" in e for e in errors)
    assert any("implements rule detection_area" in e for e in errors)
    assert any(f"Failed to get id {road.crosswalk} from map" in e for e in errors)
    # this reader: every lane, no complaint (the traffic light, which lanelet2 knows, stays what it is)
    lm = read_autoware_map_folder(folder)
    check_lanes(lm, road, atol=0.0)
    assert lm.notes() == []
    lmap, errors = autoware._load_osm(autoware._parse_osm([folder / "lanelet2_map.osm"]), None, folder)
    assert errors == []
    kinds = {r.id: (type(r).__name__, r.attributes["subtype"]) for r in lmap.regulatoryElementLayer}
    assert kinds[road.crosswalk] == ("RegulatoryElement", "regulatory_element")
    assert kinds[road.detection_area] == ("RegulatoryElement", "regulatory_element")
    assert kinds[road.traffic_light] == ("TrafficLight", "traffic_light")
    cw = lmap.regulatoryElementLayer.get(road.crosswalk)
    assert cw.attributes["autoware:subtype"] == "crosswalk"
    assert [p.id for p in cw.parameters["refers"]] == [road.lanelets["crosswalk"]]
    assert road.crosswalk in [r.id for r in lmap.laneletLayer.get(road.lanelets["L_c"]).regulatoryElements]


def test_a_regulatory_element_lanelet2_refuses_is_made_generic(tmp_path):
    road = Road()
    # a traffic_sign without a sign: lanelet2 knows the rule but refuses the element (a second pass)
    sign = road.relation([("way", road.ways[0][0], "ref_line")], type="regulatory_element", subtype="traffic_sign")
    rel = next(r for r in road.relations if r[0] == road.lanelets["L_a"])
    rel[1].append(("relation", sign, "regulatory_element"))
    folder = road.folder(tmp_path / "map", None, "projector_type: Local\n")
    lmap, errors = lanelet2.io.loadRobust(str(folder / "lanelet2_map.osm"), UtmProjector(Origin(*TOKYO)))
    assert any(f"primitive {sign}: Creating a regulatory element of type traffic_sign failed" in e for e in errors)
    lm = read_autoware_map_folder(folder)
    check_lanes(lm, road, atol=0.0)
    assert lm.notes() == []


# ---------------------------------------------------------------------- LaneletMapBin
def bin_map(road: Road, centerlines=True, refused_known=False) -> LaneletMap:
    """The road built with lanelet2's API in its local frame, with Autoware's regulatory elements (made as
    elements lanelet2 has, then given Autoware's subtype: the archive holds only the data), a centre
    line per lanelet as Autoware's map loader adds, and the lanelet ids of the .osm."""
    pts = {nid: Point3d(nid, x, y, z) for nid, (x, y, z) in road.nodes.items()}
    lines = {wid: LineString3d(wid, [pts[r] for r in refs], AttributeMap(tags)) for wid, refs, tags in road.ways}
    lmap = LaneletMap()
    lls = {}
    for name, rid in road.lanelets.items():
        rel = next(r for r in road.relations if r[0] == rid)
        left, right = lines[rel[1][0][1]], lines[rel[1][1][1]]
        ll = Lanelet(rid, left, right, AttributeMap(rel[2]))
        if centerlines:
            mid = [Point3d(900_000 + 10 * rid + k, 0.5 * (a.x + b.x), 0.5 * (a.y + b.y), 0.0)
                   for k, (a, b) in enumerate(zip(left, right))]
            ll.centerline = LineString3d(900_000 + rid, mid)
        lls[name] = ll
    stop = lines[road.ways[-1][0]]
    cw = RightOfWay(road.crosswalk, AttributeMap({"type": "regulatory_element", "subtype": "right_of_way"}),
                    [lls["L_c"], lls["M_c"]], [lls["crosswalk"]], stop)
    cw.attributes["subtype"] = "crosswalk"
    da = TrafficLight(road.detection_area, AttributeMap({"type": "regulatory_element", "subtype": "traffic_light"}),
                      [Polygon3d(990_001, [pts[n] for n in list(road.nodes)[:3]])], stop)
    da.attributes["subtype"] = "detection_area"
    tl = TrafficLight(road.traffic_light, AttributeMap({"type": "regulatory_element", "subtype": "traffic_light"}),
                      [stop])
    if refused_known:
        tl.attributes["subtype"] = "traffic_sign"      # a rule lanelet2 has, but that element is no sign
    lls["L_c"].addRegulatoryElement(cw)
    lls["M_c"].addRegulatoryElement(cw)
    lls["M_a"].addRegulatoryElement(da)
    lls["L_b"].addRegulatoryElement(tl)
    for ll in lls.values():
        lmap.add(ll)
    return lmap


def archive(tmp_path, lmap) -> bytes:
    path = tmp_path / "map.bin"
    lanelet2.io.write(str(path), lmap, UtmProjector(Origin(*TOKYO)))
    return path.read_bytes()


def no_lanelet2_load(monkeypatch):
    def refuse(_):
        raise AssertionError("lanelet2 must not see this data")
    monkeypatch.setattr(autoware, "_load_bin", refuse)


def test_bin_round_trip(tmp_path):
    road = Road(base=(45_000.0, 62_000.0))
    plain = bin_map(road)
    for r in plain.regulatoryElementLayer:         # only the rules lanelet2 has: it loads the archive itself
        r.attributes["subtype"] = "right_of_way" if isinstance(r, RightOfWay) else "traffic_light"
    data = archive(tmp_path, plain)
    lanelet2.io.load(str(tmp_path / "map.bin"))
    lm = read_lanelet_map_bin(data, name="vector_map")
    check_lanes(lm, road, atol=0.0)
    assert lm.notes() == [] and lm.name == "vector_map" and lm.frame_id == "map"
    # the same lanes as the map folder with the same coordinates
    folder = read_autoware_map_folder(road.folder(tmp_path / "folder", None, "projector_type: Local\n"))
    assert lm.to_dict()["lanes"] == folder.to_dict()["lanes"]
    # bytes, bytearray, memoryview, array('B')-like and a list of ints all work
    import array
    for form in (bytearray(data), memoryview(data), array.array("B", data), list(data), np.frombuffer(data, np.uint8)):
        assert read_lanelet_map_bin(form).digest() == read_lanelet_map_bin(data).digest()


def test_bin_with_autoware_regulatory_elements(tmp_path):
    road = Road(base=(45_000.0, 62_000.0))
    data = archive(tmp_path, bin_map(road))
    wheel_refuses = "No regulatory element found that implements rule (crosswalk|detection_area)"
    with pytest.raises(RuntimeError, match=wheel_refuses):
        lanelet2.io.load(str(tmp_path / "map.bin"))      # the wheel alone loses the whole map
    with pytest.raises(RuntimeError, match="implements rule"):
        lanelet2.io.loadRobust(str(tmp_path / "map.bin"), UtmProjector(Origin(*TOKYO)))
    dec = decode_lanelet_map_bin(data)
    assert dec.version == 19 and len(dec.trailing) == 8    # the id counter lanelet2 (and Autoware) append
    assert {s[1] for s in dec.subtype_spans.values()} == {"crosswalk", "detection_area", "traffic_light"}
    assert len(dec.lanelets) == 9 and all(d["centerline"] is not None for d, _ in dec.lanelets)
    lm = read_lanelet_map_bin(data)
    check_lanes(lm, road, atol=0.0)
    assert lm.notes() == []                       # read by lanelet2, the two elements made generic


def test_bin_lanelet2_refuses_a_known_rule(tmp_path):
    road = Road()
    data = archive(tmp_path, bin_map(road, refused_known=True))
    lm = read_lanelet_map_bin(data)               # second attempt: every element generic
    check_lanes(lm, road, atol=0.0)
    assert lm.notes() == []


def test_bin_decoded_without_lanelet2(tmp_path):
    road = Road()
    data = bytearray(archive(tmp_path, bin_map(road)))
    data[30:32] = struct.pack("<H", 20)           # a boost 1.84+ archive: the wheel cannot read it
    lm = read_lanelet_map_bin(bytes(data))
    check_lanes(lm, road, atol=0.0)
    [note] = lm.notes()
    assert "own decoder" in note.text and "version 20 is newer than the 19" in note.text
    more = read_lanelet_map_bin(archive(tmp_path, bin_map(road)) + b"\x01\x02\x03")
    check_lanes(more, road, atol=0.0)
    assert "11 bytes after the map" in more.notes()[0].text


def test_bin_refused_before_lanelet2(tmp_path, monkeypatch):
    assert MAX_BIN_BYTES == 256 * 1024 * 1024
    road = Road()
    good = archive(tmp_path, bin_map(road))
    no_lanelet2_load(monkeypatch)
    with pytest.raises(LaneMapError, match="holds no data"):
        read_lanelet_map_bin(b"")
    with pytest.raises(LaneMapError, match="must be bytes"):
        read_lanelet_map_bin("a string")
    monkeypatch.setattr(autoware, "MAX_BIN_BYTES", len(good) - 1)
    with pytest.raises(LaneMapError, match="more than the"):
        read_lanelet_map_bin(good)
    monkeypatch.setattr(autoware, "MAX_BIN_BYTES", MAX_BIN_BYTES)
    rng = np.random.default_rng(11)
    cases = {
        "hello": (b"hello, this is not a map", "too short for a boost binary archive|no 'serialization::archive'"),
        "random": (rng.integers(0, 256, 5000, dtype=np.uint8).tobytes(), "no 'serialization::archive' signature"),
        "truncated": (good[: len(good) // 2], "the data ends inside the archive"),
        "header only": (good[:40], "ends inside|too short"),
        "garbage body": (good[:40] + rng.integers(0, 256, 3000, dtype=np.uint8).tobytes(), "at byte"),
        "big count": (good[:45] + struct.pack("<Q", 2 ** 40) + good[53:], "a count of 1099511627776 cannot fit"),
        "other sizes": (good[:32] + bytes([4, 4, 4, 8]) + good[36:], "other type sizes"),
        "old boost": (good[:30] + struct.pack("<H", 5) + good[32:], "library version 5"),
    }
    for what, (data, message) in cases.items():
        with pytest.raises(LaneMapError, match=message):
            read_lanelet_map_bin(data, name=what)
    # every truncation of a real archive is refused cleanly (and never reaches lanelet2)
    for cut in range(0, len(good) - 8, 37):
        with pytest.raises(LaneMapError):
            read_lanelet_map_bin(good[:cut])
    # a map archive without lanelets
    empty = tmp_path / "empty.bin"
    lanelet2.io.write(str(empty), LaneletMap(), UtmProjector(Origin(*TOKYO)))
    with pytest.raises(LaneMapError, match="holds no lanelets"):
        read_lanelet_map_bin(empty.read_bytes())


def test_bin_deeply_nested_regulatory_elements(tmp_path):
    """Each lanelet's (Autoware) regulatory element refers to the next lanelet: the archive nests 400 deep,
    which the decoder follows (Python's default recursion limit would not)."""
    lmap, lls = LaneletMap(), []
    pts = {}

    def pt(x, y):
        return pts.setdefault((x, y), Point3d(len(pts) + 1, x, y, 0.0))
    for s in range(400):
        lines = [LineString3d(10_000 + 2 * s + k, [pt(10.0 * s, -W * k), pt(10.0 * s + 10, -W * k)],
                              AttributeMap({"type": "line_thin", "subtype": "solid"})) for k in range(2)]
        lls.append(Lanelet(20_000 + s, lines[0], lines[1], AttributeMap({"type": "lanelet", "subtype": "road",
                                                                         "one_way": "yes"})))
    for k in range(len(lls) - 1):
        r = RightOfWay(30_000 + k, AttributeMap({"type": "regulatory_element", "subtype": "right_of_way"}),
                       [lls[k]], [lls[k + 1]])
        r.attributes["subtype"] = "virtual_traffic_light"
        lls[k].addRegulatoryElement(r)
    for ll in lls:
        lmap.add(ll)
    lm = read_lanelet_map_bin(archive(tmp_path, lmap))
    assert len(lm.lanes) == 400 and lm.notes() == []
    assert lm.lanes[0].successors == ["20001"] and lm.lanes[-1].successors == []


def test_bin_byte_flips_never_crash(tmp_path):
    """Single corrupted bytes anywhere: a LaneMapError or a lane map, never another exception."""
    road = Road()
    good = archive(tmp_path, bin_map(road))
    rng = np.random.default_rng(2)
    for at in rng.choice(len(good), 120, replace=False):
        bad = bytearray(good)
        bad[at] ^= 0xFF
        try:
            read_lanelet_map_bin(bytes(bad))
        except LaneMapError:
            pass
