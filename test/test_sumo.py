"""SUMO simulation: the generated folder, its reader, labels against SUMO's own lane changes, and
the live ``sumo_feed`` node answered by the predictor over real DDS (loopback, own domain id)."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from driving_intention import ros_env
from driving_intention.datasets import DatasetError, detect, load_folder
from driving_intention.datasets.sumo import SumoFolderError, is_sumo_folder, read_folder, read_trajectories
from driving_intention.lanes import REL_LEFT, REL_RIGHT, LaneMap
from driving_intention.samples import LEFT, RIGHT, build_samples, label_series
from driving_intention.simulate import TIME_BASE, simulate
from driving_intention.windows import scene_series

REPO = Path(__file__).resolve().parents[1]
MINUTES = 1.5
SEED = 3


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "sumo_seed3"
    simulate(out, minutes=MINUTES, seed=SEED, progress=False)
    return out


@pytest.fixture(scope="module")
def scene(sim_dir):
    return read_folder(sim_dir)


@pytest.fixture(scope="module")
def cols(sim_dir):
    return read_trajectories(sim_dir / "trajectories.csv")


def sumo_lane_changes(cols) -> dict:
    """SUMO's own lane changes per vehicle: (stamp, LEFT/RIGHT, row before, row after); a lane index
    change between two steps on the same normal edge (SUMO lane 0 is the rightmost: + = left)."""
    ids = np.array(cols["id"], dtype=object)
    lanes = np.array(cols["sumo_lane"], dtype=object)
    idx = cols["sumo_lane_index"]
    order = np.lexsort((cols["t"], ids))
    out = defaultdict(list)
    for a, b in zip(order[:-1], order[1:]):
        if ids[a] != ids[b] or lanes[a] == lanes[b] or lanes[a][0] == ":" or lanes[b][0] == ":":
            continue
        if lanes[a].rsplit("_", 1)[0] == lanes[b].rsplit("_", 1)[0]:
            out[ids[b]].append((cols["t"][b], LEFT if idx[b] > idx[a] else RIGHT, a, b))
    return out


# ---------------------------------------------------------------------- the folder and its reader
def test_folder_is_recognised_and_read(sim_dir, scene):
    head = json.loads((sim_dir / "sumo_scene.json").read_text())
    assert head["format"] == "driving_intention/sumo" and head["version"] == 1
    assert head["seed"] == SEED and head["minutes"] == MINUTES and head["dt"] == 0.1
    assert head["sumo_version"].startswith("SUMO 1.28")
    assert is_sumo_folder(sim_dir) and detect(sim_dir) == "sumo"
    res = load_folder(sim_dir)
    assert res.kind == "sumo" and len(res.scenes) == 1
    assert scene.scene_id == sim_dir.name == scene.group
    assert len(scene.tracks) == head["tracks"] and head["vehicles"] > 60
    assert sum(len(t) for t in scene.tracks) == head["rows"]
    assert scene.lane_map.digest() == head["lane_map_digest"] == LaneMap.load(sim_dir / "lanes.yaml").digest()
    assert scene.lane_map.frame_id == "map"
    # stamps: simulation time + a base on the 0.5 s grid, 0.1 s steps, never zero
    assert TIME_BASE % 0.5 == 0
    for tr in scene.tracks:
        assert tr.t_start > TIME_BASE and tr.t_end <= TIME_BASE + 60 * MINUTES + 1e-6
        np.testing.assert_allclose(np.diff(tr.t), 0.1, atol=2e-3)
    # mixed vehicle types of different sizes
    vehicles = (sim_dir / "vehicles.csv").read_text().splitlines()[1:]
    classes = {line.split(",")[2] for line in vehicles}
    assert {"passenger", "truck"} <= classes
    lengths = np.array([tr.length for tr in scene.tracks])
    widths = np.array([tr.width for tr in scene.tracks])
    assert lengths.min() < 5.5 and lengths.max() > 10 and widths.min() < 2.0 and widths.max() > 2.4


def test_same_seed_same_traffic(tmp_path):
    a = simulate(tmp_path / "a", minutes=0.3, seed=7, progress=False)
    b = simulate(tmp_path / "b", minutes=0.3, seed=7, progress=False)
    c = simulate(tmp_path / "c", minutes=0.3, seed=8, progress=False)
    ta, tb, tc = ((tmp_path / k / "trajectories.csv").read_bytes() for k in "abc")
    assert ta == tb and ta != tc
    assert a["rows"] == b["rows"] and a["lane_map_digest"] == c["lane_map_digest"]


def test_lane_map_neighbours_and_bounds(sim_dir, scene):
    lm = scene.lane_map
    net = ET.parse(sim_dir / "sumo" / "highway.net.xml").getroot()
    checked = 0
    for edge in net.findall("edge"):
        if edge.get("function") == "internal":
            continue
        lanes = sorted(edge.findall("lane"), key=lambda ln: int(ln.get("index")))
        ids = [ln.get("id") for ln in lanes]
        for i, ln in enumerate(lanes):
            lane = lm.lanes[lm.index[ids[i]]]
            # SUMO lane 0 is the rightmost: the left neighbour is the next index
            assert lane.left_neighbour == (ids[i + 1] if i + 1 < len(ids) else None)
            assert lane.right_neighbour == (ids[i - 1] if i > 0 else None)
            if i + 1 < len(ids):
                assert lm.relation(lm.index[ids[i]], lm.index[ids[i + 1]]) == REL_LEFT
                assert lm.relation(lm.index[ids[i + 1]], lm.index[ids[i]]) == REL_RIGHT
            # bounds: the SUMO centre line offset by half the width to the left / right of travel
            shape = np.array([[float(v) for v in p.split(",")] for p in ln.get("shape").split()])
            mid = 0.5 * (shape[0] + shape[1])
            loc = lm.locate([mid[0]], [mid[1]])
            assert lm.lane_ids(loc.lane) == [ids[i]]
            assert loc.d1[0] == pytest.approx(float(ln.get("width")) / 2, abs=0.02)
            assert loc.d2[0] == pytest.approx(float(ln.get("width")) / 2, abs=0.02)
            d = shape[1] - shape[0]
            left_normal = np.array([-d[1], d[0]]) / np.hypot(*d)
            p_left = mid + 1.5 * left_normal         # 1.5 m to the left of the centre: d1 shrinks
            assert lm.locate([p_left[0]], [p_left[1]]).d1[0] == pytest.approx(0.25, abs=0.02)
            checked += 1
    assert checked == 19
    # consecutive edges are linked: A_0 -> B_1 (the on-ramp's acceleration lane is B_0), ramp -> B_0
    assert lm.lanes[lm.index["A_0"]].successors == ["B_1"]
    assert lm.lanes[lm.index["rin_0"]].successors == ["B_0"]
    assert lm.lanes[lm.index["D_0"]].successors == ["rout_0"]
    assert lm.lanes[lm.index["B_0"]].successors == []          # the acceleration lane ends
    assert lm.lanes[lm.index["B_0"]].predecessors == ["rin_0"]
    assert lm.lanes[lm.index["D_0"]].predecessors == []        # the deceleration lane begins


def test_every_position_is_on_the_map(scene, cols):
    lm = scene.lane_map
    loc = lm.locate(cols["x"], cols["y"])
    assert loc.on_map.all(), np.array(cols["sumo_lane"], dtype=object)[~loc.on_map][:10]
    # the map lane is SUMO's lane except near a lane line or a junction (SUMO takes the front bumper)
    lanes = np.array(cols["sumo_lane"], dtype=object)
    normal = np.array([s[0] != ":" for s in lanes])
    ours = np.array(lm.lane_ids(loc.lane), dtype=object)
    assert np.mean(ours[normal] == lanes[normal]) > 0.97
    # crossing a junction is no lane change: every track's lane sequence stays one run unless SUMO
    # reports a lane change for that vehicle
    # (a vehicle that SUMO lets drive on a lane line can have its centre across it near a junction:
    # by EVALUATION.md's centre rule that is a lane change SUMO does not report; allow a few)
    changes = sumo_lane_changes(cols)
    with_events = without_sumo = 0
    for s in scene_series(scene, "target"):
        events, _, _ = label_series(s, lm.relation_matrix)
        if events:
            with_events += 1
            without_sumo += s.vehicle_id not in changes
    assert with_events > 20 and without_sumo / with_events < 0.05, (without_sumo, with_events)


def test_positions_are_centres_and_headings_ccw(cols):
    ids = np.array(cols["id"], dtype=object)
    lanes = np.array(cols["sumo_lane"], dtype=object)
    _, first = np.unique(ids, return_index=True)
    # SUMO inserts a vehicle with its back at 0.1 m of the lane: a centre is at length / 2 + 0.1
    on_a = first[np.array([lanes[i].startswith("A_") for i in first])]
    assert on_a.size > 20
    np.testing.assert_allclose(cols["x"][on_a] - cols["length"][on_a] / 2, 0.1, atol=0.02)
    # headings point along the motion (radians, counter-clockwise from +x)
    order = np.lexsort((cols["t"], ids))
    a, b = order[:-1], order[1:]
    dx, dy = cols["x"][b] - cols["x"][a], cols["y"][b] - cols["y"][a]
    moving = (ids[a] == ids[b]) & (np.hypot(dx, dy) > 0.5)
    err = np.angle(np.exp(1j * (np.arctan2(dy, dx) - cols["heading"][b])))[moving]
    assert np.percentile(np.abs(err), 99) < 0.03
    # the off-ramp runs down to the right (-y): negative headings there
    on_ramp = np.array([s == "rout_0" for s in lanes])
    assert on_ramp.any() and np.median(cols["heading"][on_ramp]) < -0.05


def test_lane_change_directions_match_sumo(scene, cols):
    lm = scene.lane_map
    changes = sumo_lane_changes(cols)
    n_sumo = sum(len(v) for v in changes.values())
    assert n_sumo > 50
    # 1. the map itself: 0.3 s before / after each SUMO lane change, our lanes are left / right
    #    neighbours in the direction SUMO's index moved (flicker across a line left out)
    agree = total = 0
    loc = lm.locate(cols["x"], cols["y"]).lane
    ids = np.array(cols["id"], dtype=object)
    for vid, evs in changes.items():
        rows = np.flatnonzero(ids == vid)
        rows = rows[np.argsort(cols["t"][rows])]
        pos = {r: k for k, r in enumerate(rows)}
        for k, (t, lab, ra, rb) in enumerate(evs):
            if any(abs(t - t2) < 1.0 for j, (t2, *_ ) in enumerate(evs) if j != k):
                continue
            i0, i1 = pos[ra] - 3, pos[rb] + 3
            if i0 < 0 or i1 >= rows.size:
                continue
            rel = lm.relation(int(loc[rows[i0]]), int(loc[rows[i1]]))
            total += 1
            agree += rel == (REL_LEFT if lab == LEFT else REL_RIGHT)
    assert total > 40 and agree / total > 0.95, (agree, total)
    # 2. the labels: every lane-change event has a SUMO lane change of the same direction close by
    events = []
    for s in scene_series(scene, "target"):
        events += label_series(s, lm.relation_matrix)[0]
    left = [e for e in events if e.label == LEFT]
    right = [e for e in events if e.label == RIGHT]
    assert len(left) > 20 and len(right) > 5
    matched = 0
    for e in events:
        near = [lab for t, lab, *_ in changes.get(e.vehicle_id, []) if abs(t - e.t_c) <= 1.5]
        assert not near or e.label in near, (e.vehicle_id, e.t_c - TIME_BASE, e.label, near)  # never the wrong way
        matched += e.label in near
    assert matched / len(events) > 0.95, (matched, len(events))
    # and most SUMO lane changes (after which the vehicle keeps its new lane) are found
    stable = [(vid, t) for vid, evs in changes.items() for k, (t, *_ ) in enumerate(evs)
              if all(abs(t - t2) >= 1.0 for j, (t2, *_ ) in enumerate(evs) if j != k)]
    found = {(e.vehicle_id, round(e.t_c, 1)) for e in events}
    hits = sum(any((vid, round(t + d, 1)) in found for d in np.arange(-1.5, 1.51, 0.1)) for vid, t in stable)
    assert hits / len(stable) > 0.75, (hits, len(stable))


def test_samples_can_be_built(scene):
    s = build_samples([scene], "full")
    c = s.counts()
    assert c["keep"] > 100 and c["0.0"]["left"] > 10 and c["0.0"]["right"] > 3
    assert np.all(np.isfinite(s.X)) and set(s.group) == {scene.scene_id}


def test_cli_simulate_then_evaluate(tmp_path):
    exe = Path(sys.prefix) / "bin" / "driving-intention"
    out = tmp_path / "sim"
    r = subprocess.run([str(exe), "simulate", "--out", str(out), "--minutes", "0.6", "--seed", "2"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "vehicles" in r.stdout and "lane changes" in r.stdout
    r = subprocess.run([str(exe), "evaluate", "--data", str(out), "--json", str(tmp_path / "ev.json")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads((tmp_path / "ev.json").read_text())
    assert rep["data"][0]["kind"] == "sumo"


def _copy(sim_dir, dst) -> Path:
    dst.mkdir()
    for name in ("sumo_scene.json", "lanes.yaml"):
        shutil.copy(sim_dir / name, dst / name)
    lines = (sim_dir / "trajectories.csv").read_text().splitlines()[:200]
    (dst / "trajectories.csv").write_text("\n".join(lines) + "\n")
    return dst


def test_malformed_folders_are_clear_errors(sim_dir, tmp_path):
    d = _copy(sim_dir, tmp_path / "ok")
    assert len(read_folder(d).tracks) >= 1
    # a bad number names file and line
    lines = (d / "trajectories.csv").read_text().splitlines()
    bad = lines[2].split(",")
    bad[2] = "abc"
    lines[2] = ",".join(bad)
    (d / "trajectories.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(SumoFolderError, match=r"trajectories.csv: line 3: column 'x' is not a number"):
        read_folder(d)
    lines[2] = ",".join(bad[:5])
    (d / "trajectories.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(SumoFolderError, match=r"trajectories.csv: line 3: 5 fields"):
        read_folder(d)
    (d / "trajectories.csv").write_text("t,id,x,y\n1,a,0,0\n")
    with pytest.raises(SumoFolderError, match=r"trajectories.csv: line 1: missing column\(s\) heading"):
        read_folder(d)
    # repeated time of one vehicle
    (d / "trajectories.csv").write_text("\n".join([lines[0], lines[1], lines[1]]) + "\n")
    with pytest.raises(SumoFolderError, match="not strictly increasing"):
        read_folder(d)
    # lane map and header
    d2 = _copy(sim_dir, tmp_path / "nomap")
    (d2 / "lanes.yaml").unlink()
    with pytest.raises(SumoFolderError, match="lanes.yaml"):
        read_folder(d2)
    d3 = _copy(sim_dir, tmp_path / "badjson")
    (d3 / "sumo_scene.json").write_text("{not json")
    assert not is_sumo_folder(d3)
    with pytest.raises(SumoFolderError, match="sumo_scene.json: not valid JSON"):
        read_folder(d3)
    d4 = _copy(sim_dir, tmp_path / "otherformat")
    (d4 / "sumo_scene.json").write_text(json.dumps({"format": "something/else", "version": 1}))
    assert not is_sumo_folder(d4)
    with pytest.raises(DatasetError):
        detect(d4)
    (d4 / "sumo_scene.json").write_text(json.dumps({"format": "driving_intention/sumo", "version": 9}))
    with pytest.raises(SumoFolderError, match="unsupported version 9"):
        read_folder(d4)


# ---------------------------------------------------------------------- the live feed over DDS
def start_feed(tmp_path: Path, params: dict, env: dict | None = None):
    """A running sumo_feed process on this test run's domain, loopback only (launcher.RosProcess)."""
    from driving_intention.ros.launcher import RosProcess
    try:
        feed = RosProcess("sumo_feed", params, log_path=tmp_path / f"sumo_feed_{time.monotonic_ns()}.log", env=env)
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    return feed.start()


@pytest.mark.ros
def test_predictor_answers_the_live_feed(ros, tmp_path):
    import rclpy
    from driving_intention_msgs.msg import VehicleIntentionArray
    from rosgraph_msgs.msg import Clock
    from driving_intention.ros.launcher import Predictor
    from ros_util import RELIABLE, topics

    t = topics()
    t["lane_map_topic"] = t["input_topic"] + "_map"
    node = rclpy.create_node("test_sumo_client")
    answers, clocks = [], []
    node.create_subscription(VehicleIntentionArray, t["output_topic"], answers.append, RELIABLE)
    node.create_subscription(Clock, "/clock", clocks.append, 100)
    with Predictor({**t, "input_qos": "reliable"}) as pred:
        pred.wait_ready()
        deadline = time.time() + 20
        while node.count_publishers(t["output_topic"]) == 0 and time.time() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        # 12 s of simulated traffic at 3 x real time, after a 20 s warm-up that fills the road
        feed = start_feed(tmp_path, {"topic": t["input_topic"], "lane_map_topic": t["lane_map_topic"],
                                     "minutes": 0.2, "rate": 3.0, "warmup_s": 20.0, "seed": 4,
                                     "wait_for_subscribers": 1})
        try:
            deadline = time.time() + 60
            while feed.proc.poll() is None and time.time() < deadline:
                rclpy.spin_once(node, timeout_sec=0.05)
            end = time.time() + 2.0
            while time.time() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
            rc = feed.stop()
        finally:
            feed.stop()
        log = feed.log()
        assert rc == 0, log[-3000:]
        assert "sumo_feed ready" in log and "simulation finished after 120 published steps" in log, log[-3000:]
        assert "Traceback" not in log
        assert "lane map replaced by 'SUMO highway" in pred.log(), pred.log()[-3000:]
    node.destroy_node()
    assert len(answers) > 100, len(answers)          # every step answered (the feed waits for the predictor)
    stamps = [a.header.stamp.sec + a.header.stamp.nanosec * 1e-9 for a in answers]
    assert min(stamps) >= TIME_BASE + 20.0 - 1e-6 and max(stamps) <= TIME_BASE + 32.0 + 1e-6
    assert all(a.header.stamp.nanosec % 100_000_000 == 0 for a in answers)   # exact 0.1 s steps
    sumo_lanes = {f"{e}_{i}" for e, n in (("A", 3), ("B", 4), ("C", 3), ("D", 4), ("E", 3)) for i in range(n)}
    sumo_lanes |= {"rin_0", "rout_0"}
    ok = [(s, v) for s, a in zip(stamps, answers) for v in a.intentions if v.status == 0]
    assert len(ok) > 200, len(ok)
    first_ok = min(s for s, _ in ok) - TIME_BASE - 20.0
    assert first_ok <= 6.0, first_ok                      # answered within ~5 s of simulated time
    for _, v in ok:
        p = np.array([v.probability_left, v.probability_right, v.probability_keep])
        assert p.sum() == pytest.approx(1.0, abs=1e-5) and v.lane_id in sumo_lanes
    assert clocks and clocks[-1].clock.sec >= int(TIME_BASE)


@pytest.mark.ros
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_feed_stops_cleanly_on_a_signal(ros, tmp_path, sig):
    from ros_util import topics
    feed = start_feed(tmp_path, {"topic": topics()["input_topic"], "lane_map_topic": "", "publish_clock": False,
                                 "minutes": 10.0, "rate": 1.0})
    feed.wait_for("sumo_feed ready")
    time.sleep(0.5)
    rc = feed.stop(sig=sig)
    log = feed.log()
    assert rc == 0, log
    assert "interrupted after" in log and "Traceback" not in log


@pytest.mark.ros
def test_feed_refuses_a_non_loopback_environment(tmp_path):
    env = ros_env.ros_environment(int(os.environ["ROS_DOMAIN_ID"]))
    env.pop("ROS_DOMAIN_ID")            # would share domain 0: refused before any ROS context starts
    feed = start_feed(tmp_path, {"minutes": 0.1}, env=env)
    rc = feed.proc.wait(30)
    feed.stop()
    assert rc == 2 and "refusing to start" in feed.log() and "ROS_DOMAIN_ID is not set" in feed.log()


# ---------------------------------------------------------------------- other roads, a corpus of them
@pytest.mark.parametrize("road", [dict(lanes=2, speed_kmh=80.0, bend_m=0.0, ramps=False, demand=0.7),
                                  dict(lanes=5, speed_kmh=130.0, bend_m=40.0, ramps=True, demand=1.9)])
def test_other_roads_are_simulated_on_their_own_map(tmp_path, road):
    from driving_intention.simulate import Road
    r = Road(**road)
    rec = simulate(tmp_path / "s", minutes=0.5, seed=4, progress=False, road=r)
    assert rec["road"] == r.to_dict() and rec["vehicles"] > 10
    sc = read_folder(tmp_path / "s")
    lm = sc.lane_map
    main = [ln for ln in lm.lanes if ln.lane_id.startswith("A_")]        # the first edge: the main lanes only
    assert len(main) == r.lanes and r.describe() in lm.name
    assert (not any(ln.lane_id.startswith("rin") for ln in lm.lanes)) == (not r.ramps)
    # every state is on a lane; the speed limit shows in the traffic
    cols = read_trajectories(tmp_path / "s" / "trajectories.csv")
    assert np.mean(lm.locate(cols["x"], cols["y"]).lane >= 0) > 0.99
    assert np.percentile(cols["speed"], 95) < r.speed_mps * 1.45
    with pytest.raises(ValueError, match="lanes"):
        Road(lanes=0)


def test_corpus_fans_out_over_roads_and_is_read_as_one_dataset(tmp_path):
    from driving_intention.corpus import build_corpus, draw_roads
    assert draw_roads(4, 7) == draw_roads(4, 7) and draw_roads(4, 7) != draw_roads(4, 8)
    m = build_corpus(tmp_path / "c", roads=2, minutes=0.3, seed=7, jobs=2, progress=False)
    assert [e["folder"] for e in m["roads"]] == ["road_00", "road_01"] and not any(e["cached"] for e in m["roads"])
    assert detect(tmp_path / "c") == "sumo_corpus"
    res = load_folder(tmp_path / "c")
    assert [s.scene_id for s in res.scenes] == ["road_00", "road_01"]
    assert [s.meta["road"] for s in res.scenes] == [e["road"] for e in m["roads"]]
    again = build_corpus(tmp_path / "c", roads=2, minutes=0.3, seed=7, jobs=2, progress=False)
    assert all(e["cached"] for e in again["roads"])           # a re-run simulates only what changed
