import numpy as np
import pytest

from driving_intention.samples import KEEP, LEFT, RIGHT, build_samples, fold_of, label_series
from driving_intention.tracks import Scene, Track
from driving_intention.windows import grid_states, scene_series
from test_lanes import straight

DT = 0.1
CENTRE = {0: -1.75, 1: -5.25, 2: -8.75}


def track(vid, t0, t1, y_of_t, speed=10.0):
    t = np.round(np.arange(t0, t1 + 1e-9, DT), 6)
    y = np.array([y_of_t(tt) for tt in t])
    return Track(vid, t, speed * t, y, np.zeros_like(t), np.full_like(t, speed), 4.5, 1.8)


def ramp(a, b, ya, yb):
    return lambda t: ya if t <= a else yb if t >= b else ya + (yb - ya) * (t - a) / (b - a)


def scene(*tracks):
    return Scene("s", list(tracks), straight(x1=500.0), group="s")


def test_smoothing_is_the_mean_of_the_last_half_second():
    tr = track("a", 0, 3, lambda t: t)
    s = grid_states(tr, np.array([0.0, 2.0]))
    assert s.y[1] == pytest.approx(np.mean([1.6, 1.7, 1.8, 1.9, 2.0]))
    assert s.y[0] == pytest.approx(0.0)
    assert s.exact.all()


@pytest.mark.parametrize("rate", [2.0, 12.5, 15.0, 50.0])
def test_smoothing_is_the_same_filter_at_any_rate(rate):
    """The state at a step is the mean of the motion at the 10 Hz sub-times, whatever the sampling:
    the same value as at 10 Hz up to interpolation error (exact for piecewise-linear motion)."""
    y = lambda t: 0.3 * t + 0.05 * t * t                                  # noqa: E731
    ten = track("a", 0, 6, y)
    t = np.round(np.arange(0, 6 + 1e-9, 1 / rate), 9)
    other = Track("a", t, 10 * t, np.array([y(v) for v in t]), np.zeros_like(t), np.full_like(t, 10.0), 4.5, 1.8)
    g = np.arange(1.0, 6.0, 0.5)
    a, b = grid_states(ten, g), grid_states(other, g)
    assert a.covered.all() and b.covered.all()
    # linear interpolation of a parabola between samples dt apart errs by at most 0.05 dt^2 / 4
    np.testing.assert_allclose(b.y, a.y, atol=0.05 * (1 / rate) ** 2 / 4 + 1e-9)
    np.testing.assert_allclose(b.x, a.x, atol=1e-9)


def test_left_change_gives_one_sample_per_horizon_and_keeps():
    sc = scene(track("a", 0, 30, ramp(10, 13, CENTRE[1], CENTRE[0])))
    s = build_samples([sc], "target")
    lc = s.y != KEEP
    assert set(s.y[lc]) == {LEFT}
    assert sorted(s.h[lc]) == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    # t_c is the first 0.5 s step whose bin mean is in the new lane: 12.0 s
    np.testing.assert_allclose(sorted(s.t_end[lc] + s.h[lc]), [12.0] * 7)
    keep_ends = sorted(s.t_end[~lc])
    assert keep_ends == [4.0, 6.0, 18.0, 20.0, 22.0, 24.0]
    # window steps before t_c are in the old lane; at h = 0 the last one is in the new lane
    d1 = s.X[:, :, 2]
    h0 = lc & (s.h == 0)
    assert np.all(d1[h0][0, :-1] < 3.5) and s.lane_id[h0][0] == "L0"


def test_right_change_and_short_track_start():
    sc = scene(track("b", 6.0, 25, ramp(10, 13, CENTRE[1], CENTRE[2])))
    s = build_samples([sc], "target")
    lc = s.y != KEEP
    assert set(s.y[lc]) == {RIGHT}
    # the track starts at 6 s: windows ending before 10 s do not fit (t_c = 12 s -> h <= 2 s)
    assert sorted(s.h[lc]) == [0.0, 0.5, 1.0, 1.5, 2.0]


def test_flicker_and_non_adjacent_moves_are_not_lane_changes():
    flick = lambda t: CENTRE[0] if 10.05 < t <= 10.45 else CENTRE[1]  # one 0.5 s bin in L0
    jump = lambda t: CENTRE[1] if t < 10.0 else CENTRE[2] if t < 10.5 else CENTRE[0]
    for f in (flick, jump):
        sc = scene(track("c", 0, 30, f))
        ser = scene_series(sc, "target")
        events, lc, keep = label_series(ser[0], sc.lane_map.relation_matrix)
        assert events == [] and lc == []
        s = build_samples([sc], "target")
        # no keep window holds the flicker or jump
        for e in s.t_end:
            assert not (e - 4.0 <= 10.5 and e >= 10.0)


def test_lane_map_successor_is_no_lane_change():
    from driving_intention.lanes import Lane, LaneMap
    w = 3.5
    m = LaneMap([Lane("a1", [[-10, 0], [150, 0]], [[-10, -w], [150, -w]], successors=["a2"]),
                 Lane("a2", [[150, 0], [400, 0]], [[150, -w], [400, -w]])])
    sc = Scene("s", [track("d", 0, 30, lambda t: -1.75)], m, group="s")
    s = build_samples([sc], "target")
    assert np.all(s.y == KEEP) and len(s) > 3


def test_surrounding_vehicles_come_from_the_same_time():
    a = track("a", 0, 20, lambda t: CENTRE[1])
    b = track("b", 0, 20, lambda t: CENTRE[1], speed=12.0)   # pulls away 2 m per second
    b.x = b.x + 5.0
    sc = scene(a, b)
    ser = {s.vehicle_id: s for s in scene_series(sc, "surround")}
    sa = ser["a"]
    from driving_intention.features import columns
    j = columns("surround").index("front_dlon")
    # mean over the last 0.5 s bin: gap = 5 + 2 * (t - 0.2)
    np.testing.assert_allclose(sa.rows[10:20, j], 5 + 2 * (sa.t[10:20] - 0.2), atol=1e-9)


def test_folds_are_deterministic():
    assert fold_of("1002", 5) == fold_of("1002", 5)
    assert {fold_of(str(i), 5) for i in range(100)} == set(range(5))
