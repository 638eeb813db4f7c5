"""Dataset folders (or foreign Odometry bags) -> a self-contained rosbag2, with ``rosbags`` only.

    driving-intention bag --data DIR --out BAG [--storage mcap|sqlite3] [--lane-map FILE] [--topic T]
                          [--rate HZ] [--jitter-ms J] [--drop P] [--latency-jitter-ms L] [--seed S]
                          [--input-type tracked_vehicles|odometry]
                          [--white-m W] [--drift-m D] [--drift-tau-s TAU] [--heading-deg H] [--speed-mps V]
                          [--no-covariance] [--autoware]

No rclpy here: conversion works without a ROS runtime. The bag holds

* ``--topic`` (default ``/tracked_vehicles``): one ``driving_intention_msgs/msg/TrackedVehicleArray``
  per time step, with every vehicle observed then; header.stamp = the data's time (shifted, see
  below), frame_id = the lane map's frame ("map"); pose position + yaw quaternion; has_twist with
  twist.twist.linear.x = speed; length, width; existence_probability 1.0. Inside a segment, gaps of
  more than `FILL_GAP_S` without any vehicle are filled with empty arrays every time step, so a
  node's clock never jumps (the predictor rejects forward jumps of more than 30 s).
* ``/lane_map``: the lane map JSON (`LaneMap.to_dict`) as std_msgs/msg/String, offered QoS
  reliable / transient_local / keep_last 1 (latched), 1 ms before the first frame of its segment.
* ``/driving_intention/ground_truth``: std_msgs/msg/String JSON (latched) with the scenes, their
  time offsets, split groups, vehicles, sizes, lane-map ids and the lane-change events of
  samples.label_series (EVALUATION.md), so that datasets/rosbag.py rebuilds the scenes and
  replay.py scores without the source data.
* next to the storage file: ``lane_maps/<digest>.json`` (each lane map), ``ground_truth.json`` (the
  same JSON as the topic) and a README.md; the metadata's custom_data names them.

Segments and time: scenes that share one lane map and one absolute clock (the NGSIM per-vehicle
CSV set: one vehicle per file, times ~1.1e9 s) are merged into ONE timeline with their own stamps.
Otherwise (CommonRoad: each scene has its own lanelet map and a clock starting at 0) the scenes go
one after another: scene i is shifted by an offset (a multiple of 0.5 s, so the 0.5 s window grid
is kept) that starts it `SCENE_GAP_S` after scene i-1 ended (longer than the node's stale_s, so
every track is dropped between scenes); the first starts at `BASE_S`, so no stamp is ever zero.
bag stamp = original time + offset, per scene, in the ground truth.

Feeds (`Feed`; without any feed option the bag is byte for byte the exact feed above). Real feeds are
neither the data's exact 10 Hz nor its exact positions, so the input messages can be re-timed and
re-observed with errors, all randomness from ``numpy.random.default_rng(seed)`` (the errors' from
generators of their own, see below; the same seed gives the same bag):

* ``--rate HZ``: samples at ``first stamp of the segment + k / rate`` (arrays) with positions, speed and
  heading (on the circle: interpolated cos / sin) interpolated linearly; a track is sampled only inside
  its own time span and not across a gap of more than `FILL_GAP_S`. Arrays are written on the whole grid
  (empty ones where no vehicle is present). Without ``--rate`` the data's own times are kept.
* ``--jitter-ms J``: each stamp moved by uniform noise in [-J, +J] ms (arrays: one per message; the
  states stay those of the nominal time, as with a badly stamped sensor); stamps are kept strictly
  increasing per vehicle (a stamp jittered to or before its predecessor is moved just after it).
* ``--drop P``: each message dropped with probability P (a whole array; each Odometry message
  independently).
* ``--latency-jitter-ms L``: record (log) time = stamp + uniform [0, L] ms; messages are written in
  record-time order, so they can arrive out of stamp order, as over a real network.
* ``--input-type odometry``: one ``nav_msgs/msg/Odometry`` per vehicle and sample on `ODOMETRY_TOPIC`
  (header.frame_id = the lane map's frame, child_frame_id = vehicle id, pose position + yaw quaternion,
  twist.twist.linear.x = speed), the vehicles de-synchronised: each gets its own clock phase uniform in
  [0, 1/rate) (rate default 10 Hz), its samples at t0_vehicle + phase + k / rate.

* errors of the positions, headings and speeds (`Feed.error`, an `estimation.error_model.ErrorModel`), as
  a tracker (white) or a GNSS-based V2X unit (slowly drifting) measures them:
  ``--white-m W`` independent Gaussian position error per message and axis, std W m; ``--drift-m D``
  ``--drift-tau-s TAU`` a first-order Gauss-Markov position error per vehicle and axis, std D m,
  correlation time TAU s (default 20); ``--heading-deg H`` white heading error, std H degrees;
  ``--speed-mps V`` white speed error, std V m/s (speeds stay >= 0). The error is applied to each
  vehicle's sequence of samples AFTER the re-timing, at their nominal times (the data's own times
  without --rate; for Odometry each vehicle's own de-synchronised times), before any is dropped (the
  drift goes on between the messages that arrive); stamps keep their jitter as without the error. Its
  randomness comes from a generator of its own per scene and vehicle,
  ``default_rng([seed, 7, crc32(scene id), crc32(vehicle id)])``, so the timing draws (jitter, drop,
  latency, phases) are those of the same feed without the error. The messages report the error in
  their covariances (PoseWithCovariance.covariance[0] = [7] = position variance white^2 + drift^2,
  [35] = yaw variance; TwistWithCovariance.covariance[0] = speed variance; all else 0) unless
  ``--no-covariance`` (all zero, as many trackers and V2X units send them).

Autoware bags (``--autoware``, `write_bag(autoware=True)`): the input messages are Autoware's tracker
output instead, as an Autoware system would record it, WITHOUT our ground truth (replay labels such a
bag from its tracks, like any recorded drive: ``samples_source`` "labelled_from_tracks"):

* `TRACKED_OBJECTS_TOPIC` (``/perception/object_recognition/tracking/objects``): one
  ``autoware_perception_msgs/msg/TrackedObjects`` per time step (the same steps, fillers and feed options
  as the arrays above; not with ``--input-type odometry``); per vehicle one TrackedObject: object_id.uuid
  = the first 16 bytes of md5("driving_intention/<scene id>/<vehicle id>") (deterministic, unique per
  scene; ``object_ids.json`` next to the bag maps them back), existence_probability 1, one
  classification of probability 1 -- CAR, or TRUCK for a length of `TRUCK_LENGTH_M` or more -- the pose
  with covariance (position, yaw quaternion; the covariances as above), the twist in the object's frame
  (linear.x = speed, all else 0) with its covariance, a zero acceleration, orientation_availability
  AVAILABLE, is_stationary false, shape BOUNDING_BOX with dimensions (length, width, `HEIGHT_M`);
* ``/lane_map`` as above (the lane map JSON our node reads), and, when autoware_map_msgs' .msg files and
  the lanelet2 package are there, the same map as Autoware's map loader publishes it: an
  ``autoware_map_msgs/msg/LaneletMapBin`` on `VECTOR_MAP_TOPIC` (``/map/vector_map``, latched; data = the
  bytes ``lanelet2.io.write`` writes for the map lanelet2_export.py builds from the lane map; what that
  map cannot express -- neighbours whose facing bounds do not coincide -- is listed in the README);
* the Autoware message types come from the .msg files of autoware_perception_msgs / autoware_map_msgs
  (`autoware_msg_dir`: AUTOWARE_MSGS_DIR, ../shared/vendor/autoware_msgs, or the ones an install put in
  share/), parsed by rosbags' typesys; nothing of them is copied into this package.

A re-timed bag's ground truth adds ``feed`` (the settings) and ``samples``: the EVALUATION.md samples
of the ORIGINAL scenes (scene, group, vehicle, window end t_end and in bag stamps, label, h, lane,
has_left / has_right), identical for every feed of the same data, which replay.py scores, and
``after_change``: the same for the windows just after a lane change (plus after_k and the change's
direction; reported apart, EVALUATION.md); its scenes'
``observations`` / ``first_ns`` / ``last_ns`` describe what the bag holds (``original_*`` the data).
Reading such a bag back (datasets/rosbag.py) gives the re-timed (and noisy) tracks.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field, fields
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..datasets.rosbag import (GROUND_TRUTH_FORMAT, GROUND_TRUTH_TOPIC, GROUND_TRUTH_VERSION, INPUT_TOPIC,
                               LANE_MAP_TOPIC, NS, ODOMETRY_TOPIC, ODOMETRY_TYPE, STRING_TYPE, TRACKED_TYPE, stamp_ns,
                               time_restore_method)
from ..estimation.error_model import ErrorModel, ErrorModelError, vehicle_rng
from ..lanes import LaneMap
from ..resample import states_at, track_windows, window_len
from ..tracks import Scene

REPO = Path(__file__).resolve().parents[2]
MSG_PACKAGE = "driving_intention_msgs"
BASE_S = 1_000_000.0          # first stamp of re-timed scenes (a multiple of 0.5 s)
SCENE_GAP_S = 5.0             # between re-timed scenes: > the node's stale_s (2 s), < its 30 s jump limit
FILL_GAP_S = 1.0              # longer gaps inside a segment get empty arrays every time step
ABSOLUTE_TIME_S = 1e5         # scenes starting later than this are taken to be on an absolute clock
GRID_NS = 500_000_000         # offsets are multiples of the 0.5 s window step
LANE_MAP_DIR = "lane_maps"
GROUND_TRUTH_FILE = "ground_truth.json"
OBJECT_IDS_FILE = "object_ids.json"          # Autoware bags: uuid -> scene, vehicle
TRACKED_OBJECTS_TOPIC = "/perception/object_recognition/tracking/objects"
TRACKED_OBJECTS_TYPE = "autoware_perception_msgs/msg/TrackedObjects"
VECTOR_MAP_TOPIC = "/map/vector_map"
LANELET_MAP_TYPE = "autoware_map_msgs/msg/LaneletMapBin"
AUTOWARE_PACKAGES = {"autoware_perception_msgs": ("ObjectClassification", "Shape", "TrackedObjectKinematics",
                                                  "TrackedObject", "TrackedObjects"),
                     "autoware_map_msgs": ("LaneletMapBin",)}
CAR, TRUCK = 1, 2                             # autoware_perception_msgs/ObjectClassification
TRUCK_LENGTH_M = 6.0                          # vehicles this long or longer are classified TRUCK
HEIGHT_M = {CAR: 1.5, TRUCK: 3.0}             # shape.dimensions.z
AVAILABLE = 2                                 # TrackedObjectKinematics.orientation_availability


class BagWriteError(ValueError):
    """Bad input for a bag (existing output, unknown storage, colliding vehicle ids, ...)."""


# ---------------------------------------------------------------------- feed settings
INPUT_TYPES = ("tracked_vehicles", "odometry")
DEFAULT_RATE_HZ = 10.0        # odometry feeds without --rate
MIN_STEP_NS = 1_000           # jittered stamps of one vehicle stay at least this far apart


@dataclass(frozen=True)
class Feed:
    """How the data is fed (module docstring, "Feeds"). The default is the exact feed: every observation
    of the data at its own time, no loss, recorded at its stamp (the bag of every earlier version)."""

    rate: float | None = None          # resample to this rate [Hz]; None = the data's own times
    jitter_ms: float = 0.0             # each stamp moved by U[-J, +J] ms
    drop: float = 0.0                  # each message dropped with this probability
    latency_jitter_ms: float = 0.0     # record (log) time = stamp + U[0, L] ms; messages in record order
    seed: int = 0                      # numpy.random.default_rng(seed): the same seed gives the same bag
    input_type: str = "tracked_vehicles"   # tracked_vehicles (TrackedVehicleArray) | odometry (nav_msgs/Odometry)
    error: ErrorModel = ErrorModel()   # position / heading / speed errors (and whether the covariances say so)

    @property
    def exact(self) -> bool:
        return (self.rate is None and self.jitter_ms == 0 and self.drop == 0 and self.latency_jitter_ms == 0
                and self.input_type == "tracked_vehicles" and self.error.clean)

    @property
    def period_s(self) -> float | None:
        """The nominal feed period (None: the data's own spacing)."""
        if self.rate is not None:
            return 1.0 / self.rate
        return 1.0 / DEFAULT_RATE_HZ if self.input_type == "odometry" else None

    def validate(self) -> "Feed":
        def bad(text):
            raise BagWriteError(f"feed: {text}")
        if self.input_type not in INPUT_TYPES:
            bad(f"--input-type must be one of {', '.join(INPUT_TYPES)}, got {self.input_type!r}")
        if self.rate is not None and not (math.isfinite(self.rate) and 0.1 <= self.rate <= 1000):
            bad(f"--rate must be in [0.1, 1000] Hz, got {self.rate}")
        for name in ("jitter_ms", "latency_jitter_ms"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 10_000):
                bad(f"--{name.replace('_', '-')} must be in [0, 10000] ms, got {v}")
        if not (math.isfinite(self.drop) and 0 <= self.drop < 1):
            bad(f"--drop must be in [0, 1), got {self.drop}")
        if int(self.seed) != self.seed:
            bad(f"--seed must be an integer, got {self.seed}")
        if not isinstance(self.error, ErrorModel):
            bad(f"error must be an ErrorModel, got {type(self.error).__name__}")
        try:
            self.error.validate()
        except ErrorModelError as exc:
            text = str(exc)
            for f in fields(ErrorModel):       # its messages name the fields: name the options instead
                if text.startswith(f.name + " "):
                    text = ERROR_OPTIONS[f.name] + text[len(f.name):]
                    break
            bad(text)
        return self

    def to_dict(self) -> dict:
        return {"rate_hz": self.rate, "jitter_ms": self.jitter_ms, "drop": self.drop,
                "latency_jitter_ms": self.latency_jitter_ms, "seed": int(self.seed), "input_type": self.input_type,
                "period_s": self.period_s, "error": self.error.to_dict()}

    def describe(self) -> str:
        if self.exact:
            return "exact (the data's own times, no loss)"
        parts = [self.input_type, f"{self.rate:g} Hz" if self.rate else
                 (f"{DEFAULT_RATE_HZ:g} Hz" if self.input_type == "odometry" else "the data's times")]
        if self.input_type == "odometry":
            parts.append("each vehicle on its own clock phase")
        if self.jitter_ms:
            parts.append(f"stamp jitter +-{self.jitter_ms:g} ms")
        if self.drop:
            parts.append(f"{self.drop:.0%} dropped")
        if self.latency_jitter_ms:
            parts.append(f"latency 0-{self.latency_jitter_ms:g} ms")
        if not self.error.clean:
            parts.append(f"errors: {self.error.describe()}")
        return ", ".join(parts) + f", seed {int(self.seed)}"


# the ErrorModel fields' options of `driving-intention bag` (--no-covariance sets covariance false)
ERROR_OPTIONS = {"white_m": "--white-m", "drift_m": "--drift-m", "drift_tau_s": "--drift-tau-s",
                 "heading_deg": "--heading-deg", "speed_mps": "--speed-mps", "covariance": "covariance"}


# ---------------------------------------------------------------------- types and QoS
def msg_dir() -> Path:
    """Where the .msg files of driving_intention_msgs are (source checkout, else the install)."""
    for d in (REPO / "msg_defs" / "msg", Path(sys.prefix) / "share" / MSG_PACKAGE / "msg"):
        if d.is_dir() and any(d.glob("*.msg")):
            return d
    raise FileNotFoundError(f"no .msg files of {MSG_PACKAGE} (looked in msg_defs/msg and {sys.prefix}/share)")


@lru_cache(maxsize=1)
def typestore():
    """The ROS 2 Jazzy type store plus driving_intention_msgs from its .msg files."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for f in sorted(msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"{MSG_PACKAGE}/msg/{f.stem}"))
    ts.register(types)
    return ts


def autoware_msg_dir(package: str) -> Path | None:
    """Where the .msg files of an Autoware message package are: $AUTOWARE_MSGS_DIR/<package>/msg, the vendored
    ../shared/vendor/autoware_msgs/<package>/msg, or an install's share/<package>/msg; None when nowhere."""
    import os
    roots = [Path(os.environ["AUTOWARE_MSGS_DIR"])] if os.environ.get("AUTOWARE_MSGS_DIR") else []
    roots.append(REPO.parent / "shared" / "vendor" / "autoware_msgs")
    for d in [r / package / "msg" for r in roots] + [Path(sys.prefix) / "share" / package / "msg"]:
        if d.is_dir() and any(d.glob("*.msg")):
            return d
    return None


@lru_cache(maxsize=1)
def autoware_typestore():
    """(type store with driving_intention_msgs and Autoware's TrackedObjects (+ LaneletMapBin when its .msg is
    found), whether LaneletMapBin is registered). BagWriteError without autoware_perception_msgs' .msg files."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for f in sorted(msg_dir().glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"{MSG_PACKAGE}/msg/{f.stem}"))
    have_map = False
    for package, names in AUTOWARE_PACKAGES.items():
        d = autoware_msg_dir(package)
        if d is None or not all((d / f"{n}.msg").is_file() for n in names):
            if package == "autoware_perception_msgs":
                raise BagWriteError("--autoware needs the .msg files of autoware_perception_msgs: set "
                                    "AUTOWARE_MSGS_DIR to a checkout of autowarefoundation/autoware_msgs (or put it "
                                    "in ../shared/vendor/autoware_msgs)")
            continue
        for n in names:
            types.update(get_types_from_msg((d / f"{n}.msg").read_text(), f"{package}/msg/{n}"))
        have_map = have_map or package == "autoware_map_msgs"
    ts.register(types)
    return ts, have_map


def object_uuid(scene_id: str, vehicle_id: str) -> bytes:
    """The 16-byte uuid of a vehicle of a scene in an Autoware bag (deterministic; never all zero)."""
    import hashlib
    d = hashlib.md5(f"driving_intention/{scene_id}/{vehicle_id}".encode()).digest()
    return d if any(d) else b"\x01" + d[1:]


def qos(latched: bool, depth: int = 1):
    """A rosbag2 offered-QoS record: reliable, transient_local (latched) or volatile, keep_last."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


# ---------------------------------------------------------------------- planning
@dataclass
class Segment:
    """Scenes that share one lane map and one bag timeline."""

    index: int
    lane_map: LaneMap
    lane_map_id: str
    scenes: list = field(default_factory=list)    # (scene index, Scene, offset_ns)


def _digest(lane_map: LaneMap, cache: dict) -> str:
    key = id(lane_map)
    if key not in cache:
        cache[key] = (lane_map, lane_map.digest())
    return cache[key][1]


def plan_segments(scenes: list[Scene], merge: bool | None = None, base_s: float = BASE_S,
                  gap_s: float = SCENE_GAP_S) -> tuple[list[Segment], bool]:
    """Segments of the bag and whether the scenes were merged into one timeline (see module doc)."""
    scenes = [sc for sc in scenes if any(len(tr) for tr in sc.tracks)]
    if not scenes:
        raise BagWriteError("no scene with any vehicle observation to write")
    sids = [sc.scene_id for sc in scenes]
    if len(set(sids)) != len(sids):
        dup = sorted({x for x in sids if sids.count(x) > 1})[:5]
        raise BagWriteError(f"repeated scene ids {dup}: a bag names each scene once (its samples are found by it)")
    cache: dict = {}
    digests = [_digest(sc.lane_map, cache) for sc in scenes]
    ids = [tr.vehicle_id for sc in scenes for tr in sc.tracks]
    unique_ids = len(set(ids)) == len(ids)
    if merge is None:
        merge = len(set(digests)) == 1 and min(sc.t_start for sc in scenes) >= ABSOLUTE_TIME_S and unique_ids
    elif merge and (len(set(digests)) != 1 or not unique_ids):
        raise BagWriteError("scenes can only be merged into one timeline when they share one lane map and "
                            "no vehicle id repeats")
    if merge:
        seg = Segment(0, scenes[0].lane_map, digests[0])
        seg.scenes = [(i, sc, 0) for i, sc in enumerate(scenes)]
        return [seg], True
    out = []
    cursor = stamp_ns(base_s)
    gap = stamp_ns(gap_s)
    for i, sc in enumerate(scenes):
        start = stamp_ns(sc.t_start)
        off = -((start - cursor) // GRID_NS) * GRID_NS        # smallest multiple of 0.5 s with start+off >= cursor
        out.append(Segment(i, sc.lane_map, digests[i], [(i, sc, off)]))
        cursor = off + stamp_ns(sc.t_end) + gap
    return out, False


# ---------------------------------------------------------------------- messages
class _Encoder:
    """TrackedVehicleArray / String CDR bytes with the rosbags type store."""

    def __init__(self, ts=None):
        self.ts = ts if ts is not None else typestore()
        T = self.ts.types
        self.Time = T["builtin_interfaces/msg/Time"]
        self.Header = T["std_msgs/msg/Header"]
        self.String = T["std_msgs/msg/String"]
        self.Point = T["geometry_msgs/msg/Point"]
        self.Quaternion = T["geometry_msgs/msg/Quaternion"]
        self.Pose = T["geometry_msgs/msg/Pose"]
        self.PoseCov = T["geometry_msgs/msg/PoseWithCovariance"]
        self.Vector3 = T["geometry_msgs/msg/Vector3"]
        self.Twist = T["geometry_msgs/msg/Twist"]
        self.TwistCov = T["geometry_msgs/msg/TwistWithCovariance"]
        self.Vehicle = T[f"{MSG_PACKAGE}/msg/TrackedVehicle"]
        self.Array = T[TRACKED_TYPE]
        self.zero36 = np.zeros(36, dtype=np.float64)
        self.zero3 = self.Vector3(x=0.0, y=0.0, z=0.0)

    def header(self, ns: int, frame_id: str):
        return self.Header(stamp=self.Time(sec=ns // NS, nanosec=ns % NS), frame_id=frame_id)

    def covariances(self, cov) -> tuple:
        """(pose covariance[36], twist covariance[36]) of a (position variance, yaw variance, speed variance)
        triple: [0] = [7] = position, [35] = yaw; twist [0] = speed; all else 0 (None: all zero)."""
        if cov is None or not np.any(cov):
            return self.zero36, self.zero36
        pose = np.zeros(36, dtype=np.float64)
        pose[0] = pose[7] = cov[0]
        pose[35] = cov[1]
        twist = np.zeros(36, dtype=np.float64)
        twist[0] = cov[2]
        return pose, twist

    def pose_twist(self, x, y, h, v):
        """The Pose (position, yaw h) and the Twist (forward speed v) of one vehicle."""
        pose = self.Pose(position=self.Point(x=float(x), y=float(y), z=0.0),
                         orientation=self.Quaternion(x=0.0, y=0.0, z=math.sin(h / 2.0), w=math.cos(h / 2.0)))
        return pose, self.Twist(linear=self.Vector3(x=float(v), y=0.0, z=0.0), angular=self.zero3)

    def array(self, ns: int, frame_id: str, vehicles: list) -> bytes:
        """vehicles: (id, x, y, heading, speed, length, width[, cov]) tuples; cov = (position variance, yaw
        variance, speed variance) for the covariances (`covariances`), absent or None = all zero."""
        out = []
        for vt in vehicles:
            vid, x, y, h, v, length, width = vt[:7]
            pose_cov, twist_cov = self.covariances(vt[7] if len(vt) > 7 else None)
            pose, twist = self.pose_twist(x, y, h, v)
            out.append(self.Vehicle(id=str(vid), pose=self.PoseCov(pose=pose, covariance=pose_cov), has_twist=True,
                                    twist=self.TwistCov(twist=twist, covariance=twist_cov), length=float(length),
                                    width=float(width), existence_probability=1.0))
        msg = self.Array(header=self.header(ns, frame_id), vehicles=out)
        return bytes(self.ts.serialize_cdr(msg, TRACKED_TYPE))

    def odometry(self, ns: int, frame_id: str, vid, x, y, h, v, cov=None) -> bytes:
        T = self.ts.types
        pose_cov, twist_cov = self.covariances(cov)
        pose, twist = self.pose_twist(x, y, h, v)
        msg = T[ODOMETRY_TYPE](header=self.header(ns, frame_id), child_frame_id=str(vid),
                               pose=self.PoseCov(pose=pose, covariance=pose_cov),
                               twist=self.TwistCov(twist=twist, covariance=twist_cov))
        return bytes(self.ts.serialize_cdr(msg, ODOMETRY_TYPE))

    def string(self, text: str) -> bytes:
        return bytes(self.ts.serialize_cdr(self.String(data=text), STRING_TYPE))

    def objects(self, ns: int, frame_id: str, vehicles: list, uuids: dict) -> bytes:
        """An autoware_perception_msgs/TrackedObjects of vehicle tuples (as `array`); ``uuids``: vehicle id ->
        16 bytes (module docstring, "Autoware bags")."""
        T = self.ts.types
        P = "autoware_perception_msgs/msg/"
        accel = T["geometry_msgs/msg/AccelWithCovariance"](
            accel=T["geometry_msgs/msg/Accel"](linear=self.zero3, angular=self.zero3), covariance=self.zero36)
        no_points = T["geometry_msgs/msg/Polygon"](points=[])
        out = []
        for vt in vehicles:
            vid, x, y, h, v, length, width = vt[:7]
            pose_cov, twist_cov = self.covariances(vt[7] if len(vt) > 7 else None)
            pose, twist = self.pose_twist(x, y, h, v)
            label = TRUCK if length >= TRUCK_LENGTH_M else CAR
            kin = T[P + "TrackedObjectKinematics"](
                pose_with_covariance=self.PoseCov(pose=pose, covariance=pose_cov),
                twist_with_covariance=self.TwistCov(twist=twist, covariance=twist_cov),
                acceleration_with_covariance=accel, orientation_availability=AVAILABLE, is_stationary=False)
            shape = T[P + "Shape"](type=0, footprint=no_points,
                                   dimensions=self.Vector3(x=float(length), y=float(width), z=HEIGHT_M[label]))
            out.append(T[P + "TrackedObject"](
                object_id=T["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(uuids[vid], dtype=np.uint8)),
                existence_probability=1.0, classification=[T[P + "ObjectClassification"](label=label, probability=1.0)],
                kinematics=kin, shape=shape))
        msg = T[TRACKED_OBJECTS_TYPE](header=self.header(ns, frame_id), objects=out)
        return bytes(self.ts.serialize_cdr(msg, TRACKED_OBJECTS_TYPE))

    def lanelet_map_bin(self, ns: int, frame_id: str, data: bytes, name: str) -> bytes:
        T = self.ts.types
        msg = T[LANELET_MAP_TYPE](header=self.header(ns, frame_id), version_map_format="", version_map="",
                                  name_map=name, data=np.frombuffer(data, dtype=np.uint8))
        return bytes(self.ts.serialize_cdr(msg, LANELET_MAP_TYPE))


def _segment_frames(seg: Segment, fill_gap_s: float = FILL_GAP_S):
    """(stamp_ns, [(scene#, track, index)]) per time step of a segment, gaps filled with empty steps."""
    ns_all, refs = [], []
    for k, (_, sc, off) in enumerate(seg.scenes):
        for tr in sc.tracks:
            for i, t in enumerate(tr.t):
                ns_all.append(off + stamp_ns(t))
                refs.append((k, tr, i))
    ns_arr = np.array(ns_all, dtype=np.int64)
    order = np.argsort(ns_arr, kind="stable")
    ns_sorted = ns_arr[order]
    uniq, first = np.unique(ns_sorted, return_index=True)
    bounds = np.r_[first, ns_sorted.size]
    dt_ns = stamp_ns(min(sc.dt for _, sc, _ in seg.scenes if sc.dt and sc.dt > 0) or 0.1)
    frames = []
    fillers = 0
    fill = stamp_ns(fill_gap_s)
    for j, ns in enumerate(uniq):
        if frames and ns - frames[-1][0] > fill:
            t = frames[-1][0] + dt_ns
            while t < ns - dt_ns // 2:
                frames.append((int(t), []))
                fillers += 1
                t += dt_ns
        frames.append((int(ns), [refs[order[q]] for q in range(bounds[j], bounds[j + 1])]))
    return frames, fillers


def _events(scene: Scene, with_samples: bool = False):
    """The scene's lane-change events (and, ``with_samples``, its EVALUATION.md samples and its
    after-change windows, target.v1)."""
    from ..samples import LABELS, label_series, scene_after_change, scene_samples
    from ..windows import scene_series

    rel = scene.lane_map.relation_matrix
    out = []
    series = scene_series(scene, "target.v1")
    for s in series:
        events, _, _ = label_series(s, rel)
        for e in events:
            out.append({"vehicle": e.vehicle_id, "t_c": e.t_c, "direction": LABELS[e.label],
                        "from_lane": scene.lane_map.lanes[e.from_lane].lane_id,
                        "to_lane": scene.lane_map.lanes[e.to_lane].lane_id})
    if not with_samples:
        return out
    return out, scene_samples(scene, "target.v1", series=series), scene_after_change(scene, "target.v1",
                                                                                     series=series)


# ---------------------------------------------------------------------- feeds
@dataclass
class _FeedSegment:
    """The messages of one segment under a feed: (record_ns, stamp_ns, [vehicle tuples]) in record order."""

    records: list
    fillers: int = 0
    per_vehicle: dict = field(default_factory=dict)    # vehicle id -> [count, first stamp, last stamp]


class _TrackSampler:
    """States of one track at arbitrary bag times: resample.states_at without smoothing (linear in x, y,
    speed; heading on the circle), not across a gap of more than FILL_GAP_S between two observations."""

    def __init__(self, tr, off: int, scene_id: str = ""):
        from ..windows import track_values
        self.tr = tr
        self.scene_id = scene_id
        self.ns = np.array([off + stamp_ns(t) for t in tr.t], dtype=np.int64)
        self.rel = (self.ns - self.ns[0]) / NS          # seconds from the first observation (precision)
        self.vals = track_values(tr)
        dts = np.diff(self.rel)
        self.k = min(window_len(0.0, FILL_GAP_S, float(dts.min()) if dts.size else 0.1), self.ns.size)

    def at(self, ns: np.ndarray):
        """(mask, x, y, heading, speed) at times ns (inside the track's span)."""
        q = (np.asarray(ns, dtype=np.int64) - self.ns[0]) / NS
        tw, vw = track_windows(self.rel, self.vals, q, self.k)
        st = states_at(tw, vw, q, 0.0, FILL_GAP_S, 0.0)
        return st.covered, st.x, st.y, st.heading, st.speed


def _increasing(ns: np.ndarray) -> np.ndarray:
    """ns made strictly increasing (by at least MIN_STEP_NS) with the least upward moves."""
    if ns.size < 2:
        return ns
    i = np.arange(ns.size, dtype=np.int64) * MIN_STEP_NS
    return np.maximum.accumulate(ns - i) + i


def _noise(rng, n: int, feed: Feed):
    """Per message: stamp jitter [ns], kept (not dropped), latency [ns]; always drawn in this order."""
    jit = np.rint(rng.uniform(-feed.jitter_ms, feed.jitter_ms, n) * 1e6).astype(np.int64) if feed.jitter_ms \
        else np.zeros(n, dtype=np.int64)
    keep = rng.random(n) >= feed.drop
    lat = np.rint(rng.uniform(0.0, feed.latency_jitter_ms, n) * 1e6).astype(np.int64) if feed.latency_jitter_ms \
        else np.zeros(n, dtype=np.int64)
    return jit, keep, lat


def _error_rng(feed: Feed, scene_id: str, vehicle_id) -> np.random.Generator:
    """The generator of one vehicle's errors: its own, so that the feed's timing draws stay as without them
    (the one an offline re-observation with the same seed uses too)."""
    return vehicle_rng(int(feed.seed), scene_id, vehicle_id)


def _observed(feed: Feed, scene_id: str, vehicle_id, ns: np.ndarray, x, y, h, v, mask=None):
    """One vehicle's samples at the nominal bag times ``ns`` (increasing) re-observed with ``feed.error``
    (only those of ``mask``, the others kept): (x, y, heading, speed, cov) with cov (n, 3) = position, yaw and
    speed variance per sample, or None when the messages carry no covariance."""
    x, y, h, v = (np.array(a, dtype=np.float64) for a in (x, y, h, v))
    q = np.arange(x.size) if mask is None else np.flatnonzero(mask)
    cov = np.zeros((x.size, 3)) if feed.error.covariance else None
    if q.size:
        t = (np.asarray(ns, dtype=np.int64)[q] - int(ns[q[0]])) / NS
        rng = _error_rng(feed, scene_id, vehicle_id)
        x[q], y[q], h[q], v[q], c = feed.error.observe(t, x[q], y[q], h[q], v[q], rng)
        if cov is not None:
            cov[q] = c
    return x, y, h, v, cov


def _feed_segment(seg: Segment, frames: list, feed: Feed, rng) -> _FeedSegment:
    """The messages of a segment under ``feed`` (see the module docstring, "Feeds"). Vehicle tuples are
    (id, x, y, heading, speed, length, width, cov) with cov the (position, yaw, speed) variances of the
    message's covariances, or None (all zero)."""
    samplers = [_TrackSampler(tr, off, sc.scene_id) for _, sc, off in seg.scenes for tr in sc.tracks if len(tr)]
    noisy = not feed.error.clean
    per: dict = {}

    def note(vid, ns):
        c = per.get(vid)
        if c is None:
            per[vid] = [1, ns, ns]
        else:
            c[0] += 1
            c[1] = min(c[1], ns)
            c[2] = max(c[2], ns)

    records = []
    fillers = 0
    if feed.input_type == "tracked_vehicles":
        if feed.rate is None:             # the data's own frames (fillers included), states as observed
            nominal = np.array([ns for ns, _ in frames], dtype=np.int64)
            content = [[(tr.vehicle_id, tr.x[i], tr.y[i], tr.heading[i], tr.speed[i], tr.length, tr.width, None)
                        for _, tr, i in refs] for _, refs in frames]
            if noisy:                     # each track's sequence of frames re-observed at its frames' times
                where: dict = {}
                for q, (_, refs) in enumerate(frames):
                    for j, (k, tr, i) in enumerate(refs):
                        where.setdefault(id(tr), (k, tr, []))[2].append((q, j, i))
                for k, tr, at in where.values():
                    qs, js, iz = (np.array(c, dtype=np.int64) for c in zip(*at))
                    x, y, h, v, cov = _observed(feed, seg.scenes[k][1].scene_id, tr.vehicle_id, nominal[qs],
                                                tr.x[iz], tr.y[iz], tr.heading[iz], tr.speed[iz])
                    for r, (q, j) in enumerate(zip(qs.tolist(), js.tolist())):
                        content[q][j] = (tr.vehicle_id, x[r], y[r], h[r], v[r], tr.length, tr.width,
                                         None if cov is None else cov[r])
        else:
            period = stamp_ns(1.0 / feed.rate)
            lo = min(int(sp.ns[0]) for sp in samplers)
            hi = max(int(sp.ns[-1]) for sp in samplers)
            nominal = lo + np.arange((hi - lo) // period + 1, dtype=np.int64) * period
            content = [[] for _ in nominal]
            for sp in samplers:
                k0 = int(-(-(sp.ns[0] - lo) // period))
                k1 = int((sp.ns[-1] - lo) // period)
                if k1 < k0:
                    continue
                ks = np.arange(k0, k1 + 1)
                m, x, y, h, v = sp.at(nominal[ks])
                tr = sp.tr
                cov = None
                if noisy:
                    x, y, h, v, cov = _observed(feed, sp.scene_id, tr.vehicle_id, nominal[ks], x, y, h, v, m)
                for q in np.flatnonzero(m):
                    content[ks[q]].append((tr.vehicle_id, x[q], y[q], h[q], v[q], tr.length, tr.width,
                                           None if cov is None else cov[q]))
        jit, keep, lat = _noise(rng, nominal.size, feed)
        stamps = _increasing(nominal + jit)
        for q in np.flatnonzero(keep):
            vs = content[q]
            st = int(stamps[q])
            records.append((st + int(lat[q]), st, vs))
            fillers += not vs
            for vv in vs:
                note(vv[0], st)
    else:                                  # odometry: one message per vehicle and sample, own clock phase
        period = stamp_ns(feed.period_s)
        for sp in samplers:
            phase = int(rng.integers(0, period))
            t0 = int(sp.ns[0]) + phase
            n = max(0, (int(sp.ns[-1]) - t0) // period + 1)
            nominal = t0 + np.arange(n, dtype=np.int64) * period
            m, x, y, h, v = sp.at(nominal)
            jit, keep, lat = _noise(rng, n, feed)
            stamps = _increasing(nominal + jit)
            tr = sp.tr
            cov = None
            if noisy:                      # at the vehicle's own times, dropped messages included
                x, y, h, v, cov = _observed(feed, sp.scene_id, tr.vehicle_id, nominal, x, y, h, v, m)
            for q in np.flatnonzero(m & keep):
                st = int(stamps[q])
                records.append((st + int(lat[q]), st, [(tr.vehicle_id, x[q], y[q], h[q], v[q], tr.length, tr.width,
                                                        None if cov is None else cov[q])]))
                note(tr.vehicle_id, st)
    records.sort(key=lambda r: (r[0], r[1]))
    return _FeedSegment(records, fillers, per)


def _sample_rows(sc: Scene, samples, off: int) -> list:
    """Ground-truth rows of a scene's samples (GT_SAMPLE_COLUMNS)."""
    out = []
    for i in range(len(samples)):
        h = float(samples.h[i])
        out.append([sc.scene_id, str(sc.group), str(samples.vehicle[i]), float(samples.t_end[i]),
                    off + stamp_ns(samples.t_end[i]), int(samples.y[i]), None if math.isnan(h) else h,
                    str(samples.lane_id[i]), bool(samples.has_left[i]), bool(samples.has_right[i])])
    return out


GT_SAMPLE_COLUMNS = ("scene", "group", "vehicle", "t_end", "stamp_ns", "label", "h", "lane_id", "has_left",
                     "has_right")
GT_AFTER_CHANGE_COLUMNS = GT_SAMPLE_COLUMNS + ("after_k", "change")


def _after_change_rows(sc: Scene, ac, off: int) -> list:
    """Ground-truth rows of a scene's after-change windows (GT_AFTER_CHANGE_COLUMNS)."""
    return [row + [int(ac.after_k[i]), int(ac.change[i])] for i, row in enumerate(_sample_rows(sc, ac, off))]


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (str, int, float, bool)) or o is None:
        return o
    return str(o)


# ---------------------------------------------------------------------- writing
def write_bag(scenes: list[Scene], out: str | Path, storage: str = "mcap", topic: str = INPUT_TOPIC,
              source: dict | None = None, merge: bool | None = None, progress: bool = False,
              feed: Feed | None = None, autoware: bool = False) -> dict:
    """Write scenes as a self-contained bag (module docstring); returns a summary dict.

    ``feed`` (default: exact) re-times the input messages (module docstring, "Feeds"). ``autoware``: Autoware's
    TrackedObjects and map instead, no ground truth (module docstring, "Autoware bags")."""
    from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

    feed = (feed or Feed()).validate()
    exact = feed.exact
    out = Path(out)
    plugins = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
    if storage not in plugins:
        raise BagWriteError(f"storage must be mcap or sqlite3, got {storage!r}")
    if out.exists():
        raise BagWriteError(f"{out} exists already; the bag writer does not overwrite (remove it or pick "
                            "another --out)")
    if not topic.startswith("/"):
        topic = "/" + topic
    odometry = feed.input_type == "odometry"
    if autoware and odometry:
        raise BagWriteError("--autoware writes Autoware's TrackedObjects: not with --input-type odometry")
    if odometry and topic == INPUT_TOPIC:
        topic = ODOMETRY_TOPIC
    if autoware and topic == INPUT_TOPIC:
        topic = TRACKED_OBJECTS_TOPIC
    msgtype = TRACKED_OBJECTS_TYPE if autoware else ODOMETRY_TYPE if odometry else TRACKED_TYPE
    if topic in (LANE_MAP_TOPIC, GROUND_TRUTH_TOPIC, VECTOR_MAP_TOPIC):
        raise BagWriteError(f"--topic {topic} is reserved for the lane map / ground truth")
    segments, merged = plan_segments(scenes, merge=merge)
    vector_map = False
    if autoware:
        ts_aw, vector_map = autoware_typestore()
        enc = _Encoder(ts_aw)
        uuids = [{tr.vehicle_id: object_uuid(sc.scene_id, tr.vehicle_id) for _, sc, _ in seg.scenes for tr in sc.tracks}
                 for seg in segments]
        map_bins, map_notes = _lanelet_map_bins(segments) if vector_map else ({}, ["autoware_map_msgs' .msg files not "
                                                                                   "found: no LaneletMapBin"])
        vector_map = bool(map_bins)
    else:
        enc = _Encoder()
    frame_plan = []
    for seg in segments:
        frames, fillers = _segment_frames(seg)
        frame_plan.append((frames, fillers))
    feed_plan = None
    if not exact:
        rng = np.random.default_rng(int(feed.seed))
        feed_plan = [_feed_segment(seg, frames, feed, rng) for seg, (frames, _) in zip(segments, frame_plan)]
        if any(not fs.records for fs in feed_plan):
            raise BagWriteError("a segment has no input message left under this feed (every message dropped?)")
        first_ns = feed_plan[0].records[0][0]
    else:
        first_ns = frame_plan[0][0][0][0]
    if first_ns <= 2_000_000:
        raise BagWriteError("the data's first stamp is too close to zero for a bag (the node rejects zero stamps)")

    # ground truth
    lane_map_files = {}
    gsegs, gscenes = [], []
    it = [(k, seg, sc, off) for k, seg in enumerate(segments) for (_, sc, off) in seg.scenes]
    if progress:
        from ..progress import bar as tqdm
        it = tqdm(it, desc="lane-change events", unit="scene", leave=False)
    events_total = {"left": 0, "right": 0}
    sample_rows, after_rows = [], []
    for k, seg, sc, off in it:
        tracks = [tr for tr in sc.tracks if len(tr)]
        method, exact_times = time_restore_method([tr.t for tr in tracks], sc.dt)
        if exact or autoware:      # (an Autoware bag lists no samples: replay labels its tracks)
            ev = _events(sc)
        else:
            ev, smp, acw = _events(sc, with_samples=True)
            sample_rows.extend(_sample_rows(sc, smp, off))
            after_rows.extend(_after_change_rows(sc, acw, off))
        for e in ev:
            e["stamp_ns"] = off + stamp_ns(e["t_c"])
            events_total[e["direction"]] += 1
        ns_first = off + min(stamp_ns(tr.t_start) for tr in tracks)
        ns_last = off + max(stamp_ns(tr.t_end) for tr in tracks)
        entry = {
            "scene_id": sc.scene_id, "group": sc.group, "source": sc.source, "dt": sc.dt,
            "meta": _jsonable(sc.meta), "segment": seg.index, "time_offset_ns": off, "time_offset_s": off / NS,
            "time_restore": method, "times_exact": exact_times, "first_ns": ns_first, "last_ns": ns_last,
            "t_start": sc.t_start, "t_end": sc.t_end, "lane_map_id": seg.lane_map_id,
            "vehicles": [tr.vehicle_id for tr in tracks],
            "sizes": {tr.vehicle_id: [tr.length, tr.width] for tr in tracks},
            "observations": int(sum(len(tr) for tr in tracks)), "events": ev}
        if not exact and not autoware:   # what the bag holds of this scene under the feed (datasets/rosbag.py)
            per = feed_plan[k].per_vehicle
            fed = [per[tr.vehicle_id] for tr in tracks if tr.vehicle_id in per]
            entry.update({
                "original_first_ns": ns_first, "original_last_ns": ns_last,
                "original_observations": entry["observations"], "original_time_restore": method,
                "vehicles": [tr.vehicle_id for tr in tracks if tr.vehicle_id in per],
                "observations": int(sum(c[0] for c in fed)),
                "first_ns": min((c[1] for c in fed), default=ns_first),
                "last_ns": max((c[2] for c in fed), default=ns_last),
                "time_restore": "ns", "times_exact": False})
        gscenes.append(entry)
    for k, (seg, (frames, fillers)) in enumerate(zip(segments, frame_plan)):
        fname = f"{LANE_MAP_DIR}/{seg.lane_map_id}.json"
        lane_map_files[seg.lane_map_id] = fname
        g = {"index": seg.index, "lane_map_id": seg.lane_map_id, "lane_map_name": seg.lane_map.name,
             "lane_map_file": fname, "lanes": len(seg.lane_map.lanes),
             "time_offset_ns": seg.scenes[0][2] if len(seg.scenes) == 1 else 0,
             "first_stamp_ns": frames[0][0], "last_stamp_ns": frames[-1][0],
             "frames": len(frames), "filler_frames": fillers,
             "scenes": [sc.scene_id for _, sc, _ in seg.scenes]}
        if not exact:
            recs = feed_plan[k].records
            g.update({"first_stamp_ns": min(r[1] for r in recs), "last_stamp_ns": max(r[1] for r in recs),
                      "first_record_ns": recs[0][0], "last_record_ns": recs[-1][0],
                      "frames": len(recs), "filler_frames": feed_plan[k].fillers})
        gsegs.append(g)
    gt = {
        "format": GROUND_TRUTH_FORMAT, "version": GROUND_TRUTH_VERSION,
        "created_by": "driving-intention bag", "source": _jsonable(source or {}),
        "input_topic": topic, "input_type": msgtype, "lane_map_topic": LANE_MAP_TOPIC,
        "ground_truth_topic": GROUND_TRUTH_TOPIC, "frame_id": segments[0].lane_map.frame_id,
        "merged_timeline": merged, "base_s": BASE_S, "scene_gap_s": SCENE_GAP_S, "fill_gap_s": FILL_GAP_S,
        "label_rule": "samples.label_series on the 0.5 s grid of windows.scene_series (EVALUATION.md)",
        "lane_map_files": lane_map_files, "events_total": events_total,
        "segments": gsegs, "scenes": gscenes,
    }
    if not exact and not autoware:
        gt["feed"] = {**feed.to_dict(), "description": feed.describe()}
        gt["samples"] = {
            "rule": "samples.build_samples of the ORIGINAL scenes (EVALUATION.md; labels do not depend on the "
                    "feature set), stamp_ns = original window end + the scene's offset; replay scores these",
            "smooth_s": 0.5, "columns": list(GT_SAMPLE_COLUMNS), "rows": sample_rows}
        gt["after_change"] = {
            "rule": "samples.build_after_change of the ORIGINAL scenes (EVALUATION.md, windows just after a lane "
                    "change: truth keep, never in the headline metrics); replay reports them apart",
            "smooth_s": 0.5, "columns": list(GT_AFTER_CHANGE_COLUMNS), "rows": after_rows}
    gt_text = json.dumps(gt, separators=(",", ":"))

    writer = Writer(out, version=Writer.VERSION_LATEST, storage_plugin=plugins[storage])
    counts = {"frames": 0, "filler_frames": 0, "lane_maps": 0, "ground_truth": 0, "vehicle_observations": 0}
    try:
        writer.open()
        ts = enc.ts
        c_map = writer.add_connection(LANE_MAP_TOPIC, STRING_TYPE, typestore=ts, offered_qos_profiles=[qos(True)])
        c_vec = writer.add_connection(VECTOR_MAP_TOPIC, LANELET_MAP_TYPE, typestore=ts,
                                      offered_qos_profiles=[qos(True)]) if vector_map else None
        c_in = writer.add_connection(topic, msgtype, typestore=ts, offered_qos_profiles=[qos(False, 10)])
        if not autoware:
            c_gt = writer.add_connection(GROUND_TRUTH_TOPIC, STRING_TYPE, typestore=ts,
                                         offered_qos_profiles=[qos(True)])
            writer.write(c_gt, first_ns - 2_000_000, enc.string(gt_text))
            counts["ground_truth"] += 1
        if autoware:
            counts["vector_maps"] = 0

        def write_map(seg, at_ns):
            writer.write(c_map, at_ns, enc.string(json.dumps(seg.lane_map.to_dict())))
            counts["lane_maps"] += 1
            if c_vec is not None:
                writer.write(c_vec, at_ns, enc.lanelet_map_bin(at_ns, seg.lane_map.frame_id, map_bins[seg.lane_map_id],
                                                               seg.lane_map.name or seg.lane_map_id))
                counts["vector_maps"] += 1

        def encode(k, ns, frame_id, vs):
            return enc.objects(ns, frame_id, vs, uuids[k]) if autoware else enc.array(ns, frame_id, vs)
        bar = None
        if progress:
            from ..progress import bar as tqdm
            total = sum(len(f) for f, _ in frame_plan) if exact else sum(len(fs.records) for fs in feed_plan)
            bar = tqdm(total=total, desc=f"writing {out.name}", unit="msg", leave=False)
        if exact:
            for k, (seg, (frames, fillers)) in enumerate(zip(segments, frame_plan)):
                frame_id = seg.lane_map.frame_id
                write_map(seg, frames[0][0] - 1_000_000)
                for ns, refs in frames:
                    vs = [(tr.vehicle_id, tr.x[i], tr.y[i], tr.heading[i], tr.speed[i], tr.length, tr.width)
                          for _, tr, i in refs]
                    writer.write(c_in, ns, encode(k, ns, frame_id, vs))
                    counts["frames"] += 1
                    counts["vehicle_observations"] += len(vs)
                    if bar is not None:
                        bar.update()
                counts["filler_frames"] += fillers
        else:
            for k, (seg, fs) in enumerate(zip(segments, feed_plan)):
                frame_id = seg.lane_map.frame_id
                write_map(seg, fs.records[0][0] - 1_000_000)
                for rec, ns, vs in fs.records:
                    if odometry:
                        vid, x, y, h, v, _, _, cov = vs[0]
                        writer.write(c_in, rec, enc.odometry(ns, frame_id, vid, x, y, h, v, cov))
                    else:
                        writer.write(c_in, rec, encode(k, ns, frame_id, vs))
                    counts["frames"] += 1
                    counts["vehicle_observations"] += len(vs)
                    if bar is not None:
                        bar.update()
                counts["filler_frames"] += fs.fillers
        if bar is not None:
            bar.close()
        if autoware:
            writer.set_custom_data("driving_intention.format", "autoware (TrackedObjects; no ground truth: replay "
                                                               "labels its tracks)")
            writer.set_custom_data("driving_intention.object_ids_file", OBJECT_IDS_FILE)
            if vector_map:
                writer.set_custom_data("driving_intention.vector_map_topic", VECTOR_MAP_TOPIC)
        else:
            writer.set_custom_data("driving_intention.format", f"{GROUND_TRUTH_FORMAT} v{GROUND_TRUTH_VERSION}")
        writer.set_custom_data("driving_intention.input_topic", topic)
        writer.set_custom_data("driving_intention.lane_map_topic", LANE_MAP_TOPIC)
        if not autoware:
            writer.set_custom_data("driving_intention.ground_truth_topic", GROUND_TRUTH_TOPIC)
            writer.set_custom_data("driving_intention.ground_truth_file", GROUND_TRUTH_FILE)
        writer.set_custom_data("driving_intention.lane_map_files", json.dumps(sorted(set(lane_map_files.values()))))
        if not exact:
            writer.set_custom_data("driving_intention.feed", json.dumps(feed.to_dict()))
        writer.close()
    except WriterError as exc:
        writer.abort()
        raise BagWriteError(f"{out}: {exc}") from None
    except BaseException:
        writer.abort()
        raise
    # files next to the storage file
    (out / LANE_MAP_DIR).mkdir(exist_ok=True)
    for seg in segments:
        p = out / lane_map_files[seg.lane_map_id]
        if not p.exists():
            p.write_text(json.dumps(seg.lane_map.to_dict(), indent=1))
    if autoware:
        ids = [{"uuid": uuids[k][tr.vehicle_id].hex(), "scene": sc.scene_id, "vehicle": tr.vehicle_id,
                "time_offset_ns": off}
               for k, seg in enumerate(segments) for _, sc, off in seg.scenes for tr in sc.tracks]
        (out / OBJECT_IDS_FILE).write_text(json.dumps(
            {"rule": "uuid = md5('driving_intention/<scene id>/<vehicle id>')[:16]; bag stamp = original time + "
                     "time_offset_ns", "objects": ids}, indent=1))
    else:
        (out / GROUND_TRUTH_FILE).write_text(json.dumps(gt, indent=1))
    if exact:
        duration = sum((f[-1][0] - f[0][0]) / NS for f, _ in frame_plan)
        last_s = frame_plan[-1][0][-1][0] / NS
        first_stamp = first_ns
    else:
        duration = sum((g["last_stamp_ns"] - g["first_stamp_ns"]) / NS for g in gsegs)
        last_s = gsegs[-1]["last_stamp_ns"] / NS
        first_stamp = gsegs[0]["first_stamp_ns"]
    summary = {"path": str(out), "storage": storage, "topic": topic, "segments": len(segments),
               "scenes": len(gscenes), "merged_timeline": merged, "lane_maps": len(lane_map_files),
               "first_stamp_s": first_stamp / NS, "last_stamp_s": last_s,
               "data_duration_s": round(duration, 3), "events": events_total, **counts}
    if not exact and not autoware:
        summary.update({"feed": feed.to_dict(), "input_type": msgtype, "samples": len(sample_rows)})
    if autoware:
        summary.update({"input_type": msgtype, "autoware": True, "vector_map_topic": VECTOR_MAP_TOPIC if vector_map
                        else None, "vector_map_notes": map_notes,
                        **({"feed": feed.to_dict()} if not exact else {})})
        (out / "README.md").write_text(_readme_autoware(summary, gt, feed))
    else:
        (out / "README.md").write_text(_readme(summary, gt))
    return summary


def _lanelet_map_bins(segments) -> tuple[dict, list]:
    """Per lane-map id the LaneletMapBin data (lanelet2_export.py), and notes; ({}, [why]) without lanelet2."""
    from ..lanelet2_export import Lanelet2ExportError, lanelet_map_bin
    out, notes = {}, []
    for seg in segments:
        if seg.lane_map_id in out:
            continue
        try:
            data, exp = lanelet_map_bin(seg.lane_map)
        except Lanelet2ExportError as exc:
            return {}, [f"no LaneletMapBin: {exc}"]
        out[seg.lane_map_id] = data
        notes.extend(f"lane map {seg.lane_map_id}: {n}" for n in exp.notes)
    return out, notes


def _readme_autoware(summary: dict, gt: dict, feed: Feed) -> str:
    src = gt.get("source") or {}
    vec = summary["vector_map_topic"]
    notes = summary.get("vector_map_notes") or []
    map_rows = (f"| `{LANE_MAP_TOPIC}` | `{STRING_TYPE}` | reliable, transient_local, keep_last 1 (latched) | "
                "the lane map JSON (`LaneMap.to_dict()`) the driving_intention node reads, 1 ms before the first "
                "frame of its segment |")
    if vec:
        map_rows += (f"\n| `{vec}` | `{LANELET_MAP_TYPE}` | reliable, transient_local, keep_last 1 (latched) | "
                     "the same map as Autoware's map loader publishes it: data = the bytes `lanelet2.io.write` writes "
                     "(.bin) for "
                     "the Lanelet2 map built from the lane map (driving_intention/lanelet2_export.py) |")
        lim = ("\n\nWhat the Lanelet2 map cannot express (Lanelet2 links neighbours by a shared bound and successors "
               "by shared end points; the lane map JSON keeps them):\n\n" + "\n".join(f"* {n}" for n in notes[:40])) \
            if notes else "\n\nThe Lanelet2 map holds every lane, neighbour and successor of the lane map."
    else:
        lim = ("\n\nNo `/map/vector_map` (autoware_map_msgs/LaneletMapBin): " + "; ".join(notes or ["not available"]) +
               ". The lane map is only the `/lane_map` String message above.")
    timing = "the data's exact times" if feed.exact else f"the feed {feed.describe().replace('tracked_vehicles, ', '')}"
    return f"""# driving_intention bag (Autoware)

Written by `driving-intention bag --autoware` from `{src.get('path', '?')}` ({src.get('kind', '?')}):
{summary['scenes']} scenes in {summary['segments']} lane-map segment(s), {summary['frames']} TrackedObjects messages
({summary['filler_frames']} of them empty gap fillers), {summary['vehicle_observations']} objects, at {timing};
the source has {summary['events']['left']} left / {summary['events']['right']} right lane changes. Storage:
{summary['storage']}.

This bag is what an Autoware system would record: Autoware's tracker output and map, and
**no driving_intention ground truth**. `driving-intention replay` labels it from its own tracks
(EVALUATION.md rules against the bag's lane map; `samples_source` "labelled_from_tracks").

## Topics

| topic | type | offered QoS | content |
|---|---|---|---|
| `{summary['topic']}` | `{TRACKED_OBJECTS_TYPE}` | reliable, volatile, keep_last 10 | one message per time step, header.stamp = data time (+ scene offset); per vehicle a TrackedObject: uuid = md5("driving_intention/<scene>/<vehicle>")[:16], classification CAR (TRUCK from {TRUCK_LENGTH_M:g} m length) with probability 1, pose with covariance, twist in the object frame (linear.x = speed), orientation AVAILABLE, shape BOUNDING_BOX (length, width, {HEIGHT_M[CAR]:g} / {HEIGHT_M[TRUCK]:g} m) |
{map_rows}{lim}

## Files next to the bag

* `{LANE_MAP_DIR}/<digest>.json`: every lane map of the bag (the same JSON as on `{LANE_MAP_TOPIC}`).
* `{OBJECT_IDS_FILE}`: which uuid is which vehicle of which scene, and the scene's time offset (bag stamp =
  original time + offset).

## Use

    driving-intention replay THIS_BAG --json replay.json     # through the node (input_type tracked_objects)
    driving-intention evaluate --data THIS_BAG --json ev.json   # the same labels, offline
"""


def _readme(summary: dict, gt: dict) -> str:
    segs = gt["segments"]
    rows = "\n".join(f"| {s['index']} | {', '.join(s['scenes'][:3])}{' ...' if len(s['scenes']) > 3 else ''} | "
                     f"{s['time_offset_ns'] / NS:.1f} | {s['first_stamp_ns'] / NS:.1f} | {s['last_stamp_ns'] / NS:.1f} | "
                     f"{s['frames']} | `{s['lane_map_file']}` |" for s in segs[:60])
    more = f"\n\n({len(segs) - 60} more segments in {GROUND_TRUTH_FILE})" if len(segs) > 60 else ""
    src = gt.get("source") or {}
    text = _readme_exact(summary, gt, rows, more, src)
    feed = gt.get("feed")
    if not feed:
        return text
    per = "per vehicle message" if feed["input_type"] == "odometry" else "per message"
    text = text.replace(f"| `{summary['topic']}` | `{TRACKED_TYPE}` |", f"| `{summary['topic']}` | `{gt['input_type']}` |")
    text = text.replace("one array per time step, header.stamp = data time (+ scene offset)",
                        "the feed below" if feed["input_type"] != "odometry" else
                        "one message per vehicle and sample (child_frame_id = vehicle id), the feed below")
    return text + f"""
## Feed

This bag is NOT the data's exact feed: {feed['description']}.

| setting | value |
|---|---|
| input type | `{feed['input_type']}` ({gt['input_type']}) |
| rate | {f"{feed['rate_hz']:g} Hz (positions, speed, heading on the circle interpolated; a track only inside its own span)" if feed['rate_hz'] else ("10 Hz" if feed['input_type'] == 'odometry' else "the data's own times")} |
| clock phase | {"each vehicle its own, uniform in [0, 1/rate): samples at t0_vehicle + phase + k / rate" if feed['input_type'] == 'odometry' else "one per array"} |
| stamp jitter | uniform in [-{feed['jitter_ms']:g}, +{feed['jitter_ms']:g}] ms {per}, stamps kept strictly increasing per vehicle |
| drop | each message with probability {feed['drop']:g} ({per}) |
| latency jitter | record (log) time = stamp + uniform [0, {feed['latency_jitter_ms']:g}] ms; messages in record-time order |
{_readme_error_rows(feed.get('error') or ErrorModel().to_dict())}
| seed | {feed['seed']} (numpy.random.default_rng; the same seed gives the same bag) |

The scored samples are those of the ORIGINAL data: `samples` in `{GROUND_TRUTH_FILE}` ({len(gt['samples']['rows'])}
windows; scene, vehicle, window end in bag stamps, label, h), identical for every feed of the same data.
`driving-intention replay` scores them; `evaluate --data THIS_BAG` would score the re-timed (noisy) tracks instead.
"""


def _readme_error_rows(e: dict) -> str:
    """The Feed table's rows of the position / heading / speed errors (ErrorModel.to_dict())."""
    m = ErrorModel(**e)
    if m.clean:
        return "| measurement errors | none: the data's positions, headings and speeds (covariances all zero) |"
    cov = (f"reported: pose covariance[0] = [7] = {m.white_m ** 2 + m.drift_m ** 2:g} m^2, [35] = "
           f"{math.radians(m.heading_deg) ** 2:.3g} rad^2; twist covariance[0] = {m.speed_mps ** 2:g} (m/s)^2; "
           "all else 0" if m.covariance else "all zero")
    return f"""| position error, white | Gaussian per message and axis, std {m.white_m:g} m |
| position error, drift | first-order Gauss-Markov per vehicle and axis, std {m.drift_m:g} m, correlation time {m.drift_tau_s:g} s |
| heading error | white Gaussian, std {m.heading_deg:g} degrees |
| speed error | white Gaussian, std {m.speed_mps:g} m/s (speeds stay >= 0) |
| covariances | {cov} |
| error draws | applied after the re-timing at each vehicle's nominal sample times; a generator per scene and vehicle (default_rng([seed, 7, crc32(scene id), crc32(vehicle id)])), so the timing is that of the same feed without errors |"""


def _readme_exact(summary: dict, gt: dict, rows: str, more: str, src: dict) -> str:
    return f"""# driving_intention bag

Written by `driving-intention bag` from `{src.get('path', '?')}` ({src.get('kind', '?')}):
{summary['scenes']} scenes in {summary['segments']} lane-map segment(s), {summary['frames']} input messages
({summary['filler_frames']} of them empty gap fillers), {summary['vehicle_observations']} vehicle observations,
{summary['events']['left']} left / {summary['events']['right']} right lane changes. Storage: {summary['storage']}.

## Topics

| topic | type | offered QoS | content |
|---|---|---|---|
| `{summary['topic']}` | `{TRACKED_TYPE}` | reliable, volatile, keep_last 10 | one array per time step, header.stamp = data time (+ scene offset) |
| `{LANE_MAP_TOPIC}` | `{STRING_TYPE}` | reliable, transient_local, keep_last 1 (latched) | lane map JSON (`LaneMap.to_dict()`), 1 ms before the first frame of its segment |
| `{GROUND_TRUTH_TOPIC}` | `{STRING_TYPE}` | reliable, transient_local, keep_last 1 (latched) | scenes, time offsets, lane-map ids, lane-change events (JSON) |

## Files next to the bag

* `{LANE_MAP_DIR}/<digest>.json`: every lane map of the bag (the same JSON as on `{LANE_MAP_TOPIC}`), named by
  `LaneMap.digest()`; the ground truth's segments say which file belongs to which stretch of time.
* `{GROUND_TRUTH_FILE}`: the ground truth (same content as the topic).

The metadata's `custom_data` names these topics and files too.

## Time

bag stamp = original time + the scene's offset (`time_offset_ns` in the ground truth). Scenes with their
own clock follow each other with {SCENE_GAP_S:.0f} s gaps, starting at {BASE_S:.1f} s, offsets being multiples
of 0.5 s; scenes on one shared absolute clock are merged into one timeline (merged: {summary['merged_timeline']}).

| segment | scenes | offset [s] | first stamp [s] | last stamp [s] | frames | lane map |
|---|---|---|---|---|---|---|
{rows}{more}

## Use

    driving-intention evaluate --data THIS_BAG --json ev.json      # the same samples as the source data
    driving-intention replay THIS_BAG --json replay.json          # through the live predictor node
"""


# ---------------------------------------------------------------------- command
def add_feed_arguments(p) -> None:
    """The feed options of `driving-intention bag` (cli.py)."""
    g = p.add_argument_group("feed (default: the data's exact timing)")
    g.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="resample to this rate (interpolated; odometry default 10)")
    g.add_argument("--jitter-ms", type=float, default=0.0, metavar="J", help="stamp noise uniform in [-J, +J] ms")
    g.add_argument("--drop", type=float, default=0.0, metavar="P", help="drop each message with probability P")
    g.add_argument("--latency-jitter-ms", type=float, default=0.0, metavar="L",
                   help="record time = stamp + uniform [0, L] ms, messages in record order")
    g.add_argument("--seed", type=int, default=0, help="random seed of the feed (same seed, same bag)")
    g.add_argument("--input-type", choices=list(INPUT_TYPES), default="tracked_vehicles",
                   help="TrackedVehicleArray per time step, or nav_msgs/Odometry per vehicle (de-synchronised)")
    e = p.add_argument_group("measurement errors (default: none; applied after the re-timing)")
    e.add_argument("--white-m", type=float, default=0.0, metavar="W",
                   help="white Gaussian position error per message and axis, std W m (a tracker: 0.1-0.5)")
    e.add_argument("--drift-m", type=float, default=0.0, metavar="D",
                   help="slowly drifting (Gauss-Markov) position error per vehicle and axis, std D m (GNSS V2X: 1-2)")
    e.add_argument("--drift-tau-s", type=float, default=20.0, metavar="TAU",
                   help="correlation time of the drift [s] (default 20)")
    e.add_argument("--heading-deg", type=float, default=0.0, metavar="H", help="white heading error, std H degrees")
    e.add_argument("--speed-mps", type=float, default=0.0, metavar="V", help="white speed error, std V m/s")
    e.add_argument("--no-covariance", action="store_true",
                   help="leave the messages' covariances zero (default: they report the error's variances)")
    a = p.add_argument_group("format")
    a.add_argument("--autoware", action="store_true",
                   help="write Autoware's TrackedObjects (on /perception/object_recognition/tracking/objects) and its "
                        "map (LaneletMapBin on /map/vector_map, with /lane_map), no ground truth: replay labels the "
                        "bag from its tracks")


def feed_of_args(args) -> Feed:
    error = ErrorModel(white_m=getattr(args, "white_m", 0.0), drift_m=getattr(args, "drift_m", 0.0),
                       drift_tau_s=getattr(args, "drift_tau_s", 20.0), heading_deg=getattr(args, "heading_deg", 0.0),
                       speed_mps=getattr(args, "speed_mps", 0.0), covariance=not getattr(args, "no_covariance", False))
    return Feed(rate=getattr(args, "rate", None), jitter_ms=getattr(args, "jitter_ms", 0.0),
                drop=getattr(args, "drop", 0.0), latency_jitter_ms=getattr(args, "latency_jitter_ms", 0.0),
                seed=getattr(args, "seed", 0), input_type=getattr(args, "input_type", "tracked_vehicles"),
                error=error).validate()


def cmd_bag(args) -> int:
    import time

    from ..datasets import DatasetError, load_folder
    from ..datasets.rosbag import is_rosbag_folder, read_bag

    t0 = time.time()
    feed = feed_of_args(args)          # bad feed options fail before any data is read
    src = Path(args.data)
    lane_map = LaneMap.load(args.lane_map) if getattr(args, "lane_map", None) else None
    if is_rosbag_folder(src):
        contents = read_bag(src, lane_map=lane_map, progress=True)
        scenes = contents.scenes
        kind = "rosbag"
        print(f"read {src}: {contents.input_type} on {contents.input_topic}, {contents.frames} snapshots, "
              f"{contents.observations} observations, {len(scenes)} scene(s)"
              + (f"; {contents.duplicates} repeated observations dropped" if contents.duplicates else ""))
    else:
        res = load_folder(src, progress=True)
        scenes, kind = res.scenes, res.kind
        if res.errors:
            print(f"note: {len(res.errors)} file(s) of {src} skipped (unreadable)", file=sys.stderr)
        if lane_map is not None:
            for sc in scenes:
                sc.lane_map = lane_map
    if not scenes:
        raise DatasetError(f"{src}: nothing to write")
    autoware = bool(getattr(args, "autoware", False))
    s = write_bag(scenes, args.out, storage=args.storage, topic=args.topic,
                  source={"path": str(src), "kind": kind, "lane_map_file": str(args.lane_map or "")}, progress=True,
                  feed=feed, autoware=autoware)
    if autoware:
        print(f"Autoware bag: TrackedObjects, no ground truth (replay labels its tracks); map on {LANE_MAP_TOPIC}"
              + (f" and {s['vector_map_topic']} (LaneletMapBin)" if s["vector_map_topic"] else
                 f" only ({'; '.join(s['vector_map_notes'])})"))
    elif not feed.exact:
        print(f"feed: {feed.describe()}; {s['samples']} samples of the original data in the ground truth")
    print(f"wrote {s['path']} ({s['storage']}): {s['frames']} {s.get('input_type', TRACKED_TYPE)} on {s['topic']} "
          f"({s['filler_frames']} empty gap fillers), {s['vehicle_observations']} vehicle observations; "
          f"{s['scenes']} scenes in {s['segments']} segment(s) "
          f"({'one merged timeline' if s['merged_timeline'] else f'one after another, {SCENE_GAP_S:.0f} s apart'}), "
          f"{s['lane_maps']} lane map(s) on {LANE_MAP_TOPIC} and in {LANE_MAP_DIR}/; "
          f"lane changes {s['events']['left']} left / {s['events']['right']} right; "
          f"stamps {s['first_stamp_s']:.1f}..{s['last_stamp_s']:.1f} s; {time.time() - t0:.1f} s")
    return 0
