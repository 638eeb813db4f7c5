#!/usr/bin/env python3
"""Instructions per node cycle, counted by valgrind (callgrind): a speed figure this VM's drift cannot move.

Wall-clock figures of the cycle move by 20-40 % within minutes on this shared 2-core VM (docs/performance.md);
an instruction count is the same on every run of the same code and input. The cycle is the one of
`bench node_cycle` and `bench --profile` (cycle_profile.run_cycle: the message's bytes decoded, the
update with paths, the answer's bytes) on the same synthetic messages. Two runs under callgrind -- set-up
plus W cycles, set-up plus W + M cycles -- and the difference over M is the count per cycle (set-up,
imports and warm-up cancel). With ``--rev REV`` the same is counted for a git revision checked out as a
worktree (scripts/worktree_at.sh: its C extension built in place; the same .venv, its package first on
PYTHONPATH), side by side:

    .venv/bin/python scripts/cycle_instructions.py [--vehicles 200] [--warm 20] [--cycles 20] [--rev REV] [--functions N]

Instructions are not time (a cache miss costs no instruction), so the figure ranks code paths; the
wall-clock benchmarks still say what a cycle takes. A few minutes per revision (valgrind runs Python
about 50x slower). Loopback only: the child applies ros_env (it serializes messages with rclpy; no
ROS context is started).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def child(n: int, warm: int, run: int, cycles: int) -> None:
    sys.path.insert(0, os.environ.get("CYCLE_PACKAGE_ROOT", str(REPO)))
    from driving_intention import ros_env
    ros_env.apply()
    from driving_intention.cycle_profile import cycle_setup, run_cycle
    op, msgs, _ = cycle_setup(n, warm + cycles)            # the same messages in both runs
    for raw in msgs[:run]:
        run_cycle(op, raw)


def functions(out: Path) -> dict:
    """Instructions per function (self cost) of a callgrind output, by callgrind_annotate."""
    p = subprocess.run(["callgrind_annotate", "--threshold=100", str(out)], capture_output=True, text=True,
                       check=True)
    res = {}
    for line in p.stdout.splitlines():
        m = re.match(r"\s*([\d,]+)\s+\(\s*[\d.]+%\)\s+(\S.*)", line)
        if m and "PROGRAM TOTALS" not in m.group(2):
            name = re.sub(r"^.*?:(?=[^:/]+ \[)", "", m.group(2))       # the function and its library's file
            name = re.sub(r"\[/\S*/", "[", name)
            res[name] = res.get(name, 0) + int(m.group(1).replace(",", ""))
    return res


def count(root: Path, n: int, warm: int, run: int, cycles: int, per_function: list | None = None) -> int:
    """Total instructions of a child run under callgrind (set-up + ``run`` cycles); with
    ``per_function`` (a list) also its instructions per function appended there."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        env = dict(os.environ, PYTHONHASHSEED="0", CYCLE_PACKAGE_ROOT=str(root), OPENBLAS_NUM_THREADS="1",
                   PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", "--dump-instr=no",
               sys.executable, str(Path(__file__).resolve()), "--child", str(n), str(warm), str(run), str(cycles)]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if p.returncode != 0:
            raise SystemExit(f"valgrind run failed ({p.returncode}):\n{p.stderr[-3000:]}")
        if per_function is not None:
            per_function.append(functions(out))
        for line in out.read_text().splitlines():
            if line.startswith(("summary:", "totals:")):
                return int(line.split()[1])
    raise SystemExit("no instruction total in callgrind's output")


def per_cycle(root: Path, n: int, warm: int, cycles: int, top: int = 0) -> float:
    fs: list | None = [] if top else None
    a = count(root, n, warm, warm, cycles, fs)
    b = count(root, n, warm, warm + cycles, cycles, fs)
    if top:                 # the functions' instructions per cycle: the same difference, function by function
        d = {k: (fs[1].get(k, 0) - fs[0].get(k, 0)) / cycles for k in set(fs[0]) | set(fs[1])}
        total = (b - a) / cycles
        for k, v in sorted(d.items(), key=lambda kv: -kv[1])[:top]:
            print(f"  {v / 1e3:9.1f} k  {100 * v / total:5.1f} %  {k[:110]}")
    return (b - a) / cycles


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(*map(int, sys.argv[2:6]))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=200)
    ap.add_argument("--warm", type=int, default=20)
    ap.add_argument("--cycles", type=int, default=20)
    ap.add_argument("--rev", help="also count this git revision (a worktree under .cache/instr_rev)")
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--functions", type=int, default=0, metavar="N",
                    help="also print the N functions (C level: numpy, the interpreter, libc) with the most "
                         "instructions per cycle in this checkout")
    a = ap.parse_args()
    rows = {}
    wt = REPO / ".cache" / "instr_rev"
    try:
        if a.rev:
            subprocess.run([str(REPO / "scripts" / "worktree_at.sh"), a.rev, str(wt)], cwd=REPO, check=True)
            rows[a.rev] = per_cycle(wt, a.vehicles, a.warm, a.cycles)
            print(f"{a.rev:<12} {rows[a.rev] / 1e6:8.2f} M instructions per cycle ({a.vehicles} vehicles, paths on)")
        rows["checkout"] = per_cycle(REPO, a.vehicles, a.warm, a.cycles, a.functions)
        print(f"{'checkout':<12} {rows['checkout'] / 1e6:8.2f} M instructions per cycle ({a.vehicles} vehicles, paths on)")
    finally:
        if a.rev:
            subprocess.run(["git", "worktree", "remove", "--force", str(wt)], cwd=REPO, capture_output=True)
    if a.rev:
        print(f"ratio checkout / {a.rev}: {rows['checkout'] / rows[a.rev]:.3f}")
    if a.json:
        Path(a.json).write_text(json.dumps({"vehicles": a.vehicles, "warm": a.warm, "cycles": a.cycles,
                                            "instructions_per_cycle": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
