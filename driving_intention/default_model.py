"""What the bundled default model is trained on, as one command: ``driving-intention train-default``
(``make default-model``; bench's training figure times the same function).

The data: the real sets (both shared NGSIM US-101 sets, plus any ``--data`` folders of your own road)
and a simulated corpus of varied roads (``corpus``: 12 roads, 4 min each, seed 100; built once, cached
per road) thinned to 20,000 windows. The settings (config/train/default.yaml) decide what each part is
for: the HMMs and the decision's speed-reading part learn from the real windows only, the fallback that
decides outside the real data's speed range learns from all of them (README: one default across roads).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

REAL_SETS = ("ngsim_us101_vehicles", "ngsim_us101_commonroad")
CORPUS = {"roads": 12, "minutes": 4.0, "seed": 100}
CORPUS_DIR = Path(".cache/corpus_train")
MAX_SIM_WINDOWS = 20000
CONFIG = "train/default.yaml"


def train_default(data_root: Path, extra: list[Path] | None = None, corpus_dir: Path = CORPUS_DIR,
                  jobs: int = 2, progress: bool = True, settings_overrides: list[str] | None = None,
                  config: Path | None = None):
    """(model, timings [s]) of the default recipe; the shared sets that are present under ``data_root``
    and ``extra`` real folders, the corpus built (or found cached) in ``corpus_dir``; the settings of
    ``config`` (default config/train/default.yaml; config/train/v2x.yaml gives the V2X model)."""
    from .cli import CliError, _settings, load_samples, training_set
    from .corpus import build_corpus
    from .models.train import train
    from .paths import config_file

    real = [Path(data_root) / d for d in REAL_SETS if (Path(data_root) / d).is_dir()] + [Path(p) for p in extra or []]
    if not real:
        raise CliError(f"no real training data: none of {', '.join(REAL_SETS)} under {data_root} and no --data")
    t0 = time.time()
    build_corpus(corpus_dir, jobs=jobs, progress=progress, **CORPUS)
    t1 = time.time()
    s = _settings(Path(config) if config else config_file(CONFIG), list(settings_overrides or []) + [f"n_jobs={int(jobs)}"])
    samples, desc, ac = load_samples(real + [Path(corpus_dir)], s.feature_set, s.region_params(), s.smooth_s,
                                     after_change=True, max_windows=MAX_SIM_WINDOWS, progress=progress,
                                     noise_levels=s.error_models(), noise_seed=s.noise_seed)
    samples = training_set(samples, s, ac)
    t2 = time.time()
    model = train(samples, s, progress=progress, data_desc=desc)
    t3 = time.time()
    return model, {"corpus_s": round(t1 - t0, 1), "windows_s": round(t2 - t1, 1), "train_s": round(t3 - t2, 1),
                   "total_s": round(t3 - t0, 1), "windows": int(len(samples))}


def cmd_train_default(a) -> int:
    from .models import save_model
    from .paths import default_model_path

    out = a.out or default_model_path()
    model, t = train_default(a.data_root, a.data, a.corpus, a.jobs, progress=sys.stderr.isatty(),
                             settings_overrides=a.set, config=a.config)
    model.meta["command"] = " ".join(["driving-intention"] + sys.argv[1:])
    save_model(model, out)
    fit = model.meta.get("decision_fit", {})
    print(f"trained {model.meta['name']} on {t['windows']} windows in {t['total_s']:.1f} s (corpus {t['corpus_s']:.1f} s, "
          f"windows {t['windows_s']:.1f} s, HMMs + decision {t['train_s']:.1f} s); its speed-reading part on "
          f"{fit.get('context_windows', t['windows'])} real windows")
    print(f"wrote {out}  ({model.model_id()})")
    return 0
