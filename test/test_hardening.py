"""Bad input to the installed predictor over real DDS: the node stays up, the other vehicles of the
same message are still predicted, every rejection is answered, counted in the diagnostics and logged
once per cause (not per message). Also: a wrongly typed publisher on the input topic, a message with
10,000 vehicles, and a SIGKILL + restart in the middle of a stream."""
from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from driving_intention_msgs.msg import TrackedVehicle, TrackedVehicleArray
from geometry_msgs.msg import Quaternion
from std_msgs.msg import Header

from driving_intention.ros.convert import quat_of_yaw, sec_to_stamp
from driving_intention.ros.launcher import Predictor
from ros_util import Client, by_id, odometry, probs, topics

pytestmark = pytest.mark.ros
BASE = 1_000_000.0
NAN, INF = float("nan"), float("inf")
GOOD = {"good1": (10.0, 2), "good2": (40.0, 3), "good3": (70.0, 4)}   # id: (x at t = 0, NGSIM lane)
SPEED = 15.0


def lane_y(lane):
    return -(lane - 0.5) * 3.6576


def vehicle(vid, x, y, heading=0.0, speed=SPEED, length=4.5, width=1.8, has_twist=True, quat=None):
    v = TrackedVehicle(id=vid, length=float(length), width=float(width))
    v.pose.pose.position.x = float(x)
    v.pose.pose.position.y = float(y)
    v.pose.pose.orientation = quat if quat is not None else quat_of_yaw(heading)
    v.has_twist = has_twist
    v.twist.twist.linear.x = float(speed)
    return v


def good_vehicles(t):
    return [vehicle(vid, x0 + SPEED * t, lane_y(lane)) for vid, (x0, lane) in GOOD.items()]


def array(stamp, vehicles, frame="map", stamp_msg=None):
    return TrackedVehicleArray(header=Header(stamp=stamp_msg or sec_to_stamp(stamp), frame_id=frame),
                               vehicles=list(vehicles))


def diag_values(client) -> dict:
    assert client.diags, "no diagnostics received"
    return {kv.key: kv.value for kv in client.diags[-1].status[0].values}


def well_formed(answer, published_ids=None):
    """Everything a subscriber may rely on in one VehicleIntentionArray."""
    ids = [v.id for v in answer.intentions]
    assert len(ids) == len(set(ids)) and all(ids), ids[:5]
    if published_ids is not None:
        assert set(ids) <= set(published_ids)
    assert answer.model_id
    for v in answer.intentions:
        assert v.status in (0, 1, 2, 3) and v.window_steps == 9
        p = probs(v)
        if v.status == 0:
            assert np.all(np.isfinite(p)) and abs(p.sum() - 1) < 1e-5 and v.intention == int(np.argmax(p))
            assert v.steps_observed + v.steps_interpolated == 9 and v.lane_id and v.status_reason == ""
            assert np.all(np.isfinite([v.log_likelihood_left, v.log_likelihood_right, v.log_likelihood_keep]))
        else:
            assert np.all(np.isnan(p)) and v.intention == 255 and v.status_reason


class Session:
    """One predictor and a client publishing in lock-step (each message waits for its answer)."""

    def __init__(self, node: Predictor, client: Client):
        self.node, self.c = node, client
        self.sent = []      # (stamp, message)

    def send(self, msg, timeout=20.0):
        n = len(self.c.answers)
        t0 = time.perf_counter()
        self.c.publish(msg)
        got = self.c.wait_answers(n + 1, timeout=timeout)
        assert len(got) == n + 1, f"no answer to message {len(self.sent)}: {self.node.log()[-3000:]}"
        assert self.node.proc.poll() is None, self.node.log()[-3000:]
        self.sent.append(msg)
        well_formed(got[-1], [v.id for v in msg.vehicles])
        return got[-1], time.perf_counter() - t0


def warnings_about(log: str, text: str) -> int:
    return sum(1 for line in log.splitlines() if "WARN" in line and text in line)


# vehicle-level cases: (name, vehicle, expected reason); each goes into two messages next to the good vehicles
def _vehicle_cases(t):
    y = lane_y(5)
    x = 100.0 + SPEED * t
    return [
        ("nan_x", vehicle("nan_x", NAN, y), "non-finite or out-of-range position"),
        ("inf_y", vehicle("inf_y", x, INF), "non-finite or out-of-range position"),
        ("huge_x", vehicle("huge_x", 1e12, y), "non-finite or out-of-range position"),
        ("nan_speed", vehicle("nan_speed", x, y, speed=NAN), "non-finite speed in the twist"),
        ("inf_speed", vehicle("inf_speed", x, y, speed=INF), "non-finite speed in the twist"),
        ("huge_speed", vehicle("huge_speed", x, y, speed=1e6), "non-finite, negative or implausible speed"),
        ("neg_speed", vehicle("neg_speed", x, y, speed=-20.0), "non-finite, negative or implausible speed"),
        ("nan_length", vehicle("nan_length", x, y, length=NAN), "length/width not positive, finite and plausible"),
        ("inf_width", vehicle("inf_width", x, y, width=INF), "length/width not positive, finite and plausible"),
        ("huge_length", vehicle("huge_length", x, y, length=1e6), "length/width not positive, finite and plausible"),
        ("zero_length", vehicle("zero_length", x, y, length=0.0), "length/width not positive, finite and plausible"),
        ("neg_width", vehicle("neg_width", x, y, width=-1.8), "length/width not positive, finite and plausible"),
        ("nan_quat", vehicle("nan_quat", x, y, quat=Quaternion(x=NAN, y=0.0, z=0.0, w=1.0)),
         "non-finite orientation quaternion"),
        ("inf_quat", vehicle("inf_quat", x, y, quat=Quaternion(x=0.0, y=0.0, z=INF, w=1.0)),
         "non-finite orientation quaternion"),
        ("zero_quat", vehicle("zero_quat", x, y, quat=Quaternion(x=0.0, y=0.0, z=0.0, w=0.0)),
         "orientation quaternion not normalised"),
        ("good1", vehicle("good1", x, y), "vehicle id repeated in one message"),     # a second good1
        ("", vehicle("", x, y), "empty vehicle id"),
    ]


def test_bad_input_is_answered_counted_and_logged_once(ros):
    t = topics()
    t["lane_map_topic"] = t["input_topic"] + "_map"
    with Predictor({**t, "input_qos": "reliable", "input_qos_depth": 100}) as node:
        node.wait_ready()
        c = Client(t)
        c.wait_matched()
        s = Session(node, c)
        k = 0                                   # normal messages every 0.1 s: stamp BASE + k / 10

        def step(extra=(), expect_good_ok=True):
            nonlocal k
            tt = round(k * 0.1, 1)
            ans, dt = s.send(array(BASE + tt, good_vehicles(tt) + list(extra)))
            k += 1
            if expect_good_ok:
                got = by_id(ans)
                for vid in GOOD:
                    assert got[vid].status == 0, (tt, vid, got[vid].status_reason)
            return ans, dt

        for _ in range(40):                     # 0.0 .. 3.9 s: not yet 9 window steps
            step(expect_good_ok=False)
        step()                                  # 4.0 s: every good vehicle is predicted
        # ---- bad vehicles next to good ones, each case in two messages
        expected = {}
        for rep in range(2):
            tt = round(k * 0.1, 1)
            cases = _vehicle_cases(tt)
            ans, _ = step([v for _, v, _ in cases])
            got = by_id(ans)
            for name, _, reason in cases:
                expected[reason] = expected.get(reason, 0) + 1
                if name in ("", "good1"):
                    continue            # no separate answer: empty ids have none, good1 is answered once (OK)
                assert got[name].status == 3 and got[name].status_reason == reason, (name, got[name].status_reason)
            assert "" not in got and got["good1"].status == 0
        # ---- off the lane map (counted as off_map, logged once) and a vehicle that jumps 100 m
        for rep in range(2):
            tt = round(k * 0.1, 1)
            ans, _ = step([vehicle("far", 1e5 + 1.5 * rep, 5e4)])
            assert by_id(ans)["far"].status == 2 and by_id(ans)["far"].lane_id == ""
        jx = 200.0
        for j in range(45):
            tt = round(k * 0.1, 1)
            ans, _ = step([vehicle("jumper", jx + SPEED * tt + (100.0 if j >= 42 else 0.0), lane_y(6))])
            st = by_id(ans)["jumper"]
            if j == 41:
                assert st.status == 0, st.status_reason
            if j >= 42:         # the jump restarts its history: honest "insufficient history", not a prediction
                assert st.status == 1 and st.steps_observed <= 1, (j, st.status, st.status_reason)
        # ---- message-level stamp problems: extra messages between the normal ones; the next normal one is OK
        def stamp_cases(last):
            return [
                (array(BASE + last - 0.8, good_vehicles(last - 0.8)),
                 "observation older than the vehicle's newest by more than reorder_allowance_s"),
                (array(BASE + last - 5.0, good_vehicles(last - 5.0)), "stamp jumped backwards"),
                (array(BASE + last, good_vehicles(last)), "duplicate observation (vehicle already seen at this stamp)"),
                (array(BASE + last + 1000.0, good_vehicles(last)), "stamp jumped far into the future"),
                (array(0.0, good_vehicles(last), stamp_msg=Time(sec=0, nanosec=0)), "stamp of zero (unset header stamp)"),
                (array(0.0, good_vehicles(last), stamp_msg=Time(sec=int(BASE + last), nanosec=2_000_000_000)),
                 "header stamp nanosec out of range (>= 1e9)"),
                (array(BASE + last, good_vehicles(last), frame="odom"), "frame_id 'odom' is not the expected 'map'"),
            ]

        for rep in range(2):
            for i in range(7):
                msg, reason = stamp_cases(round((k - 1) * 0.1, 1))[i]
                ans, _ = s.send(msg)
                assert [v.status for v in ans.intentions] == [3] * 3, (reason, [v.status_reason for v in ans.intentions])
                assert all(v.status_reason == reason for v in ans.intentions), (reason, ans.intentions[0].status_reason)
                step()                                  # the good vehicles go on being predicted
        # ---- a late message (older than the newest, within reorder_allowance_s) is ordinary V2V timing:
        # its observations are put in place and its vehicles answered, not refused
        late = round((k - 1) * 0.1, 1) - 0.35
        ans, _ = s.send(array(BASE + late, good_vehicles(late)))
        assert all(v.status in (0, 1) for v in ans.intentions), [v.status_reason for v in ans.intentions]
        step()                                  # the good vehicles go on being predicted
        # ---- an empty message (between two normal ones) and bad lane map messages on the latched topic
        ans, _ = s.send(array(BASE + round(k * 0.1, 1) - 0.05, []))
        assert len(ans.intentions) == 0
        step()
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        map_pub = c.node.create_publisher(String, t["lane_map_topic"], latched)
        deadline = time.time() + 10
        while map_pub.get_subscription_count() == 0 and time.time() < deadline:
            c.spin(0.05)
        for text in ("format: [unclosed", '{"lanes": ' + "[" * 100_000 + "]" * 100_000 + "}",
                     '{"format": "driving_intention/lane_map", "version": 1, "lanes": [{"id": "a", '
                     '"left_bound": [[0, 0], [NaN, 0]], "right_bound": [[0, -3], [9, -3]]}]}'):
            map_pub.publish(String(data=text))
            c.spin(0.5)
            step()
        # ---- 10,000 vehicles in one message: the tracked ones (listed last) are still predicted, the new
        # ones up to max_vehicles = 2000 are taken in message order, the rest answered as invalid input
        tt = round(k * 0.1, 1)
        crowd = [vehicle(f"crowd{i}", (i % 600) + 1.0, lane_y(1 + (i // 600) % 8) + 0.3 * ((i // 4800) - 1))
                 for i in range(10_000 - 3)]
        ans, dt_big = s.send(array(BASE + tt, crowd + good_vehicles(tt)), timeout=60)
        k += 1
        got = by_id(ans)
        assert len(ans.intentions) == 10_000
        assert all(got[vid].status == 0 for vid in GOOD)
        beyond = [v for v in ans.intentions if v.status == 3]
        assert len(beyond) == 10_000 - 2000
        assert {v.status_reason for v in beyond} == {"beyond max_vehicles = 2000 vehicles in one message"}
        assert {v.id for v in beyond} == {f"crowd{i}" for i in range(1997, 10_000 - 3)}
        # later messages are answered without delay, the crowd is dropped 2 s (stamp time) later
        lat = [step()[1] for _ in range(25)]
        assert max(lat[5:]) < 0.5, lat
        print(f"10,000-vehicle message answered in {dt_big:.2f} s; next messages in {max(lat) * 1e3:.0f} ms at most")
        # ---- a final second of normal messages so the last diagnostics count everything
        for _ in range(11):
            step()
        c.spin(0.5)
        log = node.log()
        vals = diag_values(c)
        assert node.proc.poll() is None
        assert int(vals["tracked_vehicles"]) == 3            # the good ones; the crowd, jumper, far one evicted
        assert int(vals["late_observations"]) == 3           # the late message: put in place, not refused
        expected.update({
            "observation older than the vehicle's newest by more than reorder_allowance_s": 6,
            "stamp jumped backwards": 2,
            "duplicate observation (vehicle already seen at this stamp)": 6, "stamp jumped far into the future": 2,
            "stamp of zero (unset header stamp)": 2, "header stamp nanosec out of range (>= 1e9)": 2,
            "wrong frame_id": 2, "position jump (history restarted)": 1, "bad lane map message": 3,
            "beyond max_vehicles = 2000 vehicles in one message": 8000,
        })
        for reason, n in expected.items():
            assert int(vals.get(f"rejected: {reason}", -1)) == n, (reason, vals.get(f"rejected: {reason}"), vals)
            # logged once per cause, however often it happened; a refused lane map: each one (maps are rare)
            key = "wrong frame_id" if reason == "wrong frame_id" else reason
            text = "frame_id 'odom' is not the expected 'map'" if reason == "wrong frame_id" else key
            once = 3 if reason == "bad lane map message" else 1
            assert warnings_about(log, text) == once, (reason, warnings_about(log, text))
        assert int(vals["off_map"]) >= 2 and warnings_about(log, "not on any lane of the lane map") == 1
        assert "Traceback" not in log and "internal error" not in log and "ERROR" not in log
        c.close()


def test_wrong_message_type_on_the_input_topic_is_reported(ros):
    """DDS never delivers a message of another type; the node notices the publisher (2 s wall timer),
    warns once, counts it and shows it on /diagnostics even while no valid input arrives."""
    import uuid

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import String
    t = topics()
    with Predictor({**t, "input_qos": "reliable"}) as node:
        node.wait_ready()
        cli = rclpy.create_node("wrong_type_" + uuid.uuid4().hex[:6])
        diags = []
        cli.create_subscription(DiagnosticArray, t["diagnostics_topic"], diags.append, 10)
        pub = cli.create_publisher(String, t["input_topic"], 10)
        text = (f"sends std_msgs/msg/String on {t['input_topic']}, but this node expects "
                "driving_intention_msgs/msg/TrackedVehicleArray")
        deadline = time.time() + 20
        while time.time() < deadline and not (text in node.log() and diags):
            pub.publish(String(data="not a vehicle array"))
            rclpy.spin_once(cli, timeout_sec=0.1)
        assert text in node.log(), node.log()[-2000:]
        assert diags, "no diagnostics while only a wrongly typed publisher is present"
        n = len(diags)
        end = time.time() + 4.5                  # two more timer ticks: still one warning, still reported
        while time.time() < end:
            pub.publish(String(data="still not"))
            rclpy.spin_once(cli, timeout_sec=0.1)
        assert len(diags) > n
        st = diags[-1].status[0]
        vals = {kv.key: kv.value for kv in st.values}
        assert vals["rejected: publisher of wrong type std_msgs/msg/String"] == "1"
        assert vals["wrong_type_publishers"] == "1" and vals["answered"] == "0"
        assert st.level in (1, b"\x01") and "std_msgs/msg/String" in st.message
        assert warnings_about(node.log(), "std_msgs/msg/String") == 1
        assert node.proc.poll() is None
        cli.destroy_node()


def test_odometry_input_duplicates_and_bad_twists(ros):
    t = topics()
    with Predictor({**t, "input_type": "odometry", "input_qos": "reliable", "input_qos_depth": 100}) as node:
        node.wait_ready()
        c = Client(t, input_type="odometry")
        c.wait_matched()

        def odom(vid, s, x0, lane, speed=12.0):
            return odometry(vid, BASE + s, x0 + 12.0 * s, lane, speed)

        stamps = np.round(np.arange(0, 7.01, 0.1), 1)
        for i, s in enumerate(stamps):
            c.publish(odom("car1", s, 10.0, 2))
            if i % 10 == 5:
                c.publish(odom("car1", s, 500.0, 2))           # the same vehicle twice at one stamp
            c.publish(odom("car2", s, 30.0, 3, speed=NAN if i in (50, 51) else 12.0))
            c.spin(0.01)
        ans = c.wait_answers(len(stamps) - 1)
        assert len(ans) >= len(stamps) - 1, node.log()[-2000:]
        for a in ans:
            well_formed(a)
        got = {round(a.header.stamp.sec + a.header.stamp.nanosec * 1e-9 - BASE, 1): by_id(a) for a in ans}
        assert got[5.0]["car2"].status == 3 and got[5.0]["car2"].status_reason == "non-finite speed in the twist"
        assert got[5.0]["car1"].status == 0                     # the other vehicle of that cycle
        assert got[5.5]["car1"].status == 0 and got[6.5]["car1"].status == 0   # the first message of a cycle counts
        log = node.log()
        assert warnings_about(log, "duplicate observation (vehicle already seen at this stamp)") == 1
        assert warnings_about(log, "non-finite speed in the twist") == 1
        assert "Traceback" not in log
        c.close()


def test_sigkill_and_restart_mid_stream(ros):
    """The node is killed (SIGKILL) and restarted while the input goes on: subscribers never get a
    malformed answer, and the restarted node predicts again after 9 window steps (4 s of stamps)."""
    t = topics()
    # a deep reader history: at 5 x real time a node slowed down by a busy machine must not lose
    # input while it starts (that would be a QoS test, not a restart test)
    params = {**t, "input_qos": "reliable", "input_qos_depth": 1000}
    c = Client(t)
    sent: dict = {}                    # stamp (s, rounded) -> ids
    k = 0

    def pump(seconds):
        nonlocal k
        end = time.time() + seconds
        while time.time() < end:
            tt = round(k * 0.1, 1)
            msg = array(BASE + tt, good_vehicles(tt))
            sent[tt] = [v.id for v in msg.vehicles]
            c.publish(msg)
            k += 1
            c.spin(0.02)               # 5 x real time

    first = Predictor(params).start()
    first.wait_ready()
    c.wait_matched()
    pump(1.6)                          # 8 s of stamps: predictions are OK
    n_before = len(c.answers)
    assert n_before > 40 and all(v.status == 0 for v in c.answers[-1].intentions), first.log()[-2000:]
    kill_stamp = round((k - 1) * 0.1, 1)
    first.stop(sig=signal.SIGKILL)
    assert first.proc.returncode == -signal.SIGKILL
    pump(0.4)
    second = Predictor(params, domain_id=first.domain_id).start()
    try:
        deadline = time.time() + 30
        while "predictor ready" not in second.log() and time.time() < deadline:
            pump(0.1)
        assert "predictor ready" in second.log(), second.log()[-2000:]
        deadline = time.time() + 30
        while len(c.answers) == n_before and time.time() < deadline:
            pump(0.1)
        pump(1.6)                      # 8 more seconds of stamps
        c.spin(0.5)
        assert second.proc.poll() is None and "Traceback" not in second.log()
    finally:
        second.stop()
        second._dir.cleanup()
        first._dir.cleanup()
    stamps = [round(a.header.stamp.sec + a.header.stamp.nanosec * 1e-9 - BASE, 1) for a in c.answers]
    for s, a in zip(stamps, c.answers):
        assert s in sent                           # an answer to a message that was sent
        well_formed(a, sent[s])
    after = [(s, a) for s, a in zip(stamps, c.answers) if s > kill_stamp]
    assert after, "no answer from the restarted node"
    s0 = after[0][0]
    first_ok = min(s for s, a in after if a.intentions and all(v.status == 0 for v in a.intentions))
    recovery = round(first_ok - s0, 3)
    print(f"restart: first answer of the restarted node at +{s0 - kill_stamp:.1f} s of stamps after the kill, "
          f"OK again {recovery:.1f} s of stamps ({recovery / 0.5 + 1:.0f} window steps) after its first answer")
    assert recovery <= 4.0 + 1e-6             # the 9th window step
    # (the oldest step may lie up to max_extrapolation_s = 0.2 s before the first observation)
    assert all(v.status == 1 for s, a in after if s < s0 + 3.8 - 1e-6 for v in a.intentions)
    c.close()


def test_soak_command_short_run(tmp_path):
    """The soak harness end to end (the full hour is run by hand: `driving-intention soak --json ...`)."""
    import json
    import subprocess
    import sys
    out = tmp_path / "soak.json"
    r = subprocess.run([sys.executable, "-m", "driving_intention", "soak", "--json", str(out), "--messages", "400",
                        "--vehicles", "60", "--warmup", "100", "--sample-every", "20"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads(out.read_text())
    sm = res["summary"]
    assert sm["lost"] == 0 and sm["malformed_sampled_answers"] == 0 and sm["node_alive_at_end"]
    assert sm["tracked_minus_present_max"] <= 0 and 60 <= sm["tracked_max"] <= sm["present_max"]
    assert sm["sampled_answer_statuses"]["ok"] > 0 and all(sm["passed"].values())
    assert (tmp_path / "soak.png").stat().st_size > 10_000
    assert len(res["samples"]) >= 20


def test_internal_error_in_a_cycle_is_answered_logged_and_recovered(ros):
    """An exception nobody foresaw inside the prediction cycle: the message is still answered (as invalid,
    reason named), the error counted and logged once with its traceback, the windows restart, and the
    next message is handled normally (the node object in-process, its publisher replaced)."""
    from rclpy.parameter import Parameter

    from driving_intention.ros.node import PredictorNode
    t = topics()
    node = PredictorNode(parameter_overrides=[Parameter(k, value=v) for k, v in t.items()])
    published = []
    from driving_intention_msgs.msg import VehicleIntentionArray
    from rclpy.serialization import deserialize_message

    def keep(m):                   # the node publishes the answer's serialized bytes (ros/cdr_answer.py)
        published.append(deserialize_message(m, VehicleIntentionArray) if isinstance(m, bytes) else m)
    node.pub = type("Pub", (), {"publish": lambda self, m: keep(m)})()
    try:
        for k in range(45):
            node._on_array(array(BASE + k * 0.1, good_vehicles(k * 0.1)))
        assert all(v.status == 0 for v in published[-1].intentions)
        real = node.predictor.update

        def broken(*a, **kw):
            raise RuntimeError("simulated bug")
        node.predictor.update = broken
        node._on_array(array(BASE + 4.5, good_vehicles(4.5)))
        node._on_array(array(BASE + 4.6, good_vehicles(4.6)))
        node.predictor.update = real
        for k in range(47, 52):
            node._on_array(array(BASE + k * 0.1, good_vehicles(k * 0.1)))
        assert len(published) == 52                               # every message answered
        for m in published[45:47]:
            assert [v.status for v in m.intentions] == [3, 3, 3]
            assert m.intentions[0].status_reason == "internal error (RuntimeError); windows restarted"
        assert node.predictor.rejections["internal error RuntimeError"] == 2
        assert node.predictor.counters["restarts"] == 2 and "internal error RuntimeError" in node._warned
        after = published[-1].intentions                          # windows restarted: honest, not stale
        assert all(v.status == 1 and v.steps_observed == 1 for v in after), [v.status_reason for v in after]
    finally:
        node.destroy_node()


def test_malformed_serialized_messages_on_the_input_topic(ros):
    """Bytes that are no TrackedVehicleArray, published raw on the input topic: each is counted as an
    unreadable message and logged once; the node stays up and the next messages are answered."""
    from rclpy.serialization import serialize_message
    t = topics()
    with Predictor({**t, "input_qos": "reliable", "input_qos_depth": 100}) as node:
        node.wait_ready()
        c = Client(t)
        c.wait_matched()
        good = serialize_message(array(BASE, good_vehicles(0.0)))
        huge = bytearray(good)
        n_at = good.find(b"map\x00") + 4
        huge[n_at:n_at + 4] = (10 ** 9).to_bytes(4, "little")
        bad = [good[:len(good) // 2], good[:7], bytes(huge), b"\x00\x01\x00\x00" + b"\xff" * 40]
        for k, raw in enumerate(bad):
            c.pub.publish(raw)
            c.publish(array(BASE + 0.1 * (k + 1), good_vehicles(0.1 * (k + 1))), spin=0.2)
        for k in range(5, 16):
            c.publish(array(BASE + 0.1 * k, good_vehicles(0.1 * k)), spin=0.05)
        c.wait_answers(15)
        c.spin(1.0)
        assert len(c.answers) == 15, len(c.answers)           # every readable message answered, in order
        for a in c.answers:
            well_formed(a)
        vals = diag_values(c)
        assert int(vals["rejected: unreadable message"]) == len(bad), vals
        log = node.log()
        assert warnings_about(log, "unreadable message") == 1 and "Traceback" not in log
        assert node.proc.poll() is None
        c.close()
