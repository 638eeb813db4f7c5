"""Performance benchmarks: ``driving-intention bench --json OUT.json [--quick] [--only NAME]``.

Each benchmark prints its figures and they all go into one JSON (with the machine it ran on):

``scoring``     batch scorer vs hmmlearn's ``score`` called per vehicle and HMM (what a user would
                write), same windows and models, same process; N = 1 ... 500 vehicles; for the paper's
                continuous (GMM-HMM) and discrete settings and the bundled default model. ``batch_ms``
                computes what hmmlearn does (every window's log-likelihood under every HMM, incl. the
                codebook lookup or the standardisation); ``batch_with_decision_ms`` also the suffix
                likelihoods, the decision and the probabilities (the node's work).
``node_cycle``  one prediction cycle as the node runs it (serialized input as the raw subscription
                hands it over -> arrays (ros/cdr.py), window update,
                features with surrounding vehicles, scoring, output message built), synthetic
                traffic (traffic.py) with N = 10, 50, 200 vehicles per message: p50 / p99 / max.
``e2e``         the installed node in its own process over DDS on loopback: a publisher at 10 Hz
                with 200 vehicles, a subscriber; latency from publish to receipt of the answer.
``memory``      the node's RSS before traffic and with 200 vehicles tracked, and per vehicle.
``training``    wall time to train the default model on all its data (`train-default`: NGSIM + the corpus).
``replay``      offline evaluation and live replay speed as multiples of real time.
``scale``       the node's cycle against the number of vehicles, 10 ... 2,000, with and without paths.
``partition``   throughput of 1 predictor and of 2 (vehicle_partition 0/2, 1/2) on one feed of 2,000
                vehicles: messages per second until every predictor answered the last.
``--profile``   where the cycle's time goes (cycle_profile.py): stage timers and cProfile's top functions.
``autoware_cycle``  the node's cycle in its Autoware mode (TrackedObjects bytes -> PredictedObjects bytes of every
                object + the VehicleIntentionArray bytes) side by side with ``node_cycle``'s on TrackedVehicleArray
                of the same traffic, N = 10, 50, 200: p50 / p99 and the ratio (target at 200: within 1.3x).
``autoware_e2e``  the installed node over DDS in its Autoware mode (200 vehicles at 10 Hz, the latency to the
                PredictedObjects) in runs alternating with ``e2e``'s on TrackedVehicleArray: p50 / p99, ratio.
``startup``     wall time from starting the installed ``predictor`` executable to its "predictor ready"
                line (target: under 3 s), and from SIGTERM to its exit; the same for
                ``predictor_lifecycle`` driven through configure and activate over DDS.

Every ROS process gets its environment from ros_env (loopback only, its own domain id).
"""
from __future__ import annotations

import json
import os
import struct
import importlib.util
import platform
import sys
import time
from pathlib import Path

import numpy as np

from .cycle_profile import synthetic_messages
from .measure import percentile, rss_mb

REPO = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("DRIVING_INTENTION_DATA", REPO.parent / "shared" / "data"))


def machine() -> dict:
    info = {"platform": platform.platform(), "python": sys.version.split()[0], "cpus": os.cpu_count(),
            "numpy": np.__version__}
    info["wire_loops"] = ("compiled (ros/_wire.c)" if importlib.util.find_spec("driving_intention.ros._wire")
                          else "Python (ros/_wire.c not built)")
    from .kernels import built
    k = built()
    info["hmm_recursion"] = "compiled (models/_hmm.c)" if k.pop("models/_hmm.c") else "numpy (models/_hmm.c not built)"
    info["core_kernels"] = {name[:-2]: "compiled" if ok else "numpy" for name, ok in k.items()}
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
        info["mem_gib"] = round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2 ** 30, 1)
    except (OSError, ValueError):
        pass
    try:
        from threadpoolctl import threadpool_info
        info["blas"] = [f"{p.get('internal_api')} {p.get('version')} ({p.get('num_threads')} threads)"
                        for p in threadpool_info()]
    except Exception:  # noqa: BLE001
        pass
    info["OPENBLAS_CORETYPE"] = os.environ.get("OPENBLAS_CORETYPE")
    return info


# ---------------------------------------------------------------------- scoring
def _paper_models(quick: bool):
    """The paper's continuous and discrete settings, trained on shared windows (or synthetic ones)."""
    from .models.train import TrainSettings, train
    samples = None
    if (DATA / "ngsim_us101_vehicles").is_dir():
        from .cli import load_samples
        samples = load_samples([DATA / "ngsim_us101_vehicles"], "target.v1", progress=False)[0]
    if samples is None:
        sys.path.insert(0, str(REPO / "test"))
        from helpers import synthetic_samples  # noqa: E402
        samples = synthetic_samples(n_per_class=60)
    keep = 400 if quick else 1500
    cont = train(samples, TrainSettings(kind="continuous", states=4, mixtures=2, keep_max=keep, n_iter=5 if quick else 10,
                                        name="paper continuous (Q=4, M=2)"))
    disc = train(samples, TrainSettings(kind="discrete", states=4, codebook=32, keep_max=keep, n_iter=10,
                                        name="paper discrete (K=32, Q=4)"))
    return samples, [cont, disc]


def bench_scoring(quick: bool) -> list[dict]:
    from .models import Scorer, load_model
    from .models import continuous, discrete
    from .paths import default_model_path

    samples, models = _paper_models(quick)
    models.append(load_model(default_model_path()))
    out = []
    ns = (1, 10, 50, 100, 200) if quick else (1, 10, 50, 100, 200, 500)
    for model in models:
        sc = Scorer(model)
        X_all = samples.X
        if X_all.shape[2] != len(__import__("driving_intention.features", fromlist=["c"]).columns(model.feature_set)):
            from .cli import load_samples
            X_all = _windows_for(model, samples)
        mod = continuous if model.kind == "continuous" else discrete
        hmms = [mod.to_hmmlearn(model, c) for c in range(model.n_components)]
        for n in ns:
            idx = np.arange(n) % X_all.shape[0]
            X = X_all[idx]
            reps = max(3, int(200 / n)) if not quick else max(2, int(50 / n))
            t0 = time.perf_counter()
            for _ in range(reps):
                sc.loglik(X)            # what hmmlearn's score gives: each window's log-likelihood per HMM
            batch = (time.perf_counter() - t0) / reps * 1e3
            t0 = time.perf_counter()
            for _ in range(reps):
                sc.score(X)             # what the node runs: + suffix likelihoods, decision, probabilities
            full = (time.perf_counter() - t0) / reps * 1e3
            hreps = 1 if n >= 100 or quick else 2
            with continuous.stock_hmmlearn():      # hmmlearn as installed, as a user would call it
                t0 = time.perf_counter()
                for _ in range(hreps):
                    for i in range(n):
                        obs = sc.standardize(X[i]) if model.kind == "continuous" else sc.codes(X[i]).reshape(-1, 1)
                        for h in hmms:
                            h.score(obs)
                hl = (time.perf_counter() - t0) / hreps * 1e3
            row = {"model": model.meta.get("name", model.kind), "components": model.n_components, "n": n,
                   "batch_ms": round(batch, 4), "hmmlearn_ms": round(hl, 3), "ratio": round(hl / batch, 1),
                   "batch_with_decision_ms": round(full, 4), "ratio_with_decision": round(hl / full, 1)}
            out.append(row)
            print(f"scoring  {row['model']:<34} n={n:<4} batch {batch:8.3f} ms   hmmlearn {hl:9.2f} ms   "
                  f"ratio {hl / batch:7.1f}x   (with suffixes + decision {full:7.3f} ms, {hl / full:6.1f}x)",
                  flush=True)
    return out


def _windows_for(model, samples):
    """Windows with the model's feature set: rebuilt from the shared data or made up."""
    from .features import columns
    F = len(columns(model.feature_set))
    rng = np.random.default_rng(0)
    X = np.repeat(samples.X[:, :, :1], F, axis=2) * 0 + rng.normal(0, 1, (samples.X.shape[0], 9, F))
    X[:, :, :4] = samples.X[:, :, :4]
    if F > 4:
        X[:, :, 4] = samples.X[:, :, 0] * np.sin(samples.X[:, :, 1])
    return X


# ---------------------------------------------------------------------- node cycle
def bench_node_cycle(quick: bool) -> list[dict]:
    from std_msgs.msg import Header

    from .lanes import LaneMap
    from .models import load_model
    from .legacy.exact_hit_online import OnlinePredictor as PreviousPredictor
    from .online import OnlineConfig, OnlinePredictor, limit_blas_threads
    from .paths import config_file, default_model_path, portable_model_path
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message

    from .ros.cdr import decode_tracked_array
    from .ros.cdr_answer import encode_answer
    from .ros.convert import answer_to_msg

    blas = limit_blas_threads(1)             # as the node does
    lm = LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml"))
    import dataclasses
    d = load_model(default_model_path())

    def written(ans, dec):                   # the node: the answer's bytes written directly (ros/cdr_answer.py)
        return encode_answer(ans, dec.sec, dec.nanosec, "map", "bench")

    def built(ans, dec):                     # before: message objects, then rclpy's serializer (at publish)
        return serialize_message(answer_to_msg(ans, Header(stamp=Time(sec=dec.sec, nanosec=dec.nanosec),
                                                           frame_id="map"), "bench"))
    # side by side, message by message in rotating order (name: model, cycle, settings, answer output):
    # default = the node as it runs (paths on, bytes written); no_paths = publish_paths false (what the
    # paths cost); message_build = no paths, answer built as messages and serialized by rclpy (the
    # answer path before ros/cdr_answer.py); portable = the same HMMs and evidence without v, MLP members
    # and context (what the decision costs); previous = the cycle before the resampled windows of issue 16
    # (legacy/exact_hit_online.py), message_build output - it shares the scorer, decision and features
    # with the node, so it is a baseline of the window bookkeeping only; a whole earlier cycle is
    # scripts/bench_against.sh REV; no_monitor = the default model without its recorded input ranges
    # (what the input monitor costs, issue 17), no paths; numpy_recursion = the node as it runs, its suffix
    # likelihoods by the numpy recursion instead of models/_hmm.c (what the compiled recursion saves); numpy_paths
    # = the same with the predicted paths by numpy instead of _paths.c
    variants = {
        "default": (d, OnlinePredictor, OnlineConfig(paths=True), written),
        "no_paths": (d, OnlinePredictor, OnlineConfig(paths=False), written),
        "message_build": (d, OnlinePredictor, OnlineConfig(paths=False), built),
        "portable": (load_model(portable_model_path()), OnlinePredictor, OnlineConfig(paths=False), written),
        "previous": (d, PreviousPredictor, None, built),
        "no_monitor": (dataclasses.replace(d, meta={k: v for k, v in d.meta.items() if k != "input_ranges"}),
                       OnlinePredictor, OnlineConfig(paths=False), written),
        "numpy_recursion": (d, OnlinePredictor, OnlineConfig(paths=True), written),
        "numpy_paths": (d, OnlinePredictor, OnlineConfig(paths=True), written),
    }
    out = []
    warm, meas = 60, (150 if quick else 600)
    for n in (10, 50, 200):
        # the node's path: the serialized message as the raw subscription hands it over (ros/cdr.py)
        msgs = [serialize_message(m) for m in synthetic_messages(n, warm + meas)]
        ops = {k: (cls(m, lm) if cfg is None else cls(m, lm, cfg)) for k, (m, cls, cfg, _) in variants.items()}
        ops["numpy_recursion"].scorer.compiled = False
        ops["numpy_paths"].paths.compiled = False
        times = {k: [] for k in variants}
        ok = 0
        names = list(variants)
        for k, raw in enumerate(msgs):
            for name in names[k % len(names):] + names[:k % len(names)]:
                t0 = time.perf_counter()
                dec = decode_tracked_array(raw)
                if dec is None:
                    raise RuntimeError("bench messages must take the node's fast path")
                ans = ops[name].update(dec.stamp, dec.batch)
                variants[name][3](ans, dec)
                dt = (time.perf_counter() - t0) * 1e3
                if k >= warm:
                    times[name].append(dt)
                    if name == "default":
                        ok += int((ans.status == 0).sum())
        t = times["default"]
        row = {"n": n, "p50_ms": round(percentile(t, 50), 3), "p99_ms": round(percentile(t, 99), 3),
               "max_ms": round(max(t), 3), "cycles": len(t), "predictions": ok, "model": d.meta.get("name")}
        for name in names[1:]:
            row[f"{name}_p50_ms"] = round(percentile(times[name], 50), 3)
            row[f"{name}_p99_ms"] = round(percentile(times[name], 99), 3)
        row["paths_add_p50_ms"] = round(row["p50_ms"] - row["no_paths_p50_ms"], 3)
        row["p99_vs_previous"] = round(percentile(t, 99) / percentile(times["previous"], 99), 3)
        row["no_paths_p50_vs_message_build"] = round(row["no_paths_p50_ms"] / row["message_build_p50_ms"], 3)
        row["p50_vs_no_monitor"] = round(percentile(times["no_paths"], 50) / percentile(times["no_monitor"], 50), 3)
        row["p50_vs_numpy_recursion"] = round(row["p50_ms"] / row["numpy_recursion_p50_ms"], 3)
        row["p50_vs_numpy_paths"] = round(row["p50_ms"] / row["numpy_paths_p50_ms"], 3)
        out.append(row)
        print(f"node_cycle n={n:<4} p50 {row['p50_ms']:.2f} ms  p99 {row['p99_ms']:.2f} ms  max {row['max_ms']:.2f} ms "
              f"({len(t)} cycles, {ok} predictions, paths on); side by side: without paths p50 "
              f"{row['no_paths_p50_ms']:.2f} (paths add {row['paths_add_p50_ms']:+.2f} ms); answer built as messages "
              f"p50 {row['message_build_p50_ms']:.2f} (written / built {row['no_paths_p50_vs_message_build']:.2f}); "
              f"portable p50 {row['portable_p50_ms']:.2f}; previous cycle p50 {row['previous_p50_ms']:.2f} p99 "
              f"{row['previous_p99_ms']:.2f} (p99 ratio {row['p99_vs_previous']:.2f}); without the input monitor p50 "
              f"{row['no_monitor_p50_ms']:.2f} (ratio {row['p50_vs_no_monitor']:.2f}); numpy recursion p50 "
              f"{row['numpy_recursion_p50_ms']:.2f} (compiled / numpy {row['p50_vs_numpy_recursion']:.3f}); numpy paths p50 "
              f"{row['numpy_paths_p50_ms']:.2f} (compiled / numpy {row['p50_vs_numpy_paths']:.3f})", flush=True)
    if blas is not None:
        blas.restore_original_limits()
    return out


def predicted_objects_count(raw: bytes) -> int:
    """The object count of a serialized PredictedObjects (plain CDR): the uint32 after the header's frame_id."""
    at = 16 + struct.unpack_from("<I", raw, 12)[0]
    return struct.unpack_from("<I", raw, at + (-at & 3))[0]


def check_predicted_objects(raw: bytes, objects_msg, pred_type) -> tuple[int, int]:
    """(objects, objects with more than one path) of a PredictedObjects's bytes, deserialized by rclpy,
    after checking it answers every object of the TrackedObjects ``objects_msg``: the header, the same uuids
    in the same order, at least one path of poses for each; AssertionError otherwise."""
    from rclpy.serialization import deserialize_message
    po = deserialize_message(raw, pred_type)
    if (po.header.stamp.sec, po.header.stamp.nanosec) != (objects_msg.header.stamp.sec,
                                                          objects_msg.header.stamp.nanosec):
        raise AssertionError("PredictedObjects: another header stamp than its TrackedObjects")
    got = [bytes(o.object_id.uuid) for o in po.objects]
    want = [bytes(o.object_id.uuid) for o in objects_msg.objects]
    if got != want:
        raise AssertionError(f"PredictedObjects: {len(got)} objects, not the {len(want)} of the TrackedObjects "
                             "in their order")
    paths = [o.kinematics.predicted_paths for o in po.objects]
    if not all(len(ps) >= 1 and all(len(p.path) >= 1 for p in ps) for ps in paths):
        raise AssertionError("PredictedObjects: an object without a predicted path")
    return len(got), sum(len(ps) > 1 for ps in paths)


def bench_autoware_cycle(quick: bool, ns: tuple = (10, 50, 200), warm: int = 60, meas: int | None = None,
                         check_every: int = 25) -> dict:
    """The node's cycle in its Autoware mode (input_type tracked_objects; cycle_profile.run_autoware_cycle:
    TrackedObjects bytes read and taken apart, the update with paths, the PredictedObjects bytes of every
    object and the VehicleIntentionArray bytes) side by side with today's cycle (`node_cycle`'s default:
    TrackedVehicleArray bytes decoded, the update with paths, the answer bytes) on the same synthetic
    traffic -- the same frames as both message types, serialized once up front -- with two predictors of
    the same model, lane map and settings; message by message, the two in alternating order. Outside the
    timing: the object count of every PredictedObjects, and every ``check_every``-th (and the last)
    deserialized by rclpy and checked object by object (`check_predicted_objects`); the two predictors'
    statuses and intentions compared (the same traffic must give the same answers)."""
    from rclpy.serialization import serialize_message

    from .cycle_profile import run_autoware_cycle, synthetic_objects
    from .lanes import LaneMap
    from .models import load_model
    from .online import OnlineConfig, OnlinePredictor, limit_blas_threads
    from .paths import config_file, default_model_path
    from .ros import autoware_mode
    from .ros.autoware_msgs import require
    from .ros.cdr import decode_tracked_array
    from .ros.cdr_answer import encode_answer
    from .ros.parameters import PARAMETERS

    aw = require()
    blas = limit_blas_threads(1)             # as the node does
    lm = LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml"))
    model = load_model(default_model_path())
    meas = meas if meas is not None else (150 if quick else 600)
    labels = PARAMETERS["vehicle_labels"][0]
    rows = []
    for n in ns:
        count = warm + meas
        tva = [serialize_message(m) for m in synthetic_messages(n, count)]
        objects_msgs = synthetic_objects(n, count, aw=aw)
        tro = [serialize_message(m) for m in objects_msgs]
        ours = OnlinePredictor(model, lm, OnlineConfig(paths=True))
        awp = OnlinePredictor(model, lm, OnlineConfig(paths=True))
        shell = autoware_mode.ObjectShell(labels)         # as the node makes it (its default vehicle_labels)
        t_aw, t_ours = [], []
        st_aw = {"read_take": [], "update": [], "predicted_objects": [], "answer": []}
        st_ours = {"decode": [], "update": [], "answer": []}
        objects_in = objects_out = checked = multi = predictions = same = compared = 0
        out_bytes = []
        for k in range(count):
            order = ("aw", "ours") if k % 2 == 0 else ("ours", "aw")
            for which in order:
                if which == "aw":
                    marks = []
                    t0 = time.perf_counter()
                    objects, _answer, ans_aw, _obj = run_autoware_cycle(awp, shell, aw.TrackedObjects, tro[k], "bench",
                                                                       marks)
                    t1 = time.perf_counter()
                    if k >= warm:
                        t_aw.append((t1 - t0) * 1e3)
                        for name, a, b in zip(st_aw, (t0, *marks), (*marks, t1)):
                            st_aw[name].append((b - a) * 1e3)
                else:
                    t0 = time.perf_counter()
                    dec = decode_tracked_array(tva[k])
                    if dec is None:
                        raise RuntimeError("bench messages must take the node's fast path")
                    ta = time.perf_counter()
                    ans_ours = ours.update(dec.stamp, dec.batch)
                    tb = time.perf_counter()
                    encode_answer(ans_ours, dec.sec, dec.nanosec, "map", "bench")
                    t1 = time.perf_counter()
                    if k >= warm:
                        t_ours.append((t1 - t0) * 1e3)
                        for name, a, b in zip(st_ours, (t0, ta, tb), (ta, tb, t1)):
                            st_ours[name].append((b - a) * 1e3)
            if k < warm:
                continue
            # outside the timing: every object answered, the two cycles' answers the same
            objects_in += len(objects_msgs[k].objects)
            objects_out += predicted_objects_count(objects)
            out_bytes.append(len(objects))
            if (k - warm) % check_every == 0 or k == count - 1:
                got, m = check_predicted_objects(objects, objects_msgs[k], aw.PredictedObjects)
                checked += 1
                multi += m
            predictions += int((ans_aw.status == 0).sum())
            compared += len(ans_aw.status)
            if len(ans_aw.status) == len(ans_ours.status):
                same += int(((ans_aw.status == ans_ours.status) & (ans_aw.intention == ans_ours.intention)).sum())
        if objects_out != objects_in:
            raise AssertionError(f"autoware_cycle n={n}: {objects_out} objects answered of {objects_in}")
        row = {"n": n, "cycles": len(t_aw),
               "autoware_p50_ms": round(percentile(t_aw, 50), 3), "autoware_p99_ms": round(percentile(t_aw, 99), 3),
               "tracked_vehicles_p50_ms": round(percentile(t_ours, 50), 3),
               "tracked_vehicles_p99_ms": round(percentile(t_ours, 99), 3)}
        row["ratio_p50"] = round(row["autoware_p50_ms"] / row["tracked_vehicles_p50_ms"], 3)
        row["ratio_p99"] = round(row["autoware_p99_ms"] / row["tracked_vehicles_p99_ms"], 3)
        row["autoware_stages_p50_ms"] = {k: round(percentile(v, 50), 3) for k, v in st_aw.items()}
        row["tracked_vehicles_stages_p50_ms"] = {k: round(percentile(v, 50), 3) for k, v in st_ours.items()}
        # the update is the same work in both (the same traffic, the same answers): with one p50 of it, from both
        # predictors' updates pooled, the ratio of what the modes add around it, less the update's own noise
        upd = percentile(st_aw["update"] + st_ours["update"], 50)
        rest_aw = sum(v for k, v in row["autoware_stages_p50_ms"].items() if k != "update")
        rest_ours = sum(v for k, v in row["tracked_vehicles_stages_p50_ms"].items() if k != "update")
        row["update_p50_ms_pooled"] = round(upd, 3)
        row["autoware_adds_p50_ms"] = round(rest_aw - rest_ours, 3)
        row["ratio_p50_same_update"] = round((upd + rest_aw) / (upd + rest_ours), 3)
        row.update({"objects_in": objects_in, "objects_answered": objects_out,
                    "every_object_answered": objects_out == objects_in, "messages_checked_by_rclpy": checked,
                    "checked_objects_with_lane_paths": multi, "vehicle_predictions": predictions,
                    "answers_same_as_tracked_vehicles": round(same / compared, 4) if compared else None,
                    "input_bytes": {"tracked_objects": len(tro[-1]), "tracked_vehicle_array": len(tva[-1])},
                    "predicted_objects_bytes_p50": int(np.median(out_bytes)) if out_bytes else 0})
        rows.append(row)
        sa, so = row["autoware_stages_p50_ms"], row["tracked_vehicles_stages_p50_ms"]
        print(f"autoware_cycle n={n:<4} TrackedObjects -> PredictedObjects + intentions p50 {row['autoware_p50_ms']:.2f} ms "
              f"p99 {row['autoware_p99_ms']:.2f} ms; TrackedVehicleArray -> intentions p50 "
              f"{row['tracked_vehicles_p50_ms']:.2f} ms p99 {row['tracked_vehicles_p99_ms']:.2f} ms; autoware / ours "
              f"p50 {row['ratio_p50']:.2f}x p99 {row['ratio_p99']:.2f}x ({len(t_aw)} cycles each; stages p50: read + take "
              f"{sa['read_take']:.2f} vs decode {so['decode']:.2f}, update {sa['update']:.2f} vs {so['update']:.2f}, "
              f"PredictedObjects {sa['predicted_objects']:.2f}, answer {sa['answer']:.2f} vs {so['answer']:.2f}: the mode "
              f"adds {row['autoware_adds_p50_ms']:.2f} ms, ratio with one update p50 {row['ratio_p50_same_update']:.2f}x); "
              f"{objects_out}/{objects_in} objects answered, {checked} messages checked by rclpy, answers the same "
              f"{row['answers_same_as_tracked_vehicles']}", flush=True)
    if blas is not None:
        blas.restore_original_limits()
    out = {"rows": rows, "target_ratio": 1.3,
           "measured": "in one process, message by message in alternating order: TrackedObjects bytes -> "
                       "read_tracked_objects + ObjectShell.take -> update with paths -> object_paths + "
                       "encode_predicted_objects + encode_answer, against TrackedVehicleArray bytes -> "
                       "decode_tracked_array -> update with paths -> encode_answer"}
    big = [r for r in rows if r["n"] == 200]
    if big:
        out["ratio_p50_at_200"] = big[0]["ratio_p50"]
        out["ratio_p99_at_200"] = big[0]["ratio_p99"]
        out["ratio_p50_same_update_at_200"] = big[0]["ratio_p50_same_update"]
        out["within_target_p50"] = big[0]["ratio_p50"] <= 1.3
        print(f"autoware_cycle at 200 vehicles: autoware / ours p50 {out['ratio_p50_at_200']:.2f}x, p99 "
              f"{out['ratio_p99_at_200']:.2f}x, with one update p50 {out['ratio_p50_same_update_at_200']:.2f}x "
              "(target: within 1.3x)", flush=True)
    return out


def bench_paced(quick: bool, n: int = 200, rate_hz: float = 10.0) -> dict:
    """The node's cycle (decode, update with paths, answer bytes) at the feed's pace -- one message every
    1 / rate_hz of wall time, idle in between, as the node runs it -- against the same cycle back to back
    (no pause), alternating in blocks of 20 messages within the run (the first 5 of a back-to-back block,
    still cold, not counted). On this VM a cycle after 100 ms idle takes 1.3-2x as long as a hot one (its
    code and data out of the caches; thread CPU time = wall time, no page faults; docs/performance.md):
    `node_cycle`'s back-to-back figures understate what the node takes live."""
    from .cycle_profile import cycle_setup, run_cycle

    warm, blocks, B = 60, (8 if quick else 30), 20
    op, msgs, blas = cycle_setup(n, warm + B * blocks, paths=True)
    times: dict = {"paced": [], "back_to_back": []}
    period = 1.0 / rate_hz
    print(f"paced: {n} vehicles, {B * blocks} cycles, half of them {period * 1e3:.0f} ms apart ...", flush=True)
    for k, raw in enumerate(msgs):
        mode = "back_to_back" if k < warm or ((k - warm) // B) % 2 else "paced"
        if mode == "paced":
            time.sleep(period)
        t0 = time.perf_counter()
        run_cycle(op, raw)
        if k >= warm and (mode == "paced" or (k - warm) % B >= 5):
            times[mode].append((time.perf_counter() - t0) * 1e3)
    if blas is not None:
        blas.restore_original_limits()
    out = {"n": n, "rate_hz": rate_hz, "paths": True, "cycles": {m: len(t) for m, t in times.items()}}
    for mode, t in times.items():
        out[f"{mode}_p50_ms"] = round(percentile(t, 50), 3)
        out[f"{mode}_p99_ms"] = round(percentile(t, 99), 3)
    out["paced_vs_back_to_back_p50"] = round(out["paced_p50_ms"] / out["back_to_back_p50_ms"], 2)
    print(f"paced    n={n}: at {rate_hz:g} Hz p50 {out['paced_p50_ms']:.2f} ms p99 {out['paced_p99_ms']:.2f} ms; "
          f"back to back p50 {out['back_to_back_p50_ms']:.2f} ms p99 {out['back_to_back_p99_ms']:.2f} ms "
          f"(ratio {out['paced_vs_back_to_back_p50']:.2f})", flush=True)
    return out


def e2e_client(cli, in_topic: str, out_topic: str, msgs: list, rate_hz: float, lat: list, on_sent=None,
               in_type=None, out_type=None) -> int:
    """The end-to-end client on node ``cli``: serialized messages (sec, nanosec, bytes) published raw at
    ``rate_hz`` on ``in_topic``; each answer on ``out_topic`` taken as bytes (raw subscription) and its
    latency from the publish of the message with the same header stamp appended to ``lat`` [ms];
    ``on_sent(k)`` after the k-th publish. ``in_type`` / ``out_type``: the message classes (default
    TrackedVehicleArray / VehicleIntentionArray; any whose header comes first). Returns the number of
    messages sent (answers waited for up to 5 s after the last)."""
    import rclpy
    from driving_intention_msgs.msg import TrackedVehicleArray, VehicleIntentionArray
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    in_type = in_type or TrackedVehicleArray
    out_type = out_type or VehicleIntentionArray

    rel = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000)
    sent: dict = {}

    def on_answer(raw):
        # the answer's bytes as they arrive (raw subscription): the header stamp sits right after the
        # 4-byte CDR encapsulation; no Python deserialization of a 370 kB answer with paths in the timing
        t = sent.get(struct.unpack_from("<iI", raw, 4))
        if t is not None:
            lat.append((time.perf_counter() - t) * 1e3)

    sub = cli.create_subscription(out_type, out_topic, on_answer, rel, raw=True)
    pub = cli.create_publisher(in_type, in_topic, rel)
    deadline = time.time() + 30
    while (pub.get_subscription_count() == 0 or cli.count_publishers(out_topic) == 0) and time.time() < deadline:
        rclpy.spin_once(cli, timeout_sec=0.05)
    period = 1.0 / rate_hz
    t_start = time.perf_counter()
    for k, (sec, nsec, raw) in enumerate(msgs):
        target = t_start + k * period
        while True:                           # spin (answers are taken meanwhile) until the next publish
            now = time.perf_counter()
            if now >= target:
                break
            rclpy.spin_once(cli, timeout_sec=min(0.002, target - now))
        sent[(sec, nsec)] = time.perf_counter()
        pub.publish(raw)
        if on_sent is not None:
            on_sent(k)
    t_end = time.time() + 5
    while len(lat) < len(sent) and time.time() < t_end:
        rclpy.spin_once(cli, timeout_sec=0.05)
    cli.destroy_subscription(sub)
    cli.destroy_publisher(pub)
    return len(sent)


def pinned_core() -> int | None:
    """The core the pinned end-to-end run gives the node's prediction thread (the last this process may use);
    None on a single core or where threads cannot be pinned."""
    from .ros import affinity
    if not affinity.supported() or len(os.sched_getaffinity(0)) < 2:
        return None
    return max(os.sched_getaffinity(0))


def e2e_messages(n: int, count: int, input_type: str = "tracked_vehicles") -> list:
    """The end-to-end feed: (sec, nanosec, bytes) of ``count`` messages of synthetic traffic with ``n``
    vehicles (seed 3), TrackedVehicleArray or (``input_type`` tracked_objects) the same frames as Autoware
    TrackedObjects. Serialized up front: the publisher hands the bytes to DDS as a C++ tracker would, so the
    latency is the node's (and DDS's), not the 1.5 ms rclpy spends serializing 200 vehicles in Python."""
    from rclpy.serialization import serialize_message
    if input_type == "tracked_objects":
        from .cycle_profile import synthetic_objects
        built = synthetic_objects(n, count, seed=3)
    else:
        built = synthetic_messages(n, count, seed=3)
    return [(m.header.stamp.sec, m.header.stamp.nanosec, serialize_message(m)) for m in built]


def bench_e2e(quick: bool, n: int = 200, rate_hz: float = 10.0, executor: str = "single_threaded",
              pin: int | None = None, input_type: str = "tracked_vehicles", duration: float | None = None,
              msgs: list | None = None, lat_out: list | None = None, tag: str = "") -> tuple[dict, dict]:
    """End to end over DDS. ``pin``: the node runs with ``cpu_affinity`` = that core (its prediction thread
    there, its middleware threads on the other cores) and this client process is kept off that core, as a
    deployment that gives the predictor a core of its own. ``input_type`` tracked_objects: the node in its
    Autoware mode, fed TrackedObjects, the latency to the receipt of its PredictedObjects (which it
    publishes before the VehicleIntentionArray); RuntimeError unless its ready line says so. ``duration``
    (default 20 s quick, 600 s), ``msgs`` (`e2e_messages`, built when None), ``lat_out`` (a list: gets
    every latency), ``tag`` (in the topics' namespace) serve repeated runs."""
    from . import ros_env
    from .ros import affinity
    domain = ros_env.apply()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    from .ros.launcher import Predictor

    autoware = input_type == "tracked_objects"
    duration = duration if duration is not None else (20.0 if quick else 600.0)
    count = int(duration * rate_hz)
    ns = f"/bench{os.getpid()}_{executor}{tag}"
    params = {"input_topic": f"{ns}/in", "output_topic": f"{ns}/out", "markers_topic": f"{ns}/markers",
              "diagnostics_topic": f"{ns}/diag", "input_qos": "reliable", "input_qos_depth": 100,
              "lane_map_topic": "", "executor": executor}
    in_type = out_type = None
    out_topic = params["output_topic"]
    if autoware:
        from .ros.autoware_msgs import require
        aw = require()
        in_type, out_type = aw.TrackedObjects, aw.PredictedObjects
        params.update(input_type="tracked_objects", predicted_objects_topic=f"{ns}/objects")
        out_topic = params["predicted_objects_topic"]
    label = executor + (f" executor, prediction thread pinned to core {pin}" if pin is not None else " executor")
    if autoware:
        label += ", Autoware mode (TrackedObjects -> PredictedObjects)"
    if pin is not None:
        params["cpu_affinity"] = str(pin)
    if msgs is None:
        print(f"e2e ({label}): building {count} messages of {n} vehicles ...", flush=True)
        msgs = e2e_messages(n, count, input_type)
    msgs = msgs[:count]
    rclpy.init()
    lat: list = []
    own_cores = os.sched_getaffinity(0) if pin is not None else None
    with Predictor(params, domain_id=domain) as node:
        node.wait_ready()
        ready = next((ln for ln in node.log().splitlines() if "predictor ready" in ln), "")
        if autoware and "PredictedObjects" not in ready:
            raise RuntimeError(f"the installed predictor did not start in its Autoware mode: {ready or node.log()[-2000:]}")
        if own_cores is not None:                # the client's threads off the node's core (the node started first:
            affinity.move_all(own_cores - {pin})  # a child inherits the affinity)
        rss0 = rss_mb(node.proc.pid)
        cli = rclpy.create_node(f"bench_client_{os.getpid()}")
        node_ms: list = []                       # the node's own callback time, from its diagnostics

        def on_diag(msg):
            for stt in msg.status:
                kv = {v.key: v.value for v in stt.values}
                if "cycle_ms_mean" in kv and lat:           # periods with answers measured
                    node_ms.append((float(kv["cycle_ms_mean"]), float(kv["cycle_ms_p99"])))

        cli.create_subscription(DiagnosticArray, params["diagnostics_topic"], on_diag, 10)
        rss_warm = None

        def on_sent(k):
            nonlocal rss_warm
            if k == int(10 * rate_hz):
                rss_warm = rss_mb(node.proc.pid)
            if k % int(rate_hz * 30) == 0 and k:
                print(f"e2e: {k}/{count} sent, {len(lat)} answered, p99 so far {percentile(lat, 99):.2f} ms", flush=True)

        n_sent = e2e_client(cli, params["input_topic"], out_topic, msgs, rate_hz, lat, on_sent, in_type, out_type)
        rss_end = rss_mb(node.proc.pid)
        cli.destroy_node()
    rclpy.try_shutdown()
    if own_cores is not None:
        affinity.move_all(own_cores)
    if lat_out is not None:
        lat_out.extend(lat)
    e2e = {"n": n, "rate_hz": rate_hz, "duration_s": duration,
           "executor": executor, "cpu_affinity": params.get("cpu_affinity", ""), "input_type": input_type,
           "measured": "publish of the serialized input -> the answer's bytes received by a raw rclpy subscription"
                       + (" (the PredictedObjects)" if autoware else ""),
           "p50_ms": round(percentile(lat, 50), 3),
           "p99_ms": round(percentile(lat, 99), 3), "max_ms": round(max(lat), 3) if lat else None,
           "sent": n_sent, "answered": len(lat), "lost": n_sent - len(lat)}
    if autoware:
        e2e["node_ready_line"] = ready[ready.find("predictor ready"):][:400]
    if node_ms:
        # inside the node (its diagnostics: input callback -> answer published, per diagnostics period): the
        # rest of the end-to-end figure is DDS, the executors and the client (scripts/e2e_floor.py: that floor)
        e2e["node_callback_ms_mean"] = round(float(np.median([m for m, _ in node_ms])), 3)
        e2e["node_callback_ms_p99"] = round(float(np.median([q for _, q in node_ms])), 3)
    mem = {"rss_mb_idle": round(rss0, 1), "rss_mb": round(rss_warm or rss_end, 1), "rss_mb_end": round(rss_end, 1),
           "per_vehicle_kb": round(((rss_warm or rss_end) - rss0) * 1024 / n, 1), "vehicles": n}
    print(f"e2e      {label}, n={n} at {rate_hz:g} Hz for {duration:g} s: p50 {e2e['p50_ms']:.2f} ms  p99 {e2e['p99_ms']:.2f} ms  "
          f"sent {e2e['sent']} answered {e2e['answered']}" + (
              f"; in the node's callback: mean {e2e['node_callback_ms_mean']:.2f} ms, p99 {e2e['node_callback_ms_p99']:.2f} ms"
              " (median over its diagnostics periods)" if node_ms else ""), flush=True)
    print(f"memory   node RSS {mem['rss_mb_idle']} MB idle, {mem['rss_mb']} MB with {n} vehicles "
          f"({mem['per_vehicle_kb']} kB per vehicle), {mem['rss_mb_end']} MB at the end", flush=True)
    return e2e, mem


def bench_autoware_e2e(quick: bool, n: int = 200, rate_hz: float = 10.0, rounds: int | None = None,
                       duration: float | None = None) -> dict:
    """The installed node end to end in its Autoware mode (`bench_e2e` with input_type tracked_objects:
    TrackedObjects published raw at ``rate_hz``, the latency to the receipt of the PredictedObjects) in runs
    alternating with `bench_e2e` on TrackedVehicleArray of the same traffic (the latency to the
    VehicleIntentionArray), a new node each run: ``rounds`` rounds (2 quick, 4) of one run each, the order
    swapped every round, ``duration`` s per run (20 quick, 60). Figures pooled over the runs of a kind, and
    the ratio autoware / ours of the pooled p50 / p99 and of each round's p50."""
    rounds = rounds or (2 if quick else 4)
    duration = duration or (20.0 if quick else 60.0)
    count = int(duration * rate_hz)
    kinds = ("tracked_vehicles", "tracked_objects")
    print(f"autoware_e2e: building {count} messages of {n} vehicles of each kind ...", flush=True)
    msgs = {k: e2e_messages(n, count, k) for k in kinds}
    lat = {k: [] for k in kinds}
    runs = {k: [] for k in kinds}
    for r in range(rounds):
        for k in (kinds if r % 2 == 0 else kinds[::-1]):
            e, _ = bench_e2e(quick, n=n, rate_hz=rate_hz, input_type=k, duration=duration, msgs=msgs[k],
                             lat_out=lat[k], tag=f"_{k}_{r}")
            runs[k].append(e)
    out = {"n": n, "rate_hz": rate_hz, "rounds": rounds, "duration_s_per_run": duration,
           "measured": "publish of the serialized input -> the answer's bytes received by a raw rclpy subscription "
                       "(tracked_objects: the PredictedObjects; tracked_vehicles: the VehicleIntentionArray), "
                       "runs of the two alternating, a new node each run"}
    for k in kinds:
        name = "autoware" if k == "tracked_objects" else "tracked_vehicles"
        out[name] = {"p50_ms": round(percentile(lat[k], 50), 3), "p99_ms": round(percentile(lat[k], 99), 3),
                     "max_ms": round(max(lat[k]), 3) if lat[k] else None,
                     "sent": sum(e["sent"] for e in runs[k]), "answered": sum(e["answered"] for e in runs[k]),
                     "runs": [{key: e.get(key) for key in ("p50_ms", "p99_ms", "sent", "answered", "node_callback_ms_mean",
                                                           "node_callback_ms_p99")} for e in runs[k]]}
    out["node_ready_line"] = runs["tracked_objects"][0].get("node_ready_line")
    a, o = out["autoware"], out["tracked_vehicles"]
    out["ratio_p50"] = round(a["p50_ms"] / o["p50_ms"], 3)
    out["ratio_p99"] = round(a["p99_ms"] / o["p99_ms"], 3)
    out["ratio_p50_per_round"] = [round(x["p50_ms"] / y["p50_ms"], 3) for x, y in zip(a["runs"], o["runs"])]
    cb = [(x.get("node_callback_ms_mean"), y.get("node_callback_ms_mean")) for x, y in zip(a["runs"], o["runs"])]
    if all(x and y for x, y in cb):
        out["node_callback_mean_ratio_per_round"] = [round(x / y, 3) for x, y in cb]
    print(f"autoware_e2e n={n} at {rate_hz:g} Hz, {rounds} x {duration:g} s each: Autoware mode p50 {a['p50_ms']:.2f} ms "
          f"p99 {a['p99_ms']:.2f} ms ({a['answered']}/{a['sent']} answered); TrackedVehicleArray p50 {o['p50_ms']:.2f} ms "
          f"p99 {o['p99_ms']:.2f} ms ({o['answered']}/{o['sent']}); autoware / ours p50 {out['ratio_p50']:.2f}x "
          f"p99 {out['ratio_p99']:.2f}x (per round p50 {out['ratio_p50_per_round']})", flush=True)
    return out


# ---------------------------------------------------------------------- training and replay
def bench_training(quick: bool) -> float | None:
    """Wall time of `train-default` (default_model.py): the simulated corpus (built, or found in the cache),
    the windows of both NGSIM sets and 20,000 of the corpus's, the HMMs and the decision."""
    from .default_model import train_default
    if not (DATA / "ngsim_us101_vehicles").is_dir():
        print("training: no shared data; skipped")
        return None
    _, t = train_default(DATA, progress=False)
    print(f"training default model on all its data ({t['windows']} windows): {t['total_s']:.1f} s (corpus "
          f"{t['corpus_s']:.1f} s, windows {t['windows_s']:.1f} s, HMMs + decision {t['train_s']:.1f} s)", flush=True)
    return t["total_s"]


def bench_replay(quick: bool, tmp: Path) -> dict:
    from .cli import load_samples
    from .datasets import load_folder
    from .evaluation import evaluate_model
    from .models import load_model
    from .paths import default_model_path
    out = {}
    src = DATA / "ngsim_us101_commonroad"
    if not src.is_dir():
        print("replay: no shared data; skipped")
        return out
    model = load_model(default_model_path())
    scenes = load_folder(src).scenes
    real = sum(s.duration for s in scenes)
    t0 = time.time()
    samples, _ = load_samples([src], model.feature_set, progress=False)
    evaluate_model(model, samples)
    off = time.time() - t0
    out["offline_x_realtime"] = round(real / off, 1)
    print(f"replay   offline evaluation of {len(scenes)} scenes ({real:.0f} s of traffic): {off:.1f} s = "
          f"{real / off:.0f}x real time", flush=True)
    from .ros.bag import write_bag
    from .ros.replay import replay_bag
    sub = scenes[:8] if quick else scenes
    bag = tmp / "bench_bag"
    write_bag(sub, bag)
    res = replay_bag(bag, default_model_path())
    out["replay_x_realtime"] = res.facts.get("replay_speed_x")
    out["replay_scenes"] = len(sub)
    out["replay_messages"] = res.facts.get("frames_published", res.facts.get("messages_published"))
    out["replay_missing_answers"] = res.facts.get("missing_answers")
    print(f"replay   live replay through the node: {out['replay_x_realtime']}x real time", flush=True)
    return out


def bench_startup(quick: bool) -> dict:
    import signal
    import uuid

    from . import ros_env
    domain = ros_env.apply()
    import rclpy
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    from .ros.launcher import RosProcess

    runs = 3 if quick else 10
    ns = f"/bench{os.getpid()}"
    params = {"input_topic": f"{ns}/in", "output_topic": f"{ns}/out", "markers_topic": f"{ns}/markers",
              "diagnostics_topic": f"{ns}/diag", "lane_map_topic": ""}
    ready, stop, lc_up, lc_stop = [], [], [], []
    for _ in range(runs):
        p = RosProcess("predictor", params, domain_id=domain)
        t0 = time.monotonic()
        p.start()
        p.wait_for("predictor ready", timeout=60)
        ready.append(time.monotonic() - t0)
        t1 = time.monotonic()
        p.stop(sig=signal.SIGTERM)
        stop.append(time.monotonic() - t1)
    rclpy.init()
    cli = rclpy.create_node(f"bench_startup_{os.getpid()}")
    try:
        for _ in range(runs):
            name = "pred_" + uuid.uuid4().hex[:8]
            p = RosProcess("predictor_lifecycle", params, domain_id=domain, extra_args=["-r", f"__node:={name}"])
            t0 = time.monotonic()
            p.start()
            srv = cli.create_client(ChangeState, f"/{name}/change_state")
            srv.wait_for_service(timeout_sec=60)
            for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
                fut = srv.call_async(ChangeState.Request(transition=Transition(id=tid)))
                rclpy.spin_until_future_complete(cli, fut, timeout_sec=60)
                if not (fut.done() and fut.result().success):
                    raise RuntimeError(f"lifecycle transition {tid} failed: {p.log()[-1000:]}")
            lc_up.append(time.monotonic() - t0)
            cli.destroy_client(srv)
            t1 = time.monotonic()
            p.stop(sig=signal.SIGTERM)
            lc_stop.append(time.monotonic() - t1)
    finally:
        cli.destroy_node()
        rclpy.try_shutdown()

    def fig(v):
        return {"median_s": round(float(np.median(v)), 3), "max_s": round(float(np.max(v)), 3), "runs": len(v)}
    out = {"predictor_ready": fig(ready), "predictor_sigterm_exit": fig(stop),
           "lifecycle_start_configure_activate": fig(lc_up), "lifecycle_sigterm_exit": fig(lc_stop),
           "target_ready_s": 3.0}
    print(f"startup  predictor: start -> 'predictor ready' median {out['predictor_ready']['median_s']:.2f} s, max "
          f"{out['predictor_ready']['max_s']:.2f} s (target < 3 s); SIGTERM -> exit median "
          f"{out['predictor_sigterm_exit']['median_s']:.2f} s", flush=True)
    print(f"startup  predictor_lifecycle: start + configure + activate median "
          f"{out['lifecycle_start_configure_activate']['median_s']:.2f} s, max "
          f"{out['lifecycle_start_configure_activate']['max_s']:.2f} s; SIGTERM -> exit median "
          f"{out['lifecycle_sigterm_exit']['median_s']:.2f} s", flush=True)
    return out


def bench_scale(quick: bool) -> list[dict]:
    """The node's cycle (decode, update with paths, answer bytes) against the number of vehicles per
    message, 10 ... 2,000 (the max_vehicles default): does the cost grow linearly?"""
    from .lanes import LaneMap
    from .models import load_model
    from .online import OnlineConfig, OnlinePredictor, limit_blas_threads
    from .paths import config_file, default_model_path
    from rclpy.serialization import serialize_message

    from .ros.cdr import decode_tracked_array
    from .ros.cdr_answer import encode_answer

    blas = limit_blas_threads(1)
    lm = LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml"))
    model = load_model(default_model_path())
    out = []
    for n in (10, 50, 200, 500, 1000, 2000):
        warm, meas = 50, (30 if quick else 120)
        msgs = [serialize_message(m) for m in synthetic_messages(n, warm + meas, seed=11)]
        for paths in (True, False):
            op = OnlinePredictor(model, lm, OnlineConfig(paths=paths, max_vehicles=max(2000, n)))
            times = []
            for k, raw in enumerate(msgs):
                t0 = time.perf_counter()
                dec = decode_tracked_array(raw)
                ans = op.update(dec.stamp, dec.batch)
                encode_answer(ans, dec.sec, dec.nanosec, "map", "bench")
                if k >= warm:
                    times.append((time.perf_counter() - t0) * 1e3)
            row = {"n": n, "paths": paths, "p50_ms": round(percentile(times, 50), 3),
                   "p99_ms": round(percentile(times, 99), 3), "us_per_vehicle_p50": round(percentile(times, 50) * 1e3 / n, 1),
                   "cycles": len(times)}
            out.append(row)
            print(f"scale    n={n:<5} paths {'on ' if paths else 'off'} p50 {row['p50_ms']:.2f} ms  p99 {row['p99_ms']:.2f} ms "
                  f"({row['us_per_vehicle_p50']:.1f} us per vehicle)", flush=True)
    if blas is not None:
        blas.restore_original_limits()
    return out


def bench_partition(quick: bool, n: int = 2000) -> dict:
    """Throughput of 1 predictor and of 2 with vehicle_partition 0/2 and 1/2 on one feed of n vehicles:
    messages published back to back (reliable, none lost), until every predictor answered the last."""
    from . import ros_env
    domain = ros_env.apply()
    import rclpy
    from driving_intention_msgs.msg import TrackedVehicleArray, VehicleIntentionArray
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message

    from .ros.launcher import Predictor

    count = 12 if quick else 40
    warm = 6
    print(f"partition: building {count} messages of {n} vehicles ...", flush=True)
    msgs = [serialize_message(m) for m in synthetic_messages(n, count + warm, seed=5)]
    rel = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=count + warm)
    rclpy.init()
    out = {"vehicles": n, "messages": count}
    try:
        for parts in (1, 2):
            ns = f"/benchpart{os.getpid()}_{parts}"
            procs = [Predictor({"input_topic": f"{ns}/in", "output_topic": f"{ns}/out{i}",
                                "markers_topic": f"{ns}/markers{i}", "diagnostics_topic": f"{ns}/diag{i}",
                                "input_qos": "reliable", "input_qos_depth": count + warm, "lane_map_topic": "",
                                "max_vehicles": max(2000, n), "vehicle_partition": f"{i}/{parts}"}, domain_id=domain)
                     for i in range(parts)]
            cli = rclpy.create_node(f"bench_partition_{os.getpid()}_{parts}")
            done = [[] for _ in range(parts)]
            for i in range(parts):
                cli.create_subscription(VehicleIntentionArray, f"{ns}/out{i}",
                                        lambda raw, i=i: done[i].append(time.perf_counter()), rel, raw=True)
            pub = cli.create_publisher(TrackedVehicleArray, f"{ns}/in", rel)
            try:
                for p in procs:
                    p.start()
                for p in procs:
                    p.wait_ready(60)
                deadline = time.time() + 30
                while (pub.get_subscription_count() < parts or any(cli.count_publishers(f"{ns}/out{i}") == 0
                                                                   for i in range(parts))) and time.time() < deadline:
                    rclpy.spin_once(cli, timeout_sec=0.05)
                for raw in msgs[:warm]:                       # warm-up: windows fill, caches warm
                    pub.publish(raw)
                    rclpy.spin_once(cli, timeout_sec=0.2)
                while any(len(d) < warm for d in done) and time.time() < deadline + 60:
                    rclpy.spin_once(cli, timeout_sec=0.05)
                t0 = time.perf_counter()
                for raw in msgs[warm:]:
                    pub.publish(raw)
                end = time.time() + 120
                while any(len(d) < warm + count for d in done) and time.time() < end:
                    rclpy.spin_once(cli, timeout_sec=0.02)
                last = max(d[-1] for d in done)
                answered = min(len(d) for d in done) - warm
            finally:
                cli.destroy_node()
                for p in procs:
                    p.stop()
            rate = answered / (last - t0)
            out[f"processes_{parts}"] = {"messages_per_s": round(rate, 2), "vehicles_per_s": round(rate * n),
                                         "answered": answered}
            print(f"partition {parts} process(es), {n} vehicles: {rate:.2f} messages/s = {rate * n:.0f} vehicle "
                  f"answers/s ({answered} of {count} messages answered by every process)", flush=True)
    finally:
        rclpy.try_shutdown()
    out["speedup"] = round(out["processes_2"]["messages_per_s"] / out["processes_1"]["messages_per_s"], 2)
    print(f"partition: 2 processes / 1 = {out['speedup']:.2f}x", flush=True)
    out["in_process"] = partition_update_times(msgs, n)
    return out


def partition_update_times(msgs: list, n: int) -> dict:
    """What one predictor of a partition does per message, in one process (not through DDS, whose figure
    above moves by +-30 % between runs here): the update at 2,000 vehicles of a whole predictor (0/1) and of
    the two halves (0/2, 1/2), message by message in turn on the same messages, p50 after 10 warm-up."""
    from .cycle_profile import cycle_setup
    from .ros.cdr import decode_tracked_array
    ops, blas = {}, None
    for p, pt in (("0/1", (0, 1)), ("0/2", (0, 2)), ("1/2", (1, 2))):
        ops[p], _, limit = cycle_setup(n, 0, partition=pt)       # the node's predictor, BLAS on one thread
        blas = blas or limit
    times: dict = {p: [] for p in ops}
    for k, raw in enumerate(msgs):
        dec = decode_tracked_array(raw)
        for p, op in ops.items():
            t0 = time.perf_counter()
            op.update(dec.stamp, dec.batch)
            if k >= 10:
                times[p].append((time.perf_counter() - t0) * 1e3)
    if blas is not None:
        blas.restore_original_limits()
    res = {f"update_p50_ms_{p.replace('/', '_of_')}": round(percentile(np.array(t), 50), 3) for p, t in times.items()}
    half = (res["update_p50_ms_0_of_2"] + res["update_p50_ms_1_of_2"]) / 2
    res["half_over_whole"] = round(half / res["update_p50_ms_0_of_1"], 3)
    print(f"partition in one process, {n} vehicles: update p50 {res['update_p50_ms_0_of_1']:.2f} ms whole, "
          f"{res['update_p50_ms_0_of_2']:.2f} / {res['update_p50_ms_1_of_2']:.2f} ms the halves "
          f"(= {res['half_over_whole']:.2f} of the whole)", flush=True)
    return res


BENCHES = ("scoring", "node_cycle", "paced", "e2e", "training", "replay", "startup", "partition", "scale",
           "autoware_cycle", "autoware_e2e")


def cmd_bench(a) -> int:
    import tempfile
    only = a.only or ([] if getattr(a, "profile", False) else list(BENCHES))
    bad = [b for b in only if b not in BENCHES]
    if bad:
        print(f"bench: unknown benchmark(s) {bad}; known: {', '.join(BENCHES)}", file=sys.stderr)
        return 2
    res: dict = {"machine": machine(), "quick": bool(a.quick), "started": time.strftime("%Y-%m-%d %H:%M:%S")}
    t0 = time.time()
    with tempfile.TemporaryDirectory() as tmp:
        if getattr(a, "profile", False):
            from .cycle_profile import profile_cycle
            res["profile"] = profile_cycle(getattr(a, "vehicles", 200), cycles=100 if a.quick else 300)
        if "scoring" in only:
            res["scoring"] = bench_scoring(a.quick)
        if "node_cycle" in only:
            res["node_cycle"] = bench_node_cycle(a.quick)
        if "paced" in only:
            res["paced"] = bench_paced(a.quick)
        if "e2e" in only:
            res["e2e"], mem = bench_e2e(a.quick, n=getattr(a, "e2e_vehicles", 200))
            # the same with rclpy's EventsExecutor in the node (parameter executor: events), right after
            res["e2e_events_executor"], _ = bench_e2e(a.quick, n=getattr(a, "e2e_vehicles", 200), executor="events")
            # and with the prediction thread on a core of its own (parameter cpu_affinity), right after
            core = pinned_core()
            if core is not None:
                res["e2e_pinned"], _ = bench_e2e(a.quick, n=getattr(a, "e2e_vehicles", 200), pin=core)
            res["memory"] = mem
            res["rss_mb"] = mem["rss_mb"]
        if "training" in only:
            res["training_s"] = bench_training(a.quick)
        if "replay" in only:
            r = bench_replay(a.quick, Path(tmp))
            res["replay"] = r
            res["replay_x_realtime"] = r.get("replay_x_realtime")
            res["offline_x_realtime"] = r.get("offline_x_realtime")
        if "startup" in only:
            res["startup"] = bench_startup(a.quick)
        if "partition" in only:
            res["partition"] = bench_partition(a.quick)
        if "scale" in only:
            res["scale"] = bench_scale(a.quick)
        if "autoware_cycle" in only:
            res["autoware_cycle"] = bench_autoware_cycle(a.quick)
        if "autoware_e2e" in only:
            res["autoware_e2e"] = bench_autoware_e2e(a.quick, n=getattr(a, "e2e_vehicles", 200))
    res["seconds"] = round(time.time() - t0, 1)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1))
    print(f"wrote {a.json} ({res['seconds']} s)")
    return 0
