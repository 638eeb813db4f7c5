"""The main job, ``make demo`` / ``driving-intention demo``: simulated traffic through the live node.

1. simulate a few minutes of highway traffic with Eclipse SUMO (simulate.py; no external data);
2. write it as a self-contained rosbag2 (ros/bag.py);
3. replay the bag through the installed ``predictor`` node over DDS on loopback (ros/replay.py),
   with the bundled default model (config/models/default.npz, what ``ros2 run driving_intention
   predictor`` loads: where SUMO's free-flowing speeds lie above the NGSIM speeds it read v on, its
   fallback without v decides; README), and score every answer with EVALUATION.md;
4. print a summary (vehicles, lane changes, messages, predictions, scores per prediction time, and the
   windows just after a lane change: how often the node calls a change back) and write plots: scores
   vs prediction time, confusion matrices, reliability diagram, the probabilities the node published
   for a few vehicles around their lane changes, and their mean over all changes (-3 ... +2 s).
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np


def _say(text: str) -> None:
    print(f"[demo] {text}", flush=True)


def run_demo(out: Path, minutes: float = 3.0, seed: int = 1, model_path: Path | None = None) -> int:
    from .datasets.rosbag import NS
    from .evaluation import format_beside, format_table, plot_after_change, plot_report, write_json
    from .paths import default_model_path
    from .ros.bag import write_bag
    from .ros.replay import replay_bag
    from .samples import LEFT, label_series
    from .simulate import simulate
    from .windows import scene_series

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model_path = Path(model_path) if model_path else default_model_path()
    t0 = time.time()
    _say(f"1/3 simulating {minutes:g} min of highway traffic with SUMO (seed {seed}) ...")
    sim = out / "sim"
    simulate(sim, minutes=minutes, seed=seed, progress=True)
    from .datasets.sumo import read_folder
    scene = read_folder(sim)
    events = []
    for s in scene_series(scene, "target.v1"):
        events += label_series(s, scene.lane_map.relation_matrix)[0]
    n_left = sum(e.label == LEFT for e in events)
    _say(f"    {len(scene.tracks)} vehicles, {len(events)} lane changes ({n_left} left, {len(events) - n_left} right), "
         f"{time.time() - t0:.0f} s")

    t1 = time.time()
    _say("2/3 writing the rosbag2 ...")
    bag = out / "sim_bag"
    if bag.exists():
        import shutil
        shutil.rmtree(bag)
    write_bag([scene], bag)
    _say(f"    {bag} ({time.time() - t1:.0f} s)")

    t2 = time.time()
    _say(f"3/3 replaying it through the live predictor node (model {model_path.name}, loopback DDS) ...")
    res = replay_bag(bag, model_path, progress=True, log_path=out / "predictor.log")
    f = res.facts
    rep = res.report
    write_json(rep, out / "replay.json")
    plots = plot_report(rep, out / "plots", title=f"{model_path.stem} model on simulated traffic ({minutes:g} min, seed {seed})")
    plots.append(plot_timelines(res, scene, events, out / "plots" / "timelines.png", NS))
    if res.after_change is not None:
        plots.append(plot_after_change(res.samples, res.prob, res.after_change, res.after_change_prob, out / "plots",
                                       f"{model_path.stem} model, demo traffic through the node"))
    mp = f["messages_published"]
    print()
    print("=" * 78)
    print(f"driving_intention demo: {minutes:g} min of simulated highway traffic through the live node")
    print("=" * 78)
    print(f"vehicles seen          {len(scene.tracks)}")
    print(f"lane changes           {len(events)} ({n_left} left, {len(events) - n_left} right)")
    print(f"messages               {mp['frames']} frames + {mp['lane_maps']} lane map published, "
          f"{f.get('answers_received', mp['frames'])} answers received, {f['missing_answers']} missing")
    st = f.get("answer_status", {})
    print(f"vehicle answers        {f['answered_vehicles']} ({st.get('ok', 0)} predictions, "
          f"{st.get('insufficient_history', 0)} not yet, {st.get('off_map', 0)} off map, "
          f"{st.get('invalid_input', 0)} rejected)")
    print(f"samples scored         {f['samples_scored']} of {f['samples']} (EVALUATION.md windows)")
    print(f"replay                 {f['wall_time_s']:.1f} s wall for {f['data_duration_s']:.0f} s of traffic = "
          f"{f['replay_speed_x']:.1f}x real time")
    print()
    print(format_table(rep))
    if rep.get("after_change") or rep.get("second_change"):
        print()
        print(format_beside(rep))
    print()
    for p in plots:
        print(f"plot: {p}")
    print(f"report: {out / 'replay.json'}; node log: {out / 'predictor.log'}; total {time.time() - t0:.0f} s "
          f"(replay {time.time() - t2:.0f} s)")
    summary = {"minutes": minutes, "seed": seed, "vehicles": len(scene.tracks), "lane_changes": len(events),
               "left": n_left, "right": len(events) - n_left, "replay": f, "macro_f1": rep["macro_f1"],
               "accuracy": rep["accuracy"], "balanced_accuracy": rep["balanced_accuracy"],
               "after_change": rep.get("after_change"), "second_change": rep.get("second_change"),
               "seconds": round(time.time() - t0, 1)}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    return 0 if res.ok else 1


def plot_timelines(res, scene, events, path: Path, ns: int, n: int = 4) -> Path:
    """P(left), P(right), P(keep) published for a few vehicles around their lane changes."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    offset = int(scene.meta.get("bag_time_offset_ns", 0))
    by_vehicle: dict = {}
    for (vid, st), (status, p, _) in res.answers.items():
        if status == 0:
            by_vehicle.setdefault(vid, []).append((st, p))
    chosen = []
    seen = set()
    for e in sorted(events, key=lambda e: (e.label, e.vehicle_id)):
        if e.vehicle_id in by_vehicle and e.vehicle_id not in seen and len(chosen) < n:
            if len([1 for c in chosen if c.label == e.label]) < (n + 1) // 2:
                chosen.append(e)
                seen.add(e.vehicle_id)
    fig, axes = plt.subplots(max(len(chosen), 1), 1, figsize=(8, 2.2 * max(len(chosen), 1)), squeeze=False)
    for ax, e in zip(axes[:, 0], chosen):
        pts = sorted(by_vehicle[e.vehicle_id])
        t = np.array([(s - offset) / ns for s, _ in pts]) - e.t_c
        p = np.array([q for _, q in pts])
        sel = (t >= -8) & (t <= 4)
        ax.plot(t[sel], p[sel, 0], label="P(left)", color="tab:blue")
        ax.plot(t[sel], p[sel, 1], label="P(right)", color="tab:orange")
        ax.plot(t[sel], p[sel, 2], label="P(keep)", color="tab:green")
        ax.axvline(0, color="k", lw=1, ls="--")
        ax.axvspan(-3, 0, color="grey", alpha=0.12)
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel("probability")
        ax.set_title(f"vehicle {e.vehicle_id}: {'left' if e.label == 0 else 'right'} lane change at t = 0 "
                     "(grey: the 3 s before it)", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="center left", fontsize=8)
    axes[-1, 0].set_xlabel("time relative to the lane change [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def cmd_demo(a) -> int:
    try:
        return run_demo(Path(a.out), a.minutes, a.seed, a.model)
    except KeyboardInterrupt:
        print("demo interrupted", file=sys.stderr)
        return 130
