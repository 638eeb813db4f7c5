"""The managed predictor (predictor_lifecycle) driven through its lifecycle_msgs services over real DDS:
configure / activate / deactivate / cleanup, a bad file failing configure (issue 15)."""
from __future__ import annotations

import signal
import time
import uuid

import numpy as np
import pytest
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState

from driving_intention.ros.convert import make_tracked_array
from driving_intention.ros.launcher import RosProcess
from ros_util import Client, by_id, call, topics

pytestmark = pytest.mark.ros
BASE = 2_000_000.0
UNCONFIGURED, INACTIVE, ACTIVE = State.PRIMARY_STATE_UNCONFIGURED, State.PRIMARY_STATE_INACTIVE, State.PRIMARY_STATE_ACTIVE


def managed(params: dict):
    name = "pred_" + uuid.uuid4().hex[:8]
    return RosProcess("predictor_lifecycle", params, extra_args=["-r", f"__node:={name}"]), "/" + name


def transition(node, target: str, tid: int) -> bool:
    return call(node, ChangeState, f"{target}/change_state",
                ChangeState.Request(transition=Transition(id=tid))).success


def state(node, target: str) -> int:
    return call(node, GetState, f"{target}/get_state", GetState.Request()).current_state.id


def frame(s: float):
    """One vehicle, A, in lane 2 at 15 m/s, at stamp BASE + s."""
    y = -(2 - 0.5) * 3.6576
    return make_tracked_array(BASE + s, "map", ["A"], np.array([10 + 15 * s]), np.array([y]), np.zeros(1),
                              np.array([15.0]), np.array([4.5]), np.array([1.8]))


def send(c: Client, stamps) -> None:
    for s in stamps:
        c.publish(frame(s), spin=0.004)


def wait_until(pred, timeout=10.0, c: Client | None = None):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if pred():
            return True
        if c is not None:
            c.spin(0.05)
        else:
            time.sleep(0.05)
    return False


def test_lifecycle_transitions_over_dds(ros):
    t = topics()
    proc, target = managed({**t, "input_qos": "reliable", "input_qos_depth": 100})
    c = Client(t)
    try:
        proc.start()
        proc.wait_for("waiting for the configure transition")
        assert state(c.node, target) == UNCONFIGURED
        assert c.pub.get_subscription_count() == 0

        assert transition(c.node, target, Transition.TRANSITION_CONFIGURE)
        assert state(c.node, target) == INACTIVE
        # inactive: the output publisher exists, but nothing is taken in or published
        assert wait_until(lambda: c.node.count_publishers(t["output_topic"]) > 0, c=c)
        assert c.pub.get_subscription_count() == 0
        send(c, [0.0, 0.1])
        c.spin(0.5)
        assert c.answers == []

        assert transition(c.node, target, Transition.TRANSITION_ACTIVATE)
        assert state(c.node, target) == ACTIVE
        c.wait_matched(settle=0.3)
        stamps = np.round(np.arange(0, 5.01, 0.1), 1)
        send(c, stamps)
        ans = c.wait_answers(len(stamps))
        assert len(ans) == len(stamps), proc.log()[-2000:]
        assert by_id(ans[-1])["A"].status == 0                      # 5 s of history: predicted

        assert transition(c.node, target, Transition.TRANSITION_DEACTIVATE)
        assert state(c.node, target) == INACTIVE
        assert wait_until(lambda: c.pub.get_subscription_count() == 0, c=c)
        send(c, [5.1, 5.2, 5.3])
        c.spin(0.5)
        assert len(c.answers) == len(stamps)                        # no output while inactive
        assert "windows kept" in proc.log()

        assert transition(c.node, target, Transition.TRANSITION_ACTIVATE)
        c.wait_matched(settle=0.3)
        send(c, [5.6])
        ans = c.wait_answers(len(stamps) + 1)
        assert by_id(ans[-1])["A"].status == 0                      # the window was kept: predicted at once

        assert transition(c.node, target, Transition.TRANSITION_DEACTIVATE)
        assert transition(c.node, target, Transition.TRANSITION_CLEANUP)
        assert state(c.node, target) == UNCONFIGURED
        assert wait_until(lambda: c.node.count_publishers(t["output_topic"]) == 0, c=c)

        assert transition(c.node, target, Transition.TRANSITION_CONFIGURE)
        assert transition(c.node, target, Transition.TRANSITION_ACTIVATE)
        c.wait_matched(settle=0.3)
        send(c, [5.7])
        ans = c.wait_answers(len(stamps) + 2)
        a = by_id(ans[-1])["A"]
        assert a.status == 1 and "1 of 9" in a.status_reason         # cleanup released the windows
        assert proc.proc.poll() is None
    finally:
        c.close()
        rc = proc.stop(sig=signal.SIGTERM)
    assert rc == 0, proc.log()[-2000:]
    assert "Traceback" not in proc.log()


@pytest.mark.parametrize("bad,expect", [
    ({"model_file": "/nonexistent/model.npz"}, "configure failed: cannot load the model"),
    ({"lane_map_file": "/nonexistent/lanes.yaml"}, "configure failed: cannot load the lane map"),
    ({"hysteresis": 2.0}, "configure failed: invalid parameter: hysteresis must be in [0, 1)"),
])
def test_a_bad_file_or_parameter_fails_configure_and_the_node_stays_up(ros, bad, expect):
    t = topics()
    proc, target = managed({**t, **bad})
    c = Client(t)
    try:
        proc.start()
        proc.wait_for("waiting for the configure transition")
        assert not transition(c.node, target, Transition.TRANSITION_CONFIGURE)
        assert state(c.node, target) == UNCONFIGURED
        assert expect in proc.log()
        assert not transition(c.node, target, Transition.TRANSITION_ACTIVATE)   # not from unconfigured
        assert proc.proc.poll() is None and state(c.node, target) == UNCONFIGURED
    finally:
        c.close()
        rc = proc.stop(sig=signal.SIGTERM)
    assert rc == 0 and "Traceback" not in proc.log(), proc.log()[-2000:]
