"""How good are the predicted paths and the time to lane change? Measured against what the vehicles did.

``evaluate(scenes, samples, prob, ttlc)``: for every EVALUATION.md window (lane-change and keep) whose
track goes on for 1 / 2 / 3 s after the window end, the final displacement error (FDE: the distance
between the predicted and the true position at that time) of

* ``most_probable``: our path of the most probable intention (predicted_paths.py),
* ``weighted``: the probability-weighted error over our paths (sum_c p_c FDE_c): what a planner that
  weighs every path by its probability is exposed to,
* ``best_of_paths``: the smallest error among our paths (how good the path set is, whatever the
  probabilities),
* ``constant_velocity``: straight on at the current speed and heading,
* ``lane_following``: along the current lane's centre at the current speed (Autoware-style lane
  following: our keep path),
* ``autoware_heuristic``: the path of the intention the Autoware-style lateral rule picks
  (baselines.heuristic_predict; map_based_prediction's lane-change decision),

as mean and median, over all windows and over the lane-change windows. The start state is the
vehicle's recorded position at the window end with its smoothed heading and speed (what the node
starts from: the message's pose, the window's speed), the truth the recorded position.

``ttlc_report``: on the lane-change windows per h, the mean absolute error of the models' expected
time to the line crossing (decision.time_to_change; the true time is h) where the model calls the
change, against "distance to the line / lateral speed" (the line on the side the vehicle moves to).
"""
from __future__ import annotations

import numpy as np

from .baselines import heuristic_predict
from .estimation.state import ahead
from .evaluation import HORIZONS_S
from .features import columns
from .predicted_paths import KEEP, PathPredictor, PathSettings
from .samples import STEP_S, SampleSet
from .windows import SMOOTH_S, grid_states

FDE_AT_S = (1.0, 2.0, 3.0)
METHODS = ("most_probable", "weighted", "best_of_paths", "constant_velocity", "lane_following", "autoware_heuristic")
TTLC_CAP_S = 5.0


def evaluate(scenes, samples: SampleSet, prob: np.ndarray, ttlc: np.ndarray,
             settings: PathSettings | None = None, observed=None) -> dict:
    """Path errors of the samples' predicted paths against the tracks; ``observed`` (the scenes re-observed with
    an error, as the samples were): the paths start from the observed tracks' estimate, the truth is the clean
    tracks'."""
    settings = settings or PathSettings(horizon_s=max(FDE_AT_S), step_s=0.5)
    steps = [int(round(h / settings.step_s)) - 1 for h in FDE_AT_S]
    by_scene = {sc.scene_id: sc for sc in scenes}
    by_observed = {sc.scene_id: sc for sc in (observed or scenes)}
    heur = heuristic_predict(samples)
    heur_cls = np.where(np.all(np.isfinite(heur), axis=1), np.argmax(np.nan_to_num(heur, nan=-1), axis=1), KEEP)
    err = {m: np.full((len(samples), len(FDE_AT_S)), np.nan) for m in METHODS}
    for sid in np.unique(samples.scene):
        sc = by_scene.get(sid)
        if sc is None:
            continue
        pp = PathPredictor(sc.lane_map, settings)
        tracks = {tr.vehicle_id: tr for tr in sc.tracks}
        seen = {tr.vehicle_id: tr for tr in by_observed.get(sid, sc).tracks}
        rows = np.flatnonzero(samples.scene == sid)
        for vid in np.unique(samples.vehicle[rows]):
            tr = tracks.get(vid)
            if tr is None:
                continue
            r = rows[samples.vehicle[rows] == vid]
            t0 = samples.t_end[r].astype(float)
            ob = seen[vid]                         # the track as the node sees it (clean, or through the error)
            st = grid_states(ob, t0)               # the node's start: the smoothed state moved on by its lag
            st.x, st.y = ahead(st, SMOOTH_S)
            lane = sc.lane_map.locate(st.x, st.y).lane
            t_first = t0 - (samples.X.shape[1] - 1) * STEP_S
            st0 = grid_states(ob, t_first)
            first = sc.lane_map.locate(st0.x, st0.y).lane
            ok = st.covered & (lane >= 0) & np.all(np.isfinite(prob[r]), axis=1)
            paths = pp.predict(lane, st.x, st.y, st.heading, st.speed, prob[r], ttlc[r], ok=ok, origin=first)
            has = paths.mask()
            for j, h in enumerate(FDE_AT_S):
                tt = t0 + h
                have = ok & (tt <= tr.t[-1] + 1e-6)
                if not have.any():
                    continue
                truth = np.interp(tt, tr.t, tr.x) + 1j * np.interp(tt, tr.t, tr.y)
                xy = paths.poses[:, :, steps[j], 0] + 1j * paths.poses[:, :, steps[j], 1]     # (n, 3)
                d = np.abs(xy - truth[:, None])                                               # (n, 3)
                d = np.where(has, d, np.nan)
                p = np.where(has, np.nan_to_num(prob[r], nan=0.0), 0.0)
                psum = p.sum(axis=1)
                idx = np.arange(len(r))
                best = paths.order[:, 0]
                cv = st.x + h * st.speed * np.cos(st.heading) + 1j * (st.y + h * st.speed * np.sin(st.heading))
                hc = np.where(has[idx, heur_cls[r]], heur_cls[r], KEEP)
                with np.errstate(invalid="ignore", divide="ignore"):
                    vals = {"most_probable": d[idx, best], "weighted": np.nansum(d * p, axis=1) / psum,
                            "best_of_paths": np.nanmin(np.where(has, d, np.inf), axis=1),
                            "constant_velocity": np.abs(cv - truth), "lane_following": d[:, KEEP],
                            "autoware_heuristic": d[idx, hc]}
                for m in METHODS:
                    err[m][r[have], j] = vals[m][have]
    lc = samples.y != KEEP
    out = {"fde_at_s": list(FDE_AT_S), "settings": vars(settings)}
    for name, sel in (("all", np.ones(len(samples), bool)), ("lane_change", lc), ("keep", ~lc)):
        part = {}
        for m in METHODS:
            e = err[m][sel]
            part[m] = {"mean_m": [_f(np.nanmean(e[:, j])) for j in range(len(FDE_AT_S))],
                       "median_m": [_f(np.nanmedian(e[:, j])) for j in range(len(FDE_AT_S))],
                       "n": [int(np.isfinite(e[:, j]).sum()) for j in range(len(FDE_AT_S))]}
        out[name] = part
    return out


def kinematic_ttlc(samples: SampleSet) -> np.ndarray:
    """Distance to the lane line the vehicle moves towards / its lateral speed, at the window's last step
    (capped at TTLC_CAP_S; NaN when it does not move sideways)."""
    cols = list(columns(samples.feature_set))
    last = samples.X[:, -1, :]
    d1, d2, vlat = last[:, cols.index("d1")], last[:, cols.index("d2")], last[:, cols.index("vlat")]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(vlat > 0, d1 / vlat, np.where(vlat < 0, d2 / -vlat, np.nan))
    return np.clip(np.where(np.abs(vlat) > 0.05, t, np.nan), 0.0, TTLC_CAP_S)


def ttlc_report(samples: SampleSet, prob: np.ndarray, ttlc: np.ndarray) -> dict:
    """MAE of the time to the crossing on the lane-change windows per h (the truth is h)."""
    kin = kinematic_ttlc(samples)
    pred = np.argmax(np.nan_to_num(prob, nan=-1.0), axis=1)
    out = {"horizons_s": list(HORIZONS_S), "model": {"mae_s": [], "n": [], "share_estimated": []},
           "kinematic": {"mae_s": [], "n": []}, "both": {"model_mae_s": [], "kinematic_mae_s": [], "n": []}}
    for h in HORIZONS_S:
        sel = (samples.y != KEEP) & np.isclose(samples.h, h)
        m = sel & np.isfinite(ttlc) & (pred == samples.y)           # the model calls this change
        k = sel & np.isfinite(kin)
        b = m & k
        out["model"]["mae_s"].append(_f(np.mean(np.abs(ttlc[m] - h))) if m.any() else None)
        out["model"]["n"].append(int(m.sum()))
        out["model"]["share_estimated"].append(_f(m.sum() / sel.sum()) if sel.any() else None)
        out["kinematic"]["mae_s"].append(_f(np.mean(np.abs(kin[k] - h))) if k.any() else None)
        out["kinematic"]["n"].append(int(k.sum()))
        out["both"]["model_mae_s"].append(_f(np.mean(np.abs(ttlc[b] - h))) if b.any() else None)
        out["both"]["kinematic_mae_s"].append(_f(np.mean(np.abs(kin[b] - h))) if b.any() else None)
        out["both"]["n"].append(int(b.sum()))
    return out


def _f(v) -> float | None:
    v = float(v)
    return round(v, 4) if np.isfinite(v) else None


def format_paths(rep: dict) -> str:
    lines = [f"final displacement error [m] at {', '.join(f'{h:g}' for h in rep['fde_at_s'])} s (mean / median)"]
    for part in ("all", "lane_change"):
        lines.append(f"  {part} windows (n = {rep[part]['most_probable']['n']})")
        for m in METHODS:
            r = rep[part][m]
            cells = "  ".join(f"{a:6.2f} / {b:5.2f}" if a is not None else "     - /    -"
                              for a, b in zip(r["mean_m"], r["median_m"]))
            lines.append(f"    {m:<20} {cells}")
    return "\n".join(lines)


def format_ttlc(rep: dict) -> str:
    hs = rep["horizons_s"]
    lines = ["time to lane change: MAE [s] on the lane-change windows (truth = h)",
             "  h [s]           " + "".join(f"{h:>7.1f}" for h in hs)]

    def row(name, vals):
        return f"  {name:<16}" + "".join(f"{v:7.2f}" if v is not None else "      -" for v in vals)
    lines.append(row("model", rep["model"]["mae_s"]))
    lines.append("  (n)             " + "".join(f"{v:7d}" for v in rep["model"]["n"]))
    lines.append(row("kinematic", rep["kinematic"]["mae_s"]))
    lines.append(row("both: model", rep["both"]["model_mae_s"]))
    lines.append(row("both: kinematic", rep["both"]["kinematic_mae_s"]))
    return "\n".join(lines)


def cmd_paths(a) -> int:
    """``driving-intention paths``: k-fold CV of a training config; out-of-fold probabilities and times
    to the crossing -> the path and time-to-lane-change reports (JSON, printed tables)."""
    import json
    import time

    from .cli import OBSERVE_SEED, _noise_arg, _settings, load_samples, training_set
    from .datasets import load_folder
    from .models.scorer import Scorer
    from .models.train import train
    from .progress import bar
    from .samples import fold_of

    s = _settings(a.config, a.set)
    t0 = time.time()
    noise = _noise_arg(a)
    # training windows as cv takes them (the data as loaded + the setting's noise copies); with --noise the
    # same windows observed through the error are what the fold models answer (labels from the clean data)
    train_smp, desc, ac = load_samples(a.data, s.feature_set, s.region_params(), s.smooth_s, after_change=True,
                                       noise_levels=s.error_models(), noise_seed=s.noise_seed)
    samples = train_smp
    if noise is not None:
        samples, _, _ = load_samples(a.data, s.feature_set, s.region_params(), s.smooth_s, after_change=True,
                                     observe=noise, progress=False)
    scenes = [sc for d in a.data for sc in load_folder(d, progress=False).scenes]
    observed = None
    if noise is not None and not noise.clean:
        from .estimation.error_model import reobserve
        observed = [reobserve(sc, noise, OBSERVE_SEED) for sc in scenes]
    key = (f"{s.label()}|{len(samples)}|{a.folds}|{np.round(samples.t_end.astype(float), 3).sum():.3f}|"
           f"{json.dumps(s.to_dict(), sort_keys=True)}|{noise.to_dict() if noise else None}")
    if a.oof and a.oof.exists() and str(np.load(a.oof)["key"]) == key:
        z = np.load(a.oof)                    # the out-of-fold answers of an earlier run of the same CV
        prob, ttlc = z["prob"], z["ttlc"]
        print(f"out-of-fold probabilities from {a.oof}")
    else:
        fold = np.array([fold_of(g, a.folds) for g in samples.group])
        train_fold = np.array([fold_of(g, a.folds) for g in train_smp.group])
        prob = np.full((len(samples), 3), np.nan)
        ttlc = np.full(len(samples), np.nan)
        for k in bar(range(a.folds), desc="paths cv", unit="fold", leave=False):
            # scored: the fold's windows that have an answer (an observed window off the map at a step has none)
            test = (fold == k) & samples.evaluated & np.isfinite(samples.X.reshape(len(samples), -1)).all(axis=1)
            if not test.any():
                continue
            model = train(training_set(train_smp.subset(train_fold != k), s, ac), s)
            held = samples.subset(test)
            res = Scorer(model).score(held.X, has_left=held.has_left, has_right=held.has_right)
            prob[test], ttlc[test] = res.prob, res.ttlc
        if a.oof:
            a.oof.parent.mkdir(parents=True, exist_ok=True)
            np.savez(a.oof, prob=prob, ttlc=ttlc, key=np.array(key))
    ps = PathSettings(horizon_s=max(FDE_AT_S), step_s=0.5,
                      **{k: (v == "true" if v in ("true", "false") else float(v))
                         for k, v in (x.split("=", 1) for x in (a.path_set or []))})
    answered = np.isfinite(prob).all(axis=1)
    ev = samples.evaluated & answered
    held = samples.subset(ev)
    rep = {"data": desc, "settings": s.to_dict(), "folds": a.folds, "noise": noise.to_dict() if noise else None,
           "n_unanswered": int((samples.evaluated & ~answered).sum()),
           "paths": evaluate(scenes, held, prob[ev], ttlc[ev], ps, observed),
           "time_to_lane_change": ttlc_report(held, prob[ev], ttlc[ev]), "seconds": round(time.time() - t0, 1)}
    print(format_paths(rep["paths"]))
    print(format_ttlc(rep["time_to_lane_change"]))
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(rep, indent=1))
        print(f"wrote {a.json} ({rep['seconds']} s)")
    return 0
