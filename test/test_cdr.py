"""ros/cdr.py: the node's fast decoder of serialized TrackedVehicleArray bytes gives exactly what
rclpy's deserialisation + convert.tracked_array_to_batch give, on arbitrary messages; whatever it does
not handle it hands back (None) so that rclpy decides."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("rclpy")
from driving_intention_msgs.msg import TrackedVehicle, TrackedVehicleArray  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from driving_intention.ros.cdr import MalformedMessage, decode_tracked_array  # noqa: E402
from driving_intention.ros.convert import stamp_to_sec, tracked_array_to_batch  # noqa: E402

f64 = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                st.sampled_from([0.0, -0.0, 1.0, 1e300, float("nan"), float("inf")]))
f32 = st.floats(allow_nan=True, allow_infinity=True, width=32)
text = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=12)


@st.composite
def vehicles(draw):
    v = TrackedVehicle(id=draw(text), length=draw(f32), width=draw(f32), existence_probability=draw(f32))
    p = v.pose.pose
    p.position.x, p.position.y, p.position.z = draw(f64), draw(f64), draw(f64)
    if draw(st.booleans()):
        yaw = draw(st.floats(-10, 10))
        p.orientation.z, p.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    else:
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (draw(f64) for _ in range(4))
    v.pose.covariance[draw(st.integers(0, 35))] = draw(f64)
    v.has_twist = draw(st.booleans())
    v.twist.twist.linear.x = draw(f64)
    v.twist.twist.angular.z = draw(f64)
    v.twist.covariance[draw(st.integers(0, 35))] = draw(f64)
    return v


def same(a, b):
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


def check(msg):
    raw = serialize_message(msg)
    ref = deserialize_message(raw, TrackedVehicleArray)
    stamp, frame, batch = tracked_array_to_batch(ref)
    got = decode_tracked_array(raw)
    assert got is not None
    assert (got.sec, got.nanosec, got.frame_id) == (ref.header.stamp.sec, ref.header.stamp.nanosec, frame)
    assert got.stamp == stamp_to_sec(ref.header.stamp) == stamp
    b = got.batch
    assert b.ids == batch.ids
    for name in ("x", "y", "speed", "length", "width"):
        assert same(getattr(b, name), getattr(batch, name)), name
    np.testing.assert_allclose(b.heading, batch.heading, rtol=0, atol=1e-12)   # numpy's arctan2 vs math.atan2
    assert (b.reasons or [""] * len(b)) == (batch.reasons or [""] * len(batch))


@settings(max_examples=150, deadline=None)
@given(st.lists(vehicles(), max_size=6), text, st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1))
def test_fast_decoder_equals_rclpy(vs, frame, sec, nanosec):
    msg = TrackedVehicleArray(vehicles=vs)
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    check(msg)


def test_fast_decoder_on_a_200_vehicle_message():
    from driving_intention.cycle_profile import synthetic_messages as _messages
    for msg in _messages(200, 3):
        check(msg)


def test_what_the_fast_decoder_does_not_handle_goes_to_rclpy():
    msg = TrackedVehicleArray(vehicles=[TrackedVehicle(id="a", length=4.0, width=2.0)])
    msg.header.frame_id = "map"
    raw = bytearray(serialize_message(msg))
    assert decode_tracked_array(bytes(raw)) is not None
    # truncated at every length: never a wrong answer (rclpy decides, or the count is refused)
    for k in range(len(raw)):
        try:
            assert decode_tracked_array(bytes(raw[:k])) is None, k
        except MalformedMessage:
            pass
    be = bytearray(raw)
    be[1] = 0                                       # big-endian encapsulation
    assert decode_tracked_array(bytes(be)) is None
    bad_bool = bytearray(raw)
    i = raw.find(b"a\x00") + 2                      # id 'a' + NUL; the bool follows the pose
    off = ((i - 4 + 7) & ~7) + 4 + 43 * 8
    assert bad_bool[off] == 0
    bad_bool[off] = 2
    assert decode_tracked_array(bytes(bad_bool)) is None
    huge = bytearray(raw)
    n_at = raw.find(b"map\x00") + 4
    huge[n_at:n_at + 4] = (10 ** 9).to_bytes(4, "little")   # more vehicles than bytes
    with pytest.raises(MalformedMessage, match="announces 1000000000 vehicles"):
        decode_tracked_array(bytes(huge))
    bad_utf8 = bytearray(raw)
    bad_utf8[i - 2] = 0xff
    assert decode_tracked_array(bytes(bad_utf8)) is None
