"""The command-line tool ``driving-intention`` (also ``python -m driving_intention``).

    driving-intention train    --data DIR [--data DIR ...] --out MODEL.npz [--config FILE]
    driving-intention evaluate --model MODEL.npz --data DIR --json OUT.json [--plots DIR]
    driving-intention cv       --data DIR --config FILE [--folds 5] --json OUT.json [--plots DIR]
    driving-intention sweep    --out DIR [--only NAME ...]          (the paper's experiments, cached)
    driving-intention inspect  MODEL.npz
    driving-intention fit-check --data DIR [--model MODEL.npz] [--json OUT.json]   (input vs training ranges)
    driving-intention paths    --data DIR [--config FILE] [--folds 5] [--json OUT.json]   (paths, time to change: CV)
    driving-intention autoware-rule --data DIR --json OUT.json [--config FILE] [--folds 5] [--max-keep-alarm 0.01]
                               (the default, CV, against Autoware's lane-change rule: macro-F1 per h, lead time)
    driving-intention lanemap  (--ngsim-12ft | --commonroad FILE.xml | --lanelet2 FILE.osm --origin LAT,LON)
                               --out FILE.yaml
    driving-intention bag      --data DIR --out BAG [--storage mcap|sqlite3] [--lane-map FILE]
                               [--rate HZ] [--jitter-ms J] [--drop P] [--latency-jitter-ms L] [--seed S]
                               [--input-type tracked_vehicles|odometry] [--white-m W] [--drift-m D]
                               [--drift-tau-s TAU] [--heading-deg H] [--speed-mps V] [--no-covariance]
    driving-intention replay   BAG --json OUT.json [--rate R | --fast] [--plots DIR] [--model MODEL.npz]
    driving-intention feeds    --data DIR [--feed NAME ...] [--folds 5] [--out-dir .cache/feeds] [--json OUT.json]
    driving-intention simulate --out DIR [--minutes M] [--seed S] [--lanes N --speed-kmh V --bend-m B --no-ramps --demand D]
    driving-intention corpus   --out DIR [--roads 12] [--minutes 4] [--seed 100] [--jobs 2]
    driving-intention bench    --json OUT.json [--quick] [--only NAME] [--profile [--vehicles N]]
    driving-intention demo     [--out out/demo] [--minutes 3] [--seed 1]

Every command prints what it does and exits non-zero with a one-line message on bad input.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

log = logging.getLogger("driving_intention")


class CliError(Exception):
    pass


# ---------------------------------------------------------------------- shared helpers
SIMULATED_KINDS = ("sumo", "sumo_corpus")       # dataset kinds --max-windows thins (real data never is)
OBSERVE_SEED = 7000        # the seed of the windows evaluated with --noise (training copies: noise_seed + i)


def load_samples(data_dirs, feature_set: str, region=None, smooth_s: float = 0.5, strict: bool = False,
                 progress: bool = True, after_change: bool = False, max_windows: int | None = None,
                 observe=None, observe_seed: int = OBSERVE_SEED, noise_levels=(), noise_seed: int = 1000):
    """(samples, desc) of dataset folders; with ``after_change`` (samples, desc, after-change windows),
    the latter a separate samples.AfterChangeSet that is never part of ``samples``. ``max_windows``:
    at most that many windows per folder (a uniform random subset, seeded by the folder's name; the
    after-change windows thinned by the same fraction) -- for large simulated corpora.

    ``observe`` (an estimation.ErrorModel): the windows as observed through that error (seed ``observe_seed``),
    labelled by the clean data (evaluate / cv ``--noise``). ``noise_levels`` (ErrorModels; the training setting):
    every folder's windows once more per level, re-observed with seed noise_seed + i, marked ``level`` = i (the
    windows as loaded: -1); their windows with a step off the map (the error carried it beyond every lane) are
    left out and counted."""
    import numpy as np

    from .datasets import load_folder
    from .features import RegionParams
    from .samples import AfterChangeSet, SampleSet, scene_windows

    sets, desc, acs = [], [], []
    region = region or RegionParams()
    for d in data_dirs:
        res = load_folder(d, strict=strict, progress=progress)
        simulated = res.kind in SIMULATED_KINDS
        s, ac, d_desc = scene_windows(res.scenes, feature_set, region, smooth_s, progress, observe, observe_seed,
                                      noise_levels, noise_seed, simulated=simulated,
                                      max_windows=max_windows if simulated else None, thin_seed=Path(d).name)
        sets.append(s)
        acs.append(ac)
        desc.append({"path": str(d), "kind": res.kind, "scenes": len(res.scenes), "skipped": len(res.errors), **d_desc})
        if res.kind == "ngsim_csv" and not feature_set.startswith("target."):
            print(f"note: {d} holds one vehicle per scene; its surrounding features are all empty regions",
                  file=sys.stderr)
    samples = SampleSet.concat(sets)
    if noise_levels:
        n_copy = int((~samples.evaluated).sum())
        print(f"noise training copies: {n_copy} windows re-observed at {len(noise_levels)} error level(s) "
              f"({', '.join(m.describe() for m in noise_levels)}); trained on, never tested")
    if after_change:
        ac = AfterChangeSet.concat(acs)
        base = ac.evaluated
        print(f"after-change windows: {int(base.sum())} (k = 1..4: "
              + "/".join(str(int((base & (ac.after_k == k)).sum())) for k in (1, 2, 3, 4)) + "; never trained on or "
              "scored in the headline metrics)")
        return samples, desc, ac
    return samples, desc


def training_set(tr, settings, after_change=None, extra=None):
    """The windows a model of ``settings`` trains on: ``tr``, plus the after-change windows of its groups
    as keep when ``settings.after_change_keep`` says so, plus training-only ``extra`` windows; without their
    clean windows (the data as loaded, ``level`` -1) when ``settings.clean_windows`` is false."""
    from .samples import SampleSet, with_after_change_keep
    if settings.after_change_keep:
        tr = with_after_change_keep(tr, after_change)
    if extra is not None:
        tr = SampleSet.concat([tr, extra])
    if not settings.clean_windows:
        tr = tr.subset(~tr.evaluated)
    return tr


def _settings(path, overrides):
    from .models.train import TrainSettings
    import yaml

    d = {}
    if path:
        s = TrainSettings.load(path)
        d = s.to_dict()
    for item in overrides or []:
        if "=" not in item:
            raise CliError(f"--set expects key=value, got {item!r}")
        k, v = item.split("=", 1)
        d[k] = yaml.safe_load(v)
    return TrainSettings.from_dict(d, str(path or "settings"))


def _print_counts(samples):
    c = samples.counts()
    per = " ".join(f"{h}s:{v['left']}/{v['right']}" for h, v in c.items() if h != "keep")
    print(f"samples: {len(samples)} windows; keep {c['keep']}; left/right per horizon {per}")


# ---------------------------------------------------------------------- commands
def cmd_train(a) -> int:
    from .models import save_model
    from .models.train import train

    s = _settings(a.config, a.set)
    t0 = time.time()
    samples, desc, ac = load_samples(a.data, s.feature_set, s.region_params(), s.smooth_s, after_change=True,
                                     max_windows=getattr(a, "max_windows", None), noise_levels=s.error_models(),
                                     noise_seed=s.noise_seed)
    samples = training_set(samples, s, ac)
    _print_counts(samples)
    model = train(samples, s, progress=True, data_desc=desc)
    model.meta["command"] = " ".join(["driving-intention"] + sys.argv[1:]) if a.record_command else ""
    save_model(model, a.out)
    tr = model.meta["training"]
    print(f"trained {model.meta['name']} in {tr['seconds']:.1f} s (EM iterations {tr['em_iterations']}); "
          f"total {time.time() - t0:.1f} s")
    print(f"wrote {a.out}  ({model.model_id()})")
    return 0


def cmd_evaluate(a) -> int:
    from .evaluation import evaluate_model, format_beside, format_table, plot_after_change, plot_report, write_json
    from .models import load_model

    model = load_model(a.model)
    region = _region_of(model)
    samples, desc, ac = load_samples(a.data, model.feature_set, region,
                                     model.meta.get("settings", {}).get("smooth_s", 0.5), after_change=True,
                                     observe=_noise_arg(a))
    _print_counts(samples)
    probs = {}
    rep = evaluate_model(model, samples, desc, after_change=ac, prob_out=probs)
    write_json(rep, a.json)
    print(format_table(rep))
    print(format_beside(rep))
    print(f"wrote {a.json}")
    if a.plots:
        title = f"{model.meta.get('name', model.kind)} on {', '.join(map(str, a.data))}"
        for f in plot_report(rep, a.plots, title=title):
            print(f"wrote {f}")
        print(f"wrote {plot_after_change(samples, probs['prob'], ac, probs['after_change_prob'], a.plots, title)}")
    return 0


def _noise_arg(a):
    """The --noise error level of evaluate / cv (an estimation.ErrorModel) or None."""
    if not getattr(a, "noise", None):
        return None
    from .estimation.error_model import level
    return level(a.noise)


def _region_of(model):
    from .features import RegionParams
    return RegionParams(**(model.meta.get("settings", {}).get("region") or {}))


def cmd_cv(a) -> int:
    from .estimation.error_model import level
    from .evaluation import cross_validate, format_beside, format_table, plot_after_change, plot_report, write_json
    from .models.train import train

    s = _settings(a.config, a.set)
    samples, desc, ac = load_samples(a.data, s.feature_set, s.region_params(), s.smooth_s, after_change=True,
                                     noise_levels=s.error_models(), noise_seed=s.noise_seed)
    _print_counts(samples.subset(samples.evaluated))
    tests = {}
    for name in (a.noise or []):        # the same windows observed through an error: scored by the same fold models
        model = level(name)
        t_smp, _, t_ac = load_samples(a.data, s.feature_set, s.region_params(), s.smooth_s, after_change=True,
                                      observe=model, progress=False)
        tests[name] = (t_smp, t_ac)
    oof = {}
    extra = None
    if getattr(a, "train_extra", None):           # training-only data: in every fold's training, never tested
        import numpy as np
        ex, ex_desc, ex_ac = load_samples(a.train_extra, s.feature_set, s.region_params(), s.smooth_s,
                                          after_change=True, max_windows=getattr(a, "max_windows", None),
                                          noise_levels=s.error_models(), noise_seed=s.noise_seed)
        ex.group = np.array([f"extra:{g}" for g in ex.group], dtype=object)
        ex_ac.group = np.array([f"extra:{g}" for g in ex_ac.group], dtype=object)
        extra = training_set(ex, s, ex_ac)
        desc = desc + [dict(d, role="training only") for d in ex_desc]
        print(f"training-only data: {len(extra)} windows added to every training fold")
    fit = lambda tr: train(training_set(tr, s, ac, extra), s)       # noqa: E731 (a fold's own after-change windows)
    rep = cross_validate(samples, fit, folds=a.folds, progress=True, label=s.label(),
                         after_change=ac, oof_out=oof, tests=tests)
    rep.update({"settings": s.to_dict(), "data": desc, "label": s.label()})
    for name in tests:
        rep["tests"][name]["noise"] = {"level": name, **level(name).to_dict(), "seed": OBSERVE_SEED}
    write_json(rep, a.json)
    print(format_table(rep))
    print(format_beside(rep))
    for name, r in rep.get("tests", {}).items():
        print(f"\nthe same windows observed through {name} ({level(name).describe()}; "
              f"{r['n_unanswered']} without an answer: off the map at their last step)")
        print(format_table(r))
    print(f"wrote {a.json}  ({rep['seconds']} s)")
    if a.plots:
        title = f"{s.label()}, {a.folds}-fold CV"
        for f in plot_report(rep, a.plots, title=title):
            print(f"wrote {f}")
        f = plot_after_change(samples, oof["prob"], ac, oof["after_change_prob"], a.plots, title + " (out of fold)")
        print(f"wrote {f}")
    return 0


def cmd_inspect(a) -> int:
    from .models import load_model
    m = load_model(a.model)
    out = {"model_id": m.model_id(), "kind": m.kind, "feature_set": m.feature_set, "columns": list(m.columns),
           "states": m.n_states, "decision": m.decision, "log_prior": m.log_prior.tolist(), "meta": m.meta}
    print(json.dumps(out, indent=1))
    return 0


def _origin_arg(text: str) -> tuple[float, float]:
    """--origin LAT,LON (decimal degrees)."""
    from .lanelet2_map import check_origin
    from .lanes import LaneMapError
    parts = text.replace(" ", "").split(",")
    try:
        return check_origin([float(v) for v in parts])
    except (ValueError, LaneMapError) as exc:
        raise argparse.ArgumentTypeError(f"expected LAT,LON in degrees, e.g. 49.0,8.4 ({exc})") from None


def cmd_lanemap(a) -> int:
    from .lanes import ngsim_lane_map
    if a.origin is not None and a.lanelet2 is None:
        raise CliError("--origin goes with --lanelet2")
    if a.ngsim_12ft:
        m = ngsim_lane_map()
    elif a.lanelet2 is not None:
        if a.origin is None:
            raise CliError("--lanelet2 needs --origin LAT,LON: the origin of the map's UTM projection")
        from .lanelet2_map import read_lanelet2
        m = read_lanelet2(a.lanelet2, a.origin)
    else:
        import xml.etree.ElementTree as ET
        from .datasets.commonroad import read_lane_map
        m = read_lane_map(ET.parse(a.commonroad).getroot(), a.commonroad, name=f"CommonRoad {Path(a.commonroad).stem}")
    for note in m.notes():
        print(f"warning: {note}", file=sys.stderr)
    m.to_yaml(a.out)
    fixed = f"; {len(m.repairs)} lanes repaired, {len(m.dropped)} left out" if m.repairs or m.dropped else ""
    print(f"wrote {a.out}: {len(m.lanes)} lanes, frame {m.frame_id!r}, digest {m.digest()}{fixed}")
    return 0


def _delegate(module: str, func: str):
    """A command implemented in another module, imported only when it runs."""
    def run(a):
        import importlib
        return getattr(importlib.import_module(module), func)(a)
    return run


NOISE_HELP = ("evaluate the windows as observed through this position error (labels from the clean data): a level "
              "of estimation.error_model.LEVELS, e.g. white0.3 or drift1.0")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="driving-intention", description=__doc__.split("\n\n")[0])
    p.add_argument("-v", "--verbose", action="store_true")
    sub = p.add_subparsers(dest="cmd", required=True)

    t = sub.add_parser("train", help="train the three intention HMMs on dataset folders")
    t.add_argument("--data", action="append", required=True, type=Path, help="dataset folder (repeatable)")
    t.add_argument("--out", required=True, type=Path)
    t.add_argument("--config", type=Path, help="training settings YAML (config/train/*.yaml)")
    t.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a setting")
    t.add_argument("--no-record-command", dest="record_command", action="store_false")
    t.add_argument("--max-windows", type=int, default=None, metavar="N",
                   help="at most N windows per simulated --data folder (a uniform random subset; real data is never thinned)")
    t.set_defaults(func=cmd_train)

    td = sub.add_parser("train-default", help="train the bundled default model: the shared NGSIM sets (+ your "
                        "own road's folders) and a simulated corpus of varied roads (built once, cached)")
    td.add_argument("--data-root", type=Path, default=Path("../shared/data"),
                    help="where the shared NGSIM sets are (default ../shared/data)")
    td.add_argument("--data", action="append", default=[], type=Path,
                    help="a dataset folder of your own road, trained on as real data (repeatable)")
    from .default_model import CORPUS_DIR
    td.add_argument("--corpus", type=Path, default=CORPUS_DIR, help=f"simulated corpus folder (cache; default {CORPUS_DIR})")
    td.add_argument("--out", type=Path, default=None, help="model file (default: config/models/default.npz)")
    td.add_argument("--config", type=Path, default=None,
                    help="training settings (default config/train/default.yaml; config/train/v2x.yaml: the V2X model)")
    td.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a setting of the --config")
    td.add_argument("--jobs", type=int, default=2, help="processes for the corpus and the HMMs")
    td.set_defaults(func=_delegate("driving_intention.default_model", "cmd_train_default"))

    e = sub.add_parser("evaluate", help="evaluate a model on every sample of a dataset folder")
    e.add_argument("--model", type=Path, default=None, help="model file (default: the bundled model)")
    e.add_argument("--data", action="append", required=True, type=Path)
    e.add_argument("--json", required=True, type=Path)
    e.add_argument("--plots", type=Path)
    e.add_argument("--noise", metavar="LEVEL", help=NOISE_HELP)
    e.set_defaults(func=cmd_evaluate)

    c = sub.add_parser("cv", help="k-fold cross-validation split by scene / vehicle")
    c.add_argument("--data", action="append", required=True, type=Path)
    c.add_argument("--config", type=Path)
    c.add_argument("--set", action="append", metavar="KEY=VALUE")
    c.add_argument("--folds", type=int, default=5)
    c.add_argument("--json", required=True, type=Path)
    c.add_argument("--plots", type=Path)
    c.add_argument("--train-extra", action="append", type=Path, default=[], metavar="DIR",
                   help="data added to every training fold and never tested (e.g. a simulated corpus)")
    c.add_argument("--max-windows", type=int, default=None, metavar="N",
                   help="at most N windows per simulated --train-extra folder (a uniform random subset)")
    c.add_argument("--noise", metavar="LEVEL", action="append",
                   help=NOISE_HELP + " (repeatable: each level scored by the same fold models, beside the clean data)")
    c.set_defaults(func=cmd_cv)

    i = sub.add_parser("inspect", help="print a model file's header and settings")
    i.add_argument("model", type=Path)
    i.set_defaults(func=cmd_inspect)

    fc = sub.add_parser("fit-check", help="does a road fit a model? the share of its vehicles whose input lies "
                                          "outside the model's training ranges")
    fc.add_argument("--data", type=Path, action="append", required=True)
    fc.add_argument("--model", type=Path, default=None, help="default: config/models/default.npz")
    fc.add_argument("--json", type=Path, default=None)
    fc.set_defaults(func=_delegate("driving_intention.fit_check", "cmd_fit_check"))

    pe = sub.add_parser("paths", help="predicted paths and time to lane change against what the vehicles did "
                                      "(k-fold CV of a training config)")
    pe.add_argument("--data", type=Path, action="append", required=True)
    pe.add_argument("--config", type=Path, default=None)
    pe.add_argument("--set", action="append", metavar="KEY=VALUE")
    pe.add_argument("--folds", type=int, default=5)
    pe.add_argument("--json", type=Path, default=None)
    pe.add_argument("--oof", type=Path, default=None, metavar="FILE.npz",
                    help="keep the out-of-fold probabilities here and reuse them when the CV is the same")
    pe.add_argument("--noise", metavar="LEVEL", help=NOISE_HELP)
    pe.add_argument("--path-set", action="append", metavar="KEY=VALUE",
                    help="a predicted_paths.PathSettings value (lc_half_s, keep_settle_s, default_ttlc_s)")
    pe.set_defaults(func=_delegate("driving_intention.path_eval", "cmd_paths"))

    ar = sub.add_parser("autoware-rule", help="the default predictor (k-fold CV) against Autoware-style lane-change "
                                              "rules: macro-F1 per h and lead time at <= 1 %% keep false alarms")
    ar.add_argument("--data", type=Path, action="append", required=True)
    ar.add_argument("--json", type=Path, required=True)
    ar.add_argument("--config", type=Path, default=None, help="training settings (default config/train/default.yaml)")
    ar.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a setting of the --config")
    ar.add_argument("--folds", type=int, default=5)
    ar.add_argument("--max-keep-alarm", type=float, default=0.01, metavar="SHARE",
                    help="the default's P(change) threshold calls at most this share of keep windows a change (0.01)")
    ar.set_defaults(func=_delegate("driving_intention.autoware_rule", "cmd_autoware_rule"))

    lm = sub.add_parser("lanemap", help="write a lane map YAML")
    g = lm.add_mutually_exclusive_group(required=True)
    g.add_argument("--ngsim-12ft", action="store_true", help="the NGSIM per-vehicle set's 12 ft lane rule")
    g.add_argument("--commonroad", type=Path, help="the lanelets of a CommonRoad scene")
    g.add_argument("--lanelet2", type=Path, metavar="FILE.osm",
                   help="the vehicle lanelets of a Lanelet2 map (docs/lanelet2.md); needs --origin")
    lm.add_argument("--origin", type=_origin_arg, metavar="LAT,LON",
                    help="--lanelet2: origin of the map's UTM projection in degrees (the node's lanelet2_origin; "
                         "write --origin=-33.9,151.2 for a negative latitude)")
    lm.add_argument("--out", required=True, type=Path)
    lm.set_defaults(func=cmd_lanemap)
    b = sub.add_parser("bag", help="convert a dataset folder (or an Odometry bag) into a self-contained rosbag2")
    b.add_argument("--data", required=True, type=Path, help="dataset folder or rosbag2 folder")
    b.add_argument("--out", required=True, type=Path, help="bag folder to write")
    b.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    b.add_argument("--lane-map", type=Path, help="lane map for sources that carry none (e.g. an Odometry bag)")
    b.add_argument("--topic", default="/tracked_vehicles",
                   help="input topic (default /tracked_vehicles; /v2v/odometry with --input-type odometry)")
    from .ros.bag import add_feed_arguments
    add_feed_arguments(b)
    b.set_defaults(func=_delegate("driving_intention.ros.bag", "cmd_bag"))

    r = sub.add_parser("replay", help="replay a bag through the live predictor node and score its answers")
    r.add_argument("bag", type=Path)
    r.add_argument("--json", required=True, type=Path)
    r.add_argument("--plots", type=Path)
    r.add_argument("--model", type=Path, default=None, help="model file (default: the bundled model)")
    g = r.add_mutually_exclusive_group()
    g.add_argument("--rate", type=float, default=None, help="publish at this multiple of real time")
    g.add_argument("--fast", action="store_true", help="as fast as the node answers (default)")
    r.add_argument("--domain-id", type=int, default=None)
    r.add_argument("--lane-map", type=Path, help="lane map for bags that carry none (someone else's tracker)")
    r.set_defaults(func=_delegate("driving_intention.ros.replay", "cmd_replay"))

    fd = sub.add_parser("feeds", help="k-fold CV through the live node under feed variants (rates, jitter, loss, V2X)")
    from .feeds import add_arguments as feeds_arguments
    feeds_arguments(fd)
    fd.set_defaults(func=_delegate("driving_intention.feeds", "cmd_feeds"))

    sm = sub.add_parser("simulate", help="simulate highway traffic with Eclipse SUMO")
    sm.add_argument("--out", required=True, type=Path)
    sm.add_argument("--minutes", type=float, default=5.0)
    sm.add_argument("--seed", type=int, default=1)
    sm.add_argument("--lanes", type=int, default=3, help="main lanes (default 3)")
    sm.add_argument("--speed-kmh", type=float, default=120.0, help="speed limit of the main lanes (default 120)")
    sm.add_argument("--bend-m", type=float, default=18.0, help="lateral excursion of the bend, 0 = straight (18)")
    sm.add_argument("--no-ramps", action="store_true", help="no on- / off-ramp")
    sm.add_argument("--demand", type=float, default=1.0, help="x the base traffic demand (default 1)")
    sm.set_defaults(func=_delegate("driving_intention.simulate", "cmd_simulate"))

    co = sub.add_parser("corpus", help="simulated traffic over varied roads (lanes, speed limits, bends, ramps, "
                                       "demand), one SUMO run per road, in parallel")
    co.add_argument("--out", type=Path, required=True)
    co.add_argument("--roads", type=int, default=12)
    co.add_argument("--minutes", type=float, default=4.0)
    co.add_argument("--seed", type=int, default=100)
    co.add_argument("--jobs", type=int, default=2)
    co.set_defaults(func=_delegate("driving_intention.corpus", "cmd_corpus"))

    sw = sub.add_parser("sweep", help="the paper's experiments as curves over prediction time (cached)")
    sw.add_argument("--out", type=Path, default=Path("docs/results"))
    sw.add_argument("--data", type=Path, default=None, help="folder holding the shared data sets")
    sw.add_argument("--only", action="append", help="run only these experiments")
    sw.add_argument("--folds", type=int, default=5)
    sw.add_argument("--cache", type=Path, default=Path(".cache/sweep"))
    sw.add_argument("--fresh", action="store_true", help="recompute every run (ignore the cache)")
    sw.set_defaults(func=_delegate("driving_intention.sweep", "cmd_sweep"))

    dm = sub.add_parser("demo", help="the main job: simulated traffic through the live node, scored and plotted")
    dm.add_argument("--out", type=Path, default=Path("out/demo"))
    dm.add_argument("--minutes", type=float, default=3.0)
    dm.add_argument("--seed", type=int, default=1)
    dm.add_argument("--model", type=Path, default=None,
                    help="model file (default: the bundled default model, config/models/default.npz)")
    dm.set_defaults(func=_delegate("driving_intention.demo", "cmd_demo"))

    be = sub.add_parser("bench", help="performance benchmarks (scoring, node cycle, DDS, training, replay, memory)")
    be.add_argument("--json", required=True, type=Path)
    be.add_argument("--quick", action="store_true", help="reduced run (under 2 minutes)")
    be.add_argument("--only", action="append", help="run only these benchmarks")
    be.add_argument("--e2e-vehicles", type=int, default=200, help="vehicles per message of the end-to-end run")
    be.add_argument("--profile", action="store_true",
                    help="where the node's cycle spends its time: stage timers and cProfile's top functions "
                         "(alone unless --only names benchmarks too)")
    be.add_argument("--vehicles", type=int, default=200, help="vehicles per message of --profile")
    be.set_defaults(func=_delegate("driving_intention.bench", "cmd_bench"))

    so = sub.add_parser("soak", help="long run of simulated traffic through the live predictor (RSS, vehicles, p99)")
    from .soak import add_arguments as soak_arguments
    soak_arguments(so)
    so.set_defaults(func=_delegate("driving_intention.soak", "cmd_soak"))
    return p


def main(argv=None) -> int:
    parser = build_parser()
    a = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if getattr(a, "model", "unset") is None:
        from .paths import default_model_path
        a.model = default_model_path()
    try:
        return a.func(a)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (CliError, ValueError, OSError) as exc:
        print(f"driving-intention {a.cmd}: error: {exc}", file=sys.stderr)
        return 2
