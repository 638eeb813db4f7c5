"""Replay scores any bag: a bag without our ground truth is labelled from the tracks it holds (EVALUATION.md on
its lane map, datasets/rosbag.labelling_scenes + samples.py), giving the samples `evaluate` gives for the same
data; `bag --autoware` writes Autoware's TrackedObjects (and the map as LaneletMapBin), which replay feeds to
the node's Autoware mode and scores."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest

from driving_intention.datasets import load_folder
from driving_intention.datasets.rosbag import (GROUND_TRUTH_TOPIC, LANE_MAP_TOPIC, TRACKED_OBJECTS_TYPE, TRACKED_TYPE,
                                               labelling_scenes, read_bag)
from driving_intention.ros.bag import Feed, autoware_msg_dir, write_bag
from driving_intention.samples import build_samples_and_after_change
from test_bag import copy_commonroad, run_cli
from test_feeds import synthetic_scenes

FS = "target.v1"
KEY_FIELDS = ("y", "scene", "vehicle", "t_end", "lane_id", "has_left", "has_right")
needs_autoware_msgs = pytest.mark.skipif(autoware_msg_dir("autoware_perception_msgs") is None,
                                         reason="no .msg files of autoware_perception_msgs (AUTOWARE_MSGS_DIR or "
                                                "../shared/vendor/autoware_msgs)")


def copy_bag(src, dst, drop_topics=()):
    """The bag ``src`` without the topics ``drop_topics`` (e.g. our ground truth: someone's recording)."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import Writer

    from driving_intention.ros.bag import autoware_typestore, typestore
    ts = autoware_typestore()[0] if autoware_msg_dir("autoware_perception_msgs") else typestore()
    w = Writer(dst, version=Writer.VERSION_LATEST)
    w.open()
    with AnyReader([src]) as r:
        keep = [c for c in r.connections if c.topic not in drop_topics]
        out = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ts) for c in keep}
        for c, t, raw in r.messages(connections=keep):
            w.write(out[c.id], t, raw)
    w.close()
    return dst


def original_keys(samples, offsets=None):
    """Sorted (scene, vehicle, t_end [+ offset], label, h) of samples (h -1 for keep)."""
    off = offsets or {}
    return sorted((str(sc), str(v), round(float(t) + off.get(sc, 0.0), 6), int(y), -1.0 if np.isnan(h) else float(h))
                  for sc, v, t, y, h in zip(samples.scene, samples.vehicle, samples.t_end, samples.y, samples.h))


def bag_keys(samples, scene_of, vehicle_of=lambda v: v):
    """The same keys of samples labelled from a bag's tracks, named back to the original scenes / vehicles."""
    return sorted((scene_of(sc, v), vehicle_of(v), round(float(t), 6), int(y), -1.0 if np.isnan(h) else float(h))
                  for sc, v, t, y, h in zip(samples.scene, samples.vehicle, samples.t_end, samples.y, samples.h))


def scene_offsets(bag) -> dict:
    gt = json.loads((bag / "ground_truth.json").read_text())
    return {s["scene_id"]: s["time_offset_ns"] / 1e9 for s in gt["scenes"]}


# ---------------------------------------------------------------------- labels from tracks (no ROS)
@pytest.mark.parametrize("feed", [Feed(), Feed(rate=30.0), Feed(rate=5.0)], ids=["exact", "30Hz", "5Hz"])
def test_labels_from_tracks_equal_evaluate(tmp_path, feed):
    """A TrackedVehicleArray bag written by bag.py with its ground truth stripped (someone's recording of the same
    drive) is labelled exactly as `evaluate` labels the original data -- at 10 Hz as read, at 30 / 5 Hz after
    resampling to 10 Hz -- and exactly as `evaluate --data` labels the stripped bag itself."""
    scenes = synthetic_scenes(2)
    full = tmp_path / "full"
    write_bag(scenes, full, feed=feed)
    bag = copy_bag(full, tmp_path / "stripped", drop_topics=(GROUND_TRUTH_TOPIC,))
    c = read_bag(bag)
    assert c.foreign and c.input_type == TRACKED_TYPE and len(c.scenes) == 2
    scl, info = labelling_scenes(c)
    resampled = [s["resampled_to_hz"] for s in info["scenes"]]
    assert resampled == ([None, None] if feed.rate is None else [10.0, 10.0])
    got, got_ac = build_samples_and_after_change(scl, FS)
    want, want_ac = build_samples_and_after_change(scenes, FS)
    assert len(want) > 100 and {0, 1, 2} <= set(want.y.tolist())
    # the bag's scenes are its lane-map segments (one per original scene, in order); times are bag stamps
    seg_scene = {f"stripped#{i}": sc.scene_id for i, sc in enumerate(scenes)}
    off = scene_offsets(full)
    assert bag_keys(got, lambda sc, v: seg_scene[sc]) == original_keys(want, off)
    assert bag_keys(got_ac, lambda sc, v: seg_scene[sc]) == original_keys(want_ac, off)
    # `evaluate --data` of the stripped bag reads the same tracks: the same samples (at 10 Hz exactly)
    if feed.rate is None:
        ev, _ = build_samples_and_after_change(load_folder(bag).scenes, FS)
        for k in KEY_FIELDS:
            assert np.array_equal(getattr(ev, k), getattr(got, k)), k


def test_a_resampled_track_keeps_the_label_grid():
    """resample_track: the 0.1 s grid inside the span (plus the label grid's 1 ms tolerance at its ends), the
    same positions as linear interpolation, never across a gap of more than 1 s."""
    from driving_intention.datasets.rosbag import resample_track
    from driving_intention.tracks import Track

    t = np.r_[np.arange(0.0004, 3.0, 1 / 30), np.arange(5.0, 8.0, 1 / 30)]
    x = 20.0 * t
    tr = Track("v", t, x, np.zeros_like(t), np.zeros_like(t), np.full_like(t, 20.0), 4.5, 1.8)
    r = resample_track(tr)
    k = np.round(r.t / 0.1).astype(int)
    assert k[0] == 0 and np.allclose(r.t, k * 0.1)                       # 0.0004 s after 0.0: within 1 ms
    assert not np.any((r.t > 3.0) & (r.t < 5.0))                        # the 2 s gap is not bridged
    np.testing.assert_allclose(r.x, 20.0 * r.t, atol=0.02)              # 0.0 is 0.4 ms extrapolated back


# ---------------------------------------------------------------------- Autoware bags (no ROS)
@needs_autoware_msgs
def test_autoware_bag_is_labelled_like_the_original_data(tmp_path):
    """bag --autoware (TrackedObjects, no ground truth): read back per uuid, labelled like the original scenes;
    without its /lane_map the LaneletMapBin on /map/vector_map gives the same labels."""
    scenes = synthetic_scenes(2)
    bag = tmp_path / "aw"
    s = write_bag(scenes, bag, autoware=True)
    assert s["input_type"] == TRACKED_OBJECTS_TYPE and s["ground_truth"] == 0
    ids = {o["uuid"]: o for o in json.loads((bag / "object_ids.json").read_text())["objects"]}
    assert len(ids) == 12 and "no driving_intention ground truth" in (bag / "README.md").read_text()
    c = read_bag(bag)
    assert c.foreign and c.input_type == TRACKED_OBJECTS_TYPE and c.map_source == "lane_map"
    assert {tr.vehicle_id for sc in c.scenes for tr in sc.tracks} == set(ids)
    assert sum(c.frame_sizes.values()) == s["vehicle_observations"] and not c.skipped_objects
    got, _ = build_samples_and_after_change(labelling_scenes(c)[0], FS)
    want, _ = build_samples_and_after_change(scenes, FS)
    off = {sc: o["time_offset_ns"] / 1e9 for sc, o in ((o["scene"], o) for o in ids.values())}
    keys = bag_keys(got, lambda sc, v: ids[v]["scene"], lambda v: ids[v]["vehicle"])
    assert keys == original_keys(want, off)
    if s["vector_map_topic"] is None:
        pytest.skip(f"no LaneletMapBin written: {s['vector_map_notes']}")
    try:
        import driving_intention.maps.autoware  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"no LaneletMapBin reader: {exc}")
    only_vec = copy_bag(bag, tmp_path / "vec", drop_topics=(LANE_MAP_TOPIC,))
    cv = read_bag(only_vec)
    assert cv.map_source == "vector_map" and len(cv.scenes[0].lane_map.lanes) == len(scenes[0].lane_map.lanes)
    got_v, _ = build_samples_and_after_change(labelling_scenes(cv)[0], FS)
    assert bag_keys(got_v, lambda sc, v: ids[v]["scene"], lambda v: ids[v]["vehicle"]) == keys


@needs_autoware_msgs
def test_lanelet2_map_of_a_lane_map():
    """The Lanelet2 map of a lane map: one lanelet per lane, neighbours sharing their bound, successors sharing
    end points -- what lanelet2's routing graph reads back."""
    lanelet2 = pytest.importorskip("lanelet2", reason="the lanelet2 wheel is not installed")
    from lanelet2.routing import RoutingGraph
    from lanelet2.traffic_rules import Locations, Participants, create

    from driving_intention.lanelet2_export import build_lanelet_map
    from driving_intention.lanes import Lane, LaneMap

    w = 3.5
    lanes = []
    for seg, (x0, x1) in enumerate(((0.0, 100.0), (100.0, 250.0))):
        for k in range(3):
            def line(y):
                return np.array([[x0, y], [(x0 + x1) / 2, y], [x1, y]])
            lanes.append(Lane(f"s{seg}l{k}", line(-k * w), line(-(k + 1) * w),
                              left_neighbour=f"s{seg}l{k - 1}" if k else None,
                              right_neighbour=f"s{seg}l{k + 1}" if k < 2 else None,
                              successors=[f"s1l{k}"] if seg == 0 else [], predecessors=[f"s0l{k}"] if seg else []))
    lm = LaneMap(lanes)
    exp = build_lanelet_map(lm)
    assert exp.shared_bounds == 4 and exp.shared_ends == 3 and not exp.notes
    graph = RoutingGraph(exp.lanelet_map, create(Locations.Germany, Participants.Vehicle))
    ll = {str(x.attributes["driving_intention:lane_id"]): x for x in exp.lanelet_map.laneletLayer}
    assert graph.right(ll["s0l0"]).id == ll["s0l1"].id and graph.left(ll["s1l2"]).id == ll["s1l1"].id
    assert [x.id for x in graph.following(ll["s0l1"])] == [ll["s1l1"].id]
    assert graph.left(ll["s0l0"]) is None


@needs_autoware_msgs
def test_an_empty_tracked_objects_gets_an_empty_predicted_objects():
    """An empty TrackedObjects (the replay's hand-shake, a gap filler, a tracker that sees nothing) is answered
    with an empty PredictedObjects, not a failed cycle that restarts every window."""
    from driving_intention.ros.autoware_cdr import decode_tracked_objects, encode_predicted_objects
    from driving_intention.ros.autoware_mode import ObjectShell, object_paths
    from driving_intention.ros.bag import TRACKED_OBJECTS_TYPE as T_OBJ, autoware_typestore

    ts = autoware_typestore()[0]
    T = ts.types
    msg = T[T_OBJ](header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=5, nanosec=0),
                                                   frame_id="map"), objects=[])
    dec = decode_tracked_objects(bytes(ts.serialize_cdr(msg, T_OBJ)))
    paths = object_paths(ObjectShell("car").take(dec, 2.0), None, 6.0, 0.5)
    assert paths.poses.shape[0] == 0
    raw = encode_predicted_objects(5, 0, "map", dec, paths)
    from driving_intention.ros.replay import sequence_count
    assert sequence_count(raw) == 0


# ---------------------------------------------------------------------- through the node
def _autoware_node_available():
    try:
        from driving_intention.ros import autoware_msgs
        return autoware_msgs.available()
    except Exception:  # noqa: BLE001
        return False


@pytest.mark.ros
@needs_autoware_msgs
@pytest.mark.skipif(not _autoware_node_available(), reason="Autoware messages not importable for the node "
                                                             "(autoware_perception_msgs): run make setup")
def test_autoware_bag_replays_through_the_node(commonroad_dir, tmp_path):
    """`bag --autoware` of two CommonRoad scenes, replayed via the CLI: the node runs with input_type
    tracked_objects, every input gets its PredictedObjects with all its objects, the VehicleIntentionArray
    answers are scored on the samples labelled from the bag's tracks -- the samples `evaluate` gives for the
    original scenes -- with the scores of `evaluate --data` on the Autoware bag."""
    from test_replay import assert_same_report

    src = copy_commonroad(commonroad_dir, tmp_path / "src", n=2)
    bag = tmp_path / "aw"
    r = run_cli("bag", "--data", src, "--out", bag, "--autoware")
    assert "Autoware bag" in r.stdout
    out = tmp_path / "replay.json"
    r = run_cli("replay", bag, "--json", out, "--domain-id", os.environ["ROS_DOMAIN_ID"])
    assert "PredictedObjects:" in r.stdout and "labelled_from_tracks" in r.stdout
    rep = json.loads(out.read_text())
    f = rep["replay"]
    assert f["samples_source"] == "labelled_from_tracks" and f["node"]["input_type"] == "tracked_objects"
    assert f["samples_source_counts"]["labelled_from_tracks"] == f["samples"] > 50
    assert rep["accuracy"] and all(a is not None for a in rep["accuracy"])
    po = f["predicted_objects"]
    assert po["inputs"] == po["received"] == f["messages_published"]["frames"] == f["answers_received"]
    assert po["inputs_without_predicted_objects"] == po["object_count_mismatches"] == 0
    assert f["missing_answers"] == 0 and f["missing_vehicle_answers"] == 0
    assert f["samples_scored"] >= 0.95 * f["samples"]
    # the samples are those of the original data (named back through object_ids.json)
    scenes = load_folder(src).scenes
    want, _ = build_samples_and_after_change(scenes, FS)
    ids = {o["uuid"]: o for o in json.loads((bag / "object_ids.json").read_text())["objects"]}
    got, _ = build_samples_and_after_change(labelling_scenes(read_bag(bag))[0], FS)
    off = {o["scene"]: o["time_offset_ns"] / 1e9 for o in ids.values()}
    assert bag_keys(got, lambda sc, v: ids[v]["scene"], lambda v: ids[v]["vehicle"]) == original_keys(want, off)
    assert f["samples"] == len(want)
    # and scored as evaluate scores the Autoware bag offline (the same tracks, the same model)
    ev = tmp_path / "ev.json"
    run_cli("evaluate", "--data", bag, "--json", ev)
    offline = json.loads(ev.read_text())
    assert f["samples_scored"] == f["samples"] == rep["n_samples"] == offline["n_samples"]
    assert_same_report(rep, offline, tol=1e-5)
