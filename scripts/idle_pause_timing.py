#!/usr/bin/env python3
"""Does the node's callback run slower after an idle pause? (issue 13, stop 16)

Creates the predictor node (ros/node.py, default parameters) in this process and calls its input
callback directly with serialized 200-vehicle messages (the bytes a raw subscription hands over; no
executor, no DDS traffic), with a pause between calls: none, a sleep, or a busy-wait of the same
length. Prints the callback's wall time, its thread CPU time and the page faults per call.

    .venv/bin/python scripts/idle_pause_timing.py [--pause 0.1] [--busy] [--vehicles 200]

Loopback only (ros_env.apply: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, its own ROS_DOMAIN_ID)."""
from __future__ import annotations

import argparse
import gc
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pause", type=float, default=0.0, help="seconds between calls")
    ap.add_argument("--busy", action="store_true", help="busy-wait the pause instead of sleeping")
    ap.add_argument("--vehicles", type=int, default=200)
    ap.add_argument("--calls", type=int, default=300)
    a = ap.parse_args()
    from driving_intention import ros_env
    ros_env.apply()
    import rclpy
    from rclpy.serialization import serialize_message

    from driving_intention.cycle_profile import synthetic_messages
    from driving_intention.online import limit_blas_threads
    from driving_intention.ros.node import PredictorNode

    rclpy.init()
    limit_blas_threads(1)                     # as ros/spin.py does before spinning
    node = PredictorNode()
    gc.freeze()
    warm = 60
    msgs = [serialize_message(m) for m in synthetic_messages(a.vehicles, warm + a.calls)]
    wall, cpu, faults = [], [], []
    for k, raw in enumerate(msgs):
        if k >= warm and a.pause > 0:
            if a.busy:
                end = time.perf_counter() + a.pause
                while time.perf_counter() < end:
                    pass
            else:
                time.sleep(a.pause)
        r0 = resource.getrusage(resource.RUSAGE_THREAD)
        t0, c0 = time.perf_counter(), time.thread_time()
        node._on_array(raw)
        t1, c1 = time.perf_counter(), time.thread_time()
        r1 = resource.getrusage(resource.RUSAGE_THREAD)
        if k >= warm:
            wall.append((t1 - t0) * 1e3)
            cpu.append((c1 - c0) * 1e3)
            faults.append(r1.ru_minflt - r0.ru_minflt + r1.ru_majflt - r0.ru_majflt)
    node.destroy_node()
    rclpy.try_shutdown()
    how = "none" if a.pause <= 0 else f"{a.pause * 1e3:g} ms {'busy-wait' if a.busy else 'sleep'}"
    print(f"pause {how}: callback wall p50 {np.median(wall):.2f} ms p99 {np.percentile(wall, 99):.2f} ms, "
          f"thread CPU p50 {np.median(cpu):.2f} ms, page faults per call p50 {np.median(faults):g} "
          f"({len(wall)} calls of {a.vehicles} vehicles)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
