"""Feeds shaped like real trackers and V2X, through the installed predictor over real DDS (loopback,
this run's own domain id): other rates, jittered stamps, lost messages, de-synchronised V2V with
latency jitter, reordered bursts, vehicles that stop reporting (issue 16)."""
from __future__ import annotations

import numpy as np
import pytest

from driving_intention.ros.convert import make_tracked_array
from driving_intention.ros.launcher import Predictor
from ros_util import Client, by_id, ngsim_lane_y, odometry, probs, topics

pytestmark = pytest.mark.ros
BASE = 1_000_000.0
# five vehicles on the default lane map (NGSIM 12 ft lanes), straight, 20-60 m apart
CARS = {f"car{i}": (10.0 + 25.0 * i, 1 + i % 5, 12.0 + i) for i in range(5)}


def state(vid, t):
    x0, lane, sp = CARS[vid]
    return x0 + sp * t, ngsim_lane_y(lane), sp


def array_at(t, ids):
    rows = [state(v, t) for v in ids]
    n = len(ids)
    return make_tracked_array(BASE + t, "map", ids, [r[0] for r in rows], [r[1] for r in rows], np.zeros(n),
                              [r[2] for r in rows], np.full(n, 4.5), np.full(n, 1.8))


def stamp_of(a) -> float:
    return a.header.stamp.sec + a.header.stamp.nanosec * 1e-9 - BASE


def test_a_15_hz_jittered_lossy_array_feed_is_predicted(ros):
    """15 Hz, stamps +-15 ms, 10 % of the messages lost: every answer after the 4 s warm-up is OK."""
    rng = np.random.default_rng(7)
    t = topics()
    with Predictor({**t, "input_qos": "reliable", "input_qos_depth": 200}) as node:
        node.wait_ready()
        c = Client(t)
        c.wait_matched()
        stamps = np.arange(0, 8.0, 1 / 15) + rng.uniform(-0.015, 0.015, 120)
        sent = [s for s in stamps if rng.random() >= 0.10]
        for s in sent:
            c.publish(array_at(float(s), list(CARS)), spin=0.003)
        ans = c.wait_answers(len(sent), timeout=30)
        assert len(ans) == len(sent), node.log()[-2000:]
        late = [v for a in ans if stamp_of(a) >= 4.3 for v in a.intentions]
        ok = [v for v in late if v.status == 0]
        assert len(late) >= 5 * 40 and len(ok) / len(late) >= 0.95, {v.status_reason for v in late if v.status}
        for v in ok:
            assert probs(v).sum() == pytest.approx(1.0, abs=1e-5) and v.steps_observed + v.steps_interpolated == 9
            assert v.intention == 2                      # straight driving: keep
        c.close()


def _odometry_feed(rng, t_end, stop=None, latency_ms=80.0):
    """Each vehicle on its own clock phase at 10 Hz, arrival = stamp + 0..latency_ms: (arrival, vid, stamp)."""
    msgs = []
    for i, vid in enumerate(CARS):
        phase = rng.uniform(0, 0.1)
        for s in np.arange(phase, t_end, 0.1):
            if stop and vid == stop[0] and s > stop[1]:
                break
            msgs.append((s + rng.uniform(0, latency_ms / 1000), vid, float(s)))
    msgs.sort()
    return msgs


def test_b_de_synchronised_odometry_with_latency_jitter_is_predicted_on_the_node_cycle(ros):
    """V2V: every vehicle on its own phase, 0-80 ms of latency jitter (messages overtake each other):
    the node answers every 0.1 s of stamp time, all vehicles at the same instant, all OK after warm-up.
    A vehicle that stops sending is answered 'no state' and then dropped after stale_s."""
    rng = np.random.default_rng(3)
    t = topics()
    with Predictor({**t, "input_type": "odometry", "input_qos": "reliable", "input_qos_depth": 500,
                    "stale_s": 2.0}) as node:
        node.wait_ready()
        c = Client(t, input_type="odometry")
        c.wait_matched()
        msgs = _odometry_feed(rng, 10.0, stop=("car4", 6.0))
        for k, (_, vid, s) in enumerate(msgs):
            x, _, sp = state(vid, s)
            c.publish(odometry(vid, BASE + s, x, CARS[vid][1], sp))
            if k % 5 == 4:
                c.spin(0.002)
        c.spin(1.0)
        ans = list(c.answers)
        assert len(ans) >= 95, node.log()[-2000:]
        st = np.array([stamp_of(a) for a in ans])
        np.testing.assert_allclose(st, np.round(st, 1), atol=1e-6)            # cycles on the 0.1 s grid
        assert np.all(np.diff(st) > 0)
        for a in ans:
            for v in a.intentions:
                end = v.window_end.sec + v.window_end.nanosec * 1e-9 - BASE
                assert end == pytest.approx(stamp_of(a), abs=1e-6)            # every vehicle at the cycle time
        fed = [v for a in ans if 4.3 <= stamp_of(a) <= 9.5 for v in by_id(a).values()
               if v.id != "car4" or stamp_of(a) <= 6.0]
        ok = [v for v in fed if v.status == 0]
        assert len(fed) > 150 and len(ok) / len(fed) >= 0.95, {v.status_reason for v in fed if v.status}
        # car4 stopped at 6.0 s: 'no state at the window end' after max_extrapolation_s, gone after stale_s
        after = {round(stamp_of(a), 1): by_id(a).get("car4") for a in ans}
        assert after[6.5] is not None and after[6.5].status == 1 and "no state at the window end" in \
            after[6.5].status_reason
        assert all(v is None for s, v in after.items() if s >= 8.2), sorted(s for s, v in after.items() if v and s > 8)
        log = node.log()
        assert "older than the previous message" not in log and "Traceback" not in log
        c.close()


def test_c_a_reordered_burst_neither_crashes_nor_rejects_the_others(ros):
    """Array feed at 10 Hz; a burst of 5 messages arrives newest first (a late network path): they are
    put in place (counted as late observations), nobody is refused; then a message far too old for
    reorder_allowance_s is refused for its vehicles only, and the feed goes on being predicted."""
    t = topics()
    with Predictor({**t, "input_qos": "reliable", "input_qos_depth": 200}) as node:
        node.wait_ready()
        c = Client(t)
        c.wait_matched()
        order = [round(k * 0.1, 1) for k in range(50)]
        order += [5.4, 5.3, 5.2, 5.1, 5.0]                                      # the burst, reversed
        order += [round(k * 0.1, 1) for k in range(55, 60)]
        order += [5.25]                                                         # 0.65 s late: too old
        order += [round(k * 0.1, 1) for k in range(60, 70)]
        for s in order:
            c.publish(array_at(s, list(CARS)), spin=0.004)
        ans = c.wait_answers(len(order), timeout=30)
        assert len(ans) == len(order), node.log()[-2000:]
        for a, s in zip(ans, order):
            assert stamp_of(a) == pytest.approx(s, abs=1e-6)
            st = [v.status for v in a.intentions]
            if s == 5.25:
                # older than every vehicle's newest by more than reorder_allowance_s: refused, counted
                assert st == [3] * 5 and "reorder_allowance_s" in a.intentions[0].status_reason
            elif s >= 5.0:
                assert st == [0] * 5, (s, [v.status_reason for v in a.intentions])
        log = node.log()
        assert "late observation" in log and "Traceback" not in log
        c.close()
