"""Lanelet2 maps (.osm) as lane maps, and map defects repaired or isolated whatever the source (issue 12).

The Lanelet2 maps are built here through the lanelet2 API (points, line strings, lanelets, written with
``lanelet2.io.write`` and a UTM projector), read back through ``LaneMap.load`` and compared with the
equivalent YAML map: same topology, same d1 / d2, same predictions of the live cycle (OnlinePredictor).
"""
from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from driving_intention.lane_maps import load_lane_map
from driving_intention.lanes import REL_LEFT, REL_OTHER, REL_RIGHT, REL_SAME, Lane, LaneMap, LaneMapError

lanelet2 = pytest.importorskip("lanelet2")
from lanelet2.core import (AttributeMap, BasicPoint3d, GPSPoint, Lanelet, LaneletMap, LineString3d,  # noqa: E402
                           Point3d, getId)
from lanelet2.io import Origin  # noqa: E402
from lanelet2.projection import UtmProjector  # noqa: E402

ORIGIN = (49.0, 8.4)
W = 3.5            # lane width [m]
R = 80.0           # radius of the curve's inner (left) line [m]


# ---------------------------------------------------------------------- building Lanelet2 maps
class Builder:
    """Lanelets from local metric coordinates; equal coordinates share one lanelet2 point (so the routing
    graph sees successors), a lanelet's geometry is kept for the equivalent YAML map.

    The file holds latitude / longitude with 11 decimals (about 1e-6 m), so every point is first snapped to
    what the file can hold: the equivalent map then has the very geometry the file has, and the comparison
    measures the reader, not the file format's rounding."""

    def __init__(self):
        self.map = LaneletMap()
        self.projector = UtmProjector(Origin(*ORIGIN))
        self.points: dict = {}
        self.ids: dict[str, str] = {}
        self.geometry: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def snap(self, x, y) -> tuple[float, float]:
        g = self.projector.reverse(BasicPoint3d(float(x), float(y), 0.0))
        p = self.projector.forward(GPSPoint(round(g.lat, 11), round(g.lon, 11), 0.0))
        return p.x, p.y

    def point(self, x, y):
        key = (round(float(x), 6), round(float(y), 6))
        if key not in self.points:
            self.points[key] = Point3d(getId(), *self.snap(x, y), 0.0)
        return self.points[key]

    def line(self, xy, subtype="solid"):
        pts = [self.point(x, y) for x, y in xy]
        ls = LineString3d(getId(), pts, AttributeMap({"type": "line_thin", "subtype": subtype}))
        ls.xy = np.array([(p.x, p.y) for p in pts], dtype=float)     # the (snapped) coordinates
        return ls

    def lanelet(self, name, left, right, **tags):
        attrs = {"type": "lanelet", "subtype": "road", **tags}
        ll = Lanelet(getId(), left, right, AttributeMap({k: v for k, v in attrs.items() if v is not None}))
        self.map.add(ll)
        self.ids[name] = str(ll.id)
        self.geometry[name] = (left.xy, right.xy)
        return ll

    def write(self, path):
        lanelet2.io.write(str(path), self.map, UtmProjector(Origin(*ORIGIN)))
        return path


def straight(y, x0=0.0, x1=200.0, n=9):
    return np.c_[np.linspace(x0, x1, n), np.full(n, float(y))]


def ramp(y0, y1, x0=200.0, x1=300.0, n=21):
    x = np.linspace(x0, x1, n)
    return np.c_[x, y0 + (y1 - y0) * 0.5 * (1 - np.cos(np.pi * (x - x0) / (x1 - x0)))]


def arc(r, n=31):
    """A quarter circle turning left from (300, R - r) around (300, R)."""
    a = np.linspace(0.0, np.pi / 2, n)
    return np.c_[300.0 + r * np.sin(a), R - r * np.cos(a)]


def road(b: Builder):
    """Three parallel lanes S0-S2 (S1 | S2 a solid line), a vehicle lanelet V without subtype below them, a
    walkway above; then T0, T1 and T2, which merges into T1's end; then a left curve U0, U1 (U1 follows T1
    and T2: the merge)."""
    y0, y1, y2, y3, y4 = 0.0, -W, -2 * W, -3 * W, -4 * W
    s_top, s_12 = b.line(straight(y0)), b.line(straight(y1), "dashed")
    s_23, s_34, s_45 = b.line(straight(y2)), b.line(straight(y3)), b.line(straight(y4))
    b.lanelet("S0", s_top, s_12)
    b.lanelet("S1", s_12, s_23)
    b.lanelet("S2", s_23, s_34)
    b.lanelet("V", s_34, s_45, subtype=None, **{"participant:vehicle": "yes"})
    b.lanelet("walk", b.line(straight(2.5)), s_top, subtype="walkway")
    t_top, t_12, t_23 = (b.line(straight(y0, 200, 300, 5)), b.line(straight(y1, 200, 300, 5), "dashed"),
                         b.line(straight(y2, 200, 300, 5)))
    b.lanelet("T0", t_top, t_12)
    b.lanelet("T1", t_12, t_23)
    b.lanelet("T2", b.line(ramp(y2, y1)), b.line(ramp(y3, y2)))
    u_in, u_mid, u_out = b.line(arc(R)), b.line(arc(R + W), "dashed"), b.line(arc(R + 2 * W))
    b.lanelet("U0", u_in, u_mid)
    b.lanelet("U1", u_mid, u_out)
    return b


# the road's topology: name -> (left, right, successors); T1 | T2 share no bound (no neighbours in lanelet2's
# routing graph), but T2 starts right beside T1 (S1 | S2 go on) for some 14 m: neighbours by the geometry
TOPOLOGY = {
    "S0": (None, "S1", ["T0"]), "S1": ("S0", "S2", ["T1"]), "S2": ("S1", "V", ["T2"]), "V": ("S2", None, []),
    "T0": (None, "T1", ["U0"]), "T1": ("T0", "T2", ["U1"]), "T2": ("T1", None, ["U1"]),
    "U0": (None, "U1", []), "U1": ("U0", None, []),
}


def equivalent_yaml_map(b: Builder, path) -> LaneMap:
    """The same road as a YAML lane map, written from the intended geometry and TOPOLOGY."""
    ids = b.ids
    lanes = []
    for name in sorted(TOPOLOGY, key=lambda n: int(ids[n])):
        left, right, succ = TOPOLOGY[name]
        lanes.append(Lane(ids[name], b.geometry[name][0], b.geometry[name][1],
                          ids[left] if left else None, ids[right] if right else None, [ids[s] for s in succ]))
    LaneMap(lanes, name="equivalent").to_yaml(path)
    return LaneMap.load(path)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("lanelet2")
    b = road(Builder())
    osm = b.write(d / "road.osm")
    return b, osm, equivalent_yaml_map(b, d / "road.yaml"), d


# ---------------------------------------------------------------------- what is read
def test_lanelet2_map_lanes_and_topology(built):
    b, osm, _, _ = built
    m = load_lane_map(osm, origin=ORIGIN)
    ids = b.ids
    name_of = {v: k for k, v in ids.items()}
    assert {name_of[l.lane_id] for l in m.lanes} == set(TOPOLOGY)          # the walkway is not a lane
    assert [l.lane_id for l in m.lanes] == sorted((l.lane_id for l in m.lanes), key=int)
    assert m.frame_id == "map" and m.name == "Lanelet2 road" and not m.repairs and not m.dropped
    for lane in m.lanes:
        left, right, succ = TOPOLOGY[name_of[lane.lane_id]]
        assert (lane.left_neighbour, lane.right_neighbour) == (ids[left] if left else None,
                                                               ids[right] if right else None), name_of[lane.lane_id]
        assert lane.successors == sorted(ids[s] for s in succ)
    pred = {name_of[l.lane_id]: sorted(name_of[p] for p in l.predecessors) for l in m.lanes}
    assert pred["U1"] == ["T1", "T2"] and pred["T2"] == ["S2"] and pred["S0"] == []       # the merge
    i = m.index
    assert m.relation(i[ids["S1"]], i[ids["S2"]]) == REL_RIGHT       # across the solid line: adjacent lanelets
    assert m.relation(i[ids["S2"]], i[ids["V"]]) == REL_RIGHT        # V: no subtype, participant:vehicle=yes
    assert m.relation(i[ids["T1"]], i[ids["U1"]]) == REL_SAME and m.relation(i[ids["T2"]], i[ids["U1"]]) == REL_SAME
    assert m.relation(i[ids["S0"]], i[ids["T2"]]) == REL_OTHER and m.relation(i[ids["U1"]], i[ids["T0"]]) == REL_LEFT
    # the geometry in the UTM projector's local frame: the lanelets' (to the file's 11 decimal degrees)
    for lane in m.lanes:
        left, right = b.geometry[name_of[lane.lane_id]]
        np.testing.assert_allclose(lane.left, left, rtol=0, atol=1e-9)
        np.testing.assert_allclose(lane.right, right, rtol=0, atol=1e-9)
    s1 = m.lanes[m.index[ids["S1"]]]
    np.testing.assert_allclose(s1.left, straight(-W), rtol=0, atol=1e-6)
    np.testing.assert_allclose(m.lanes[m.index[ids["U1"]]].right, arc(R + 2 * W), rtol=0, atol=1e-6)


def test_locate_on_the_lanelet2_map_equals_the_yaml_map(built, rng):
    _, osm, yml, _ = built
    m = load_lane_map(osm, origin=ORIGIN)
    x = rng.uniform(-5, 390, 20000)
    y = rng.uniform(-16, 85, 20000)
    a, c = m.locate(x, y), yml.locate(x, y)
    assert m.lane_ids(a.lane) == yml.lane_ids(c.lane)
    assert a.on_map.sum() > 1500
    for k in ("d1", "d2", "direction", "s"):
        np.testing.assert_allclose(getattr(a, k), getattr(c, k), atol=1e-6, equal_nan=True)
    np.testing.assert_allclose((a.d1 + a.d2)[a.on_map], W, atol=0.06)


def _centre_path(points: list[np.ndarray]):
    p = np.concatenate(points)
    keep = np.r_[True, np.hypot(*np.diff(p, axis=0).T) > 1e-9]
    p = p[keep]
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
    return p, s


def _on_path(path, s_query, offset):
    """Points at arc length s of a centre path, ``offset`` metres to its left."""
    p, s = path
    x, y = np.interp(s_query, s, p[:, 0]), np.interp(s_query, s, p[:, 1])
    ds = 0.5
    x2, y2 = np.interp(s_query + ds, s, p[:, 0]), np.interp(s_query + ds, s, p[:, 1])
    h = np.arctan2(y2 - y, x2 - x)
    return x - offset * np.sin(h), y + offset * np.cos(h)


def traffic(seconds=15.0, rate=10.0):
    """Five vehicles for ``seconds`` at ``rate``: a left lane change S1 -> S0, one through the merge T2 -> U1 and
    the curve, one along S0 -> U0, one from V across the solid line into S2, one on the walkway (off the map).
    Yields (stamp, ids, x, y, heading, speed)."""
    row0 = _centre_path([straight(-W / 2, -100, 300, 50), arc(R + W / 2, 200)])
    row1 = _centre_path([straight(-1.5 * W, -100, 300, 50), arc(R + 1.5 * W, 200)])
    merge = _centre_path([straight(-2.5 * W, -100, 200, 40), ramp(-2.5 * W, -1.5 * W, 200, 300, 60),
                          arc(R + 1.5 * W, 200)])
    row_v = _centre_path([straight(-3.5 * W, -100, 300, 50)])
    walk = _centre_path([straight(1.25, -100, 300, 50)])
    def smooth(t, a, b):
        u = np.clip((t - a) / (b - a), 0, 1)
        return u * u * (3 - 2 * u)
    # (no vehicle is ever sampled exactly on a lane line, a lanelet's end or a polyline vertex: there two lanes
    # or two quads tie, and a sub-micrometre difference of the maps may pick either)
    cars = [("a", row1, 105.13, 21.0, lambda t: W * smooth(t, 5.03, 9.0)),
            ("b", merge, 100.3, 20.0, lambda t: 0.0 * t),
            ("c", row0, 110.21, 22.0, lambda t: 0.2 * np.sin(0.7 * t)),
            ("d", row_v, 120.37, 14.0, lambda t: W * smooth(t, 6.07, 10.0)),
            ("e", walk, 100.0, 1.5, lambda t: 0.0 * t)]
    for k in range(int(seconds * rate) + 1):
        t = k / rate
        ids, xs, ys, hs, vs = [], [], [], [], []
        for vid, path, s0, v, off in cars:
            s = s0 + v * t
            x, y = _on_path(path, s, off(t))
            xb, yb = _on_path(path, s - 0.05 * v, off(t - 0.05))
            ids.append(vid); xs.append(x); ys.append(y); hs.append(np.arctan2(y - yb, x - xb)); vs.append(v)
        yield 1000.0 + t, ids, np.array(xs), np.array(ys), np.array(hs), np.array(vs)


def run_predictor(lane_map):
    from driving_intention.models import load_model
    from driving_intention.online import Batch, OnlineConfig, OnlinePredictor
    from driving_intention.paths import default_model_path
    op = OnlinePredictor(load_model(default_model_path()), lane_map, OnlineConfig())
    out = []
    for stamp, ids, x, y, h, v in traffic():
        n = len(ids)
        ans = op.update(stamp, Batch.of(ids, x, y, h, v, [4.5] * n, [1.8] * n))
        out.append((ans, x, y))
    return out


def test_predictions_on_the_lanelet2_map_equal_the_yaml_map(built):
    """The live cycle over the same traffic gives the same answers on both maps (to 1e-6)."""
    from driving_intention.online import STATUS_OFF_MAP, STATUS_OK
    _, osm, yml, _ = built
    m = load_lane_map(osm, origin=ORIGIN)
    got, ref = run_predictor(m), run_predictor(yml)
    n_ok = 0
    worst = 0.0
    for (a, x, y), (b, _, _) in zip(got, ref):
        assert a.status.tolist() == b.status.tolist() and a.lane_id == b.lane_id
        np.testing.assert_allclose(a.prob, b.prob, atol=1e-6, equal_nan=True)
        np.testing.assert_allclose(a.loglik, b.loglik, atol=1e-6, rtol=1e-9, equal_nan=True)
        assert a.intention.tolist() == b.intention.tolist()
        la, lb = m.locate(x, y), yml.locate(x, y)
        np.testing.assert_allclose(la.d1, lb.d1, atol=1e-6, equal_nan=True)
        np.testing.assert_allclose(la.d2, lb.d2, atol=1e-6, equal_nan=True)
        ok = a.status == STATUS_OK
        n_ok += int(ok.sum())
        if ok.any():
            worst = max(worst, float(np.max(np.abs(a.prob[ok] - b.prob[ok]))))
    assert n_ok > 300, n_ok
    last = got[-1][0]
    by = dict(zip(["a", "b", "c", "d", "e"], last.status.tolist()))
    assert by["e"] == STATUS_OFF_MAP                     # the walkway is not a lane
    assert by["b"] == STATUS_OK and by["c"] == STATUS_OK  # in the curve, b having come through the merge
    print(f"max |dP| lanelet2 vs yaml over {n_ok} answers: {worst:.2e}")


def test_converter_writes_the_lanelet2_map_as_yaml(built, capsys):
    from driving_intention.cli import main
    b, osm, _, d = built
    out = d / "converted.yaml"
    assert main(["lanemap", "--lanelet2", str(osm), "--origin", f"{ORIGIN[0]},{ORIGIN[1]}", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    conv = LaneMap.load(out)
    assert conv.digest() == load_lane_map(osm, origin=ORIGIN).digest()
    ids = b.ids
    raw = {lane["id"]: lane for lane in __import__("yaml").safe_load(out.read_text())["lanes"]}
    assert set(raw) == {ids[n] for n in TOPOLOGY}
    for name, (left, right, succ) in TOPOLOGY.items():
        lane = raw[ids[name]]
        assert lane["left"] == (ids[left] if left else None) and lane["right"] == (ids[right] if right else None)
        assert lane["successors"] == sorted(ids[s] for s in succ)
        width = np.hypot(*(np.array(lane["left_bound"])[0] - np.array(lane["right_bound"])[0]))
        assert width == pytest.approx(W, abs=1e-5), name
    # bad invocations: one line, exit 2
    assert main(["lanemap", "--lanelet2", str(osm), "--out", str(out)]) == 2
    assert "needs --origin" in capsys.readouterr().err
    assert main(["lanemap", "--ngsim-12ft", "--origin", "49,8", "--out", str(out)]) == 2
    with pytest.raises(SystemExit):
        main(["lanemap", "--lanelet2", str(osm), "--origin", "95,8", "--out", str(out)])


def test_lanelet2_origin_is_needed_and_checked(built):
    _, osm, _, _ = built
    with pytest.raises(LaneMapError, match=r"needs the origin.*latitude 49\.0000\d, longitude 8\.4"):
        load_lane_map(osm)
    for bad, msg in [((91.0, 0.0), "latitude must be in"), ((0.0, -181.0), "longitude must be in"),
                     ((float("nan"), 1.0), "2 finite numbers"), ((1.0,), "2 finite numbers"),
                     ("49,8", "2 finite numbers")]:
        with pytest.raises(LaneMapError, match=msg):
            load_lane_map(osm, origin=bad)
    with pytest.raises(LaneMapError, match="km from the origin .*is that the map's origin"):
        load_lane_map(osm, origin=(-33.9, 151.2))
    # a nearby origin is another (valid) frame: the same map, shifted
    m = load_lane_map(osm, origin=(49.0, 8.401))
    assert np.median(m.lanes[0].left[:, 0] - load_lane_map(osm, origin=ORIGIN).lanes[0].left[:, 0]) == \
        pytest.approx(-73.1, abs=0.5)


def test_the_core_does_not_import_lanelet2_and_says_when_it_is_missing(built, monkeypatch):
    code = ("import sys, driving_intention.lanes, driving_intention.lanelet2_map, driving_intention.cli\n"
            "print('lanelet2' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr
    _, osm, _, _ = built
    for mod in [m for m in sys.modules if m == "lanelet2" or m.startswith("lanelet2.")]:
        monkeypatch.setitem(sys.modules, mod, None)
    with pytest.raises(LaneMapError, match=r"needs the Python package lanelet2 \(lanelet2==1\.2\.3"):
        load_lane_map(osm, origin=ORIGIN)


@pytest.mark.parametrize("content, msg", [
    (b"hello, not a map\n", "not a Lanelet2 map"),
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "not a Lanelet2 map"),
    (b'<?xml version="1.0"?>\n<osm version="0.6"><node id="1" lat="49" lon="8.4"/></osm>\n', "no lanelets"),
    (b'<?xml version="1.0"?>\n<osm version="0.6"><node id="1" lat="49" lon="8.4"', "not a readable Lanelet2 map"),
    (b"<html><body>osm</body></html>", "not a Lanelet2 map"),
])
def test_files_that_are_not_lanelet2_maps_are_refused(tmp_path, content, msg):
    p = tmp_path / "bad.osm"
    p.write_bytes(content)
    with pytest.raises(LaneMapError, match=msg) as e:
        load_lane_map(p, origin=ORIGIN)
    assert "bad.osm" in str(e.value)


def test_a_lanelet2_map_without_vehicle_lanelets_is_refused(tmp_path):
    b = Builder()
    b.lanelet("walk", b.line(straight(2.5)), b.line(straight(0.0)), subtype="walkway")
    b.lanelet("bike", b.line(straight(-2.0)), b.line(straight(-4.0)), subtype="bicycle_lane")
    b.lanelet("closed", b.line(straight(-6.0)), b.line(straight(-9.0)), **{"participant:vehicle": "no"})
    with pytest.raises(LaneMapError, match="none of its 3 lanelets is a vehicle lane"):
        load_lane_map(b.write(tmp_path / "walk.osm"), origin=ORIGIN)


def test_two_way_lanelets_are_left_out(tmp_path):
    b = Builder()
    b.lanelet("one", b.line(straight(0.0)), b.line(straight(-W)))
    b.lanelet("two", b.line(straight(-2 * W)), b.line(straight(-3 * W)), one_way="no")
    m = load_lane_map(b.write(tmp_path / "two.osm"), origin=ORIGIN)
    assert [l.lane_id for l in m.lanes] == [b.ids["one"]]
    assert [str(d) for d in m.dropped] == [f"lane {b.ids['two']!r}: left out: a two-way lanelet (one_way=no); a lane "
                                           "of this map has one driving direction"]


def test_lanelet2_parser_errors_are_kept_with_the_lanelet(tmp_path):
    """A lanelet whose way is missing from the file: lanelet2 gives it an empty bound; it is left out with the
    parser's complaint, the others are kept."""
    b = Builder()
    top, mid, low = b.line(straight(0.0)), b.line(straight(-W), "dashed"), b.line(straight(-2 * W))
    b.lanelet("a", top, mid)
    b.lanelet("b", mid, low)
    b.lanelet("c", b.line(straight(-3 * W)), b.line(straight(-4 * W)))
    p = b.write(tmp_path / "m.osm")
    text = p.read_text()
    way = str(low.id)
    start = text.index(f'<way id="{way}"')
    p.write_text(text[:start] + text[text.index("</way>", start) + len("</way>"):])
    m = load_lane_map(p, origin=ORIGIN)
    assert sorted(l.lane_id for l in m.lanes) == sorted([b.ids["a"], b.ids["c"]])
    (drop,) = [d for d in m.dropped if d.lane_id]
    assert drop.lane_id == b.ids["b"] and "right bound needs at least 2 points, got 0" in drop.text
    assert f"nonexistent member {way}" in drop.text
    a = m.lanes[m.index[b.ids["a"]]]
    assert a.right_neighbour is None


# ---------------------------------------------------------------------- defects, every source
def _bounds(fold=None, dup=False):
    """Three straight lanes a | b | c (100 m, W wide); ``fold`` (metres) folds lane c's right bound (the road
    edge) back at its point 1; ``dup`` repeats points of lane b."""
    ys = [0.0, -W, -2 * W, -3 * W]
    xs = [0.0, 25.0, 50.0, 75.0, 100.0]
    line = lambda y: [[x, y] for x in xs]  # noqa: E731
    lanes = {"a": (line(ys[0]), line(ys[1])), "b": (line(ys[1]), line(ys[2])), "c": (line(ys[2]), line(ys[3]))}
    if dup:
        left, right = lanes["b"]
        lanes["b"] = (left[:2] + [left[1], left[1]] + left[2:], right[:3] + [right[2]] + right[3:])
    if fold is not None:
        left, right = lanes["c"]
        right = [right[0], [25.0 + fold, ys[3]], [25.0, ys[3] - 0.05]] + right[2:]
        lanes["c"] = (left, right)
    return lanes


NEIGHBOURS = {"a": (None, "b"), "b": ("a", "c"), "c": ("b", None)}


def yaml_map(tmp_path, lanes, neighbours=NEIGHBOURS, ids=None):
    ids = ids or {k: k for k in lanes}
    d = {"format": "driving_intention/lane_map", "version": 1, "lanes": [
        {"id": ids[k], "left_bound": lb, "right_bound": rb,
         "left": ids.get(neighbours[k][0]), "right": ids.get(neighbours[k][1])} for k, (lb, rb) in lanes.items()]}
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d))
    return LaneMap.load(p), ids


def commonroad_map(tmp_path, lanes, neighbours=NEIGHBOURS, ids=None):
    """The lanes as a CommonRoad 2020a lanelet network, read like a scene's (datasets/commonroad.py)."""
    from driving_intention.datasets.commonroad import read_lane_map
    ids = ids or {"a": "43488", "b": "43490", "c": "43489"}
    root = ET.Element("commonRoad", commonRoadVersion="2020a", timeStepSize="0.1")
    for k, (lb, rb) in lanes.items():
        el = ET.SubElement(root, "lanelet", id=ids[k])
        for tag, pts in (("leftBound", lb), ("rightBound", rb)):
            bound = ET.SubElement(el, tag)
            for x, y in pts:
                pt = ET.SubElement(bound, "point")
                ET.SubElement(pt, "x").text = repr(float(x))
                ET.SubElement(pt, "y").text = repr(float(y))
        for tag, ref in (("adjacentLeft", neighbours[k][0]), ("adjacentRight", neighbours[k][1])):
            if ref is not None:
                ET.SubElement(el, tag, ref=ids[ref], drivingDir="same")
    p = tmp_path / "scene.xml"
    ET.ElementTree(root).write(p)
    return read_lane_map(ET.parse(p).getroot(), p, name="peachtree-like"), ids


def lanelet2_map(tmp_path, lanes, neighbours=None, ids=None):
    """The lanes as a Lanelet2 map: shared bounds where the lanes touch (neighbours from the routing graph)."""
    b = Builder()
    lines = {}
    for k, (lb, rb) in lanes.items():
        def get(pts, inner):
            key = json.dumps(pts)
            if key not in lines:
                lines[key] = b.line(np.array(pts), "dashed" if inner else "solid")
            return lines[key]
        b.lanelet(k, get(lb, k != "a"), get(rb, k != "c"))
    return load_lane_map(b.write(tmp_path / "m.osm"), origin=ORIGIN), b.ids


SOURCES = {"yaml": yaml_map, "commonroad": commonroad_map, "lanelet2": lanelet2_map}


@pytest.mark.parametrize("source", SOURCES)
def test_repeated_points_are_removed_with_one_note(tmp_path, source):
    (tmp_path / "clean").mkdir()
    clean, _ = SOURCES[source](tmp_path / "clean", _bounds())
    m, ids = SOURCES[source](tmp_path, _bounds(dup=True))
    assert [lane.left.tolist() for lane in m.lanes] == [lane.left.tolist() for lane in clean.lanes]
    assert [lane.right.tolist() for lane in m.lanes] == [lane.right.tolist() for lane in clean.lanes]
    assert [str(n) for n in m.repairs] == [f"lane {ids['b']!r}: repaired: left bound: 2 repeated points removed; "
                                           "right bound: 1 repeated point removed"]
    assert not m.dropped


@pytest.mark.parametrize("source", SOURCES)
def test_a_small_fold_back_at_point_1_of_a_right_bound_is_repaired(tmp_path, source):
    """The NGSIM Peachtree defect (its lanelet 43489 was refused: 'its right bound folds back on itself at
    point 1'): a 0.3 m fold-back is repaired, the lane kept, one note names what changed."""
    m, ids = SOURCES[source](tmp_path, _bounds(fold=0.3))
    assert len(m.lanes) == 3 and not m.dropped
    (note,) = m.repairs
    assert note.lane_id == ids["c"]
    assert "right bound: a 0.30 m fold-back at point 1 [25.3, -10.5] removed (1 point)" in str(note)
    c = m.lanes[m.index[ids["c"]]]
    np.testing.assert_allclose(c.right[:2], [[0.0, -3 * W], [25.0, -3 * W - 0.05]], atol=1e-5)
    loc = m.locate([10.0, 60.0, 60.0], [-2.5 * W, -2.5 * W, -1.5 * W])
    assert m.lane_ids(loc.lane) == [ids["c"], ids["c"], ids["b"]]
    assert m.relation(m.index[ids["b"]], m.index[ids["c"]]) == REL_RIGHT


def _answers_on(m, ids):
    """Vehicles driving 6 s along lanes a, b, c: the last answers by lane name."""
    from driving_intention.models import load_model
    from driving_intention.online import Batch, OnlineConfig, OnlinePredictor
    from driving_intention.paths import default_model_path
    op = OnlinePredictor(load_model(default_model_path()), m, OnlineConfig())
    ans = None
    for k in range(61):
        t = 0.1 * k
        x = 5.0 + 14.0 * t
        ans = op.update(2000.0 + t, Batch.of(["on_a", "on_b", "on_c"], [x, x + 10, x + 5],
                                             [-0.5 * W, -1.5 * W, -2.5 * W], [0.0] * 3, [14.0] * 3,
                                             [4.5] * 3, [1.8] * 3))
    return dict(zip(["a", "b", "c"], ans.status.tolist())), ans


@pytest.mark.parametrize("source", SOURCES)
def test_a_deep_fold_back_leaves_the_lane_out_and_its_vehicles_off_the_map(tmp_path, source):
    from driving_intention.online import STATUS_OFF_MAP, STATUS_OK
    m, ids = SOURCES[source](tmp_path, _bounds(fold=3.0))
    assert sorted(l.lane_id for l in m.lanes) == sorted([ids["a"], ids["b"]])
    (drop,) = m.dropped
    assert drop.lane_id == ids["c"] and "right bound folds back on itself at point 1" in drop.text
    assert "by 3.00 m; at most 0.5 m are repaired" in drop.text
    b = m.lanes[m.index[ids["b"]]]
    assert b.right_neighbour is None
    (note,) = m.repairs                          # the link to the lane left out is removed, and said so
    assert str(note) == f"lane {ids['b']!r}: repaired: right neighbour {ids['c']!r} removed (that lane is left out)"
    status, ans = _answers_on(m, ids)
    assert status == {"a": STATUS_OK, "b": STATUS_OK, "c": STATUS_OFF_MAP}, ans.reason
    assert ans.reason[2] == "not on any lane of the lane map"


@pytest.mark.parametrize("source", ["yaml", "commonroad"])
def test_a_one_sided_neighbour_link_is_completed_where_the_lines_meet(tmp_path, source):
    one_sided = {"a": (None, "b"), "b": (None, "c"), "c": (None, None)}
    m, ids = SOURCES[source](tmp_path, _bounds(), neighbours=one_sided)
    assert [(l.left_neighbour, l.right_neighbour) for l in m.lanes] == \
        [(None, ids["b"]), (ids["a"], ids["c"]), (ids["b"], None)]
    assert [str(n) for n in m.repairs] == [
        f"lane {ids['b']!r}: repaired: left neighbour {ids['a']!r} added (that lane names this one as its right "
        "neighbour; their lines meet, 0.00 m apart)",
        f"lane {ids['c']!r}: repaired: left neighbour {ids['b']!r} added (that lane names this one as its right "
        "neighbour; their lines meet, 0.00 m apart)"]
    i = m.index
    assert m.relation(i[ids["c"]], i[ids["b"]]) == REL_LEFT and m.relation(i[ids["b"]], i[ids["a"]]) == REL_LEFT
    again = LaneMap.from_dict(m.to_dict())            # the repaired map is complete: nothing left to repair
    assert not again.repairs and again.digest() == m.digest()


def test_a_one_sided_link_between_lanes_that_do_not_touch_stays_one_sided(tmp_path):
    lanes = _bounds()
    lanes["c"] = ([[x, y - 20.0] for x, y in lanes["c"][0]], [[x, y - 20.0] for x, y in lanes["c"][1]])
    m, _ = yaml_map(tmp_path, lanes, neighbours={"a": (None, "b"), "b": ("a", "c"), "c": (None, None)})
    assert m.lanes[2].left_neighbour is None and m.lanes[1].right_neighbour == "c"
    (note,) = m.repairs
    assert str(note) == ("lane 'b': repaired: right neighbour 'c' does not name this lane as its left neighbour and "
                         "their lines do not meet (they lie 20.00 m apart): the link stays one-sided")


def test_one_note_per_lane_names_every_change(tmp_path):
    lanes = _bounds(fold=0.3)
    left, right = lanes["c"]
    lanes["c"] = (left[:1] + [left[0]] + left[1:], right)
    m, _ = yaml_map(tmp_path, lanes, neighbours={"a": (None, "b"), "b": ("a", None), "c": ("b", None)})
    assert [n.lane_id for n in m.repairs] == ["b", "c"]
    c = str(m.repairs[1])
    assert c.startswith("lane 'c': repaired: left bound: 1 repeated point removed; right bound: a 0.30 m fold-back "
                        "at point 1 [25.3, -10.5] removed (1 point)")
    assert str(m.repairs[0]).startswith("lane 'b': repaired: right neighbour 'c' added")


@pytest.mark.parametrize("source", SOURCES)
def test_a_map_whose_every_lane_is_broken_is_refused(tmp_path, source):
    lanes = _bounds(fold=3.0)
    for k in ("a", "b"):
        left, right = lanes[k]
        lanes[k] = (left, right[::-1]) if source != "lanelet2" else (left, [right[0], [60.0, right[0][1]],
                                                                           [30.0, right[0][1] - 0.2]] + right[2:])
    from driving_intention.datasets.commonroad import CommonRoadError
    with pytest.raises((LaneMapError, CommonRoadError), match="no usable lane: all 3 lanes have defects") as e:
        SOURCES[source](tmp_path, lanes)
    assert "folds back" in str(e.value)
    assert {"yaml": "m.json", "commonroad": "scene.xml", "lanelet2": "m.osm"}[source] in str(e.value)


def test_bundled_map_and_commonroad_scenes_need_no_repair_beyond_repeated_points(commonroad_dir):
    """The bundled map loads without a note; the US-101 CommonRoad scenes only have repeated points removed
    (which the loader always did): no lane left out, no link added."""
    from driving_intention.datasets.commonroad import read_scene
    from driving_intention.paths import config_dir
    m = LaneMap.load(config_dir() / "lanes/us101_ngsim_12ft.yaml")
    assert not m.repairs and not m.dropped and len(m.lanes) == 8
    notes = []
    for f in sorted(commonroad_dir.glob("*.xml"))[:12]:
        sc = read_scene(f)
        assert not sc.lane_map.dropped, f
        notes += [n.text for n in sc.lane_map.repairs]
    assert notes and all("repeated point" in t and "fold" not in t and "neighbour" not in t for t in notes)


# ---------------------------------------------------------------------- the node
@pytest.mark.ros
def test_node_reads_a_lanelet2_map_and_logs_each_repair_once(ros, tmp_path):
    from driving_intention.ros.convert import make_tracked_array
    from driving_intention.ros.launcher import Predictor
    from ros_util import Client, by_id, topics
    lanes = _bounds(fold=3.0)
    left, right = lanes["a"]
    lanes["a"] = ([left[0], [25.2, 0.0], [25.0, 0.0]] + left[2:], right)     # a 0.2 m fold of the road edge
    b = Builder()
    lines = {}
    for k, (lb, rb) in lanes.items():
        def get(pts, sub):
            key = json.dumps(pts)
            if key not in lines:
                lines[key] = b.line(np.array(pts), sub)
            return lines[key]
        b.lanelet(k, get(lb, "solid" if k == "a" else "dashed"), get(rb, "solid" if k == "c" else "dashed"))
    osm = b.write(tmp_path / "road.osm")
    t = topics()
    with Predictor({**t, "input_qos": "reliable", "lane_map_file": str(osm),
                    "lanelet2_origin": list(ORIGIN)}) as node:
        node.wait_ready()
        log = node.log()
        assert log.count(f"lane {b.ids['a']!r}: repaired: left bound: a 0.20 m fold-back at point 1") == 1, log
        assert log.count(f"lane {b.ids['c']!r}: left out: its right bound folds back") == 1, log
        assert log.count(f"lane {b.ids['b']!r}: repaired: right neighbour {b.ids['c']!r} removed") == 1, log
        assert "2 lane(s) repaired, 1 left out (vehicles there are off the map)" in log
        assert "Lanelet2 road" in log and "(2 lanes" in log
        c = Client(t)
        c.wait_matched()
        for k in range(50):
            s = 0.1 * k
            c.publish(make_tracked_array(1_000_000.0 + s, "map", ["on_b", "on_c"], [10 + 14 * s, 12 + 14 * s],
                                         [-1.5 * W, -2.5 * W], [0.0, 0.0], [14.0, 14.0], [4.5, 4.5], [1.8, 1.8]),
                      spin=0.01)
        ans = by_id(c.wait_answers(50)[-1])
        assert ans["on_b"].status == 0 and ans["on_b"].lane_id == b.ids["b"]
        assert ans["on_c"].status == 2                   # STATUS_OFF_MAP: its lane is left out
        c.close()


@pytest.mark.ros
@pytest.mark.parametrize("origin, msg", [
    ([0.0, 0.0], "cannot load the lane map: "),
    ([95.0, 8.0], "parameter lanelet2_origin: the latitude must be in [-90, 90], got 95.0"),
    ([49.0, 8.4, 1.0], "parameter lanelet2_origin must be [latitude, longitude] (2 numbers)"),
])
def test_node_start_up_fails_clearly_on_a_bad_lanelet2_origin(ros, built, origin, msg):
    import subprocess as sp
    from driving_intention.ros.launcher import Predictor
    from ros_util import topics
    _, osm, _, _ = built
    p = Predictor({**topics(), "lane_map_file": str(osm), "lanelet2_origin": origin})
    p.start()
    try:
        rc = p.proc.wait(30)
    except sp.TimeoutExpired:
        p.stop()
        rc = None
    log = p.log()
    assert rc == 2, log
    assert "start-up failed" in log and msg in log and "Traceback" not in log
    if origin == [0.0, 0.0]:
        assert "needs the origin of its projection" in log
