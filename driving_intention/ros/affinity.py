"""The node's ``cpu_affinity`` parameter: the prediction thread on cores of its own, the middleware's threads
on the others (Linux).

The node's cycle runs in the thread that spins the executor. The process's other threads are those of the
middleware (Fast DDS's receive, event and discovery threads, rclpy's): while they take a 140 kB input in and
send a 370 kB answer out on the same core, they evict the cycle's code and data from that core's caches.
``cpu_affinity: "1"`` pins the spinning thread to core 1 and moves every other thread of the process to the
cores the process may use minus core 1 (left where it is if none remains); threads the middleware starts
later are moved when the node next looks (every 2 s). On the 2-core VM of docs/performance.md, with the events
executor, this kept the end-to-end p99 at 200 vehicles at 7.6-9.5 ms in six runs against 9.0-13.1 ms unpinned
(`scripts/e2e_alternating.py`; `driving-intention bench --only e2e` runs `e2e_pinned` next to the unpinned ones).

The text is the core list of ``taskset -c``: "1", "0,2", "2-3", "0-1,4"; "" = not pinned.
"""
from __future__ import annotations

import os
import threading


class AffinityError(ValueError):
    pass


def parse_cores(text: str) -> frozenset:
    """A core list ("1", "0,2", "2-3", "0-1,4") as a set of core numbers; "" = the empty set. AffinityError
    for anything else (a range backwards, a negative or non-integer core)."""
    cores: set = set()
    text = str(text).strip()
    if not text:
        return frozenset()
    for part in text.split(","):
        a, sep, b = part.strip().partition("-")
        try:
            lo, hi = int(a), int(b) if sep else int(a)
        except ValueError:
            raise AffinityError(f"{text!r} is not a core list like \"1\", \"0,2\" or \"2-3\"") from None
        if lo < 0 or hi < lo or hi > 4095:
            raise AffinityError(f"{text!r}: core range {part.strip()!r} is not 0 <= first <= last < 4096")
        cores.update(range(lo, hi + 1))
    return frozenset(cores)


def supported() -> bool:
    return hasattr(os, "sched_setaffinity") and os.path.isdir("/proc/self/task")


def check_cores(text: str) -> frozenset:
    """parse_cores, and every core among those this process may run on (AffinityError says which not)."""
    cores = parse_cores(text)
    if cores and supported():
        allowed = os.sched_getaffinity(0)
        if not cores <= allowed:
            raise AffinityError(f"{text!r}: core(s) {sorted(cores - allowed)} are not among this process's cores "
                                f"{sorted(allowed)}")
    return cores


def thread_ids() -> list[int]:
    """The native ids of this process's threads."""
    return [int(name) for name in os.listdir("/proc/self/task")]


def set_cores(tid: int, cores) -> bool:
    """Thread ``tid`` on ``cores``; False when it ended meanwhile or may not be moved."""
    try:
        os.sched_setaffinity(tid, cores)
    except (ProcessLookupError, PermissionError):
        return False
    return True


def move_all(cores) -> None:
    """Every thread of this process (and so the threads they start) on ``cores``."""
    for tid in thread_ids():
        set_cores(tid, cores)


class ThreadPinning:
    """Pins the calling thread (the one that spins the executor) to ``cores`` and the process's other threads to
    the remaining allowed cores; `apply` again moves threads started since."""

    def __init__(self, cores: frozenset):
        self.cores = frozenset(cores)
        self.main = threading.get_native_id()
        allowed = os.sched_getaffinity(0)
        self.rest = frozenset(allowed - self.cores)
        self._seen: set = set()

    def apply(self) -> int:
        """Pin the threads not seen before; returns how many were moved (threads that end meanwhile are skipped)."""
        moved = 0
        for tid in thread_ids():
            if tid in self._seen:
                continue
            if tid != self.main and not self.rest:       # no core left for it: left where it is
                self._seen.add(tid)
                continue
            if set_cores(tid, self.cores if tid == self.main else self.rest):
                self._seen.add(tid)
                moved += 1
        return moved

    def describe(self) -> str:
        rest = f"its other {len(self._seen) - 1} thread(s) on core(s) {_cores(self.rest)}" if self.rest else \
            "no core left for its other threads (left where they are)"
        return f"prediction thread pinned to core(s) {_cores(self.cores)}, {rest}"


def _cores(cores) -> str:
    return ",".join(str(c) for c in sorted(cores))
