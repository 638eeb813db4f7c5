"""The live history's smoothed states are resample.states_at over each vehicle's whole observation
window, at any feed rate (2-100 Hz, jittered, with gaps): VehicleHistory.states hands states_at only
the newest observations the queries reach."""
from __future__ import annotations

import numpy as np
import pytest

from driving_intention.online.history import VehicleHistory
from driving_intention.resample import states_at

FIELDS = ("x", "y", "heading", "speed", "covered", "exact", "extrapolated")


@pytest.mark.parametrize("rate_hz", [2.0, 10.0, 25.0, 50.0, 100.0])
def test_states_equal_states_at_over_the_whole_window(rate_hz):
    rng = np.random.default_rng(int(rate_hz))
    n, K = 12, 64
    H = VehicleHistory(n_feat=4, C=3, Q=2, history_len=K, ring=48, capacity=4)     # grows while filling
    slots = H.slots_for([f"v{i}" for i in range(n)])
    t0 = 1000.0
    for step in range(3 * K):                    # the double buffer wraps several times
        t = t0 + step / rate_hz + rng.uniform(-0.2, 0.2) / rate_hz
        here = rng.random(n) > 0.15              # vehicles missing from some messages (gaps)
        vals = np.column_stack([rng.normal(0, 50, n), rng.normal(0, 5, n), np.ones(n), np.zeros(n),
                                np.where(rng.random(n) < 0.05, np.nan, rng.uniform(0, 30, n))])
        H.append(slots[here], t, vals[here])
        if step % 7 == 0 and step:
            q = t - rng.uniform(-0.3, 0.8, n)    # ahead of the newest (extrapolated) and behind it
            got = H.states(slots, q, 0.5, 1.0, 0.5)
            ot, ov = H.window(slots)
            want = states_at(ot, ov, q, 0.5, 1.0, 0.5)
            for f in FIELDS:
                np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f"{f} at step {step}")


def test_states_of_no_vehicles_and_of_vehicles_without_observations():
    H = VehicleHistory(n_feat=4, C=3, Q=2, history_len=8, ring=8, capacity=4)
    none = H.states(np.zeros(0, dtype=np.int64), np.zeros(0), 0.5, 1.0, 0.5)
    assert all(getattr(none, f).shape == (0,) for f in FIELDS)
    slots = H.slots_for(["a", "b"])                       # tracked, nothing observed yet
    st = H.states(slots, np.array([10.0, 10.0]), 0.5, 1.0, 0.5)
    assert not st.covered.any() and np.all(np.isnan(st.x))
