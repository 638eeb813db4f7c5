"""The compiled resampling rule (_resample.c) gives resample.states_at's numpy states to the last bit -- on
feeds of any rate, jittered, with gaps, empty places, unknown speeds, queries before, inside and after the
observations, with and without smoothing -- and bad arguments to it raise, never crash."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driving_intention import resample

kernel = pytest.importorskip("driving_intention._resample", reason="_resample.c is not built (no C compiler?)")
FIELDS = ("x", "y", "heading", "speed", "covered", "exact", "extrapolated")


def test_the_extension_is_built_where_a_compiler_is():
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler on this machine: the numpy rule runs")
    assert resample._resample is not None


def _windows(rng, P, K, dt, gap_share=0.05, empty_share=0.3, nan_share=0.1):
    steps = dt * np.clip(1 + rng.normal(0, 0.2, (P, K)), 0.1, None) + (rng.random((P, K)) < gap_share) * \
        rng.random((P, K)) * 1.5
    t = 1.7e9 + np.cumsum(steps, axis=1) + rng.random((P, 1)) * 100
    for p in np.flatnonzero(rng.random(P) < empty_share):
        t[p, :rng.integers(0, K + 1)] = -np.inf                  # empty places at the front (all of them too)
    vals = np.empty((P, K, 5))
    vals[..., 0] = rng.normal(5e5, 1e3, (P, K))
    vals[..., 1] = rng.normal(4e6, 1e3, (P, K))
    h = rng.uniform(-np.pi, np.pi, (P, K))
    vals[..., 2], vals[..., 3] = np.cos(h), np.sin(h)
    vals[..., 4] = np.where(rng.random((P, K)) < nan_share, np.nan, rng.uniform(0, 30, (P, K)))
    last = np.where(np.isfinite(t[:, -1]), t[:, -1], 1.7e9)
    q = last + rng.uniform(-2.0, 0.5, P)
    return t, vals, q


def _same(a, b):
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31), P=st.integers(0, 60), K=st.integers(1, 20),
       dt=st.sampled_from([0.02, 0.05, 0.1, 0.2, 0.5]), smooth_s=st.sampled_from([0.0, 0.1, 0.5, 1.0]),
       max_gap_s=st.sampled_from([0.1, 0.5, 1.0]), max_ex=st.sampled_from([0.0, 0.2, 0.5]))
def test_compiled_states_equal_numpy_bit_for_bit(seed, P, K, dt, smooth_s, max_gap_s, max_ex):
    rng = np.random.default_rng(seed)
    t, vals, q = _windows(rng, P, K, dt)
    n = resample.n_sub_steps(smooth_s)
    _same(resample._states_compiled(t, vals, q, n, 0.1, max_gap_s, max_ex),
          resample._states_numpy(t, vals, q, n, 0.1, max_gap_s, max_ex))


def test_queries_on_observations_between_and_beyond():
    # a 10 Hz track: a query on an observation (exact), between two (interpolated), just after the newest
    # (extrapolated), just before the first (moved back), far after (not covered)
    t = (1.0 + 0.1 * np.arange(12))[None, :].repeat(5, axis=0)
    vals = np.zeros((5, 12, 5))
    vals[..., 0] = 15.0 * t
    vals[..., 2] = 1.0
    vals[..., 4] = 15.0
    q = np.array([1.5, 1.55, 2.2, 0.95, 3.0])
    a = resample.states_at(t, vals, q, 0.0, 1.0, 0.2)
    _same(a, resample._states_numpy(t, vals, q, 1, 0.1, 1.0, 0.2))
    np.testing.assert_allclose(a.x[:4], 15.0 * q[:4])
    assert a.covered.tolist() == [True, True, True, True, False]
    assert a.exact.tolist() == [True, False, False, False, False]
    assert a.extrapolated.tolist() == [False, False, True, True, False]


def _args(P=3, K=4):
    return [np.zeros((P, K)), np.zeros((P, K, 5)), np.zeros(P), np.empty((5, P)), np.empty((3, P), dtype=bool),
            P, K, 5, 5, 0.1, 1.0, 0.2]


@pytest.mark.parametrize("i, value", [
    (0, np.zeros((3, 5))),                          # t of another size
    (1, np.zeros((3, 4, 5), dtype=np.float32)),     # vals not float64
    (2, np.zeros(6)[::2]),                          # q not contiguous
    (3, np.empty((4, 3))),                          # out too small
    (3, bytes(5 * 3 * 8)),                          # out read-only
    (4, np.empty((3, 3), dtype=np.int64)),          # flags not bool
    (7, 4),                                         # fewer than 5 values per observation
    (8, 65),                                        # more sub-times than the kernel holds
    (5, -1),
])
def test_bad_arguments_raise(i, value):
    a = _args()
    a[i] = value
    with pytest.raises((ValueError, TypeError, BufferError)):
        kernel.states(*a)
