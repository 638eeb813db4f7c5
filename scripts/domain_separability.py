#!/usr/bin/env python3
"""Can the decision tell real from simulated windows? (issue 17, stop 16)

If the windows of the simulated corpus at NGSIM speeds could be told from real ones on the decision's
own features (the HMM evidence and v, as the bundled default computes them), a gate could send the
simulated-looking ones to the fallback. This fits two classifiers (a logistic regression and a 64-unit
MLP, scikit-learn) on half of the windows inside the default's v range -- the shared CSV set (real) and
20,000 windows of the training corpus (simulated) -- and prints on the other half how many real windows
are called real and simulated ones simulated, and on the unseen corpus (.cache/corpus_test) how many
are called simulated.

    .venv/bin/python scripts/domain_separability.py   (after scripts/cross_domain.sh built the corpora)
"""
from __future__ import annotations

import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.linear_model import LogisticRegression
    from sklearn.neural_network import MLPClassifier
    from sklearn.preprocessing import StandardScaler

    from driving_intention.cli import load_samples
    from driving_intention.models import decision as dec
    from driving_intention.models import load_model
    from driving_intention.models.scorer import Scorer

    data = ROOT.parent / "shared" / "data" / "ngsim_us101_vehicles"
    train, test = ROOT / ".cache" / "corpus_train", ROOT / ".cache" / "corpus_test"
    for p in (data, train, test):
        if not p.exists():
            print(f"missing {p} (the shared data; the corpora: scripts/cross_domain.sh)", file=sys.stderr)
            return 2
    m = load_model(ROOT / "config" / "models" / "default.npz")
    sc = Scorer(m)

    def features(folder, cap=None):
        S, _ = load_samples([folder], m.feature_set, progress=False, max_windows=cap)
        X = S.X
        N, T, F = X.shape
        logb = sc.log_emissions(X.reshape(-1, F)).reshape(N, T, sc.C, sc.Q)
        ok = np.all(np.isfinite(logb), axis=(2, 3))
        f = dec.features(m, sc.suffix_loglik(logb, ok, dec.suffix_steps(m, T)), dec.context_features(m, X, ok))
        f = f[dec.context_inside(m, f)]
        return f[np.all(np.isfinite(f), axis=1)], N

    fr, nr = features(data)
    fs, ns = features(train, 20000)
    ft, nt = features(test)
    print(f"windows inside the v range: real {len(fr)} of {nr}, training corpus {len(fs)} of {ns}, "
          f"unseen corpus {len(ft)} of {nt}")
    X = np.r_[fr, fs]
    y = np.r_[np.ones(len(fr)), np.zeros(len(fs))]
    half = np.random.default_rng(0).random(len(y)) < 0.5
    z = StandardScaler().fit(X[half])
    for name, clf in (("logistic regression", LogisticRegression(max_iter=3000)),
                      ("MLP (64 ReLU units)", MLPClassifier((64,), alpha=0.1, max_iter=500, random_state=0))):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            clf.fit(z.transform(X[half]), y[half])
        p = clf.predict_proba(z.transform(X[~half]))[:, 1]
        yt = y[~half]
        pt = clf.predict_proba(z.transform(ft))[:, 1]
        print(f"{name}: held-out real called real {np.mean(p[yt == 1] > 0.5):.3f}, simulated called simulated "
              f"{np.mean(p[yt == 0] <= 0.5):.3f}; unseen roads called simulated {np.mean(pt <= 0.5):.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
