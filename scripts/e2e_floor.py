#!/usr/bin/env python3
"""The floor under the end-to-end latency (issue 13): the bench's end-to-end run with the predictor
replaced by an *echo* node that does no work -- it takes each input message's bytes (raw subscription,
as the predictor does) and publishes an answer of the predictor's size at once, the input's header
stamp copied in. What remains is rclpy + Fast DDS of the two hops, and the Python executors on both
sides, on this machine. Same client as `bench --only e2e`: 200-vehicle messages serialized beforehand,
published at 10 Hz, the answer timed when its bytes arrive at a raw subscription.

    .venv/bin/python scripts/e2e_floor.py [--seconds 20] [--vehicles 200] [--json docs/bench/e2e_floor.json]

Loopback only: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and its own ROS_DOMAIN_ID (ros_env.apply), in
both processes."""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def echo(in_topic: str, out_topic: str, size: int, ready, domain: int) -> None:
    from driving_intention import ros_env
    ros_env.apply(domain)                        # a fresh process: the loopback environment, the same domain
    import rclpy
    from driving_intention_msgs.msg import TrackedVehicleArray, VehicleIntentionArray
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    rclpy.init()
    node = rclpy.create_node("e2e_floor_echo")
    rel = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
    pub = node.create_publisher(VehicleIntentionArray, out_topic, rel)
    body = bytearray(size)                       # an answer-sized payload; bytes 4..12 get the stamp
    body[0:4] = b"\x00\x01\x00\x00"

    def on_input(raw):
        body[4:12] = raw[4:12]                   # the input's header stamp (sec, nanosec)
        pub.publish(bytes(body))

    node.create_subscription(TrackedVehicleArray, in_topic, on_input, rel, raw=True)
    from rclpy.executors import SingleThreadedExecutor    # the predictor's default executor
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    ready.set()
    ex.spin()


def run(size: int, seconds: float, n: int, domain: int, tag: int, rate_hz: float = 10.0) -> dict:
    import rclpy
    from rclpy.serialization import serialize_message

    from driving_intention.bench import e2e_client
    from driving_intention.cycle_profile import synthetic_messages

    count = int(seconds * rate_hz)
    ns = f"/floor{mp.current_process().pid}_{tag}"
    ctx = mp.get_context("spawn")              # a fresh interpreter: no rclpy state inherited
    ready = ctx.Event()
    proc = ctx.Process(target=echo, args=(f"{ns}/in", f"{ns}/out", size, ready, domain), daemon=True)
    proc.start()
    try:                                       # the echo spins until killed: killed whatever happens here
        ready.wait(30)
        msgs = [(m.header.stamp.sec, m.header.stamp.nanosec, serialize_message(m))
                for m in synthetic_messages(n, count, seed=3)]
        cli = rclpy.create_node(f"e2e_floor_client_{tag}")
        lat: list = []
        n_sent = e2e_client(cli, f"{ns}/in", f"{ns}/out", msgs, rate_hz, lat)     # the bench's client
        cli.destroy_node()
    finally:
        proc.kill()
        proc.join(5)
    a = np.asarray(lat[int(rate_hz):])                # the first second is warm-up
    return {"answer_bytes": size, "executor": "single_threaded", "vehicles": n, "input_bytes": len(msgs[0][2]),
            "sent": n_sent, "answered": len(lat),
            "p50_ms": round(float(np.percentile(a, 50)), 3), "p99_ms": round(float(np.percentile(a, 99)), 3),
            "max_ms": round(float(a.max()), 3)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--vehicles", type=int, default=200)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--sizes", nargs="+", type=int, default=[17_000, 370_000],
                    help="answer bytes (the predictor's at 200 vehicles: about 17 kB without paths, 370 kB with)")
    a = ap.parse_args()
    from driving_intention import ros_env
    from driving_intention.bench import machine
    domain = ros_env.apply()
    import rclpy
    rclpy.init()
    rows = []
    for size in a.sizes:
        for _ in range(2):                      # twice: how much one run's figures move
            r = run(size, a.seconds, a.vehicles, domain, tag=len(rows))
            rows.append(r)
            print(f"echo  answer {size / 1000:5.0f} kB  p50 {r['p50_ms']:6.2f} ms  p99 {r['p99_ms']:6.2f} ms"
                  f"  max {r['max_ms']:6.2f} ms  ({r['answered']}/{r['sent']} answered)", flush=True)
    rclpy.try_shutdown()
    if a.json:
        a.json.write_text(json.dumps({"machine": machine(), "seconds": a.seconds, "rows": rows}, indent=1) + "\n")
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
