"""vehicle_partition (issue 13): n predictors on one feed, each answering the vehicles whose id's CRC-32 is
i mod n with every vehicle as context, together answer exactly what one predictor answers."""
from __future__ import annotations

import numpy as np
import pytest

from driving_intention.lanes import LaneMap
from driving_intention.models import load_model
from driving_intention.online import ConfigError, OnlineConfig, OnlinePredictor
from driving_intention.paths import config_file, default_model_path


def _frames(n_vehicles=60, count=70):
    from driving_intention.cycle_profile import synthetic_messages as _messages
    from driving_intention.ros.convert import tracked_array_to_batch
    return [tracked_array_to_batch(m) for m in _messages(n_vehicles, count)]


def _by_id(ans):
    return {vid: i for i, vid in enumerate(ans.ids)}


def test_partitions_together_answer_what_one_predictor_answers():
    m = load_model(default_model_path())
    lm = LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml"))
    one = OnlinePredictor(m, lm, OnlineConfig(paths=True))
    parts = [OnlinePredictor(m, lm, OnlineConfig(paths=True, partition=(i, 2))) for i in range(2)]
    compared = 0
    for stamp, _, batch in _frames():
        a = one.update(stamp, batch)
        got = [p.update(stamp, batch) for p in parts]
        ids = [set(g.ids) for g in got]
        assert not ids[0] & ids[1] and ids[0] | ids[1] == set(a.ids)          # each vehicle answered once
        ia = _by_id(a)
        for g in got:
            for j, vid in enumerate(g.ids):
                i = ia[vid]
                assert g.status[j] == a.status[i] and g.intention[j] == a.intention[i] and g.reason[j] == a.reason[i]
                np.testing.assert_allclose(g.prob[j], a.prob[i], rtol=0, atol=1e-12)
                np.testing.assert_allclose(g.ttlc[j], a.ttlc[i], rtol=0, atol=1e-12)
                assert g.paths.which(j) == a.paths.which(i)
                np.testing.assert_allclose(g.paths.poses[j], a.paths.poses[i], rtol=0, atol=1e-9)
                compared += int(a.status[i] == 0)
    assert compared > 1000
    assert 0.3 < len(ids[0]) / (len(ids[0]) + len(ids[1])) < 0.7                # the hash splits evenly


def test_bad_partitions_are_refused():
    m = load_model(default_model_path())
    lm = LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml"))
    for bad in ((2, 2), (-1, 2), (0, 0), (0.5, 2)):
        with pytest.raises(ConfigError, match="partition"):
            OnlinePredictor(m, lm, OnlineConfig(partition=bad))


@pytest.mark.ros
def test_two_predictor_processes_answer_what_one_answers_over_dds(ros):
    """Three installed predictors on one input topic over DDS: 0/1, 0/2 and 1/2, each with its own output."""
    from driving_intention.ros.launcher import Predictor
    from driving_intention_msgs.msg import VehicleIntentionArray
    from rclpy.serialization import serialize_message
    from ros_util import RELIABLE, Client, topics

    from driving_intention.cycle_profile import synthetic_messages as _messages
    t = topics()
    outs = {k: f"{t['output_topic']}_{k.replace('/', 'of')}" for k in ("0/1", "0/2", "1/2")}
    procs = [Predictor({**t, "output_topic": o, "vehicle_partition": k, "input_qos": "reliable",
                        "input_qos_depth": 100}) for k, o in outs.items()]
    c = Client(t)
    got = {k: [] for k in outs}
    for k, o in outs.items():
        c.node.create_subscription(VehicleIntentionArray, o, got[k].append, RELIABLE)
    try:
        for p in procs:
            p.start()
        for p in procs:
            p.wait_ready()
        import time
        deadline = time.time() + 20
        while c.pub.get_subscription_count() < 3 or any(c.node.count_publishers(o) < 1 for o in outs.values()):
            c.spin(0.05)
            assert time.time() < deadline, "predictors did not match"
        msgs = _messages(40, 60)
        for m in msgs:
            c.pub.publish(m)
            c.spin(0.01)
        deadline = time.time() + 30
        while any(len(v) < len(msgs) for v in got.values()) and time.time() < deadline:
            c.spin(0.05)
        # an output publisher may match the test's subscription just after its first answer went out
        # (volatile): compare the messages every predictor answered, and require nearly all of them
        stamp = lambda m: (m.header.stamp.sec, m.header.stamp.nanosec)  # noqa: E731
        by = {k: {stamp(m): m for m in v} for k, v in got.items()}
        common = sorted(set(by["0/1"]) & set(by["0/2"]) & set(by["1/2"]))
        assert len(common) >= len(msgs) - 3, {k: len(v) for k, v in got.items()}
        ok = 0
        for key in common:
            a, b0, b1 = by["0/1"][key], by["0/2"][key], by["1/2"][key]
            full = {v.id: v for v in a.intentions}
            halves = {v.id: v for v in list(b0.intentions) + list(b1.intentions)}
            assert len(halves) == len(b0.intentions) + len(b1.intentions) and set(halves) == set(full)
            for vid, v in full.items():
                w = halves[vid]
                assert (w.status, w.intention, w.status_reason, w.lane_id) == (v.status, v.intention, v.status_reason,
                                                                               v.lane_id)
                assert w.probability_left == pytest.approx(v.probability_left, abs=1e-6, nan_ok=True)
                assert w.probability_keep == pytest.approx(v.probability_keep, abs=1e-6, nan_ok=True)
                assert [p.intention for p in w.paths] == [p.intention for p in v.paths]
                ok += int(v.status == 0)
        assert ok > 500
    finally:
        c.close()
        for p in procs:
            p.stop()


def test_a_partition_of_a_target_only_model_leaves_the_other_vehicles_to_their_predictor():
    """Without surrounding-vehicle features nothing needs the other partitions' vehicles: each predictor
    checks, counts and tracks only its own (a bad vehicle is counted once, by its owner)."""
    m = load_model(default_model_path())
    assert m.feature_set.startswith("target.")
    lm = LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml"))
    one = OnlinePredictor(m, lm, OnlineConfig())
    parts = [OnlinePredictor(m, lm, OnlineConfig(partition=(i, 2))) for i in range(2)]
    for stamp, _, batch in _frames(40, 12):
        batch.x[3] = np.nan                                   # one bad vehicle per message
        one.update(stamp, batch)
        got = [p.update(stamp, batch) for p in parts]
        assert sorted(got[0].ids + got[1].ids) == sorted(batch.ids)
    assert parts[0].tracked + parts[1].tracked == one.tracked and min(p.tracked for p in parts) > 0
    bad = [sum(p.rejections.values()) for p in parts]
    assert sum(bad) == sum(one.rejections.values()) == 12 and 12 in bad
