"""Real maps' lanes are split along their length into lanelets; lanes end (lane drops). Neither may make a
vehicle that drives straight on look like it changes lanes -- not in the labels (samples.label_series, what
evaluate and replay score), not in the features or the node's answers -- and its left / right neighbours must
not change at a lanelet boundary; a vehicle leaving a lane that ends for the one that goes on changes lanes.

The road (written here as a Lanelet2 .osm with latitude / longitude and Autoware's local_x / local_y, read
both by lanelet2_map.read_lanelet2 and as an Autoware map folder): three lanes L | M | R on a straight that
bends into a 600 m left curve; R narrows from 130 m and ends at 160 m (no successor; M goes on). Each lane
is split into lanelets of different lengths, one of them 8 m short (shorter than a 0.5 s step at 20 m/s):

* aligned: every lane split at the same places (adjacent lanelets share their bound: lanelet2's routing
  graph knows their neighbours);
* staggered: each lane split at its own places (no two lanelets share a bound: lanelet2 knows no neighbour,
  lanelet2_map.side_by_side finds them).

Every answer is compared with the same road as one lane per lane (``reference``).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

lanelet2 = pytest.importorskip("lanelet2", reason="the lanelet2 wheel (requirements.txt) is not installed")

from driving_intention.features import RegionParams, Snapshot, compute_rows  # noqa: E402
from driving_intention.lanelet2_map import read_lanelet2  # noqa: E402
from driving_intention.lanes import REL_LEFT, REL_RIGHT, REL_SAME, Lane, LaneMap  # noqa: E402
from driving_intention.maps.autoware import read_autoware_map_folder  # noqa: E402
from driving_intention.samples import LEFT, RIGHT, label_series  # noqa: E402
from driving_intention.tracks import Scene, Track  # noqa: E402
from driving_intention.windows import scene_series  # noqa: E402

W = 3.5
HEADING0, BEND_S, RADIUS = 0.3, 150.0, 600.0     # the reference line: straight, then a left curve
TAPER_S, DROP_S, END_S = 130.0, 160.0, 330.0     # R narrows from TAPER_S and ends at DROP_S
ORIGIN = (35.6, 139.7)
LANES = ("L", "M", "R")
SPLITS = {
    "aligned": {"L": [0, 40, 48, 160, 330], "M": [0, 40, 48, 160, 330], "R": [0, 40, 48, 160]},
    "staggered": {"L": [0, 40, 48, 210, 330], "M": [0, 90, 200, 330], "R": [0, 60, 160]},
}


def ref_line(s):
    """Points (n, 2) and directions of the reference line at arc lengths ``s``."""
    s = np.asarray(s, dtype=np.float64)
    th = HEADING0 + np.maximum(s - BEND_S, 0.0) / RADIUS
    st = np.minimum(s, BEND_S)
    x = np.cos(HEADING0) * st + RADIUS * (np.sin(th) - math.sin(HEADING0))
    y = np.sin(HEADING0) * st - RADIUS * (np.cos(th) - math.cos(HEADING0))
    return np.c_[x, y], th


def point(s, offset):
    """The point ``offset`` left of the reference line at ``s``."""
    p, th = ref_line(s)
    return p + np.asarray(offset, dtype=np.float64).reshape(-1, 1) * np.c_[-np.sin(th), np.cos(th)]


def line_offset(j: int, s):
    """Offset of lane line j (0 = the left edge of L, 3 = the right edge of R) at ``s``."""
    s = np.asarray(s, dtype=np.float64)
    off = np.full(s.shape, -j * W)
    if j == 3:
        off = off + W * np.clip((s - TAPER_S) / (DROP_S - TAPER_S), 0.0, 1.0)
    return off


def stations(a: float, b: float) -> np.ndarray:
    return np.unique(np.r_[np.arange(a, b, 5.0), b, [TAPER_S] if a < TAPER_S < b else []])


def bound(j: int, a: float, b: float) -> np.ndarray:
    s = stations(a, b)
    return point(s, line_offset(j, s))


class Road:
    """The road as Lanelet2 primitives: nodes shared where points coincide, ways per line piece (adjacent
    lanelets of the same piece share theirs), one lanelet per piece of a lane."""

    def __init__(self, splits: dict):
        self.splits = splits
        self.nodes: dict[int, np.ndarray] = {}
        self._at: dict = {}
        self.ways: list = []
        self._way_of: dict = {}
        self.lanelets: list = []          # (relation id, lane, start, end, left way, right way)
        self._next = 1000
        for k, lane in enumerate(LANES):
            xs = splits[lane]
            for a, b in zip(xs[:-1], xs[1:]):
                self.lanelets.append((self._id(), lane, a, b, self._way(k, a, b), self._way(k + 1, a, b)))
        self.lane_of = {str(r): lane for r, lane, *_ in self.lanelets}
        self.start_of = {str(r): a for r, _, a, *_ in self.lanelets}

    def _id(self) -> int:
        self._next += 1
        return self._next

    def _node(self, p) -> int:
        key = (round(float(p[0]), 6), round(float(p[1]), 6))
        if key not in self._at:
            self._at[key] = self._id()
            self.nodes[self._at[key]] = np.array(p, dtype=np.float64)
        return self._at[key]

    def _way(self, j: int, a: float, b: float) -> int:
        if (j, a, b) not in self._way_of:
            wid = self._id()
            self.ways.append((wid, [self._node(p) for p in bound(j, a, b)], "solid" if j in (0, 3) else "dashed"))
            self._way_of[(j, a, b)] = wid
        return self._way_of[(j, a, b)]

    def osm(self) -> str:
        from lanelet2.core import BasicPoint3d
        from lanelet2.io import Origin
        from lanelet2.projection import UtmProjector
        proj = UtmProjector(Origin(*ORIGIN))
        out = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="test_lanelet_splits">']
        for nid, (x, y) in self.nodes.items():
            g = proj.reverse(BasicPoint3d(float(x), float(y), 0.0))
            out.append(f'  <node id="{nid}" lat="{g.lat:.12f}" lon="{g.lon:.12f}"><tag k="local_x" v="{float(x)!r}"/>'
                       f'<tag k="local_y" v="{float(y)!r}"/><tag k="ele" v="0.0"/></node>')
        for wid, refs, sub in self.ways:
            out.append(f'  <way id="{wid}">' + "".join(f'<nd ref="{r}"/>' for r in refs)
                       + f'<tag k="type" v="line_thin"/><tag k="subtype" v="{sub}"/></way>')
        for rid, _, _, _, left, right in self.lanelets:
            out.append(f'  <relation id="{rid}"><member type="way" ref="{left}" role="left"/>'
                       f'<member type="way" ref="{right}" role="right"/><tag k="type" v="lanelet"/>'
                       '<tag k="subtype" v="road"/><tag k="location" v="urban"/><tag k="one_way" v="yes"/>'
                       '<tag k="speed_limit" v="50"/></relation>')
        return "\n".join(out + ["</osm>"]) + "\n"


def reference() -> LaneMap:
    """The same road, one lane per lane (each lane's bounds have its own pieces' points)."""
    lanes = []
    for k, lane in enumerate(LANES):
        xs = SPLITS["aligned"][lane]
        a, b = xs[0], xs[-1]
        lanes.append(Lane(lane, bound(k, a, b), bound(k + 1, a, b),
                          left_neighbour=LANES[k - 1] if k > 0 else None,
                          right_neighbour=LANES[k + 1] if k + 1 < len(LANES) else None))
    return LaneMap(lanes, name="one lane per lane")


def reference_for(kind: str) -> LaneMap:
    """The reference with the stations of ``kind``'s pieces (the same quads as the split map)."""
    lanes = []
    for k, lane in enumerate(LANES):
        xs = SPLITS[kind][lane]
        s = np.unique(np.concatenate([stations(a, b) for a, b in zip(xs[:-1], xs[1:])]))
        lanes.append(Lane(lane, point(s, line_offset(k, s)), point(s, line_offset(k + 1, s)),
                          left_neighbour=LANES[k - 1] if k > 0 else None,
                          right_neighbour=LANES[k + 1] if k + 1 < len(LANES) else None))
    return LaneMap(lanes, name=f"one lane per lane ({kind})")


@pytest.fixture(scope="module", params=[(kind, reader) for kind in SPLITS for reader in ("lanelet2", "autoware")],
                ids=lambda p: f"{p[0]}-{p[1]}")
def split_map(request, tmp_path_factory):
    kind, reader = request.param
    road = Road(SPLITS[kind])
    d = tmp_path_factory.mktemp(f"{kind}_{reader}")
    (d / "lanelet2_map.osm").write_text(road.osm())
    if reader == "lanelet2":
        lm = read_lanelet2(d / "lanelet2_map.osm", ORIGIN)
    else:
        (d / "map_projector_info.yaml").write_text("projector_type: Local\n")
        lm = read_autoware_map_folder(d)
    return kind, road, lm


# ---------------------------------------------------------------------- traffic
def ramp(t, t0, t1, y0, y1):
    """A smooth (cosine) lateral move from y0 to y1 between t0 and t1."""
    u = np.clip((np.asarray(t, dtype=np.float64) - t0) / (t1 - t0), 0.0, 1.0)
    return y0 + (y1 - y0) * 0.5 * (1.0 - np.cos(math.pi * u))


def centre(lane: str) -> float:
    return -(LANES.index(lane) + 0.5) * W


# vehicle: (s at t = 0, speed, duration, [(t0, t1, from lane, to lane), ...] or the lane it keeps), the
# directions of its lane changes
TRAFFIC = {
    "L_straight": (0.0, 22.0, 14.0, "L", []),
    "M_straight": (5.0, 27.0, 11.5, "M", []),
    "R_straight": (0.0, 12.0, 9.0, "R", []),                      # leaves the map before the taper
    "pair_L": (2.0, 18.0, 16.0, "L", []),                         # side by side with pair_M
    "pair_M": (2.0, 18.0, 16.0, "M", []),
    "merge": (0.0, 20.0, 12.0, [(5.0, 8.0, "R", "M")], [LEFT]),   # leaves R before it ends
    "right_and_back": (10.0, 15.0, 14.0, [(2.5, 5.5, "M", "R"), (6.5, 9.0, "R", "M")], [RIGHT, LEFT]),
    "at_a_boundary": (40.0, 20.0, 12.0, [(4.5, 7.5, "L", "M")], [RIGHT]),   # crosses the line at 160 m
    "M_to_L": (103.0, 25.0, 8.0, [(4.5, 7.5, "M", "L")], [LEFT]),
}


def trajectories():
    """Per vehicle: t, x, y, heading, speed at 10 Hz (heading along the motion)."""
    out = {}
    for vid, (s0, v, dur, plan, _) in TRAFFIC.items():
        t = np.round(np.arange(0.0, dur + 1e-9, 0.1), 6)
        if isinstance(plan, str):
            off = np.full(t.size, centre(plan))
        else:
            off = np.full(t.size, centre(plan[0][2]))
            for t0, t1, a, b in plan:       # (0.03 s later: never on a lane line at a 0.1 s step)
                off = np.where(t >= t0, ramp(t, t0 + 0.03, t1 + 0.03, centre(a), centre(b)), off)
        s = s0 + 0.37 + v * t            # (not on the bounds' points: no ties between two quads)
        p = point(s, off)
        _, th = ref_line(s)
        off_rate = np.gradient(off, t) if t.size > 1 else np.zeros_like(t)
        heading = th + np.arctan2(off_rate, v)
        out[vid] = (t, p[:, 0], p[:, 1], heading, np.hypot(v, off_rate))
    return out


def scene_on(lane_map: LaneMap) -> Scene:
    tracks = [Track(vid, t, x, y, h, sp, 4.5, 1.8) for vid, (t, x, y, h, sp) in trajectories().items()]
    return Scene("splits", tracks, lane_map, group="splits")


# ---------------------------------------------------------------------- the map
def test_the_lanelets_of_a_lane_are_one_lane_and_its_neighbours_are_beside_it(split_map):
    kind, road, lm = split_map
    assert lm.notes() == []
    letter = road.lane_of
    pieces = {lane: [lm.index[str(r)] for r, ln, *_ in road.lanelets if ln == lane] for lane in LANES}
    assert [len(v) for v in pieces.values()] == [len(SPLITS[kind][ln]) - 1 for ln in LANES]
    # R's last lanelet ends: no successor (a lane drop); M goes on
    last_r = lm.lanes[pieces["R"][-1]]
    assert last_r.successors == [] and lm.lanes[pieces["M"][-1]].successors == []
    span = {lm.index[str(r)]: (a, b) for r, _, a, b, *_ in road.lanelets}
    for lane in LANES:                # the lanelets of a lane, up to ALONG_M (100 m) of others between them
        for a in pieces[lane]:
            for b in pieces[lane]:
                gap = max(span[b][0] - span[a][1], span[a][0] - span[b][1], 0.0)
                if gap <= 90.0:
                    assert lm.relation(a, b) == REL_SAME, (kind, lane, span[a], span[b])
                elif gap > 110.0:
                    assert lm.relation(a, b) != REL_SAME, (kind, lane, span[a], span[b])
    # every lanelet has the neighbour beside it (staggered: lanelet2 knows none, the geometry does)
    for lane in lm.lanes:
        me = letter[lane.lane_id]
        want_left = {"L": None, "M": "L", "R": "M"}[me]
        want_right = {"L": "M", "M": "R", "R": None}[me]
        if me == "M" and road.start_of[lane.lane_id] >= DROP_S:        # beyond the lane drop
            want_right = None
        assert (letter.get(lane.left_neighbour), letter.get(lane.right_neighbour)) == (want_left, want_right), \
            (kind, me, road.start_of[lane.lane_id])
    for a in pieces["M"]:                     # the pieces of L beside or near M are left of it, and so on
        for b in pieces["L"] + pieces["R"]:
            gap = max(span[b][0] - span[a][1], span[a][0] - span[b][1], 0.0)
            if gap <= 40.0:
                side = REL_LEFT if b in pieces["L"] else REL_RIGHT
                assert lm.relation(a, b) == side and lm.relation(b, a) == REL_LEFT + REL_RIGHT - side, \
                    (kind, span[a], span[b])
    assert all(lm.has_left[i] for i in pieces["M"] + pieces["R"]) and not any(lm.has_left[i] for i in pieces["L"])
    assert all(lm.has_right[i] for i in pieces["L"]) and not any(lm.has_right[i] for i in pieces["R"])


# ---------------------------------------------------------------------- labels
def test_labels_straight_through_lanelet_boundaries_keep_and_the_lane_drop_is_a_lane_change(split_map):
    kind, road, lm = split_map
    ref = reference_for(kind)
    split_series = {s.vehicle_id: s for s in scene_series(scene_on(lm), "target.v2")}
    ref_series = {s.vehicle_id: s for s in scene_series(scene_on(ref), "target.v2")}
    assert set(split_series) == set(TRAFFIC)
    crossed = 0
    for vid, (_, _, _, plan, directions) in TRAFFIC.items():
        s, r = split_series[vid], ref_series[vid]
        got = label_series(s, lm.relation_matrix)
        want = label_series(r, ref.relation_matrix)
        # the same lane (by letter) at every step, and lanelet boundaries crossed along the way
        letters = [road.lane_of.get(i, "") for i in lm.lane_ids(s.label_lane)]
        assert letters == ref.lane_ids(r.label_lane), vid
        crossed += int(np.sum(np.diff(s.label_lane) != 0)) - len(directions)
        events = [(e.index, e.label) for e in got[0]]
        assert [lab for _, lab in events] == directions, (kind, vid)
        assert events == [(e.index, e.label) for e in want[0]], vid
        assert got[1] == want[1] and got[2] == want[2], vid            # lane-change and keep samples
        moves = [(road.lane_of[lm.lanes[e.from_lane].lane_id], road.lane_of[lm.lanes[e.to_lane].lane_id])
                 for e in got[0]]
        assert moves == ([] if isinstance(plan, str) else [(a, b) for _, _, a, b in plan]), (kind, vid)
        np.testing.assert_allclose(s.rows, r.rows, rtol=0, atol=1e-5, err_msg=vid)   # (lat / lon: 1e-7 m)
    assert crossed >= 10          # the straight drives went through lanelet boundaries (the 8 m one included)
    # the vehicles that keep their lane give keep samples on the split map too
    keeps = sum(len(label_series(split_series[v], lm.relation_matrix)[2]) for v in ("L_straight", "pair_L", "pair_M"))
    assert keeps >= 6


def test_features_and_neighbours_do_not_change_at_a_lanelet_boundary(split_map):
    """Every vehicle's feature row with its surroundings and the neighbour lanes' speeds is the reference's,
    at every 0.1 s; pair_L stays left of pair_M however their lanelets change."""
    kind, road, lm = split_map
    ref = reference_for(kind)
    traj = trajectories()
    times = np.round(np.arange(0.0, 16.0 + 1e-9, 0.1), 6)
    n_pair = 0
    for t in times:
        ids = [v for v, (tt, *_r) in traj.items() if tt[0] - 1e-9 <= t <= tt[-1] + 1e-9]
        k = [int(round(t / 0.1)) for _ in ids]
        arr = np.array([[traj[v][c][j] for c in range(1, 5)] for v, j in zip(ids, k)])
        snap = Snapshot(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], np.full(len(ids), 4.5), np.full(len(ids), 1.8))
        a = compute_rows(lm, snap, "target+surround+speed.v2", RegionParams())
        b = compute_rows(ref, snap, "target+surround+speed.v2", RegionParams())
        np.testing.assert_allclose(a.values, b.values, rtol=0, atol=1e-5, err_msg=f"{kind} t={t}")
        assert [road.lane_of.get(i, "") for i in lm.lane_ids(a.lane)] == ref.lane_ids(b.lane)
        assert lm.has_left[np.maximum(a.lane, 0)].tolist() == ref.has_left[np.maximum(b.lane, 0)].tolist()
        assert lm.has_right[np.maximum(a.lane, 0)].tolist() == ref.has_right[np.maximum(b.lane, 0)].tolist()
        if "pair_L" in ids:
            pl, pm = a.lane[ids.index("pair_L")], a.lane[ids.index("pair_M")]
            assert lm.relation(pm, pl) == REL_LEFT and lm.relation(pl, pm) == REL_RIGHT, t
            n_pair += 1
    assert n_pair > 150


def test_the_live_cycle_answers_on_the_split_map_as_on_one_lane_per_lane(split_map):
    from driving_intention.models import load_model
    from driving_intention.online import STATUS_OK, Batch, OnlineConfig, OnlinePredictor
    from driving_intention.paths import default_model_path
    kind, road, lm = split_map
    ref = reference_for(kind)
    model = load_model(default_model_path())
    ops = OnlinePredictor(model, lm, OnlineConfig()), OnlinePredictor(model, ref, OnlineConfig())
    traj = trajectories()
    n_ok = 0
    for t in np.round(np.arange(0.0, 16.0 + 1e-9, 0.1), 6):
        ids = [v for v, (tt, *_r) in traj.items() if tt[0] - 1e-9 <= t <= tt[-1] + 1e-9]
        j = int(round(t / 0.1))
        cols = [[traj[v][c][j] for v in ids] for c in range(1, 5)]
        n = len(ids)
        a, b = (op.update(1000.0 + t, Batch.of(ids, *cols, [4.5] * n, [1.8] * n)) for op in ops)
        assert a.status.tolist() == b.status.tolist(), t
        np.testing.assert_allclose(a.prob, b.prob, rtol=0, atol=1e-6, equal_nan=True)
        assert a.intention.tolist() == b.intention.tolist()
        assert [road.lane_of.get(i, "") for i in a.lane_id] == b.lane_id
        n_ok += int((a.status == STATUS_OK).sum())
    assert n_ok > 300
