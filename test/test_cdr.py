"""ros/cdr.py: the node's fast decoder of serialized TrackedVehicleArray bytes gives exactly what
rclpy's deserialisation + convert.tracked_array_to_batch give, on arbitrary messages (their covariances
included: zero, valid, random and malformed ones); whatever it does not handle it hands back (None) so
that rclpy decides."""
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
small = st.floats(-3, 3)


@st.composite
def covariance(draw):
    """36 entries of a 6x6 covariance: zero (the usual), one arbitrary entry, a valid one (full or diagonal,
    some components not reported), or a broken one (non-finite, asymmetric, not positive semi-definite,
    absurdly large)."""
    c = np.zeros(36)
    kind = draw(st.sampled_from(["zero", "entry", "full", "diagonal", "broken"]))
    if kind == "entry":
        c[draw(st.integers(0, 35))] = draw(f64)
    elif kind == "full":
        a = np.array(draw(st.lists(small, min_size=36, max_size=36))).reshape(6, 6)
        c = (a @ a.T).ravel()
    elif kind == "diagonal":
        c[::7] = draw(st.lists(st.sampled_from([0.0, 1e-9, 0.01, 0.25, 4.0, 1e4, 2e4]), min_size=6, max_size=6))
    else:
        c[::7] = 0.25
        how = draw(st.sampled_from(["nan", "inf", "asymmetric", "negative", "huge"]))
        i = draw(st.integers(0, 35))
        if how in ("nan", "inf"):
            c[i] = math.nan if how == "nan" else -math.inf
        elif how == "asymmetric":
            c[1] = 0.1
        elif how == "negative":
            c[1] = c[6] = 0.5                       # eigenvalues 0.75 and -0.25
        else:
            c[i - i % 7] = draw(st.sampled_from([1e6, 1e300]))
    return c.tolist()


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
    v.pose.covariance = draw(covariance())
    v.has_twist = draw(st.booleans())
    v.twist.twist.linear.x = draw(f64)
    v.twist.twist.angular.z = draw(f64)
    v.twist.covariance = draw(covariance())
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
    assert b.cov.shape == batch.cov.shape == (len(b), 5) and same(b.cov, batch.cov)
    assert b.cov_notes == batch.cov_notes
    b.check_shapes()
    return b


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
        b = check(msg)
        assert np.isnan(b.cov).all() and b.cov_notes is None          # zero covariances: not given


def test_fast_decoder_reads_the_covariances_of_a_200_vehicle_message():
    from driving_intention.cycle_profile import synthetic_messages as _messages
    from driving_intention.online.validation import NOTE_POSE_NOT_PSD, NOTE_TWIST_NONFINITE
    rng = np.random.default_rng(5)
    msg = _messages(200, 1)[0]
    want = np.full((200, 5), np.nan)
    for i, v in enumerate(msg.vehicles):
        if i % 3 == 0:                                                # a tracker's valid covariance
            a = rng.normal(0, 0.5, (6, 6))
            c = a @ a.T
            v.pose.covariance = c.ravel().tolist()
            v.twist.covariance = [c[5, 5]] + [0.0] * 35
            want[i] = [c[0, 0], c[0, 1], c[1, 1], c[5, 5], c[5, 5]]
    msg.vehicles[1].pose.covariance = [0.5] * 36                      # rank 1: PSD, all reported
    want[1, :4] = 0.5
    msg.vehicles[2].pose.covariance = [1.0, 2.0] + [0.0] * 34          # asymmetric
    msg.vehicles[4].twist.covariance = [math.nan] * 36
    b = check(msg)
    np.testing.assert_allclose(b.cov, want, rtol=1e-12, atol=0)
    assert b.cov_notes[2] == NOTE_POSE_NOT_PSD and b.cov_notes[4] == NOTE_TWIST_NONFINITE
    assert sum(bool(x) for x in b.cov_notes) == 2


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
