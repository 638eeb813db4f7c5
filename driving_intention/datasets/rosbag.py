"""rosbag2 folders (mcap or sqlite3) -> scenes, with the ``rosbags`` library only (no ROS runtime).

Two kinds of bags are read:

* **Bags written by** ``driving-intention bag`` (ros/bag.py). They hold one
  ``driving_intention_msgs/msg/TrackedVehicleArray`` per time step on the input topic, the lane map
  as a latched ``std_msgs/msg/String`` (lane map JSON) on ``/lane_map`` before the first frame of
  each *segment*, and a ground-truth ``std_msgs/msg/String`` (JSON) on
  ``/driving_intention/ground_truth`` that lists the original scenes: their ids, split groups,
  time offsets (bag stamp = original time + offset), vehicles, sizes and lane-change events. The
  scenes come back exactly as the dataset reader produced them: same ids, groups, vehicles, lane
  maps, times (restored bit for bit where the bag says it can be) and states (headings through the
  pose quaternion, so to ~1e-15 rad). A per-vehicle set that the bag merged into one timeline
  (NGSIM CSV: one vehicle per file, all on one map and clock) is split back into its one-vehicle
  scenes. A bag written with feed options (``bag --rate/--jitter-ms/--drop/--latency-jitter-ms/
  --input-type odometry``) gives back the RE-TIMED tracks (what the bag holds: Odometry messages each
  at its own stamp, no grouping); its ground truth's ``samples`` are the original data's samples,
  which replay scores (`ground_truth_samples`).
* **Foreign bags** with standard or our types and no ground truth: ``nav_msgs/msg/Odometry``
  (one vehicle per message, ``child_frame_id`` = vehicle id, pose in the map frame; messages whose
  stamps lie within `ODOM_SYNC_S` of the first of a group form one snapshot at that first stamp)
  or ``TrackedVehicleArray`` messages. Their lane map comes from ``lane_map`` messages in the bag,
  or has to be given (``lane_map=``, the ``--lane-map`` option of ``driving-intention bag``). All
  of a foreign bag is one scene named after the bag folder.
* **Autoware bags**: ``autoware_perception_msgs/msg/TrackedObjects`` (Autoware's tracker output, e.g.
  ``/perception/object_recognition/tracking/objects``; what ``driving-intention bag --autoware`` writes).
  The objects whose most probable classification is a vehicle (`VEHICLE_LABELS`: car, truck, bus,
  trailer, motorcycle -- the node's default ``vehicle_labels``) become tracks, per uuid (id = the uuid's
  32-character hex, as the node names them); position from the pose; heading from its yaw where
  ``orientation_availability`` is AVAILABLE, else from the track's own displacement; speed +-|twist|
  (the twist is in the object's frame; the sign of its x); length / width from the shape (BOUNDING_BOX:
  dimensions x / y, CYLINDER: x / x, POLYGON: the footprint's extent where a dimension is 0). Objects of
  other classes, with an all-zero uuid or a non-finite pose / size are not tracks; they are counted in
  `BagContents.skipped_objects` (``frame_sizes`` counts every vehicle object: the node answers each).
  The lane map comes from ``lane_map`` String messages, else from the ``autoware_map_msgs/msg/
  LaneletMapBin`` on a ``.../vector_map`` topic (decoded by driving_intention/maps/autoware.py), else
  ``lane_map=``. Each lane-map segment is one scene, as for the other foreign bags.

`labelling_scenes` gives a foreign bag's scenes as the label code (samples.py) takes them: tracks whose
feed rate is not the 10 Hz of the training data are resampled onto the absolute 0.1 s grid first
(replay labels any bag with it).

Times are handled as integer nanoseconds (`stamp_ns`), so large absolute stamps (1.1e9 s) lose no
precision on the way through a bag.

Damage: a bag that cannot be opened (truncated or corrupt storage file, bad metadata.yaml) is a
`BagError` naming the bag. Inside a readable bag, ``strict=True`` (the default of `read_bag`, which
replay relies on) makes every problem an error; ``strict=False`` (what `load_folder` passes unless
asked to be strict) reports each problem in `BagContents.errors` (and the log) and skips what it
affects: an undecodable message, a scene whose observations are inconsistent with the ground truth
or not finite, a vehicle of a foreign bag with such observations, or the rest of the bag after the
storage turns out to be corrupt part-way.
"""
from __future__ import annotations

import json
import logging
import math
import struct
from dataclasses import dataclass, field
from decimal import ROUND_HALF_EVEN, Decimal
from pathlib import Path

import numpy as np

from ..lanes import LaneMap, LaneMapError
from ..tracks import Scene, Track, TrackError, heading_from_displacement
from . import DatasetError

log = logging.getLogger(__name__)

TRACKED_TYPE = "driving_intention_msgs/msg/TrackedVehicleArray"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
TRACKED_OBJECTS_TYPE = "autoware_perception_msgs/msg/TrackedObjects"
LANELET_MAP_TYPE = "autoware_map_msgs/msg/LaneletMapBin"
TRACKED_OBJECTS_TOPIC = "/perception/object_recognition/tracking/objects"    # Autoware's tracker output
VECTOR_MAP_TOPIC = "/map/vector_map"                                         # Autoware's map loader
INPUT_TYPES = (TRACKED_TYPE, ODOMETRY_TYPE, TRACKED_OBJECTS_TYPE)
# autoware_perception_msgs/ObjectClassification labels taken as vehicles (car, truck, bus, trailer, motorcycle:
# the node's default vehicle_labels)
VEHICLE_LABELS = (1, 2, 3, 4, 5)
AVAILABLE = 2                  # TrackedObjectKinematics.orientation_availability
BOUNDING_BOX, CYLINDER, POLYGON = 0, 1, 2
LABEL_RATE_HZ = 10.0           # the rate the label code's data has (training data, smoothing sub-times)
RATE_TOL = 0.05                # a bag whose median spacing differs more than this (relative) is resampled
STRING_TYPE = "std_msgs/msg/String"
INPUT_TOPIC = "/tracked_vehicles"
ODOMETRY_TOPIC = "/v2v/odometry"      # Odometry bags of `driving-intention bag --input-type odometry`
LANE_MAP_TOPIC = "/lane_map"
GROUND_TRUTH_TOPIC = "/driving_intention/ground_truth"
GROUND_TRUTH_FORMAT = "driving_intention/bag_ground_truth"
GROUND_TRUTH_VERSION = 1
ODOM_SYNC_S = 0.01             # Odometry messages this close to a group's first stamp form one snapshot
DEFAULT_LENGTH_M = 4.5         # vehicle size assumed for Odometry input (the node's defaults)
DEFAULT_WIDTH_M = 1.8
NS = 1_000_000_000


class BagError(DatasetError):
    """A bag that cannot be read into scenes; the message names the bag and the problem."""


# ---------------------------------------------------------------------- time
def stamp_ns(t: float) -> int:
    """Integer nanoseconds of a time in seconds, through its shortest decimal form.

    ``1118846985.2`` becomes exactly ``1118846985200000000`` (not the binary float's
    ...200000048), and ``0.30000000000000004`` (3 x 0.1) becomes 300000000.
    """
    return int((Decimal(repr(float(t))) * NS).to_integral_value(ROUND_HALF_EVEN))


def restore_times(ns_rel, method: str = "ns", dt: float | None = None) -> np.ndarray:
    """Seconds from integer nanoseconds (relative to a scene's offset).

    ``ns``: the correctly rounded quotient (equals the original float wherever the original was
    the float nearest to a decimal with at most 9 fractional digits). ``grid``: that, snapped to
    ``k * dt`` computed in floating point -- how readers that count time steps form times
    (CommonRoad: time step x timeStepSize).
    """
    t = np.array([int(n) / NS for n in ns_rel], dtype=np.float64)
    if method == "grid" and dt:
        t = np.round(t / dt) * dt
    return t


def time_restore_method(times: list[np.ndarray], dt: float | None) -> tuple[str, bool]:
    """The restore method that gives these times back bit for bit, and whether one does."""
    for method in ("ns", "grid"):
        if method == "grid" and not dt:
            continue
        if all(np.array_equal(restore_times([stamp_ns(v) for v in t], method, dt), t) for t in times):
            return method, True
    return "ns", False


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def header_stamp_ns(raw: bytes | memoryview) -> int:
    """Header stamp of a CDR message whose first field is a std_msgs/Header (no deserialisation)."""
    fmt = "<iI" if raw[1] == 1 else ">iI"
    sec, nsec = struct.unpack_from(fmt, raw, 4)
    return sec * NS + nsec


# ---------------------------------------------------------------------- results
@dataclass
class BagSegment:
    """A stretch of the bag with one lane map (a new /lane_map message starts the next)."""

    index: int
    lane_map: LaneMap | None
    lane_map_id: str = ""
    frames: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    obs: dict = field(default_factory=dict, repr=False)   # vehicle id -> list of observation tuples


@dataclass
class BagContents:
    path: Path
    scenes: list[Scene]
    ground_truth: dict | None
    segments: list[BagSegment]
    input_topic: str
    input_type: str
    storage: str
    frames: int                    # input messages (TrackedVehicleArray) or Odometry snapshots
    observations: int              # vehicle observations in them
    frame_sizes: dict = field(default_factory=dict)   # stamp_ns -> vehicles (TrackedVehicleArray input)
    duplicates: int = 0            # observations dropped as repeats of (vehicle, stamp)
    errors: list = field(default_factory=list)        # problems skipped over (strict=False)
    skipped_objects: dict = field(default_factory=dict)   # TrackedObjects: objects that are no track, by cause
    map_source: str = ""           # where the lane maps came from (lane_map messages, a vector_map, given)

    @property
    def foreign(self) -> bool:
        return self.ground_truth is None

    def scene_offsets_ns(self) -> dict:
        return {sc.scene_id: int(sc.meta.get("bag_time_offset_ns", 0)) for sc in self.scenes}


def is_rosbag_folder(folder: str | Path) -> bool:
    p = Path(folder)
    return p.is_dir() and (p / "metadata.yaml").is_file()


def _open(folder: Path):
    from rosbags.highlevel import AnyReader, AnyReaderError

    try:
        reader = AnyReader([folder])
        reader.open()
    except (AnyReaderError, FileNotFoundError, OSError, ValueError, KeyError) as exc:
        raise BagError(f"{folder}: cannot open as a rosbag2 ({type(exc).__name__}: {exc})") from None
    return reader


def _storage(folder: Path) -> str:
    try:
        import yaml
        meta = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        return str(meta.get("storage_identifier", ""))
    except Exception:  # noqa: BLE001 - only informative
        return ""


def parse_lane_map(text: str, source: str) -> LaneMap:
    import yaml
    try:
        d = json.loads(text) if text.lstrip().startswith("{") else yaml.safe_load(text)
        return LaneMap.from_dict(d, source=source)
    except (LaneMapError, ValueError, yaml.YAMLError, RecursionError) as exc:
        raise BagError(f"{source}: not a lane map ({type(exc).__name__ if isinstance(exc, RecursionError) else exc})") \
            from None


def read_bag(folder: str | Path, lane_map: LaneMap | None = None, topic: str | None = None,
             progress: bool = False, strict: bool = True) -> BagContents:
    """Scenes of a rosbag2 folder (see the module docstring); ``lane_map`` overrides the bag's maps.

    ``strict=False``: problems inside the bag are reported in ``errors`` and skipped (module doc)."""
    folder = Path(folder)
    if not is_rosbag_folder(folder):
        raise BagError(f"{folder}: not a rosbag2 folder (no metadata.yaml)")
    reader = _open(folder)
    try:
        return _read(reader, folder, lane_map, topic, progress, _Problems(folder, strict))
    finally:
        try:
            reader.close()
        except Exception:  # noqa: BLE001 - closing a damaged bag must not hide the real error
            pass


class _Problems:
    """Raise (strict) or record-and-skip (not strict) what is wrong inside a bag."""

    def __init__(self, folder: Path, strict: bool):
        self.folder, self.strict, self.errors = folder, strict, []

    def __call__(self, text: str) -> None:
        text = f"{self.folder}: {text}"
        if self.strict:
            raise BagError(text)
        log.warning("skipped: %s", text)
        self.errors.append(text)


def _read(reader, folder: Path, lane_map: LaneMap | None, topic: str | None, progress: bool,
          problem: _Problems) -> BagContents:
    from rosbags.highlevel import AnyReaderError

    conns = list(reader.connections)
    by_topic: dict[str, list] = {}
    for c in conns:
        by_topic.setdefault(c.topic, []).append(c)
    gt = None
    gt_conns = [c for c in by_topic.get(GROUND_TRUTH_TOPIC, []) if c.msgtype == STRING_TYPE]
    if gt_conns:
        try:
            for _, _, raw in reader.messages(connections=gt_conns):
                try:
                    gt = json.loads(reader.deserialize(raw, STRING_TYPE).data)
                except (ValueError, AnyReaderError, RecursionError) as exc:
                    raise BagError(f"{folder}: unreadable ground truth on {GROUND_TRUTH_TOPIC} ({exc})") from None
                break
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - damaged storage
            raise BagError(f"{folder}: storage corrupt, the ground truth on {GROUND_TRUTH_TOPIC} cannot be read "
                           f"({type(exc).__name__}: {exc})") from None
        if gt is not None and not isinstance(gt, dict):
            raise BagError(f"{folder}: the ground truth on {GROUND_TRUTH_TOPIC} is not a JSON object")
        if gt is not None and (gt.get("format") != GROUND_TRUTH_FORMAT or gt.get("version") != GROUND_TRUTH_VERSION):
            raise BagError(f"{folder}: ground truth of format {gt.get('format')!r} version {gt.get('version')!r}; "
                           f"this build reads {GROUND_TRUTH_FORMAT!r} version {GROUND_TRUTH_VERSION}")
    # the input topic
    if topic is None and gt is not None:
        topic = gt.get("input_topic")
    if topic is not None:
        in_conns = [c for c in by_topic.get(topic, []) if c.msgtype in INPUT_TYPES]
        if not in_conns:
            have = ", ".join(f"{t} ({cs[0].msgtype})" for t, cs in sorted(by_topic.items())) or "nothing"
            raise BagError(f"{folder}: no TrackedVehicleArray, Odometry or TrackedObjects messages on {topic}; "
                           f"the bag has {have}")
    else:
        tracked = [c for c in conns if c.msgtype == TRACKED_TYPE]
        odom = [c for c in conns if c.msgtype == ODOMETRY_TYPE]
        objects = [c for c in conns if c.msgtype == TRACKED_OBJECTS_TYPE]
        if tracked:
            topics = sorted({c.topic for c in tracked})
            if len(topics) > 1:
                pick = INPUT_TOPIC if INPUT_TOPIC in topics else None
                if pick is None:
                    raise BagError(f"{folder}: TrackedVehicleArray on several topics {topics}; say which one")
                tracked = [c for c in tracked if c.topic == pick]
            in_conns = tracked
        elif odom:
            in_conns = odom        # every Odometry topic: one vehicle per message, ids from child_frame_id
        elif objects:
            topics = sorted({c.topic for c in objects})
            if len(topics) > 1:
                if TRACKED_OBJECTS_TOPIC not in topics:
                    raise BagError(f"{folder}: TrackedObjects on several topics {topics}; say which one")
                objects = [c for c in objects if c.topic == TRACKED_OBJECTS_TOPIC]
            in_conns = objects
        else:
            have = ", ".join(f"{t} ({cs[0].msgtype})" for t, cs in sorted(by_topic.items())) or "nothing"
            raise BagError(f"{folder}: no {TRACKED_TYPE}, {ODOMETRY_TYPE} or {TRACKED_OBJECTS_TYPE} messages; the "
                           f"bag has {have}")
    input_type = in_conns[0].msgtype
    input_topic = in_conns[0].topic if len({c.topic for c in in_conns}) == 1 else \
        ",".join(sorted({c.topic for c in in_conns}))
    map_topic = (gt or {}).get("lane_map_topic", LANE_MAP_TOPIC)
    map_conns = [c for c in conns if c.msgtype == STRING_TYPE and
                 (c.topic == map_topic or (gt is None and c.topic.rstrip("/").endswith("lane_map")))]
    map_source = "given" if lane_map is not None else ("lane_map" if map_conns else "")
    if not map_conns and gt is None:          # an Autoware recording: its Lanelet2 map
        map_conns = vector_map_connections(conns)
        if map_conns and lane_map is None:
            map_source = "vector_map"
    skipped: dict = {}

    segments = [BagSegment(0, lane_map, lane_map.digest() if lane_map else "")]
    frame_sizes: dict[int, int] = {}
    odom_obs: dict[int, list] = {0: []}
    frames = 0
    n_obs = 0
    dup = 0
    it = reader.messages(connections=map_conns + in_conns)
    if progress:
        from ..progress import bar as tqdm
        it = tqdm(it, total=sum(c.msgcount for c in map_conns + in_conns), desc=f"reading {folder.name}",
                  unit="msg", leave=False)
    is_map = {id(c) for c in map_conns}
    read = 0
    last_ns = None
    try:
        for conn, log_ns, raw in it:
            read += 1
            last_ns = log_ns
            if id(conn) in is_map:
                seg = segments[-1]
                if lane_map is not None:
                    new_map, new_id = lane_map, lane_map.digest()
                else:
                    try:
                        if conn.msgtype == LANELET_MAP_TYPE:
                            new_map = lanelet_map_bin_to_lane_map(reader.deserialize(raw, LANELET_MAP_TYPE).data,
                                                                  f"{folder}: {conn.topic}")
                        else:
                            text = reader.deserialize(raw, STRING_TYPE).data
                            new_map = parse_lane_map(text, f"{folder}: lane map on {conn.topic}")
                        new_id = new_map.digest()
                    except (BagError, AnyReaderError, ValueError) as exc:
                        problem(f"lane map message on {conn.topic} at {log_ns} ns unusable ({exc}); the scenes "
                                "recorded on it are skipped")
                        new_map, new_id = None, f"unusable@{log_ns}"
                if seg.frames == 0 and not odom_obs[seg.index]:
                    seg.lane_map, seg.lane_map_id = new_map, new_id
                else:
                    segments.append(BagSegment(len(segments), new_map, new_id))
                    odom_obs[len(segments) - 1] = []
                continue
            seg = segments[-1]
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except (AnyReaderError, ValueError, IndexError, struct.error, UnicodeDecodeError) as exc:
                problem(f"unreadable {conn.msgtype} message on {conn.topic} at {log_ns} ns ({exc})")
                continue
            st = msg.header.stamp
            ns = int(st.sec) * NS + int(st.nanosec)
            if ns == 0:
                ns = int(log_ns)       # an unset header stamp: the recording time is the best we have
            if conn.msgtype == TRACKED_OBJECTS_TYPE:
                frames += 1
                seg.frames += 1
                seg.first_ns = ns if seg.first_ns is None else min(seg.first_ns, ns)
                seg.last_ns = ns if seg.last_ns is None else max(seg.last_ns, ns)
                n_vehicles, rows = tracked_object_rows(msg, skipped)
                frame_sizes[ns] = frame_sizes.get(ns, 0) + n_vehicles
                for vid, row in rows:
                    seg.obs.setdefault(vid, []).append((ns,) + row)
                    n_obs += 1
            elif conn.msgtype == TRACKED_TYPE:
                frames += 1
                seg.frames += 1
                seg.first_ns = ns if seg.first_ns is None else min(seg.first_ns, ns)
                seg.last_ns = ns if seg.last_ns is None else max(seg.last_ns, ns)
                frame_sizes[ns] = frame_sizes.get(ns, 0) + len(msg.vehicles)
                for v in msg.vehicles:
                    p = v.pose.pose
                    q = p.orientation
                    sp = float(v.twist.twist.linear.x) if v.has_twist else float("nan")
                    seg.obs.setdefault(v.id, []).append(
                        (ns, p.position.x, p.position.y, yaw_of(q.x, q.y, q.z, q.w), sp, float(v.length),
                         float(v.width)))
                    n_obs += 1
            else:
                p = msg.pose.pose
                q = p.orientation
                tw = msg.twist.twist.linear
                sp = math.hypot(tw.x, tw.y) * (1.0 if tw.x >= 0 else -1.0)
                odom_obs[seg.index].append((ns, msg.child_frame_id, p.position.x, p.position.y,
                                            yaw_of(q.x, q.y, q.z, q.w), sp, msg.header.frame_id))
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - storage damaged part-way (a bad chunk, a broken CRC, ...)
        problem(f"storage corrupt after {read} messages (last at {last_ns} ns): {type(exc).__name__}: {exc}; "
                "the rest of the bag is not read")
    if input_type == ODOMETRY_TYPE:
        for seg in segments:
            # our own Odometry bags (ground truth present, `bag --input-type odometry`) keep every message's
            # stamp: their vehicles are de-synchronised on purpose; foreign ones are grouped into snapshots
            f, o, d = (_ungrouped_odometry if gt is not None else _group_odometry)(seg, odom_obs[seg.index],
                                                                                   problem)
            frames += f
            n_obs += o
            dup += d
    segments = [s for s in segments if s.obs or s.frames]
    for i, s in enumerate(segments):
        s.index = i
    if not segments:
        raise BagError(f"{folder}: no vehicle observations on {input_topic}")
    for s in segments:
        if s.lane_map is None and not str(s.lane_map_id).startswith("unusable@"):
            raise BagError(f"{folder}: no lane map for the observations on {input_topic} (the bag has no "
                           f"{LANE_MAP_TOPIC} or {VECTOR_MAP_TOPIC} message before them): give one with "
                           "--lane-map FILE")
    if gt is not None:
        scenes, d = _scenes_from_ground_truth(gt, segments, folder, problem)
    else:
        scenes, d = _scenes_of_foreign_bag(segments, folder, input_type, problem)
    dup += d
    if dup:
        log.warning("%s: %d repeated (vehicle, stamp) observations dropped", folder, dup)
    if not scenes:
        first = f"; first: {problem.errors[0]}" if problem.errors else ""
        raise BagError(f"{folder}: no readable scene ({len(problem.errors)} problem(s){first})")
    return BagContents(folder, scenes, gt, segments, input_topic, input_type, _storage(folder), frames, n_obs,
                       frame_sizes, dup, list(problem.errors), skipped, map_source)


def _group_odometry(seg: BagSegment, obs: list, problem=None) -> tuple[int, int, int]:
    """Odometry messages -> snapshots: a group starts at the first stamp more than ODOM_SYNC_S after
    the previous group's first stamp; every vehicle of a group gets that first stamp."""
    if not obs:
        return 0, 0, 0
    obs.sort(key=lambda o: o[0])
    tol = int(round(ODOM_SYNC_S * NS))
    frames = dup = n = 0
    start = None
    seen: set = set()
    frames_of = seg.lane_map.frame_id if seg.lane_map is not None else None
    for ns, vid, x, y, yaw, sp, frame in obs:
        if not _in_map_frame(frames_of, ns, vid, frame, problem):
            continue
        if start is None or ns - start > tol:
            start = ns
            seen = set()
            frames += 1
        if vid in seen:
            dup += 1
            continue
        seen.add(vid)
        seg.obs.setdefault(vid, []).append((start, x, y, yaw, sp, DEFAULT_LENGTH_M, DEFAULT_WIDTH_M))
        n += 1
    seg.frames = frames
    seg.first_ns = obs[0][0]
    seg.last_ns = start
    return frames, n, dup


def _in_map_frame(frames_of, ns: int, vid: str, frame: str, problem=None) -> bool:
    """An Odometry pose in the lane map's frame (or in none given); else reported (or raised)."""
    if frames_of is None or not frame or frame == frames_of:
        return True
    text = (f"Odometry of {vid!r} at {ns} ns is in frame {frame!r}, the lane map's frame is "
            f"{frames_of!r} (poses must be in the map frame)")
    if problem is None:
        raise BagError(text)
    problem(text)
    return False


def _ungrouped_odometry(seg: BagSegment, obs: list, problem=None) -> tuple[int, int, int]:
    """Odometry messages of a bag with ground truth: every message an observation at its own stamp."""
    if not obs:
        return 0, 0, 0
    obs.sort(key=lambda o: o[0])
    frames_of = seg.lane_map.frame_id if seg.lane_map is not None else None
    n = 0
    for ns, vid, x, y, yaw, sp, frame in obs:
        if not _in_map_frame(frames_of, ns, vid, frame, problem):
            continue
        seg.obs.setdefault(vid, []).append((ns, x, y, yaw, sp, DEFAULT_LENGTH_M, DEFAULT_WIDTH_M))
        n += 1
    seg.frames = len({o[0] for o in obs})
    seg.first_ns = obs[0][0]
    seg.last_ns = obs[-1][0]
    return seg.frames, n, 0


def _track(vid: str, rows: list, offset_ns: int, method: str, dt: float | None, size=None) -> tuple[Track, int]:
    rows = sorted(rows, key=lambda r: r[0])
    keep = [rows[0]] if rows else []
    for r in rows[1:]:
        if r[0] != keep[-1][0]:
            keep.append(r)
    dup = len(rows) - len(keep)
    a = np.array([r[1:7] for r in keep], dtype=np.float64).reshape(-1, 6)
    no_heading = np.array([len(r) > 7 and r[7] for r in keep], dtype=bool)   # TrackedObjects: no orientation
    if no_heading.any():       # the heading of the track's own motion there (tracks.heading_from_displacement)
        tt = np.array([r[0] for r in keep], dtype=np.float64) / NS
        a[no_heading, 2] = heading_from_displacement(tt - tt[0], a[:, 0], a[:, 1])[no_heading]
    bad = ~np.isfinite(a[:, [0, 1, 2, 4, 5]]).all(axis=1) | np.isinf(a[:, 3])    # speed NaN = no twist
    if bad.any():       # name the place (Track would only say that there is a non-finite value)
        k = int(np.argmax(bad))
        raise TrackError(f"vehicle {vid!r} at stamp {keep[k][0]} ns: non-finite value in (x, y, heading, speed, "
                         f"length, width) = {tuple(float(v) for v in a[k])}")
    t = restore_times([r[0] - offset_ns for r in keep], method, dt)
    speed = a[:, 3].copy()
    unknown = ~np.isfinite(speed)
    if unknown.any():      # no twist: speed from successive positions (forward difference at the start)
        d = np.hypot(np.diff(a[:, 0]), np.diff(a[:, 1])) / np.maximum(np.diff(t), 1e-9)
        derived = np.r_[d[:1], d] if d.size else np.zeros(1)
        speed[unknown] = derived[unknown]
    length, width = (float(size[0]), float(size[1])) if size else (float(a[0, 4]), float(a[0, 5]))
    return Track(vid, t, a[:, 0], a[:, 1], a[:, 2], speed, length, width), dup


def _scenes_from_ground_truth(gt: dict, segments: list[BagSegment], folder: Path, problem=None) -> tuple[list[Scene], int]:
    scenes = []
    dup = 0
    gsegs = gt.get("segments", [])
    if len(gsegs) != len(segments):
        raise BagError(f"{folder}: the ground truth lists {len(gsegs)} lane-map segments, the bag holds "
                       f"{len(segments)} (a truncated or edited bag?)")
    used: dict[int, set] = {}
    for s in gt.get("scenes", []):
        try:
            scene, d = _scene_from_ground_truth(s, segments, folder, used)
        except (BagError, TrackError, KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, BagError) and (problem is None or problem.strict):
                raise
            text = str(exc) if isinstance(exc, (BagError, TrackError)) else f"{type(exc).__name__}: {exc}"
            sid = s.get("scene_id", "?") if isinstance(s, dict) else "?"
            text = text.replace(str(folder) + ": ", "")
            if not text.startswith(f"scene {sid!r}"):
                text = f"scene {sid!r}: {text}"
            try:        # its vehicles are accounted for (skipped with it)
                used.setdefault(int(s["segment"]), set()).update(s["vehicles"])
            except (KeyError, TypeError, ValueError):
                pass
            if problem is None:
                raise BagError(f"{folder}: {text}") from None
            problem(text)
            continue
        dup += d
        scenes.append(scene)
    for seg in segments:
        extra = set(seg.obs) - used.get(seg.index, set())
        if extra:
            log.warning("%s: %d vehicles of segment %d belong to no scene of the ground truth (ignored)", folder,
                        len(extra), seg.index)
    return scenes, dup


def _scene_from_ground_truth(s: dict, segments: list[BagSegment], folder: Path, used: dict) -> tuple[Scene, int]:
    i = int(s["segment"])
    seg = segments[i]
    if seg.lane_map is None:
        raise BagError(f"{folder}: scene {s['scene_id']!r}: its lane map message was unusable")
    off = int(s["time_offset_ns"])
    dt = s.get("dt")
    tracks = []
    dup = 0
    sizes = s.get("sizes", {})
    for vid in s["vehicles"]:
        rows = seg.obs.get(vid)
        if not rows:
            raise BagError(f"{folder}: vehicle {vid!r} of scene {s['scene_id']!r} has no observations in "
                           f"segment {i} of the bag")
        rows = [r for r in rows if s["first_ns"] <= r[0] <= s["last_ns"]] if "first_ns" in s else rows
        try:
            tr, d = _track(vid, rows, off, s.get("time_restore", "ns"), dt, sizes.get(vid))
        except TrackError as exc:
            raise BagError(f"{folder}: scene {s['scene_id']!r}: {exc}") from None
        dup += d
        tracks.append(tr)
    n = sum(len(tr) for tr in tracks)
    if "observations" in s and n != int(s["observations"]):
        raise BagError(f"{folder}: scene {s['scene_id']!r} has {n} observations in the bag, its ground truth "
                       f"says {s['observations']}")
    used.setdefault(i, set()).update(s["vehicles"])
    meta = dict(s.get("meta") or {})
    meta.update({"bag": str(folder), "bag_segment": i, "bag_time_offset_ns": off,
                 "original_source": s.get("source", ""), "lane_change_events": s.get("events", [])})
    return Scene(scene_id=s["scene_id"], tracks=tracks, lane_map=seg.lane_map, group=s["group"],
                 source=str(folder), dt=float(dt) if dt else 0.1, meta=meta), dup


def _scenes_of_foreign_bag(segments: list[BagSegment], folder: Path, input_type: str,
                           problem=None) -> tuple[list[Scene], int]:
    scenes = []
    dup = 0
    for seg in segments:
        if seg.lane_map is None:
            if problem is not None:
                problem(f"segment {seg.index} skipped: its lane map message was unusable")
                continue
            raise BagError(f"{folder}: segment {seg.index}: its lane map message was unusable")
        stamps = np.unique([r[0] for rows in seg.obs.values() for r in rows])
        dt = float(np.median(np.diff(stamps)) / NS) if stamps.size > 1 else 0.1
        tracks = []
        for vid in sorted(seg.obs, key=_natural):
            try:
                tr, d = _track(vid, seg.obs[vid], 0, "ns", None)
            except TrackError as exc:
                if problem is None:
                    raise BagError(f"{folder}: {exc}") from None
                problem(f"vehicle {vid!r} skipped: {exc}")
                continue
            dup += d
            tracks.append(tr)
        if not tracks:
            continue
        sid = folder.name if len(segments) == 1 else f"{folder.name}#{seg.index}"
        scenes.append(Scene(scene_id=sid, tracks=tracks, lane_map=seg.lane_map, group=sid, source=str(folder),
                            dt=round(dt, 6), meta={"format": "rosbag", "input_type": input_type, "bag": str(folder),
                                                   "bag_segment": seg.index, "bag_time_offset_ns": 0}))
    return scenes, dup


def _natural(s: str):
    return (0, int(s), "") if s.isdigit() else (1, 0, s)


# ---------------------------------------------------------------------- Autoware bags
def vector_map_connections(conns) -> list:
    """The LaneletMapBin connections of a bag (a topic ending in ``vector_map``)."""
    return [c for c in conns if c.msgtype == LANELET_MAP_TYPE and c.topic.rstrip("/").endswith("vector_map")]


def lanelet_map_bin_to_lane_map(data, source: str) -> LaneMap:
    """A LaneletMapBin's ``data`` as a LaneMap (driving_intention/maps/autoware.py); BagError when it cannot be
    read (or the reader is not available)."""
    try:
        from ..maps.autoware import read_lanelet_map_bin
    except ImportError as exc:
        raise BagError(f"{source}: cannot read a LaneletMapBin here ({exc}); give the lane map with --lane-map "
                       "FILE") from None
    try:
        return read_lanelet_map_bin(bytes(np.asarray(data, dtype=np.uint8)), name=source)
    except (LaneMapError, ValueError, RuntimeError) as exc:
        raise BagError(f"{source}: the LaneletMapBin is no usable lane map ({exc}); give one with --lane-map FILE") \
            from None


def _classification_label(classes) -> int:
    """The label of the highest probability (the first of equals; NaN counts lowest); -1 without any."""
    best, label = -math.inf, -1
    for c in classes:
        p = float(c.probability)
        p = -math.inf if math.isnan(p) else p
        if label < 0 or p > best:
            best, label = p, int(c.label)
    return label


def _object_size(shape) -> tuple[float, float]:
    """(length, width) of an autoware_perception_msgs/Shape, as the node reads it (ros/autoware_cdr.py)."""
    d = shape.dimensions
    length, width = float(d.x), float(d.y)
    if shape.type == CYLINDER:
        width = float(d.x)
    elif shape.type == POLYGON and shape.footprint.points and (length == 0 or width == 0):
        xs = [float(p.x) for p in shape.footprint.points]
        ys = [float(p.y) for p in shape.footprint.points]
        if length == 0:
            length = float(np.float32(max(xs)) - np.float32(min(xs)))
        if width == 0:
            width = float(np.float32(max(ys)) - np.float32(min(ys)))
    return length, width


def tracked_object_rows(msg, skipped: dict | None = None) -> tuple[int, list]:
    """(the number of vehicle objects, [(id, (x, y, heading, speed, length, width, heading_unknown))]) of one
    TrackedObjects message (module docstring); ``skipped`` counts the objects that are no track by cause."""
    n_vehicles = 0
    rows = []

    def skip(cause):
        if skipped is not None:
            skipped[cause] = skipped.get(cause, 0) + 1

    for o in msg.objects:
        label = _classification_label(o.classification)
        if label not in VEHICLE_LABELS:
            skip("not a vehicle")
            continue
        n_vehicles += 1
        uid = bytes(np.asarray(o.object_id.uuid, dtype=np.uint8))
        if not any(uid):
            skip("all-zero uuid")
            continue
        k = o.kinematics
        p = k.pose_with_covariance.pose
        q = p.orientation
        tw = k.twist_with_covariance.twist.linear
        speed = math.hypot(tw.x, tw.y) * (-1.0 if tw.x < 0 else 1.0)
        length, width = _object_size(o.shape)
        avail = int(k.orientation_availability) == AVAILABLE
        with np.errstate(all="ignore"):
            yaw = yaw_of(q.x, q.y, q.z, q.w) if avail else 0.0
        vals = (float(p.position.x), float(p.position.y), yaw, speed, length, width)
        if not all(math.isfinite(v) for v in vals) or length <= 0 or width <= 0:
            skip("non-finite pose, twist or size")
            continue
        if not avail:
            speed = abs(speed)                   # no orientation: the object moves along its motion
            vals = vals[:3] + (speed,) + vals[4:]
        rows.append((uid.hex(), vals + (not avail,)))
    return n_vehicles, rows


def _median_spacing_s(scene: Scene) -> float | None:
    d = [np.diff(tr.t) for tr in scene.tracks if len(tr) > 1]
    d = np.concatenate(d) if d else np.zeros(0)
    return float(np.median(d)) if d.size else None


def resample_track(tr: Track, rate_hz: float = LABEL_RATE_HZ, max_gap_s: float | None = None) -> Track | None:
    """The track at the absolute multiples of 1 / rate_hz inside its span, linearly interpolated (positions,
    speed; heading on the circle; resample.states_at without smoothing), never across a gap of more than
    ``max_gap_s`` (windows.MAX_GAP_S); None when no such time is covered."""
    from ..resample import states_at, track_windows, window_len
    from ..windows import MAX_GAP_S, TIME_TOL, track_values

    gap = MAX_GAP_S if max_gap_s is None else max_gap_s
    step = 1.0 / rate_hz
    # the grid times of the span and those within TIME_TOL outside it (the label grid's own tolerance:
    # windows.scene_series takes a step that close to a track as covered)
    k0 = int(math.ceil((tr.t_start - TIME_TOL) / step))
    k1 = int(math.floor((tr.t_end + TIME_TOL) / step))
    if k1 < k0:
        return None
    q = np.arange(k0, k1 + 1, dtype=np.float64) * step
    dts = np.diff(tr.t)
    k = min(window_len(0.0, gap, float(dts.min()) if dts.size else step), len(tr))
    tw, vw = track_windows(tr.t, track_values(tr), q, k)
    st = states_at(tw, vw, q, 0.0, gap, TIME_TOL)
    m = st.covered & np.isfinite(st.x) & np.isfinite(st.y) & np.isfinite(st.heading) & np.isfinite(st.speed)
    if not m.any():
        return None
    return Track(tr.vehicle_id, q[m], st.x[m], st.y[m], st.heading[m], st.speed[m], tr.length, tr.width)


def labelling_scenes(contents: BagContents, rate_hz: float = LABEL_RATE_HZ) -> tuple[list[Scene], dict]:
    """A foreign bag's scenes for the label code: a scene whose median observation spacing differs from
    1 / rate_hz by more than RATE_TOL (relative) has its tracks resampled to rate_hz (`resample_track`);
    others are used as read. Returns the scenes and what was done (per scene: its rate, resampled or not)."""
    out, info = [], []
    for sc in contents.scenes:
        dt = _median_spacing_s(sc)
        rate = None if not dt else 1.0 / dt
        resample = dt is not None and abs(dt * rate_hz - 1.0) > RATE_TOL
        if resample:
            tracks = [t for t in (resample_track(tr, rate_hz) for tr in sc.tracks) if t is not None]
            sc = Scene(scene_id=sc.scene_id, tracks=tracks, lane_map=sc.lane_map, group=sc.group, source=sc.source,
                       dt=1.0 / rate_hz, meta={**sc.meta, "resampled_to_hz": rate_hz,
                                               "bag_rate_hz": round(rate, 3) if rate else None})
        out.append(sc)
        info.append({"scene": sc.scene_id, "tracks": len(sc.tracks), "bag_rate_hz": round(rate, 3) if rate else None,
                     "resampled_to_hz": rate_hz if resample else None})
    return out, {"rate_hz": rate_hz, "scenes": info}


def ground_truth_samples(gt: dict | None, key: str = "samples"):
    """The original data's samples listed in a feed bag's ground truth (``samples``), as a SampleSet
    without windows (X of shape (n, 0, 0): what scoring needs, not what a model needs), and their window
    ends in bag stamps [ns]; None when the ground truth lists none (exact bags: samples are rebuilt).
    ``key="after_change"``: the after-change windows, as an AfterChangeSet (None in bags written before
    they were listed)."""
    from ..samples import AfterChangeSet, SampleSet

    if not gt or not isinstance(gt.get(key), dict):
        return None
    g = gt[key]
    cols = list(g.get("columns", []))
    rows = g.get("rows", [])
    names = ["scene", "group", "vehicle", "t_end", "stamp_ns", "label", "h", "lane_id", "has_left", "has_right"]
    if key == "after_change":
        names += ["after_k", "change"]
    try:
        col = {c: [r[cols.index(c)] for r in rows] for c in names}
    except (ValueError, IndexError, TypeError) as exc:
        raise BagError(f"the ground truth's {key} are malformed ({exc})") from None
    n = len(rows)
    obj = lambda k: np.array(col[k], dtype=object)  # noqa: E731
    s = SampleSet(np.zeros((n, 0, 0)), np.array(col["label"], dtype=np.int64),
                  np.array([np.nan if h is None else float(h) for h in col["h"]], dtype=np.float64),
                  obj("group"), obj("scene"), obj("vehicle"), np.array(col["t_end"], dtype=np.float64),
                  obj("lane_id"), np.array(col["has_left"], dtype=bool), np.array(col["has_right"], dtype=bool),
                  "labels-only", ())
    s.meta = {"source": f"ground truth {key}", "smooth_s": g.get("smooth_s")}
    if key == "after_change":
        s = AfterChangeSet(**{f: getattr(s, f) for f in s.__dataclass_fields__},
                           after_k=np.array(col["after_k"], dtype=np.int64), change=np.array(col["change"], dtype=np.int64))
    return s, np.array(col["stamp_ns"], dtype=np.int64)
