"""The Autoware wire codec (ros/autoware_cdr.py) against rclpy's serializer: TrackedObjects bytes read into
arrays must agree with the message they were serialized from, field by field; PredictedObjects bytes
written must be what rclpy's serialize_message makes of the same message (except padding, which rclpy
leaves uninitialised) and read back by rclpy. No ROS context is started (no rclpy.init)."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from driving_intention.ros import autoware_msgs

pytestmark = pytest.mark.skipif(
    not autoware_msgs.available(),
    reason="Autoware messages not importable (autoware_perception_msgs): run `make setup` with "
           "../shared/vendor/autoware_msgs or AUTOWARE_MSGS_DIR set, or source an Autoware install")


@pytest.fixture(scope="module")
def aw():
    return autoware_msgs.require()


@pytest.fixture(scope="module")
def codec():
    from driving_intention.ros import autoware_cdr
    return autoware_cdr


def f32(v) -> float:
    """A value float32 holds exactly (the message's float32 fields round-trip unchanged)."""
    return float(np.float32(v))


def make_object(aw, rng, shape_type=None, n_classes=None, n_points=None):
    from geometry_msgs.msg import Point, Point32, Polygon, Quaternion, Vector3
    o = aw.TrackedObject()
    o.object_id.uuid = rng.integers(0, 256, 16).astype(np.uint8)
    o.existence_probability = f32(rng.random())
    nc = int(rng.integers(0, 4)) if n_classes is None else n_classes
    o.classification = [aw.ObjectClassification(label=int(rng.integers(0, 12)), probability=f32(rng.random()))
                        for _ in range(nc)]
    k = o.kinematics
    pose = k.pose_with_covariance
    pose.pose.position = Point(x=rng.normal() * 100, y=rng.normal() * 100, z=rng.normal())
    yaw = rng.uniform(-math.pi, math.pi)
    roll, pitch = (rng.normal(scale=0.05, size=2) if rng.random() < 0.3 else (0.0, 0.0))
    cr, sr, cp, sp, cy, sy = (math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2),
                              math.cos(yaw / 2), math.sin(yaw / 2))
    pose.pose.orientation = Quaternion(x=sr * cp * cy - cr * sp * sy, y=cr * sp * cy + sr * cp * sy,
                                       z=cr * cp * sy - sr * sp * cy, w=cr * cp * cy + sr * sp * sy)
    pose.covariance = rng.normal(size=36)
    tw = k.twist_with_covariance
    tw.twist.linear = Vector3(x=rng.normal() * 10, y=rng.normal(), z=rng.normal() * 0.1)
    tw.twist.angular = Vector3(x=rng.normal() * 0.01, y=rng.normal() * 0.01, z=rng.normal() * 0.1)
    tw.covariance = rng.normal(size=36)
    ac = k.acceleration_with_covariance
    ac.accel.linear = Vector3(x=rng.normal(), y=rng.normal(), z=rng.normal())
    ac.accel.angular = Vector3(x=rng.normal(), y=rng.normal(), z=rng.normal())
    ac.covariance = rng.normal(size=36)
    k.orientation_availability = int(rng.choice([0, 1, 2]))
    k.is_stationary = bool(rng.random() < 0.3)
    st = int(rng.integers(0, 3)) if shape_type is None else shape_type
    o.shape.type = st
    dims = Vector3(x=rng.uniform(0.5, 12), y=rng.uniform(0.5, 3), z=rng.uniform(0.5, 4))
    if st == 2:
        m = int(rng.integers(0, 7)) if n_points is None else n_points
        o.shape.footprint = Polygon(points=[Point32(x=f32(rng.normal() * 2), y=f32(rng.normal()), z=f32(rng.normal()))
                                            for _ in range(m)])
        if rng.random() < 0.6:                      # footprint only: dimensions x / y zero
            dims.x = 0.0
            if rng.random() < 0.8:
                dims.y = 0.0
    elif n_points:                                  # other shapes may carry a footprint too
        o.shape.footprint = Polygon(points=[Point32(x=f32(rng.normal()), y=f32(rng.normal()), z=0.0)
                                            for _ in range(n_points)])
    o.shape.dimensions = dims
    return o


def make_tracked(aw, rng, n, frame="map", sec=1700000000, nanosec=123456789, **kw):
    from builtin_interfaces.msg import Time
    msg = aw.TrackedObjects()
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.header.frame_id = frame
    msg.objects = [make_object(aw, rng, **kw) for _ in range(n)]
    return msg


def serialize(msg) -> bytes:
    from rclpy.serialization import serialize_message
    return serialize_message(msg)


def expected_label(classes):
    if not classes:
        return -1, math.nan
    keys = [-math.inf if math.isnan(c.probability) else c.probability for c in classes]
    j = keys.index(max(keys))
    return classes[j].label, classes[j].probability


def expected_size(o):
    d = o.shape.dimensions
    if o.shape.type == 1:
        return d.x, d.x, d.z
    length, width = d.x, d.y
    pts = o.shape.footprint.points
    if o.shape.type == 2 and pts:
        if length == 0:
            length = max(p.x for p in pts) - min(p.x for p in pts)
        if width == 0:
            width = max(p.y for p in pts) - min(p.y for p in pts)
    return length, width, d.z


def check_decoded(dec, msg):
    """Every field of the decoded arrays against the message object (NaN equal to NaN)."""
    eq = np.testing.assert_array_equal
    objs = msg.objects
    n = len(objs)
    assert len(dec) == n and len(dec.ids) == n
    assert (dec.sec, dec.nanosec, dec.frame_id) == (msg.header.stamp.sec, msg.header.stamp.nanosec,
                                                     msg.header.frame_id)
    assert dec.stamp == pytest.approx(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)
    eq(dec.uuid, np.array([o.object_id.uuid for o in objs], dtype=np.uint8).reshape(n, 16))
    assert dec.ids == [bytes(o.object_id.uuid).hex() for o in objs]
    assert all(len(s) == 32 and s == s.lower() for s in dec.ids)
    eq(dec.existence, [o.existence_probability for o in objs])
    best = [expected_label(o.classification) for o in objs]
    eq(dec.label, [b[0] for b in best])
    eq(dec.label_prob, [b[1] for b in best])
    assert dec.label.dtype.kind == "i"
    for i, o in enumerate(objs):
        got = dec.classifications(i)
        want = [(c.label, c.probability) for c in o.classification]
        assert len(got) == len(want)
        eq(np.array(got, dtype=float).reshape(-1, 2), np.array(want, dtype=float).reshape(-1, 2))
        eq(dec.footprint(i), np.array([(p.x, p.y, p.z) for p in o.shape.footprint.points],
                                      dtype=np.float32).reshape(-1, 3))
    eq(dec.n_classes, [len(o.classification) for o in objs])
    eq(dec.n_points, [len(o.shape.footprint.points) for o in objs])
    P = [o.kinematics.pose_with_covariance for o in objs]
    T = [o.kinematics.twist_with_covariance for o in objs]
    A = [o.kinematics.acceleration_with_covariance for o in objs]
    for name in ("x", "y", "z"):
        eq(getattr(dec, name), [getattr(p.pose.position, name) for p in P])
    for name in ("x", "y", "z", "w"):
        eq(getattr(dec, "q" + name), [getattr(p.pose.orientation, name) for p in P])
    with np.errstate(invalid="ignore", over="ignore"):
        heading = [math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
                   if all(map(math.isfinite, (q.x, q.y, q.z, q.w))) else math.nan
                   for q in (p.pose.orientation for p in P)]
    np.testing.assert_allclose(dec.heading, heading, rtol=0, atol=1e-12)
    eq(dec.vx, [t.twist.linear.x for t in T])
    eq(dec.vy, [t.twist.linear.y for t in T])
    eq(dec.yaw_rate, [t.twist.angular.z for t in T])
    with np.errstate(invalid="ignore", over="ignore"):
        speed = [math.copysign(math.hypot(t.twist.linear.x, t.twist.linear.y), -1.0 if t.twist.linear.x < 0 else 1.0)
                 for t in T]
    np.testing.assert_allclose(dec.speed, speed, rtol=1e-15, atol=0)
    eq(dec.pose_cov, np.array([p.covariance for p in P]).reshape(n, 36))
    eq(dec.twist_cov, np.array([t.covariance for t in T]).reshape(n, 36))
    eq(dec.accel_cov, np.array([a.covariance for a in A]).reshape(n, 36))
    eq(dec.orientation_availability, [o.kinematics.orientation_availability for o in objs])
    eq(dec.is_stationary, [o.kinematics.is_stationary for o in objs])
    assert dec.is_stationary.dtype == bool
    eq(dec.shape_type, [o.shape.type for o in objs])
    size = np.array([expected_size(o) for o in objs], dtype=float).reshape(n, 3)
    eq(dec.length, size[:, 0])
    eq(dec.width, size[:, 1])
    eq(dec.height, size[:, 2])
    # the spans hold the fields' bytes
    buf = dec.buf
    for i, o in enumerate(objs):
        a, ln = dec.kin_span[i]
        w = np.frombuffer(buf[a:a + ln], dtype="<f8")
        assert ln == 1016
        eq(w[:3], [P[i].pose.position.x, P[i].pose.position.y, P[i].pose.position.z])
        eq(w[91:], A[i].covariance)
        eq(w[85:88], [A[i].accel.linear.x, A[i].accel.linear.y, A[i].accel.linear.z])
        a, ln = dec.classification_span[i]
        assert ln == 4 + 8 * len(o.classification) and int.from_bytes(buf[a:a + 4], "little") == len(o.classification)
        a, ln = dec.shape_span[i]
        assert buf[a] == o.shape.type
        eq(np.frombuffer(buf[a + ln - 24:a + ln], "<f8"),
           [o.shape.dimensions.x, o.shape.dimensions.y, o.shape.dimensions.z])
        a, ln = dec.footprint_span[i]
        assert ln == 4 + 12 * len(o.shape.footprint.points)


# ------------------------------------------------------------------------------------------- decoding
@pytest.mark.parametrize("frame", ["", "m", "map", "base_link", "ünïcode"])
def test_decode_random_messages(aw, codec, frame):
    rng = np.random.default_rng(len(frame))
    for n in (0, 1, 2, 5, 17):
        msg = make_tracked(aw, rng, n, frame=frame, sec=int(rng.integers(0, 2 ** 31)),
                           nanosec=int(rng.integers(0, 10 ** 9)))
        check_decoded(codec.decode_tracked_objects(serialize(msg)), msg)


def test_decode_every_shape_and_list_length(aw, codec):
    rng = np.random.default_rng(7)
    objs = []
    for st in (0, 1, 2):
        for nc in (0, 1, 2, 3):
            for m in (0, 1, 2, 3, 4, 5):
                objs.append(make_object(aw, rng, shape_type=st, n_classes=nc, n_points=m))
    msg = make_tracked(aw, rng, 0)
    msg.objects = objs
    for frame in ("", "a", "ab", "abc", "abcd"):               # every alignment of the first object
        msg.header.frame_id = frame
        dec = codec.decode_tracked_objects(serialize(msg))
        check_decoded(dec, msg)
        assert set(dec.shape_type.tolist()) == {0, 1, 2}


def test_label_ties_nan_and_polygon_extent(aw, codec):
    from geometry_msgs.msg import Point32, Polygon, Vector3
    rng = np.random.default_rng(3)
    msg = make_tracked(aw, rng, 4, shape_type=2, n_points=0)
    C = aw.ObjectClassification
    msg.objects[0].classification = [C(label=3, probability=0.25), C(label=1, probability=0.5),
                                     C(label=2, probability=0.5)]                   # a tie: the first
    msg.objects[1].classification = [C(label=4, probability=math.nan), C(label=5, probability=0.125)]
    msg.objects[2].classification = [C(label=6, probability=math.nan)]              # only NaN: that one
    msg.objects[3].classification = []
    for o in msg.objects:
        o.shape.dimensions = Vector3(x=0.0, y=0.0, z=1.5)
    msg.objects[0].shape.footprint = Polygon(points=[Point32(x=2.0, y=1.0), Point32(x=-2.5, y=1.0),
                                                     Point32(x=-2.5, y=-0.75), Point32(x=2.0, y=-0.75)])
    msg.objects[1].shape.dimensions.x = 4.0                                         # given: kept
    msg.objects[1].shape.footprint = Polygon(points=[Point32(x=1.0, y=0.5), Point32(x=-1.0, y=-0.5)])
    dec = codec.decode_tracked_objects(serialize(msg))
    check_decoded(dec, msg)
    assert dec.label.tolist() == [1, 5, 6, -1]
    assert dec.label_prob[0] == 0.5 and dec.label_prob[1] == 0.125
    assert math.isnan(dec.label_prob[2]) and math.isnan(dec.label_prob[3])
    assert (dec.length[0], dec.width[0], dec.height[0]) == (4.5, 1.75, 1.5)
    assert (dec.length[1], dec.width[1]) == (4.0, 1.0)
    assert (dec.length[2], dec.width[2]) == (0.0, 0.0)                              # no footprint, no size


def test_zero_objects(aw, codec):
    msg = make_tracked(aw, np.random.default_rng(0), 0, frame="map")
    dec = codec.decode_tracked_objects(serialize(msg))
    check_decoded(dec, msg)
    assert dec.uuid.shape == (0, 16) and dec.pose_cov.shape == (0, 36) and dec.label.shape == (0,)
    got = codec.encode_predicted_objects(5, 6, "world", dec, None)
    back = deserialize(aw, got)
    assert back.objects == [] and back.header.frame_id == "world" and back.header.stamp.sec == 5
    got = codec.encode_predicted_objects(5, 6, "world", dec, codec.ObjectPaths.constant_velocity(dec, 5.0, 0.5))
    assert deserialize(aw, got).objects == []
    assert len(dec.batch()) == 0


def test_other_encapsulation_is_left_to_rclpy(aw, codec):
    buf = bytearray(serialize(make_tracked(aw, np.random.default_rng(0), 1)))
    buf[1] = 0x00                                    # CDR big endian
    assert codec.decode_tracked_objects(bytes(buf)) is None
    buf[0:2] = b"\x12\x34"
    with pytest.raises(codec.MalformedMessage, match="encapsulation"):
        codec.decode_tracked_objects(bytes(buf))


def small_message(aw):
    from geometry_msgs.msg import Point32, Polygon
    rng = np.random.default_rng(11)
    msg = make_tracked(aw, rng, 3, frame="map", n_classes=2)
    msg.objects[1].shape.type = 2
    msg.objects[1].shape.footprint = Polygon(points=[Point32(x=1.0, y=0.5), Point32(x=-1.0, y=0.5),
                                                     Point32(x=-1.0, y=-0.5)])
    return msg


def test_every_truncation_raises_malformed(aw, codec):
    buf = serialize(small_message(aw))
    codec.decode_tracked_objects(buf)                # the whole message reads
    for cut in range(len(buf)):
        with pytest.raises(codec.MalformedMessage):
            codec.decode_tracked_objects(buf[:cut])


def test_counts_beyond_the_bytes_raise_malformed(aw, codec):
    msg = small_message(aw)
    buf = serialize(msg)
    dec = codec.decode_tracked_objects(buf)
    count_at = int(dec.object_at[0]) - 4
    cases = {"objects": count_at, "classifications": int(dec.object_at[1]) + 20,
             "footprint points": int(dec.kin_at[1]) + 1020}
    for what, at in cases.items():
        for big in (2 ** 32 - 1, 2 ** 31, 10 ** 6, 2000):
            bad = bytearray(buf)
            bad[at:at + 4] = big.to_bytes(4, "little")
            with pytest.raises(codec.MalformedMessage, match=what if big > 10 ** 5 else None):
                codec.decode_tracked_objects(bytes(bad))
    bad = bytearray(buf)
    bad[12:16] = (10 ** 6).to_bytes(4, "little")     # frame_id's length
    with pytest.raises(codec.MalformedMessage, match="frame_id"):
        codec.decode_tracked_objects(bytes(bad))
    bad = bytearray(buf)
    bad[19] = ord("x")                               # "map" without its NUL
    with pytest.raises(codec.MalformedMessage, match="NUL"):
        codec.decode_tracked_objects(bytes(bad))
    bad = bytearray(buf)
    bad[int(dec.kin_at[2]) + 1017] = 2               # a bool of 2
    with pytest.raises(codec.MalformedMessage, match="is_stationary"):
        codec.decode_tracked_objects(bytes(bad))


def test_strings_read_as_rclpy_reads_them(aw, codec):
    from rclpy.serialization import deserialize_message
    buf = bytearray(serialize(small_message(aw)))
    for raw in (b"m\x00p", b"\xff\xfe\x00"):          # an embedded NUL; bytes that are not UTF-8
        bad = bytearray(buf)
        bad[16:19] = raw
        dec = codec.decode_tracked_objects(bytes(bad))
        assert dec.frame_id == deserialize_message(bytes(bad), aw.TrackedObjects).header.frame_id


def test_random_byte_flips_never_crash(aw, codec):
    """Flipped bytes give MalformedMessage, None, or arrays that agree with what rclpy reads of the same
    bytes -- never another exception."""
    from rclpy.serialization import deserialize_message
    rng = np.random.default_rng(5)
    msgs = [small_message(aw), make_tracked(aw, rng, 4, frame="ab")]
    outcomes = {"malformed": 0, "none": 0, "read": 0}
    for msg in msgs:
        buf = serialize(msg)
        structural = codec.decode_tracked_objects(buf)
        # the counts and flags, where a flip changes the layout, get extra attention
        hot = [0, 1, 12, 13, 14, 15, int(structural.object_at[0]) - 4]
        for i in range(len(structural)):
            hot += [int(structural.object_at[i]) + 20, int(structural.object_at[i]) + 21,
                    int(structural.kin_at[i]) + 1017, int(structural.kin_at[i]) + 1020]
        for trial in range(1500):
            bad = bytearray(buf)
            for _ in range(int(rng.integers(1, 4))):
                at = int(rng.choice(hot)) if rng.random() < 0.5 else int(rng.integers(0, len(buf)))
                bad[at] = int(rng.integers(0, 256)) if rng.random() < 0.7 else bad[at] ^ (1 << int(rng.integers(0, 8)))
            bad = bytes(bad)
            try:
                dec = codec.decode_tracked_objects(bad)
            except codec.MalformedMessage:
                outcomes["malformed"] += 1
                continue
            if dec is None:
                outcomes["none"] += 1
                continue
            outcomes["read"] += 1
            # what we read, rclpy reads the same way
            check_decoded(dec, deserialize_message(bad, aw.TrackedObjects))
    assert all(outcomes.values()), outcomes


def test_batch_of_the_objects(aw, codec):
    rng = np.random.default_rng(9)
    msg = make_tracked(aw, rng, 6, shape_type=0)
    for o in msg.objects:
        o.kinematics.pose_with_covariance.covariance = np.zeros(36)
        o.kinematics.twist_with_covariance.covariance = np.zeros(36)
    msg.objects[0].kinematics.pose_with_covariance.covariance = np.diag([0.25, 0.5, 0, 0, 0, 0.01]).ravel()
    msg.objects[1].kinematics.pose_with_covariance.pose.orientation.w = 3.0             # not normalised
    msg.objects[2].kinematics.twist_with_covariance.twist.linear.x = math.nan
    dec = codec.decode_tracked_objects(serialize(msg))
    b = dec.batch()
    b.check_shapes()
    assert b.ids == dec.ids
    np.testing.assert_array_equal(b.x, dec.x)
    np.testing.assert_array_equal(b.length, dec.length)
    assert b.reasons[1] == "orientation quaternion not normalised"
    assert b.reasons[2] == "non-finite speed in the twist"
    assert b.reasons[0] == "" and b.cov[0, 0] == 0.25 and b.cov[0, 2] == 0.5 and b.cov[0, 3] == 0.01
    assert np.isnan(b.cov[3:]).all()


# ------------------------------------------------------------------------------------------- encoding
def deserialize(aw, data):
    from rclpy.serialization import deserialize_message
    return deserialize_message(data, aw.PredictedObjects)


def random_paths(codec, rng, n, P, K, step):
    poses = rng.normal(size=(n, P, K, 7)) * 50
    conf = rng.random((n, P)).astype(np.float32)
    count = rng.integers(0, P + 1, n) if P else np.zeros(n, dtype=np.int64)
    return codec.ObjectPaths(poses, conf, step, count)


def predicted_msg(aw, sec, nanosec, frame, tracked, paths):
    """The PredictedObjects rclpy objects would make of the same inputs."""
    from builtin_interfaces.msg import Duration, Time
    from geometry_msgs.msg import Point, Pose, Quaternion
    out = aw.PredictedObjects()
    out.header.stamp = Time(sec=sec, nanosec=nanosec)
    out.header.frame_id = frame
    sec_s = math.floor(paths.time_step_s)
    step = Duration(sec=int(sec_s), nanosec=int(round((paths.time_step_s - sec_s) * 1e9)))
    objs = []
    for i, o in enumerate(tracked.objects):
        p = aw.PredictedObject(object_id=o.object_id, existence_probability=o.existence_probability,
                               classification=o.classification, shape=o.shape)
        k = p.kinematics
        k.initial_pose_with_covariance = o.kinematics.pose_with_covariance
        k.initial_twist_with_covariance = o.kinematics.twist_with_covariance
        k.initial_acceleration_with_covariance = o.kinematics.acceleration_with_covariance
        c = paths.poses.shape[1] if paths.count is None else int(paths.count[i])
        k.predicted_paths = [
            aw.PredictedPath(path=[Pose(position=Point(x=q[0], y=q[1], z=q[2]),
                                        orientation=Quaternion(x=q[3], y=q[4], z=q[5], w=q[6]))
                                   for q in paths.poses[i, r].tolist()],
                             time_step=step, confidence=float(np.float32(paths.confidence[i, r])))
            for r in range(c)]
        objs.append(p)
    out.objects = objs
    return out


def check_encoded(aw, codec, tracked, paths, sec=12, nanosec=345, frame="map", has_nan=False):
    from rclpy.serialization import serialize_message
    dec = codec.decode_tracked_objects(serialize(tracked))
    want = predicted_msg(aw, sec, nanosec, frame, tracked, paths)
    pads: list = []
    ref = codec.encode_predicted_objects(sec, nanosec, frame, dec, paths, pads=pads)
    codec._scratch(len(ref) + 64).fill(0xA5)          # the fast writer reuses its buffer: every byte must be written
    got = codec.encode_predicted_objects(sec, nanosec, frame, dec, paths)
    assert got == ref                                 # the fast writer: the reference's bytes
    rclpy_bytes = bytearray(serialize_message(want))
    assert len(got) == len(rclpy_bytes)
    for at, n in pads:                                # rclpy leaves padding uninitialised: compare the rest
        assert got[at:at + n] == b"\x00" * n
        rclpy_bytes[at:at + n] = got[at:at + n]
    assert bytes(rclpy_bytes) == got
    back = deserialize(aw, got)
    if has_nan:                                       # NaN != NaN: rclpy writes what it read back bit for bit
        again = bytearray(serialize_message(back))
        for at, n in pads:
            again[at:at + n] = got[at:at + n]
        assert bytes(again) == got
    else:
        assert back == want                           # field by field (rclpy's message equality)
    assert [bytes(o.object_id.uuid).hex() for o in back.objects] == dec.ids
    return back


@pytest.mark.parametrize("P,K", [(3, 10), (1, 1), (3, 0), (2, 3), (0, 0)])
def test_encode_equals_rclpy_serializer(aw, codec, P, K):
    rng = np.random.default_rng(100 * P + K)
    for frame_in, frame_out in (("map", "map"), ("a", "ab"), ("", "abcde"), ("abcd", "")):
        for n in (1, 2, 7):
            tracked = make_tracked(aw, rng, n, frame=frame_in)
            paths = random_paths(codec, rng, n, P, K, float(rng.choice([0.1, 0.5, 1.0, 2.25])))
            check_encoded(aw, codec, tracked, paths, frame=frame_out, sec=int(rng.integers(0, 2 ** 31)),
                          nanosec=int(rng.integers(0, 10 ** 9)))


def test_encode_every_shape_and_list_length(aw, codec):
    rng = np.random.default_rng(17)
    tracked = make_tracked(aw, rng, 0)
    tracked.objects = [make_object(aw, rng, shape_type=st, n_classes=nc, n_points=m)
                       for st in (0, 1, 2) for nc in (0, 1, 3) for m in (0, 1, 2, 5)]
    n = len(tracked.objects)
    for count in (None, np.zeros(n, dtype=np.int64), rng.integers(0, 4, n)):
        paths = random_paths(codec, rng, n, 3, 4, 0.5)
        paths.count = count
        for frame in ("", "a", "ab", "abc", "abcd"):
            check_encoded(aw, codec, tracked, paths, frame=frame)
    check_encoded(aw, codec, tracked, codec.ObjectPaths(np.zeros((n, 0, 5, 7)), np.zeros((n, 0)), 0.1))


def test_encode_copies_the_input_bytes_exactly(aw, codec):
    """NaN payloads, infinities, odd classification padding in the input: copied bit for bit (padding zeroed)."""
    rng = np.random.default_rng(21)
    tracked = make_tracked(aw, rng, 3, n_classes=2)
    buf = bytearray(serialize(tracked))
    dec = codec.decode_tracked_objects(bytes(buf))
    k = int(dec.kin_at[1])
    snan = bytes.fromhex("0100000000f0ff7f")                        # a signalling NaN
    buf[k + 8:k + 16] = snan                                          # as pose.position.y
    buf[k + 16:k + 24] = np.array([-np.inf]).tobytes()
    e = int(dec.class_at[0])
    buf[e + 1:e + 4] = b"\xaa\xbb\xcc"                                 # garbage in a classification's padding
    dec = codec.decode_tracked_objects(bytes(buf))
    assert math.isnan(dec.y[1]) and dec.z[1] == -math.inf
    paths = random_paths(codec, rng, 3, 3, 2, 0.5)
    got = codec.encode_predicted_objects(1, 2, "map", dec, paths)
    assert got == codec.encode_predicted_objects(1, 2, "map", dec, paths, pads=[])
    assert bytes(buf[k:k + 1016]) in got                              # the kinematics, bit for bit
    assert b"\xaa\xbb\xcc" not in got
    pred = deserialize(aw, got)
    assert math.isnan(pred.objects[1].kinematics.initial_pose_with_covariance.pose.position.y)
    assert pred.objects[1].kinematics.initial_pose_with_covariance.pose.position.z == -math.inf
    assert [bytes(o.object_id.uuid).hex() for o in pred.objects] == dec.ids


def test_paths_validation(aw, codec):
    dec = codec.decode_tracked_objects(serialize(make_tracked(aw, np.random.default_rng(0), 2)))
    P = codec.ObjectPaths
    bad = [P(np.zeros((3, 1, 2, 7)), np.zeros((3, 1)), 0.5), P(np.zeros((2, 1, 2, 6)), np.zeros((2, 1)), 0.5),
           P(np.zeros((2, 1, 2, 7)), np.zeros((2, 2)), 0.5), P(np.zeros((2, 1, 2, 7)), np.zeros((2, 1)), math.nan),
           P(np.zeros((2, 1, 2, 7)), np.zeros((2, 1)), 0.5, np.array([0, 2])),
           P(np.zeros((2, 1, 2, 7)), np.zeros((2, 1)), 0.5, np.array([0.5, 1.0])),
           P(np.zeros((2, 1, 2, 7)), np.zeros((2, 1)), 3e9)]
    for paths in bad:
        with pytest.raises(ValueError):
            codec.encode_predicted_objects(1, 2, "map", dec, paths)
    with pytest.raises(ValueError):
        codec.encode_predicted_objects(-2 ** 31 - 1, 2, "map", dec, None)
    back = deserialize(aw, codec.encode_predicted_objects(1, 2, "map", dec, None))
    assert [len(o.kinematics.predicted_paths) for o in back.objects] == [0, 0]


# ------------------------------------------------------------------------------------ constant velocity
def test_constant_velocity_paths(aw, codec):
    from geometry_msgs.msg import Quaternion, Vector3
    rng = np.random.default_rng(2)
    tracked = make_tracked(aw, rng, 4, shape_type=0)
    yaw = [0.5, -2.0, 1.0, 0.0]
    for o, h, vx in zip(tracked.objects, yaw, (10.0, -3.0, math.nan, 4.0)):
        p = o.kinematics.pose_with_covariance.pose
        p.orientation = Quaternion(z=math.sin(h / 2), w=math.cos(h / 2))
        o.kinematics.twist_with_covariance.twist.linear = Vector3(x=vx, y=0.0)
    tracked.objects[3].kinematics.twist_with_covariance.twist.linear.y = 3.0         # |v| = 5 along the heading
    dec = codec.decode_tracked_objects(serialize(tracked))
    poses = codec.constant_velocity_paths(dec, 5.0, 0.5)
    assert poses.shape == (4, 1, 11, 7)
    t = np.arange(11) * 0.5
    for i, sp in enumerate((10.0, -3.0, 0.0, 5.0)):
        np.testing.assert_allclose(poses[i, 0, :, 0], dec.x[i] + sp * math.cos(yaw[i]) * t, atol=1e-9)
        np.testing.assert_allclose(poses[i, 0, :, 1], dec.y[i] + sp * math.sin(yaw[i]) * t, atol=1e-9)
        assert (poses[i, 0, :, 2] == dec.z[i]).all()
        q = [dec.qx[i], dec.qy[i], dec.qz[i], dec.qw[i]]
        np.testing.assert_array_equal(poses[i, 0, :, 3:], np.tile(q, (11, 1)))
    later = codec.constant_velocity_paths(dec, 5.0, 0.5, include_now=False)
    np.testing.assert_array_equal(later, poses[:, :, 1:])
    paths = codec.ObjectPaths.constant_velocity(dec, 5.0, 0.5)
    back = check_encoded(aw, codec, tracked, paths, has_nan=True)
    for i, o in enumerate(back.objects):
        (path,) = o.kinematics.predicted_paths
        assert path.confidence == 1.0 and (path.time_step.sec, path.time_step.nanosec) == (0, 500_000_000)
        assert len(path.path) == 11
        assert path.path[0].position.x == dec.x[i]
        assert path.path[-1].position.x == pytest.approx(poses[i, 0, -1, 0])
    with pytest.raises(ValueError):
        codec.constant_velocity_paths(dec, 0.0, 0.5)
    with pytest.raises(ValueError):
        codec.constant_velocity_paths(dec, 5.0, math.nan)


# ------------------------------------------------------------------------------------------- timing
def test_timing_200_objects(aw, codec):
    """Prints the decode / encode times of 200 objects (3 paths x 10 poses); run with -s to see them."""
    rng = np.random.default_rng(1)
    tracked = make_tracked(aw, rng, 200)
    buf = serialize(tracked)
    paths = random_paths(codec, rng, 200, 3, 10, 0.5)
    paths.count = np.full(200, 3)

    def best(f, reps=200):
        f()
        times = []
        for _ in range(reps):
            t0 = time.perf_counter()
            f()
            times.append(time.perf_counter() - t0)
        return 1e6 * float(np.median(times)), 1e6 * float(np.percentile(times, 99))

    dec = codec.decode_tracked_objects(buf)
    d = best(lambda: codec.decode_tracked_objects(buf))
    e = best(lambda: codec.encode_predicted_objects(1, 2, "map", dec, paths))
    cv = best(lambda: codec.ObjectPaths.constant_velocity(dec, 5.0, 0.5))
    out = codec.encode_predicted_objects(1, 2, "map", dec, paths)
    print(f"\n200 objects ({len(buf)} bytes in, {len(out)} bytes out): decode median {d[0]:.0f} us (p99 {d[1]:.0f}), "
          f"encode 3 paths x 10 poses median {e[0]:.0f} us (p99 {e[1]:.0f}), constant_velocity paths "
          f"median {cv[0]:.0f} us")
    assert len(deserialize(aw, out).objects) == 200
