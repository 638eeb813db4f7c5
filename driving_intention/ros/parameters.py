"""The predictor node's parameters: names, defaults, descriptions, which may change while the node runs,
and the checks a value must pass -- at start-up (or a lifecycle configure) and on `ros2 param set`.

Read-only parameters (the model, the lane map file, topics, QoS, the window's shape) are declared
read-only, so `ros2 param set` on them is refused by ROS with "Trying to set a read-only parameter".
Every other parameter is live: a new value is checked like at start-up, refused with the reason (the old
value kept) or applied from the next cycle.
"""
from __future__ import annotations

import math

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from ..online import OnlineConfig
from .affinity import AffinityError, check_cores

EXECUTORS = ("single_threaded", "events")
INPUT_TYPES = {"tracked_vehicles": "driving_intention_msgs/msg/TrackedVehicleArray",
               "tracked_objects": "autoware_perception_msgs/msg/TrackedObjects",
               "odometry": "nav_msgs/msg/Odometry"}
# autoware_perception_msgs/ObjectClassification's labels (its .msg constants), by the names vehicle_labels takes
OBJECT_LABELS = {"unknown": 0, "car": 1, "truck": 2, "bus": 3, "trailer": 4, "motorcycle": 5, "bicycle": 6,
                 "pedestrian": 7, "animal": 8, "hazard": 9, "over_drivable": 10, "under_drivable": 11}

# name: (default, description)
PARAMETERS = {
    "model_file": ("", "model file (.npz); empty = the bundled default config/models/default.npz"),
    "lane_map_file": ("lanes/us101_ngsim_12ft.yaml", "lane map: a YAML/JSON lane map, a Lanelet2 map (.osm, with "
                      "lanelet2_origin) or an Autoware map folder, absolute or relative to config/; empty = none: the "
                      "node starts without a map and answers every vehicle STATUS_OFF_MAP until one arrives on "
                      "vector_map_topic or lane_map_topic (one of them must then be set)"),
    "lanelet2_origin": ([0.0, 0.0], "[latitude, longitude] of the UTM projection origin of a Lanelet2 lane_map_file "
                                    "(.osm); the map frame is that projection's local metric frame "
                                    "(docs/lanelet2.md); [0.0, 0.0] = not set, which an .osm map refuses; YAML/JSON "
                                    "maps ignore it"),
    "input_type": ("tracked_vehicles", "tracked_vehicles (TrackedVehicleArray), tracked_objects (Autoware's "
                                       "autoware_perception_msgs/TrackedObjects) or odometry (nav_msgs/Odometry)"),
    "input_topic": ("tracked_vehicles", "topic of the TrackedVehicleArray input (input_type tracked_objects: of the "
                                        "TrackedObjects input)"),
    "odometry_topic": ("v2v/odometry", "topic of Odometry input (one vehicle per message, child_frame_id = id)"),
    "output_topic": ("vehicle_intentions", "topic of the VehicleIntentionArray output"),
    "predicted_objects_topic": ("predicted_objects", "input_type tracked_objects: topic of the "
                                "autoware_perception_msgs/PredictedObjects output, one per input message with its "
                                "header, every input object in order: a predicted vehicle gets a path per intention "
                                "the lanes allow (confidence = its probability; the first pose the object's at the "
                                "stamp), every other object one constant-velocity path of confidence 1"),
    "vehicle_labels": ("car,truck,bus,trailer,motorcycle", "input_type tracked_objects: the objects predicted, by "
                       "their most probable classification, as comma-separated ObjectClassification label names "
                       "(unknown, car, truck, bus, trailer, motorcycle, bicycle, pedestrian, animal, hazard, "
                       "over_drivable, under_drivable)"),
    "lane_map_topic": ("", "std_msgs/String with a lane map (YAML/JSON; reliable, transient local, depth 1): each "
                           "one, checked as at start-up, replaces the current map and restarts all windows; empty = no "
                           "subscription (a lane_map_file alone is never replaced)"),
    "vector_map_topic": ("", "autoware_map_msgs/LaneletMapBin with Autoware's Lanelet2 map (Autoware: /map/vector_map; "
                             "reliable, transient local, depth 1): each one, read in its header's frame "
                             "(docs/lanelet2.md) and checked as at start-up, replaces the current map and restarts all "
                             "windows; empty = no subscription"),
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
    "executor": ("single_threaded", "rclpy executor: single_threaded (SingleThreadedExecutor) or events "
                                    "(rclpy.experimental.EventsExecutor, C++ event queue)"),
    "cpu_affinity": ("", "cores of the thread that runs the prediction cycle, as taskset -c lists them (e.g. \"1\" "
                         "or \"2-3\"); the node's other threads (the middleware's) move to the process's other cores "
                         "(Linux); \"\" = not pinned"),
    "vehicle_partition": ("0/1", "\"i/n\": answer only the vehicles whose id's CRC-32 is i modulo n, with every "
                                 "vehicle as surrounding context, so n predictors share one feed; \"0/1\" = all. "
                                 "With a model without surrounding-vehicle features (the default) a predictor takes "
                                 "in only its own vehicles: the others are checked, counted and tracked by theirs"),
    "publish_paths": (True, "fill VehicleIntention.paths: a predicted path per intention the lane topology allows"),
    "path_horizon_s": (5.0, "predicted paths reach this far ahead of the window end [s]"),
    "path_step_s": (0.5, "time between the poses of a predicted path [s]"),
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


# fixed once the node is configured: what it loads, what it connects to, the shape of its windows
READ_ONLY = frozenset({
    "model_file", "lane_map_file", "lanelet2_origin", "vehicle_partition", "executor", "cpu_affinity", "input_type", "input_topic", "odometry_topic", "output_topic",
    "predicted_objects_topic", "vehicle_labels",
    "lane_map_topic", "vector_map_topic", "markers_topic", "diagnostics_topic", "input_qos", "input_qos_depth", "frame_id", "step_s",
    "window_steps", "smooth_s", "grid_s"})
LIVE = tuple(k for k in PARAMETERS if k not in READ_ONLY)

# OnlineConfig fields that come from parameters of the same name
_ONLINE_FLOAT = ("step_s", "smooth_s", "stale_s", "max_gap_s", "max_extrapolation_s", "reorder_allowance_s", "grid_s",
                 "hysteresis", "ood_window_s", "ood_warn_share", "path_horizon_s", "path_step_s")
_ONLINE_INT = ("window_steps", "min_covered_steps", "max_vehicles", "ood_min_answers")


def typed_parameters(values: dict) -> dict:
    """Every parameter's value checked against its default's type; StartupError names the first bad one."""
    return {name: _typed(name, values[name], default) for name, (default, _) in PARAMETERS.items()}


def check(p: dict) -> OnlineConfig:
    """Check parameter values (already typed) that do not need the model or the lane map; returns the
    OnlineConfig they make (still to be validated against the model by OnlinePredictor). StartupError
    says which parameter is wrong and why."""
    for k in ("input_type", "input_topic", "odometry_topic", "output_topic", "predicted_objects_topic", "frame_id",
              "input_qos"):
        if not isinstance(p[k], str) or (p[k] == "" and k != "frame_id"):
            raise StartupError(f"parameter {k} must be a non-empty string, got {p[k]!r}")
    if p["executor"] not in EXECUTORS:
        raise StartupError(f"parameter executor must be one of {list(EXECUTORS)}, got {p['executor']!r}")
    try:
        check_cores(p["cpu_affinity"])
    except AffinityError as exc:
        raise StartupError(f"parameter cpu_affinity: {exc}") from None
    if p["input_type"] not in INPUT_TYPES:
        raise StartupError(f"parameter input_type must be one of {sorted(INPUT_TYPES)}, got {p['input_type']!r}")
    vehicle_label_values(p["vehicle_labels"])
    if p["input_type"] == "tracked_objects" and partition(p["vehicle_partition"]) != (0, 1):
        raise StartupError(f"parameter vehicle_partition {p['vehicle_partition']!r}: input_type tracked_objects "
                           f"answers every object of a message in one PredictedObjects, so it needs \"0/1\"")
    lp = p["log_prior"]
    if not isinstance(lp, (list, tuple)) or len(lp) != 3:
        raise StartupError(f"parameter log_prior must be a list of 3 numbers, got {lp!r}")
    if not all(math.isfinite(v) for v in lp):
        raise StartupError(f"parameter log_prior must be finite numbers, got {lp!r}")
    lanelet2_origin(p)
    if not p["lane_map_file"] and not p["vector_map_topic"] and not p["lane_map_topic"]:
        raise StartupError("parameter lane_map_file is empty and neither vector_map_topic nor lane_map_topic is set: "
                           "the node would have no lane map")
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
    if p["input_qos_depth"] < 1:
        raise StartupError(f"parameter input_qos_depth must be a positive integer, got {p['input_qos_depth']!r}")
    for k in ("markers_topic", "diagnostics_topic"):
        if p[k] == "":
            raise StartupError(f"parameter {k} must be a non-empty string")
    qos(p["input_qos"], int(p["input_qos_depth"]))
    return OnlineConfig(**{k: float(p[k]) for k in _ONLINE_FLOAT}, **{k: int(p[k]) for k in _ONLINE_INT},
                        paths=bool(p["publish_paths"]), partition=partition(p["vehicle_partition"]),
                        log_prior=None if all(float(v) == 0.0 for v in lp) else [float(v) for v in lp])


def lanelet2_origin(p: dict) -> tuple[float, float] | None:
    """The lanelet2_origin parameter as (latitude, longitude), None when not set ([0.0, 0.0]); StartupError
    unless it is 2 finite numbers with the latitude in [-90, 90] and the longitude in [-180, 180]."""
    o = p["lanelet2_origin"]
    if not isinstance(o, (list, tuple)) or len(o) != 2:
        raise StartupError(f"parameter lanelet2_origin must be [latitude, longitude] (2 numbers), got {o!r}")
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in o):
        raise StartupError(f"parameter lanelet2_origin must be 2 finite numbers, got {o!r}")
    lat, lon = float(o[0]), float(o[1])
    if not -90.0 <= lat <= 90.0:
        raise StartupError(f"parameter lanelet2_origin: the latitude must be in [-90, 90], got {lat!r}")
    if not -180.0 <= lon <= 180.0:
        raise StartupError(f"parameter lanelet2_origin: the longitude must be in [-180, 180], got {lon!r}")
    return None if (lat, lon) == (0.0, 0.0) else (lat, lon)


def vehicle_label_values(text: str) -> tuple:
    """The vehicle_labels parameter (comma-separated ObjectClassification label names, any case) as the sorted
    label values; StartupError naming an unknown name, or for an empty list."""
    names = [v.strip().lower() for v in str(text).split(",")]
    names = [v for v in names if v]
    if not names:
        raise StartupError(f"parameter vehicle_labels must name at least one label of {list(OBJECT_LABELS)}, "
                           f"got {text!r}")
    unknown = [v for v in names if v not in OBJECT_LABELS]
    if unknown:
        raise StartupError(f"parameter vehicle_labels: unknown label name(s) {unknown}; the names are "
                           f"{', '.join(OBJECT_LABELS)}")
    return tuple(sorted({OBJECT_LABELS[v] for v in names}))


def partition(text: str) -> tuple:
    """The vehicle_partition parameter "i/n" as (i, n); StartupError unless 0 <= i < n."""
    try:
        i, n = (int(v) for v in str(text).split("/"))
    except ValueError:
        raise StartupError(f"parameter vehicle_partition must be \"i/n\" (e.g. \"0/2\"), got {text!r}") from None
    if not (1 <= n <= 1024 and 0 <= i < n):
        raise StartupError(f"parameter vehicle_partition {text!r}: need 0 <= i < n <= 1024")
    return i, n


def qos(name: str, depth: int) -> QoSProfile:
    """The input subscription's QoS."""
    if name == "sensor_data":
        return qos_profile_sensor_data
    if name == "reliable":
        return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                          history=HistoryPolicy.KEEP_LAST, depth=depth)
    raise StartupError(f"input_qos must be sensor_data or reliable, got {name!r}")
