"""Training settings (YAML) and the training driver: samples -> IntentionModel.

Settings file (config/train/*.yaml), all keys optional::

    name: continuous-default      # recorded in the model file
    kind: continuous              # continuous (GMM-HMM) | discrete (K-means + categorical HMM)
    feature_set: target           # target | surround | full (see features.py) or a full name
    columns: null                 # optional subset of the feature set's columns
    states: 4                     # Q, hidden states per intention HMM
    mixtures: 2                   # M, Gaussians per state (continuous)
    codebook: 32                  # K, K-means codes (discrete)
    n_iter: 20                    # Baum-Welch iterations at most
    tol: 0.001                    # ... or until the log-likelihood gain is below this
    var_floor: 0.01               # variance floor in standardised units (continuous)
    emission_smoothing: 0.001     # pseudo-count per code (discrete)
    keep_max: 2500                # keep windows used for training at most (random subset)
    priors: empirical             # empirical (per-horizon class frequencies) | uniform
    topology_mask: false          # zero the probability of a change towards a missing lane
    bands: null                   # null: one HMM per intention (the paper); else a list of lists of
                                  # prediction times, one left and one right HMM per band
    min_band_windows: 12          # a band with fewer training windows is merged into its neighbour
    decision: bayes               # bayes (softmax of ll + log-prior) | logistic (models/decision.py)
    suffix_steps: [9, 3, 1]       # logistic: window suffixes whose log-likelihoods it reads
    decision_context: []          # logistic: feature columns it also reads directly, every step
    decision_context_relative: false  # ... relative to their window mean (the profile, not the level)
    decision_context_range: null  # logistic with context: two quantiles [a, b] (e.g. [0, 0.995]); the decision
                                  # reads its context only for windows whose every context value lies within the
                                  # a .. b quantiles of its training values; other windows get the *fallback*: a
                                  # logistic regression over the HMM evidence alone, trained on all windows
    decision_context_real: false  # the context part (regression + MLPs) trains on real windows only; the
                                  # simulated ones train the fallback (needs decision_context_range)
    decision_context_sim_in_range: false  # with decision_context_real: the simulated windows whose context lies
                                  # within the (real) range train the context part too (at sim_weight), as
                                  # it decides them at run time
    decision_context_sim_max_h: null  # ... but only the simulated lane-change windows up to this prediction time
                                  # [s] (null = all): a simulator's lane changes may show nothing seconds ahead
    decision_mlp: 0               # logistic: MLP members averaged with the regression (0 = none)
    decision_mlp_hidden: 64       # ... hidden ReLU units of each
    decision_mlp_alpha: 0.1       # ... their L2 penalty
    decision_C: 1.0               # logistic: inverse L2 strength, or auto (grouped inner CV)
    lc_weight: per_horizon        # logistic: weight of a lane-change window (per_horizon = 1/7)
    after_change_keep: false      # also train on the after-change windows (EVALUATION.md) as keep
    sim_weight: 1.0               # logistic: factor on the weight of every window from a simulated data
                                  # folder (SampleSet.simulated) in the decision's fit (regression and MLPs)
    sim_lc_weight: null           # logistic: lc_weight of the simulated lane-change windows (null = lc_weight)
    sim_hmm_share: 1.0            # share of the simulated windows of each HMM component the HMMs train on
                                  # (a seeded random subset; 0 = real windows only; hmmlearn has no weights)
    seed: 0
    n_jobs: 2                     # processes fitting the three HMMs
    smooth_s: 0.5                 # state smoothing of the windows (windows.py)
    region: {l1: 4.0, l2: 6.0, l3: 1.0, l4: 1.5, range_m: 60.0}
    noise_levels: []              # error levels (estimation.error_model.LEVELS names, e.g. white0.3, drift1.0, or
                                  # mappings of ErrorModel fields) whose re-observed windows are trained on too:
                                  # every training scene's windows once more per level, the labels from the clean
                                  # data; the model records the levels and the noise its windows showed
    noise_seed: 1000              # the re-observations' seed (level i: noise_seed + i)
    clean_windows: true           # train on the data's own (clean) windows too; false: on the noise copies only

Standardisation, codebook and HMMs are fitted on the given (training) samples only.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..features import RegionParams, columns as feature_columns, resolve_feature_set
from ..samples import HORIZONS_S, KEEP, LABELS, SampleSet
from . import continuous, discrete
from .decision import is_quantile_pair
from .input_ranges import read_columns, training_ranges
from .model import IntentionModel, ModelError


class SettingsError(ValueError):
    pass


@dataclass
class TrainSettings:
    name: str = ""
    kind: str = "continuous"
    feature_set: str = "target"
    columns: list | None = None
    states: int = 4
    mixtures: int = 2
    codebook: int = 32
    n_iter: int = 20
    tol: float = 1e-3
    var_floor: float = 1e-2
    emission_smoothing: float = 1e-3
    keep_max: int = 2500
    priors: str = "empirical"
    topology_mask: bool = False
    bands: list | None = None
    min_band_windows: int = 12
    decision: str = "bayes"
    suffix_steps: list = field(default_factory=lambda: [9, 3, 1])
    decision_context: list = field(default_factory=list)
    decision_context_relative: bool = False
    decision_context_range: object = None
    decision_context_real: bool = False
    decision_context_sim_in_range: bool = False
    decision_context_sim_max_h: object = None
    decision_mlp: int = 0
    decision_mlp_hidden: int = 64
    decision_mlp_alpha: float = 0.1
    decision_C: object = 1.0
    lc_weight: object = "per_horizon"
    after_change_keep: bool = False
    sim_weight: float = 1.0
    sim_lc_weight: object = None
    sim_hmm_share: float = 1.0
    seed: int = 0
    n_jobs: int = 2
    smooth_s: float = 0.5
    region: dict = field(default_factory=dict)
    noise_levels: list = field(default_factory=list)
    noise_seed: int = 1000
    clean_windows: bool = True

    @classmethod
    def from_dict(cls, d: dict | None, source: str = "settings") -> "TrainSettings":
        d = dict(d or {})
        if "model" in d and isinstance(d["model"], dict) and len(d) == 1:
            d = dict(d["model"])
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise SettingsError(f"{source}: unknown setting(s) {unknown}; known: {sorted(names)}")
        s = cls(**d)
        return s.validate(source)

    @classmethod
    def load(cls, path: str | Path) -> "TrainSettings":
        import yaml
        path = Path(path)
        if not path.is_file():
            raise SettingsError(f"settings file not found: {path}")
        try:
            d = yaml.safe_load(path.read_text())
        except yaml.YAMLError as exc:
            raise SettingsError(f"{path}: not valid YAML ({exc})") from None
        if d is not None and not isinstance(d, dict):
            raise SettingsError(f"{path}: expected a mapping of settings")
        return cls.from_dict(d, str(path))

    def validate(self, source: str = "settings") -> "TrainSettings":
        def need(cond, msg):
            if not cond:
                raise SettingsError(f"{source}: {msg}")
        need(self.kind in ("continuous", "discrete"), f"kind must be continuous or discrete, got {self.kind!r}")
        try:
            self.feature_set = resolve_feature_set(str(self.feature_set))
        except ValueError as exc:
            raise SettingsError(f"{source}: {exc}") from None
        for k in ("states", "mixtures", "codebook", "n_iter", "keep_max", "n_jobs"):
            v = getattr(self, k)
            need(isinstance(v, int) and not isinstance(v, bool) and v >= 1, f"{k} must be a positive integer, got {v!r}")
        for k in ("tol", "var_floor", "emission_smoothing"):
            v = getattr(self, k)
            need(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0, f"{k} must be a positive number, got {v!r}")
        need(isinstance(self.smooth_s, (int, float)) and self.smooth_s >= 0, "smooth_s must be >= 0")
        need(self.priors in ("empirical", "uniform"), f"priors must be empirical or uniform, got {self.priors!r}")
        need(isinstance(self.topology_mask, bool), "topology_mask must be true or false")
        need(isinstance(self.after_change_keep, bool), "after_change_keep must be true or false")
        need(self.decision in ("bayes", "logistic"), f"decision must be bayes or logistic, got {self.decision!r}")
        if self.bands is not None:
            ok = isinstance(self.bands, list) and self.bands and all(
                isinstance(b, list) and b and all(isinstance(h, (int, float)) and any(abs(h - H) < 1e-9 for H in HORIZONS_S)
                                                  for h in b) for b in self.bands)
            need(ok, f"bands must be null or a list of non-empty lists of prediction times from {list(HORIZONS_S)}")
            flat = [round(float(h), 1) for b in self.bands for h in b]
            need(len(flat) == len(set(flat)), "bands must not repeat a prediction time")
        need(isinstance(self.min_band_windows, int) and self.min_band_windows >= 2, "min_band_windows must be >= 2")
        need(isinstance(self.suffix_steps, list) and self.suffix_steps
             and all(isinstance(k, int) and not isinstance(k, bool) and 1 <= k <= 9 for k in self.suffix_steps),
             "suffix_steps must be a non-empty list of step counts in 1..9")
        need(self.decision_C == "auto" or (isinstance(self.decision_C, (int, float)) and not isinstance(self.decision_C, bool)
                                           and self.decision_C > 0), "decision_C must be auto or a positive number")
        need(self.lc_weight == "per_horizon" or (isinstance(self.lc_weight, (int, float))
                                                and not isinstance(self.lc_weight, bool) and self.lc_weight > 0),
             "lc_weight must be per_horizon or a positive number")
        need(isinstance(self.sim_weight, (int, float)) and not isinstance(self.sim_weight, bool) and self.sim_weight > 0,
             f"sim_weight must be a positive number, got {self.sim_weight!r}")
        need(self.sim_weight == 1.0 or self.decision == "logistic", "sim_weight needs decision: logistic")
        need(self.sim_lc_weight is None or self.sim_lc_weight == "per_horizon"
             or (isinstance(self.sim_lc_weight, (int, float)) and not isinstance(self.sim_lc_weight, bool)
                 and self.sim_lc_weight > 0), "sim_lc_weight must be null, per_horizon or a positive number")
        need(self.sim_lc_weight is None or self.decision == "logistic", "sim_lc_weight needs decision: logistic")
        need(isinstance(self.sim_hmm_share, (int, float)) and not isinstance(self.sim_hmm_share, bool)
             and 0 <= self.sim_hmm_share <= 1, f"sim_hmm_share must be a number in 0..1, got {self.sim_hmm_share!r}")
        need(isinstance(self.seed, int), "seed must be an integer")
        need(isinstance(self.noise_seed, int) and not isinstance(self.noise_seed, bool), "noise_seed must be an integer")
        need(isinstance(self.noise_levels, list), "noise_levels must be a list of error levels")
        need(isinstance(self.clean_windows, bool), "clean_windows must be true or false")
        need(self.clean_windows or self.noise_levels, "clean_windows: false needs noise_levels (something to train on)")
        try:
            self.error_models()
        except ValueError as exc:
            raise SettingsError(f"{source}: noise_levels: {exc}") from None
        cols = feature_columns(self.feature_set)
        if self.columns is not None:
            need(isinstance(self.columns, list) and self.columns, "columns must be a non-empty list or null")
            bad = [c for c in self.columns if c not in cols]
            need(not bad, f"columns {bad} are not in {self.feature_set} ({', '.join(cols)})")
        need(isinstance(self.decision_context, list) and all(c in cols for c in self.decision_context)
             and len(set(self.decision_context)) == len(self.decision_context),
             f"decision_context must be a list of distinct columns of {self.feature_set} ({', '.join(cols)})")
        need(not self.decision_context or self.decision == "logistic", "decision_context needs decision: logistic")
        need(isinstance(self.decision_context_relative, bool), "decision_context_relative must be true or false")
        q = self.decision_context_range
        need(q is None or is_quantile_pair(q),
             f"decision_context_range must be null or two quantiles [a, b], 0 <= a < b <= 1, got {q!r}")
        need(q is None or self.decision_context, "decision_context_range needs decision_context")
        need(isinstance(self.decision_context_real, bool), "decision_context_real must be true or false")
        need(not self.decision_context_real or q is not None,
             "decision_context_real needs decision_context_range (the simulated windows train the fallback)")
        need(isinstance(self.decision_context_sim_in_range, bool), "decision_context_sim_in_range must be true or false")
        need(not self.decision_context_sim_in_range or self.decision_context_real,
             "decision_context_sim_in_range needs decision_context_real (the range comes from the real windows)")
        h = self.decision_context_sim_max_h
        need(h is None or (isinstance(h, (int, float)) and not isinstance(h, bool) and math.isfinite(h) and h >= 0),
             f"decision_context_sim_max_h must be null or a prediction time >= 0 [s], got {h!r}")
        need(h is None or self.decision_context_sim_in_range, "decision_context_sim_max_h needs decision_context_sim_in_range")
        for k, lo, hi in (("decision_mlp", 0, 16), ("decision_mlp_hidden", 1, 1024)):
            v = getattr(self, k)
            need(isinstance(v, int) and not isinstance(v, bool) and lo <= v <= hi, f"{k} must be an integer in {lo}..{hi}, got {v!r}")
        need(isinstance(self.decision_mlp_alpha, (int, float)) and not isinstance(self.decision_mlp_alpha, bool)
             and self.decision_mlp_alpha >= 0, f"decision_mlp_alpha must be >= 0, got {self.decision_mlp_alpha!r}")
        need(not self.decision_mlp or self.decision == "logistic", "decision_mlp needs decision: logistic")
        need(isinstance(self.region, dict), "region must be a mapping")
        try:
            self.region_params().validate()
        except (TypeError, ValueError) as exc:
            raise SettingsError(f"{source}: region: {exc}") from None
        return self

    def region_params(self) -> RegionParams:
        return RegionParams(**self.region)

    def error_models(self) -> list:
        """The noise_levels as estimation.ErrorModel objects (in order; level i re-observed with seed noise_seed + i)."""
        from ..estimation.error_model import level
        return [level(v) for v in self.noise_levels]

    def column_index(self) -> np.ndarray:
        cols = feature_columns(self.feature_set)
        if self.columns is None:
            return np.arange(len(cols))
        return np.array([cols.index(c) for c in self.columns])

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def label(self) -> str:
        if self.kind == "continuous":
            return f"GMM-HMM Q={self.states} M={self.mixtures} [{self.feature_set}]"
        return f"discrete HMM K={self.codebook} Q={self.states} [{self.feature_set}]"


def empirical_log_prior(samples: SampleSet) -> np.ndarray:
    """Class frequencies of an evaluation set at one horizon, averaged over the horizons."""
    n_keep = float(np.sum(samples.y == KEEP))
    ps = []
    for h in HORIZONS_S:
        sel = np.isclose(samples.h, h)
        nl, nr = float(np.sum(sel & (samples.y == 0))), float(np.sum(sel & (samples.y == 1)))
        tot = nl + nr + n_keep
        if tot > 0:
            ps.append([nl / tot, nr / tot, n_keep / tot])
    p = np.mean(ps, axis=0) if ps else np.full(3, 1 / 3)
    p = np.maximum(p, 1e-4)
    return np.log(p / p.sum())


def components(samples: SampleSet, s: TrainSettings) -> list[tuple[int, list | None]]:
    """(intention, band of prediction times or None) of every HMM component, keep last."""
    if s.bands is None:
        return [(0, None), (1, None), (2, None)]
    out = []
    bands = [sorted(round(float(h), 1) for h in b) for b in s.bands]
    hs = np.round(samples.h, 1)
    # the windows the HMMs will see: a simulated one counts sim_hmm_share (train draws that share of them)
    seen = np.ones(len(samples))
    if s.sim_hmm_share < 1.0 and samples.simulated is not None:
        seen = np.where(samples.simulated, float(s.sim_hmm_share), 1.0)
    for c in (0, 1):
        count = lambda b: float(np.sum(seen[(samples.y == c) & np.isin(hs, b)]))  # noqa: E731
        merged: list[list[float]] = []
        pending: list[float] = []
        for b in bands:
            pending = pending + b
            if count(pending) >= s.min_band_windows:
                merged.append(pending)
                pending = []
        if pending:                       # a small tail joins the last band
            if merged:
                merged[-1] = merged[-1] + pending
            else:
                merged.append(pending)
        out += [(c, b) for b in merged]
    return out + [(2, None)]


def fit_logistic_decision(model: IntentionModel, samples: SampleSet, s: TrainSettings) -> None:
    """Fit the logistic decision on the suffix log-likelihoods of all training windows (with
    ``decision_context_range``: the context part on its windows, the fallback on all of them)."""
    from . import decision as dec
    from .scorer import Scorer

    X = samples.X
    N, T, F = X.shape
    model.decision = {"type": "logistic", "topology_mask": bool(s.topology_mask),
                      "suffix_steps": [int(k) for k in s.suffix_steps]}
    model.decision_arrays = {}
    gated = s.decision_context_range is not None
    # the windows the context part trains on: all, or (decision_context_real) the real ones
    head = None
    if gated and s.decision_context_real and samples.simulated is not None and np.any(samples.simulated):
        head = ~np.asarray(samples.simulated, dtype=bool)
        if not head.any():
            raise ModelError("decision_context_real: no real training windows")
    if s.decision_context:
        names = feature_columns(s.feature_set)
        cols = [names.index(c) for c in s.decision_context]
        model.decision.update({"context_columns": cols, "context_names": list(s.decision_context),
                               "context_steps": int(T)})
        if s.decision_context_relative:
            model.decision["context_relative"] = True
        Xh = X if head is None else X[head]
        ok = np.all(np.isfinite(Xh[:, :, cols]), axis=2)
        vals = dec.context_values(model.decision, Xh, ok)[ok]
        if vals.shape[0] < 2:
            raise ModelError("no finite training values of the decision's context columns")
        sd = vals.std(axis=0)
        model.decision_arrays = {"ctx_mean": vals.mean(axis=0), "ctx_scale": np.where(sd > 1e-6, sd, 1.0)}
        if gated:
            qa, qb = (float(x) for x in s.decision_context_range)
            model.decision["context_range"] = [qa, qb]
            model.decision_arrays.update({"ctx_lo": np.quantile(vals, qa, axis=0),
                                          "ctx_hi": np.quantile(vals, qb, axis=0)})
    sc = Scorer(model)
    feats = []
    for a in range(0, N, 4096):
        b = min(N, a + 4096)
        logb = sc.log_emissions(X[a:b].reshape(-1, F)).reshape(b - a, T, sc.C, sc.Q)
        ok = np.all(np.isfinite(logb), axis=(2, 3))
        ctx = dec.context_features(model, X[a:b], ok)
        feats.append(dec.features(model, sc.suffix_loglik(logb, ok, dec.suffix_steps(model, T)), ctx))
    f = np.concatenate(feats)
    n_h = len(HORIZONS_S)
    w_lc = 1.0 / n_h if s.lc_weight == "per_horizon" else float(s.lc_weight)
    weight = np.where(samples.y == KEEP, 1.0, w_lc)
    w_lc_sim = w_lc if s.sim_lc_weight is None else 1.0 / n_h if s.sim_lc_weight == "per_horizon" \
        else float(s.sim_lc_weight)
    if samples.simulated is not None and (s.sim_weight != 1.0 or s.sim_lc_weight is not None):
        # simulated windows: their own lane-change weight, and all of them count sim_weight times
        sim = np.asarray(samples.simulated, dtype=bool)
        weight = np.where(sim, np.where(samples.y == KEEP, 1.0, w_lc_sim) * float(s.sim_weight), weight)
    fit = model.meta.setdefault("decision_fit", {})
    fit.update({"lc_weight": float(w_lc), "sim_weight": float(s.sim_weight), "sim_lc_weight": float(w_lc_sim)})
    if gated:
        # the fallback first, on every window: the evidence alone (the context columns come last in f)
        n_ev = dec.n_evidence(model)
        fb_W, fb_b, fb_C, fb_scores = _fit_regression(f[:, :n_ev], samples, weight, s.decision_C)
        model.decision_arrays.update({"fb_W": fb_W, "fb_b": fb_b})
        fit["fallback"] = {"C": fb_C, **({"C_scores": fb_scores} if fb_scores else {}), "windows": int(N)}
        if head is not None:
            if s.decision_context_sim_in_range:
                # the simulated windows the context part decides at run time: inside the real range
                sim_in = dec.context_inside(model, f)
                if s.decision_context_sim_max_h is not None:     # lane changes far ahead: left out
                    far = (samples.y != KEEP) & ~(samples.h <= float(s.decision_context_sim_max_h) + 1e-9)
                    sim_in = sim_in & ~far
                head = head | sim_in
            f, samples, weight = f[head], samples.subset(head), weight[head]
        fit["context_windows"] = int(len(samples))
    W, b, C, scores, (mu, sd, fz) = _fit_regression(f, samples, weight, s.decision_C, keep_z=True)
    if scores:
        fit["C_scores"] = scores
    fit["C"] = C
    model.decision_arrays.update({"W": W, "b": b})
    if s.decision_mlp:
        fit_mlp_members(model, fz, mu, sd, samples.y, weight, s)
    model.validate()


def _fit_regression(f: np.ndarray, samples: SampleSet, weight: np.ndarray, C, keep_z: bool = False):
    """Multinomial logistic regression of the windows' labels on the features f (N, D), C given or
    chosen (auto). Fitted on standardised features (conditioning; C means the same for every model),
    the scaling folded into W and b so that the runtime applies W f + b to the raw features.
    Returns W (3, D), b (3,), C, the inner-CV scores of C (auto) or None (+ (mu, sd, fz) with keep_z)."""
    from sklearn.linear_model import LogisticRegression

    mu = f.mean(axis=0)
    sd = f.std(axis=0)
    sd = np.where(sd > 1e-9, sd, 1.0)
    fz = (f - mu) / sd
    scores = None
    if C == "auto":
        C, scores = choose_C(fz, samples, weight)
    lr = LogisticRegression(C=C, max_iter=5000).fit(fz, samples.y, sample_weight=weight)
    Ws = np.zeros((3, f.shape[1]))
    bs = np.full(3, -30.0)
    Ws[lr.classes_] = lr.coef_ if len(lr.classes_) > 2 else np.vstack([-lr.coef_, lr.coef_])
    bs[lr.classes_] = lr.intercept_ if len(lr.classes_) > 2 else np.r_[-lr.intercept_, lr.intercept_]
    W = Ws / sd[None, :]
    b = bs - W @ mu
    out = (W, b, float(C), scores)
    return out + ((mu, sd, fz),) if keep_z else out


def fit_mlp_members(model: IntentionModel, fz, mu, sd, y, weight, s: TrainSettings) -> list:
    """The decision's MLP members (scikit-learn MLPClassifier, one ReLU layer, seeds seed + i) on the
    standardised decision features; their weights become plain arrays for the numpy runtime.
    Returns the fitted scikit-learn models (for the test that the runtime equals them)."""
    import warnings

    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPClassifier

    n, H, D = s.decision_mlp, s.decision_mlp_hidden, fz.shape[1]
    W1, b1 = np.zeros((n, H, D)), np.zeros((n, H))
    W2, b2 = np.zeros((n, 3, H)), np.full((n, 3), -30.0)
    iters, fitted = [], []
    for i in range(n):
        m = MLPClassifier(hidden_layer_sizes=(H,), activation="relu", alpha=float(s.decision_mlp_alpha),
                          max_iter=800, random_state=s.seed + i)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            m.fit(fz, y, sample_weight=weight)
        W1[i], b1[i] = m.coefs_[0].T, m.intercepts_[0]
        cls = np.asarray(m.classes_, dtype=np.int64)
        if cls.size > 2:
            W2[i, cls], b2[i, cls] = m.coefs_[1].T, m.intercepts_[1]
        else:                              # two classes: one logistic output for classes_[1]
            W2[i, cls[1]], b2[i, cls[1]] = m.coefs_[1][:, 0], m.intercepts_[1][0]
            b2[i, cls[0]] = 0.0
        iters.append(int(m.n_iter_))
        fitted.append(m)
    model.decision["mlp_members"] = int(n)
    model.decision_arrays.update({"mlp_in_mean": np.asarray(mu, float), "mlp_in_scale": np.asarray(sd, float),
                                  "mlp_W1": W1, "mlp_b1": b1, "mlp_W2": W2, "mlp_b2": b2})
    model.meta.setdefault("decision_fit", {}).update({"mlp_members": int(n), "mlp_hidden": int(H),
                                                      "mlp_alpha": float(s.decision_mlp_alpha),
                                                      "mlp_iterations": iters})
    return fitted


C_GRID = (0.1, 1.0, 10.0, 100.0, 1000.0)


def choose_C(fz: np.ndarray, samples: SampleSet, weight: np.ndarray, folds: int = 3) -> tuple[float, dict]:
    """The decision's regularisation by grouped inner cross-validation on the training windows:
    the largest C of C_GRID whose weighted log-loss of the out-of-fold probabilities is within 1 %
    of the lowest (log-loss, not macro-F1: with few lane changes per fold it is far less noisy)."""
    from sklearn.linear_model import LogisticRegression

    from ..samples import fold_of

    fold = np.array([fold_of(f"inner:{g}", folds) for g in samples.group])
    scores = {}
    for C in C_GRID:
        oof = np.full((len(samples), 3), np.nan)
        for k in range(folds):
            te = fold == k
            tr = ~te
            if not te.any() or len(set(samples.y[tr].tolist())) < 3:
                continue
            lr = LogisticRegression(C=C, max_iter=5000).fit(fz[tr], samples.y[tr], sample_weight=weight[tr])
            p = np.full((int(te.sum()), 3), 1e-12)
            p[:, lr.classes_] = lr.predict_proba(fz[te])
            oof[te] = p
        ok = np.all(np.isfinite(oof), axis=1)
        if not ok.any():
            scores[str(C)] = float("nan")
            continue
        ll = -np.log(np.maximum(oof[ok, :][np.arange(int(ok.sum())), samples.y[ok]], 1e-12))
        scores[str(C)] = float(np.sum(weight[ok] * ll) / np.sum(weight[ok]))
    finite = [c for c in C_GRID if np.isfinite(scores[str(c)])]
    if not finite:
        return 1.0, scores
    lowest = min(scores[str(c)] for c in finite)
    # the weakest regularisation whose log-loss is within 1 % of the best: log-loss is flat in C on
    # large sets, and there the sharper fit separates the early lane changes better
    best = max(c for c in finite if scores[str(c)] <= lowest * 1.01)
    return float(best), scores


def _fit_one(args):
    kind, data, s = args
    if kind == "continuous":
        return continuous.fit(data, s.states, s.mixtures, s.n_iter, s.tol, s.var_floor, s.seed)
    return discrete.fit(data, s.codebook_size, s.states, s.n_iter, s.tol, s.emission_smoothing, s.seed)


def train(samples: SampleSet, settings: TrainSettings, progress: bool = False, data_desc=None) -> IntentionModel:
    s = settings.validate()
    if resolve_feature_set(samples.feature_set) != s.feature_set:
        raise SettingsError(f"samples carry feature set {samples.feature_set}, settings ask for {s.feature_set}")
    t0 = time.time()
    ci = s.column_index()
    X = samples.X[:, :, ci]
    rng = np.random.default_rng(s.seed)
    sim = samples.simulated if samples.simulated is not None else np.zeros(len(samples), dtype=bool)
    sim_rng = np.random.default_rng([s.seed, 17])          # its own stream: sim_hmm_share 1 draws nothing
    comps = components(samples, s)
    per_comp = []
    for c, band in comps:
        idx = np.flatnonzero(samples.y == c)
        if band is not None:
            idx = idx[np.isin(np.round(samples.h[idx], 1), np.round(band, 1))]
        if s.sim_hmm_share < 1.0 and sim[idx].any():       # only this share of the simulated windows
            si = idx[sim[idx]]
            keep_sim = np.sort(sim_rng.choice(si, int(round(s.sim_hmm_share * si.size)), replace=False))
            idx = np.sort(np.concatenate([idx[~sim[idx]], keep_sim]))
        if c == KEEP and idx.size > s.keep_max:
            idx = np.sort(rng.choice(idx, s.keep_max, replace=False))
        if idx.size < 2:
            raise ModelError(f"not enough {LABELS[c]} windows to train on ({idx.size})")
        per_comp.append(idx)
    rows = np.concatenate([X[idx] for idx in per_comp]).reshape(-1, X.shape[2])
    if not np.all(np.isfinite(rows)):
        raise ModelError("training windows contain non-finite feature values")
    mean = rows.mean(axis=0)
    scale = rows.std(axis=0)
    scale = np.where(scale > 1e-6, scale, 1.0)
    Z = [(X[idx] - mean) / scale for idx in per_comp]
    fit_settings = dataclasses.replace(s)
    codebook = None
    if s.kind == "discrete":
        codebook = discrete.fit_codebook(np.concatenate([z.reshape(-1, z.shape[2]) for z in Z]), s.codebook, s.seed)
        fit_settings.codebook_size = codebook.shape[0]
        data = [discrete.assign(z.reshape(-1, z.shape[2]), codebook).reshape(z.shape[:2]) for z in Z]
    else:
        data = Z
    jobs = [(s.kind, d, fit_settings) for d in data]
    results = _run(jobs, s.n_jobs, progress, s.label())
    model = IntentionModel(
        kind=s.kind, feature_set=s.feature_set, column_index=ci, mean=mean, scale=scale,
        startprob=np.stack([r["startprob"] for r in results]),
        transmat=np.stack([r["transmat"] for r in results]),
        component_class=np.array([c for c, _ in comps], dtype=np.int64),
        decision={"type": "bayes", "topology_mask": bool(s.topology_mask)},
        log_prior=empirical_log_prior(samples) if s.priors == "empirical" else np.full(3, -np.log(3)),
    )
    if s.kind == "continuous":
        model.weights = np.stack([r["weights"] for r in results])
        model.means = np.stack([r["means"] for r in results])
        model.covars = np.stack([r["covars"] for r in results])
    else:
        model.codebook = codebook
        model.emissionprob = np.stack([r["emissionprob"] for r in results])
    model.validate()
    if s.decision == "logistic":
        fit_logistic_decision(model, samples, s)
    import hmmlearn
    import sklearn
    model.meta = {**model.meta,
        "name": s.name or s.label(),
        "settings": s.to_dict(),
        "training": {
            "data": data_desc or [],
            "components": [{"class": LABELS[c], "horizons_s": band, "windows": int(idx.size)}
                           for (c, band), idx in zip(comps, per_comp)],
            "windows": {LABELS[c]: int(sum(idx.size for (cc, _), idx in zip(comps, per_comp) if cc == c))
                        for c in range(3)},
            "windows_available": {LABELS[c]: int(np.sum(samples.y == c)) for c in range(3)},
            **({"windows_simulated": {"hmm": {LABELS[c]: int(sum(int(sim[idx].sum()) for (cc, _), idx in
                                                                zip(comps, per_comp) if cc == c)) for c in range(3)},
                                      "available": {LABELS[c]: int(np.sum(sim & (samples.y == c))) for c in range(3)}}}
               if sim.any() else {}),
            "groups": int(len(set(samples.group.tolist()))),
            "em_iterations": [r["n_iter_run"] for r in results],
            "converged": [r["converged"] for r in results],
            "seconds": round(time.time() - t0, 2),
            "hmmlearn": hmmlearn.__version__, "scikit-learn": sklearn.__version__,
        },
        # what the training inputs covered: the node warns when live input leaves it
        "input_ranges": training_ranges(samples.X, s.feature_set, read_columns(model), data_desc),
        # the position errors it was trained for: the node reports the feed's beside them and warns beyond them
        "noise": noise_record(samples, s),
    }
    return model.validate()


NOISE_PCT = (1.0, 99.0)


def noise_record(samples: SampleSet, s: TrainSettings) -> dict:
    """``meta["noise"]``: the error levels trained on (``levels``, ErrorModel fields; ``clean``: the clean data too) and
    the estimated white / drifting position error of the training windows at their last step (estimation/noise.py):
    their NOISE_PCT percentiles, ``white`` and ``drift`` [m]."""
    out = {"levels": [m.to_dict() for m in s.error_models()], "clean": bool(s.clean_windows), "pct": list(NOISE_PCT),
           "white": None, "drift": None,
           "windows": len(samples)}
    if samples.noise is not None:
        for j, name in enumerate(("white", "drift")):
            v = np.asarray(samples.noise, dtype=np.float64)[:, j]
            v = v[np.isfinite(v)]
            if v.size:
                out[name] = [float(np.percentile(v, NOISE_PCT[0])), float(np.percentile(v, NOISE_PCT[1]))]
    return out


def _run(jobs, n_jobs, progress, label):
    bar = None
    if progress:
        from ..progress import bar as tqdm
        bar = tqdm(total=len(jobs), desc=f"training {label}", unit="model", leave=False)
    out = [None] * len(jobs)
    if n_jobs > 1 and len(jobs) > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        import multiprocessing as mp
        # spawn, not fork: a forked child can inherit a BLAS or tqdm lock held by another thread of
        # the parent and hang for ever (seen in a long sweep)
        with ProcessPoolExecutor(max_workers=min(n_jobs, len(jobs)), mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(_fit_one, j): i for i, j in enumerate(jobs)}
            for f in as_completed(futs):
                out[futs[f]] = f.result()
                if bar:
                    bar.update()
    else:
        for i, j in enumerate(jobs):
            out[i] = _fit_one(j)
            if bar:
                bar.update()
    if bar:
        bar.close()
    return out
