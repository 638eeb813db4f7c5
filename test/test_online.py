"""OnlinePredictor (the node's core, no ROS): the class log-prior shift of the parameter log_prior."""
from __future__ import annotations

import numpy as np
import pytest

from driving_intention.lanes import NGSIM_LANE_WIDTH_M, ngsim_lane_map
from driving_intention.models import load_model
from driving_intention.online import STATUS_OK, Batch, OnlineConfig, OnlinePredictor
from driving_intention.paths import default_model_path


def _run(log_prior):
    """Three vehicles for 5 s at 10 Hz, one of them drifting left; the answers of the last message."""
    op = OnlinePredictor(load_model(default_model_path()), ngsim_lane_map(),
                         OnlineConfig(log_prior=log_prior))
    ans = None
    for k in range(51):
        t = 1000.0 + 0.1 * k
        y_mid = -2.5 * NGSIM_LANE_WIDTH_M
        ys = [y_mid, y_mid - 0.5 * NGSIM_LANE_WIDTH_M, y_mid + 0.03 * k]
        xs = [20.0 + 15 * 0.1 * k, 60.0 + 14 * 0.1 * k, 100.0 + 16 * 0.1 * k]
        ans = op.update(t, Batch.of(["a", "b", "c"], xs, ys, [0.0, 0.0, 0.06], [15.0, 14.0, 16.0],
                                    [4.5] * 3, [1.8] * 3))
    assert np.all(ans.status == STATUS_OK), ans.reasons
    return ans.prob


def test_log_prior_shifts_the_class_odds_of_the_trained_decision():
    base = _run(None)
    shifted = _run([1.0, 0.5, 0.0])
    np.testing.assert_allclose(shifted.sum(axis=1), 1.0, atol=1e-12)
    assert not np.allclose(base, shifted)
    both = (base > 0) & (shifted > 0)
    ratio = np.where(both, shifted / np.where(both, base, 1.0), np.nan)
    # p'(c) / p'(keep) = exp(s_c) p(c) / p(keep)
    np.testing.assert_allclose(ratio[:, 0] / ratio[:, 2], np.e ** 1.0, rtol=1e-9)
    np.testing.assert_allclose(ratio[:, 1] / ratio[:, 2], np.e ** 0.5, rtol=1e-9)
    # a class the lane topology rules out stays at 0
    assert np.array_equal(base == 0, shifted == 0)


def test_log_prior_of_zeros_is_the_trained_decision():
    np.testing.assert_array_equal(_run(None), _run([0.0, 0.0, 0.0]))


@pytest.mark.parametrize("bad", [[1.0, 2.0], [float("nan"), 0, 0], "x"])
def test_bad_log_prior_is_refused(bad):
    from driving_intention.online import ConfigError
    with pytest.raises(ConfigError, match="log_prior"):
        OnlinePredictor(load_model(default_model_path()), ngsim_lane_map(), OnlineConfig(log_prior=bad))
