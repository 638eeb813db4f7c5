"""The estimation sub-package on noisy tracks: the noise estimate, the lane assignment that does not flip, the
re-observation of scenes (offline windows through an error, labels from the clean data), and the position-error
monitor of the node's diagnostics."""
import numpy as np
import pytest

from driving_intention.estimation import map_matching, noise
from driving_intention.estimation.error_model import LEVELS, ErrorModel, reobserve, vehicle_rng
from driving_intention.online.noise_monitor import NoiseMonitor
from driving_intention.samples import KEEP, build_samples, scene_windows
from driving_intention.tracks import Scene, Track
from driving_intention.windows import scene_series, track_values
from driving_intention.resample import track_windows
from test_lanes import straight
from test_samples import CENTRE, ramp, track


def _estimate(tr, g):
    tw, vw = track_windows(tr.t, track_values(tr), g, min(noise.MAX_OBS + 1, len(tr)))
    return noise.estimate(tw, vw, g)


def _noisy(model, seed=1, speed=12.0):
    tr = track("a", 0, 60, lambda t: CENTRE[1], speed=speed)
    sc = Scene("s", [tr], straight(x1=1000.0), group="s")
    return reobserve(sc, model, seed).tracks[0]


@pytest.mark.parametrize("white", [0.1, 0.3, 1.0])
def test_white_error_is_estimated_from_the_track(white):
    tr = _noisy(ErrorModel(white_m=white, heading_deg=1.0, covariance=False))
    nz = _estimate(tr, np.arange(10.0, 60.0, 0.5))
    assert np.nanmedian(nz.white) == pytest.approx(white, rel=0.1)
    assert np.nanmedian(np.degrees(nz.heading)) == pytest.approx(1.0, rel=0.15)
    assert np.nanmedian(nz.drift) < 0.2 * white + 0.05       # white error is not read as drift
    assert np.isnan(nz.reported).all()


def test_drift_is_estimated_from_the_track_or_taken_from_the_covariance():
    model = ErrorModel(drift_m=1.0, drift_tau_s=20.0, heading_deg=2.0, covariance=False)
    g = np.arange(10.0, 60.0, 0.5)
    nz = np.concatenate([_estimate(_noisy(model, seed), g).drift for seed in range(6)])
    assert 0.6 < np.nanmedian(nz) < 1.5                     # from the track alone: the level, roughly
    rep = _estimate(_noisy(ErrorModel(drift_m=1.0, drift_tau_s=20.0, heading_deg=2.0, covariance=True)), g)
    np.testing.assert_allclose(rep.reported, 1.0)           # the covariance: the level itself
    assert np.nanmedian(rep.drift) == pytest.approx(1.0, abs=0.01)
    assert np.nanmedian(rep.white) < 0.1


def test_clean_track_reads_clean_and_a_short_track_has_no_estimate():
    tr = track("a", 0, 20, lambda t: CENTRE[1])
    nz = _estimate(tr, np.array([0.2, 10.0]))
    assert np.isnan(nz.white[0]) and nz.white[1] < 1e-6 and nz.drift[1] < 1e-6


def test_sticky_lane_keeps_a_wandering_vehicle_in_its_lane_and_follows_a_real_change():
    lm = straight(x1=1000.0)
    # lane 1 (centre -5.25) and its left neighbour lane 0 (centre -1.75); line between them at -3.5
    y = np.array([-5.0, -3.6, -3.3, -3.7, -3.2, -2.6, -2.0, -1.8])   # over the line by 0.2, back, then a change
    x = 10.0 * np.arange(y.size)
    loc = lm.locate(x, y)
    m = np.full(y.size, 0.5)
    lane, d1, d2 = map_matching.stick_series(lm, np.arange(y.size), loc.lane, loc.d1, loc.d2, m, 1)
    l1 = lm.index["L1"] if hasattr(lm, "index") else 1
    assert (loc.lane[[2, 4]] != loc.lane[0]).all()             # the point query flips twice
    assert (lane[:5] == lane[0]).all()                         # the assignment does not
    assert d1[2] == pytest.approx(-0.2) and d2[2] == pytest.approx(3.5 + 0.2)
    assert (lane[5:] == loc.lane[7]).all()                     # 0.9 m over the line: the change is taken
    # without a margin the assignment is the point query's
    lane0, _, _ = map_matching.stick_series(lm, np.arange(y.size), loc.lane, loc.d1, loc.d2, np.zeros(y.size), 1)
    np.testing.assert_array_equal(lane0, loc.lane)


def test_a_vehicle_slightly_off_the_road_stays_on_the_map_within_its_margin():
    lm = straight(x1=1000.0)
    edge_y = lm.lanes[0].left[0][1]                               # the leftmost lane's left line
    x, y = np.array([50.0, 50.0]), np.array([edge_y + 0.9, edge_y + 0.9])
    loc, point = map_matching.locate(lm, x, y, np.array([0.0, 0.6]))
    assert point[0] == point[1] == -1 and loc.lane[0] == -1
    assert loc.lane[1] == 0 and loc.d1[1] == pytest.approx(-0.9)


def test_margin_grows_with_the_error_and_counts_only_reported_drift():
    assert map_matching.margin(np.array([0.001]), np.array([0.0]), np.array([np.nan]))[0] < 0.01
    assert map_matching.margin(np.array([0.3]), np.array([0.0]), np.array([np.nan]))[0] == pytest.approx(0.6)
    assert map_matching.margin(np.array([0.05]), np.array([1.0]), np.array([np.nan]))[0] == pytest.approx(0.1)
    assert map_matching.margin(np.array([0.05]), np.array([1.0]), np.array([1.0]))[0] == pytest.approx(0.45)
    assert map_matching.margin(np.array([2.0]), np.array([3.0]), np.array([3.0]))[0] == map_matching.MAX_MARGIN_M


def test_reobserved_windows_keep_the_clean_labels():
    sc = Scene("s", [track("a", 0, 30, ramp(10, 13, CENTRE[1], CENTRE[0])), track("b", 0, 30, lambda t: CENTRE[2])],
               straight(x1=500.0), group="s")
    clean = build_samples([sc], "target.v2")
    noisy = build_samples([sc], "target.v2", observe=LEVELS["white0.3"], seed=4)
    assert len(noisy) == len(clean)
    for f in ("y", "h", "t_end", "vehicle"):
        np.testing.assert_array_equal(getattr(noisy, f), getattr(clean, f))
    assert not np.allclose(noisy.X, clean.X)
    assert noisy.meta["observed_with"]["white_m"] == 0.3
    assert np.nanmedian(noisy.noise[:, 0]) == pytest.approx(0.3, rel=0.25)
    # the same seed: the same windows
    again = build_samples([sc], "target.v2", observe=LEVELS["white0.3"], seed=4)
    np.testing.assert_array_equal(again.X, noisy.X)


def test_training_copies_are_marked_and_off_map_windows_left_out():
    sc = Scene("s", [track("a", 0, 30, ramp(10, 13, CENTRE[1], CENTRE[0]))], straight(x1=500.0), group="s")
    s, ac, desc = scene_windows([sc], "target.v2", noise_levels=[LEVELS["white0.3"], LEVELS["white1.0"]])
    base = s.evaluated
    n = int(base.sum())
    assert set(s.level[base].tolist()) == {-1} and n > 0
    assert len(desc["noise_copies"]) == 2
    for i, d in enumerate(desc["noise_copies"]):
        assert int((s.level == i).sum()) == d["samples"] and d["samples"] + d["off_map_left_out"] == n
    assert np.isfinite(s.X[~base]).all()


def test_vehicle_errors_are_those_of_a_bag_with_the_same_seed():
    a = vehicle_rng(3, "scene", "v1").standard_normal(4)
    b = vehicle_rng(3, "scene", "v1").standard_normal(4)
    c = vehicle_rng(3, "scene", "v2").standard_normal(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_noise_monitor_warns_when_the_feed_is_noisier_than_the_training():
    meta = {"levels": [LEVELS["white0.3"].to_dict()], "white": [0.0, 0.3], "drift": [0.0, 0.05]}
    mon = NoiseMonitor(meta, window_s=10.0, warn_share=0.2, min_answers=50)
    for t in np.arange(0, 5, 0.1):
        mon.add(t, np.full(20, 0.3), np.full(20, 0.02))
    assert mon.alert() is None
    s = mon.summary()
    assert s["white_median"] == pytest.approx(0.3) and s["drift_beyond_training"] == 0.0
    for t in np.arange(5, 15, 0.1):
        mon.add(t, np.full(20, 0.06), np.full(20, 1.0))          # a GNSS feed
    text = mon.alert()
    assert text and "drift position error median 1.00 m" in text and "v2x.npz" in text
    assert mon.summary()["drift_beyond_training"] > 0.95 and "white" not in text.split(":")[1]
    unknown = NoiseMonitor(None)
    unknown.add(1.0, np.ones(100), np.ones(100))
    assert not unknown.active and unknown.alert() is None


def test_a_reported_drift_is_held_against_the_levels_trained_with_a_reported_covariance():
    """Real clean tracks read as drifting up to a metre from the track alone (the CSV set's 99th percentile), so
    a reported drift is compared with the drift levels the model was trained on with a reported covariance:
    none (a clean-trained model): above 0.3 m is beyond; V2X levels up to 1.5 m: above 1.25 x 1.5 + 0.05 m."""
    clean = NoiseMonitor({"levels": [], "white": [0.0, 0.01], "drift": [0.0, 1.2]}, min_answers=10)
    for t in np.arange(0, 3, 0.1):
        clean.add(t, np.full(10, 0.01), np.full(10, 1.0), np.ones(10, dtype=bool))
    assert clean.summary()["drift_beyond_training"] == 1.0 and "v2x.npz" in clean.alert()
    clean.reset()
    for t in np.arange(0, 3, 0.1):                   # the same drift read from the tracks: within the training's
        clean.add(t, np.full(10, 0.01), np.full(10, 1.0), np.zeros(10, dtype=bool))
    assert clean.summary()["drift_beyond_training"] == 0.0 and clean.alert() is None
    v2x = NoiseMonitor({"levels": [LEVELS["drift0.5"].to_dict(), LEVELS["drift1.5"].to_dict()],
                        "white": [0.0, 0.1], "drift": [0.3, 1.5]}, min_answers=10)
    for t in np.arange(0, 3, 0.1):
        v2x.add(t, np.full(10, 0.01), np.full(10, 1.2), np.ones(10, dtype=bool))
    assert v2x.alert() is None
    for t in np.arange(3, 20, 0.1):
        v2x.add(t, np.full(10, 0.01), np.full(10, 2.5), np.ones(10, dtype=bool))
    assert v2x.summary()["drift_beyond_training"] == 1.0 and v2x.alert()
