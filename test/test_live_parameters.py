"""`ros2 param set` on the running predictor over real DDS: live parameters applied from the next cycle,
bad values refused with the reason (the old value kept), read-only ones refused as such (issue 15)."""
from __future__ import annotations

import uuid

import numpy as np
import pytest

from driving_intention.ros.convert import make_tracked_array
from driving_intention.ros.launcher import RosProcess
from driving_intention.online import STATUS_INVALID_INPUT, STATUS_OK
from driving_intention.ros.parameters import LIVE, PARAMETERS, READ_ONLY
from ros_util import Client, by_id, get_parameters, probs, set_parameters, topics

pytestmark = pytest.mark.ros
BASE = 3_000_000.0


def frame(s: float, n: int = 2):
    """n vehicles in lanes 2, 3, ... at 15 m/s, at stamp BASE + s."""
    ids = [f"V{i}" for i in range(n)]
    y = np.array([-(2 + i - 0.5) * 3.6576 for i in range(n)])
    return make_tracked_array(BASE + s, "map", ids, 10 + 15 * s + 30 * np.arange(n), y, np.zeros(n),
                              np.full(n, 15.0), np.full(n, 4.5), np.full(n, 1.8))


def test_every_parameter_is_live_or_read_only():
    assert set(LIVE) | READ_ONLY == set(PARAMETERS) and not set(LIVE) & READ_ONLY
    for k in ("hysteresis", "log_prior", "publish_markers", "marker_period_s", "diagnostics_period_s", "max_vehicles",
              "stale_s", "max_gap_s", "output_rate_hz", "input_latency_s", "ood_warn_share"):
        assert k in LIVE
    for k in ("model_file", "input_topic", "output_topic", "window_steps", "step_s"):
        assert k in READ_ONLY


def test_ros2_param_set_over_dds(ros):
    t = topics()
    name = "pred_" + uuid.uuid4().hex[:8]
    target = "/" + name
    proc = RosProcess("predictor", {**t, "input_qos": "reliable", "input_qos_depth": 100},
                      extra_args=["-r", f"__node:={name}"])
    c = Client(t)
    try:
        proc.start()
        proc.wait_for("predictor ready")
        c.wait_matched(settle=0.3)
        stamps = [round(0.1 * i, 1) for i in range(51)]
        for s in stamps:
            c.publish(frame(s), spin=0.004)
        ans = c.wait_answers(len(stamps))
        before = by_id(ans[-1])
        assert all(v.status == 0 and v.intention == 2 for v in before.values())     # keep

        # a live parameter: the class prior shifted to 'left' -> the next cycle says left
        r = set_parameters(c.node, target, {"log_prior": [40.0, 0.0, 0.0]})
        assert r[0].successful, r[0].reason
        c.publish(frame(5.1))
        after = by_id(c.wait_answers(len(stamps) + 1)[-1])
        assert all(v.status == 0 and v.intention == 0 and probs(v)[0] > 0.99 for v in after.values())
        assert get_parameters(c.node, target, ["log_prior"])["log_prior"] == [40.0, 0.0, 0.0]
        r = set_parameters(c.node, target, {"log_prior": [0.0, 0.0, 0.0]})
        assert r[0].successful

        # predicted paths: on by default, switched off from the next cycle
        assert all(len(v.paths) == 3 for v in after.values())       # lanes 2 and 3: both neighbours
        assert set_parameters(c.node, target, {"publish_paths": False, "path_horizon_s": 3.0})[0].successful
        c.publish(frame(5.15))
        nop = by_id(c.wait_answers(len(stamps) + 2)[-1])
        assert all(v.status == 0 and v.paths == [] for v in nop.values())
        assert set_parameters(c.node, target, {"publish_paths": True})[0].successful
        c.publish(frame(5.18))
        short = by_id(c.wait_answers(len(stamps) + 3)[-1])
        assert all(len(p.poses) == 6 for v in short.values() for p in v.paths)   # 3.0 s / 0.5 s
        stamps = stamps + [5.15, 5.18]

        # max_vehicles 1: the second vehicle is answered as invalid input from the next cycle
        assert set_parameters(c.node, target, {"max_vehicles": 1})[0].successful
        c.publish(frame(5.2))
        one = by_id(c.wait_answers(len(stamps) + 2)[-1])
        assert sorted(v.status for v in one.values()) == [STATUS_OK, STATUS_INVALID_INPUT]
        assert any("beyond max_vehicles = 1" in v.status_reason for v in one.values())

        # bad values: refused with the reason, the old value kept
        for values, reason in [({"hysteresis": 1.5}, "hysteresis must be in [0, 1)"),
                               ({"max_vehicles": "many"}, "max_vehicles must be an integer"),
                               ({"max_extrapolation_s": 0.7}, "max_extrapolation_s (0.7) must be below step_s"),
                               ({"output_rate_hz": 1000.0}, "output_rate_hz must be in [0.1, 100]"),
                               ({"log_prior": [1.0, 2.0]}, "log_prior must be a list of 3 numbers")]:
            r = set_parameters(c.node, target, values)
            assert not r[0].successful and reason in r[0].reason, (values, r[0].reason)
            k = next(iter(values))
            assert get_parameters(c.node, target, [k])[k] == PARAMETERS[k][0] or k == "max_vehicles"
        assert get_parameters(c.node, target, ["max_vehicles"])["max_vehicles"] == 1

        # read-only parameters: refused, and the refusal says so
        for values in ({"model_file": "other.npz"}, {"window_steps": 5}, {"input_topic": "x"}):
            r = set_parameters(c.node, target, values)
            assert not r[0].successful and "read-only" in r[0].reason, r[0].reason

        # publish_markers off: the marker publisher goes away
        assert c.node.count_publishers(t["markers_topic"]) == 1
        assert set_parameters(c.node, target, {"publish_markers": False})[0].successful
        c.spin(1.0)
        assert c.node.count_publishers(t["markers_topic"]) == 0
        assert proc.proc.poll() is None
        assert "parameter change refused: hysteresis must be in [0, 1), got 1.5" in proc.log()
        assert "parameters set (from the next cycle): max_vehicles = 1" in proc.log()
    finally:
        c.close()
        rc = proc.stop()
    assert rc == 0 and "Traceback" not in proc.log(), proc.log()[-3000:]
