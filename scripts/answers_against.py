#!/usr/bin/env python3
"""Does a change of the cycle keep its answers? This checkout's answers against a git revision's, on the
same feed shaped like a real one (jittered stamps, vehicles missing from messages, vehicles coming and
going), message by message and vehicle by vehicle.

    .venv/bin/python scripts/answers_against.py REV [--vehicles 120] [--messages 150] [--jitter 0.02] [--loss 0.1] [--model M]

The messages are built once by this checkout (synthetic traffic, traffic.py, then perturbed) and handed
as serialized bytes to two child processes, one per revision (REV as a worktree, scripts/worktree_at.sh;
its package first on PYTHONPATH). Each child runs the node's cycle (cycle_profile.run_cycle's steps: the
bytes decoded, the update with paths, the answer's bytes) and saves every answer's fields. Printed: whether
statuses, intentions and reasons are identical, the largest differences of probabilities,
log-likelihoods, time to lane change and path points, and how many answers' bytes are identical. Exit 1 if
statuses, intentions or reasons differ or a figure differs by more than --tol. Loopback only: the children
apply ros_env (rclpy serializes; no ROS context is started).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
FIELDS = ("status", "intention", "prob", "loglik", "ttlc", "lane_index", "origin_lane", "speed", "x", "y", "heading")


def build_messages(n: int, count: int, jitter: float, loss: float, seed: int) -> list[bytes]:
    from rclpy.serialization import serialize_message

    from driving_intention.ros.convert import make_tracked_array
    from driving_intention.traffic import SyntheticTraffic
    rng = np.random.default_rng(seed)
    out = []
    for f in SyntheticTraffic(n, seed=seed).frames(count):
        keep = rng.random(len(f.ids)) >= loss
        idx = np.flatnonzero(keep)
        stamp = f.stamp + rng.uniform(-jitter, jitter)
        out.append(serialize_message(make_tracked_array(stamp, "map", [f.ids[i] for i in idx], f.x[idx], f.y[idx],
                                                        f.heading[idx], f.speed[idx], f.length[idx], f.width[idx])))
    return out


def child(msg_file: str, out_file: str, model_file: str) -> None:
    sys.path.insert(0, os.environ["ANSWERS_PACKAGE_ROOT"])
    from driving_intention import ros_env
    ros_env.apply()
    from driving_intention.cycle_profile import _decode, _encode
    from driving_intention.lanes import LaneMap
    from driving_intention.models import load_model
    from driving_intention.online import OnlineConfig, OnlinePredictor
    from driving_intention.paths import config_file, default_model_path
    model = load_model(model_file or default_model_path())
    op = OnlinePredictor(model, LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml")),
                         OnlineConfig(paths=True, max_vehicles=2000))
    with np.load(msg_file) as z:
        msgs = [z[f"m{i}"].tobytes() for i in range(int(z["count"]))]
    res: dict = {}
    reasons, blobs, paths = [], [], []
    for i, raw in enumerate(msgs):
        dec = _decode(raw)
        ans = op.update(dec.stamp, dec.batch)
        blobs.append(bytes(_encode(ans, dec)))
        for name in FIELDS:
            res.setdefault(name, []).append(np.asarray(getattr(ans, name), dtype=np.float64))
        reasons.append("\x1f".join(ans.reason))
        ps = ans.paths
        paths.append(np.asarray(ps.poses if ps is not None else np.zeros(0), dtype=np.float64).ravel())
    np.savez(out_file, **{f"{k}_{i}": a for k, v in res.items() for i, a in enumerate(v)},
             **{f"reason_{i}": np.array(r) for i, r in enumerate(reasons)},
             **{f"bytes_{i}": np.frombuffer(b, dtype=np.uint8) for i, b in enumerate(blobs)},
             **{f"paths_{i}": p for i, p in enumerate(paths)}, count=len(msgs))


def run(root: Path, msg_file: Path, out_file: Path, model: str) -> dict:
    env = dict(os.environ, ANSWERS_PACKAGE_ROOT=str(root), PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", str(msg_file), str(out_file), model],
                   env=env, check=True)
    with np.load(out_file) as z:
        return {k: z[k] for k in z.files}


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3], sys.argv[4])
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("rev")
    ap.add_argument("--vehicles", type=int, default=120)
    ap.add_argument("--messages", type=int, default=150)
    ap.add_argument("--jitter", type=float, default=0.02, help="stamps moved by up to this [s]")
    ap.add_argument("--loss", type=float, default=0.1, help="share of vehicles missing from each message")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--tol", type=float, default=1e-9)
    ap.add_argument("--model", default="", help="a model file (default: the bundled default); e.g. one with "
                    "surrounding-vehicle features, whose cycle takes the other vehicles' states too")
    a = ap.parse_args()
    from driving_intention import ros_env
    ros_env.apply()
    wt = REPO / ".cache" / "answers_rev"
    with tempfile.TemporaryDirectory() as tmp:
        msgs = build_messages(a.vehicles, a.messages, a.jitter, a.loss, a.seed)
        mf = Path(tmp) / "msgs.npz"
        np.savez(mf, **{f"m{i}": np.frombuffer(m, dtype=np.uint8) for i, m in enumerate(msgs)}, count=len(msgs))
        try:
            subprocess.run([str(REPO / "scripts" / "worktree_at.sh"), a.rev, str(wt)], cwd=REPO, check=True)
            old = run(wt, mf, Path(tmp) / "old.npz", str(Path(a.model).resolve()) if a.model else "")
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(wt)], cwd=REPO, capture_output=True)
        new = run(REPO, mf, Path(tmp) / "new.npz", str(Path(a.model).resolve()) if a.model else "")
    count = int(new["count"])
    same_ids = all(np.array_equal(old[f"{k}_{i}"], new[f"{k}_{i}"], equal_nan=True)
                   for k in ("status", "intention") for i in range(count))
    same_reason = all(str(old[f"reason_{i}"]) == str(new[f"reason_{i}"]) for i in range(count))
    worst = {}
    for k in ("prob", "loglik", "ttlc", "speed", "x", "y", "heading", "paths"):
        d = 0.0
        for i in range(count):
            u, v = old[f"{k}_{i}"], new[f"{k}_{i}"]
            if u.shape != v.shape or not np.array_equal(np.isnan(u), np.isnan(v)):
                d = np.inf
                break
            m = ~np.isnan(u)
            if m.any():
                d = max(d, float(np.max(np.abs(u[m] - v[m]))))
        worst[k] = d
    same_bytes = sum(np.array_equal(old[f"bytes_{i}"], new[f"bytes_{i}"]) for i in range(count))
    n_ok = sum(int((new[f"status_{i}"] == 0).sum()) for i in range(count))
    print(f"{count} messages of up to {a.vehicles} vehicles (jitter +-{a.jitter:g} s, loss {a.loss:g}), "
          f"{n_ok} answers OK; checkout against {a.rev}:")
    print(f"  statuses and intentions identical: {same_ids}; reasons identical: {same_reason}")
    print("  largest difference: " + ", ".join(f"{k} {v:.2g}" for k, v in worst.items()))
    print(f"  answer bytes identical in {same_bytes} of {count} messages")
    return 0 if same_ids and same_reason and all(v <= a.tol for v in worst.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
