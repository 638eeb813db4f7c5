"""The training input ranges a model file records, and the live monitor that tells when the input
leaves them (issue 17: the node says when its input looks unlike anything it was trained on)."""
from __future__ import annotations

import numpy as np
import pytest

from driving_intention.features import columns
from driving_intention.lanes import LaneMap
from driving_intention.models import load_model, save_model
from driving_intention.models.input_ranges import InputRanges, read_columns
from driving_intention.models.model import ModelError
from driving_intention.online import Batch, InputMonitor, OnlineConfig, OnlinePredictor
from driving_intention.paths import default_model_path
from helpers import small_model, synthetic_samples


def test_training_records_the_percentiles_of_the_columns_it_reads(tmp_path):
    m = small_model()
    d = m.meta["input_ranges"]
    names = columns(m.feature_set)
    assert d["columns"] == [names[i] for i in read_columns(m)] and d["index"] == read_columns(m)
    X = synthetic_samples(seed=0).X
    for j, c in enumerate(d["index"]):
        v = X[:, :, c].ravel()
        assert d["lo"][j] == pytest.approx(np.percentile(v, 1)) and d["hi"][j] == pytest.approx(np.percentile(v, 99))
    assert d["rows"] == X.shape[0] * X.shape[1] and d["pct"] == [1.0, 99.0]
    # a model file keeps them (plain JSON meta, no pickle)
    p = save_model(m, tmp_path / "m.npz")
    assert load_model(p).meta["input_ranges"] == d


def test_the_default_reads_the_speed_and_records_where_it_was_trained():
    m = load_model(default_model_path())
    r = InputRanges.from_model(m)
    assert r is not None and "v" in r.names and {"theta", "d1", "d2", "vlat"} <= set(r.names)
    # the real sets and the simulated corpus of varied roads (driving-intention train-default)
    assert {d["name"] for d in r.data} == {"ngsim_us101_vehicles", "ngsim_us101_commonroad", "corpus_train"}
    v = r.names.index("v")
    assert 0 <= r.p_lo[v] < 25 < r.p_hi[v] < 45      # the corpus covers motorway speeds
    assert "ngsim_us101_vehicles" in r.describe()
    # ... but the decision reads v only on the real sets' speeds (congested US-101): a fallback elsewhere
    assert m.decision["context_names"] == ["v"] and m.decision["context_range"] == [0.0, 0.995]
    assert 0 <= m.decision_arrays["ctx_lo"][0] < m.decision_arrays["ctx_hi"][0] < 25


def test_outside_uses_the_margin_and_ignores_missing_values():
    m = small_model()
    r = InputRanges.from_model(m)
    F = len(columns(m.feature_set))
    j = 0
    c = r.index[j]
    span = r.p_hi[j] - r.p_lo[j]
    rows = np.zeros((4, F))
    rows[:, r.index] = (r.p_lo + r.p_hi) / 2
    rows[0, c] = r.p_hi[j] + 0.05 * span       # inside the 10 % margin
    rows[1, c] = r.p_hi[j] + 0.15 * span       # above
    rows[2, c] = r.p_lo[j] - 0.15 * span       # below
    rows[3, c] = np.nan                        # not known: neither
    below, above = r.outside(rows)
    assert above[:, j].tolist() == [False, True, False, False] and below[:, j].tolist() == [False, False, True, False]
    assert not below[:, 1:].any() and not above[:, 1:].any()


def test_malformed_ranges_are_a_clear_model_error():
    m = small_model()
    bad = dict(m.meta["input_ranges"], lo=[0.0])
    m2 = type(m)(**{**m.__dict__, "meta": {**m.meta, "input_ranges": bad}})
    with pytest.raises(ModelError, match="input_ranges"):
        InputRanges.from_model(m2)
    m3 = type(m)(**{**m.__dict__, "meta": {k: v for k, v in m.meta.items() if k != "input_ranges"}})
    assert InputRanges.from_model(m3) is None
    assert not InputMonitor(None).active and InputMonitor(None).alerts() == []


def test_monitor_counts_over_a_window_of_stamp_time_and_alerts_per_column_and_side():
    m = small_model()
    r = InputRanges.from_model(m)
    F = len(columns(m.feature_set))
    mid = (r.p_lo + r.p_hi) / 2
    span = r.p_hi - r.p_lo

    def rows(n, n_high):
        x = np.zeros((n, F))
        x[:, r.index] = mid
        x[:n_high, r.index[0]] = r.p_hi[0] + span[0]
        return x

    mon = InputMonitor(r, window_s=10.0, warn_share=0.2, min_answers=50)
    for k in range(10):                                  # 10 s at 1 Hz, 10 vehicles, 3 of them too high
        mon.add(100.0 + k, rows(10, 3))
    sh = mon.shares()
    assert sh["answers"] == 100 and sh["any"] == pytest.approx(0.3) and sh[r.names[0]] == pytest.approx(0.3)
    (a,) = mon.alerts()
    assert (a.column, a.side) == (r.names[0], "above") and a.share == pytest.approx(0.3)
    assert a.typical == pytest.approx(r.p_hi[0] + span[0]) and r.names[0] in a.text(10.0, "x")
    for k in range(10, 21):                              # then 11 s of input inside the ranges
        mon.add(100.0 + k, rows(10, 0))
    assert mon.shares()["any"] == 0.0 and mon.alerts() == []
    assert mon.total_answers == 210 and mon.total_outside == 30
    few = InputMonitor(r, min_answers=50)
    few.add(1.0, rows(10, 10))
    assert few.alerts() == []                            # not enough answers to say
    few.reset()
    assert few.shares()["answers"] == 0


def _lane_map():
    from driving_intention.paths import config_file
    return LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml"))     # 5 straight lanes, x -50 ... 700 m


@pytest.mark.parametrize("speed,expect", [(12.0, False), (25.0, False), (50.0, True)])
def test_predictor_feeds_the_monitor_with_the_answered_vehicles(speed, expect):
    """The default model on traffic at US-101's speeds: nothing to say, v read by the decision; at 25 m/s
    (within the simulated training roads, above the real ones): nothing to say, every answer decided by
    the fallback without v; at 50 m/s (180 km/h, faster than every road it was trained on): v is above
    the range."""
    model = load_model(default_model_path())
    pred = OnlinePredictor(model, _lane_map(), OnlineConfig())
    ids = [f"v{i}" for i in range(8)]
    for k in range(120):                                 # 12 s at 10 Hz
        t = 1000.0 + 0.1 * k
        x = np.arange(8) * 25.0 + speed * 0.1 * k
        y = -((np.arange(8) % 3) + 1.5) * 3.6576          # the centres of lanes 2, 3, 4
        pred.update(t, Batch(ids, x, y, np.zeros(8), np.full(8, speed), np.full(8, 4.5), np.full(8, 1.8)))
    sh = pred.monitor.shares()
    assert sh["answers"] > 50
    alerts = pred.monitor.alerts()
    if expect:
        assert sh["v"] == 1.0 and [(a.column, a.side) for a in alerts] == [("v", "above")]
    else:
        assert sh["any"] < 0.2 and alerts == []
    n = pred.counters["predictions"]
    assert n > 50
    assert pred.counters["decided_without_context"] == (0 if speed < model.decision_arrays["ctx_hi"][0] else n)


def test_fit_check_tells_a_road_that_fits_from_one_that_does_not(tmp_path):
    """fit-check feeds a dataset through the node's core: a road at US-101's speeds fits the default; the
    same road at 50 m/s has v above the training range for (nearly) every answer; the portable model,
    which does not read v, fits both."""
    from driving_intention.fit_check import fit_check, format_fit
    from test_samples import CENTRE, scene, track
    slow = scene(*[track(f"a{i}", 0, 12, lambda t, i=i: CENTRE[i % 3], speed=10.0) for i in range(6)])
    fast = scene(*[track(f"a{i}", 0, 12, lambda t, i=i: CENTRE[i % 3], speed=50.0) for i in range(6)])
    for tr, off in zip(slow.tracks + fast.tracks, list(range(6)) * 2):
        tr.x = tr.x + 40.0 * off                    # apart along the road
    default = load_model(default_model_path())
    r_slow, r_fast = fit_check([slow], default), fit_check([fast], default)
    assert r_slow["answers"] > 100 and r_fast["answers"] > 100      # (the fast ones leave the 500 m map)
    v = [f["name"] for f in r_slow["features"]].index("v")
    assert r_slow["outside_share"] == 0.0 and r_fast["features"][v]["above_share"] == 1.0
    # the default reads v up to its real training speeds: at 10 m/s always, at 50 m/s never (the fallback)
    assert r_slow["decided_without"] == ["v"] and r_slow["decided_without_share"] == 0.0
    assert r_fast["decided_without_share"] == 1.0 and "decided without v" in format_fit(r_fast)
    assert r_fast["outside_share"] == 1.0 and "v " in format_fit(r_fast)
    from driving_intention.paths import portable_model_path
    assert fit_check([fast], load_model(portable_model_path()))["outside_share"] == 0.0
