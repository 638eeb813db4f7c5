"""Autoware's own lane-change rule on our windows, and ``driving-intention autoware-rule``.

``autoware_map_based_predict`` follows the lane-change detection of Autoware's ``map_based_prediction``
node (autoware_universe, perception/autoware_map_based_prediction: its README, its
config/map_based_prediction.param.yaml and its maneuver prediction), summarised here in our words:

* The method is a parameter, ``lane_change_detection.method``; its default is ``lat_diff_distance``.
  - ``lat_diff_distance`` (the default): the object's pose now is compared with its newest stored
    pose at least ``history_time_length`` (1.0 s) old. If the lanelet it is in now is neither that
    older pose's lanelet nor one reachable from it without a lane change, the object has already
    changed lanes and the answer is lane follow. Otherwise it is a left change when the distance to
    the left boundary (of the lanelet the pose is in) is below 0.25 lane widths
    (``dist_ratio_threshold_to_left_bound`` -0.25, Autoware's left distances being negative) and
    has shrunk by more than 0.29 m since the older pose (``diff_dist_threshold_to_left_bound``
    0.29 m); the right side likewise (``dist_ratio_threshold_to_right_bound`` 0.25,
    ``diff_dist_threshold_to_right_bound`` -0.29 m); left is tested first.
  - ``time_to_change_lane``: a left change when the distance to the left boundary is smaller than
    the one to the right boundary, below ``dist_threshold_for_lane_change_detection`` (1.0 m), the
    lateral velocity towards it is positive and the time to reach it (distance / that velocity)
    is below ``time_threshold_for_lane_change_detection`` (5.0 s); the right side likewise. The
    lateral velocity is the time derivative of the distance to the boundary, smoothed by a
    first-order low-pass filter of cut-off ``cutoff_freq_of_velocity_for_lane_change_detection``
    (0.1 Hz; bilinear discretisation), restarted from zero when the object enters a lanelet that is
    not a successor of its previous one.
* ``num_continuous_state_transition`` (3): the answer switches to a new maneuver only when the
  single-shot answer was that maneuver for the last 3 object updates; otherwise the previous answer
  is kept.
* A change to a side without a lane there gets no probability (the maneuver's paths are missing):
  lane follow.

On our 0.5 s grid windows (d1, d2 = distances to the left / right line of the lane the step is in;
the lane of the centre from lane_coordinate): the older pose is the step
``history_time_length`` back (2 steps); Autoware's distances are absolute (|d1|, |d2|); the filter runs
over the window's steps, started at the window's first lateral velocity (a vehicle tracked for long
at that speed; its time constant is 1.6 s, the window 4 s long); the 3 updates of the hysteresis are
3 of a 10 Hz tracker (``tracker_period_s``): 0.2 s, less than one grid step, so on this grid the
hysteresis spans one step (no effect); ``continuous_steps`` sets it in grid steps explicitly.

Where ``baselines.heuristic_predict`` (EVALUATION.md's "Autoware-style heuristic") differs: it ORs both
methods; its 0.29 m test has no proximity condition (the 0.25 lane widths); its time test uses the
plain mean lateral speed of the last 1.0 s, not the 0.1 Hz filter; and it unwraps the lane-line
crossing, so it still calls a change after the crossing (h = 0, the windows just after a change), where
Autoware answers lane follow.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np

from .features import columns
from .samples import KEEP, LEFT, RIGHT, STEP_S, SampleSet

LAT_DIFF = "lat_diff_distance"
TIME_TO_CHANGE = "time_to_change_lane"
METHODS = (LAT_DIFF, TIME_TO_CHANGE)


@dataclass(frozen=True)
class AutowareParams:
    """Autoware's parameters and their defaults (module docstring)."""

    method: str = LAT_DIFF
    history_time_length_s: float = 1.0          # history_time_length
    dist_ratio_threshold: float = 0.25          # |dist_ratio_threshold_to_left/right_bound|
    diff_dist_threshold_m: float = 0.29         # |diff_dist_threshold_to_left/right_bound|
    dist_threshold_m: float = 1.0               # dist_threshold_for_lane_change_detection
    time_threshold_s: float = 5.0               # time_threshold_for_lane_change_detection
    cutoff_hz: float = 0.1                      # cutoff_freq_of_velocity_for_lane_change_detection
    num_continuous_state_transition: int = 3
    tracker_period_s: float = 0.1               # the object updates the hysteresis counts (10 Hz)
    continuous_steps: int | None = None         # the hysteresis in grid steps (None: from the two above)

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")

    def hysteresis_steps(self, step_s: float) -> int:
        if self.continuous_steps is not None:
            return max(1, int(self.continuous_steps))
        span = (max(1, self.num_continuous_state_transition) - 1) * self.tracker_period_s
        return 1 + int(np.floor(span / step_s + 1e-9))


def lane_coordinate(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """(n, T) int: the lane holding the vehicle's centre at each step, counted from the window's first lane
    (+1 = one lane to the left). A step whose d1 jumps by more than half a lane width crossed a line (the
    rows switched to the new lane); a centre already beyond a line of its row's lane (d1 < 0: left,
    d2 < 0: right) is in that neighbour lane too, as Autoware finds a lanelet by the centre."""
    width = np.abs(d1) + np.abs(d2)
    step = np.diff(d1, axis=1)
    jump = np.where(step > 0.5 * width[:, 1:], 1, np.where(step < -0.5 * width[:, 1:], -1, 0))
    lane = np.concatenate([np.zeros((d1.shape[0], 1), dtype=np.int64), np.cumsum(jump, axis=1)], axis=1)
    return lane + (d1 < 0).astype(np.int64) - (d2 < 0).astype(np.int64)


def crossed_lines(d1: np.ndarray, d2: np.ndarray) -> np.ndarray:
    """(n, T-1) bool: between step t-1 and t the centre entered another lane (lane_coordinate)."""
    return np.diff(lane_coordinate(d1, d2), axis=1) != 0


def _one_shot_lat_diff(d1, d2, lane, k: int, p: AutowareParams) -> np.ndarray:
    n, T = d1.shape
    out = np.full((n, T), KEEP, dtype=np.int64)
    left, right = np.abs(d1), np.abs(d2)
    width = left + right
    for t in range(k, T):
        changed = lane[:, t] != lane[:, t - k]        # now in another lane than the older pose: lane follow
        with np.errstate(divide="ignore", invalid="ignore"):
            near_l = left[:, t] / width[:, t] < p.dist_ratio_threshold
            near_r = right[:, t] / width[:, t] < p.dist_ratio_threshold
        ok = ~changed & (width[:, t] >= 1e-3)
        is_l = ok & near_l & (left[:, t - k] - left[:, t] > p.diff_dist_threshold_m)
        is_r = ok & ~is_l & near_r & (right[:, t - k] - right[:, t] > p.diff_dist_threshold_m)
        out[is_l, t] = LEFT
        out[is_r, t] = RIGHT
    return out


def _one_shot_time(d1, d2, crossed, step_s: float, p: AutowareParams) -> np.ndarray:
    n, T = d1.shape
    out = np.full((n, T), KEEP, dtype=np.int64)
    left, right = np.abs(d1), np.abs(d2)
    wt = 2.0 * np.pi * p.cutoff_hz * step_s
    a, b = (2.0 - wt) / (2.0 + wt), wt / (2.0 + wt)
    raw_prev = np.zeros((n, 2))
    filt = np.zeros((n, 2))
    for t in range(1, T):
        raw = np.stack([(left[:, t] - left[:, t - 1]) / step_s, (right[:, t] - right[:, t - 1]) / step_s], axis=1)
        new = crossed[:, t - 1][:, None]
        # a new lanelet (not a successor): the kinematics start again at zero; the first step of the
        # window starts the filter at its own value (steady state: a vehicle tracked for long)
        raw = np.where(new, 0.0, raw)
        filt = np.where(new, 0.0, raw if t == 1 else a * filt + b * (raw_prev + raw))
        raw_prev = raw
        v_l, v_r = filt[:, 0], filt[:, 1]          # the rate of change of the distance: < 0 = approaching
        with np.errstate(divide="ignore", invalid="ignore"):
            ttl_l = left[:, t] / (np.abs(v_l) + 1e-9)
            ttl_r = right[:, t] / (np.abs(v_r) + 1e-9)
        ok = (left[:, t] + right[:, t]) >= 1e-3
        is_l = ok & (left[:, t] < right[:, t]) & (left[:, t] < p.dist_threshold_m) & (v_l < 0) \
            & (ttl_l < p.time_threshold_s)
        is_r = ok & ~is_l & (right[:, t] < left[:, t]) & (right[:, t] < p.dist_threshold_m) & (v_r < 0) \
            & (ttl_r < p.time_threshold_s)
        out[is_l, t] = LEFT
        out[is_r, t] = RIGHT
    return out


def hysteresis(one_shot: np.ndarray, steps: int) -> np.ndarray:
    """Autoware's num_continuous_state_transition over a window's steps: the output switches to the
    single-shot answer only when the last ``steps`` single-shot answers (as many as there are) agree."""
    n, T = one_shot.shape
    out = one_shot.copy()
    if steps <= 1:
        return out
    for t in range(1, T):
        lo = max(0, t - steps + 1)
        agree = np.all(one_shot[:, lo:t + 1] == one_shot[:, t:t + 1], axis=1)
        out[:, t] = np.where(agree, one_shot[:, t], out[:, t - 1])
    return out


def autoware_maneuvers(samples: SampleSet, params: AutowareParams = AutowareParams(),
                       step_s: float = STEP_S) -> np.ndarray:
    """(n, T) Autoware's maneuver (LEFT / RIGHT / KEEP) at every step of every window (after the
    hysteresis, before the lane-existence mask)."""
    cols = columns(samples.feature_set)
    d1 = np.asarray(samples.X[:, :, cols.index("d1")], dtype=np.float64)
    d2 = np.asarray(samples.X[:, :, cols.index("d2")], dtype=np.float64)
    lane = lane_coordinate(d1, d2)
    if params.method == LAT_DIFF:
        k = int(np.ceil(params.history_time_length_s / step_s - 1e-9))
        one = _one_shot_lat_diff(d1, d2, lane, k, params)
    else:
        one = _one_shot_time(d1, d2, np.diff(lane, axis=1) != 0, step_s, params)
    return hysteresis(one, params.hysteresis_steps(step_s))


def autoware_map_based_predict(samples: SampleSet, params: AutowareParams = AutowareParams(),
                               step_s: float = STEP_S) -> np.ndarray:
    """One-hot (n, 3) "probabilities": Autoware's answer at each window's last step; a change to a side
    without a lane (``has_left`` / ``has_right`` false) is lane follow."""
    if len(samples) == 0:
        return np.zeros((0, 3))
    pred = autoware_maneuvers(samples, params, step_s)[:, -1]
    pred = np.where((pred == LEFT) & ~np.asarray(samples.has_left, bool), KEEP, pred)
    pred = np.where((pred == RIGHT) & ~np.asarray(samples.has_right, bool), KEEP, pred)
    return np.eye(3)[pred]


# ---------------------------------------------------------------------- the command
DATE = "2026-12-22"


def rules() -> list[tuple[str, str, object]]:
    """(key, label, predict(samples) -> one-hot prob) of the rules compared."""
    from .baselines import heuristic_predict
    return [("heuristic", "Autoware-style heuristic (baselines.heuristic_predict)", heuristic_predict),
            ("autoware_lat_diff", "autoware_map_based, lat_diff_distance (Autoware's default method)",
             lambda s: autoware_map_based_predict(s, AutowareParams(method=LAT_DIFF))),
            ("autoware_time", "autoware_map_based, time_to_change_lane",
             lambda s: autoware_map_based_predict(s, AutowareParams(method=TIME_TO_CHANGE)))]


SHORT = {"default": "default (CV)", "heuristic": "heuristic", "autoware_lat_diff": "autoware lat_diff_distance",
         "autoware_time": "autoware time_to_change_lane", "default_keep1": "default, <= 1 % keep called",
         "default_argmax": "default, argmax", "default_at_heuristic": "default, at heuristic's keep FA",
         "default_at_autoware_lat_diff": "default, at lat_diff's keep FA",
         "default_at_autoware_time": "default, at time_to_change's FA"}


def _trim(rep: dict) -> dict:
    out = {k: v for k, v in rep.items() if k not in ("folds",)}
    if "pooled" in out:
        out["pooled"] = {k: v for k, v in out["pooled"].items() if k != "reliability"}
    if "after_change" in out:
        out["after_change"] = {k: v for k, v in out["after_change"].items() if k != "folds"}
    return out


def _repo_relative(path) -> str:
    from pathlib import Path
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path(__file__).resolve().parents[1]))
    except ValueError:
        return str(path)


def cmd_autoware_rule(a) -> int:
    """driving-intention autoware-rule: the default (k-fold CV) against Autoware-style rules on one data set."""
    from . import __version__
    from .cli import _print_counts, _settings, load_samples, training_set
    from .evaluation import cross_validate, write_json
    from .lead_time import lead_time_report
    from .models.train import train
    from .paths import config_file

    config = a.config or config_file("train/default.yaml")
    s = _settings(config, a.set)
    samples, desc, ac = load_samples(a.data, s.feature_set, s.region_params(), s.smooth_s, after_change=True,
                                     noise_levels=s.error_models(), noise_seed=s.noise_seed)
    _print_counts(samples.subset(samples.evaluated))
    ev = samples.evaluated
    test = samples.subset(ev)
    out = {"date": DATE, "package_version": __version__, "command": " ".join(["driving-intention"] + sys.argv[1:]),
           "data": desc, "config": _repo_relative(config), "settings": s.to_dict(), "folds_k": a.folds,
           "max_keep_share": a.max_keep_alarm, "predictors": {}, "lead_time": {}}
    t0 = time.time()
    oof = {}
    fit = lambda tr: train(training_set(tr, s, ac), s)      # noqa: E731 (a fold's own after-change windows)
    rep = cross_validate(samples, fit, folds=a.folds, progress=True, label=s.label(), after_change=ac, oof_out=oof)
    prob = oof["prob"][ev]
    out["predictors"]["default"] = {"label": f"default predictor ({s.label()}, {a.folds}-fold CV)", **_trim(rep)}
    out["lead_time"]["default_keep1"] = {
        "label": f"default, P(change) threshold: <= {a.max_keep_alarm:.0%} of keep windows called",
        **lead_time_report(test, prob, "keep", a.max_keep_alarm, per_change=True, folds=a.folds)}
    out["lead_time"]["default_argmax"] = {"label": "default, its own decision (argmax)",
                                          **lead_time_report(test, prob, None, per_change=True, folds=a.folds)}
    for key, label, fn in rules():
        r = cross_validate(samples, lambda tr: None, folds=a.folds, predict_fn=lambda m, te, fn=fn: fn(te),
                           after_change=ac)
        out["predictors"][key] = {"label": label, **_trim(r)}
        lt = lead_time_report(test, fn(test), None, per_change=True, folds=a.folds)
        far = lt["keep_false_alarm"]
        lt["above_max_keep_share"] = bool(far is not None and far > a.max_keep_alarm)
        out["lead_time"][key] = {"label": label + " (no threshold: as it is)", **lt}
    for key, label, _ in rules():
        far = out["lead_time"][key]["keep_false_alarm"]
        if far is not None:     # the default at the same keep false-alarm rate as the rule
            out["lead_time"]["default_at_" + key] = {
                "label": f"default, P(change) threshold at the keep false-alarm rate of {label} ({far:.3f})",
                **lead_time_report(test, prob, "keep", far, per_change=True, folds=a.folds)}
    out["seconds"] = round(time.time() - t0, 1)
    write_json(out, a.json)
    print(format_tables(out))
    print(f"wrote {a.json}  ({out['seconds']} s)")
    return 0


def _f(v, nd=3) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def format_tables(out: dict) -> str:
    """The macro-F1 table (fold mean ± spread per h) and the lead-time table of an autoware-rule JSON."""
    preds = out["predictors"]
    hs = next(iter(preds.values()))["horizons_s"]
    lines = ["macro-F1 by prediction time h [s] (fold mean ± spread)",
             f"{'predictor':<30}" + "".join(f"{h:>13.1f}" for h in hs)]
    for key, p in preds.items():
        m, sd = p["macro_f1"]["mean"], p["macro_f1"]["std"]
        lines.append(f"{SHORT.get(key, key)[:29]:<30}" + "".join(
            (f"{mi:.3f}±{si:.3f}" if mi is not None and si is not None else _f(mi)).rjust(13) for mi, si in zip(m, sd)))
    lines.append("")
    lines.append("lead time [s]: called right at every h' = 0.5 ... h (0: at h = 0 only), pooled out of fold; mean, "
                 "median over the changes called, 'all 0': mean over all, not called = 0; 'first': the largest h "
                 "called right at all; 'cens.': called at the change's earliest window")
    lines.append(f"{'predictor':<32}{'threshold':>10}{'keep FA':>9}{'called':>8}{'mean':>7}{'median':>7}"
                 f"{'all 0':>7}{'first':>7}{'cens.':>6}{'n':>5}   {'all windows: called':>19}{'mean':>7}{'median':>7}"
                 f"{'n':>5}")
    for key, r in out["lead_time"].items():
        flag = "*" if r.get("above_max_keep_share") else ""
        f = r["all_windows"]
        lines.append(f"{(SHORT.get(key, key) + ' ' + flag)[:31]:<32}{_f(r['threshold']):>10}"
                     f"{_f(r['keep_false_alarm']):>9}{_f(r['share_called']):>8}{_f(r['lead']['mean_s'], 2):>7}"
                     f"{_f(r['lead']['median_s'], 2):>7}{_f(r['lead_mean_all_s'], 2):>7}"
                     f"{_f(r['first_call']['mean_s'], 2):>7}{r['n_censored']:>6}"
                     f"{r['n_changes']:>5}   {_f(f['share_called']):>19}{_f(f['lead']['mean_s'], 2):>7}"
                     f"{_f(f['lead']['median_s'], 2):>7}{f['n_changes']:>5}")
    if any(r.get("above_max_keep_share") for r in out["lead_time"].values()):
        lines.append(f"* keep false-alarm rate above {out['max_keep_share']:.0%}: no threshold, its lead time as it is")
    return "\n".join(lines)
