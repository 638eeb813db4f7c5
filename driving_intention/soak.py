"""Soak test of the LIVE predictor: hours of simulated traffic through the installed node over DDS.

    driving-intention soak --json OUT.json [--plot OUT.png] [--messages 36000] [--vehicles 200]
                           [--window 4] [--warmup 3000] [--seed 7]

The installed ``predictor`` executable runs as a separate process (ros/launcher.Predictor) on this
run's own ROS_DOMAIN_ID with loopback-only discovery (ros_env), reliable input QoS and topics of its
own. traffic.SyntheticTraffic drives ``--vehicles`` vehicles over the NGSIM lane map (vehicles leave
at the end of the road and new ones, with new ids, enter at the start); one TrackedVehicleArray per
0.1 s of stamps, published as fast as the node answers with at most ``--window`` messages
outstanding. 36,000 messages are one hour of traffic at 10 Hz.

Recorded over time (every ``--sample-every`` messages): the node's resident memory
(/proc/<pid>/status VmRSS), its tracked-vehicle count (diagnostics ``tracked_vehicles``) against
the number of vehicles present (seen within ``stale_s`` of the stamp, an upper bound of what the
node may hold), the node's own cycle p99 (diagnostics ``cycle_ms_p99``) and the end-to-end latency
of the answers (publish to answer, per interval p50 / p99). The JSON has every sample and a
summary; the PNG plots them. Targets (``passed``): RSS growth after the warm-up <= 10 MB; tracked
vehicles never more than present; every message answered.
"""
from __future__ import annotations

import json
import math
import time
import uuid
from collections import deque
from pathlib import Path

import numpy as np

from . import ros_env
from .measure import percentile, rss_mb

RSS_GROWTH_LIMIT_MB = 10.0


def run_soak(messages: int = 36_000, vehicles: int = 200, window: int = 4, warmup: int = 3000, seed: int = 7,
             sample_every: int = 100, progress: bool = True, log_path: str | Path | None = None,
             stale_s: float = 2.0, domain_id: int | None = None) -> dict:
    domain = ros_env.apply(domain_id)        # loopback only, this run's domain, before rclpy is used
    problem = ros_env.check()
    if problem:
        raise RuntimeError(f"refusing to soak: {problem}")
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from driving_intention_msgs.msg import TrackedVehicleArray, VehicleIntentionArray
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import deserialize_message

    from .datasets.rosbag import header_stamp_ns
    from .ros.convert import make_tracked_array
    from .ros.launcher import Predictor
    from .traffic import SyntheticTraffic

    warmup = min(warmup, max(messages - 1, 0))
    ns = "/soak_" + uuid.uuid4().hex[:10]
    topics = {"input_topic": f"{ns}/tracked_vehicles", "odometry_topic": f"{ns}/odometry",
              "output_topic": f"{ns}/vehicle_intentions", "markers_topic": f"{ns}/markers",
              "diagnostics_topic": f"{ns}/diagnostics", "lane_map_topic": f"{ns}/lane_map"}
    params = {**topics, "input_qos": "reliable", "input_qos_depth": 100, "stale_s": float(stale_s)}
    traffic = SyntheticTraffic(vehicles, seed=seed)
    samples: list = []
    facts = {"messages": messages, "vehicles": vehicles, "window": window, "warmup_messages": warmup,
             "domain_id": domain, "topics": topics}
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = None
    try:
        with Predictor(params, domain_id=domain, log_path=log_path) as proc:
            node = rclpy.create_node("driving_intention_soak_" + uuid.uuid4().hex[:6], context=ctx,
                                     start_parameter_services=False, enable_rosout=False)
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(node)
            rel = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                             history=HistoryPolicy.KEEP_LAST, depth=1000)
            sent_at: dict = {}
            sent_k: dict = {}
            lat: list = []
            lat_k: list = []                 # message index of each latency
            diag_p99: list = []              # (message index, cycle_ms_p99 of one diagnostics period)
            answered = [0]
            statuses = np.zeros(4, dtype=np.int64)
            parse_next = [False]
            bad_answers = [0]
            diag = {}

            def on_answer(raw: bytes) -> None:
                st = header_stamp_ns(raw)
                t = sent_at.pop(st, None)
                if t is not None:
                    lat.append((time.perf_counter() - t) * 1e3)
                    lat_k.append(sent_k.pop(st, -1))
                answered[0] += 1
                if parse_next[0]:            # a full decode now and then: the answers are well-formed
                    parse_next[0] = False
                    msg = deserialize_message(raw, VehicleIntentionArray)
                    for v in msg.intentions:
                        statuses[min(int(v.status), 3)] += 1
                        p = (v.probability_left, v.probability_right, v.probability_keep)
                        if v.status == 0 and not (all(map(math.isfinite, p)) and abs(sum(p) - 1) < 1e-5):
                            bad_answers[0] += 1

            def on_diag(msg) -> None:
                vals = {kv.key: kv.value for kv in msg.status[0].values}
                vals["_stamp_ns"] = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                diag.update(vals)
                diag_hist.append(vals)

            diag_hist: deque = deque(maxlen=64)
            node.create_subscription(VehicleIntentionArray, topics["output_topic"], on_answer, rel, raw=True)
            node.create_subscription(DiagnosticArray, topics["diagnostics_topic"], on_diag, 100)
            pub = node.create_publisher(TrackedVehicleArray, topics["input_topic"], rel)
            proc.wait_ready(timeout=60.0)
            deadline = time.time() + 30
            while pub.get_subscription_count() == 0 or node.count_publishers(topics["output_topic"]) == 0:
                ex.spin_once(timeout_sec=0.02)
                if time.time() > deadline:
                    raise RuntimeError(f"the predictor did not match the soak client: {proc.log()[-1500:]}")
            time.sleep(0.5)
            ex.spin_once(timeout_sec=0.05)
            pid = proc.proc.pid
            rss0 = rss_mb(pid)
            last_seen: dict = {}
            present_at: dict = {}            # stamp_ns -> vehicles present (seen within stale_s)
            worst_excess = -10 ** 9
            tracked_seen: list = []
            t_start = time.time()
            t_first = traffic.t
            lat_mark = 0
            stall_deadline = None
            if progress:
                print(f"soak: node pid {pid}, domain {domain}, {messages} messages of {vehicles} vehicles, "
                      f"window {window}; RSS idle {rss0:.1f} MB", flush=True)
            for k in range(messages):
                fr = traffic.step()
                msg = make_tracked_array(fr.stamp, "map", fr.ids, fr.x, fr.y, fr.heading, fr.speed, fr.length,
                                         fr.width)
                st_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                for vid in fr.ids:
                    last_seen[vid] = fr.stamp
                if k % 50 == 0:
                    for vid in [v for v, s in last_seen.items() if fr.stamp - s > stale_s + 1.0]:
                        del last_seen[vid]
                present_at[st_ns] = sum(1 for s in last_seen.values() if fr.stamp - s <= stale_s + 1e-6)
                while k - answered[0] >= window:          # at most `window` outstanding
                    ex.spin_once(timeout_sec=0.05)
                    if stall_deadline is None:
                        stall_deadline = time.time() + 30
                    if time.time() > stall_deadline:
                        if proc.proc.poll() is not None:
                            raise RuntimeError(f"the predictor died: {proc.log()[-2000:]}")
                        raise RuntimeError(f"no answer for 30 s at message {k}: {proc.log()[-2000:]}")
                stall_deadline = None
                sent_at[st_ns] = time.perf_counter()
                sent_k[st_ns] = k
                if k % sample_every == 0:
                    parse_next[0] = True
                pub.publish(msg)
                ex.spin_once(timeout_sec=0)
                # the node's tracked count against the vehicles present at the diagnostics' stamp
                while diag_hist:
                    d = diag_hist.popleft()
                    pres = present_at.get(d["_stamp_ns"])
                    if "cycle_ms_p99" in d:
                        diag_p99.append((k, float(d["cycle_ms_p99"])))
                    if pres is not None and "tracked_vehicles" in d:
                        tr = int(d["tracked_vehicles"])
                        tracked_seen.append(tr)
                        worst_excess = max(worst_excess, tr - pres)
                if len(present_at) > 400:
                    for key in sorted(present_at)[:200]:
                        del present_at[key]
                if k % sample_every == 0 or k == messages - 1 or k == warmup:
                    rec = {"k": k, "stamp_min": round((fr.stamp - t_first) / 60.0, 4),
                           "wall_s": round(time.time() - t_start, 2), "rss_mb": round(rss_mb(pid), 2),
                           "tracked": int(diag.get("tracked_vehicles", -1)), "present": present_at[st_ns],
                           "cycle_ms_p99_diag": float(diag.get("cycle_ms_p99", "nan")),
                           "latency_ms_p50": round(percentile(lat[lat_mark:], 50), 3),
                           "latency_ms_p99": round(percentile(lat[lat_mark:], 99), 3), "answered": answered[0]}
                    lat_mark = len(lat)
                    samples.append(rec)
                    if progress and (k % (sample_every * 30) == 0 or k == messages - 1):
                        print(f"soak: {k + 1}/{messages} ({rec['stamp_min']:.1f} min of stamps, {rec['wall_s']:.0f} s): "
                              f"RSS {rec['rss_mb']:.1f} MB, tracked {rec['tracked']} (present {rec['present']}), "
                              f"cycle p99 {rec['cycle_ms_p99_diag']:.2f} ms, latency p99 {rec['latency_ms_p99']:.2f} ms",
                              flush=True)
            end = time.time() + 30
            while answered[0] < messages and time.time() < end:
                ex.spin_once(timeout_sec=0.05)
            end = time.time() + 1.0
            while time.time() < end:
                ex.spin_once(timeout_sec=0.05)
            wall = time.time() - t_start
            rss_end = rss_mb(pid)
            alive = proc.proc.poll() is None
            code = proc.stop()
            log_text = proc.log()
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)

    # p99 over the first and the last `span` messages after the warm-up (5 min of stamps by default)
    span = max(1, min(3000, (messages - warmup) // 2))
    lk = np.array(lat_k)
    la = np.array(lat)
    dk = np.array([d[0] for d in diag_p99])
    dv = np.array([d[1] for d in diag_p99])

    def window(a, keys, lo, hi):
        sel = a[(keys >= lo) & (keys < hi)] if a.size else a
        return round(percentile(sel, 99), 3) if sel.size else None

    first_span, last_span = (warmup, warmup + span), (messages - span, messages)
    warm = [s for s in samples if s["k"] >= warmup]
    first_w = warm[0]
    rss_after = [s["rss_mb"] for s in warm]
    summary = {
        "messages": messages, "vehicles": vehicles, "answered": answered[0], "lost": messages - answered[0],
        "stamp_minutes": round(messages * 0.1 / 60.0, 2), "wall_s": round(wall, 1),
        "rate_msg_per_s": round(messages / wall, 1) if wall > 0 else None,
        "rss_mb_idle": round(rss0, 2), "rss_mb_after_warmup": first_w["rss_mb"], "rss_mb_end": round(rss_end, 2),
        "rss_mb_max_after_warmup": max(rss_after), "rss_growth_mb": round(max(rss_after) - first_w["rss_mb"], 2),
        "tracked_min": min(tracked_seen) if tracked_seen else None,
        "tracked_max": max(tracked_seen) if tracked_seen else None,
        "present_max": max(s["present"] for s in samples),
        "tracked_minus_present_max": worst_excess if tracked_seen else None,
        "p99_windows_messages": [list(first_span), list(last_span)],
        # the node's cycle_ms_p99 is per diagnostics period (10 cycles); the 99th percentile of those over a
        # window is an upper bound of the cycles' own p99 there
        "cycle_ms_p99_start": window(dv, dk, *first_span), "cycle_ms_p99_end": window(dv, dk, *last_span),
        "latency_ms_p99_start": window(la, lk, *first_span), "latency_ms_p99_end": window(la, lk, *last_span),
        "latency_ms_p50_start": round(percentile(la[(lk >= first_span[0]) & (lk < first_span[1])], 50), 3),
        "latency_ms_p50_end": round(percentile(la[(lk >= last_span[0]) & (lk < last_span[1])], 50), 3),
        "latency_ms_p99_overall": round(percentile(lat, 99), 3), "latency_ms_p50_overall": round(percentile(lat, 50), 3),
        "sampled_answer_statuses": {"ok": int(statuses[0]), "insufficient_history": int(statuses[1]),
                                    "off_map": int(statuses[2]), "invalid_input": int(statuses[3])},
        "malformed_sampled_answers": bad_answers[0],
        "node_alive_at_end": alive, "node_exit_code": code,
        "node_warnings": [ln.strip() for ln in log_text.splitlines() if "WARN" in ln or "ERROR" in ln][:20],
    }
    summary["passed"] = {
        "rss_growth_le_10mb": summary["rss_growth_mb"] <= RSS_GROWTH_LIMIT_MB,
        "tracked_never_above_present": bool(tracked_seen) and worst_excess <= 0,
        "every_message_answered": summary["lost"] == 0,
        "node_alive": alive,
    }
    return {"summary": summary, "facts": facts, "samples": samples}


def plot(result: dict, path: str | Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result["samples"]
    x = [r["stamp_min"] for r in s]
    warm_k = result["facts"]["warmup_messages"]
    warm_x = next((r["stamp_min"] for r in s if r["k"] >= warm_k), 0.0)
    fig, ax = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    ax[0].plot(x, [r["rss_mb"] for r in s], color="tab:blue")
    ax[0].set_ylabel("node RSS [MB]")
    ax[1].plot(x, [r["tracked"] if r["tracked"] >= 0 else np.nan for r in s], label="tracked (diagnostics)",
               color="tab:green")
    ax[1].plot(x, [r["present"] for r in s], label="present (seen within stale_s)", color="tab:gray", ls="--")
    ax[1].set_ylabel("vehicles")
    ax[1].legend(loc="lower right")
    ax[2].plot(x, [r["cycle_ms_p99_diag"] for r in s], label="node cycle p99 (diagnostics)", color="tab:orange")
    ax[2].plot(x, [r["latency_ms_p99"] for r in s], label="end-to-end latency p99", color="tab:red", alpha=0.7)
    ax[2].set_ylabel("ms")
    ax[2].set_xlabel("stamp time [min]")
    ax[2].legend(loc="upper right")
    for a in ax:
        a.axvline(warm_x, color="k", lw=0.8, ls=":")
        a.grid(alpha=0.3)
    sm = result["summary"]
    fig.suptitle(f"soak: {sm['messages']} messages of {sm['vehicles']} vehicles ({sm['stamp_minutes']} min of stamps, "
                 f"{sm['wall_s']:.0f} s wall); RSS growth after warm-up {sm['rss_growth_mb']} MB", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def cmd_soak(a) -> int:
    res = run_soak(messages=a.messages, vehicles=a.vehicles, window=a.window, warmup=a.warmup, seed=a.seed,
                   sample_every=a.sample_every)
    out = Path(a.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    png = plot(res, a.plot or out.with_suffix(".png"))
    sm = res["summary"]
    print(json.dumps({k: v for k, v in sm.items() if k != "node_warnings"}, indent=1))
    print(f"wrote {out} and {png}")
    return 0 if all(sm["passed"].values()) else 1


def add_arguments(p) -> None:
    p.add_argument("--json", required=True, type=Path)
    p.add_argument("--plot", type=Path, default=None, help="PNG (default: next to the JSON)")
    p.add_argument("--messages", type=int, default=36_000, help="messages of 0.1 s of stamps (36,000 = 1 h)")
    p.add_argument("--vehicles", type=int, default=200)
    p.add_argument("--window", type=int, default=4, help="messages outstanding at most")
    p.add_argument("--warmup", type=int, default=3000, help="messages before the RSS baseline")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--sample-every", type=int, default=100)


def main(argv=None) -> int:
    import argparse
    p = argparse.ArgumentParser(prog="python -m driving_intention.soak", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return cmd_soak(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
