"""SIGINT / SIGTERM end the installed predictor executables within 1 s in every time mode, exit code 0,
the shutdown line logged; more signals during shutdown are harmless (issue 15)."""
from __future__ import annotations

import signal
import threading
import time

import pytest

from driving_intention.ros.launcher import RosProcess
from ros_util import topics

pytestmark = pytest.mark.ros


class ClockPublisher:
    """/clock advancing 10x real time from 1,000,000 s, published at 100 Hz from a thread (sim time with a clock)."""

    def __init__(self, ros):
        from rosgraph_msgs.msg import Clock
        self.node = ros.create_node("test_clock")
        self.pub = self.node.create_publisher(Clock, "/clock", 10)
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._Clock = Clock

    def _run(self):
        from driving_intention.ros.convert import sec_to_stamp
        t = 1_000_000.0
        while not self._stop.is_set():
            self.pub.publish(self._Clock(clock=sec_to_stamp(t)))
            t += 0.1
            time.sleep(0.01)

    def __enter__(self):
        self._t.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._t.join()
        self.node.destroy_node()


def _signal_and_time(proc: RosProcess, sigs) -> float:
    t0 = time.monotonic()
    for s in sigs:
        proc.proc.send_signal(s)
        time.sleep(0.03)
    proc.proc.wait(10)
    return time.monotonic() - t0


MODES = {"wall time": {}, "sim time, no /clock": {"use_sim_time": True}, "sim time with /clock": {"use_sim_time": True},
         "events executor, sim time, no /clock": {"use_sim_time": True, "executor": "events"}}


@pytest.mark.parametrize("mode", list(MODES))
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_ends_the_predictor_within_a_second(ros, mode, sig):
    p = RosProcess("predictor", {**topics(), **MODES[mode]})
    clock = ClockPublisher(ros) if mode.endswith("with /clock") else None
    try:
        if clock:
            clock.__enter__()
        p.start()
        p.wait_for("predictor ready")
        time.sleep(0.5)             # spinning (sim time: the clock is taken)
        took = _signal_and_time(p, [sig])
    finally:
        if clock:
            clock.__exit__()
        p.stop()
    log = p.log()
    assert p.proc.returncode == 0, log
    assert took < 1.0, f"{took:.2f} s"
    assert f"shutting down on {signal.Signals(sig).name}" in log and "Traceback" not in log


@pytest.mark.parametrize("exe,ready", [("predictor", "predictor ready"),
                                       ("predictor_lifecycle", "waiting for the configure transition")])
def test_repeated_signals_during_shutdown_are_harmless(ros, exe, ready):
    """launch's Ctrl-C: SIGINT from the process group and again forwarded, then perhaps SIGTERM."""
    p = RosProcess(exe, {**topics(), "use_sim_time": True})
    try:
        p.start()
        p.wait_for(ready)
        took = _signal_and_time(p, [signal.SIGINT, signal.SIGINT, signal.SIGTERM, signal.SIGINT])
    finally:
        p.stop()
    log = p.log()
    assert p.proc.returncode == 0, log
    assert took < 1.5, f"{took:.2f} s"
    assert "shutting down on SIGINT" in log
    assert "Traceback" not in log and "KeyboardInterrupt" not in log


def test_the_events_executor_answers_every_message(ros):
    """executor: events (rclpy.experimental.EventsExecutor) over DDS: one answer per input message."""
    import numpy as np

    from driving_intention.ros.convert import make_tracked_array
    from ros_util import Client
    t = topics()
    # a history deep enough for the whole burst: on a loaded machine a depth-10 history drops older
    # messages whatever the executor
    p = RosProcess("predictor", {**t, "executor": "events", "input_qos": "reliable", "input_qos_depth": 100})
    c = Client(t)
    try:
        p.start()
        p.wait_for("predictor ready")
        c.wait_matched(settle=0.3)
        n = 50
        for k in range(n):
            c.publish(make_tracked_array(4e6 + 0.1 * k, "map", ["a", "b"], np.array([10.0, 40.0]) + 1.5 * k,
                                         np.array([-5.49, -9.14]), np.zeros(2), np.full(2, 15.0), np.full(2, 4.5),
                                         np.full(2, 1.8)), spin=0.01)
        ans = c.wait_answers(n, timeout=40)
        assert len(ans) == n and all(v.status == 0 for v in ans[-1].intentions), p.log()[-2000:]
    finally:
        c.close()
        p.stop()
    assert p.proc.returncode == 0 and "Traceback" not in p.log()
