"""Replay ANY bag through the live predictor node and score its answers with EVALUATION.md.

    driving-intention replay BAG --json OUT.json [--rate R | --fast] [--plots DIR] [--model M.npz]
                             [--lane-map FILE] [--domain-id N]

1. The bag is read back (datasets/rosbag.py). The samples scored: a bag written with feed options
   (``bag --rate/--jitter-ms/--drop/--latency-jitter-ms/--input-type``) lists the ORIGINAL data's
   samples in its ground truth (scene, vehicle, window end in bag stamps, label, h): those are scored,
   so every feed of one dataset scores the same samples (``samples_source`` "ground_truth"). A bag of the
   exact feed rebuilds them from its scenes exactly as ``evaluate`` does (same feature set, region and
   smoothing as the model; "rebuilt_from_scenes"). A bag without our ground truth -- someone's recorded
   drive: TrackedVehicleArray or Odometry at any timing, or Autoware's TrackedObjects (vehicles only:
   car, truck, bus, trailer, motorcycle) -- is labelled from the tracks it holds ("labelled_from_tracks"):
   its scenes (datasets/rosbag.py: one per lane-map segment, a track per id / uuid) go through
   `datasets.rosbag.labelling_scenes` (resampled to the 10 Hz the label code expects when the bag's rate
   differs) and samples.py's EVALUATION.md rules against the bag's lane map (or ``--lane-map``), exactly
   as ``evaluate --data BAG`` labels it (later observations decide the label), and are then scored like
   an exact-feed bag's. ``samples_source_counts`` counts the samples of each source,
   ``samples_source_description`` says it in words, ``labelling`` what was done. ``--lane-map``
   supplies the map of a bag that carries none; an Autoware bag's LaneletMapBin on ``.../vector_map`` is
   read when it has no ``lane_map`` String messages (datasets/rosbag.py).
2. The INSTALLED ``predictor`` executable starts as a separate process (ros/launcher.Predictor)
   with reliable input QoS, the model, the bag's first lane map as its file, and topic names of its
   own (a random namespace), on this run's ROS_DOMAIN_ID with loopback-only discovery (ros_env);
   for an Odometry bag with ``input_type: odometry`` and ``odometry_topic`` = the replay's topic; for a
   TrackedObjects bag with ``input_type: tracked_objects`` (Autoware mode), ``input_topic`` and
   ``predicted_objects_topic`` of its own.
   A hand-shake is repeated until the node answers one: empty arrays stamped 1 s before the data
   (TrackedVehicleArray; an empty TrackedObjects), or one made-up vehicle (`PROBE_ID`, never scored)
   from 10 s before the data, 0.1 s apart (Odometry), so publisher, node and answer subscription are
   matched before the data.
3. The bag's input messages are published over DDS in RECORD (log) time order, as the raw CDR bytes of
   the bag (no re-serialisation) -- with latency jitter that is not stamp order, as over a network --
   and the lane maps on a latched publisher on the node's lane_map_topic. Before a new lane map the
   replayer waits until what was sent is answered, publishes the map and waits for the node's "lane
   map replaced" log line, so no input is scored on the wrong map. Pacing:
   ``--rate R``: at R x real time by record time (re-anchored after a map change if behind).
   ``--fast`` (the default), TrackedVehicleArray / TrackedObjects: at most `WINDOW` frames unanswered (the
   node answers every message). ``--fast``, Odometry: the node answers on its own cycle, not per message,
   so the replayer publishes slices of `SLICE_S` of record time and after each waits until an answer stamped at
   least (newest input stamp - `INPUT_LATENCY_S` - `SLICE_S`) arrives, or at most `SLICE_WAIT_S`
   (timeouts are counted in ``odometry_wait_timeouts``); at most `ODOM_DRAIN_S` before a lane map and at
   the end. Bounded in time whatever the node's answer schedule.
4. Every VehicleIntentionArray is recorded (its bytes; read for scoring by ros/cdr_intentions.py, which skips
   the predicted paths, with a progress bar). TrackedObjects input: every PredictedObjects is counted too
   (``predicted_objects``: received, inputs without one, messages whose object count differs from their
   input's) -- every input must be answered with all its objects. Each sample takes the node's latest
   answer for its vehicle with stamp at or before (window end + half a feed period) and not older than `MAX_ANSWER_AGE_S`
   (`match_answers`; window end = original time + the scene's bag offset; feed period = the ground
   truth's feed setting, else the median spacing of the vehicle's stamps in the bag). At the exact
   feed that is the answer at the window end's own stamp, as before. The report is
   `evaluation.report` (the schema of ``evaluate``) over the samples with an OK answer, plus
   ``replay``: messages published, answers received, answered vehicles, missing answers / vehicle
   answers (TrackedVehicleArray), ``samples_answered`` / ``samples_without_answer`` /
   ``samples_scored`` (never dropped silently), the share of vehicle answers with status OK after each
   vehicle's `WARMUP_S` warm-up (``ok_share_after_warmup``), wall time and replay speed; and
   ``after_change`` (`evaluation.after_change_report`, as ``evaluate`` reports it): the windows just after a
   lane change (an exact bag's rebuilt from its scenes, a re-timed bag's listed in its ground truth), by the
   same answer rule, never part of the metrics above (``--plots`` adds around_lane_change.png). The command
   exits 1 when an exact-feed bag leaves anything unanswered (re-timed bags: when the node answered
   nothing or the replay gave up; TrackedObjects bags also when an input got no PredictedObjects or one with
   another object count).
"""
from __future__ import annotations

import json
import math
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import ros_env
from ..datasets.rosbag import (LANE_MAP_TOPIC, LANELET_MAP_TYPE, NS, ODOMETRY_TYPE, STRING_TYPE,
                               TRACKED_OBJECTS_TYPE, TRACKED_TYPE, VEHICLE_LABELS, BagError, ground_truth_samples,
                               header_stamp_ns, labelling_scenes, lanelet_map_bin_to_lane_map, parse_lane_map,
                               read_bag, stamp_ns, vector_map_connections)

WINDOW = 4                 # --fast: frames in flight at most
ANSWER_TIMEOUT_S = 30.0    # no answer for this long while frames are outstanding: a stall (reported)
MAX_STALLS = 3             # give up after this many stalls
MAP_TIMEOUT_S = 20.0
MATCH_TIMEOUT_S = 30.0
MAX_ANSWER_AGE_S = 1.0     # a sample takes an answer at most this much older than its window end
WARMUP_S = 4.0             # a vehicle's first 4 s of stamps (of each appearance) are its warm-up
STALE_S = 2.0              # a vehicle unseen this long (stamps) starts a new appearance (given to the node)
INPUT_LATENCY_S = 0.1      # the node's input_latency_s (given to it): odometry cycles lag the newest input
SLICE_S = 0.1              # --fast with Odometry: publish this much record time, then wait for the node
SLICE_WAIT_S = 0.5         # ... at most this long for an answer that covers the slice
ODOM_DRAIN_S = 2.0         # Odometry: before a lane map and at the end, wait at most this long
PROBE_ID = "__replay_handshake__"
STATUS_NAMES = {0: "ok", 1: "insufficient_history", 2: "off_map", 3: "invalid_input"}
# where the scored samples come from (report key samples_source)
SOURCE_GROUND_TRUTH = "ground_truth"             # a re-timed bag's list of the original data's samples
SOURCE_REBUILT = "rebuilt_from_scenes"           # our exact bag: rebuilt from its scenes as evaluate does
SOURCE_LABELLED = "labelled_from_tracks"         # any other bag: labelled from the tracks it holds
SOURCES = (SOURCE_GROUND_TRUTH, SOURCE_REBUILT, SOURCE_LABELLED)
SOURCE_TEXT = {SOURCE_GROUND_TRUTH: "ground truth (original data)", SOURCE_REBUILT: "rebuilt from the bag's scenes",
               SOURCE_LABELLED: "labelled from the bag's tracks (EVALUATION.md rules on its lane map)"}
DECODE_BAR_MIN = 200       # answers: more than this many are read with a progress bar


class ReplayError(RuntimeError):
    pass


@dataclass
class ReplayResult:
    report: dict
    samples: object                 # SampleSet (all samples of the bag)
    prob: np.ndarray                # (n, 3); NaN rows for samples without an OK answer
    answered: np.ndarray            # (n,) bool
    facts: dict = field(default_factory=dict)
    answers: dict = field(default_factory=dict)   # (vehicle id, stamp ns) -> (status, (pL, pR, pK), reason)
    after_change: object = None     # AfterChangeSet of the bag (None: its ground truth lists none)
    after_change_prob: np.ndarray = None   # (m, 3); NaN rows without an OK answer

    @property
    def ok(self) -> bool:
        """Exact-feed TrackedVehicleArray bags: every frame, vehicle and sample answered (as always). Re-timed,
        Odometry and foreign bags: the node answered and the replay did not give up (their samples without an
        answer are a measurement, reported in the facts, not a failure)."""
        f = self.facts
        if f.get("gave_up"):
            return False
        po = f.get("predicted_objects")
        if po and (po["inputs_without_predicted_objects"] or po["object_count_mismatches"]):
            return False
        if f.get("feed") is None and f.get("input_type") == TRACKED_TYPE and f.get("samples_source") == SOURCE_REBUILT:
            return f["missing_answers"] == 0 and f["missing_sample_predictions"] == 0 and \
                f["missing_vehicle_answers"] == 0
        return f["answers_received"] > 0 and not f.get("missing_answers")


def _map_text(reader, conn, raw) -> str:
    """The lane map text of a lane-map message: a String's data, or an Autoware LaneletMapBin read as a lane map
    (datasets/rosbag.py) and given as its JSON (what the node's lane_map_topic takes)."""
    if conn.msgtype == LANELET_MAP_TYPE:
        lm = lanelet_map_bin_to_lane_map(reader.deserialize(raw, LANELET_MAP_TYPE).data,
                                         f"LaneletMapBin on {conn.topic}")
        return json.dumps(lm.to_dict())
    return reader.deserialize(raw, STRING_TYPE).data


def _first_map(reader, map_conns):
    for conn, _, raw in reader.messages(connections=map_conns):
        return _map_text(reader, conn, raw)
    return None


def sequence_count(raw) -> int:
    """The element count of the sequence right after the std_msgs/Header of a CDR message (the objects of a
    TrackedObjects / PredictedObjects), without deserialising; -1 when the bytes are too short."""
    import struct
    fmt = "<I" if raw[1] == 1 else ">I"
    if len(raw) < 16:
        return -1
    (n,) = struct.unpack_from(fmt, raw, 12)
    at = (16 + n + 3) & ~3
    if at + 4 > len(raw):
        return -1
    return struct.unpack_from(fmt, raw, at)[0]


def replay_bag(bag: str | Path, model_path: str | Path, rate: float | None = None, domain_id: int | None = None,
               window: int = WINDOW, progress: bool = False, log_path: str | Path | None = None,
               lane_map=None) -> ReplayResult:
    """Replay ``bag`` through a predictor process and score it (module docstring).

    ``lane_map`` (a LaneMap) replaces the bag's lane maps (foreign bags without any)."""
    from rosbags.highlevel import AnyReader

    from ..evaluation import after_change_report, report, second_change_report
    from ..features import RegionParams
    from ..models import load_model
    from ..samples import build_samples_and_after_change
    from .launcher import Predictor, predictor_executable

    bag = Path(bag)
    if rate is not None and not (math.isfinite(rate) and rate > 0):
        raise ReplayError(f"--rate must be a positive number, got {rate}")
    t_setup = time.time()
    contents = read_bag(bag, lane_map=lane_map, progress=progress)
    odometry = contents.input_type == ODOMETRY_TYPE
    objects = contents.input_type == TRACKED_OBJECTS_TYPE
    model = load_model(model_path)
    settings = model.meta.get("settings", {})
    region = RegionParams(**(settings.get("region") or {}))
    gt = contents.ground_truth or {}
    listed = ground_truth_samples(contents.ground_truth)
    notes = []
    ac, ac_ns = None, np.zeros(0, dtype=np.int64)   # the after-change windows (reported apart)
    if listed is not None:                     # a re-timed bag: the ORIGINAL data's samples
        samples, sample_ns = listed
        source = SOURCE_GROUND_TRUTH
        ac, ac_ns = ground_truth_samples(contents.ground_truth, "after_change") or (None, ac_ns)
        if ac is None:
            notes.append("the bag's ground truth lists no after-change windows (written before they were): "
                         "no after_change report; rewrite the bag with `driving-intention bag`")
        if samples.meta.get("smooth_s") not in (None, settings.get("smooth_s", 0.5)):
            notes.append(f"the bag's samples were labelled with smooth_s {samples.meta['smooth_s']}, the model "
                         f"uses {settings.get('smooth_s', 0.5)}")
    elif contents.ground_truth is not None:    # an exact bag: rebuilt from its scenes, as evaluate does
        samples, ac = build_samples_and_after_change(contents.scenes, model.feature_set, region,
                                                     settings.get("smooth_s", 0.5), progress=progress)
        offsets = contents.scene_offsets_ns()
        sample_ns = np.array([offsets[sc] + stamp_ns(t) for sc, t in zip(samples.scene, samples.t_end)],
                             dtype=np.int64)
        ac_ns = np.array([offsets[sc] + stamp_ns(t) for sc, t in zip(ac.scene, ac.t_end)], dtype=np.int64)
        source = SOURCE_REBUILT
    else:                                       # someone's recorded drive: labelled from its tracks
        scenes_l, labelling = labelling_scenes(contents)
        samples, ac = build_samples_and_after_change(scenes_l, model.feature_set, region,
                                                     settings.get("smooth_s", 0.5), progress=progress)
        sample_ns = np.array([stamp_ns(t) for t in samples.t_end], dtype=np.int64)   # bag stamps (offset 0)
        ac_ns = np.array([stamp_ns(t) for t in ac.t_end], dtype=np.int64)
        source = SOURCE_LABELLED
        labelling.update({"rule": "samples.build_samples of the bag's tracks (EVALUATION.md) on its lane map",
                          "lane_map": "--lane-map" if lane_map is not None else contents.map_source,
                          "tracks": int(sum(len(sc.tracks) for sc in scenes_l)),
                          "skipped_objects": dict(contents.skipped_objects)})
        if objects:
            labelling["vehicle_labels"] = list(VEHICLE_LABELS)
    feed = gt.get("feed")

    map_topic = gt.get("lane_map_topic", LANE_MAP_TOPIC)
    frame_id = gt.get("frame_id") or contents.segments[0].lane_map.frame_id
    domain = ros_env.apply(domain_id)          # loopback only, this run's domain, before rclpy.init
    problem = ros_env.check()
    if problem:
        raise ReplayError(f"refusing to replay: {problem}")

    ns = "/replay_" + uuid.uuid4().hex[:10]
    topics = {"input_topic": f"{ns}/tracked_vehicles", "odometry_topic": f"{ns}/odometry",
              "output_topic": f"{ns}/vehicle_intentions", "markers_topic": f"{ns}/markers",
              "diagnostics_topic": f"{ns}/diagnostics", "lane_map_topic": f"{ns}/lane_map"}
    if objects:
        topics.update(input_topic=f"{ns}/tracked_objects", predicted_objects_topic=f"{ns}/predicted_objects")
    depth = 100 if rate is None else 1000
    if odometry:
        depth = 1000
    tmp = tempfile.TemporaryDirectory(prefix="replay-")
    reader = AnyReader([bag])
    reader.open()
    try:
        in_type = contents.input_type
        in_topics = set(contents.input_topic.split(","))
        in_conns = [c for c in reader.connections if c.topic in in_topics and c.msgtype == in_type]
        map_conns = [] if lane_map is not None else \
            [c for c in reader.connections if c.topic == map_topic and c.msgtype == STRING_TYPE]
        if lane_map is None and not map_conns and contents.map_source == "vector_map":
            map_conns = vector_map_connections(reader.connections)    # an Autoware recording's Lanelet2 map
        if lane_map is not None:
            first_text = json.dumps(lane_map.to_dict())
        else:
            if not map_conns:
                raise BagError(f"{bag}: no lane map messages on {map_topic}; give one with --lane-map FILE or "
                               "convert the bag with `driving-intention bag --data BAG --out NEW_BAG --lane-map FILE`")
            first_text = _first_map(reader, map_conns)
        first_map = parse_lane_map(first_text, f"{bag}: first lane map")
        map_file = Path(tmp.name) / "lane_map.json"
        map_file.write_text(first_text)
        params = {**topics, "input_qos": "reliable", "input_qos_depth": depth,
                  "model_file": str(Path(model_path).resolve()), "lane_map_file": str(map_file), "frame_id": frame_id,
                  "publish_markers": False, "stale_s": STALE_S}
        if odometry:                    # the cycle timing the pacing below relies on, not assumed
            params.update(input_type="odometry", input_latency_s=INPUT_LATENCY_S)
        if objects:                     # Autoware mode: the vehicles the labels take
            from .parameters import OBJECT_LABELS
            names = {v: k for k, v in OBJECT_LABELS.items()}
            params.update(input_type="tracked_objects", vehicle_labels=",".join(names[v] for v in VEHICLE_LABELS))
        with Predictor(params, domain_id=domain, log_path=log_path) as node_proc:
            try:
                facts = _run(reader, in_conns, map_conns, node_proc, topics, first_map.digest(), rate, window,
                             depth, domain, progress, contents)
            finally:
                code = node_proc.stop()
                log_text = node_proc.log()
        facts["node"] = {"executable": str(predictor_executable()), "domain_id": domain, "topics": topics,
                         "input_qos": f"reliable, depth {depth}", "input_type": params.get("input_type",
                                                                                          "tracked_vehicles")}
        facts["node"]["exit_code"] = code
        facts["node"]["warnings"] = [ln.strip() for ln in log_text.splitlines() if "WARN" in ln or "ERROR" in ln][:20]
    finally:
        reader.close()
        tmp.cleanup()

    # ------------------------------------------------------------------ scoring
    answers = facts.pop("_answers")
    t_decode = time.time()
    by_key, by_vehicle, status_of, status_counts, n_int = _decode(answers, progress)
    decode_s = time.time() - t_decode
    period_s = _periods(contents, feed)
    n = len(samples)
    prob, answered, had_answer, missing = match_answers(samples.vehicle, sample_ns, by_key, by_vehicle, period_s,
                                                        samples.scene)
    warm = _ok_after_warmup(contents, by_vehicle, status_of)
    seg_dur = sum((s.last_ns - s.first_ns) / NS for s in contents.segments if s.first_ns is not None)
    span = (max(s.last_ns for s in contents.segments) - min(s.first_ns for s in contents.segments)) / NS
    wall = facts["wall_time_s"]
    published_v = facts["vehicles_published"]
    facts.update({
        "bag": str(bag), "storage": contents.storage, "input_topic": contents.input_topic,
        "input_type": contents.input_type, "feed": feed,
        "answered_vehicles": n_int, "answered_vehicles_ok": status_counts.get("ok", 0),
        # Odometry: the node answers every tracked vehicle per cycle, not per message
        "missing_vehicle_answers": None if odometry else published_v - n_int,
        "answer_status": status_counts, **warm,
        "samples_source": source, "samples_source_description": SOURCE_TEXT[source],
        "samples_source_counts": {k: (n if k == source else 0) for k in SOURCES},
        **({"labelling": labelling} if source == SOURCE_LABELLED else {}),
        "samples": n, "samples_answered": int(had_answer.sum()),
        "samples_without_answer": int(n - had_answer.sum()), "samples_scored": int(answered.sum()),
        "missing_sample_predictions": len(missing), "missing_examples": missing[:20],
        "answer_rule": f"a sample takes the vehicle's latest answer with stamp in [window end - {MAX_ANSWER_AGE_S:g} s, "
                       "window end + half the feed period]; scored when that answer is OK",
        "feed_period_s": period_s[None],
        "data_duration_s": round(seg_dur, 3), "bag_span_s": round(span, 3),
        "replay_speed_x": round(seg_dur / wall, 3) if wall > 0 else None,
        "bag_span_speed_x": round(span / wall, 3) if wall > 0 else None,
        "setup_s": round(facts.pop("_t_start") - t_setup, 3), "answers_decode_s": round(decode_s, 3),
        "sample_key": "(vehicle id, original t_end + scene bag offset) vs an answer's (id, header.stamp)",
        "notes": notes,
    })
    sel = answered
    extra = {"model": model.model_id(), "feature_set": model.feature_set,
             "data": [{"path": str(bag), "kind": "rosbag", "scenes": len(contents.scenes), "skipped": 0,
                       "samples": n}],
             "n_samples": int(sel.sum()), "scoring": "replay through the live predictor node", "replay": facts}
    if sel.any():
        rep = report(samples.subset(sel), prob[sel], extra=extra)
    else:
        rep = {"horizons_s": [], **extra}
    if samples.since_change_s is not None and sel.any():     # rebuilt samples know the previous change
        rep["second_change"] = second_change_report(samples, prob)
    prob_ac = None
    if ac is not None:     # the same answer rule; windows without an OK answer count as unscored
        prob_ac, ok_ac, had_ac, _ = match_answers(ac.vehicle, ac_ns, by_key, by_vehicle, period_s, ac.scene)
        rep["after_change"] = after_change_report(ac, prob_ac, samples.y[sel], prob[sel])
        rep["after_change"]["n_without_answer"] = int((~had_ac).sum())
        facts["after_change_windows"] = len(ac)
        facts["after_change_scored"] = int(ok_ac.sum())
    return ReplayResult(rep, samples, prob, answered, facts, by_key, ac, prob_ac)


def match_answers(vehicles, sample_ns, by_key: dict, by_vehicle: dict, period_s: dict, scenes=None):
    """Each sample takes the node's latest answer for its vehicle with stamp in [window end - MAX_ANSWER_AGE_S,
    window end + half the feed period] (``period_s``: vehicle id -> s, None -> the default). Returns
    prob (n, 3; NaN unless the answer is OK), scored (OK answer), had_answer (any answer) and the misses."""
    n = len(vehicles)
    prob = np.full((n, 3), np.nan)
    scored = np.zeros(n, dtype=bool)
    had = np.zeros(n, dtype=bool)
    missing = []
    max_age = stamp_ns(MAX_ANSWER_AGE_S)
    for i in range(n):
        vid = vehicles[i]
        t = int(sample_ns[i])
        st = by_vehicle.get(vid)
        a = None
        if st is not None and st.size:
            half = stamp_ns(0.5 * period_s.get(vid, period_s[None]))
            j = int(np.searchsorted(st, t + half, side="right")) - 1
            if j >= 0 and st[j] >= t - max_age:
                a = by_key[(vid, int(st[j]))]
        where = {"scene": None if scenes is None else scenes[i], "vehicle": vid, "stamp_s": t / NS}
        if a is None:
            missing.append({**where, "why": "no answer"})
            continue
        had[i] = True
        if a[0] != 0:
            missing.append({**where, "why": f"status {STATUS_NAMES.get(a[0], a[0])}: {a[2]}"})
            continue
        prob[i] = a[1]
        scored[i] = True
    return prob, scored, had, missing


def _periods(contents, feed: dict | None) -> dict:
    """Feed period [s] per vehicle (None key: the bag's): the ground truth's feed setting, else the median
    spacing of each vehicle's stamps in the bag."""
    if feed and feed.get("period_s"):
        return {None: float(feed["period_s"])}
    out: dict = {}
    allm = []
    for seg in contents.segments:
        for vid, rows in seg.obs.items():
            ns = np.unique([r[0] for r in rows])
            if ns.size > 1:
                m = float(np.median(np.diff(ns))) / NS
                out[vid] = m
                allm.append(m)
    out[None] = float(np.median(allm)) if allm else 0.1
    return out


def _ok_after_warmup(contents, by_vehicle: dict, status_of: dict) -> dict:
    """Share of vehicle answers with status OK after each vehicle's warm-up (its first WARMUP_S of stamps in
    the bag, per appearance: a gap of more than STALE_S starts a new one) and up to its last stamp."""
    spans: dict = {}
    for seg in contents.segments:
        for vid, rows in seg.obs.items():
            ns = np.unique([r[0] for r in rows])
            if ns.size:
                brk = np.flatnonzero(np.diff(ns) > stamp_ns(STALE_S)) + 1
                spans.setdefault(vid, []).extend(zip(ns[np.r_[0, brk]].tolist(), ns[np.r_[brk - 1, ns.size - 1]].tolist()))
    after = ok = 0
    per_vehicle = []
    for vid, st in by_vehicle.items():
        sp = np.array(sorted(spans.get(vid, [])), dtype=np.int64).reshape(-1, 2)
        if not sp.size:
            continue
        k = np.searchsorted(sp[:, 0], st, side="right") - 1
        valid = k >= 0
        start, end = sp[np.clip(k, 0, None), 0], sp[np.clip(k, 0, None), 1]
        # answers while the vehicle is fed: after its warm-up, up to its last stamp of that appearance
        # (per-vehicle input answers a vehicle until stale_s after its last message, honestly not OK)
        m = valid & (st >= start + stamp_ns(WARMUP_S)) & (st <= end)
        okv = status_of[vid] == 0
        after += int(m.sum())
        ok += int((m & okv).sum())
        if m.any():
            per_vehicle.append(float((m & okv).sum() / m.sum()))
    return {"warmup_s": WARMUP_S, "vehicle_answers_after_warmup": after, "vehicle_answers_ok_after_warmup": ok,
            "ok_share_after_warmup": round(ok / after, 6) if after else None,
            "ok_share_after_warmup_per_vehicle_median": round(float(np.median(per_vehicle)), 6) if per_vehicle
            else None}


def _run(reader, in_conns, map_conns, node_proc, topics, digest0, rate, window, depth, domain, progress,
         contents) -> dict:
    import rclpy
    from builtin_interfaces.msg import Time
    from driving_intention_msgs.msg import TrackedVehicleArray, VehicleIntentionArray
    from nav_msgs.msg import Odometry
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Header, String

    odometry = contents.input_type == ODOMETRY_TYPE
    objects = contents.input_type == TRACKED_OBJECTS_TYPE
    aw = None
    if objects:
        from . import autoware_msgs
        try:
            aw = autoware_msgs.require()
        except RuntimeError as exc:
            raise ReplayError(f"a TrackedObjects bag needs Autoware's messages: {exc}") from None
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = None
    try:
        node = rclpy.create_node("driving_intention_replay_" + uuid.uuid4().hex[:6], context=ctx,
                                 start_parameter_services=False, enable_rosout=False)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        reliable = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                              history=HistoryPolicy.KEEP_LAST, depth=depth)
        latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             history=HistoryPolicy.KEEP_LAST, depth=1)
        answers: list = []
        answered: dict = {}
        probes: set = set()
        probe_answers: list = []
        newest = [-1]                 # newest answer stamp [ns]
        first_ns = min(s.first_ns for s in contents.segments if s.first_ns is not None)
        probe_limit = first_ns - NS * 3 // 2      # Odometry: answers before this are hand-shake answers

        def on_answer(raw: bytes) -> None:
            st = header_stamp_ns(raw)
            if st in probes or (odometry and st < probe_limit):
                probe_answers.append(st)
                return
            answers.append(raw)
            answered[st] = answered.get(st, 0) + 1
            if st > newest[0]:
                newest[0] = st

        node.create_subscription(VehicleIntentionArray, topics["output_topic"], on_answer,
                                 QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                                            depth=1000), raw=True)
        predicted: dict = {}          # TrackedObjects: stamp -> [PredictedObjects received, their object counts]

        def on_predicted(raw: bytes) -> None:
            st = header_stamp_ns(raw)
            if st in probes:
                return
            c = predicted.setdefault(st, [0, []])
            c[0] += 1
            c[1].append(sequence_count(raw))

        if odometry:
            pub = node.create_publisher(Odometry, topics["odometry_topic"], reliable)
        elif objects:
            pub = node.create_publisher(aw.TrackedObjects, topics["input_topic"], reliable)
            node.create_subscription(aw.PredictedObjects, topics["predicted_objects_topic"], on_predicted,
                                     QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                                                history=HistoryPolicy.KEEP_LAST, depth=1000), raw=True)
        else:
            pub = node.create_publisher(TrackedVehicleArray, topics["input_topic"], reliable)
        map_pub = node.create_publisher(String, topics["lane_map_topic"], latched)
        node_proc.wait_ready(timeout=60.0)
        deadline = time.time() + MATCH_TIMEOUT_S
        while not (pub.get_subscription_count() > 0 and map_pub.get_subscription_count() > 0
                   and node.count_publishers(topics["output_topic"]) > 0
                   and (not objects or node.count_publishers(topics["predicted_objects_topic"]) > 0)):
            ex.spin_once(timeout_sec=0.02)
            if time.time() > deadline:
                raise ReplayError(f"the predictor did not match the replayer's topics in {MATCH_TIMEOUT_S} s: "
                                  f"{node_proc.log()[-1500:]}")
        # hand-shake: messages stamped before the data until one is answered, so the whole path (our
        # publisher -> node -> node's publisher -> our subscription) is matched before the first frame.
        # TrackedVehicleArray: empty arrays from 1 s before the data, 1 ms apart. Odometry: one made-up
        # vehicle (PROBE_ID, never scored) from 10 s before the data, 0.1 s apart (the node answers a cycle
        # only once a later stamp arrives or on its own output cycle)
        frame0 = contents.segments[0].lane_map.frame_id
        if odometry:
            probe_ns, probe_step = first_ns - 10 * NS, NS // 10
        else:
            probe_ns, probe_step = (first_ns - NS if first_ns > 2 * NS else first_ns // 2), 1_000_000
        deadline = time.time() + MATCH_TIMEOUT_S
        while not probe_answers:
            if time.time() > deadline or (odometry and probe_ns >= probe_limit - NS // 2):
                raise ReplayError(f"the predictor answered none of {len(probes)} hand-shake messages in "
                                  f"{MATCH_TIMEOUT_S} s: {node_proc.log()[-1500:]}")
            probes.add(probe_ns)
            hdr = Header(stamp=Time(sec=probe_ns // NS, nanosec=probe_ns % NS), frame_id=frame0)
            if odometry:
                m = Odometry(header=hdr, child_frame_id=PROBE_ID)
                m.pose.pose.orientation.w = 1.0
                pub.publish(m)
            elif objects:
                pub.publish(aw.TrackedObjects(header=hdr))
            else:
                pub.publish(TrackedVehicleArray(header=hdr))
            probe_ns += probe_step
            t_probe = time.time() + 0.25
            while not probe_answers and time.time() < t_probe:
                ex.spin_once(timeout_sec=0.01)

        published = 0
        published_maps = 0
        vehicles_published = 0
        sent: dict = {}
        sent_objects: dict = {}       # TrackedObjects: stamp -> object counts of the inputs sent
        maps_applied = 0
        current = digest0
        throttled = 0
        digests: dict = {}

        lost = 0                     # frames written off after a stall (they count as missing answers)
        stalls = 0
        slice_waits = slice_timeouts = 0
        newest_sent = [-1]           # newest input stamp published [ns]

        def outstanding() -> int:
            return published - len(answers) - lost

        def check_alive(what: str) -> None:
            if node_proc.proc.poll() is not None:
                raise ReplayError(f"the predictor exited with {node_proc.proc.returncode} while {what}: "
                                  f"{node_proc.log()[-1500:]}")

        def wait_until(cond, timeout: float, what: str) -> bool:
            last_n = len(answers)
            t_last = time.time()
            while not cond():
                ex.spin_once(timeout_sec=0.005)
                if len(answers) != last_n:
                    last_n, t_last = len(answers), time.time()
                check_alive(what)
                if time.time() - t_last > timeout:
                    print(f"warning: no answer for {timeout:.0f} s while {what}; {outstanding()} frame(s) "
                          "unanswered", file=sys.stderr)
                    return False
            return True

        def covered() -> bool:
            """Odometry: an answer whose cycle covers what was sent (newest input - input latency - a period)."""
            return newest[0] >= newest_sent[0] - stamp_ns(INPUT_LATENCY_S + SLICE_S)

        def wait_covered(timeout: float, what: str) -> bool:
            end = time.time() + timeout
            while not covered():
                ex.spin_once(timeout_sec=0.002)
                check_alive(what)
                if time.time() > end:
                    return False
            return True

        total = sum(c.msgcount for c in in_conns)
        bar = None
        if progress:
            from ..progress import bar as tqdm
            bar = tqdm(total=total, desc="replay", unit="msg", leave=False, mininterval=0.5)
        t_start = time.time()
        anchor = None                 # (wall, record ns) of --rate pacing
        late_ok = False
        map_log_key = "lane map replaced by"
        gave_up = False
        slice_end = None              # Odometry --fast: end of the current slice of record time [ns]
        in_slice = 0
        slice_ns = stamp_ns(SLICE_S)

        def stalled() -> bool:
            """After a wait timed out: write the outstanding frames off; give up after MAX_STALLS."""
            nonlocal lost, stalls
            stalls += 1
            lost += max(outstanding(), 0)
            return stalls >= MAX_STALLS

        is_map = {id(c) for c in map_conns}
        for conn, log_ns, raw in reader.messages(connections=list(map_conns) + list(in_conns)):
            raw = bytes(raw)
            if id(conn) in is_map:
                text_key = hash(raw)
                if text_key not in digests:
                    text = _map_text(reader, conn, raw)
                    # a LaneletMapBin goes to the node as the String of its lane map JSON
                    out = raw if conn.msgtype == STRING_TYPE else String(data=text)
                    digests[text_key] = (parse_lane_map(text, f"lane map on {conn.topic}").digest(), out)
                dg, map_msg = digests[text_key]
                if odometry:
                    if published and not wait_covered(ODOM_DRAIN_S, "draining before a lane map"):
                        slice_timeouts += 1
                    in_slice = 0
                elif not wait_until(lambda: outstanding() <= 0, ANSWER_TIMEOUT_S, "draining before a lane map") \
                        and stalled():
                    gave_up = True
                    break
                before = node_proc.log().count(map_log_key)
                map_pub.publish(map_msg)
                published_maps += 1
                if dg != current:
                    ok = _wait_log(ex, node_proc, map_log_key, before + 1, MAP_TIMEOUT_S)
                    if not ok:
                        raise ReplayError(f"the predictor did not apply lane map {dg} within {MAP_TIMEOUT_S} s: "
                                          f"{node_proc.log()[-1500:]}")
                    current = dg
                    maps_applied += 1
                late_ok = True
                continue
            st = header_stamp_ns(raw)
            if rate is None and odometry:
                # slices of SLICE_S record time; after each, wait (at most SLICE_WAIT_S) for an answer that
                # covers it: robust to any answer schedule of the node (per message, per cycle, on a clock)
                if slice_end is None or log_ns >= slice_end:
                    if in_slice:
                        slice_waits += 1
                        if not wait_covered(SLICE_WAIT_S, "waiting for answers"):
                            slice_timeouts += 1
                    slice_end = (log_ns // slice_ns + 1) * slice_ns
                    in_slice = 0
            elif rate is None:
                if outstanding() >= window and not wait_until(lambda: outstanding() < window, ANSWER_TIMEOUT_S,
                                                                "waiting for answers") and stalled():
                    gave_up = True
                    break
            else:
                now = time.time()
                if anchor is None:
                    anchor = (now, log_ns)
                due = anchor[0] + (log_ns - anchor[1]) / NS / rate
                if late_ok and due < now:       # behind after a lane-map change: continue from here
                    anchor = (now, log_ns)
                    due = now
                late_ok = False
                while now < due:
                    ex.spin_once(timeout_sec=min(due - now, 0.01))
                    now = time.time()
                if not odometry and outstanding() >= depth - 10:
                    throttled += 1
                    if not wait_until(lambda: outstanding() < depth // 2, ANSWER_TIMEOUT_S,
                                      "the node fell behind") and stalled():
                        gave_up = True
                        break
            pub.publish(raw)
            published += 1
            in_slice += 1
            newest_sent[0] = max(newest_sent[0], st)
            sent[st] = sent.get(st, 0) + 1
            if objects:
                sent_objects.setdefault(st, []).append(sequence_count(raw))
            if odometry:
                vehicles_published += 1
            else:
                vehicles_published += contents.frame_sizes.get(st, 0) if sent[st] == 1 else 0
            if bar is not None:
                bar.update()
            ex.spin_once(timeout_sec=0)
        if odometry:
            if published and not wait_covered(ODOM_DRAIN_S, "waiting for the last answers"):
                slice_timeouts += 1
        elif not gave_up:
            wait_until(lambda: outstanding() <= 0, ANSWER_TIMEOUT_S, "waiting for the last answers")
        t_end = time.time()
        # a little more time for late duplicates, so they are counted, not missed
        linger = time.time() + (0.5 if odometry else 0.2)
        while time.time() < linger:
            ex.spin_once(timeout_sec=0.02)
        if bar is not None:
            bar.close()
        if odometry:        # answers come per node cycle, not per message
            missing_frames = extra_answers = None
        else:
            missing_frames = sum(max(0, k - answered.get(s, 0)) for s, k in sent.items())
            extra_answers = sum(max(0, k - sent.get(s, 0)) for s, k in answered.items())
        po = None
        if objects:         # every input answered by a PredictedObjects with all its objects
            got = sorted(c for v in predicted.values() for c in v[1])
            want = sorted(c for v in sent_objects.values() for c in v)
            without = sum(max(0, len(v) - predicted.get(s, [0])[0]) for s, v in sent_objects.items())
            mismatch = sum(1 for s, v in sent_objects.items() if s in predicted and
                           sorted(predicted[s][1]) != sorted(v))
            po = {"topic": topics["predicted_objects_topic"], "received": sum(v[0] for v in predicted.values()),
                  "inputs": sum(len(v) for v in sent_objects.values()), "inputs_without_predicted_objects": without,
                  "object_count_mismatches": mismatch, "objects_received": int(sum(c for c in got if c > 0)),
                  "objects_sent": int(sum(c for c in want if c > 0)),
                  "unexpected": sum(max(0, v[0] - len(sent_objects.get(s, []))) for s, v in predicted.items())}
        return {
            "mode": "fast" if rate is None else "rate", "rate": rate,
            "window": window if rate is None and not odometry else None,
            "pacing": ("odometry: slices of %g s record time, then wait <= %g s for an answer stamped >= newest "
                       "input - %g s" % (SLICE_S, SLICE_WAIT_S, INPUT_LATENCY_S + SLICE_S)) if rate is None and odometry
            else ("at most %d frames unanswered" % window if rate is None else "record time x 1/rate"),
            "messages_published": {"frames": published, "lane_maps": published_maps, "total": published + published_maps},
            "frames_in_bag": total, "answers_received": len(answers), "missing_answers": missing_frames,
            "unexpected_answers": extra_answers, "vehicles_published": vehicles_published,
            "lane_map_changes_applied": maps_applied, "throttled": throttled, "gave_up": gave_up,
            "handshake_messages": len(probes), "stalls": stalls,
            "odometry_slice_waits": slice_waits if odometry else None,
            "odometry_wait_timeouts": slice_timeouts if odometry else None,
            "wall_time_s": round(t_end - t_start, 3), "_t_start": t_start, "_answers": answers,
            **({"predicted_objects": po} if po is not None else {}),
        }
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _wait_log(ex, node_proc, key: str, count: int, timeout: float) -> bool:
    end = time.time() + timeout
    while time.time() < end:
        if node_proc.log().count(key) >= count:
            return True
        if node_proc.proc.poll() is not None:
            return False
        ex.spin_once(timeout_sec=0.002)
    return False


def _decode(answers: list, progress: bool = False):
    """(vehicle, stamp_ns) -> (status, prob, reason); per-vehicle sorted stamps and their statuses; status
    counts; entries. The answers' bytes are read by ros/cdr_intentions.py (their paths skipped)."""
    from .cdr_intentions import decode_or_deserialize

    by_key: dict = {}
    per_vehicle: dict = {}
    counts: dict = {}
    n = 0
    it = answers
    if progress and len(answers) > DECODE_BAR_MIN:
        from ..progress import bar as tqdm
        it = tqdm(answers, desc="reading answers", unit="msg", leave=False, mininterval=0.5)
    for raw in it:
        msg = decode_or_deserialize(raw)
        st = msg.stamp_ns
        status = msg.status.tolist()
        prob = msg.prob.astype(np.float64).tolist()
        reasons = msg.status_reason
        for i, vid in enumerate(msg.ids):
            if vid == PROBE_ID:
                continue
            n += 1
            s = status[i]
            name = STATUS_NAMES.get(s, str(s))
            counts[name] = counts.get(name, 0) + 1
            key = (vid, st)
            if key in by_key:
                continue
            by_key[key] = (s, tuple(prob[i]), reasons[i])
            per_vehicle.setdefault(vid, []).append(st)
    by_vehicle = {vid: np.array(sorted(s), dtype=np.int64) for vid, s in per_vehicle.items()}
    status_of = {vid: np.array([by_key[(vid, int(t))][0] for t in st], dtype=np.int64)
                 for vid, st in by_vehicle.items()}
    return by_key, by_vehicle, status_of, counts, n


def cmd_replay(args) -> int:
    from ..evaluation import format_beside, format_table, plot_after_change, plot_report, write_json
    from ..lanes import LaneMap
    from ..paths import default_model_path

    model = args.model or default_model_path()
    domain = args.domain_id if args.domain_id is not None else ros_env.pick_domain_id()
    if args.rate is not None and args.fast:
        raise ReplayError("give either --rate or --fast")
    lane_map = LaneMap.load(args.lane_map) if getattr(args, "lane_map", None) else None
    try:
        res = replay_bag(args.bag, model, rate=args.rate, domain_id=domain, progress=True, lane_map=lane_map)
    except (ReplayError, RuntimeError) as exc:       # the node did not start / match / answer
        print(f"driving-intention replay: error: {exc}", file=sys.stderr)
        return 2
    rep = res.report
    f = res.facts
    write_json(rep, args.json)
    mp = f["messages_published"]
    speed = f"{f['replay_speed_x']:.1f} x real time" if f["replay_speed_x"] else "-"
    mode = f["mode"] if f["rate"] is None else f"{f['rate']:g} x real time"
    kind = {ODOMETRY_TYPE: "Odometry messages", TRACKED_OBJECTS_TYPE: "TrackedObjects"}.get(f["input_type"], "frames")
    missing_a = "" if f["missing_answers"] is None else f" ({f['missing_answers']} missing)"
    missing_v = "" if f["missing_vehicle_answers"] is None else f", {f['missing_vehicle_answers']} missing"
    print(f"replayed {args.bag} through the predictor ({mode}; domain "
          f"{f['node']['domain_id']}): published {mp['frames']} {kind} + {mp['lane_maps']} lane maps, "
          f"{f['answers_received']} answers{missing_a}, {f['answered_vehicles']} vehicle "
          f"answers ({f['answered_vehicles_ok']} ok{missing_v}); "
          f"{f['lane_map_changes_applied']} lane-map changes applied")
    if f.get("feed"):
        print(f"feed: {f['feed'].get('description', f['feed'])}")
    po = f.get("predicted_objects")
    if po:
        print(f"PredictedObjects: {po['received']} received for {po['inputs']} inputs "
              f"({po['inputs_without_predicted_objects']} inputs without one, {po['object_count_mismatches']} with "
              f"another object count; {po['objects_received']} of {po['objects_sent']} objects)")
    share = f["ok_share_after_warmup"]
    print(f"vehicle answers OK after the {f['warmup_s']:g} s warm-up: "
          f"{'-' if share is None else f'{share:.3f}'} ({f['vehicle_answers_ok_after_warmup']} of "
          f"{f['vehicle_answers_after_warmup']})")
    print(f"wall {f['wall_time_s']:.1f} s for {f['data_duration_s']:.1f} s of data = {speed} "
          f"(bag stamps incl. gaps between scenes: {f['bag_span_s']:.1f} s = {f['bag_span_speed_x']:.1f} x; "
          f"set-up {f['setup_s']:.1f} s)")
    if f["samples"] == 0:
        print(f"samples ({f['samples_source']}): none (no EVALUATION.md window in the bag's tracks: answer "
              "statistics only, no accuracy)")
    else:
        print(f"samples ({f['samples_source']}: {f['samples_source_description']}): {f['samples']}, answered "
              f"{f['samples_answered']}, without an answer {f['samples_without_answer']}, scored (status OK) "
              f"{f['samples_scored']}")
    if f.get("labelling"):
        lab = f["labelling"]
        res_ = [s for s in lab["scenes"] if s["resampled_to_hz"]]
        print(f"labelled from {lab['tracks']} tracks of {len(lab['scenes'])} scene(s) on the lane map of "
              f"{lab['lane_map']}" + (f"; {len(res_)} scene(s) resampled to {lab['rate_hz']:g} Hz (bag rate "
                                      f"{res_[0]['bag_rate_hz']} Hz)" if res_ else "")
              + (f"; objects not tracked: {lab['skipped_objects']}" if lab.get("skipped_objects") else ""))
    if rep.get("horizons_s"):
        print(format_table(rep))
    if rep.get("after_change") or rep.get("second_change"):
        print(format_beside(rep))
    print(f"wrote {args.json}")
    if args.plots and rep.get("horizons_s"):
        title = f"replay of {Path(args.bag).name} through the node ({rep['model']})"
        for p in plot_report(rep, args.plots, title=title):
            print(f"wrote {p}")
        if res.after_change is not None:
            print(f"wrote {plot_after_change(res.samples, res.prob, res.after_change, res.after_change_prob, args.plots, title)}")
    if not res.ok:
        print(f"driving-intention replay: {f['missing_answers']} missing answers, {f['missing_vehicle_answers']} "
              f"missing vehicle answers, {f['missing_sample_predictions']} samples without a prediction "
              f"(first: {json.dumps(f['missing_examples'][:3])})", file=sys.stderr)
        return 1
    return 0
