#!/usr/bin/env python3
"""Where the time of one 200-vehicle message goes, step by step, in one process (no DDS):

    .venv/bin/python scripts/deserialize_timing.py

serialize (the publisher's rclpy), deserialize (rclpy's conversion to Python objects, what a
typed subscription does), convert (objects -> arrays), the prediction update, the answer
message built, its serialization and a subscriber's deserialization of it; and the node's own
reader of the bytes (ros/cdr.py) for comparison. p50 / p99 over 60 messages after 60 of warm-up.
"""
import time, numpy as np
from rclpy.serialization import serialize_message, deserialize_message
from driving_intention_msgs.msg import TrackedVehicleArray, VehicleIntentionArray
from driving_intention.bench import _messages
from driving_intention.ros.convert import tracked_array_to_batch, answer_to_msg
from driving_intention.online import OnlinePredictor
from driving_intention.models import load_model
from driving_intention.paths import default_model_path, config_file
from driving_intention.lanes import LaneMap
from std_msgs.msg import Header
msgs = _messages(200, 120)
op = OnlinePredictor(load_model(default_model_path()), LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml")))
from driving_intention.ros.cdr import decode_tracked_array
T = {k: [] for k in ("ser_in", "deser_in", "convert", "cdr_reader", "update", "answer_msg", "ser_out", "deser_out")}
for k, m in enumerate(msgs):
    t0 = time.perf_counter(); b = serialize_message(m); t1 = time.perf_counter()
    m2 = deserialize_message(b, TrackedVehicleArray); t2 = time.perf_counter()
    stamp, frame, batch = tracked_array_to_batch(m2); t3 = time.perf_counter()
    c0 = time.perf_counter(); decode_tracked_array(b); c1 = time.perf_counter()
    t3 = time.perf_counter()
    ans = op.update(stamp, batch); t4 = time.perf_counter()
    out = answer_to_msg(ans, Header(stamp=m2.header.stamp, frame_id="map"), "x"); t5 = time.perf_counter()
    ob = serialize_message(out); t6 = time.perf_counter()
    deserialize_message(ob, VehicleIntentionArray); t7 = time.perf_counter()
    if k >= 60:
        T["cdr_reader"].append((c1 - c0) * 1e3)
        for key, a, c in (("ser_in", t0, t1), ("deser_in", t1, t2), ("convert", t2, t3), ("update", t3, t4),
                          ("answer_msg", t4, t5), ("ser_out", t5, t6), ("deser_out", t6, t7)):
            T[key].append((c - a) * 1e3)
print(len(b), "bytes in,", len(ob), "bytes out")
for k, v in T.items():
    print(f"{k:12s} p50 {np.percentile(v,50):.3f} ms  p99 {np.percentile(v,99):.3f} ms")
