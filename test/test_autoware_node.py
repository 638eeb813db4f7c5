"""The node's Autoware mode (input_type tracked_objects, ros/autoware_mode.py): Autoware's TrackedObjects in,
PredictedObjects (every object, in order) and the vehicles' VehicleIntentionArray out, over real DDS
(loopback, this run's own domain id), the installed predictor as a subprocess. Skipped without Autoware's
messages."""
from __future__ import annotations

import math
import os
import time
import uuid

import numpy as np
import pytest

from driving_intention import ros_env
from driving_intention.ros import autoware_msgs
from driving_intention.ros.launcher import Predictor, RosProcess
from ros_util import RELIABLE, ngsim_lane_y, run_to_exit, topics

pytestmark = pytest.mark.skipif(
    not autoware_msgs.available(),
    reason="Autoware messages not importable (autoware_perception_msgs): run `make setup` with "
           "../shared/vendor/autoware_msgs or AUTOWARE_MSGS_DIR set, or source an Autoware install")

BASE = 1_000_000.03           # stamps off the 0.1 s grid: the paths are moved from the window end to the stamp
UNAVAILABLE, SIGN_UNKNOWN, AVAILABLE = 0, 1, 2
CAR, PEDESTRIAN = 1, 7
# uuid byte, lane, x at t = 0, speed, orientation_availability, the yaw the tracker reports
CARS = [(1, 1, 20.0, 14.0, AVAILABLE, 0.0),
        (2, 2, 40.0, 13.0, AVAILABLE, 0.0),
        (3, 3, 60.0, 15.0, AVAILABLE, 0.0),
        (4, 4, 30.0, 12.0, AVAILABLE, 0.0),
        (5, 5, 80.0, 16.0, SIGN_UNKNOWN, math.pi),     # the box's axis only: yaw backwards, vx negative
        (6, 2, 120.0, 14.0, UNAVAILABLE, 0.7)]         # no orientation: some yaw, the twist in its frame
PED, NAN_POSE, UNKNOWN_LABEL = 7, 8, 9


@pytest.fixture(scope="module")
def aw():
    return autoware_msgs.require()


def uid(b: int) -> bytes:
    return bytes([b]) * 16


def scene(t: float) -> list:
    """The objects at time t (in message order): (uuid, label, x, y, yaw, vx, vy, availability, length, width)."""
    cars = [(uid(b), CAR, x0 + v * t, ngsim_lane_y(lane), yaw, v * math.cos(-yaw), v * math.sin(-yaw), av, 4.5, 1.8)
            for b, lane, x0, v, av, yaw in CARS]
    ped = (uid(PED), PEDESTRIAN, 50.0 + 1.2 * t, 6.0, 0.0, 1.2, 0.0, AVAILABLE, 0.6, 0.6)
    nan = (uid(NAN_POSE), CAR, math.nan, ngsim_lane_y(2), 0.0, 14.0, 0.0, AVAILABLE, 4.5, 1.8)
    zero = (bytes(16), CAR, 150.0 + 14.0 * t, ngsim_lane_y(3), 0.0, 14.0, 0.0, AVAILABLE, 4.5, 1.8)
    unknown = (uid(UNKNOWN_LABEL), 42, 10.0, ngsim_lane_y(4), 0.0, 0.0, 0.0, AVAILABLE, 2.0, 2.0)
    c = cars
    return [c[0], ped, c[1], nan, c[2], c[3], zero, c[4], unknown, c[5]]


def tracked_objects(aw, stamp: float, objects: list):
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import Quaternion
    msg = aw.TrackedObjects()
    sec = int(math.floor(stamp))
    msg.header.stamp = Time(sec=sec, nanosec=int(round((stamp - sec) * 1e9)))
    msg.header.frame_id = "map"
    out = []
    for u, label, x, y, yaw, vx, vy, avail, length, width in objects:
        o = aw.TrackedObject()
        o.object_id.uuid = np.frombuffer(u, dtype=np.uint8)
        o.existence_probability = 0.75
        o.classification = [aw.ObjectClassification(label=label, probability=0.875)]
        k = o.kinematics
        pose = k.pose_with_covariance
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = float(x), float(y), 0.5
        pose.pose.orientation = Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))
        cov = [0.0] * 36
        cov[0] = cov[7] = 0.01
        cov[35] = 0.001
        pose.covariance = cov
        k.twist_with_covariance.twist.linear.x = float(vx)
        k.twist_with_covariance.twist.linear.y = float(vy)
        k.orientation_availability = avail
        o.shape.type = 0
        o.shape.dimensions.x, o.shape.dimensions.y, o.shape.dimensions.z = length, width, 1.5
        out.append(o)
    msg.objects = out
    return msg


class AutowareClient:
    """Publishes TrackedObjects; collects PredictedObjects, VehicleIntentionArray and diagnostics."""

    def __init__(self, t: dict, aw):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from driving_intention_msgs.msg import VehicleIntentionArray
        self.rclpy = rclpy
        self.t = t
        self.node = rclpy.create_node("test_autoware_client_" + uuid.uuid4().hex[:6])
        self.objects, self.answers, self.diags = [], [], []
        self.node.create_subscription(aw.PredictedObjects, t["predicted_objects_topic"], self.objects.append, RELIABLE)
        self.node.create_subscription(VehicleIntentionArray, t["output_topic"], self.answers.append, RELIABLE)
        self.node.create_subscription(DiagnosticArray, t["diagnostics_topic"], self.diags.append, 100)
        self.pub = self.node.create_publisher(aw.TrackedObjects, t["input_topic"], RELIABLE)

    def spin(self, seconds: float = 0.0) -> None:
        end = time.time() + seconds
        self.rclpy.spin_once(self.node, timeout_sec=0)
        while time.time() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.01)

    def wait_matched(self, timeout: float = 20.0) -> None:
        deadline = time.time() + timeout
        while time.time() < deadline:
            self.spin(0.05)
            if self.pub.get_subscription_count() > 0 and \
                    self.node.count_publishers(self.t["predicted_objects_topic"]) > 0 and \
                    self.node.count_publishers(self.t["output_topic"]) > 0:
                self.spin(0.5)
                return
        raise TimeoutError("predictor did not match the test client")

    def wait(self, n: int, timeout: float = 30.0) -> None:
        deadline = time.time() + timeout
        while (len(self.objects) < n or len(self.answers) < n) and time.time() < deadline:
            self.spin(0.05)

    def close(self) -> None:
        self.node.destroy_node()


def _stamp(h) -> float:
    return h.stamp.sec + h.stamp.nanosec * 1e-9


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def test_tracked_objects_in_predicted_objects_and_intentions_out(ros, aw):
    t = {**topics()}
    t["predicted_objects_topic"] = t["output_topic"] + "_objects"
    with Predictor({**t, "input_type": "tracked_objects", "input_qos": "reliable", "input_qos_depth": 200,
                    "path_step_s": 0.5, "path_horizon_s": 5.0}) as node:
        node.wait_ready()
        assert "PredictedObjects" in node.log()
        c = AutowareClient(t, aw)
        c.wait_matched()
        times = np.round(np.arange(0.0, 10.001, 0.1), 1)
        sent = {}
        for s in times:
            objs = scene(float(s))
            msg = tracked_objects(aw, BASE + s, objs)
            sent[round(float(s), 1)] = (msg.header.stamp, objs)
            c.pub.publish(msg)
            c.spin(0.01)
        c.wait(len(times))
        assert len(c.objects) == len(times) and len(c.answers) == len(times), node.log()[-3000:]
        c.spin(1.5)                                     # the last diagnostics
        c.close()
        log = node.log()
    assert "Traceback" not in log
    car_ids = {uid(b).hex() for b, *_ in CARS}
    predicted = 0
    for out, ans in zip(c.objects, c.answers):
        s = round(_stamp(out.header) - BASE, 1)
        stamp, objs = sent[s]
        assert (out.header.stamp.sec, out.header.stamp.nanosec) == (stamp.sec, stamp.nanosec)
        assert out.header.frame_id == "map" and _stamp(ans.header) == _stamp(out.header)
        # every input object, in order, its id, class and existence copied
        assert [bytes(o.object_id.uuid) for o in out.objects] == [o[0] for o in objs]
        assert [o.classification[0].label for o in out.objects] == [o[1] for o in objs]
        assert all(o.existence_probability == 0.75 for o in out.objects)
        intentions = {v.id: v for v in ans.intentions}
        # the VehicleIntentionArray: the vehicle-class objects (cars, the NaN pose, the all-zero uuid)
        assert set(intentions) == car_ids | {uid(NAN_POSE).hex(), bytes(16).hex()}
        bad_pose, zero = intentions[uid(NAN_POSE).hex()], intentions[bytes(16).hex()]
        assert bad_pose.status == 3 and "position" in bad_pose.status_reason
        assert zero.status == 3 and zero.status_reason == "all-zero object uuid"
        for o, src in zip(out.objects, objs):
            u, label, x, y = src[:4]
            paths = o.kinematics.predicted_paths
            assert len(paths) >= 1
            for p in paths:
                assert (p.time_step.sec, p.time_step.nanosec) == (0, 500_000_000) and len(p.path) == 11
            hexid = u.hex()
            if hexid in car_ids and s >= 4.5:
                v = intentions[hexid]
                assert v.status == 0, (s, v.status_reason)
                assert 1 <= len(paths) <= 3 and len(paths) == len(v.paths)
                conf = np.array([p.confidence for p in paths])
                assert conf.sum() == pytest.approx(1.0, abs=1e-5) and np.all(np.diff(conf) <= 1e-7)
                # the same intentions as the VehicleIntention's paths, their probabilities renormalised
                prob = np.array([vp.probability for vp in v.paths], dtype=np.float64)
                np.testing.assert_allclose(conf, prob / prob.sum(), atol=1e-5)
                for p in paths:
                    first = p.path[0]
                    assert math.hypot(first.position.x - x, first.position.y - y) < 1.0, (s, hexid)
                    assert abs(_yaw(first.orientation)) < 0.1          # forwards, whatever the tracker's yaw
                    assert p.path[-1].position.x - first.position.x > 5.0 * 10.0      # 5 s ahead, >= 12 m/s
                    assert first.position.z == 0.5 and p.path[-1].position.z == 0.5
                predicted += 1
            elif hexid in car_ids and s < 3.5:
                assert len(paths) == 1 and paths[0].confidence == 1.0 and intentions[hexid].status == 1
            elif hexid not in car_ids:
                # the pedestrian, the bad objects: one constant-velocity path of confidence 1
                assert len(paths) == 1 and paths[0].confidence == 1.0, hexid
                if hexid == uid(PED).hex():
                    q = paths[0].path
                    assert (q[0].position.x, q[0].position.y) == pytest.approx((x, y), abs=1e-9)
                    assert q[1].position.x == pytest.approx(x + 1.2 * 0.5, abs=1e-6)
    assert predicted >= 6 * 50
    last = dict((kv.key, kv.value) for kv in c.diags[-1].status[0].values)
    messages = int(last["messages"])                     # the diagnostics come every 1 s of stamps
    assert messages >= len(times) - 11
    for cause in ("all-zero object uuid", "unknown classification label", "non-finite or out-of-range position"):
        assert int(last[f"rejected: {cause}"]) == messages, cause
    assert log.count("unknown classification label") == 1                     # logged once
    assert "unreadable message" not in log and "internal error" not in log


def _start_up(params: dict, env: dict | None = None, timeout: float = 30.0):
    domain = int(os.environ.get("ROS_DOMAIN_ID", ros_env.pick_domain_id()))
    return run_to_exit(RosProcess("predictor", params, domain, env=env), timeout)


@pytest.mark.parametrize("params, msg", [
    ({"vehicle_labels": "car,spaceship"}, "parameter vehicle_labels: unknown label name(s) ['spaceship']"),
    ({"vehicle_labels": " , "}, "parameter vehicle_labels must name at least one label"),
    ({"vehicle_partition": "0/2"}, "input_type tracked_objects answers every object of a message"),
])
def test_bad_autoware_start_up_fails_with_a_clear_message(ros, params, msg):
    rc, log = _start_up({**topics(), "input_type": "tracked_objects", **params})
    assert rc == 2, log
    assert "start-up failed" in log and msg in log and "Traceback" not in log


def test_without_autoware_messages_tracked_objects_fails_start_up(ros, tmp_path):
    """autoware_perception_msgs hidden (a package of that name that cannot be imported, first on the path):
    require()'s one line, exit code 2."""
    fake = tmp_path / "autoware_perception_msgs"
    (fake / "msg").mkdir(parents=True)
    (fake / "__init__.py").write_text("")
    (fake / "msg" / "__init__.py").write_text("raise ImportError('hidden by the test')\n")
    domain = int(os.environ.get("ROS_DOMAIN_ID", ros_env.pick_domain_id()))
    env = ros_env.ros_environment(domain)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(tmp_path), env.get("PYTHONPATH", "")]))
    rc, log = _start_up({**topics(), "input_type": "tracked_objects"}, env=env)
    assert rc == 2, log
    lines = [ln for ln in log.splitlines() if "start-up failed" in ln]
    assert len(lines) == 1 and autoware_msgs.HINT in lines[0] and "hidden by the test" in lines[0]
    assert "Traceback" not in log


def test_the_lifecycle_node_in_the_autoware_mode(ros, aw):
    """predictor_lifecycle with input_type tracked_objects: configure fails on an unknown label (the node stays
    up, unconfigured); configured and active it answers every TrackedObjects; inactive it answers none."""
    from lifecycle_msgs.msg import State, Transition
    from lifecycle_msgs.srv import ChangeState, GetState
    from ros_util import call
    t = {**topics()}
    t["predicted_objects_topic"] = t["output_topic"] + "_objects"
    name = "pred_" + uuid.uuid4().hex[:8]
    target = "/" + name

    def change(client, tid: int) -> bool:
        return call(client.node, ChangeState, f"{target}/change_state",
                    ChangeState.Request(transition=Transition(id=tid))).success

    def current(client) -> int:
        return call(client.node, GetState, f"{target}/get_state", GetState.Request()).current_state.id

    with RosProcess("predictor_lifecycle", {**t, "input_type": "tracked_objects", "input_qos": "reliable"},
                    extra_args=["-r", f"__node:={name}"]) as node:
        node.wait_for("waiting for the configure transition")
        c = AutowareClient(t, aw)
        assert current(c) == State.PRIMARY_STATE_UNCONFIGURED
        assert change(c, Transition.TRANSITION_CONFIGURE) and change(c, Transition.TRANSITION_ACTIVATE)
        node.wait_for("predictor ready")
        c.wait_matched()
        for k in range(5):
            c.pub.publish(tracked_objects(aw, BASE + 0.1 * k, scene(0.1 * k)))
            c.spin(0.01)
        c.wait(5)
        assert len(c.objects) == 5 and all(len(o.objects) == 10 for o in c.objects)
        assert change(c, Transition.TRANSITION_DEACTIVATE)
        c.pub.publish(tracked_objects(aw, BASE + 0.5, scene(0.5)))
        c.spin(1.0)
        assert len(c.objects) == 5
        c.close()
    bad = "pred_" + uuid.uuid4().hex[:8]
    bad_target = "/" + bad
    with RosProcess("predictor_lifecycle", {**topics(), "input_type": "tracked_objects", "vehicle_labels": "lorry"},
                    extra_args=["-r", f"__node:={bad}"]) as node:
        node.wait_for("waiting for the configure transition")
        import rclpy
        client = rclpy.create_node("test_lc_client_" + uuid.uuid4().hex[:6])
        try:
            res = call(client, ChangeState, f"{bad_target}/change_state",
                       ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE)))
            assert not res.success
            state = call(client, GetState, f"{bad_target}/get_state", GetState.Request()).current_state.id
            assert state == State.PRIMARY_STATE_UNCONFIGURED
        finally:
            client.destroy_node()
        node.wait_for("configure failed: parameter vehicle_labels: unknown label name(s) ['lorry']")


# ------------------------------------------------------------------------- the mode's pieces, without DDS
def test_bytes_the_decoder_leaves_to_rclpy_are_converted(aw, monkeypatch):
    """decode_tracked_objects returns None (another encapsulation): rclpy deserializes, the conversion gives
    the same arrays (and bytes the PredictedObjects writer copies from)."""
    from rclpy.serialization import serialize_message
    from driving_intention.ros import autoware_cdr, autoware_mode
    msg = tracked_objects(aw, BASE + 1.0, scene(1.0))
    raw = serialize_message(msg)
    direct = autoware_cdr.decode_tracked_objects(raw)
    calls = []

    def first_none(buf):
        calls.append(len(buf))
        return None if len(calls) == 1 else autoware_cdr.decode_tracked_objects(buf)
    monkeypatch.setattr(autoware_mode, "decode_tracked_objects", first_none)
    dec = autoware_mode.read_tracked_objects(raw, aw.TrackedObjects)
    assert len(calls) == 2
    assert dec.ids == direct.ids and (dec.sec, dec.nanosec, dec.frame_id) == (direct.sec, direct.nanosec, "map")
    for name in ("x", "y", "heading", "speed", "length", "width", "label", "existence"):
        np.testing.assert_array_equal(getattr(dec, name), getattr(direct, name))
    dec2 = autoware_mode.read_tracked_objects(msg, aw.TrackedObjects)     # a message object
    assert dec2.ids == direct.ids


def test_headings_from_the_motion():
    """SIGN_UNKNOWN: the yaw flipped when the motion points the other way; UNAVAILABLE: the motion's
    direction; before 1 m of motion the twist's direction; the speed |twist|."""
    from driving_intention.ros.autoware_mode import MotionHeadings
    mh = MotionHeadings(capacity=2)
    ids = ["a", "b", "c"]
    av = np.array([SIGN_UNKNOWN, UNAVAILABLE, UNAVAILABLE])
    yaw = np.array([math.pi, 2.0, 0.3])                      # a: backwards; b, c: arbitrary
    vx, vy = np.array([3.0, 2.0, 0.0]), np.array([0.0, 0.0, 0.0])    # a: the tracker's vx positive (wrong sign)
    for k in range(12):
        t = 100.0 + 0.1 * k
        x = np.array([3.0 * 0.1 * k, 10.0 - 2.0 * 0.1 * k, 5.0])        # a: +x, b: -x, c: standing
        y = np.array([0.0, 0.0, 7.0])
        h, sp = mh.update(t, ids, x, y, yaw, vx, vy, av, np.ones(3, bool), 2.0)
        if k == 0:                                           # no motion seen yet: the twist's direction
            assert h[0] == pytest.approx(-math.pi) or h[0] == pytest.approx(math.pi)
            assert h[1] == pytest.approx(2.0) and h[2] == pytest.approx(0.3)
    assert h[0] == pytest.approx(0.0, abs=1e-9)              # flipped to the motion
    assert abs(h[1]) == pytest.approx(math.pi, abs=1e-9)     # -x
    assert h[2] == pytest.approx(0.3)                        # never moved: its yaw
    np.testing.assert_allclose(sp, [3.0, 2.0, 0.0])
    # unseen for longer than keep_s: forgotten, the twist's direction again
    h, _ = mh.update(200.0, ids[:1], np.array([0.0]), np.array([0.0]), np.array([math.pi]), np.array([3.0]),
                     np.array([0.0]), av[:1], np.ones(1, bool), 2.0)
    assert abs(h[0]) == pytest.approx(math.pi)
    assert set(mh.slot) == {"a"}


def test_paths_start_at_the_objects_pose_at_the_stamp(aw):
    """In process (no DDS): stamps 0.04 s off the 0.1 s grid of the windows; pose 0 of every predicted path
    is the object at the stamp (to centimetres, not the 0.6 m the window end lies behind), pose k k steps on
    (the keep path of a car at constant speed: v k step), the confidences summing to 1; the other objects
    one constant-velocity path."""
    from rclpy.serialization import deserialize_message, serialize_message
    from driving_intention.lane_maps import load_lane_map
    from driving_intention.models import load_model
    from driving_intention.online import OnlinePredictor
    from driving_intention.paths import default_model_path, resolve
    from driving_intention.ros import autoware_cdr, autoware_mode
    from driving_intention.ros.parameters import PARAMETERS, check, typed_parameters
    p = typed_parameters({k: v for k, (v, _) in PARAMETERS.items()})
    pred = OnlinePredictor(load_model(default_model_path()), load_lane_map(resolve(p["lane_map_file"])), check(p))
    shell = autoware_mode.ObjectShell(p["vehicle_labels"])
    for k in range(61):
        s = 0.1 * k + 0.04
        objs = scene(s)
        dec = autoware_mode.read_tracked_objects(serialize_message(tracked_objects(aw, 1_000_000.0 + s, objs)),
                                                 aw.TrackedObjects)
        obj = shell.take(dec, p["stale_s"])
        ans = pred.update(dec.stamp, obj.batch)
        out = autoware_cdr.encode_predicted_objects(dec.sec, dec.nanosec, dec.frame_id, dec,
                                                    autoware_mode.object_paths(obj, ans, 5.0, 0.5))
    assert obj.problems == {"unknown classification label": 1}
    assert abs(ans.window_end - (1_000_000.0 + s)) == pytest.approx(0.04, abs=1e-6)
    msg = deserialize_message(out, aw.PredictedObjects)
    speeds = {uid(b): v for b, _, _, v, _, _ in CARS}
    for o, src in zip(msg.objects, objs):
        paths = o.kinematics.predicted_paths
        if src[0] not in speeds:
            assert len(paths) == 1 and paths[0].confidence == 1.0
            continue
        assert 2 <= len(paths) <= 3 and sum(q.confidence for q in paths) == pytest.approx(1.0, abs=1e-6)
        for q in paths:
            assert math.hypot(q.path[0].position.x - src[2], q.path[0].position.y - src[3]) < 0.05
        keep = [q for q in paths if abs(q.path[-1].position.y - src[3]) < 0.5]
        assert keep
        xs = np.array([pt.position.x for pt in keep[0].path])
        np.testing.assert_allclose(xs - xs[0], speeds[src[0]] * 0.5 * np.arange(11), atol=0.1)
