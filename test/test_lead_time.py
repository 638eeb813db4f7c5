"""Lead time (lead_time.py), the keep-window threshold and Autoware's lane-change rule (autoware_rule.py)
on hand-made windows and probabilities."""
from __future__ import annotations

import numpy as np
import pytest

from driving_intention.autoware_rule import (LAT_DIFF, TIME_TO_CHANGE, AutowareParams, autoware_map_based_predict,
                                             format_tables, hysteresis, lane_coordinate)
from driving_intention.baselines import heuristic_predict
from driving_intention.features import columns
from driving_intention.lead_time import (NOT_CALLED, calls, keep_threshold, lead_time_report, lead_times, p_change)
from driving_intention.samples import HORIZONS_S, KEEP, LEFT, RIGHT, SampleSet

FS = "target.v1"
W = 3.66


def make_set(windows, y, h, vehicle=None, t_end=None, has_left=None, has_right=None) -> SampleSet:
    """A SampleSet of hand-made windows: each window a (9, 2) array of (d1, d2) or a (9,) d1 (d2 = W - d1)."""
    X = []
    for w in windows:
        w = np.asarray(w, dtype=np.float64)
        d1, d2 = (w[:, 0], w[:, 1]) if w.ndim == 2 else (w, W - w)
        rows = np.zeros((9, len(columns(FS))))
        rows[:, 0] = 25.0
        rows[:, 2], rows[:, 3] = d1, d2
        X.append(rows)
    n = len(X)
    vehicle = np.array(vehicle if vehicle is not None else [f"v{i}" for i in range(n)], dtype=object)
    ones = np.ones(n, dtype=bool)
    return SampleSet(np.array(X), np.asarray(y, dtype=np.int64), np.asarray(h, dtype=np.float64), vehicle.copy(),
                     np.array(["s"] * n, dtype=object), vehicle,
                     np.asarray(t_end if t_end is not None else np.zeros(n), float),
                     np.array(["1"] * n, dtype=object), ones if has_left is None else np.asarray(has_left, bool),
                     ones if has_right is None else np.asarray(has_right, bool), FS, columns(FS))


# ---------------------------------------------------------------------- lead time on hand-made probabilities
def _lead_fixture(n_keep=200, n_keep_alarm=5):
    """Three changes and n_keep keep windows, with their probabilities.

    A (left, vehicle a, t_c 100): P(left) 0.9 at h = 0 ... 2.0, 0.1 at 2.5 and 3.0 -> lead 2.0 s.
    B (right, vehicle b): never called (P(right) 0.05) -> not called.
    C (left, vehicle c): called at h = 0 and 1.5 only -> lead 0 (continuous), first call 1.5 s.
    keep: n_keep_alarm windows with P(left) 0.6 (argmax: a change), the others P(change) rising 0 ... 0.3."""
    win = [np.full(9, 1.8)]
    rows, y, h, veh, t_end, prob = [], [], [], [], [], []
    for name, lab, called_at in (("a", LEFT, {0.0, 0.5, 1.0, 1.5, 2.0}), ("b", RIGHT, set()), ("c", LEFT, {0.0, 1.5})):
        for hh in HORIZONS_S:
            rows += win; y.append(lab); h.append(hh); veh.append(name); t_end.append(100.0 - hh)
            p = np.array([0.05, 0.05, 0.9])
            if hh in called_at:
                p = np.array([0.9, 0.05, 0.05]) if lab == LEFT else np.array([0.05, 0.9, 0.05])
            prob.append(p)
    pk = np.linspace(0.0, 0.3, n_keep - n_keep_alarm)
    for i in range(n_keep):
        rows += win; y.append(KEEP); h.append(np.nan); veh.append(f"k{i}"); t_end.append(10.0)
        q = pk[max(i - n_keep_alarm, 0)]
        prob.append(np.array([0.6, 0.1, 0.3]) if i < n_keep_alarm else np.array([q, 0.0, 1 - q]))
    return make_set(rows, y, h, veh, t_end), np.array(prob)


def test_lead_time_per_change():
    smp, prob = _lead_fixture()
    lt = lead_times(smp, calls(prob))
    got = {c[1]: (lead, first) for c, lead, first in zip(lt["changes"], lt["lead_s"], lt["first_call_s"])}
    assert got["a"] == (2.0, 2.0)
    assert np.isnan(got["b"][0]) and np.isnan(got["b"][1])
    assert got["c"] == (0.0, 1.5)
    assert [c[2] for c in lt["changes"]] == [100.0] * 3      # t_c = t_end + h, the same for every h
    assert list(lt["max_h_s"]) == [3.0] * 3


def test_lead_time_summary_and_keep_false_alarm():
    smp, prob = _lead_fixture(n_keep=200, n_keep_alarm=5)
    r = lead_time_report(smp, prob, None)
    assert r["n_changes"] == 3
    assert r["share_called"] == pytest.approx(2 / 3)          # A and C
    assert r["share_called_any"] == pytest.approx(2 / 3)
    assert r["lead"]["mean_s"] == pytest.approx(1.0) and r["lead"]["median_s"] == pytest.approx(1.0)
    assert r["lead_mean_all_s"] == pytest.approx(2 / 3)                 # (2 + 0 + 0) / 3
    assert r["first_call"]["mean_s"] == pytest.approx(1.75)
    assert r["keep_false_alarm"] == pytest.approx(5 / 200)     # argmax: the 5 windows with P(left) 0.6
    assert r["by_label"]["right"]["share_called"] == 0.0
    assert r["by_label"]["left"]["lead"]["mean_s"] == pytest.approx(1.0)
    assert r["lead_histogram"]["2.0"] == 1 and r["lead_histogram"]["0.0"] == 1
    assert r["n_censored"] == 0
    assert r["all_windows"]["n_changes"] == 3 and r["all_windows"]["lead"]["mean_s"] == pytest.approx(1.0)


def test_called_from_h_after_the_crossing_not_needed_and_censoring():
    """Called at 0.5 and 1.0 but not at h = 0 (a rule that answers lane follow after the crossing): lead
    1.0 s; a change whose windows stop at 1.0 s and that is called there is censored."""
    rows, y, h, veh, te, prob = [], [], [], [], [], []
    for hh in (0.0, 0.5, 1.0):
        rows.append(np.full(9, 1.8)); y.append(RIGHT); h.append(hh); veh.append("x"); te.append(50.0 - hh)
        prob.append([0.0, 0.0, 1.0] if hh == 0.0 else [0.0, 1.0, 0.0])
    smp = make_set(rows, y, h, veh, te)
    r = lead_time_report(smp, np.array(prob), None, per_change=True)
    assert r["changes"][0]["lead_s"] == 1.0 and r["changes"][0]["max_h_s"] == 1.0
    assert r["n_censored"] == 1
    assert r["all_windows"]["n_changes"] == 0 and r["all_windows"]["share_called"] is None
    assert r["keep_false_alarm"] is None


def test_unanswered_window_breaks_the_chain():
    rows, y, h, veh, te, prob = [], [], [], [], [], []
    for hh in HORIZONS_S:
        rows.append(np.full(9, 1.8)); y.append(LEFT); h.append(hh); veh.append("x"); te.append(50.0 - hh)
        prob.append([np.nan] * 3 if hh == 1.5 else [1.0, 0.0, 0.0])
    smp = make_set(rows, y, h, veh, te)
    c = calls(np.array(prob))
    assert c[3] == NOT_CALLED
    lt = lead_times(smp, c)
    assert lt["lead_s"][0] == 1.0 and lt["first_call_s"][0] == 3.0


def test_keep_threshold_calls_at_most_one_percent():
    smp, prob = _lead_fixture(n_keep=200, n_keep_alarm=5)
    keep = smp.y == KEEP
    t = keep_threshold(p_change(prob)[keep], 0.01)
    called = p_change(prob)[keep] > t
    assert called.sum() <= 2                                  # 1 % of 200
    r = lead_time_report(smp, prob, "keep", 0.01)
    assert r["threshold"] == pytest.approx(t)
    assert r["keep_false_alarm"] <= 0.01
    # P(change) of A's called windows is 0.95 > t: still 2.0 s; B never
    assert r["lead"]["mean_s"] == pytest.approx(1.0) and r["share_called"] == pytest.approx(2 / 3)


@pytest.mark.parametrize("n", [1, 7, 99, 100, 101, 250, 1000])
def test_keep_threshold_random(n):
    rng = np.random.default_rng(n)
    p = rng.random(n)
    p[: n // 3] = 0.5                                         # ties
    t = keep_threshold(p, 0.01)
    assert np.sum(p > t) <= np.floor(0.01 * n)
    # the smallest such threshold among the values: one value lower would call too many
    lower = np.sort(p)[np.sort(p) < t]
    if lower.size:
        assert np.sum(p > lower[-1]) > np.floor(0.01 * n)


def test_keep_threshold_edges():
    assert keep_threshold(np.array([]), 0.01) == 1.0
    assert keep_threshold(np.full(50, 0.5), 0.01) == 0.5      # ties: none of them called
    assert keep_threshold(np.array([0.2, np.nan, 0.9]), 0.34) == pytest.approx(0.2)
    with pytest.raises(ValueError):
        keep_threshold(np.array([0.1]), 1.5)


def test_calls_threshold_direction():
    prob = np.array([[0.3, 0.2, 0.5], [0.1, 0.35, 0.55], [0.05, 0.05, 0.9], [np.nan, 0, 1]])
    assert list(calls(prob)) == [KEEP, KEEP, KEEP, NOT_CALLED]
    assert list(calls(prob, 0.4)) == [LEFT, RIGHT, KEEP, NOT_CALLED]


# ---------------------------------------------------------------------- Autoware's rule on hand-made windows
def _pred(smp, **kw):
    return autoware_map_based_predict(smp, AutowareParams(**kw)).argmax(axis=1)


CENTRE = np.full(9, 1.83)
TOWARDS_LEFT = np.array([1.83, 1.8, 1.78, 1.7, 1.55, 1.35, 1.1, 0.85, 0.5])      # near the left line, fast
WANDER_LEFT = np.array([2.6, 2.6, 2.6, 2.6, 2.6, 2.6, 2.5, 2.3, 2.1])           # 0.5 m in 1 s, 2.1 m from the line
CROSSED_LEFT = np.array([1.8, 1.7, 1.5, 1.2, 0.9, 0.6, 0.3, 0.05, W - 0.25])     # last step in the new lane
SLOW_LEFT = np.array([1.7, 1.6, 1.5, 1.4, 1.3, 1.2, 1.1, 1.0, 0.9])             # 0.2 m/s, 0.9 m from the line


def test_autoware_keep_and_changes():
    smp = make_set([CENTRE, TOWARDS_LEFT, W - TOWARDS_LEFT], [KEEP, LEFT, RIGHT], [np.nan, 0.5, 0.5])
    for method in (LAT_DIFF, TIME_TO_CHANGE):
        assert list(_pred(smp, method=method)) == [KEEP, LEFT, RIGHT]
    assert list(heuristic_predict(smp).argmax(axis=1)) == [KEEP, LEFT, RIGHT]


def test_autoware_needs_the_line_near_where_the_heuristic_does_not():
    """0.5 m towards the left line in 1 s, but 2.1 m from it: the heuristic's 0.29 m test calls a change,
    Autoware's lat_diff_distance needs the centre within 0.25 lane widths of the line."""
    smp = make_set([WANDER_LEFT, W - WANDER_LEFT], [KEEP, KEEP], [np.nan, np.nan])
    assert list(heuristic_predict(smp).argmax(axis=1)) == [LEFT, RIGHT]
    assert list(_pred(smp, method=LAT_DIFF)) == [KEEP, KEEP]
    assert list(_pred(smp, method=TIME_TO_CHANGE)) == [KEEP, KEEP]


def test_autoware_answers_lane_follow_after_the_crossing():
    smp = make_set([CROSSED_LEFT, W - CROSSED_LEFT], [LEFT, RIGHT], [0.0, 0.0])
    assert list(heuristic_predict(smp).argmax(axis=1)) == [LEFT, RIGHT]       # unwrapped: still a change
    assert list(_pred(smp, method=LAT_DIFF)) == [KEEP, KEEP]
    assert list(_pred(smp, method=TIME_TO_CHANGE)) == [KEEP, KEEP]
    # a centre just beyond the line while the rows still hold the old lane counts as crossed too
    beyond = np.stack([W + 0.02 - np.array([1.8, 1.7, 1.5, 1.2, 0.9, 0.6, 0.3, 0.1, -0.02]),
                       np.array([1.8, 1.7, 1.5, 1.2, 0.9, 0.6, 0.3, 0.1, -0.02])], axis=1)
    assert list(_pred(make_set([beyond], [RIGHT], [0.0]), method=LAT_DIFF)) == [KEEP]


def test_autoware_time_to_change_lane_filter():
    """A steady 0.2 m/s towards the line 0.9 m away: 4.5 s to reach it (< 5 s) -> a change; at 0.15 m/s
    (6 s) or 1.2 m away (beyond dist_threshold 1.0 m) -> lane follow. lat_diff_distance: 0.2 m in 1 s is
    below its 0.29 m -> lane follow."""
    slow = 0.9 + 0.15 * np.arange(8, -1, -1) / 2
    far = SLOW_LEFT + 0.3
    smp = make_set([SLOW_LEFT, slow, far], [LEFT, LEFT, LEFT], [1.0, 1.0, 1.0])
    assert list(_pred(smp, method=TIME_TO_CHANGE)) == [LEFT, KEEP, KEEP]
    assert _pred(smp, method=LAT_DIFF)[0] == KEEP
    # the filter lags: a vehicle that moves only in the last half second is not called by it
    late = np.array([1.5] * 8 + [0.9])
    assert _pred(make_set([late], [LEFT], [0.5]), method=TIME_TO_CHANGE)[0] == KEEP
    assert _pred(make_set([late], [LEFT], [0.5]), method=LAT_DIFF)[0] == LEFT


def test_autoware_no_lane_on_that_side():
    smp = make_set([TOWARDS_LEFT, W - TOWARDS_LEFT], [LEFT, RIGHT], [0.5, 0.5], has_left=[False, True],
                   has_right=[True, False])
    assert list(_pred(smp)) == [KEEP, KEEP]


def test_hysteresis():
    one = np.array([[KEEP] * 6 + [LEFT] * 3, [KEEP] * 7 + [LEFT] * 2, [LEFT] * 8 + [KEEP]])
    assert list(hysteresis(one, 1)[:, -1]) == [LEFT, LEFT, KEEP]
    assert list(hysteresis(one, 3)[:, -1]) == [LEFT, KEEP, LEFT]     # a new answer must hold for 3 steps
    p = AutowareParams()
    assert p.hysteresis_steps(0.5) == 1 and p.hysteresis_steps(0.1) == 3
    assert AutowareParams(continuous_steps=3).hysteresis_steps(0.5) == 3
    two_steps = np.array([1.8] * 7 + [1.2, 0.6])                  # the one-shot answer is left at the last 2 steps
    four_steps = np.array([1.8] * 4 + [1.5, 0.9, 0.6, 0.3, 0.05])   # ... at the last 4 steps
    smp = make_set([four_steps, two_steps], [LEFT, LEFT], [0.5, 0.5])
    assert list(_pred(smp)) == [LEFT, LEFT]
    assert list(_pred(smp, continuous_steps=3)) == [LEFT, KEEP]


def test_lane_coordinate():
    d1 = np.array([[1.0, 0.5, 0.1, 3.5, 3.2, 3.0, 2.9, 2.8, 2.7], [2.5, 3.0, 3.5, 0.2, 0.1, 0.1, 0.1, 0.1, 0.1]])
    d2 = W - d1
    assert list(lane_coordinate(d1, d2)[0]) == [0, 0, 0, 1, 1, 1, 1, 1, 1]
    assert list(lane_coordinate(d1, d2)[1]) == [0, 0, 0, -1, -1, -1, -1, -1, -1]
    with pytest.raises(ValueError):
        AutowareParams(method="nope")


def test_format_tables():
    rep = {"horizons_s": list(HORIZONS_S), "macro_f1": {"mean": [0.5] * 7, "std": [0.1] * 7}}
    smp, prob = _lead_fixture()
    lt = {"label": "x", **lead_time_report(smp, prob, None), "above_max_keep_share": True}
    text = format_tables({"predictors": {"default": {"label": "default", **rep}}, "lead_time": {"x": lt},
                          "max_keep_share": 0.01})
    assert "0.500±0.100" in text and "x *" in text and "above 1%" in text and "default (CV)" in text


def test_fold_summary():
    smp, prob = _lead_fixture()
    r = lead_time_report(smp, prob, None, folds=5)
    per = r["by_fold"]["folds"]
    assert sum(f["n_changes"] for f in per) == 3
    assert r["by_fold"]["keep_false_alarm"]["mean"] is not None
    called = [f for f in per if f["n_changes"]]
    assert r["by_fold"]["share_called"]["mean"] == pytest.approx(np.mean([f["share_called"] for f in called]))
