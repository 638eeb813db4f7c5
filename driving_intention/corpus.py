"""Simulated traffic over varied roads, for training and testing across roads (issue 17).

    driving-intention corpus --out DIR [--roads 12] [--minutes 4] [--seed 100] [--jobs 2]

Draws ``--roads`` roads (simulate.Road) from `ROAD_CHOICES` with a seeded generator -- main lanes 2-5,
speed limits 80-130 km/h, a straight road or bends of 10-40 m, with or without on- / off-ramps,
demand from free flow (x0.4) to congestion (x1.9) -- and simulates each with its own SUMO seed
into DIR/road_NN/ (a `simulate` folder), fanned out over ``--jobs`` processes with the standard
library's ProcessPoolExecutor (libsumo runs one simulation per process). DIR/corpus.json lists
the roads; datasets.load_folder reads DIR as one dataset (one scene per road). A road folder that
already holds the same run (road, seed, minutes) is kept, so a re-run only simulates what changed.

Beyond one machine the same corpus build is a map over independent (road, seed) jobs: with Dask,
``client.map(run_road, jobs)`` on a cluster (each worker needs eclipse-sumo); with Ray,
``ray.get([run_road_remote.remote(j) for j in jobs])``; the manifest is written once all are back.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from .datasets import CORPUS_FILE
from .simulate import SCENE_FILE, Road

FORMAT = "driving_intention/sumo_corpus"
ROAD_CHOICES = {"lanes": (2, 3, 3, 4, 5), "speed_kmh": (80, 90, 100, 110, 120, 130), "bend_m": (0, 10, 25, 40),
                "demand": (0.4, 0.7, 1.0, 1.4, 1.9), "ramps_p": 0.6}


def draw_roads(n: int, seed: int) -> list[dict]:
    """n jobs {folder, road, seed}: roads drawn from ROAD_CHOICES, SUMO seeds seed + 1 ... seed + n."""
    rng = np.random.default_rng(seed)
    c = ROAD_CHOICES
    out = []
    for i in range(n):
        road = Road(lanes=int(rng.choice(c["lanes"])), speed_kmh=float(rng.choice(c["speed_kmh"])),
                    bend_m=float(rng.choice(c["bend_m"])), ramps=bool(rng.uniform() < c["ramps_p"]),
                    demand=float(rng.choice(c["demand"])))
        out.append({"folder": f"road_{i:02d}", "road": road.to_dict(), "seed": int(seed + 1 + i)})
    return out


def run_road(job: dict) -> dict:
    """Simulate one road into its folder (in a worker process); returns its corpus entry."""
    from .simulate import simulate
    folder = Path(job["out"]) / job["folder"]
    head = folder / SCENE_FILE
    if head.is_file():
        rec = json.loads(head.read_text())
        if rec.get("road") == job["road"] and rec.get("seed") == job["seed"] and rec.get("minutes") == job["minutes"]:
            return _entry(job, rec, cached=True)
    rec = simulate(folder, minutes=job["minutes"], seed=job["seed"], progress=False, road=Road(**job["road"]))
    return _entry(job, rec, cached=False)


def _entry(job: dict, rec: dict, cached: bool) -> dict:
    return {"folder": job["folder"], "road": job["road"], "seed": job["seed"], "minutes": job["minutes"],
            "vehicles": rec["vehicles"], "lane_changes": rec["lane_changes"], "teleports": rec["teleports"],
            "wall_seconds": rec["wall_seconds"], "cached": cached}


def build_corpus(out: str | Path, roads: int = 12, minutes: float = 4.0, seed: int = 100, jobs: int = 2,
                 progress: bool = True) -> dict:
    from concurrent.futures import ProcessPoolExecutor, as_completed
    import multiprocessing as mp

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = [{**j, "out": str(out), "minutes": float(minutes)} for j in draw_roads(roads, seed)]
    t0 = time.time()
    entries = [None] * len(todo)
    bar = None
    if progress:
        from .progress import bar as tqdm
        bar = tqdm(total=len(todo), desc="corpus", unit="road", leave=False)
    # spawn: libsumo and BLAS state must not be forked
    with ProcessPoolExecutor(max_workers=max(1, int(jobs)), mp_context=mp.get_context("spawn")) as ex:
        futs = {ex.submit(run_road, j): i for i, j in enumerate(todo)}
        for f in as_completed(futs):
            entries[futs[f]] = f.result()
            if bar:
                bar.update()
    if bar:
        bar.close()
    manifest = {"format": FORMAT, "version": 1, "seed": seed, "minutes": float(minutes), "choices": ROAD_CHOICES,
                "roads": entries, "wall_seconds": round(time.time() - t0, 1)}
    (out / CORPUS_FILE).write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def cmd_corpus(a) -> int:
    m = build_corpus(a.out, a.roads, a.minutes, a.seed, a.jobs, progress=sys.stderr.isatty())
    for e in m["roads"]:
        lc = e["lane_changes"]
        print(f"{e['folder']}: {Road(**e['road']).describe()}, seed {e['seed']}: {e['vehicles']} vehicles, "
              f"{lc['left']} left / {lc['right']} right lane changes" + (" (cached)" if e["cached"] else ""))
    total = sum(e["lane_changes"]["left"] + e["lane_changes"]["right"] for e in m["roads"])
    print(f"wrote {a.out}/{CORPUS_FILE}: {len(m['roads'])} roads, {total} lane changes, {m['wall_seconds']} s")
    return 0
