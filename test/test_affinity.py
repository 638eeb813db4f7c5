"""cpu_affinity (ros/affinity.py): core lists parsed as taskset -c writes them, cores the process may not use
refused, and the node's threads where the parameter puts them -- the thread that spins the executor (the
cycle) on its cores, the middleware's threads on the others -- checked in the running predictor's
/proc/<pid>/task/*/status over real DDS."""
from __future__ import annotations

import os
import threading
from pathlib import Path

import pytest

from driving_intention.ros.affinity import AffinityError, ThreadPinning, check_cores, parse_cores, supported


@pytest.mark.parametrize("text, cores", [("", set()), ("1", {1}), (" 0,2 ", {0, 2}), ("2-3", {2, 3}),
                                         ("0-1,4", {0, 1, 4}), ("3,3", {3})])
def test_core_lists(text, cores):
    assert parse_cores(text) == cores


@pytest.mark.parametrize("text", ["one", "1-", "-1", "3-1", "1,,2", "1.5", "5000"])
def test_bad_core_lists_raise(text):
    with pytest.raises(AffinityError):
        parse_cores(text)


def _allowed_list(tid_status: Path) -> set:
    for line in tid_status.read_text().splitlines():
        if line.startswith("Cpus_allowed_list:"):
            return parse_cores(line.split(":", 1)[1])
    raise AssertionError(f"no Cpus_allowed_list in {tid_status}")


needs_two = pytest.mark.skipif(not supported() or len(os.sched_getaffinity(0)) < 2,
                               reason="needs Linux thread affinity and at least 2 cores")


@needs_two
def test_cores_outside_the_process_are_refused():
    allowed = os.sched_getaffinity(0)
    with pytest.raises(AffinityError, match="not among this process's cores"):
        check_cores(str(max(allowed) + 1))
    assert check_cores(str(min(allowed))) == {min(allowed)}


@needs_two
def test_pinning_puts_this_thread_on_its_cores_and_the_others_on_the_rest():
    allowed = os.sched_getaffinity(0)
    core = max(allowed)
    stop = threading.Event()
    started = threading.Event()
    tid = {}

    def other():
        tid["other"] = threading.get_native_id()
        started.set()
        stop.wait(10)

    t = threading.Thread(target=other)
    t.start()
    started.wait(5)
    try:
        pin = ThreadPinning(frozenset({core}))
        assert pin.apply() >= 2
        assert os.sched_getaffinity(threading.get_native_id()) == {core}
        assert os.sched_getaffinity(tid["other"]) == allowed - {core}
        assert pin.apply() == 0                                    # nothing new to move
        assert "pinned to core(s)" in pin.describe()
    finally:
        stop.set()
        t.join()
        for name in os.listdir("/proc/self/task"):
            try:
                os.sched_setaffinity(int(name), allowed)
            except ProcessLookupError:
                pass


@needs_two
@pytest.mark.ros
def test_the_running_node_pins_its_cycle_thread(ros):
    from driving_intention.ros.launcher import Predictor
    from ros_util import topics
    allowed = os.sched_getaffinity(0)
    core = max(allowed)
    with Predictor({**topics(), "cpu_affinity": str(core)}) as p:
        p.wait_ready()
        assert f"cpu_affinity: prediction thread pinned to core(s) {core}" in p.log()
        tasks = Path(f"/proc/{p.proc.pid}/task")
        main = _allowed_list(tasks / str(p.proc.pid) / "status")
        others = [_allowed_list(d / "status") for d in tasks.iterdir() if d.name != str(p.proc.pid)]
    assert main == {core}
    assert others and all(c == allowed - {core} for c in others), others
