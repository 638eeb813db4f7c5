"""The replayer's reader of VehicleIntentionArray bytes (ros/cdr_intentions.py) gives what rclpy's
deserialize_message gives, on random messages with and without predicted paths, and refuses truncated or
malformed bytes with a clear error."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytestmark = pytest.mark.ros

f32 = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32), st.sampled_from([0.0, -0.0, 0.25]))
f64 = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.sampled_from([0.0, -0.0, 1.5]))
text = st.text(max_size=7)
u8 = st.integers(0, 255)
path = st.tuples(u8, f32, st.integers(-5, 5), st.integers(0, 999_999_999), st.integers(0, 9))
entry = st.tuples(text, u8, text, u8, st.tuples(f32, f32, f32), st.tuples(f64, f64, f64),
                  st.integers(-2 ** 31, 2 ** 31 - 1), st.integers(0, 999_999_999), st.tuples(u8, u8, u8), text, f32,
                  st.lists(path, max_size=4))


def _message(head, entries, rng):
    from builtin_interfaces.msg import Duration, Time
    from driving_intention_msgs.msg import PredictedPath, VehicleIntention, VehicleIntentionArray
    from geometry_msgs.msg import Point, Pose, Quaternion

    sec, nsec, frame, model_id = head
    msg = VehicleIntentionArray()
    msg.header.stamp = Time(sec=sec, nanosec=nsec)
    msg.header.frame_id = frame
    msg.model_id = model_id
    out = []
    for (vid, status, reason, intention, prob, ll, we_sec, we_nsec, steps, lane, ttlc, paths) in entries:
        v = VehicleIntention(id=vid, status=status, status_reason=reason, intention=intention,
                             probability_left=prob[0], probability_right=prob[1], probability_keep=prob[2],
                             log_likelihood_left=ll[0], log_likelihood_right=ll[1], log_likelihood_keep=ll[2],
                             window_end=Time(sec=we_sec, nanosec=we_nsec), window_steps=steps[0],
                             steps_observed=steps[1], steps_interpolated=steps[2], lane_id=lane,
                             time_to_lane_change_s=ttlc)
        ps = []
        for (pi, pp, dsec, dnsec, npose) in paths:
            poses = []
            for q in rng.normal(size=(npose, 7)) * 100:
                poses.append(Pose(position=Point(x=q[0], y=q[1], z=q[2]),
                                  orientation=Quaternion(x=q[3], y=q[4], z=q[5], w=q[6])))
            ps.append(PredictedPath(intention=pi, probability=pp, time_step=Duration(sec=dsec, nanosec=dnsec),
                                    poses=poses))
        v.paths = ps
        out.append(v)
    msg.intentions = out
    return msg


def _same(a, b):
    """Equal, NaN equal to NaN (float32 / float64 as given)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype, (a.dtype, b.dtype, a.shape, b.shape)
    assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), (a, b)


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(head=st.tuples(st.integers(-2 ** 31, 2 ** 31 - 1), st.integers(0, 999_999_999), text, text),
       entries=st.lists(entry, max_size=6), seed=st.integers(0, 1000))
def test_reader_equals_rclpy_deserialize(head, entries, seed):
    from driving_intention_msgs.msg import VehicleIntentionArray
    from rclpy.serialization import deserialize_message, serialize_message

    from driving_intention.ros.cdr_intentions import decode_intentions, from_message

    raw = serialize_message(_message(head, entries, np.random.default_rng(seed)))
    got = decode_intentions(raw)
    want = from_message(deserialize_message(raw, VehicleIntentionArray))
    assert got is not None
    for k in ("sec", "nanosec", "frame_id", "model_id", "ids", "status_reason", "lane_id"):
        assert getattr(got, k) == getattr(want, k), k
    for k in ("status", "intention", "prob", "log_likelihood", "window_end_ns", "steps", "ttlc", "path_count",
              "pose_count"):
        _same(getattr(got, k), getattr(want, k))
    assert got.stamp_ns == head[0] * 1_000_000_000 + head[1]
    assert len(got) == len(entries)
    # every truncation is refused with a MalformedMessage that says where (never an IndexError, never
    # silently fewer entries)
    from driving_intention.ros.cdr_intentions import MalformedMessage
    cuts = sorted(set(np.random.default_rng(seed).integers(0, len(raw), size=min(12, len(raw))).tolist()))
    for cut in cuts:
        with pytest.raises(MalformedMessage, match="VehicleIntentionArray"):
            decode_intentions(raw[:cut])
    # bytes after the message are ignored, as rclpy ignores them
    assert decode_intentions(raw + b"\x00" * 8).ids == want.ids


def test_answers_of_the_node_writer_with_paths(ros):
    """What the node publishes (cdr_answer.encode_answer with paths of 30 poses) reads back like rclpy's."""
    from driving_intention_msgs.msg import VehicleIntentionArray
    from rclpy.serialization import deserialize_message

    from driving_intention.online import Answer
    from driving_intention.predicted_paths import PathSet
    from driving_intention.ros.cdr_answer import encode_answer
    from driving_intention.ros.cdr_intentions import decode_intentions, from_message

    rng = np.random.default_rng(3)
    n, k = 40, 30
    prob = rng.dirichlet(np.ones(3), size=n)
    ans = Answer(1.0, [f"veh{i}" for i in range(n)], np.zeros(n, dtype=np.int64), [""] * n,
                 np.argmax(prob, 1).astype(np.int64), prob, rng.normal(size=(n, 3)), np.full(n, 9, np.int64),
                 np.zeros(n, np.int64), [f"lane{i % 4}" for i in range(n)], window_end=1_000_000.5)
    ans.ttlc = rng.uniform(0, 5, n)
    count = rng.integers(1, 4, n)
    ans.paths = PathSet(rng.normal(size=(n, 3, k, 7)), np.tile(np.arange(3), (n, 1)), count, prob, 0.5)
    raw = encode_answer(ans, 1_000_000, 500_000_000, "map", "model-x")
    got = decode_intentions(raw)
    want = from_message(deserialize_message(raw, VehicleIntentionArray))
    assert got.ids == want.ids and got.lane_id == want.lane_id
    for f in ("status", "prob", "window_end_ns", "ttlc", "path_count", "pose_count"):
        _same(getattr(got, f), getattr(want, f))
    assert got.pose_count.tolist() == (count * k).tolist()
    np.testing.assert_allclose(got.prob, prob.astype(np.float32))


def test_malformed_bytes_are_refused_clearly(ros):
    from driving_intention.ros.cdr_intentions import MalformedMessage, decode_intentions
    from rclpy.serialization import serialize_message

    raw = serialize_message(_message((5, 6, "map", "m"), [("a", 0, "", 2, (0.1, 0.2, 0.7), (0.0,) * 3, 5, 0,
                                                           (9, 9, 0), "L1", math.nan, [(0, 0.5, 0, 5, 3)])],
                                     np.random.default_rng(0)))
    with pytest.raises(MalformedMessage, match="unknown encapsulation"):
        decode_intentions(b"\x07\x07" + raw[2:])
    with pytest.raises(MalformedMessage, match="shorter than the encapsulation header"):
        decode_intentions(b"\x00")
    assert decode_intentions(b"\x00\x00" + raw[2:]) is None      # big endian: left to rclpy
    big = bytearray(raw)
    at = raw.index(b"\x02\x00\x00\x00m\x00") + 6                  # the model_id, then the entry count
    at = (at + 3) & ~3
    big[at:at + 4] = (10 ** 6).to_bytes(4, "little")
    with pytest.raises(MalformedMessage, match="announces 1000000 entries"):
        decode_intentions(bytes(big))
    with pytest.raises(MalformedMessage, match="path 0 announces|path 0 truncated|truncated"):
        decode_intentions(raw[:-30])
    nonul = bytearray(raw)
    nonul[12 + 4 + 3] = ord("x")                                  # the frame id "map\0" -> "mapx"
    with pytest.raises(MalformedMessage, match="terminating NUL"):
        decode_intentions(bytes(nonul))
