"""Small trained models and synthetic windows for the unit tests (real hmmlearn training)."""
from __future__ import annotations

import functools

import numpy as np

from driving_intention.features import columns
from driving_intention.models.train import TrainSettings, train
from driving_intention.samples import KEEP, LEFT, RIGHT, SampleSet


def synthetic_samples(n_per_class=40, seed=0, feature_set="target.v1") -> SampleSet:
    """Windows whose lateral offset drifts left / right / stays, with noise."""
    rng = np.random.default_rng(seed)
    F = len(columns(feature_set))
    X, y, h = [], [], []
    for c, drift in ((LEFT, -0.25), (RIGHT, 0.25), (KEEP, 0.0)):
        for i in range(n_per_class if c != KEEP else 3 * n_per_class):
            w = rng.normal(0, 1, (9, F))
            w[:, 0] = 15 + rng.normal(0, 1)
            w[:, 1] = rng.normal(0, 0.02, 9) - drift * 0.05
            w[:, 2] = 1.8 + np.cumsum(np.full(9, drift)) + rng.normal(0, 0.1, 9)
            w[:, 3] = 3.66 - w[:, 2]
            X.append(w)
            y.append(c)
            h.append(np.nan if c == KEEP else float(rng.integers(0, 7)) * 0.5)
    n = len(y)
    groups = np.array([f"g{i % 10}" for i in range(n)], dtype=object)
    return SampleSet(np.array(X), np.array(y), np.array(h), groups, groups.copy(), groups.copy(),
                     np.zeros(n), np.array(["1"] * n, dtype=object), np.ones(n, bool), np.ones(n, bool),
                     feature_set, columns(feature_set))


@functools.lru_cache(maxsize=None)
def small_model(kind="continuous", Q=3, M=2, K=8, seed=0):
    s = TrainSettings(kind=kind, states=Q, mixtures=M, codebook=K, n_iter=8, seed=seed, n_jobs=1, name=f"test-{kind}")
    return train(synthetic_samples(seed=seed), s)


def context_settings(**kw) -> TrainSettings:
    """Small, fast training settings of a logistic decision that reads v (+ one MLP member)."""
    base = dict(kind="continuous", states=2, mixtures=1, columns=["theta", "d1", "d2"], decision="logistic",
                suffix_steps=[9, 1], decision_C=1.0, lc_weight=1.0, decision_context=["v"], decision_mlp=1,
                decision_mlp_hidden=8, n_iter=5, n_jobs=1, seed=0)
    base.update(kw)
    return TrainSettings(**base).validate()


def real_and_simulated():
    """(real, simulated, both): synthetic windows, the 'simulated' part 12 m/s faster, marked as such."""
    real = synthetic_samples(n_per_class=30, seed=3)
    sim = synthetic_samples(n_per_class=30, seed=4)
    sim.X[:, :, 0] += 12.0
    sim.group = np.array([f"sim:{g}" for g in sim.group], dtype=object)
    sim.simulated = np.ones(len(sim), dtype=bool)
    return real, sim, SampleSet.concat([real, sim])
