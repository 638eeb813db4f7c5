"""predicted_paths.py: the geometry of the paths, the batch projection against the per-lane one, and the
time to the crossing from the per-band HMMs' evidence (models/decision.py: time_to_change)."""
from __future__ import annotations

import numpy as np
import pytest

from driving_intention import predicted_paths as pp
from driving_intention.lanes import LaneMap
from driving_intention.paths import config_file
from driving_intention.predicted_paths import KEEP, LEFT, RIGHT, PathPredictor, PathSettings

W = 3.6576


@pytest.fixture(scope="module")
def ngsim():
    return LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml"))


def _yaw(q):
    return 2 * np.arctan2(q[..., 5], q[..., 6])


def test_paths_on_a_straight_road(ngsim):
    pred = PathPredictor(ngsim, PathSettings(horizon_s=5.0, step_s=0.5, lc_half_s=1.0))
    y = np.array([-1.5 * W + 0.4, -4.5 * W])           # lane 2, 0.4 m left of its centre; lane 5
    lane = ngsim.locate(np.array([100.0, 100.0]), y).lane
    prob = np.array([[0.7, 0.1, 0.2], [0.1, 0.2, 0.7]])
    ps = pred.predict(lane, np.array([100.0, 100.0]), y, np.zeros(2), np.array([15.0, 10.0]), prob,
                      np.array([0.5, np.nan]))
    assert ps.which(0) == [LEFT, KEEP, RIGHT]            # most probable first
    t = 0.5 * np.arange(1, 11)
    for c in (LEFT, RIGHT, KEEP):
        q = ps.poses[0, c]
        assert np.allclose(q[:, 0], 100 + 15 * t, atol=1e-6)          # along the lane at the speed
        assert np.allclose(np.hypot(q[:, 5], q[:, 6]), 1.0)           # unit quaternions
    assert np.allclose(ps.poses[0, KEEP, :, 1], y[0], atol=1e-9)      # keep: the offset is kept
    # a change: by D = ttlc + lc_half_s = 1.5 s the vehicle is one lane over, with the same offset
    assert np.allclose(ps.poses[0, LEFT, 2:, 1], y[0] + W, atol=1e-6)
    assert np.allclose(ps.poses[0, RIGHT, 2:, 1], y[0] - W, atol=1e-6)
    assert np.all(np.diff(ps.poses[0, LEFT, :3, 1]) > 0)              # moving left, smoothly
    assert _yaw(ps.poses[0, LEFT, 0]) > 0 and abs(_yaw(ps.poses[0, KEEP, 0])) < 1e-9
    # no time to the crossing: the default one
    assert np.allclose(ps.poses[1, LEFT, int((1.0 + 1.0) / 0.5) - 1:, 1], -3.5 * W, atol=1e-6)


def test_which_paths_the_topology_allows(ngsim):
    pred = PathPredictor(ngsim)
    x = np.full(3, 50.0)
    y = np.array([-0.5 * W, -1.5 * W, -0.5 * W])
    lane = ngsim.locate(x, y).lane
    prob = np.tile([0.2, 0.3, 0.5], (3, 1))
    ps = pred.predict(lane, x, y, np.zeros(3), np.full(3, 12.0), prob, ok=np.array([True, True, False]))
    assert ps.which(0) == [KEEP, RIGHT]                  # lane 1: nothing to its left
    assert ps.which(1) == [KEEP, RIGHT, LEFT]
    assert ps.which(2) == [] and int(ps.count[2]) == 0   # not answered OK: no path
    assert ps.mask().tolist() == [[False, True, True], [True, True, True], [False, False, False]]


def test_a_change_being_finished_ends_in_the_current_lane(ngsim):
    """Just across the line into lane 2 from lane 3 (a left change): its left path stays in lane 2."""
    pred = PathPredictor(ngsim, PathSettings(lc_half_s=1.0))
    x, y = np.array([80.0]), np.array([-2.0 * W + 0.2])    # just inside lane 2
    lane = ngsim.locate(x, y).lane
    origin = ngsim.locate(x, np.array([-2.5 * W])).lane  # lane 3
    ps = pred.predict(lane, x, y, np.array([0.05]), np.array([15.0]), np.array([[0.8, 0.0, 0.2]]),
                      np.array([0.0]), origin=origin)
    assert np.allclose(ps.poses[0, LEFT, -1, 1], -1.5 * W, atol=1e-6)     # settled on lane 2's centre
    assert np.allclose(ps.poses[0, KEEP, -1, 1], -1.5 * W, atol=1e-6)
    ps2 = pred.predict(lane, x, y, np.array([0.05]), np.array([15.0]), np.array([[0.8, 0.0, 0.2]]),
                       np.array([0.0]))
    assert ps2.poses[0, LEFT, -1, 1] > -1.0 * W                       # without the origin: lane 1


def test_batch_projection_equals_the_per_lane_one(commonroad_dir, monkeypatch):
    from driving_intention.datasets import load_folder
    sc = load_folder(commonroad_dir, progress=False).scenes[0]
    routes = pp.Routes(sc.lane_map)
    rng = np.random.default_rng(3)
    tr = sc.tracks[: min(40, len(sc.tracks))]
    x = np.concatenate([t.x[::7] for t in tr])
    y = np.concatenate([t.y[::7] for t in tr])
    lane = rng.integers(0, len(sc.lane_map.lanes), x.size)
    s1, e1, th1 = routes.project(lane, x, y)
    monkeypatch.setattr(pp, "BATCH_PROJECT_MAX", 0)
    s2, e2, th2 = routes.project(lane, x, y)
    assert np.allclose(s1, s2, atol=1e-9) and np.allclose(e1, e2, atol=1e-9) and np.allclose(th1, th2, atol=1e-12)


def test_time_to_change_weighs_the_bands_by_their_likelihood():
    from types import SimpleNamespace

    from driving_intention.models.decision import component_horizons, time_to_change
    comps = [{"class": "left", "horizons_s": [0.0]}, {"class": "left", "horizons_s": [1.0, 1.5]},
             {"class": "right", "horizons_s": [2.0]}, {"class": "keep", "horizons_s": None}]
    m = SimpleNamespace(component_class=np.array([0, 0, 1, 2]), meta={"training": {"components": comps}})
    h = component_horizons(m)
    assert np.allclose(h[:3], [0.0, 1.25, 2.0]) and np.isnan(h[3])
    ll = np.log(np.array([[1.0, 3.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 5.0, 1.0]]))
    prob = np.array([[0.8, 0.1, 0.1], [0.1, 0.1, 0.8], [0.1, 0.7, 0.2]])
    t = time_to_change(m, h, ll, prob)
    assert t[0] == pytest.approx((1 * 0.0 + 3 * 1.25) / 4) and np.isnan(t[1]) and t[2] == pytest.approx(2.0)
    paper = SimpleNamespace(component_class=np.array([0, 1, 2]),
                            meta={"training": {"components": [{"horizons_s": None}] * 3}})
    assert component_horizons(paper) is None                # one HMM per intention: no estimate


def test_direction_table_gives_the_normalised_chord_everywhere():
    # a route with a sharp 30 degree corner, an arc and a reversal: the tabulated unit directions,
    # interpolated, are the normalised chord c(s + DS) - c(s - DS) to within the table's half step
    from driving_intention.predicted_paths import DIR_DS, DIR_STEP_RAD, _direction_table
    arc = np.exp(1j * np.linspace(0, np.pi / 2, 40)) * 30 + 60
    z = np.r_[0, 20, 20 + 20 * np.exp(1j * np.pi / 6), arc + 40, arc[-1] + 40 - 50j]
    s = np.r_[0.0, np.cumsum(np.abs(np.diff(z)))]
    at, d = _direction_table(s, z)
    q = np.random.default_rng(0).uniform(0, s[-1], 20_000)                 # point() clips to the route
    chord = np.interp(q + DIR_DS, s, z) - np.interp(q - DIR_DS, s, z)
    exact = chord / np.abs(chord)
    got = np.interp(q, at, d)
    assert np.abs(np.abs(got) - 1).max() < 1e-5
    assert np.abs(np.angle(got / exact)).max() <= DIR_STEP_RAD / 2 + 1e-9
