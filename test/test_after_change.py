"""After-change windows (EVALUATION.md "Windows just after a lane change"): building, keeping them
apart from the headline samples, the report's shares, and the CLI's ``after_change`` key."""
import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from driving_intention.evaluation import after_change_report, cross_validate, format_after_change
from driving_intention.samples import (KEEP, LEFT, RIGHT, AfterChangeSet, build_after_change, build_samples,
                                       build_samples_and_after_change, label_series)
from driving_intention.windows import scene_series
from helpers import synthetic_samples
from test_samples import CENTRE, ramp, scene, track

FIELDS = ("X", "y", "h", "group", "scene", "vehicle", "t_end", "lane_id", "has_left", "has_right")


def test_one_window_per_k_after_a_change():
    # t_c = 12.0 s (first 0.5 s step whose bin mean is in the new lane), new lane until the track ends
    sc = scene(track("a", 0, 30, ramp(10, 13, CENTRE[1], CENTRE[0])),
               track("b", 0, 30, ramp(10, 13, CENTRE[1], CENTRE[2])))
    ac = build_after_change([sc], "target")
    assert isinstance(ac, AfterChangeSet) and ac.meta["after_change"] is True
    assert len(ac) == 8 and np.all(ac.y == KEEP) and np.all(np.isnan(ac.h))
    for vid, lab in (("a", LEFT), ("b", RIGHT)):
        m = ac.vehicle == vid
        assert sorted(ac.after_k[m]) == [1, 2, 3, 4] and set(ac.change[m]) == {lab}
        np.testing.assert_allclose(sorted(ac.t_end[m]), [12.5, 13.0, 13.5, 14.0])
        np.testing.assert_allclose(sorted(ac.after_s[m]), [0.5, 1.0, 1.5, 2.0])
    assert set(ac.scene) == {"s"} and set(ac.group) == {"s"}
    # the window starts in L1 (neighbours on both sides): same topology rule as samples.py
    assert ac.has_left.all() and ac.has_right.all()
    assert set(ac.lane_id[ac.vehicle == "a"]) == {"L0"} and set(ac.lane_id[ac.vehicle == "b"]) == {"L2"}
    d1 = ac.X[:, :, 2]
    assert ac.X.shape == (8, 9, ac.X.shape[2]) and np.isfinite(d1).all()


def test_track_end_and_start_limit_the_windows():
    # the track ends at 16.0 s: k = 1 (12.5 + 3.0 <= 16.0) and k = 2 (13.0 + 3.0 <= 16.0) only
    ac = build_after_change([scene(track("a", 0, 16.0, ramp(10, 13, CENTRE[1], CENTRE[0])))], "target")
    assert sorted(ac.after_k) == [1, 2]
    # the track starts at 10.0 s: only the window ending at 14.0 s (start 10.0 s) is inside the track
    ac = build_after_change([scene(track("a", 10.0, 30, ramp(10, 13, CENTRE[1], CENTRE[0])))], "target")
    assert sorted(ac.after_k) == [4]


@pytest.mark.parametrize("back_at", [14.0, 15.0, 16.0, 17.0, 20.0])
def test_leaving_the_new_lane_within_3_s_excludes_the_window(back_at):
    """Left at t_c1 = 12 s, back right later: a window ending at t_c1 + k/2 counts only when the
    vehicle is still in the new lane 3.0 s after its last step (the last step of the run >= e + 3 s)."""
    f = lambda t: ramp(10, 13, CENTRE[1], CENTRE[0])(t) if t < back_at - 0.5 else \
        ramp(back_at - 0.5, back_at + 2.5, CENTRE[0], CENTRE[1])(t)              # noqa: E731
    sc = scene(track("a", 0, 40, f))
    ser = scene_series(sc, "target")[0]
    events, _, _ = label_series(ser, sc.lane_map.relation_matrix)
    assert [e.label for e in events] == [LEFT, RIGHT]
    t1, t2 = events[0].t_c, events[1].t_c
    ac = build_after_change([sc], "target")
    left = ac.change == LEFT
    expect = [k for k in (1, 2, 3, 4) if t1 + 0.5 * k + 3.0 <= t2 - 0.5 + 1e-9]
    assert sorted(ac.after_k[left]) == expect
    if back_at <= 15.0:
        assert len(expect) < 4                                      # the return cuts some off
    if back_at == 14.0:
        assert expect == []                                         # back within 3.5 s: none
    if back_at == 20.0:
        assert expect == [1, 2, 3, 4]
    # after the return the vehicle stays: all four windows of the right change
    assert sorted(ac.after_k[ac.change == RIGHT]) == [1, 2, 3, 4]


def test_build_samples_is_unchanged():
    sc = scene(track("a", 0, 30, ramp(10, 13, CENTRE[1], CENTRE[0])),
               track("b", 2, 28, ramp(14, 17, CENTRE[1], CENTRE[2])),
               track("c", 0, 30, lambda t: CENTRE[1], speed=12.0))
    plain = build_samples([sc], "surround")
    both, ac = build_samples_and_after_change([sc], "surround")
    assert type(both).__name__ == "SampleSet" and len(ac) > 0
    for f in FIELDS:
        a, b = getattr(plain, f), getattr(both, f)
        assert a.dtype == b.dtype and a.shape == b.shape, f
        if a.dtype.kind == "f":
            np.testing.assert_array_equal(a, b)
        else:
            assert a.tolist() == b.tolist(), f
    assert plain.meta == both.meta and plain.columns == both.columns
    assert plain.X.tobytes() == both.X.tobytes()
    # no after-change window is a keep sample of the headline set (keep samples start >= 2 s after t_c)
    keep_ends = {(v, t) for v, t, y in zip(plain.vehicle, plain.t_end, plain.y) if y == KEEP}
    assert not keep_ends & set(zip(ac.vehicle, ac.t_end))


def _hand_set():
    sc = scene(track("a", 0, 30, ramp(10, 13, CENTRE[1], CENTRE[0])),
               track("b", 0, 30, ramp(10, 13, CENTRE[1], CENTRE[2])))
    return build_after_change([sc], "target")


def test_report_shares_on_hand_made_probabilities():
    ac = _hand_set()
    order = np.lexsort((ac.after_k, ac.vehicle))
    ac = ac.subset(order)          # a (LEFT) k = 1..4, then b (RIGHT) k = 1..4
    L, R, K = np.eye(3)[[LEFT, RIGHT, KEEP]] * 0.8 + 0.2 / 3
    # left change: k1 -> right (opposite), k2 -> left (same), k3 -> keep, k4 -> right (opposite)
    # right change: k1 -> left (opposite), k2 -> keep, k3 -> keep, k4 -> right (same)
    prob = np.array([R, L, K, R, L, K, K, R])
    keep_y = np.array([KEEP, KEEP, KEEP, KEEP, LEFT])
    keep_prob = np.array([K, L, K, K, R])            # 1 of 4 keep samples called a change
    rep = after_change_report(ac, prob, keep_y, keep_prob)
    assert rep["after_s"] == [0.5, 1.0, 1.5, 2.0]
    assert rep["n"] == [2, 2, 2, 2]
    assert rep["opposite"] == [1.0, 0.0, 0.0, 0.5]
    assert rep["same"] == [0.0, 0.5, 0.0, 0.5]
    assert rep["pooled"] == {"opposite": 3 / 8, "same": 2 / 8, "n": 8}
    assert rep["by_change"]["left"]["pooled"] == {"opposite": 0.5, "same": 0.25, "n": 4}
    assert rep["by_change"]["right"]["opposite"] == [1.0, 0.0, 0.0, 0.0]
    assert rep["keep_change_share"] == 0.25 and rep["n_keep"] == 4
    # unscored rows (NaN) are left out
    p2 = prob.copy()
    p2[0] = np.nan
    r2 = after_change_report(ac, p2)
    assert r2["n"][0] == 1 and r2["n_unscored"] == 1 and r2["opposite"][0] == 1.0
    text = format_after_change(rep)
    assert "opposite" in text and "0.375" in text and "0.250" in text


def test_cv_scores_each_after_change_window_with_its_held_out_fold():
    samples = synthetic_samples(n_per_class=10)
    ac = _hand_set()
    ac.group = np.array(["g1"] * 4 + ["g7"] * 4, dtype=object)

    def fit(tr):
        return set(tr.group)

    calls = []

    def predict_fn(train_groups, s):
        assert not set(s.group) & train_groups          # never a window of a training group
        calls.append(len(s))
        p = np.zeros((len(s), 3))
        p[:, KEEP] = 1.0
        if isinstance(s, AfterChangeSet):
            p[:, :] = 0.0
            p[np.arange(len(s)), np.where(s.change == LEFT, RIGHT, LEFT)] = 1.0   # always opposite
        return p

    oof = {}
    rep = cross_validate(samples, fit, folds=5, predict_fn=predict_fn, after_change=ac, oof_out=oof)
    a = rep["after_change"]
    assert a["pooled"]["pooled"] == {"opposite": 1.0, "same": 0.0, "n": 8}
    assert sum(a["n"]) == 8 and a["pooled_over_k"]["n"] == 8
    assert all(m == 1.0 for m in a["opposite"]["mean"]) and all(m == 0.0 for m in a["same"]["mean"])
    assert a["keep_change_share"]["mean"] == 0.0
    assert np.isfinite(oof["after_change_prob"]).all() and oof["prob"].shape == (len(samples), 3)
    # the headline report is that of a run without after-change windows
    plain = cross_validate(samples, fit, folds=5, predict_fn=predict_fn)
    assert plain["confusion"] == rep["confusion"] and plain["n"] == rep["n"] and "after_change" not in plain
    assert "opposite" in format_after_change(a)


def _run(*args):
    r = subprocess.run([sys.executable, "-m", "driving_intention", *map(str, args)], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def test_cli_evaluate_and_cv_report_after_change(commonroad_dir, tmp_path):
    d = tmp_path / "cr"
    d.mkdir()
    for p in sorted(commonroad_dir.glob("*.xml"))[:10]:
        shutil.copy(p, d / p.name)
    ev = tmp_path / "ev.json"
    r = _run("evaluate", "--data", d, "--json", ev, "--plots", tmp_path / "plots")
    assert "after-change windows" in r.stdout and "opposite" in r.stdout
    rep = json.loads(ev.read_text())
    a = rep["after_change"]
    assert a["after_s"] == [0.5, 1.0, 1.5, 2.0] and len(a["opposite"]) == 4 and sum(a["n"]) > 0
    assert 0 <= a["pooled"]["opposite"] <= 1 and 0 <= a["keep_change_share"] <= 1
    # the headline counts are those of build_samples alone
    assert rep["n"]["keep"][0] == a["n_keep"]
    assert (tmp_path / "plots" / "around_lane_change.png").stat().st_size > 1000
    cvj = tmp_path / "cv.json"
    # every scene: with fewer, a training fold can lack left changes
    _run("cv", "--data", commonroad_dir, "--config", "config/train/default.yaml", "--set", "n_iter=3", "--folds", "2",
         "--json", cvj, "--plots", tmp_path / "cvplots")
    cv = json.loads(cvj.read_text())
    a = cv["after_change"]
    assert set(a["opposite"]) == {"mean", "std"} and len(a["folds"]) == 2
    assert sum(a["n"]) == a["pooled"]["pooled"]["n"] == sum(f["pooled"]["n"] for f in a["folds"])
    assert (tmp_path / "cvplots" / "around_lane_change.png").stat().st_size > 1000
    # and the changes that follow another change of the same vehicle, from the out-of-fold predictions
    sc = cv["second_change"]
    assert sc["second"]["pooled"]["n"] + sc["other"]["pooled"]["n"] == sum(sum(cv["n"][k]) for k in ("left", "right"))
    assert "second_change" in rep and "second change" in r.stdout


def test_after_change_keep_adds_only_the_training_groups_windows_as_keep():
    """Training setting after_change_keep: the after-change windows of the groups being trained on join
    the keep windows; a held-out group's never do."""
    from driving_intention.samples import with_after_change_keep
    sa = scene(track("a", 0, 30, ramp(10, 13, CENTRE[1], CENTRE[0])))
    sb = scene(track("b", 0, 30, ramp(10, 13, CENTRE[1], CENTRE[2])))
    sb.scene_id = sb.group = "t"
    s = build_samples([sa, sb], "target")
    ac = build_after_change([sa, sb], "target")
    assert set(ac.group) == {"s", "t"}
    train = s.subset(s.group == "s")
    out = with_after_change_keep(train, ac)
    added = len(out) - len(train)
    assert added == int(np.sum(ac.group == "s")) > 0
    assert np.all(out.y[len(train):] == KEEP) and set(out.group[len(train):]) == {"s"}
    assert np.all(np.isnan(out.h[len(train):]))


# ---------------------------------------------------------------------- changes in a row (overtaking)
def test_since_change_counts_the_previous_change_not_the_own():
    """Left at t_c1, back right at t_c2 = t_c1 + ~8 s: the right change's samples know the left one
    (since_change_s = t_end - t_c1); the left change's samples and the first keep windows know none."""
    f = lambda t: ramp(10, 13, CENTRE[1], CENTRE[0])(t) if t < 19.5 else \
        ramp(19.5, 22.5, CENTRE[0], CENTRE[1])(t)                                   # noqa: E731
    sc = scene(track("a", 0, 45, f))
    ser = scene_series(sc, "target")[0]
    events, _, _ = label_series(ser, sc.lane_map.relation_matrix)
    t1, t2 = events[0].t_c, events[1].t_c
    s = build_samples([sc], "target")
    assert s.since_change_s is not None and s.since_change_s.shape == (len(s),)
    first = (s.y == LEFT)
    second = (s.y == RIGHT)
    assert first.any() and second.any()
    assert np.all(np.isnan(s.since_change_s[first]))                        # nothing before the first
    np.testing.assert_allclose(s.since_change_s[second], s.t_end[second] - t1)
    np.testing.assert_allclose(s.since_change_s[second] + s.h[second], t2 - t1)  # the gap between the two
    keep = s.y == KEEP
    early, late = keep & (s.t_end < t1), keep & (s.t_end >= t2)
    assert np.all(np.isnan(s.since_change_s[early])) and early.any()
    np.testing.assert_allclose(s.since_change_s[late], s.t_end[late] - t2)
    # kept through subset / concat; the after-change windows know their k
    sub = type(s).concat([s.subset(second), s.subset(first)])
    assert np.array_equal(sub.since_change_s, np.r_[s.since_change_s[second], s.since_change_s[first]],
                          equal_nan=True)
    ac = build_after_change([sc], "target")
    np.testing.assert_allclose(ac.since_change_s, ac.after_k * 0.5)


def test_second_change_report_counts_and_recall():
    from driving_intention.evaluation import format_second_change, second_change_report
    s = synthetic_samples(n_per_class=20, seed=1)
    s.h = np.where(s.y == KEEP, np.nan, 1.0)
    s.since_change_s = np.full(len(s), np.nan)
    lc = np.flatnonzero(s.y != KEEP)
    s.since_change_s[lc[:10]] = 5.0          # gap 6 s: second changes
    s.since_change_s[lc[10:12]] = 9.5        # gap 10.5 s: not
    prob = np.tile([0.0, 0.0, 1.0], (len(s), 1))
    right = lc[:4]                            # 4 of the 10 second changes called right
    prob[right] = np.eye(3)[s.y[right]]
    prob[lc[10:]] = np.eye(3)[s.y[lc[10:]]]   # every other change called right
    r = second_change_report(s, prob)
    i = r["horizons_s"].index(1.0)
    assert r["second"]["n"][i] == 10 and r["second"]["recall"][i] == pytest.approx(0.4)
    assert r["other"]["n"][i] == lc.size - 10 and r["other"]["recall"][i] == pytest.approx(1.0)
    assert r["second"]["pooled"] == {"n": 10, "recall": pytest.approx(0.4)} and r["second"]["n"][0] == 0
    assert "second change" in format_second_change(r)


def test_max_windows_thins_simulated_folders_only(commonroad_dir, monkeypatch):
    from driving_intention import cli
    from driving_intention.cli import load_samples
    full, _, ac = load_samples([commonroad_dir], "target.v2", progress=False, after_change=True)
    real, desc, _ = load_samples([commonroad_dir], "target.v2", progress=False, after_change=True, max_windows=100)
    assert len(real) == len(full) and "samples_before_max_windows" not in desc[0]     # real data: never thinned
    monkeypatch.setattr(cli, "SIMULATED_KINDS", ("commonroad",))      # the same folder read as if simulated
    a, desc, ac_a = load_samples([commonroad_dir], "target.v2", progress=False, after_change=True, max_windows=100)
    b, _, _ = load_samples([commonroad_dir], "target.v2", progress=False, after_change=True, max_windows=100)
    assert len(a) == 100 < len(full) and desc[0]["samples_before_max_windows"] == len(full)
    assert np.array_equal(a.t_end, b.t_end) and np.array_equal(a.vehicle, b.vehicle)     # seeded: the same subset
    keys = set(zip(full.vehicle, full.t_end, full.y))
    assert set(zip(a.vehicle, a.t_end, a.y)) <= keys
    assert len(ac_a) == round(len(ac) * 100 / len(full))
    same, _, _ = load_samples([commonroad_dir], "target.v2", progress=False, after_change=True, max_windows=10**6)
    assert len(same) == len(full)
