"""The ROS 2 node ``predictor``: tracked vehicles in, lane-change intentions out.

A thin shell around online.OnlinePredictor: it reads its parameters (config/predictor.yaml),
loads the model and lane map, subscribes to the input topic, and for every input message runs one
prediction cycle and publishes one VehicleIntentionArray with the input's stamp. It also publishes
RViz markers and diagnostics. All timing decisions come from message stamps; wall-clock timers
only drive the check for wrongly typed publishers on the input topic (which also publishes the
diagnostics while such a publisher is present and no input arrives).

Robustness: a bad vehicle or message is answered (STATUS_INVALID_INPUT with a reason), counted in
the diagnostics ("rejected: <cause>") and logged once per cause, never per message. Parameters are
checked at start-up (types included); a bad one ends the process with exit code 2 and one line
saying which parameter is wrong and why. An unexpected error inside a cycle is logged (with its
traceback, once per kind), answered, and all windows restart (the state is no longer trusted).
"""
from __future__ import annotations

import gc
import math
import signal
import sys
import time
import traceback
from collections import deque

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from driving_intention_msgs.msg import TrackedVehicleArray, VehicleIntentionArray
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data)
from std_msgs.msg import Header, String
from visualization_msgs.msg import MarkerArray

from .. import ros_env
from ..lanes import LaneMap, LaneMapError
from ..models import ModelError, load_model
from ..models.input_ranges import data_names
from ..online import STATUS_OFF_MAP, Batch, ConfigError, OnlineConfig, OnlinePredictor, limit_blas_threads
from ..paths import default_model_path, resolve
from . import cdr, convert

INPUT_TYPES = {"tracked_vehicles": "driving_intention_msgs/msg/TrackedVehicleArray",
               "odometry": "nav_msgs/msg/Odometry"}

# name: (default, description)
PARAMETERS = {
    "model_file": ("", "model file (.npz); empty = the bundled default config/models/default.npz"),
    "lane_map_file": ("lanes/us101_ngsim_12ft.yaml", "lane map (YAML/JSON), absolute or relative to config/"),
    "input_type": ("tracked_vehicles", "tracked_vehicles (TrackedVehicleArray) or odometry (nav_msgs/Odometry)"),
    "input_topic": ("tracked_vehicles", "topic of TrackedVehicleArray input"),
    "odometry_topic": ("v2v/odometry", "topic of Odometry input (one vehicle per message, child_frame_id = id)"),
    "output_topic": ("vehicle_intentions", "topic of the VehicleIntentionArray output"),
    "lane_map_topic": ("lane_map", "latched std_msgs/String with a lane map (YAML/JSON); a new map replaces the "
                                   "current one and restarts all windows; empty = no subscription"),
    "markers_topic": ("vehicle_intentions/markers", "topic of the MarkerArray for RViz"),
    "diagnostics_topic": ("/diagnostics", "topic of the DiagnosticArray"),
    "input_qos": ("sensor_data", "sensor_data (best effort, depth 5) or reliable (reliable, keep last depth)"),
    "input_qos_depth": (10, "history depth of the reliable input QoS"),
    "frame_id": ("map", "frame the input poses must be in (the lane map's frame)"),
    "step_s": (0.5, "window step [s] (the models are trained on 0.5)"),
    "window_steps": (9, "window length T (the models are trained on 9)"),
    "smooth_s": (0.5, "state smoothing window [s] (must match the model's training)"),
    "stale_s": (2.0, "a vehicle unseen this long (by stamps) is dropped [s]"),
    "min_covered_steps": (9, "covered window steps (the newest among them) needed before a vehicle is predicted"),
    "max_gap_s": (1.0, "a window step between observations at most this far apart is interpolated; longer gaps "
                       "are missing steps [s]"),
    "max_extrapolation_s": (0.2, "the newest window step may lie this far after a vehicle's newest observation [s]"),
    "reorder_allowance_s": (0.5, "an observation older than its vehicle's newest by at most this is put in place; "
                                 "older ones are refused and counted [s]"),
    "grid_s": (0.1, "window steps sit on multiples of this (a divisor of step_s); an answer's window ends at the "
                    "multiple nearest to its cycle time [s]"),
    "log_prior": ([0.0, 0.0, 0.0], "added to the class log-odds (left, right, keep) of the trained decision; all "
                                   "zeros = as trained"),
    "hysteresis": (0.0, "keep the previous intention unless another is more probable by this margin"),
    "max_vehicles": (2000, "at most this many vehicles of one message are predicted (tracked ones first); the "
                           "others are answered as invalid input"),
    "odometry_length": (4.5, "vehicle length assumed for Odometry input [m]"),
    "odometry_width": (1.8, "vehicle width assumed for Odometry input [m]"),
    "output_rate_hz": (10.0, "Odometry input: cycles per second of stamp time; each answers every tracked vehicle"),
    "input_latency_s": (0.1, "Odometry input: a cycle's time is the newest stamp seen minus this (messages may "
                             "arrive this late and still be interpolated) [s]"),
    "publish_markers": (True, "publish the MarkerArray"),
    "marker_period_s": (0.5, "at most one MarkerArray per this much stamp time [s]"),
    "diagnostics_period_s": (1.0, "one DiagnosticArray per this much stamp time [s]"),
    "ood_window_s": (10.0, "the share of answered vehicles whose input lies outside the model's training ranges "
                           "is counted over this much stamp time [s]"),
    "ood_warn_share": (0.2, "a feature outside its training range for at least this share of the answers: "
                            "a warning (once per feature and side) and diagnostics level WARN"),
    "ood_min_answers": (50, "... once that window holds at least this many vehicle answers"),
}


# parameters of earlier versions: what took their place (a warning at start-up says so)
RENAMED = {
    "min_observed_steps": "window steps are resampled from each vehicle's observations now; set min_covered_steps",
    "time_tolerance_s": "window steps are resampled from each vehicle's observations now (max_gap_s, "
                        "max_extrapolation_s)",
    "odometry_sync_tolerance_s": "Odometry input is answered on a cycle of its own now (output_rate_hz, "
                                 "input_latency_s)",
}


class StartupError(Exception):
    pass


def _typed(name: str, value, default):
    """A parameter's value checked against the type of its default (an integer is a valid double)."""
    def bad(kind):
        raise StartupError(f"parameter {name} must be {kind}, got {value!r} ({type(value).__name__})")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            bad("true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            bad("an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            bad("a number")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            bad("a string")
        return value
    if isinstance(default, list):
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            bad("a list of numbers")
        items = list(value)
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
            bad("a list of numbers")
        return [float(v) for v in items]
    return value


def _qos(name: str, depth: int) -> QoSProfile:
    if name == "sensor_data":
        return qos_profile_sensor_data
    if name == "reliable":
        return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                          history=HistoryPolicy.KEEP_LAST, depth=depth)
    raise StartupError(f"input_qos must be sensor_data or reliable, got {name!r}")


class PredictorNode(Node):
    def __init__(self, **kwargs):
        super().__init__("driving_intention_predictor", **kwargs)
        p = {}
        for name, (default, desc) in PARAMETERS.items():
            # dynamic typing: a value of the wrong type reaches _typed, which says what is expected
            # (rclpy's own check would end the process with a traceback)
            self.declare_parameter(name, default, ParameterDescriptor(description=desc, dynamic_typing=True))
            p[name] = _typed(name, self.get_parameter(name).value, default)
        overrides = getattr(self, "_parameter_overrides", None) or {}
        for old, new in RENAMED.items():
            if old in overrides:
                self.get_logger().warning(f"parameter {old} is no longer used: {new}")
        unknown = sorted(k for k in overrides if k not in PARAMETERS and k != "use_sim_time" and k not in RENAMED
                         and not k.startswith("qos_overrides."))
        if unknown:
            self.get_logger().warning(f"unknown parameter(s) {unknown} ignored (misspelt? the parameters are "
                                      f"those of config/predictor.yaml)")
        self.map_sub = None
        self.params = p
        self._setup(p)

    # ------------------------------------------------------------------ start-up
    def _setup(self, p: dict) -> None:
        for k in ("input_type", "input_topic", "odometry_topic", "output_topic", "frame_id", "input_qos"):
            if not isinstance(p[k], str) or (p[k] == "" and k != "frame_id"):
                raise StartupError(f"parameter {k} must be a non-empty string, got {p[k]!r}")
        if p["input_type"] not in INPUT_TYPES:
            raise StartupError(f"parameter input_type must be one of {sorted(INPUT_TYPES)}, got {p['input_type']!r}")
        model_path = resolve(p["model_file"]) if p["model_file"] else default_model_path()
        try:
            self.model = load_model(model_path)
        except ModelError as exc:
            raise StartupError(f"cannot load the model: {exc}") from None
        lane_path = resolve(p["lane_map_file"])
        try:
            self.lane_map = LaneMap.load(lane_path)
        except LaneMapError as exc:
            raise StartupError(f"cannot load the lane map: {exc}") from None
        if p["frame_id"] and self.lane_map.frame_id != p["frame_id"]:
            raise StartupError(f"parameter frame_id {p['frame_id']!r} differs from the lane map's frame "
                               f"{self.lane_map.frame_id!r} ({lane_path})")
        lp = p["log_prior"]
        if not isinstance(lp, (list, tuple)) or len(lp) != 3:
            raise StartupError(f"parameter log_prior must be a list of 3 numbers, got {lp!r}")
        try:
            cfg = OnlineConfig(
                step_s=float(p["step_s"]), window_steps=int(p["window_steps"]), smooth_s=float(p["smooth_s"]),
                stale_s=float(p["stale_s"]), min_covered_steps=int(p["min_covered_steps"]),
                max_gap_s=float(p["max_gap_s"]), max_extrapolation_s=float(p["max_extrapolation_s"]),
                reorder_allowance_s=float(p["reorder_allowance_s"]), grid_s=float(p["grid_s"]),
                hysteresis=float(p["hysteresis"]),
                log_prior=None if all(float(v) == 0.0 for v in lp) else [float(v) for v in lp],
                max_vehicles=int(p["max_vehicles"]), ood_window_s=float(p["ood_window_s"]),
                ood_warn_share=float(p["ood_warn_share"]), ood_min_answers=int(p["ood_min_answers"]))
            self.predictor = OnlinePredictor(self.model, self.lane_map, cfg)
        except (ConfigError, TypeError, ValueError) as exc:
            raise StartupError(f"invalid parameter: {exc}") from None
        for k in ("marker_period_s", "diagnostics_period_s", "odometry_length", "odometry_width",
                  "output_rate_hz", "input_latency_s"):
            v = p[k]
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
                raise StartupError(f"parameter {k} must be a non-negative number, got {v!r}")
        if p["odometry_length"] <= 0 or p["odometry_width"] <= 0:
            raise StartupError("parameters odometry_length / odometry_width must be positive")
        if not 0.1 <= p["output_rate_hz"] <= 100:
            raise StartupError(f"parameter output_rate_hz must be in [0.1, 100], got {p['output_rate_hz']!r}")
        if p["input_latency_s"] > 5.0:
            raise StartupError(f"parameter input_latency_s must be at most 5 s, got {p['input_latency_s']!r}")
        self.model_id = self.model.model_id()
        if p["input_qos_depth"] < 1:
            raise StartupError(f"parameter input_qos_depth must be a positive integer, got {p['input_qos_depth']!r}")
        for k in ("markers_topic", "diagnostics_topic"):
            if p[k] == "":
                raise StartupError(f"parameter {k} must be a non-empty string")
        qos = _qos(p["input_qos"], int(p["input_qos_depth"]))
        out_qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=50)

        def make(param, fn, *args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except Exception as exc:  # noqa: BLE001 - e.g. an invalid topic name: one clear line
                text = " ".join(str(exc).split()) or type(exc).__name__
                raise StartupError(f"parameter {param} = {p[param]!r}: {text}") from None

        self.pub = make("output_topic", self.create_publisher, VehicleIntentionArray, p["output_topic"], out_qos)
        self.marker_pub = make("markers_topic", self.create_publisher, MarkerArray, p["markers_topic"], 5) \
            if p["publish_markers"] else None
        self.diag_pub = make("diagnostics_topic", self.create_publisher, DiagnosticArray, p["diagnostics_topic"], 10)
        if p["input_type"] == "tracked_vehicles":
            self.input_topic = p["input_topic"]
            self.sub = make("input_topic", self.create_subscription, TrackedVehicleArray, self.input_topic,
                            self._on_array, qos, raw=True)
        else:
            self.input_topic = p["odometry_topic"]
            self.sub = make("odometry_topic", self.create_subscription, Odometry, self.input_topic, self._on_odometry,
                            qos)
        self.expected_type = INPUT_TYPES[p["input_type"]]
        if p["lane_map_topic"]:
            latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                 history=HistoryPolicy.KEEP_LAST, depth=1)
            self.map_sub = make("lane_map_topic", self.create_subscription, String, p["lane_map_topic"],
                                self._on_lane_map, latched)
        self._next_cycle = -math.inf          # Odometry input: stamp time of the next cycle
        self._odom_header: Header | None = None
        self._cycle_ms = deque(maxlen=2000)
        self._period_ms: list = []
        self._last_diag = -math.inf
        self._last_markers = -math.inf
        self._warned: set = set()
        self._bad_types_warned: set = set()
        self._bad_types_now: list = []
        self._answered_at_check = 0
        self._last_header: Header | None = None
        self.answered = 0
        self.type_timer = self.create_timer(2.0, self._check_publisher_types)
        self.get_logger().info(
            f"predictor ready: model {self.model_id} ({self.model.kind}, {self.model.feature_set}), lane map "
            f"{self.lane_map.name!r} ({len(self.lane_map.lanes)} lanes, frame {self.lane_map.frame_id!r}); "
            f"input {p['input_type']} on {self.sub.topic_name} ({p['input_qos']}), output on {self.pub.topic_name}")
        mon = self.predictor.monitor
        self.get_logger().info(f"model inputs: {mon.ranges.describe()}" if mon.active else
                               "model inputs: the model file records no training ranges; out-of-range input "
                               "cannot be reported (retrain it to record them)")

    # ------------------------------------------------------------------ input
    def _on_lane_map(self, msg: String) -> None:
        import json

        import yaml
        try:
            text = msg.data
            d = json.loads(text) if text.lstrip().startswith("{") else yaml.safe_load(text)
            new = LaneMap.from_dict(d, source=f"lane map on {self.map_sub.topic_name}")
        except (LaneMapError, yaml.YAMLError, ValueError) as exc:
            self._count_once("bad lane map message", f"bad lane map message: {exc}")
            return
        except Exception as exc:  # noqa: BLE001 - e.g. RecursionError of a deeply nested document
            self._count_once("bad lane map message", f"bad lane map message: {type(exc).__name__}: {exc}")
            return
        p = self.params
        if p["frame_id"] and new.frame_id != p["frame_id"]:
            self._count_once("lane map in another frame", f"lane map frame {new.frame_id!r} is not {p['frame_id']!r}")
            return
        if new.digest() == self.lane_map.digest():
            return
        self.lane_map = new
        self.predictor.set_lane_map(new)
        self.get_logger().info(f"lane map replaced by {new.name!r} ({len(new.lanes)} lanes) from "
                               f"{self.map_sub.topic_name}; all windows restarted")

    def _on_array(self, msg) -> None:
        """One TrackedVehicleArray: its serialized bytes (the subscription is raw, ros/cdr.py) or a message."""
        t0 = time.perf_counter()
        try:
            if isinstance(msg, (bytes, bytearray, memoryview)):
                dec = cdr.decode_tracked_array(msg)
                if dec is not None:
                    header = Header(stamp=Time(sec=dec.sec, nanosec=dec.nanosec), frame_id=dec.frame_id)
                    self._cycle(header, dec.stamp, dec.frame_id, dec.batch, t0, convert.stamp_problem(header.stamp))
                    return
                msg = deserialize_message(bytes(msg), TrackedVehicleArray)   # what the fast path leaves to rclpy
            stamp, frame, batch = convert.tracked_array_to_batch(msg)
            problem = convert.stamp_problem(msg.header.stamp)
        except Exception as exc:  # noqa: BLE001 - a message we cannot read must not kill the node
            self._count_once("unreadable message", f"unreadable message ({type(exc).__name__}: {exc})")
            return
        self._cycle(msg.header, stamp, frame, batch, t0, problem)

    def _on_odometry(self, msg: Odometry) -> None:
        """One vehicle's Odometry: taken in whenever it arrives (any order, any phase); the predictor
        answers on its own cycle, every 1 / output_rate_hz of stamp time, at the newest stamp seen minus
        input_latency_s, every tracked vehicle's state interpolated to that instant."""
        t0 = time.perf_counter()
        p = self.params
        try:
            ob = convert.odometry_to_obs(msg, p["odometry_length"], p["odometry_width"])
        except Exception as exc:  # noqa: BLE001
            self._count_once("unreadable message", f"unreadable message ({type(exc).__name__}: {exc})")
            return
        stamp, frame, vid = ob[0], ob[1], ob[2]
        a = np.array(ob[3:9], dtype=np.float64).reshape(1, 6)
        reasons = [convert.REASON_TWIST] if not np.isfinite(a[0, 3]) else None  # Odometry always has a twist
        batch = Batch([vid], a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], reasons)
        try:
            if self._refused(stamp, frame, batch, convert.stamp_problem(msg.header.stamp)) is not None:
                return
            res = self.predictor.observe(stamp, batch)
            self._log_answer(res)
            if res.accepted:
                self._odom_header = msg.header
                self._odometry_cycles(t0)
        except Exception as exc:  # noqa: BLE001 - log, count, restart the windows, keep running
            self._internal_error(exc, msg.header, stamp, frame, batch, answered=True)   # answers come per cycle
            self._next_cycle = -math.inf

    def _odometry_cycles(self, t0: float) -> None:
        """Run the cycle that is due by the newest stamp (cycles that a gap in the feed skipped are not
        made up: they are counted as skipped_cycles)."""
        p = self.params
        period = 1.0 / p["output_rate_hz"]
        due_at = self.predictor.newest_stamp - p["input_latency_s"]
        if not math.isfinite(self._next_cycle) or due_at < self._next_cycle - 1.0 - period \
                or due_at > self._next_cycle + 30.0:
            self._next_cycle = math.floor(due_at / period + 1e-6) * period      # first cycle or the clock jumped
        if due_at + 1e-6 * period < self._next_cycle:
            return
        k = math.floor(due_at / period + 1e-6)
        t = k * period
        skipped = int(round((t - self._next_cycle) / period))
        if skipped > 0:
            self.predictor.counters["skipped_cycles"] += skipped
        self._next_cycle = t + period
        header = Header(stamp=convert.sec_to_stamp(t), frame_id=p["frame_id"] or self._odom_header.frame_id)
        try:
            ans = self.predictor.cycle(t)
            self._log_answer(ans)
            batch = Batch(ans.ids, ans.x, ans.y, ans.heading, np.full(len(ans.ids), np.nan),
                          np.full(len(ans.ids), p["odometry_length"]), np.full(len(ans.ids), p["odometry_width"]))
        except Exception as exc:  # noqa: BLE001
            batch = Batch([], np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))
            self._internal_error(exc, header, t, header.frame_id, batch, answered=False)
            return
        self._publish(ans, batch, header, t, t0)

    # ------------------------------------------------------------------ the cycle
    def _cycle(self, in_header: Header, stamp: float, frame: str, batch: Batch, t0: float, problem: str = "") -> None:
        p = self.params
        published = False
        try:
            ans = self._refused(stamp, frame, batch, problem)
            if ans is None:
                ans = self.predictor.update(stamp, batch)
                self._log_answer(ans)
            header = Header(stamp=in_header.stamp, frame_id=p["frame_id"] or frame)
            published = self._publish(ans, batch, header, stamp, t0)
        except Exception as exc:  # noqa: BLE001 - log, count, answer, restart the windows, keep running
            self._internal_error(exc, in_header, stamp, frame, batch, answered=published)

    def _refused(self, stamp: float, frame: str, batch: Batch, problem: str):
        """The answer to a message refused as a whole (a bad header stamp, another frame), counted and
        logged once per cause; None when the message passes."""
        p = self.params
        if problem:
            self._log_once(problem, f"message rejected: {problem}")
            return self.predictor.reject(stamp, batch, problem, cause=problem)
        if p["frame_id"] and frame != p["frame_id"]:
            reason = f"frame_id {frame!r} is not the expected {p['frame_id']!r}"
            self._log_once("wrong frame_id", f"message rejected: {reason}")
            return self.predictor.reject(stamp, batch, reason, cause="wrong frame_id")
        return None

    def _log_answer(self, ans) -> None:
        """Log once per cause what the predictor refused or noticed in a message or cycle."""
        if not ans.accepted:
            self._log_once(ans.message_cause, f"message rejected: {ans.message_reason}")
            return
        for r, n in ans.rejected.items():
            self._log_once(r, f"{n} vehicle(s): {r}")
        for r, n in ans.notices.items():
            self._log_once(r, f"{n} vehicle(s): {r}", prefix="input problem: ")
        n_off = int(np.count_nonzero(ans.status == STATUS_OFF_MAP))
        if n_off:
            self._log_once("off map", f"{n_off} vehicle(s) not on any lane of the lane map {self.lane_map.name!r} "
                                      "(answered with STATUS_OFF_MAP; counted as off_map in the diagnostics)", prefix="")

    def _publish(self, ans, batch: Batch, header: Header, stamp: float, t0: float) -> bool:
        """Publish an answer (and the markers and diagnostics that are due)."""
        p = self.params
        self._last_header = header
        out = convert.answer_to_msg(ans, header, self.model_id)
        self.pub.publish(out)
        self.answered += 1
        dt_ms = (time.perf_counter() - t0) * 1e3
        self._cycle_ms.append(dt_ms)
        self._period_ms.append(dt_ms)
        if self.marker_pub is not None and _due(self._last_markers, stamp, p["marker_period_s"]) \
                and self.marker_pub.get_subscription_count() > 0:
            self._last_markers = stamp
            self.marker_pub.publish(convert.markers(ans, batch, header))
        if _due(self._last_diag, stamp, p["diagnostics_period_s"]):
            self._last_diag = stamp
            self._publish_diagnostics(header)
        return True

    def _internal_error(self, exc: Exception, in_header: Header, stamp, frame, batch, answered: bool) -> None:
        key = f"internal error {type(exc).__name__}"
        self.predictor.rejections[key] += 1
        if key not in self._warned:
            self._warned.add(key)
            self.get_logger().error(f"cycle failed ({type(exc).__name__}: {exc}); all windows restarted; logged "
                                    f"once per kind, counted in the diagnostics:\n{traceback.format_exc()}")
        try:
            self.predictor.restart()
            if not answered:    # subscribers get an answer for every message, even this one
                reason = f"internal error ({type(exc).__name__}); windows restarted"
                ans = self.predictor._reject_message(stamp, batch, reason, key)
                header = Header(stamp=in_header.stamp, frame_id=self.params["frame_id"] or frame)
                self.pub.publish(convert.answer_to_msg(ans, header, self.model_id))
                self.answered += 1
        except Exception:  # noqa: BLE001 - nothing more can be done for this message
            pass

    def _log_once(self, key: str, text: str, prefix: str = "rejected input: ") -> None:
        if key not in self._warned:
            self._warned.add(key)
            text = " ".join(str(text).split())[:2000]
            self.get_logger().warning(f"{prefix}{text} (logged once per cause; counts in diagnostics)")

    def _count_once(self, key: str, text: str) -> None:
        self.predictor.rejections[key] += 1
        self._log_once(key, text)

    def _publish_diagnostics(self, header: Header) -> None:
        pr = self.predictor
        per = np.array(self._period_ms) if self._period_ms else np.zeros(1)
        self._period_ms = []
        rejected = sum(pr.rejections.values())
        values = {
            "cycle_ms_mean": f"{per.mean():.3f}", "cycle_ms_p99": f"{np.percentile(per, 99):.3f}",
            "cycle_ms_max": f"{per.max():.3f}", "tracked_vehicles": pr.tracked,
            "messages": pr.counters["messages"], "answered": self.answered,
            "predictions": pr.counters["predictions"], "not_ready": pr.counters["not_ready"],
            "off_map": pr.counters["off_map"], "evicted": pr.counters["evicted"],
            "time_resets": pr.counters["time_resets"], "inputs_rejected": rejected, "model": self.model_id,
            "late_observations": pr.counters["late_observations"], "skipped_cycles": pr.counters["skipped_cycles"],
        }
        values["wrong_type_publishers"] = len(self._bad_types_now)
        for r, n in sorted(pr.rejections.items()):
            values[f"rejected: {r}"] = n
        alerts = self._input_ranges(values)
        level = 1 if rejected or self._bad_types_now or alerts else 0
        msg = f"{pr.tracked} vehicles tracked, {rejected} inputs rejected" if rejected else f"{pr.tracked} vehicles tracked"
        if self._bad_types_now:
            msg += f"; publisher(s) of the wrong type on {self.sub.topic_name}: {', '.join(self._bad_types_now)}"
        if alerts:
            msg += "; input outside the model's training range: " + ", ".join(
                f"{a.column} {a.side} ({a.share:.0%})" for a in alerts)
        self.diag_pub.publish(convert.diagnostics(header, "driving_intention: predictor", self.get_name(), level,
                                                  msg, values))

    def _input_ranges(self, values: dict) -> list:
        """Diagnostics values of the input monitor; a warning once per feature and side that is out of the
        training range for ood_warn_share of the recent answers. Returns the current alerts."""
        mon = self.predictor.monitor
        if not mon.active:
            values["inputs_outside_training"] = "unknown (the model file records no input ranges)"
            return []
        sh = mon.shares()
        values["inputs_outside_training_share"] = f"{sh['any']:.3f}"
        values["inputs_outside_training_answers"] = sh["answers"]
        for name in mon.ranges.names:
            values[f"outside_training: {name}"] = f"{sh[name]:.3f}"
        alerts = mon.alerts()
        for a in alerts:
            self._log_once(f"ood:{a.column}:{a.side}", a.text(mon.window_s, data_names(mon.ranges.data)), prefix="")
        return alerts

    def _check_publisher_types(self) -> None:
        try:
            infos = self.get_publishers_info_by_topic(self.sub.topic_name)
        except Exception:  # noqa: BLE001
            return
        bad_now = set()
        for info in infos:
            if info.topic_type == self.expected_type:
                continue
            bad_now.add(info.topic_type)
            if info.topic_type not in self._bad_types_warned:
                self._bad_types_warned.add(info.topic_type)
                self.predictor.rejections[f"publisher of wrong type {info.topic_type}"] += 1
                self.get_logger().warning(
                    f"a publisher ({info.node_namespace.rstrip('/')}/{info.node_name}) sends {info.topic_type} on "
                    f"{self.sub.topic_name}, but this node expects {self.expected_type} (input_type="
                    f"{self.params['input_type']}); its messages are not received")
        self._bad_types_now = sorted(bad_now)
        # the diagnostics are driven by input stamps; while a wrongly typed publisher is all there is,
        # publish them from here, so the problem shows on /diagnostics too
        try:
            if bad_now and self.answered == self._answered_at_check:
                header = self._last_header or Header(stamp=self.get_clock().now().to_msg(),
                                                     frame_id=self.params["frame_id"])
                self._publish_diagnostics(header)
        except Exception:  # noqa: BLE001 - diagnostics are best effort
            pass
        self._answered_at_check = self.answered


def _due(last: float, stamp: float, period: float) -> bool:
    """A periodic output is due: first time, a period of stamp time later, or time went back by more than
    a period (a restarted recording, or a far-future stamp seen before)."""
    return not math.isfinite(last) or stamp - last >= period or stamp < last - period


def params_file_problem(argv: list) -> str | None:
    """What is wrong with a ``--params-file`` of the command line that rcl would accept silently (a file
    that is valid YAML but holds no ``ros__parameters`` mapping at all); None when nothing is."""
    import yaml
    from pathlib import Path

    def has_params(d, depth=0) -> bool:
        return isinstance(d, dict) and depth < 16 and any(
            (k == "ros__parameters" and isinstance(v, dict)) or has_params(v, depth + 1) for k, v in d.items())

    for f in [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--params-file"]:
        try:
            d = yaml.safe_load(Path(f).read_text())
        except (OSError, UnicodeDecodeError, yaml.YAMLError, RecursionError):
            continue                        # rcl reports these itself, with the place
        if not isinstance(d, dict):
            return f"parameters file {f}: expected a mapping '<node name or /**>: ros__parameters: ...', got " \
                   f"{type(d).__name__}"
        if not has_params(d):
            return f"parameters file {f}: holds no 'ros__parameters' mapping (nothing would be set)"
    return None


def main(argv=None) -> int:
    argv = sys.argv if argv is None else argv
    problem = ros_env.startup_problem()
    if problem:
        print(f"predictor: refusing to start: {problem}", file=sys.stderr)
        return 2
    problem = params_file_problem(list(argv))
    if problem:
        print(f"predictor: start-up failed: {problem}", file=sys.stderr)
        return 2
    limit_blas_threads(1)
    try:
        rclpy.init(args=argv)
    except Exception as exc:  # noqa: BLE001 - e.g. an unparsable --params-file: one line, no traceback
        text = " ".join(str(exc).split())
        print(f"predictor: start-up failed: cannot initialise ROS (arguments / parameters file): {text}",
              file=sys.stderr)
        return 2
    node = None
    stop = {"sig": None}

    def on_term(signum, frame):
        stop["sig"] = signum
        rclpy.try_shutdown()

    signal.signal(signal.SIGTERM, on_term)
    code = 0
    try:
        try:
            node = PredictorNode()
        except (StartupError, KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception as exc:  # noqa: BLE001 - a start-up problem nobody foresaw: say so, exit 2
            raise StartupError(f"unexpected {type(exc).__name__}: {exc}\n{traceback.format_exc()}") from None
        gc.collect()
        gc.freeze()        # the model, map and ROS objects of start-up: out of every later collection
        try:
            if stop["sig"] is None:
                rclpy.spin(node)
        except Exception:  # noqa: BLE001 - a SIGTERM just before spinning began leaves a shut-down context
            if stop["sig"] is None:
                raise
    except StartupError as exc:
        print(f"predictor: start-up failed: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            text = f"shutting down after {node.answered} answered messages"
            if rclpy.ok():
                node.get_logger().info(text)
            else:  # the context is already shut down (SIGINT / SIGTERM): rosout is gone
                print(f"[predictor] {text}", file=sys.stderr)
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
