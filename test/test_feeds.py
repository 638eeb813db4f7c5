"""Feed options of `driving-intention bag` (rates, jitter, loss, latency, de-synchronised Odometry), the
replay of re-timed bags against the ORIGINAL samples, and the `feeds` harness's pieces."""
from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from driving_intention.datasets.rosbag import (NS, ODOMETRY_TOPIC, ODOMETRY_TYPE, ground_truth_samples,
                                               header_stamp_ns, read_bag, stamp_ns)
from driving_intention.feeds import VARIANTS, FeedsError, markdown_table, parse_variant
from driving_intention.lanes import LaneMap
from driving_intention.ros.bag import BagWriteError, Feed, write_bag
from driving_intention.ros.replay import match_answers
from driving_intention.samples import build_after_change, build_samples
from driving_intention.tracks import Scene, Track
from test_bag import NGSIM_MAP, copy_commonroad, odometry_vehicles, raw_messages, run_cli

SAMPLE_FIELDS = ("y", "group", "scene", "vehicle", "lane_id", "has_left", "has_right", "t_end")


def synthetic_scenes(n=2):
    """n scenes of the six test_bag vehicles (three change lanes), 40 s at 10 Hz, on the NGSIM 12 ft lanes."""
    lm = LaneMap.load(NGSIM_MAP)
    out = []
    for s in range(n):
        tracks = [Track(f"{vid}", t + 0.0, x, y, h, v, 4.5, 1.8)
                  for vid, (t, x, y, h, v) in odometry_vehicles().items()]
        out.append(Scene(scene_id=f"syn{s}", tracks=tracks, lane_map=lm, group=f"syn{s}", source="synthetic",
                         dt=0.1, meta={}))
    return out


@pytest.fixture(scope="module")
def scenes():
    return synthetic_scenes()


def stamps_by_vehicle(bag, topic, odometry=False):
    from rosbags.highlevel import AnyReader
    out, order = {}, []
    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == topic]
        for c, log_ns, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype)
            st = m.header.stamp.sec * NS + m.header.stamp.nanosec
            order.append((log_ns, st))
            ids = [m.child_frame_id] if odometry else [v.id for v in m.vehicles]
            for vid in ids:
                out.setdefault(vid, []).append(st)
    return {k: np.array(v) for k, v in out.items()}, order


def assert_same_labels(a, b):
    assert len(a) == len(b) > 0
    for k in SAMPLE_FIELDS:
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert np.array_equal(a.h, b.h, equal_nan=True)


# ---------------------------------------------------------------------- timing of the feeds
def test_rate_resamples_inside_each_track(scenes, tmp_path):
    bag = tmp_path / "b"
    s = write_bag(scenes, bag, feed=Feed(rate=15.0))
    per, order = stamps_by_vehicle(bag, "/tracked_vehicles")
    period = stamp_ns(1 / 15)
    stamps = np.array([st for _, st in order])
    within = np.diff(stamps)[np.diff(stamps) < NS]             # (scenes follow each other with a gap)
    assert np.all(within == period) and s["frames"] == len(order)
    contents = read_bag(bag)
    gt = contents.ground_truth
    assert gt["feed"]["rate_hz"] == 15.0 and gt["input_type"].endswith("TrackedVehicleArray")
    for sc_in, sc_back, g in zip(scenes, contents.scenes, gt["scenes"]):
        off = g["time_offset_ns"]
        for a, b in zip(sc_in.tracks, sc_back.tracks):
            assert b.t[0] >= a.t[0] - 1e-9 and b.t[-1] <= a.t[-1] + 1e-9        # only inside its own span
            assert np.allclose(np.diff(b.t), 1 / 15, atol=1e-6)
            np.testing.assert_allclose(b.x, np.interp(b.t, a.t, a.x), atol=1e-6)
            np.testing.assert_allclose(b.speed, np.interp(b.t, a.t, a.speed), atol=1e-6)
            h = np.arctan2(np.interp(b.t, a.t, np.sin(a.heading)), np.interp(b.t, a.t, np.cos(a.heading)))
            np.testing.assert_allclose(np.cos(b.heading - h), 1.0, atol=1e-9)
        assert off % (NS // 2) == 0
    assert "## Feed" in (bag / "README.md").read_text()


def test_heading_is_interpolated_on_the_circle(tmp_path):
    lm = LaneMap.load(NGSIM_MAP)
    t = np.arange(0, 20.0001, 0.5)
    h = np.where(np.arange(t.size) % 2 == 0, math.pi - 0.05, -math.pi + 0.05)      # across +-pi
    tr = Track("a", t, 10 + 10 * t, np.full(t.size, -1.8), h, np.full(t.size, 10.0), 4.5, 1.8)
    bag = tmp_path / "b"
    write_bag([Scene("s", [tr], lm, "s", "x", 0.5, {})], bag, feed=Feed(rate=4.0))
    back = read_bag(bag).scenes[0].tracks[0]
    assert np.all(np.abs(np.abs(back.heading) - math.pi) < 0.051)             # never through 0


def test_jitter_bounds_and_strictly_increasing_stamps(scenes, tmp_path):
    exact, jit = tmp_path / "e", tmp_path / "j"
    write_bag(scenes, exact, feed=Feed(rate=10.0))
    write_bag(scenes, jit, feed=Feed(rate=10.0, jitter_ms=30.0, seed=5))
    _, a = stamps_by_vehicle(exact, "/tracked_vehicles")
    per, b = stamps_by_vehicle(jit, "/tracked_vehicles")
    d = np.array([sb for _, sb in b]) - np.array([sa for _, sa in a])
    assert np.all(np.abs(d) <= 30_000_000) and d.std() > 10_000_000 and abs(d.mean()) < 3_000_000
    for st in per.values():
        assert np.all(np.diff(st) > 0)
    # a jitter larger than half the period still gives strictly increasing stamps
    big = tmp_path / "big"
    write_bag(scenes, big, feed=Feed(rate=20.0, jitter_ms=60.0, seed=1))
    per, _ = stamps_by_vehicle(big, "/tracked_vehicles")
    assert all(np.all(np.diff(st) > 0) for st in per.values())


def test_drop_share(scenes, tmp_path):
    full, drop = tmp_path / "f", tmp_path / "d"
    n_full = write_bag(scenes, full, feed=Feed(input_type="odometry"))["frames"]
    n_drop = write_bag(scenes, drop, feed=Feed(input_type="odometry", drop=0.2, seed=2))["frames"]
    assert n_full > 4000
    assert abs(1 - n_drop / n_full - 0.2) < 0.025                   # binomial sd ~0.006
    arr = write_bag(scenes, tmp_path / "a", feed=Feed(drop=0.1, seed=3))
    assert abs(1 - arr["frames"] / 802 - 0.1) < 0.04


def test_latency_jitter_record_order_and_odometry_phases(scenes, tmp_path):
    bag = tmp_path / "o"
    s = write_bag(scenes, bag, feed=Feed(input_type="odometry", latency_jitter_ms=80.0, seed=7))
    assert s["topic"] == ODOMETRY_TOPIC and s["input_type"] == ODOMETRY_TYPE
    per, order = stamps_by_vehicle(bag, ODOMETRY_TOPIC, odometry=True)
    log = np.array([lg for lg, _ in order])
    st = np.array([s for _, s in order])
    lat = log - st
    assert np.all(lat >= 0) and np.all(lat <= 80_000_000) and lat.mean() == pytest.approx(40e6, rel=0.1)
    assert np.all(np.diff(log) >= 0)                       # written (and read) in record-time order
    assert np.sum(np.diff(st) < 0) > 100                   # ... so often out of stamp order
    gt = json.loads((bag / "ground_truth.json").read_text())
    phases = []
    for g in gt["scenes"]:
        off = g["time_offset_ns"]
        for vid in g["vehicles"]:
            v = per[vid]
            v = v[(v >= g["first_ns"]) & (v <= g["last_ns"])]
            assert np.all(np.diff(v) == stamp_ns(0.1))     # each vehicle exactly 10 Hz on its own clock
            t0 = off + stamp_ns(0.0)                       # every synthetic track starts at t = 0
            phases.append(int(v[0] - t0))
    phases = np.array(phases)
    assert np.all((phases >= 0) & (phases < stamp_ns(0.1)))
    assert len(set(phases.tolist())) == len(phases) and phases.std() > 15_000_000
    # the messages: map frame, vehicle id, pose, twist; read back without grouping
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        c = [c for c in r.connections if c.topic == ODOMETRY_TOPIC]
        _, _, raw = next(iter(r.messages(connections=c)))
        m = r.deserialize(raw, ODOMETRY_TYPE)
    assert m.header.frame_id == "map" and m.child_frame_id in per and m.twist.twist.linear.x > 10
    assert abs(m.pose.pose.orientation.w ** 2 + m.pose.pose.orientation.z ** 2 - 1) < 1e-12
    contents = read_bag(bag)
    assert contents.input_type == ODOMETRY_TYPE and contents.observations == s["frames"]
    assert sum(len(tr) for sc in contents.scenes for tr in sc.tracks) == s["frames"]


def test_same_seed_same_bag(scenes, tmp_path):
    feed = Feed(rate=12.5, jitter_ms=20, drop=0.1, latency_jitter_ms=40, seed=11)
    for d in ("a", "b", "c"):
        (tmp_path / d).mkdir()
    write_bag(scenes, tmp_path / "a" / "bag", feed=feed)
    write_bag(scenes, tmp_path / "b" / "bag", feed=feed)
    write_bag(scenes, tmp_path / "c" / "bag", feed=Feed(rate=12.5, jitter_ms=20, drop=0.1, latency_jitter_ms=40,
                                                        seed=12))
    f = lambda d: (tmp_path / d / "bag" / "bag.mcap").read_bytes()  # noqa: E731
    assert f("a") == f("b") and f("a") != f("c")


def test_feed_settings_are_checked(scenes, tmp_path):
    for bad in (Feed(rate=0.0), Feed(drop=1.0), Feed(jitter_ms=-1), Feed(input_type="can")):
        with pytest.raises(BagWriteError, match="feed"):
            write_bag(scenes, tmp_path / "x", feed=bad)
    r = run_cli("bag", "--data", tmp_path / "none", "--out", tmp_path / "y", "--drop", "1.5", check=False)
    assert r.returncode == 2 and "--drop" in r.stderr and "Traceback" not in r.stderr


# ---------------------------------------------------------------------- samples
def test_samples_identical_across_feed_variants(scenes, tmp_path):
    original = build_samples(scenes, "target.v2")
    after = build_after_change(scenes, "target.v2")
    assert {0, 1, 2} <= set(original.y)
    for name, feed in VARIANTS.items():
        if feed.exact:
            continue
        bag = tmp_path / name
        write_bag(scenes, bag, feed=feed)
        gt = read_bag(bag).ground_truth
        S, ns = ground_truth_samples(gt)
        assert_same_labels(S, original)
        A, ans = ground_truth_samples(gt, "after_change")
        assert_same_labels(A, after) and np.array_equal(A.after_k, after.after_k) and \
            np.array_equal(A.change, after.change)
        assert len(A) > 0 and ans.dtype == np.int64
        offs = {g["scene_id"]: g["time_offset_ns"] for g in gt["scenes"]}
        assert np.array_equal(ns, [offs[sc] + stamp_ns(t) for sc, t in zip(S.scene, S.t_end)])
        assert gt["feed"]["input_type"] == feed.input_type


def test_commonroad_feed_samples_are_the_original_ones(commonroad_dir, tmp_path):
    from driving_intention.datasets import load_folder
    src = copy_commonroad(commonroad_dir, tmp_path / "src", n=2)
    sc = load_folder(src).scenes
    original = build_samples(sc, "target.v1")
    bag = tmp_path / "b"
    run_cli("bag", "--data", src, "--out", bag, "--rate", "15", "--drop", "0.1", "--latency-jitter-ms", "30",
            "--seed", "4")
    S, _ = ground_truth_samples(read_bag(bag).ground_truth)
    assert_same_labels(S, original)


# ---------------------------------------------------------------------- answer matching
def test_match_answers_latest_within_half_a_period_and_counts_misses():
    ms = 1_000_000
    t = 1_000 * NS
    by_vehicle = {"a": np.array([t - 200 * ms, t - 40 * ms, t + 40 * ms, t + 60 * ms]),
                  "b": np.array([t - 2 * NS]), "c": np.array([t])}
    by_key = {("a", int(s)): (0, (0.1 * i, 0.2, 0.7 - 0.1 * i), "") for i, s in enumerate(by_vehicle["a"])}
    by_key[("b", t - 2 * NS)] = (0, (0.3, 0.3, 0.4), "")
    by_key[("c", t)] = (1, (math.nan,) * 3, "not yet")
    prob, scored, had, missing = match_answers(np.array(["a", "b", "c", "d"], dtype=object),
                                               np.array([t] * 4), by_key, by_vehicle, {None: 0.1})
    assert scored.tolist() == [True, False, False, False] and had.tolist() == [True, False, True, False]
    assert prob[0].tolist() == pytest.approx([0.2, 0.2, 0.5])      # t + 40 ms <= t + 50 ms, not t + 60 ms
    assert [m["why"].split(":")[0] for m in missing] == ["no answer", "status insufficient_history", "no answer"]
    # a 20 Hz feed: half a period is 25 ms -> the answer at t - 40 ms
    prob, *_ = match_answers(np.array(["a"], dtype=object), np.array([t]), by_key, by_vehicle, {None: 0.05})
    assert prob[0].tolist() == pytest.approx([0.1, 0.2, 0.6])


# ---------------------------------------------------------------------- the feeds harness
def test_parse_variants():
    assert parse_variant("exact")[1].exact and parse_variant("15hz")[1].rate == 15
    name, f = parse_variant("v2x:rate=10,drop=0.05,latency_jitter_ms=40,input_type=odometry,seed=3")
    assert name == "v2x" and (f.rate, f.drop, f.latency_jitter_ms, f.input_type, f.seed) == \
        (10.0, 0.05, 40.0, "odometry", 3)
    o = VARIANTS["odom_desync80"]
    assert o.input_type == "odometry" and o.latency_jitter_ms == 80 and VARIANTS["jitter30"].jitter_ms == 30
    for bad in ("nope", "x:speed=3", "x:drop=2", ":rate=3", "x:rate=fast"):
        with pytest.raises(FeedsError):
            parse_variant(bad)
    rep = {"horizons_s": [0.0, 0.5], "feeds": {"exact": {
        "ok_share_after_warmup": {"mean": 0.99, "std": 0.01}, "samples_answered": 10, "samples_scored": 9,
        "samples": 10, "macro_f1": {"mean": [0.9, None], "std": [0.01, None]}}}}
    t = markdown_table(rep)
    assert "| exact | 0.990 ± 0.010 | 10 / 9 / 10 | 0.900 ± 0.010 | - |" in t


# ---------------------------------------------------------------------- through the node
@pytest.mark.ros
def test_replay_of_a_re_timed_bag_scores_the_original_samples(scenes, tmp_path):
    """A 10 Hz re-timed bag (the feed path, samples from the ground truth) scores exactly like offline
    evaluation of the original data; a 15 Hz one scores the same samples, every one accounted for."""
    from driving_intention.evaluation import predict, report
    from driving_intention.models import load_model
    from driving_intention.paths import portable_model_path
    from driving_intention.ros.replay import replay_bag
    from test_replay import assert_same_report

    model_path = portable_model_path()
    model = load_model(model_path)
    original = build_samples(scenes, model.feature_set)
    prob = predict(model, original)
    dom = int(os.environ["ROS_DOMAIN_ID"])
    b10 = tmp_path / "b10"
    write_bag(scenes, b10, feed=Feed(rate=10.0))
    res = replay_bag(b10, model_path, domain_id=dom)
    f = res.facts
    assert f["samples_source"] == "ground_truth" and f["feed"]["rate_hz"] == 10.0
    assert_same_labels(res.samples, original)
    assert f["samples_without_answer"] == 0 and f["samples_scored"] == len(original) and res.ok
    np.testing.assert_allclose(res.prob, prob, rtol=0, atol=1e-5)
    assert_same_report(res.report, report(original, prob), tol=1e-5)
    assert f["ok_share_after_warmup"] == 1.0 and f["vehicle_answers_after_warmup"] > 0
    # the after-change windows come from the ground truth too (the original data's), reported apart
    from driving_intention.evaluation import after_change_report
    from driving_intention.samples import build_after_change
    ac = build_after_change(scenes, model.feature_set)
    assert len(ac) > 0 and np.array_equal(res.after_change.t_end, ac.t_end)
    assert np.array_equal(res.after_change.change, ac.change) and np.array_equal(res.after_change.vehicle, ac.vehicle)
    np.testing.assert_allclose(res.after_change_prob, predict(model, ac), rtol=0, atol=1e-5)
    want = after_change_report(ac, predict(model, ac), original.y, prob)
    assert res.report["after_change"]["opposite"] == want["opposite"] and res.report["after_change"]["n"] == want["n"]

    b15 = tmp_path / "b15"
    write_bag(scenes, b15, feed=Feed(rate=15.0, jitter_ms=15, drop=0.1, latency_jitter_ms=30, seed=2))
    res = replay_bag(b15, model_path, domain_id=dom)
    f = res.facts
    assert_same_labels(res.samples, original)
    assert f["samples_answered"] + f["samples_without_answer"] == f["samples"] == len(original)
    assert f["samples_scored"] <= f["samples_answered"] and f["missing_sample_predictions"] == \
        len(original) - f["samples_scored"]
    assert f["feed_period_s"] == pytest.approx(1 / 15)
    # within the targets of a real feed: (nearly) every sample answered OK, the same calls as the exact feed
    assert f["samples_scored"] >= 0.95 * len(original) and f["ok_share_after_warmup"] >= 0.95, f
    both = res.answered & np.all(np.isfinite(prob), axis=1)
    agree = np.mean(np.argmax(res.prob[both], 1) == np.argmax(prob[both], 1))
    assert agree >= 0.95 and np.nanmax(np.abs(res.prob[both] - prob[both])) < 0.5, agree


@pytest.mark.ros
def test_replay_of_an_odometry_feed_bag_and_of_a_foreign_one(scenes, tmp_path):
    from driving_intention.paths import portable_model_path
    from driving_intention.ros.replay import replay_bag
    from test_bag import write_odometry_bag

    dom = int(os.environ["ROS_DOMAIN_ID"])
    bag = tmp_path / "odom"
    write_bag(scenes[:1], bag, feed=Feed(input_type="odometry", latency_jitter_ms=80, seed=3))
    res = replay_bag(bag, portable_model_path(), domain_id=dom)
    f = res.facts
    assert f["input_type"] == ODOMETRY_TYPE and f["node"]["input_type"] == "odometry" and res.ok
    assert f["messages_published"]["frames"] == f["vehicles_published"] == f["frames_in_bag"]
    assert f["answers_received"] > 0 and f["samples"] > 0 and f["missing_answers"] is None
    assert f["samples_answered"] + f["samples_without_answer"] == f["samples"]
    assert f["wall_time_s"] < 60 and f["odometry_slice_waits"] > 0
    assert f["ok_share_after_warmup"] >= 0.95 and f["samples_scored"] >= 0.95 * f["samples"], f
    # someone else's tracker, no ground truth: labelled from its tracks and scored (CLI, lane map given)
    foreign = tmp_path / "foreign"
    write_odometry_bag(foreign)
    out = tmp_path / "r.json"
    r = run_cli("replay", foreign, "--json", out, "--lane-map", NGSIM_MAP, "--domain-id", dom)
    assert "labelled_from_tracks" in r.stdout and "OK after the 4 s warm-up" in r.stdout
    rep = json.loads(out.read_text())
    assert rep["replay"]["samples_source"] == "labelled_from_tracks" and rep["replay"]["samples"] > 0
    assert rep["horizons_s"] and rep["n_samples"] == rep["replay"]["samples_scored"] > 0
    assert rep["replay"]["answers_received"] > 0 and rep["replay"]["ok_share_after_warmup"] > 0.5
    assert rep["replay"]["vehicle_answers_after_warmup"] > 0
