"""The ROS 2 node ``predictor``: tracked vehicles in, lane-change intentions out.

Autoware mode (``input_type: tracked_objects``, ros/autoware_mode.py): Autoware's TrackedObjects in,
its vehicles predicted, and beside the VehicleIntentionArray an autoware_perception_msgs/PredictedObjects
with every input object (``predicted_objects_topic``).

A thin shell around online.OnlinePredictor: it reads its parameters (ros/parameters.py,
config/predictor.yaml), loads the model and lane map, subscribes to the input topic, and for every
input message runs one prediction cycle and publishes one VehicleIntentionArray with the input's
stamp. It also publishes RViz markers and diagnostics. All timing decisions come from message stamps;
wall-clock timers only drive the check for wrongly typed publishers on the input topic (which also
publishes the diagnostics while such a publisher is present and no input arrives).

``PredictorShell`` is the node's behaviour in four steps -- declare (parameters), configure (check
them, load model and lane map, create the publishers), activate (subscriptions and timer live),
deactivate (no input taken, no output, the windows kept) -- and cleanup. ``PredictorNode`` (the
``predictor`` executable) runs declare, configure and activate in its constructor;
ros/lifecycle.py's ``LifecyclePredictorNode`` (``predictor_lifecycle``) runs them as managed-node
transitions. ros/spin.py runs either until SIGINT / SIGTERM.

Lane maps (docs/lanelet2.md, "Where the map comes from"): ``lane_map_file`` at start-up; a map on
``vector_map_topic`` (Autoware's LaneletMapBin) or ``lane_map_topic`` (std_msgs/String, YAML / JSON) replaces
it -- only from the topics configured (both empty by default: a file alone is never replaced), each checked
as at start-up (frame, LaneMap's checks, size), logged with its digest and the publishing node, a refused
one logged and counted with the old map kept. Without a file the node starts with no map and answers every
vehicle STATUS_OFF_MAP ("no lane map yet") until one arrives.

Robustness: a bad vehicle or message is answered (STATUS_INVALID_INPUT with a reason), counted in
the diagnostics ("rejected: <cause>") and logged once per cause, never per message. Parameters are
checked at start-up (types included); a bad one ends the process with exit code 2 and one line
saying which parameter is wrong and why. Live parameters (`ros2 param set`) are checked the same way;
a bad value is refused with the reason and the old one kept. An unexpected error inside a cycle is
logged (with its traceback, once per kind), answered, and all windows restart (the state is no
longer trusted).
"""
from __future__ import annotations

import math
import time
import traceback
from collections import deque

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from driving_intention_msgs.msg import TrackedVehicleArray, VehicleIntentionArray
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from std_msgs.msg import Header, String
from visualization_msgs.msg import MarkerArray

from .. import kernels
from ..lane_maps import load_lane_map
from ..lanes import LaneMap, LaneMapError
from ..models import ModelError, load_model
from ..models.input_ranges import data_names
from ..online import STATUS_INSUFFICIENT_HISTORY, STATUS_OFF_MAP, Batch, ConfigError, OnlinePredictor
from ..paths import default_model_path, resolve
from . import affinity, autoware_cdr, autoware_mode, cdr, convert
from .cdr_answer import encode_answer
from .parameters import (INPUT_TYPES, PARAMETERS, READ_ONLY, RENAMED, StartupError, _typed, check,  # noqa: F401
                         qos, typed_parameters)
from .spin import params_file_problem, run  # noqa: F401 (params_file_problem: re-exported)

NODE_NAME = "driving_intention_predictor"
MAX_MAP_TEXT_BYTES = 64 * 1024 * 1024   # a lane map message (std_msgs/String) larger than this is refused
MAP_REFUSALS_LOGGED = 20               # refused map messages logged one by one (then only counted)
NO_MAP_XY = 9.0e7                      # the stand-in lane of a node without a map lies this far out (no vehicle)


def _no_map(frame_id: str, waiting_for: str) -> LaneMap:
    """The stand-in map of a node waiting for its first map: one short lane where no vehicle is (every vehicle
    is off it: STATUS_OFF_MAP)."""
    from ..lanes import Lane
    x, y = NO_MAP_XY, NO_MAP_XY
    return LaneMap([Lane("none", [[x, y + 3.0], [x + 10.0, y + 3.0]], [[x, y], [x + 10.0, y]])], frame_id=frame_id,
                   name=f"none yet (waiting for a map on {waiting_for})")


class PredictorShell:
    """The predictor's ROS behaviour, for a Node or a LifecycleNode (see the module docstring)."""

    predictor: OnlinePredictor | None = None
    sub = None
    map_sub = None
    vector_sub = None              # vector_map_topic: Autoware's LaneletMapBin
    map_pending = False            # no lane map yet (lane_map_file empty): a stand-in, every vehicle off the map
    _map_bin = None                # the LaneletMapBin class (vector_map_topic set)
    pub = None
    objects_pub = None
    objects = None                 # Autoware mode: autoware_mode.ObjectShell
    _aw = None                     # Autoware mode: the message classes (autoware_msgs.require())
    marker_pub = None
    diag_pub = None
    type_timer = None
    _pinning = None

    # ------------------------------------------------------------------ parameters
    def _declare(self) -> None:
        """Declare every parameter (read-only ones as such) and take the live ones' changes from here on."""
        for name, (default, desc) in PARAMETERS.items():
            # dynamic typing: a value of the wrong type reaches _typed, which says what is expected
            # (rclpy's own check would end the process with a traceback)
            ro = name in READ_ONLY
            self.declare_parameter(name, default, ParameterDescriptor(
                description=desc + (" (read-only: fixed while the node runs)" if ro else " (live: ros2 param set)"),
                dynamic_typing=True, read_only=ro))
        overrides = getattr(self, "_parameter_overrides", None) or {}
        for old, new in RENAMED.items():
            if old in overrides:
                self.get_logger().warning(f"parameter {old} is no longer used: {new}")
        unknown = sorted(k for k in overrides if k not in PARAMETERS and k != "use_sim_time" and k not in RENAMED
                         and not k.startswith("qos_overrides."))
        if unknown:
            self.get_logger().warning(f"unknown parameter(s) {unknown} ignored (misspelt? the parameters are "
                                      f"those of config/predictor.yaml)")
        raw = {k: self.get_parameter(k).value for k in PARAMETERS}
        try:
            self.params = typed_parameters(raw)
        except StartupError:
            self.params = raw                  # _configure says what is wrong
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)

    def _candidate(self, changes: list) -> dict:
        """The parameter values ``changes`` would make, checked as at start-up (StartupError / ConfigError)."""
        p = dict(self.params)
        for prm in changes:
            if prm.name not in PARAMETERS:
                continue                           # use_sim_time, qos_overrides.*: rclpy's own
            if prm.name in READ_ONLY:              # (rclpy refuses these before asking us; kept for safety)
                raise StartupError(f"parameter {prm.name} is read-only: it cannot change while the node runs")
            if prm.type_ == Parameter.Type.NOT_SET:
                raise StartupError(f"parameter {prm.name} cannot be unset")
            p[prm.name] = _typed(prm.name, prm.value, PARAMETERS[prm.name][0])
        cfg = check(p)
        if self.predictor is not None:
            self.predictor.check_retune(cfg)
        return p

    def _on_set_parameters(self, changes: list) -> SetParametersResult:
        try:
            self._candidate(changes)
        except (StartupError, ConfigError, TypeError, ValueError) as exc:
            reason = " ".join(str(exc).split())
            self.get_logger().warning(f"parameter change refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, changes: list) -> None:
        """Apply accepted changes: the predictor's settings and the node's own from the next cycle."""
        mine = [c for c in changes if c.name in PARAMETERS]
        if not mine:
            return
        try:
            p = self._candidate(mine)
            if self.predictor is not None:
                self.predictor.retune(check(p))
            old, self.params = self.params, p
            if self.configured and p["publish_markers"] != old["publish_markers"]:
                self._markers(p["publish_markers"])
            self.get_logger().info("parameters set (from the next cycle): "
                                   + ", ".join(f"{c.name} = {p[c.name]!r}" for c in mine))
        except Exception as exc:  # noqa: BLE001 - checked a moment ago; never let a set kill the node
            self.get_logger().error(f"parameter change could not be applied ({type(exc).__name__}: {exc})")

    # ------------------------------------------------------------------ configure / activate
    @property
    def configured(self) -> bool:
        return self.predictor is not None

    def _new_publisher(self, msg_type, topic, qos_profile):
        return self.create_publisher(msg_type, topic, qos_profile)

    def _drop_publisher(self, pub) -> None:
        self.destroy_publisher(pub)

    def _make(self, param, fn, *args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Exception as exc:  # noqa: BLE001 - e.g. an invalid topic name: one clear line
            text = " ".join(str(exc).split()) or type(exc).__name__
            raise StartupError(f"parameter {param} = {self.params[param]!r}: {text}") from None

    def _configure(self) -> None:
        """Check the parameters, load the model and the lane map, build the predictor, create the
        publishers. StartupError says what is wrong (nothing is left half made)."""
        p = self.params = typed_parameters({k: self.get_parameter(k).value for k in PARAMETERS})
        cfg = check(p)
        aw = autoware_mode.classes() if p["input_type"] == "tracked_objects" else None
        model_path = resolve(p["model_file"]) if p["model_file"] else default_model_path()
        try:
            model = load_model(model_path)
        except ModelError as exc:
            raise StartupError(f"cannot load the model: {exc}") from None
        from .parameters import lanelet2_origin
        map_bin = None
        if p["vector_map_topic"]:
            from . import autoware_msgs
            try:
                map_bin = autoware_msgs.lanelet_map_bin()
            except RuntimeError as exc:
                raise StartupError(f"parameter vector_map_topic = {p['vector_map_topic']!r}: {exc}") from None
        map_topics = " or ".join(repr(t) for t in (p["vector_map_topic"], p["lane_map_topic"]) if t)
        if p["lane_map_file"]:
            lane_path = resolve(p["lane_map_file"])
            try:
                lane_map = load_lane_map(lane_path, origin=lanelet2_origin(p))
            except LaneMapError as exc:
                raise StartupError(f"cannot load the lane map: {exc}") from None
            for note in lane_map.notes():     # map defects repaired or left out: one line per lane
                self.get_logger().warning(f"lane map {lane_path.name}: {note}")
            if lane_map.repairs or lane_map.dropped:
                self.get_logger().warning(f"lane map {lane_path.name}: {len(lane_map.repairs)} lane(s) repaired, "
                                          f"{len(lane_map.dropped)} left out (vehicles there are off the map)")
            if p["frame_id"] and lane_map.frame_id != p["frame_id"]:
                raise StartupError(f"parameter frame_id {p['frame_id']!r} differs from the lane map's frame "
                                   f"{lane_map.frame_id!r} ({lane_path})")
        else:                             # no file: a stand-in until a map arrives (parameters.check: a topic is set)
            lane_map = _no_map(p["frame_id"] or "map", map_topics)
        try:
            predictor = OnlinePredictor(model, lane_map, cfg)
        except (ConfigError, TypeError, ValueError) as exc:
            raise StartupError(f"invalid parameter: {exc}") from None
        out_qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=50)
        made = []
        try:
            self.pub = self._make("output_topic", self._new_publisher, VehicleIntentionArray, p["output_topic"],
                                  out_qos)
            made.append(self.pub)
            self.diag_pub = self._make("diagnostics_topic", self._new_publisher, DiagnosticArray,
                                       p["diagnostics_topic"], 10)
            made.append(self.diag_pub)
            self.objects_pub = None
            if aw is not None:
                self.objects_pub = self._make("predicted_objects_topic", self._new_publisher, aw.PredictedObjects,
                                              p["predicted_objects_topic"], out_qos)
                made.append(self.objects_pub)
            self.marker_pub = None
            if p["publish_markers"]:
                self.marker_pub = self._make("markers_topic", self._new_publisher, MarkerArray, p["markers_topic"], 5)
        except StartupError:
            for pub in made:
                self._drop_publisher(pub)
            self.pub = self.diag_pub = self.objects_pub = None
            raise
        self.model, self.lane_map, self.predictor = model, lane_map, predictor
        self.map_pending = not p["lane_map_file"]
        self._map_digest = lane_map.digest()
        self._map_bin = map_bin
        self._map_refusals = 0
        self._waiting_reason = (f"no lane map yet (waiting for one on {map_topics}; lane_map_file is empty)"
                                if self.map_pending else "")
        if self.map_pending:
            self.get_logger().info(f"no lane_map_file: starting without a lane map; every vehicle is answered "
                                   f"STATUS_OFF_MAP until a map arrives on {map_topics}")
        self._aw = aw
        self.objects = autoware_mode.ObjectShell(p["vehicle_labels"]) if aw is not None else None
        self.model_id = model.model_id()
        self.expected_type = INPUT_TYPES[p["input_type"]]
        self.input_topic = p["odometry_topic"] if p["input_type"] == "odometry" else p["input_topic"]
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

    def _markers(self, on: bool) -> None:
        """publish_markers switched while configured: create or drop the MarkerArray publisher."""
        if on and self.marker_pub is None:
            self.marker_pub = self._new_publisher(MarkerArray, self.params["markers_topic"], 5)
        elif not on and self.marker_pub is not None:
            self._drop_publisher(self.marker_pub)
            self.marker_pub = None

    def _activate(self) -> None:
        """Subscriptions and the publisher-type timer live; logs 'predictor ready'."""
        p = self.params
        in_qos = qos(p["input_qos"], int(p["input_qos_depth"]))
        if p["input_type"] == "tracked_vehicles":
            self.sub = self._make("input_topic", self.create_subscription, TrackedVehicleArray, self.input_topic,
                                  self._on_array, in_qos, raw=True)
        elif p["input_type"] == "tracked_objects":
            self.sub = self._make("input_topic", self.create_subscription, self._aw.TrackedObjects, self.input_topic,
                                  self._on_objects, in_qos, raw=True)
        else:
            self.sub = self._make("odometry_topic", self.create_subscription, Odometry, self.input_topic,
                                  self._on_odometry, in_qos)
        latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             history=HistoryPolicy.KEEP_LAST, depth=1)
        try:
            if p["lane_map_topic"]:
                self.map_sub = self._make("lane_map_topic", self.create_subscription, String, p["lane_map_topic"],
                                          self._on_lane_map, latched)
            if p["vector_map_topic"]:
                self.vector_sub = self._make("vector_map_topic", self.create_subscription, self._map_bin,
                                             p["vector_map_topic"], self._on_vector_map, latched)
        except StartupError:
            for s in (self.sub, self.map_sub):
                if s is not None:
                    self.destroy_subscription(s)
            self.sub = self.map_sub = None
            raise
        self.type_timer = self.create_timer(2.0, self._every_2s)
        self._pin_threads()
        mon = self.predictor.monitor
        self.get_logger().info(f"model inputs: {mon.ranges.describe()}" if mon.active else
                               "model inputs: the model file records no training ranges; out-of-range input "
                               "cannot be reported (retrain it to record them)")
        if not cdr.compiled():
            self.get_logger().warning("the wire format's compiled loops (ros/_wire.c) are not built: messages are "
                                      "read and answers written by the Python loops (same bytes, slower; "
                                      "reinstall with a C compiler)")
        missing = [name for name, ok in kernels.built().items() if not ok]
        if missing:
            self.get_logger().warning(f"the core's compiled kernels {missing} are not built: their numpy forms run "
                                      "(the same answers, slower; reinstall with a C compiler)")
        # the last start-up line: whoever waits for it finds every earlier one in the log
        subs = [f"{what} on {sub.topic_name}" for what, sub in (("vector maps", self.vector_sub),
                                                                 ("lane maps", self.map_sub)) if sub is not None]
        lane_map = (f"lane map: none yet (waiting for {' or '.join(subs)})" if self.map_pending else
                    f"lane map {self.lane_map.name!r} ({len(self.lane_map.lanes)} lanes, frame "
                    f"{self.lane_map.frame_id!r})" + (f", replaced by {' or '.join(subs)}" if subs else ""))
        self.get_logger().info(
            f"predictor ready: model {self.model_id} ({self.model.kind}, {self.model.feature_set}), {lane_map}; "
            f"input {p['input_type']} on {self.sub.topic_name} ({p['input_qos']}), output on {self.pub.topic_name}"
            + (f" and {self.objects_pub.topic_name} (PredictedObjects, vehicles: {p['vehicle_labels']})"
               if self.objects_pub is not None else ""))

    def _deactivate(self) -> None:
        """No more input taken (subscriptions and timer gone); the predictor and its windows are kept."""
        for s in (self.sub, self.map_sub, self.vector_sub):
            if s is not None:
                self.destroy_subscription(s)
        self.sub = self.map_sub = self.vector_sub = None
        if self.type_timer is not None:
            self.destroy_timer(self.type_timer)
            self.type_timer = None

    def _cleanup(self) -> None:
        """Back to before configure: publishers dropped, model, lane map and windows released."""
        self._deactivate()
        for pub in (self.pub, self.diag_pub, self.marker_pub, self.objects_pub):
            if pub is not None:
                self._drop_publisher(pub)
        self.pub = self.diag_pub = self.marker_pub = self.objects_pub = None
        self.predictor = None
        self.objects = None

    # ------------------------------------------------------------------ input
    def _on_lane_map(self, msg: String) -> None:
        """A lane map (YAML / JSON) on lane_map_topic."""
        import json

        import yaml
        topic = self.map_sub.topic_name

        def parse():
            text = msg.data
            if len(text) > MAX_MAP_TEXT_BYTES:
                raise LaneMapError(f"{len(text) / 2 ** 20:.0f} MiB of text, more than the "
                                   f"{MAX_MAP_TEXT_BYTES / 2 ** 20:.0f} MiB a lane map message may hold")
            if not text.strip():
                raise LaneMapError("an empty message")
            try:
                d = json.loads(text) if text.lstrip().startswith("{") else yaml.safe_load(text)
            except (yaml.YAMLError, ValueError) as exc:
                raise LaneMapError(f"not YAML / JSON ({' '.join(str(exc).split())[:300]})") from None
            return LaneMap.from_dict(d, source=f"lane map on {topic}")
        self._take_map("lane map", topic, parse)

    def _on_vector_map(self, msg) -> None:
        """Autoware's Lanelet2 map (autoware_map_msgs/LaneletMapBin) on vector_map_topic, in its header's frame."""
        from ..maps.autoware import read_lanelet_map_bin
        topic = self.vector_sub.topic_name
        frame = msg.header.frame_id or "map"
        label = " ".join(str(msg.name_map).split())[:80]
        name = f"vector map {label}" if label else "vector map"
        self._take_map("vector map", topic, lambda: read_lanelet_map_bin(msg.data, name=name, frame_id=frame))

    def _map_senders(self, topic: str) -> str:
        """Who publishes on ``topic``: the node (namespace / name) or nodes the ROS graph shows there now. (rclpy's
        message info does not name the sender, and the events executor does not pass it: the graph is asked.)"""
        try:
            infos = self.get_publishers_info_by_topic(topic)
        except Exception:  # noqa: BLE001 - the graph is best effort
            infos = []
        names = sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}" for i in infos})
        if not names:
            return "an unknown publisher (none on the ROS graph now)"
        return f"node {names[0]}" if len(names) == 1 else f"one of the nodes {', '.join(names)}"

    def _take_map(self, what: str, topic: str, parse) -> None:
        """A map from a topic: parsed and checked as at start-up (LaneMap's checks, the frame), then it replaces
        the map in use (every window restarts) or is refused, logged and counted with the old map kept."""
        try:
            self._replace_map(what, topic, parse)
        except Exception as exc:  # noqa: BLE001 - a map message must never end the node
            key = f"internal error {type(exc).__name__}"
            if self.predictor is not None:
                self.predictor.rejections[key] += 1
            self.get_logger().error(f"{what} on {topic} could not be taken ({type(exc).__name__}: {exc}); the map in "
                                    f"use is kept:\n{traceback.format_exc()}")

    def _replace_map(self, what: str, topic: str, parse) -> None:
        t0 = time.perf_counter()
        who = self._map_senders(topic)
        p = self.params
        try:
            new = parse()
        except (LaneMapError, MemoryError, RecursionError) as exc:
            self._refuse_map(what, topic, who, "bad lane map message", " ".join(str(exc).split()) or type(exc).__name__)
            return
        except Exception as exc:  # noqa: BLE001 - whatever a message holds, the node goes on
            self._refuse_map(what, topic, who, "bad lane map message", f"{type(exc).__name__}: {exc}")
            return
        if p["frame_id"] and new.frame_id != p["frame_id"]:
            self._refuse_map(what, topic, who, "lane map in another frame",
                             f"its frame {new.frame_id!r} is not frame_id {p['frame_id']!r}")
            return
        digest = new.digest()
        if not self.map_pending and digest == self._map_digest:
            self.get_logger().info(f"{what} on {topic} from {who}: the map in use again (digest {digest}), kept")
            return
        old = None if self.map_pending else self.lane_map
        self.lane_map, self._map_digest, self.map_pending = new, digest, False
        self.predictor.set_lane_map(new)
        self.get_logger().info(
            f"lane map replaced by {new.name!r} ({len(new.lanes)} lanes, frame {new.frame_id!r}, digest {digest}) "
            f"from {topic}, published by {who}; read in {time.perf_counter() - t0:.2f} s; "
            + ("all windows restarted" if old is not None else "the first lane map: vehicles are predicted from now on")
            + (f" (it replaces {old.name!r})" if old is not None else ""))
        for note in new.notes():              # defects repaired or lanes left out: one line per lane
            self.get_logger().warning(f"lane map on {topic}: {note}")

    def _refuse_map(self, what: str, topic: str, who: str, cause: str, reason: str) -> None:
        self.predictor.rejections[cause] += 1
        self._map_refusals += 1
        kept = ("still no lane map: every vehicle is answered STATUS_OFF_MAP" if self.map_pending else
                f"the map in use, {self.lane_map.name!r} (digest {self._map_digest}), is kept")
        if self._map_refusals <= MAP_REFUSALS_LOGGED:
            more = (f"; further refused maps are counted in the diagnostics, not logged"
                    if self._map_refusals == MAP_REFUSALS_LOGGED else "")
            self.get_logger().warning(f"{cause} on {topic} ({what}) from {who}, refused: {reason[:1000]}; "
                                      f"{kept}{more}")

    def _waiting(self, ans) -> None:
        """No lane map yet: every vehicle not refused as invalid input is answered STATUS_OFF_MAP, saying why."""
        if not self.map_pending:
            return
        for j, st in enumerate(ans.status.tolist()):
            if st in (STATUS_OFF_MAP, STATUS_INSUFFICIENT_HISTORY):
                ans.status[j] = STATUS_OFF_MAP
                ans.reason[j] = self._waiting_reason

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

    def _on_objects(self, msg) -> None:
        """One Autoware TrackedObjects (raw bytes; ros/autoware_mode.py): its vehicles through the cycle, every
        object answered in the PredictedObjects."""
        t0 = time.perf_counter()
        try:
            dec = autoware_mode.read_tracked_objects(msg, self._aw.TrackedObjects)
            obj = self.objects.take(dec, self.params["stale_s"])
        except Exception as exc:  # noqa: BLE001 - a message we cannot read must not kill the node
            self._count_once("unreadable message", f"unreadable message ({type(exc).__name__}: {exc})")
            return
        for cause, n in obj.problems.items():
            self.predictor.rejections[cause] += n
            self._log_once(cause, f"{n} object(s): {cause} (not predicted; answered with a constant-velocity path)")
        header = Header(stamp=Time(sec=dec.sec, nanosec=dec.nanosec), frame_id=dec.frame_id)
        self._cycle(header, dec.stamp, dec.frame_id, obj.batch, t0, convert.stamp_problem(header.stamp), obj)

    def _publish_objects(self, obj, ans) -> None:
        """The PredictedObjects of one TrackedObjects (its header, every object in order); ``ans`` None:
        constant-velocity paths only."""
        p = self.params
        dec = obj.dec
        paths = autoware_mode.object_paths(obj, ans, p["path_horizon_s"], p["path_step_s"])
        self.objects_pub.publish(autoware_cdr.encode_predicted_objects(dec.sec, dec.nanosec, dec.frame_id, dec,
                                                                       paths))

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
        batch = Batch([vid], a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], a[:, 5], reasons, ob[9].reshape(1, 5),
                      [ob[10]] if ob[10] else None)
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
            self._waiting(ans)
            self._log_answer(ans)
            batch = Batch(ans.ids, ans.x, ans.y, ans.heading, np.full(len(ans.ids), np.nan),
                          np.full(len(ans.ids), p["odometry_length"]), np.full(len(ans.ids), p["odometry_width"]))
        except Exception as exc:  # noqa: BLE001
            batch = Batch([], np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0))
            self._internal_error(exc, header, t, header.frame_id, batch, answered=False)
            return
        self._publish(ans, batch, header, t, t0)

    # ------------------------------------------------------------------ the cycle
    def _cycle(self, in_header: Header, stamp: float, frame: str, batch: Batch, t0: float, problem: str = "",
               objects=None) -> None:
        """One message's cycle and its answer; ``objects`` (Autoware mode: autoware_mode.ObjectInput) also gets
        its PredictedObjects, before the VehicleIntentionArray (the cycle time covers both)."""
        p = self.params
        published = objects_done = False
        try:
            ans = self._refused(stamp, frame, batch, problem)
            if ans is None:
                ans = self.predictor.update(stamp, batch)
                self._waiting(ans)
                self._log_answer(ans)
            header = Header(stamp=in_header.stamp, frame_id=p["frame_id"] or frame)
            if objects is not None:
                self._publish_objects(objects, ans)
                objects_done = True
            published = self._publish(ans, batch, header, stamp, t0)
        except Exception as exc:  # noqa: BLE001 - log, count, answer, restart the windows, keep running
            self._internal_error(exc, in_header, stamp, frame, batch, answered=published)
            if objects is not None and not objects_done:
                try:                   # every object still comes back (constant-velocity paths)
                    self._publish_objects(objects, None)
                except Exception:  # noqa: BLE001 - nothing more can be done for this message
                    pass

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
        if n_off and self.map_pending:
            self._log_once("no lane map yet", f"{n_off} vehicle(s) answered STATUS_OFF_MAP: {self._waiting_reason}",
                           prefix="")
        elif n_off:
            self._log_once("off map", f"{n_off} vehicle(s) not on any lane of the lane map {self.lane_map.name!r} "
                                      "(answered with STATUS_OFF_MAP; counted as off_map in the diagnostics)", prefix="")

    def _publish(self, ans, batch: Batch, header: Header, stamp: float, t0: float) -> bool:
        """Publish an answer (and the markers and diagnostics that are due)."""
        p = self.params
        self._last_header = header
        self.pub.publish(encode_answer(ans, header.stamp.sec, header.stamp.nanosec, header.frame_id, self.model_id))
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
                self.pub.publish(encode_answer(ans, header.stamp.sec, header.stamp.nanosec, header.frame_id,
                                               self.model_id))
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
        if self.model.decision.get("context_range") is not None:
            # answers decided without the speed (the decision's fallback): their speed left the real training range
            values["decided_without: " + ", ".join(self.model.decision.get("context_names", []))] = \
                pr.counters["decided_without_context"]
        for r, n in sorted(pr.rejections.items()):
            values[f"rejected: {r}"] = n
        alerts = self._input_ranges(values)
        noisy = self._position_error(values)
        level = 1 if rejected or self._bad_types_now or alerts or noisy else 0
        msg = f"{pr.tracked} vehicles tracked, {rejected} inputs rejected" if rejected else f"{pr.tracked} vehicles tracked"
        if self._bad_types_now:
            msg += f"; publisher(s) of the wrong type on {self.sub.topic_name}: {', '.join(self._bad_types_now)}"
        if alerts:
            msg += "; input outside the model's training range: " + ", ".join(
                f"{a.column} {a.side} ({a.share:.0%})" for a in alerts)
        if noisy:
            msg += "; feed noisier than the model's training"
        self.diag_pub.publish(convert.diagnostics(header, "driving_intention: predictor", self.get_name(), level,
                                                  msg, values))

    def _position_error(self, values: dict) -> bool:
        """Diagnostics values of the position-error monitor (the feed's white and drifting error beside the model's
        training); a warning once when the feed is noisier than that. Returns whether it is."""
        mon = self.predictor.noise_monitor
        s = mon.summary()
        for k in ("white", "drift"):
            med = s.get(f"{k}_median")
            values[f"position_error_{k}_m"] = "unknown" if med is None else f"{med:.3f}"
            values[f"position_error_{k}_trained_m"] = ("unknown (the model file records no noise levels)"
                                                       if mon.trained[k] is None else f"{mon.trained[k]:.3f}")
            share = s.get(f"{k}_beyond_training")
            if share is not None:
                values[f"position_error_{k}_beyond_training_share"] = f"{share:.3f}"
        text = mon.alert()
        if text:
            self._log_once("noise beyond training", text, prefix="")
        return text is not None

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

    def _every_2s(self) -> None:
        self._check_publisher_types()
        if self._pinning is not None:
            self._pin_threads()

    def _pin_threads(self) -> None:
        """cpu_affinity: this thread (it spins the executor, so it runs the cycle) on those cores, the others on
        the rest (ros/affinity.py); called again by the 2 s timer for threads the middleware starts later."""
        if self._pinning is None:
            cores = affinity.parse_cores(self.params["cpu_affinity"])
            if not cores:
                return
            if not affinity.supported():
                self._log_once("cpu_affinity", "cpu_affinity is set but this system cannot pin threads "
                                               "(no sched_setaffinity / /proc/self/task): not pinned", prefix="")
                return
            self._pinning = affinity.ThreadPinning(cores)
            self._pinning.apply()
            self.get_logger().info(f"cpu_affinity: {self._pinning.describe()}")
            return
        self._pinning.apply()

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



class PredictorNode(PredictorShell, Node):
    """The plain predictor node (``ros2 run driving_intention predictor``): configured and active from
    its constructor; StartupError when a parameter, the model or the lane map is wrong."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._declare()
        self._configure()
        self._activate()


def main(argv=None) -> int:
    return run(PredictorNode, argv, "predictor")


if __name__ == "__main__":
    import sys
    sys.exit(main())
