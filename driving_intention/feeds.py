"""How the live node scores under real feeds: K-fold cross-validation through the node, per feed variant.

    driving-intention feeds --data DIR [--feed NAME ...] [--folds 5] [--out-dir .cache/feeds]
                            [--json OUT.json] [--config config/train/default.yaml] [--domain-id N]

Real feeds are not the data's exact 10 Hz: trackers run at 15 / 12.5 / 20 Hz, V2X (SAE J2735 BSM) is a
nominal 10 Hz with 5-20 % packet loss and tens of ms of latency jitter, each vehicle on its own clock
phase. Nor are their positions NGSIM's: a tracker's wander by 0.1-0.5 m from frame to frame, a GNSS-based
V2X unit's drift by 1-2 m over tens of seconds, headings are off by degrees, and the messages' covariances
may or may not say so. For a dataset folder and a list of feed variants this runs, per fold of
EVALUATION.md's split (md5 of the scene / vehicle id mod K, as ``driving-intention cv``):

1. train a model with the config (default: the bundled default config/train/default.yaml) on the other
   folds -- cached on disk under ``--out-dir/models``, keyed by the data (file names, sizes, mtimes), the
   settings and the fold, so reruns skip it;
2. write a bag of the held-out scenes with the feed (ros/bag.py `Feed`; ``--out-dir/bags``, reused when
   complete; the feed's seed + the fold number seeds it);
3. replay it through the INSTALLED predictor node (ros/replay.py, ``--fast``) with that fold's model.

The variants (``--feed``, repeatable): a name of `VARIANTS` (timing: rates, jitter, loss, de-synchronised
Odometry) or of `NOISE_VARIANTS` (measurement errors of ``estimation.error_model.ErrorModel`` at the data's
own times: ``white0.1`` ... ``white1.0`` a tracker's white position error with heading error,
``drift0.5`` ... ``drift1.5`` a GNSS receiver's drifting one (20 s correlation time), ``*_nocov`` the same
with the covariances left zero); a group, ``timing`` (all of VARIANTS, the default without --feed) or
``noise`` (``exact`` and all of NOISE_VARIANTS); or a custom one,
``name:rate=15,jitter_ms=10,drop=0.05,latency_jitter_ms=40,input_type=odometry,seed=3`` with, for errors,
``white_m=0.3,drift_m=1.0,drift_tau_s=20,heading_deg=1,speed_mps=0.2,covariance=false`` (covariance:
true / false / 1 / 0; unnamed keys keep the exact feed's values).

Every feed of a fold scores the same samples, those of the original data (exact bags rebuild them from
the bag's scenes, re-timed or noisy bags carry them in their ground truth); ``samples_fingerprint`` per fold shows
it. Collected per feed: the share of vehicle answers with status OK after each vehicle's 4 s warm-up,
the samples answered / scored, and macro-F1 per prediction time h (0 ... 3 s) over the fold's scored
samples, as mean and spread (std) over folds. Output: a JSON (``--json``) and a Markdown table.
(An in-process mode without DDS is not implemented: every figure here comes from the real node.)
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .estimation.error_model import LEVELS, ErrorModel
from .ros.bag import Feed

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = REPO / "config" / "train" / "default.yaml"
VARIANTS = {
    "exact": Feed(),
    "15hz": Feed(rate=15.0),
    "12.5hz": Feed(rate=12.5),
    "20hz": Feed(rate=20.0),
    "jitter30": Feed(rate=10.0, jitter_ms=30.0),
    "drop10": Feed(drop=0.10),
    "drop20": Feed(drop=0.20),
    "odom_desync80": Feed(input_type="odometry", latency_jitter_ms=80.0),
}
# measurement errors at the data's own times: a tracker's white position error (with heading error), a
# GNSS-based V2X unit's drifting one; the covariances report them, except in the *_nocov ones
NOISE_VARIANTS = {name: Feed(error=model) for name, model in LEVELS.items()}
# groups of --feed: timing = all of VARIANTS (the default), noise = exact and all of NOISE_VARIANTS
GROUPS = {"timing": dict(VARIANTS), "noise": {"exact": VARIANTS["exact"], **NOISE_VARIANTS}}


def _bool(v: str) -> bool:
    t = v.strip().lower()
    if t in ("true", "1"):
        return True
    if t in ("false", "0"):
        return False
    raise ValueError(v)

_FEED_KEYS = {"rate": float, "jitter_ms": float, "drop": float, "latency_jitter_ms": float, "input_type": str,
              "seed": int}
_ERROR_KEYS = {"white_m": float, "drift_m": float, "drift_tau_s": float, "heading_deg": float, "speed_mps": float,
               "covariance": _bool}
_KEYS = {**_FEED_KEYS, **_ERROR_KEYS}
_KINDS = {float: "a float", int: "an int", str: "a str", _bool: "true, false, 1 or 0"}


class FeedsError(ValueError):
    pass


def _named(text: str) -> Feed:
    if text in VARIANTS:
        return VARIANTS[text]
    if text in NOISE_VARIANTS:
        return NOISE_VARIANTS[text]
    raise FeedsError(f"unknown feed {text!r}; named ones: {', '.join(VARIANTS)}, {', '.join(NOISE_VARIANTS)}; "
                     f"groups: {', '.join(GROUPS)}; or give name:rate=..,jitter_ms=..,drop=..,latency_jitter_ms=..,"
                     "input_type=..,white_m=..,drift_m=..,drift_tau_s=..,heading_deg=..,speed_mps=..,covariance=..")


def parse_variant(text: str) -> tuple[str, Feed]:
    """A named variant (of VARIANTS or NOISE_VARIANTS), or ``name:key=value,...`` with keys rate, jitter_ms,
    drop, latency_jitter_ms, input_type, seed and, for the errors, white_m, drift_m, drift_tau_s,
    heading_deg, speed_mps, covariance (true / false / 1 / 0); unnamed keys keep the exact feed's values."""
    if ":" not in text:
        return text, _named(text)
    name, _, spec = text.partition(":")
    if not name:
        raise FeedsError(f"feed {text!r}: a custom feed needs a name before ':'")
    kw, err = {}, {}
    for item in filter(None, (x.strip() for x in spec.split(","))):
        k, eq, v = item.partition("=")
        if not eq or k not in _KEYS:
            raise FeedsError(f"feed {text!r}: {item!r} is not one of {', '.join(k + '=..' for k in _KEYS)}")
        try:
            (err if k in _ERROR_KEYS else kw)[k] = _KEYS[k](v)
        except ValueError:
            raise FeedsError(f"feed {text!r}: {k} must be {_KINDS[_KEYS[k]]}, got {v!r}") from None
    try:
        return name, Feed(**kw, error=ErrorModel(**err)).validate()
    except ValueError as exc:
        raise FeedsError(f"feed {text!r}: {exc}") from None


def parse_feeds(texts: list | None) -> list[tuple[str, Feed]]:
    """The variants of ``--feed`` (repeatable): names, custom ones and the groups (GROUPS); None = the
    timing group. A variant named twice is taken once; one name for two different feeds is refused."""
    out: dict = {}
    for text in (texts or ["timing"]):
        items = list(GROUPS[text].items()) if text in GROUPS else [parse_variant(text)]
        for name, feed in items:
            if name in out and out[name] != feed:
                raise FeedsError(f"feed name {name!r} given for two different feeds")
            out.setdefault(name, feed)
    return list(out.items())


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def data_key(folder: Path) -> str:
    """Names, sizes and modification times of the data folder's files."""
    files = sorted(p for p in Path(folder).rglob("*") if p.is_file())
    return _digest([str(Path(folder).resolve())] +
                   [(str(p.relative_to(folder)), p.stat().st_size, p.stat().st_mtime_ns) for p in files])


def _fingerprint(samples, sel=None) -> str:
    idx = np.arange(len(samples)) if sel is None else np.flatnonzero(sel)
    rows = sorted((str(samples.scene[i]), str(samples.vehicle[i]), round(float(samples.t_end[i]), 6),
                   int(samples.y[i]), None if math.isnan(samples.h[i]) else float(samples.h[i])) for i in idx)
    return _digest(rows)


def fold_model(k: int, folds: int, settings, samples_fn, out_dir: Path, dkey: str, progress: bool) -> tuple[Path, bool]:
    """The fold's model file (trained on the other folds), from the cache when there."""
    from .models import save_model
    from .models.train import train
    from .samples import fold_of

    key = _digest({"data": dkey, "settings": settings.to_dict(), "folds": folds, "fold": k,
                   "windows": "scene_windows + training_set (noise copies, after_change_keep)"})
    path = out_dir / "models" / f"fold{k}of{folds}-{key}.npz"
    if path.is_file():
        return path, True
    from .cli import training_set

    samples, ac = samples_fn()
    test = np.array([fold_of(g, folds) == k for g in samples.group])
    model = train(training_set(samples.subset(~test), settings, ac), settings, progress=progress)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".partial.npz")
    save_model(model, tmp)
    tmp.replace(path)
    return path, False


def fold_bag(scenes, k: int, folds: int, name: str, feed: Feed, out_dir: Path, dkey: str, source: dict) -> Path:
    """The bag of fold k's held-out scenes under ``feed``, reused when complete (its ground truth file
    is the last thing written)."""
    import shutil

    from .ros.bag import write_bag

    feed = replace(feed, seed=int(feed.seed) + k)
    key = _digest({"data": dkey, "folds": folds, "fold": k, "feed": feed.to_dict()})
    path = out_dir / "bags" / f"fold{k}of{folds}-{name.replace('/', '_')}-{key}"
    if (path / "ground_truth.json").is_file() and (path / "metadata.yaml").is_file():
        return path
    if path.exists():
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bag(scenes, path, source=source, feed=feed)
    return path


def _agg(values: list) -> dict:
    a = np.array([[np.nan if v is None else v for v in row] for row in values], dtype=float)
    if a.size == 0:
        return {"mean": [], "std": []}
    with np.errstate(all="ignore"):
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            m, s = np.nanmean(a, axis=0), np.nanstd(a, axis=0)
    return {"mean": [None if not np.isfinite(v) else round(float(v), 6) for v in m],
            "std": [None if not np.isfinite(v) else round(float(v), 6) for v in s]}


def run_feeds(data: Path, feeds: list[tuple[str, Feed]], folds: int = 5, out_dir: Path = Path(".cache/feeds"),
              config: Path | None = None, domain_id: int | None = None, progress: bool = True) -> dict:
    from . import ros_env
    from .datasets import load_folder
    from .models.train import TrainSettings
    from .ros.replay import replay_bag
    from .samples import HORIZONS_S, fold_of, scene_windows

    if folds < 2:
        raise FeedsError(f"--folds must be at least 2, got {folds}")
    t0 = time.time()
    data, out_dir = Path(data), Path(out_dir)
    config = Path(config or DEFAULT_CONFIG)
    settings = TrainSettings.load(config)
    res = load_folder(data, progress=progress)
    scenes = res.scenes
    if not scenes:
        raise FeedsError(f"{data}: no scenes")
    dkey = data_key(data)
    domain = domain_id if domain_id is not None else ros_env.pick_domain_id()
    cache: dict = {}

    def samples_fn():          # the fold models' training windows (with the settings' noise copies and after_change_keep)
        if "s" not in cache:
            smp, ac, _ = scene_windows(scenes, settings.feature_set, settings.region_params(), settings.smooth_s,
                                       progress, noise_levels=settings.error_models(), noise_seed=settings.noise_seed)
            cache["s"] = (smp, ac)
        return cache["s"]

    fold_of_scene = [fold_of(sc.group, folds) for sc in scenes]
    models, fold_info = {}, []
    it = range(folds)
    if progress:
        from .progress import bar as tqdm
        it = tqdm(it, desc="fold models", unit="fold")
    for k in it:
        held = [sc for sc, f in zip(scenes, fold_of_scene) if f == k]
        if not held:
            continue
        t1 = time.time()
        models[k], cached = fold_model(k, folds, settings, samples_fn, out_dir, dkey, progress=False)
        fold_info.append({"fold": k, "scenes": len(held), "model": str(models[k]), "cached": cached,
                          "seconds": round(time.time() - t1, 1)})
    out = {"data": str(data), "kind": res.kind, "scenes": len(scenes), "folds_k": folds,
           "split": "md5(group) mod k (EVALUATION.md; group = scene for CommonRoad, vehicle for the CSV set)",
           "config": str(config), "settings": settings.to_dict(), "horizons_s": list(HORIZONS_S),
           "warmup_s": None, "fold_models": fold_info, "feeds": {}, "domain_id": domain,
           "mode": "replay through the installed predictor node (--fast)"}
    jobs = [(name, feed, k) for name, feed in feeds for k in sorted(models)]
    bar = None
    if progress:
        from .progress import bar as tqdm
        bar = tqdm(total=len(jobs), desc="feeds", unit="replay")
    per_feed: dict = {name: [] for name, _ in feeds}
    for name, feed, k in jobs:
        held = [sc for sc, f in zip(scenes, fold_of_scene) if f == k]
        bag = fold_bag(held, k, folds, name, feed, out_dir, dkey, {"path": str(data), "kind": res.kind})
        t1 = time.time()
        r = replay_bag(bag, models[k], domain_id=domain, progress=False)
        f = r.facts
        out["warmup_s"] = f["warmup_s"]
        per_feed[name].append({
            "fold": k, "bag": str(bag), "model": str(models[k]),
            "ok_share_after_warmup": f["ok_share_after_warmup"],
            "vehicle_answers_after_warmup": f["vehicle_answers_after_warmup"],
            "samples": f["samples"], "samples_answered": f["samples_answered"],
            "samples_without_answer": f["samples_without_answer"], "samples_scored": f["samples_scored"],
            "samples_fingerprint": _fingerprint(r.samples), "samples_source": f["samples_source"],
            "macro_f1": r.report.get("macro_f1") or [None] * len(HORIZONS_S),
            "answers_received": f["answers_received"], "missing_answers": f["missing_answers"],
            "replay_wall_s": f["wall_time_s"], "seconds": round(time.time() - t1, 1)})
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    for name, feed in feeds:
        rows = per_feed[name]
        shares = [[r["ok_share_after_warmup"]] for r in rows]
        out["feeds"][name] = {
            "feed": feed.to_dict(), "description": feed.describe(), "folds": rows,
            "macro_f1": _agg([r["macro_f1"] for r in rows]),
            "ok_share_after_warmup": {k: v[0] if v else None for k, v in _agg(shares).items()},
            "samples": sum(r["samples"] for r in rows), "samples_answered": sum(r["samples_answered"] for r in rows),
            "samples_scored": sum(r["samples_scored"] for r in rows),
            "samples_without_answer": sum(r["samples_without_answer"] for r in rows)}
    # every feed of a fold must score the same samples
    prints = {}
    for name, rows in per_feed.items():
        for r in rows:
            prints.setdefault(r["fold"], set()).add(r["samples_fingerprint"])
    out["samples_identical_across_feeds"] = all(len(v) == 1 for v in prints.values())
    out["seconds"] = round(time.time() - t0, 1)
    return out


def markdown_table(rep: dict) -> str:
    hs = rep["horizons_s"]
    head = ("| feed | OK after warm-up | samples answered / scored / all | "
            + " | ".join(f"macro-F1 h={h:g}" for h in hs) + " |")
    lines = [head, "|" + "---|" * (3 + len(hs))]

    def cell(m, s):
        return "-" if m is None else (f"{m:.3f} ± {s:.3f}" if s is not None else f"{m:.3f}")
    for name, f in rep["feeds"].items():
        ok = f["ok_share_after_warmup"]
        lines.append(f"| {name} | {cell(ok['mean'], ok['std'])} | {f['samples_answered']} / {f['samples_scored']} / "
                     f"{f['samples']} | " + " | ".join(cell(m, s) for m, s in zip(f["macro_f1"]["mean"],
                                                                                f["macro_f1"]["std"])) + " |")
    return "\n".join(lines)


def cmd_feeds(a) -> int:
    from .evaluation import write_json

    feeds = parse_feeds(a.feed)
    rep = run_feeds(a.data, feeds, folds=a.folds, out_dir=a.out_dir, config=a.config, domain_id=a.domain_id)
    if a.json:
        write_json(rep, a.json)
    print(f"{rep['folds_k']}-fold CV of {rep['data']} ({rep['scenes']} scenes) through the live node, "
          f"mean ± std over folds; samples identical across feeds: {rep['samples_identical_across_feeds']}; "
          f"{rep['seconds']:.0f} s")
    print(markdown_table(rep))
    if a.json:
        print(f"wrote {a.json}")
    return 0


def add_arguments(p) -> None:
    p.add_argument("--data", required=True, type=Path, help="dataset folder")
    p.add_argument("--feed", action="append", metavar="NAME",
                   help=f"feed variant (repeatable): timing ones {', '.join(VARIANTS)}; noise ones "
                        f"{', '.join(NOISE_VARIANTS)}; the groups timing (the default: all timing ones) and noise "
                        "(exact and all noise ones); or name:rate=..,jitter_ms=..,drop=..,latency_jitter_ms=..,"
                        "input_type=..,seed=..,white_m=..,drift_m=..,drift_tau_s=..,heading_deg=..,speed_mps=..,"
                        "covariance=true|false")
    p.add_argument("--folds", type=int, default=5)
    p.add_argument("--out-dir", type=Path, default=Path(".cache/feeds"), help="bags and fold models (cache)")
    p.add_argument("--json", type=Path, help="write the results here")
    p.add_argument("--config", type=Path, default=None, help="training settings (default config/train/default.yaml)")
    p.add_argument("--domain-id", type=int, default=None)
