"""Where the node's cycle spends its time: ``driving-intention bench --profile [--vehicles N]``.

The cycle of `bench node_cycle` as the node runs it (serialized TrackedVehicleArray -> arrays, window
update with paths, answer bytes) on synthetic traffic (traffic.py), first with timers around its
stages -- inclusive wall time of each stage per cycle, median and p99 over the measured cycles,
printed as a tree with each stage's share of the whole cycle -- then once more under cProfile for the
top functions by own time (cProfile slows Python calls, not numpy's work: its figures rank, the
timers measure). The timers cost about 1 us per stage call (a few per cycle).
"""
from __future__ import annotations

import cProfile
import gc
import importlib
import io
import math
import pstats
import time
from collections import defaultdict

import numpy as np

from .measure import percentile

# (label, module, attribute path, parent label): the stages timed, in cycle order
STAGES = [
    ("decode", "driving_intention.cycle_profile", "_decode", None),
    ("update", "driving_intention.online.predictor", "OnlinePredictor.update", None),
    ("take in (checks, history)", "driving_intention.online.predictor", "OnlinePredictor._take_in", "update"),
    ("input checks", "driving_intention.online.predictor", "vehicle_reasons", "take in (checks, history)"),
    ("history append", "driving_intention.online.predictor", "OnlinePredictor._append", "take in (checks, history)"),
    ("answer", "driving_intention.online.predictor", "OnlinePredictor._answer", "update"),
    ("new grid rows", "driving_intention.online.predictor", "OnlinePredictor._ensure_rows", "answer"),
    ("states at grid times", "driving_intention.online.history", "VehicleHistory.states", "new grid rows"),
    ("features (lanes, surrounding)", "driving_intention.online.predictor", "compute_rows", "new grid rows"),
    ("log emissions", "driving_intention.models.scorer", "Scorer.log_emissions", "new grid rows"),
    ("window gather", "driving_intention.online.history", "VehicleHistory.gather", "answer"),
    ("scoring + decision", "driving_intention.models.scorer", "Scorer.decide_logb", "answer"),
    ("suffix likelihoods", "driving_intention.models.scorer", "Scorer.suffix_loglik", "scoring + decision"),
    ("decision (logistic, MLP)", "driving_intention.models.scorer", "dec.decide", "scoring + decision"),
    ("time to lane change", "driving_intention.models.scorer", "dec.time_to_change", "scoring + decision"),
    ("input monitor", "driving_intention.online.input_monitor", "InputMonitor.add", "answer"),
    ("paths", "driving_intention.online.predictor", "OnlinePredictor._add_paths", "update"),
    ("path rows (projection, points, poses)", "driving_intention.predicted_paths", "PathPredictor._rows", "paths"),
    ("evict", "driving_intention.online.predictor", "OnlinePredictor._evict", "update"),
    ("answer bytes", "driving_intention.cycle_profile", "_encode", None),
]


def synthetic_messages(n: int, count: int, seed: int = 0):
    """``count`` TrackedVehicleArray messages of synthetic traffic (traffic.py) with ``n`` vehicles."""
    from .ros.convert import make_tracked_array
    from .traffic import SyntheticTraffic
    tr = SyntheticTraffic(n, seed=seed)
    return [make_tracked_array(f.stamp, "map", f.ids, f.x, f.y, f.heading, f.speed, f.length, f.width)
            for f in tr.frames(count)]


def synthetic_objects(n: int, count: int, seed: int = 0, aw=None):
    """The traffic of ``synthetic_messages(n, count, seed)`` -- the same frames, vehicle by vehicle in the same
    order -- as ``count`` autoware_perception_msgs/TrackedObjects (``aw``: autoware_msgs.require(), found when
    None), each vehicle one TrackedObject as an Autoware bag has it (ros/bag.py): uuid = `object_uuid`("synthetic",
    id), one classification of probability 1 (CAR, TRUCK from TRUCK_LENGTH_M on), the pose (z 0, the yaw's
    quaternion), the twist in the object's frame (linear.x = speed), orientation_availability AVAILABLE,
    a BOUNDING_BOX of (length, width, height); covariances zero, as in synthetic_messages."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import Quaternion

    from .ros.bag import CAR, HEIGHT_M, TRUCK, TRUCK_LENGTH_M, object_uuid
    from .ros.convert import sec_to_stamp
    from .traffic import SyntheticTraffic
    if aw is None:
        from .ros import autoware_msgs
        aw = autoware_msgs.require()
    uuids: dict = {}
    out = []
    for f in SyntheticTraffic(n, seed=seed).frames(count):
        msg = aw.TrackedObjects()
        st = sec_to_stamp(f.stamp)
        msg.header.stamp = Time(sec=st.sec, nanosec=st.nanosec)
        msg.header.frame_id = "map"
        objs = []
        for i, vid in enumerate(f.ids):
            u = uuids.get(vid)
            if u is None:
                u = uuids[vid] = np.frombuffer(object_uuid("synthetic", str(vid)), dtype=np.uint8)
            length, width, h = float(f.length[i]), float(f.width[i]), float(f.heading[i])
            label = TRUCK if length >= TRUCK_LENGTH_M else CAR
            o = aw.TrackedObject()
            o.object_id.uuid = u
            o.existence_probability = 1.0
            o.classification = [aw.ObjectClassification(label=label, probability=1.0)]
            k = o.kinematics
            pos = k.pose_with_covariance.pose.position
            pos.x, pos.y = float(f.x[i]), float(f.y[i])
            k.pose_with_covariance.pose.orientation = Quaternion(x=0.0, y=0.0, z=math.sin(h / 2.0), w=math.cos(h / 2.0))
            k.twist_with_covariance.twist.linear.x = float(f.speed[i])
            k.orientation_availability = 2                        # AVAILABLE
            o.shape.type = 0                                      # BOUNDING_BOX
            d = o.shape.dimensions
            d.x, d.y, d.z = length, width, HEIGHT_M[label]
            objs.append(o)
        msg.objects = objs
        out.append(msg)
    return out


def _decode(raw):
    from .ros.cdr import decode_tracked_array
    return decode_tracked_array(raw)


def _encode(ans, dec):
    from .ros.cdr_answer import encode_answer
    return encode_answer(ans, dec.sec, dec.nanosec, "map", "bench")


class _Timers:
    """Wraps the stages' functions (restored by `close`); ``acc[label]`` = seconds in this cycle."""

    def __init__(self):
        self.acc = defaultdict(float)
        self.calls = defaultdict(int)
        self._undo = []
        for label, mod, attr, _ in STAGES:
            owner = importlib.import_module(mod)
            *path, name = attr.split(".")
            for p in path:
                owner = getattr(owner, p)
            self._wrap(owner, name, label)

    def _wrap(self, owner, name, label):
        f = owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)
        acc, calls, clock = self.acc, self.calls, time.perf_counter

        def timed(*a, **k):
            t0 = clock()
            try:
                return f(*a, **k)
            finally:
                acc[label] += clock() - t0
                calls[label] += 1
        setattr(owner, name, timed)
        self._undo.append((owner, name, f))

    def close(self):
        for owner, name, f in reversed(self._undo):
            setattr(owner, name, f)


def cycle_setup(n: int, count: int, paths: bool = True, partition: tuple = (0, 1)):
    """(predictor, messages, BLAS limit) of the node's cycle on synthetic traffic: the bundled default model
    and the US-101 lane map (``partition``: the predictor's vehicle_partition), ``count`` serialized messages
    of ``n`` vehicles, BLAS limited to one thread as the node does (``restore_original_limits()`` when done;
    None without threadpoolctl)."""
    from rclpy.serialization import serialize_message

    from .lanes import LaneMap
    from .models import load_model
    from .online import OnlineConfig, OnlinePredictor, limit_blas_threads
    from .paths import config_file, default_model_path

    blas = limit_blas_threads(1)
    lm = LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml"))
    cfg = OnlineConfig(paths=paths, max_vehicles=max(2000, n), partition=partition)
    op = OnlinePredictor(load_model(default_model_path()), lm, cfg)
    return op, [serialize_message(m) for m in synthetic_messages(n, count)], blas


def run_cycle(op, raw) -> None:
    """One cycle as the node runs it: the message's bytes decoded, the update, the answer's bytes (through
    the module's `_decode` / `_encode`, which the profile's timers wrap)."""
    from . import cycle_profile as me
    dec = me._decode(raw)
    ans = op.update(dec.stamp, dec.batch)
    me._encode(ans, dec)


def run_autoware_cycle(op, shell, msg_type, raw, model_id: str = "bench", marks: list | None = None):
    """One cycle of the node's Autoware mode (ros/node.py's `_on_objects`, `_cycle`, `_publish_objects` and
    `_publish`, without the publishers): the TrackedObjects bytes read (autoware_mode.read_tracked_objects) and
    taken apart (``shell``: an autoware_mode.ObjectShell, ``msg_type``: TrackedObjects), the problems counted, the
    update of the vehicles with ``op``'s paths, then every object's PredictedObjects bytes (object_paths,
    encode_predicted_objects) and the VehicleIntentionArray bytes (encode_answer). Returns (PredictedObjects
    bytes, answer bytes, the update's answer, the ObjectInput); ``marks`` (a list) gets perf_counter() after
    the reading, the update and the PredictedObjects."""
    from .ros import autoware_cdr, autoware_mode
    from .ros.cdr_answer import encode_answer
    cfg = op.cfg
    dec = autoware_mode.read_tracked_objects(raw, msg_type)
    obj = shell.take(dec, cfg.stale_s)
    for cause, k in obj.problems.items():
        op.rejections[cause] += k
    if marks is not None:
        marks.append(time.perf_counter())
    ans = op.update(dec.stamp, obj.batch)
    if marks is not None:
        marks.append(time.perf_counter())
    paths = autoware_mode.object_paths(obj, ans, cfg.path_horizon_s, cfg.path_step_s)
    objects = autoware_cdr.encode_predicted_objects(dec.sec, dec.nanosec, dec.frame_id, dec, paths)
    if marks is not None:
        marks.append(time.perf_counter())
    return objects, encode_answer(ans, dec.sec, dec.nanosec, dec.frame_id, model_id), ans, obj


class _Collections:
    """The garbage collector's runs while installed (gc.callbacks): count and time per generation."""

    def __init__(self):
        self.runs: dict[int, list] = {}
        self._t0 = 0.0
        gc.callbacks.append(self._cb)

    def _cb(self, phase, info) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        else:
            self.runs.setdefault(info["generation"], []).append(time.perf_counter() - self._t0)

    def close(self) -> None:
        if self._cb in gc.callbacks:
            gc.callbacks.remove(self._cb)

    def summary(self) -> dict:
        return {str(g): {"count": len(d), "total_ms": round(sum(d) * 1e3, 3), "max_ms": round(max(d) * 1e3, 3)}
                for g, d in sorted(self.runs.items())}


def profile_cycle(n: int = 200, cycles: int = 300, warm: int = 60, paths: bool = True, top: int = 20) -> dict:
    op, msgs, blas = cycle_setup(n, warm + 2 * cycles, paths)

    def run(op, batch):
        for raw in batch:
            run_cycle(op, raw)

    run(op, msgs[:warm])
    gc.collect()
    gc.freeze()             # as the node does after start-up (ros/spin.py): the set-up's objects out of every collection
    collections = _Collections()
    timers = _Timers()
    per = defaultdict(list)
    total = []
    try:
        for raw in msgs[warm:warm + cycles]:
            timers.acc.clear()
            t0 = time.perf_counter()
            run(op, [raw])
            total.append(time.perf_counter() - t0)
            for label, _, _, _ in STAGES:
                per[label].append(timers.acc.get(label, 0.0))
    finally:
        timers.close()
        collections.close()
        gc.unfreeze()
    whole = percentile(np.array(total) * 1e3, 50)
    rows = []
    depth = {}
    for label, _, _, parent in STAGES:
        depth[label] = 0 if parent is None else depth[parent] + 1
        t = np.array(per[label]) * 1e3
        rows.append({"stage": label, "depth": depth[label], "p50_ms": round(percentile(t, 50), 3),
                     "p99_ms": round(percentile(t, 99), 3), "share": round(float(np.median(t)) / whole, 3),
                     "calls_per_cycle": round(timers.calls[label] / cycles, 2)})
    # the same cycles once more under cProfile: the top functions by own time
    pr = cProfile.Profile()
    pr.enable()
    run(op, msgs[warm + cycles:])
    pr.disable()
    st = pstats.Stats(pr)
    stats = sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:top]
    prof = [{"function": f"{fn.split('/')[-1]}:{line}({name})", "calls_per_cycle": round(nc / cycles, 1),
             "own_ms_per_cycle": round(tt / cycles * 1e3, 3), "cum_ms_per_cycle": round(ct / cycles * 1e3, 3)}
            for (fn, line, name), (cc, nc, tt, ct, _) in stats]
    if blas is not None:
        blas.restore_original_limits()
    out = {"vehicles": n, "paths": paths, "cycles": cycles, "cycle_p50_ms": round(whole, 3),
           "cycle_p99_ms": round(percentile(np.array(total) * 1e3, 99), 3), "stages": rows, "cprofile_top": prof,
           "gc_during_timed_cycles": collections.summary()}
    print(f"profile  n={n} paths {'on' if paths else 'off'}: cycle p50 {out['cycle_p50_ms']:.2f} ms, "
          f"p99 {out['cycle_p99_ms']:.2f} ms ({cycles} cycles, timers on)")
    print("  garbage collections during them: " + (", ".join(
        f"generation {g}: {c['count']} ({c['total_ms']:.2f} ms, longest {c['max_ms']:.2f} ms)"
        for g, c in out["gc_during_timed_cycles"].items()) or "none"))
    print(f"  {'stage':<40} {'p50 ms':>8} {'p99 ms':>8} {'share':>6} {'calls':>6}")
    for r in rows:
        print(f"  {'  ' * r['depth'] + r['stage']:<40} {r['p50_ms']:8.3f} {r['p99_ms']:8.3f} {r['share']:6.1%} "
              f"{r['calls_per_cycle']:6.2f}")
    buf = io.StringIO()
    buf.write(f"  cProfile, top {top} by own time (ms per cycle; cProfile's overhead included):\n")
    for p in prof:
        buf.write(f"  {p['own_ms_per_cycle']:8.3f} own {p['cum_ms_per_cycle']:8.3f} cum {p['calls_per_cycle']:8.1f} "
                  f"calls  {p['function']}\n")
    print(buf.getvalue(), end="", flush=True)
    return out
