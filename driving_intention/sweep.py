"""The paper's experiments on the shared NGSIM data, as cross-validated curves over prediction time.

``driving-intention sweep [--out docs/results] [--only NAME]`` runs the experiments of `EXPERIMENTS`
with k-fold cross-validation split by vehicle / scene (EVALUATION.md), writes one JSON per
experiment (every run's CV report) and one PNG (accuracy -- the paper's criterion --, macro-F1 and
balanced accuracy against prediction time, folds' mean +- spread), plus ``summary.json``.

Each run's result is cached under ``--cache`` by a hash of its settings, the data files (names and
sizes) and the source of the modules that shape a result, so a re-run only computes what changed.
"""
from __future__ import annotations

import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

from .samples import HORIZONS_S

VEHICLES = "ngsim_us101_vehicles"
COMMONROAD = "ngsim_us101_commonroad"

CONT = {"kind": "continuous", "feature_set": "target", "states": 4, "mixtures": 2}
DISC = {"kind": "discrete", "feature_set": "target", "states": 4, "codebook": 32}


def _hmm(label, **cfg):
    return {"label": label, "type": "hmm", "config": cfg}


def _baselines():
    return [{"label": "Autoware-style heuristic", "type": "heuristic"},
            {"label": "logistic regression (pooled)", "type": "lr_pooled"},
            {"label": "logistic regression (per h, oracle)", "type": "lr_per_h"}]


def default_run():
    """The default predictor as the sweep trains it, on the shared NGSIM sets alone:
    config/train/v_everywhere.yaml, the decision reading v in every window (the ablation's step 10, the
    default until issue 17; the bundled default's range for v and its fallback are there for the simulated
    roads it also trains on: train-default, scripts/cross_domain.sh)."""
    from .paths import config_file
    import yaml
    cfg = yaml.safe_load(config_file("train/v_everywhere.yaml").read_text())
    cfg.pop("name", None)
    return {"label": "default predictor (HMM bands + decision with v)", "type": "hmm", "config": cfg}


def _with_context(target_columns: list) -> list:
    """The default's target columns plus every surrounding-vehicle and speed-ratio column."""
    from .features import columns
    target = set(columns("target.v2"))
    return list(target_columns) + [c for c in columns("target+surround+speed.v2") if c not in target]


def _ablation() -> list[dict]:
    d = default_run()["config"]
    base = {"kind": "continuous", "feature_set": d["feature_set"], "columns": d["columns"], "states": d["states"],
            "mixtures": d["mixtures"], "keep_max": d["keep_max"], "decision": "bayes"}
    logistic = {**base, "decision": "logistic", "decision_C": d["decision_C"], "lc_weight": d["lc_weight"]}
    return [
        _hmm("1 paper: GMM-HMM Q=4 M=2, v theta d1 d2, priors", **CONT),
        _hmm("2 Q=2 M=1, theta d1 d2 vlat, priors", **base),
        _hmm("3 + logistic decision on the window's log-likelihoods", **{**logistic, "suffix_steps": [9]}),
        _hmm("4 + evidence of the last 1.5 s and last step", **{**logistic, "suffix_steps": d["suffix_steps"]}),
        _hmm("5 + one HMM per prediction-time band", **{**logistic, "suffix_steps": d["suffix_steps"],
                                                        "bands": d["bands"], "min_band_windows": d["min_band_windows"]}),
        _hmm("6 + topology mask", **{**logistic, "suffix_steps": d["suffix_steps"], "bands": d["bands"],
                                     "min_band_windows": d["min_band_windows"], "topology_mask": True}),
        _hmm("7 + the decision reads the speed v", **{**d, "decision_mlp": 0, "after_change_keep": False}),
        _hmm("8 + three MLP members in the decision", **{**d, "after_change_keep": False}),
        _hmm("9 + after-change windows trained as keep (= default)", **d),
        _hmm("10 default with v in the HMMs too", **{**d, "columns": None}),
    ]


def experiments() -> dict:
    return {
        "discrete_K": {
            "title": "Discrete HMM: codebook size K (Q = 4, target features)", "data": [VEHICLES],
            "runs": [_hmm(f"K = {k}", **{**DISC, "codebook": k}) for k in (8, 16, 32, 64, 128)]},
        "discrete_vs_continuous": {
            "title": "Discrete (K = 32) vs continuous (GMM, M = 2) HMM, Q = 4, target features",
            "data": [VEHICLES, COMMONROAD],
            "runs": [_hmm("discrete K = 32", **DISC), _hmm("continuous M = 2", **CONT)]},
        "continuous_MQ": {
            "title": "Continuous HMM: mixtures M and states Q (target features)", "data": [VEHICLES],
            "runs": [_hmm(f"Q = {q}, M = {m}", **{**CONT, "states": q, "mixtures": m})
                     for q in (2, 4, 6) for m in (1, 2, 4)]},
        "feature_sets": {
            "title": "Feature sets: target only, + 8 surrounding vehicles, + lane speed ratio (GMM-HMM Q = 4, M = 2)",
            "data": [COMMONROAD],
            "runs": [_hmm("target only", **CONT), _hmm("+ surrounding", **{**CONT, "feature_set": "surround"}),
                     _hmm("+ surrounding + speed ratio", **{**CONT, "feature_set": "full"}),
                     _hmm("discrete, target only", **DISC),
                     _hmm("discrete, + surrounding + speed ratio", **{**DISC, "feature_set": "full"}),
                     {**default_run(), "label": "default predictor, target only"},
                     {**default_run(), "label": "default predictor, + surrounding + speed ratio",
                      "config": {**default_run()["config"], "feature_set": "target+surround+speed.v2",
                                 "columns": _with_context(default_run()["config"]["columns"])}}]},
        "baselines": {
            "title": "Baselines and the paper's HMMs (target features)", "data": [VEHICLES, COMMONROAD],
            "runs": _baselines() + [_hmm("paper: discrete HMM K = 32 + priors", **DISC),
                                    _hmm("paper: GMM-HMM M = 2 + priors", **CONT)]},
        "ablation": {
            "title": "What each change against the paper bought (continuous HMMs)", "data": [VEHICLES, COMMONROAD],
            "runs": _ablation()},
        "default": {
            "title": "The default predictor against the baselines", "data": [VEHICLES, COMMONROAD],
            "runs": [default_run()] + _baselines() + [_hmm("paper: discrete HMM K = 32 + priors", **DISC),
                                                      _hmm("paper: GMM-HMM M = 2 + priors", **CONT)]},
    }


# ---------------------------------------------------------------------- cache keys
# the modules whose code shapes a result: the readers and the lane map (they make the tracks and the
# lanes the features are measured against) up to the models and the metrics; `--fresh` ignores the
# cache altogether
_SOURCES = ("tracks.py", "datasets/commonroad.py", "datasets/ngsim_csv.py", "lanes.py", "features.py",
            "windows.py", "samples.py", "evaluation.py", "baselines.py", "models/train.py",
            "models/continuous.py", "models/discrete.py", "models/scorer.py", "models/decision.py")


def _code_digest() -> str:
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for rel in _SOURCES:
        h.update((here / rel).read_bytes())
    return h.hexdigest()[:16]


def _data_digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.iterdir()):
        if p.is_file():
            h.update(f"{p.name}:{p.stat().st_size}".encode())
    return h.hexdigest()[:16]


def _key(run: dict, data: Path, folds: int) -> str:
    what = {k: v for k, v in run.items() if k != "label"}      # one config, one computation
    blob = json.dumps({"run": what, "data": _data_digest(data), "code": _code_digest(), "folds": folds},
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


# ---------------------------------------------------------------------- runs
_SAMPLES: dict = {}


def _samples(data: Path, feature_set: str, settings=None):
    from .cli import load_samples
    from .features import RegionParams, resolve_feature_set
    fs = resolve_feature_set(feature_set)
    region = settings.region_params() if settings is not None else RegionParams()
    smooth = settings.smooth_s if settings is not None else 0.5
    key = (str(data), fs, json.dumps(region.to_dict(), sort_keys=True), smooth)
    if key not in _SAMPLES:
        samples, _, ac = load_samples([data], fs, region, smooth, progress=False, after_change=True)
        _SAMPLES[key] = (samples, ac)
    return _SAMPLES[key]


def run_one(run: dict, data: Path, folds: int) -> dict:
    from .baselines import cv_per_horizon, cv_pooled, heuristic_predict
    from .evaluation import cross_validate
    from .models.train import TrainSettings, train
    from .cli import training_set

    t0 = time.time()
    kind = run["type"]
    if kind == "hmm":
        s = TrainSettings.from_dict(dict(run["config"]), run["label"])
        samples, ac = _samples(data, s.feature_set, s)
        fit = lambda tr: train(training_set(tr, s, ac), s)      # noqa: E731 (a fold's own after-change windows)
        rep = cross_validate(samples, fit, folds=folds, progress=True, label=run["label"], after_change=ac)
        rep["settings"] = s.to_dict()
    else:
        samples, ac = _samples(data, "target")
        if kind == "heuristic":
            rep = cross_validate(samples, lambda tr: None, folds=folds,
                                 predict_fn=lambda m, te: heuristic_predict(te), after_change=ac)
        elif kind == "lr_pooled":
            rep = cv_pooled(samples, folds, progress=True, label=run["label"], after_change=ac)
        elif kind == "lr_per_h":     # a model per horizon: an after-change window (truth keep) has no h
            rep = cv_per_horizon(samples, folds)
        else:
            raise ValueError(f"unknown run type {kind!r}")
    rep.pop("folds", None)
    rep["label"] = run["label"]
    rep["data"] = str(data.name)
    rep["seconds"] = round(time.time() - t0, 1)
    return rep


def cmd_sweep(a) -> int:
    from .evaluation import write_json

    import os
    default_root = Path(os.environ.get("DRIVING_INTENTION_DATA",
                                       Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    data_root = Path(a.data) if a.data else default_root
    exps = experiments()
    names = a.only or list(exps)
    unknown = [n for n in names if n not in exps]
    if unknown:
        print(f"sweep: unknown experiment(s) {unknown}; known: {', '.join(exps)}", file=sys.stderr)
        return 2
    cache = Path(a.cache)
    cache.mkdir(parents=True, exist_ok=True)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    summary_path = out / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    total = sum(len(exps[n]["runs"]) * len(exps[n]["data"]) for n in names)
    done = 0
    for name in names:
        exp = exps[name]
        result = {"title": exp["title"], "folds": a.folds, "results": {}}
        for dname in exp["data"]:
            folder = data_root / dname
            if not folder.is_dir():
                print(f"sweep: {folder} is absent; skipping {name} on {dname}", file=sys.stderr)
                continue
            result["results"][dname] = []
            for run in exp["runs"]:
                done += 1
                key = _key(run, folder, a.folds)
                path = cache / f"{key}.json"
                if path.exists() and not getattr(a, "fresh", False):
                    rep = json.loads(path.read_text())
                    rep["label"] = run["label"]
                    status = "cached"
                else:
                    print(f"[{done}/{total}] {name} / {dname} / {run['label']} ...", flush=True)
                    rep = run_one(run, folder, a.folds)
                    write_json(rep, path)
                    status = f"{rep['seconds']} s"
                f1 = rep["macro_f1"]["mean"]
                acs = _after_change_summary(rep)
                after = "" if not acs else (f"; after a change: opposite {acs['after_change_opposite']:.3f}, "
                                            f"same {acs['after_change_same']:.3f}")
                print(f"[{done}/{total}] {name} / {dname} / {run['label']}: macro-F1 "
                      + " ".join("-" if v is None else f"{v:.3f}" for v in f1) + after + f"  ({status})", flush=True)
                result["results"][dname].append(rep)
        write_json(result, out / f"{name}.json")
        png = plot_experiment(result, out / f"{name}.png")
        summary[name] = {"title": exp["title"], "png": png.name if png else None, "runs": {
            d: {r["label"]: {**{k: r[k]["mean"] for k in ("accuracy", "macro_f1", "balanced_accuracy", "ece")},
                             **_after_change_summary(r)}
                for r in reps} for d, reps in result["results"].items()}}
        print(f"wrote {out / (name + '.json')}" + (f" and {png}" if png else ""))
    write_json(summary, summary_path)
    return 0


def _after_change_summary(rep: dict) -> dict:
    """The pooled (out-of-fold) opposite / same-direction shares of a run's after-change windows
    (EVALUATION.md); empty for runs that do not score them (the per-horizon LR)."""
    ac = rep.get("after_change")
    if not ac or not ac.get("pooled") or ac["pooled"]["pooled"]["n"] == 0:
        return {}
    p = ac["pooled"]["pooled"]
    return {"after_change_opposite": p["opposite"], "after_change_same": p["same"], "after_change_n": p["n"]}


def plot_experiment(result: dict, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = [d for d, reps in result["results"].items() if reps]
    if not sets:
        return None
    keys = (("accuracy", "accuracy (paper's criterion)"), ("macro_f1", "macro-F1"),
            ("balanced_accuracy", "balanced accuracy"))
    fig, axes = plt.subplots(len(sets), 3, figsize=(15, 4.2 * len(sets)), squeeze=False)
    for row, d in enumerate(sets):
        for col, (key, name) in enumerate(keys):
            ax = axes[row, col]
            for rep in result["results"][d]:
                m = np.array([np.nan if v is None else v for v in rep[key]["mean"]], float)
                sd = np.array([np.nan if v is None else v for v in rep[key]["std"]], float)
                style = "--" if rep["label"].startswith(("logistic", "Autoware")) else "-"
                line, = ax.plot(HORIZONS_S, m, style, marker="o", ms=3, label=rep["label"])
                ax.fill_between(HORIZONS_S, m - sd, m + sd, color=line.get_color(), alpha=0.10)
            ax.set_title(f"{name} - {d}", fontsize=10)
            ax.set_xlabel("prediction time h [s]")
            ax.grid(alpha=0.3)
            ax.set_ylim(0 if key != "accuracy" else None, 1.0)
            if col == 0:
                ax.legend(fontsize=7, loc="lower left")
    fig.suptitle(f"{result['title']}  ({result['folds']}-fold CV, mean +- spread over folds)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
