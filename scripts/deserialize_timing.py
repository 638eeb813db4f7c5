#!/usr/bin/env python3
"""Where the time of one 200-vehicle message goes, step by step, in one process (no DDS):

    .venv/bin/python scripts/deserialize_timing.py

serialize (the publisher's rclpy), deserialize (rclpy's conversion to Python objects, what a
typed subscription does), convert (objects -> arrays), the node's own reader of the bytes
(ros/cdr.py, instead of the two before), the prediction update, the answer message built, its
serialization and a subscriber's deserialization of it. p50 / p99 over 60 messages after 60 of
warm-up.
"""
import time

from driving_intention_msgs.msg import TrackedVehicleArray, VehicleIntentionArray
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header

from driving_intention.cycle_profile import synthetic_messages as _messages
from driving_intention.lanes import LaneMap
from driving_intention.measure import percentile
from driving_intention.models import load_model
from driving_intention.online import OnlinePredictor, limit_blas_threads
from driving_intention.paths import config_file, default_model_path
from driving_intention.ros.cdr import decode_tracked_array
from driving_intention.ros.convert import answer_to_msg, tracked_array_to_batch

WARMUP = 60
limit_blas_threads(1)                                   # as the node does
op = OnlinePredictor(load_model(default_model_path()), LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml")))
times: dict = {}


def timed(key, k, fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    if k >= WARMUP:
        times.setdefault(key, []).append((time.perf_counter() - t0) * 1e3)
    return out


for k, m in enumerate(_messages(200, 2 * WARMUP)):
    raw = timed("ser_in", k, serialize_message, m)
    msg = timed("deser_in", k, deserialize_message, raw, TrackedVehicleArray)
    stamp, frame, batch = timed("convert", k, tracked_array_to_batch, msg)
    timed("cdr_reader", k, decode_tracked_array, raw)
    ans = timed("update", k, op.update, stamp, batch)
    out = timed("answer_msg", k, answer_to_msg, ans, Header(stamp=msg.header.stamp, frame_id="map"), "x")
    out_raw = timed("ser_out", k, serialize_message, out)
    timed("deser_out", k, deserialize_message, out_raw, VehicleIntentionArray)
print(len(raw), "bytes in,", len(out_raw), "bytes out")
for key, v in times.items():
    print(f"{key:12s} p50 {percentile(v, 50):.3f} ms  p99 {percentile(v, 99):.3f} ms")
