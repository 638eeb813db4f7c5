"""Autoware's message packages as `make setup` builds them (or an Autoware install provides them).

The round trips use rclpy.serialization only: no ROS context is started (no rclpy.init).
"""
from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

from driving_intention.ros import autoware_msgs

needs_msgs = pytest.mark.skipif(
    not autoware_msgs.available(),
    reason="Autoware messages not importable (autoware_perception_msgs / autoware_map_msgs): run `make setup` "
           "with ../shared/vendor/autoware_msgs or AUTOWARE_MSGS_DIR set, or source an Autoware install")


@pytest.fixture(scope="module")
def aw():
    return autoware_msgs.require()


def round_trip(msg):
    from rclpy.serialization import deserialize_message, serialize_message
    data = serialize_message(msg)
    assert isinstance(data, bytes) and len(data) > 0
    return deserialize_message(data, type(msg))


def header(frame="map", sec=1700000000, nanosec=123456789):
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Header
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame)


def uuid_of(i: int):
    from unique_identifier_msgs.msg import UUID
    return UUID(uuid=np.arange(16, dtype=np.uint8) * 3 + i)


def pose_with_cov(x, y, yaw, scale):
    from geometry_msgs.msg import Point, Pose, PoseWithCovariance, Quaternion
    cov = np.zeros(36)
    cov[[0, 7, 14, 21, 28, 35]] = [scale, scale * 2, 0.01, 0.001, 0.002, 0.05]
    cov[1] = cov[6] = scale / 3
    return PoseWithCovariance(
        pose=Pose(position=Point(x=x, y=y, z=0.5),
                  orientation=Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2))),
        covariance=cov)


def twist_with_cov(vx):
    from geometry_msgs.msg import Twist, TwistWithCovariance, Vector3
    cov = np.eye(6).ravel() * 0.3
    return TwistWithCovariance(twist=Twist(linear=Vector3(x=vx), angular=Vector3(z=0.02)), covariance=cov)


def shape(aw, i):
    from geometry_msgs.msg import Point32, Polygon, Vector3
    if i == 0:
        return aw.Shape(type=aw.Shape.BOUNDING_BOX, dimensions=Vector3(x=4.6, y=1.9, z=1.5))
    footprint = Polygon(points=[Point32(x=1.0, y=0.5), Point32(x=-1.0, y=0.5), Point32(x=-1.0, y=-0.5)])
    return aw.Shape(type=aw.Shape.POLYGON, footprint=footprint, dimensions=Vector3(z=1.2))


def assert_common(back, msg):
    # float32 fields (probabilities, Point32) hold values exact in float32, so the whole message compares equal
    assert back == msg
    assert back.header.frame_id == msg.header.frame_id
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (msg.header.stamp.sec, msg.header.stamp.nanosec)
    assert len(back.objects) == len(msg.objects) == 2
    for b, m in zip(back.objects, msg.objects):
        np.testing.assert_array_equal(b.object_id.uuid, m.object_id.uuid)
        assert b.existence_probability == pytest.approx(m.existence_probability)
        assert [(c.label, c.probability) for c in b.classification] == [
            (c.label, pytest.approx(c.probability)) for c in m.classification]
        assert b.shape == m.shape
        assert b.shape.type == m.shape.type
        assert [(p.x, p.y) for p in b.shape.footprint.points] == [(p.x, p.y) for p in m.shape.footprint.points]


@needs_msgs
def test_classes_import(aw):
    for name in ("TrackedObjects", "TrackedObject", "PredictedObjects", "PredictedObject", "PredictedPath",
                 "ObjectClassification", "Shape", "LaneletMapBin"):
        assert isinstance(getattr(aw, name), type), name
    assert aw.TrackedObjects.__module__.startswith("autoware_perception_msgs.msg")
    assert aw.LaneletMapBin.__module__.startswith("autoware_map_msgs.msg")
    assert aw.ObjectClassification.CAR == 1 and aw.ObjectClassification.PEDESTRIAN == 7
    # the names Autoware's topics carry (the package names must stay upstream's)
    assert importlib.import_module("autoware_perception_msgs.msg").TrackedObjects is aw.TrackedObjects


@needs_msgs
def test_tracked_objects_round_trip(aw):
    from geometry_msgs.msg import AccelWithCovariance
    objects = []
    for i in range(2):
        kin = aw.TrackedObjectKinematics(
            pose_with_covariance=pose_with_cov(10.0 + i, -3.5 * i, 0.1 * i, 0.2 + i),
            twist_with_covariance=twist_with_cov(12.5 - i),
            acceleration_with_covariance=AccelWithCovariance(covariance=np.full(36, 0.5)),
            orientation_availability=aw.TrackedObjectKinematics.AVAILABLE,
            is_stationary=bool(i))
        objects.append(aw.TrackedObject(
            object_id=uuid_of(i), existence_probability=0.875 - 0.125 * i,
            classification=[aw.ObjectClassification(label=aw.ObjectClassification.CAR, probability=0.75),
                            aw.ObjectClassification(label=aw.ObjectClassification.TRUCK, probability=0.25)][:2 - i],
            kinematics=kin, shape=shape(aw, i)))
    msg = aw.TrackedObjects(header=header(), objects=objects)
    back = round_trip(msg)
    assert_common(back, msg)
    for b, m in zip(back.objects, msg.objects):
        bk, mk = b.kinematics, m.kinematics
        np.testing.assert_array_equal(bk.pose_with_covariance.covariance, mk.pose_with_covariance.covariance)
        assert bk.pose_with_covariance.pose == mk.pose_with_covariance.pose
        assert bk.pose_with_covariance.pose.position.x == mk.pose_with_covariance.pose.position.x
        np.testing.assert_array_equal(bk.twist_with_covariance.covariance, mk.twist_with_covariance.covariance)
        assert bk.twist_with_covariance.twist.linear.x == mk.twist_with_covariance.twist.linear.x
        np.testing.assert_array_equal(bk.acceleration_with_covariance.covariance,
                                      mk.acceleration_with_covariance.covariance)
        assert (bk.orientation_availability, bk.is_stationary) == (mk.orientation_availability, mk.is_stationary)
    assert back.objects[1].kinematics.pose_with_covariance.covariance[1] == pytest.approx(1.2 / 3)


@needs_msgs
def test_predicted_objects_round_trip(aw):
    from builtin_interfaces.msg import Duration
    from geometry_msgs.msg import Point, Pose
    objects = []
    for i in range(2):
        paths = [aw.PredictedPath(path=[Pose(position=Point(x=float(k), y=0.5 * k * j)) for k in range(5 + i)],
                                  time_step=Duration(sec=0, nanosec=500_000_000), confidence=c)
                 for j, c in enumerate((0.75, 0.25))]
        kin = aw.PredictedObjectKinematics(
            initial_pose_with_covariance=pose_with_cov(5.0 * i, 1.0, -0.2, 0.4),
            initial_twist_with_covariance=twist_with_cov(8.0 + i), predicted_paths=paths)
        objects.append(aw.PredictedObject(
            object_id=uuid_of(10 + i), existence_probability=1.0,
            classification=[aw.ObjectClassification(label=aw.ObjectClassification.CAR, probability=1.0)],
            kinematics=kin, shape=shape(aw, i)))
    msg = aw.PredictedObjects(header=header("base_link", 5, 6), objects=objects)
    back = round_trip(msg)
    assert_common(back, msg)
    for b, m in zip(back.objects, msg.objects):
        bp, mp = b.kinematics.predicted_paths, m.kinematics.predicted_paths
        assert len(bp) == len(mp) == 2
        for x, y in zip(bp, mp):
            assert [(p.position.x, p.position.y) for p in x.path] == [(p.position.x, p.position.y) for p in y.path]
            assert (x.time_step.sec, x.time_step.nanosec) == (0, 500_000_000)
            assert x.confidence == pytest.approx(y.confidence)
        np.testing.assert_array_equal(b.kinematics.initial_pose_with_covariance.covariance,
                                      m.kinematics.initial_pose_with_covariance.covariance)
    assert len(back.objects[1].kinematics.predicted_paths[0].path) == 6


@needs_msgs
def test_lanelet_map_bin_round_trip(aw):
    payload = bytes(range(256)) * 40 + b"\x00serialization::archive\xff"
    msg = aw.LaneletMapBin(header=header(), version_map_format="1.2.0", version_map="42",
                           name_map="test map", data=payload)
    back = round_trip(msg)
    assert back == msg
    assert bytes(back.data) == payload
    assert (back.version_map_format, back.version_map, back.name_map) == ("1.2.0", "42", "test map")
    assert back.header.frame_id == "map"


def test_require_raises_one_line_when_import_fails(monkeypatch):
    def refuse(name):
        raise ModuleNotFoundError(f"No module named '{name.split('.')[0]}'\n(second line of the cause)")

    monkeypatch.setattr(autoware_msgs, "_import", refuse)
    with pytest.raises(RuntimeError) as info:
        autoware_msgs.require()
    text = str(info.value)
    assert "\n" not in text
    assert "make setup" in text and "AUTOWARE_MSGS_DIR" in text and "Autoware install" in text
    assert "autoware_perception_msgs" in text
    assert autoware_msgs.available() is False


def test_require_reports_a_missing_class(monkeypatch):
    """An installed package without one of the classes (an older Autoware) is refused the same way."""
    monkeypatch.setattr(autoware_msgs, "_import", lambda name: type("Empty", (), {})())
    with pytest.raises(RuntimeError) as info:
        autoware_msgs.require()
    text = str(info.value)
    assert "\n" not in text and "make setup" in text and "TrackedObjects" in text
