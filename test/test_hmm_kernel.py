"""The compiled backward recursion (models/_hmm.c) and the scorer's numpy recursions give the same suffix
log-likelihoods: for any number of states and components, missing steps, repeated and whole-window suffixes,
emissions over hundreds of nats and emissions that are zero; bad arguments to the kernel raise, never crash.
(test_models.py runs the scorer's own tests through each recursion too.)"""
from __future__ import annotations

import shutil

import numpy as np
import pytest

import driving_intention.models.scorer as scorer_mod
from driving_intention.models import Scorer
from helpers import small_model

hmm = pytest.importorskip("driving_intention.models._hmm", reason="models/_hmm.c is not built (no C compiler?)")


def test_the_extension_is_built_where_a_compiler_is():
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler on this machine: the numpy recursion runs")
    assert scorer_mod._hmm is not None


def _numpy(sc, logb, ok, ks, monkeypatch, finite=False):
    with monkeypatch.context() as m:
        m.setattr(scorer_mod, "_hmm", None)
        return sc.suffix_loglik(logb, ok, ks, finite)


def _scorer(Q, C, rng, kind="continuous"):
    sc = Scorer(small_model(kind, Q=Q))
    if C != sc.C:              # more components: random transition matrices and start distributions
        sc.C = C
        sc.trans = rng.dirichlet(np.ones(Q), size=(C, Q))
        sc.start = rng.dirichlet(np.ones(Q), size=C)
        sc.log_trans, sc.log_start = np.log(sc.trans), np.log(sc.start)
    return sc


@pytest.mark.parametrize("Q,C", [(1, 3), (2, 15), (3, 3), (5, 7)])
def test_compiled_equals_numpy_with_missing_steps_and_any_suffixes(Q, C, rng, monkeypatch):
    sc = _scorer(Q, C, rng)
    N, T = 60, 9
    logb = rng.normal(-8, 6, (N, T, C, Q))
    ok = rng.random((N, T)) > 0.25
    ok[:5] = False                                   # windows without any step
    ok[5:10, -3:] = False                            # windows whose short suffixes have no step
    logb[~ok] = np.nan                               # what a missing step holds in the node's ring
    for ks in ([9, 3, 1], [9], [1], [5, 5, 2], [9, 8, 7, 6, 5, 4, 3, 2, 1]):
        got = sc.suffix_loglik(logb, ok, ks)
        ref = _numpy(sc, logb, ok, ks, monkeypatch)
        np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-10)
        assert np.isnan(got[:5]).all()


def test_underflowing_windows_come_back_from_the_log_space_recursion(rng):
    # emissions hundreds of nats apart and transitions that all but forbid a change of state: the kernel
    # leaves those windows to the log-space recursion, whose results the scorer returns
    sc = _scorer(3, 3, rng)
    sc.trans = np.broadcast_to(np.eye(3) * (1 - 1e-290) + 1e-290 / 3, sc.trans.shape).copy()
    sc.log_trans = np.log(sc.trans)
    logb = rng.normal(-50, 400, (40, 9, 3, 3))
    b = np.empty_like(logb)
    m = np.empty((40, 9, 3))
    hmm.scale(logb, np.ones((40, 9), bool), b, m, 40, 9, 3, 3)
    raw = np.empty((40, 3, 3))
    hmm.suffix(np.exp(b), m, sc.trans, sc._pis(9), np.array([0, 6, 8]), raw, 40, 9, 3, 3)
    assert np.isnan(raw).any(axis=(1, 2)).sum() > 10          # the kernel gave those up
    got = sc.suffix_loglik(logb, None, [9, 3, 1])
    for j, k in enumerate([9, 3, 1]):
        ref = sc._forward_log(logb[:, 9 - k:], sc._start_after(9 - k))
        np.testing.assert_allclose(got[:, :, j], ref, rtol=1e-9, atol=1e-6)


def test_zero_emissions_of_every_state_at_a_used_step(rng, monkeypatch):
    # a discrete model's code that no state of one component emits: log b = -inf for its states at a step the
    # caller says is used (finite=True skips the check that would count it missing); the window's likelihood
    # is 0 (log -inf) under that component, by the kernel and by numpy alike
    sc = _scorer(2, 3, rng)
    logb = rng.normal(-3, 1, (8, 9, 3, 2))
    logb[2, 4, 1, :] = -np.inf
    ok = np.ones((8, 9), bool)
    got = sc.suffix_loglik(logb, ok, [9, 3], finite=True)
    ref = _numpy(sc, logb, ok, [9, 3], monkeypatch, finite=True)
    assert got[2, 1, 0] == -np.inf == ref[2, 1, 0]
    np.testing.assert_allclose(np.delete(got.reshape(-1), 2 * 6 + 1 * 2), np.delete(ref.reshape(-1), 2 * 6 + 1 * 2),
                               rtol=1e-12)


def _args(N=4, T=9, C=3, Q=2):
    return [np.zeros((N, T, C, Q)), np.zeros((N, T, C)), np.full((C, Q, Q), 0.5), np.full((T, C, Q), 0.5),
            np.array([0, 6], dtype=np.int64), np.empty((N, C, 2)), N, T, C, Q]


@pytest.mark.parametrize("bad", [
    lambda a: a.__setitem__(0, np.zeros((4, 9, 3, 3))),               # b of another size
    lambda a: a.__setitem__(1, np.zeros((4, 9, 3), dtype=np.float32)),  # m not float64
    lambda a: a.__setitem__(2, np.full((3, 2, 2), 0.5)[:, ::-1]),      # trans not contiguous
    lambda a: a.__setitem__(4, np.array([0, 9], dtype=np.int64)),      # a start outside the window
    lambda a: a.__setitem__(4, np.array([-1], dtype=np.int64)),
    lambda a: a.__setitem__(4, np.zeros(0, dtype=np.int64)),           # no suffix
    lambda a: a.__setitem__(4, np.array([0.0, 6.0])),                  # starts not int64
    lambda a: a.__setitem__(5, np.empty((4, 3, 1))),                   # out too small
    lambda a: a.__setitem__(5, bytes(4 * 3 * 2 * 8)),                  # out read-only
    lambda a: a.__setitem__(9, 65),                                    # more states than the kernel holds
    lambda a: a.__setitem__(6, -1),
])
def test_bad_arguments_raise(bad):
    a = _args()
    bad(a)
    with pytest.raises((ValueError, TypeError, BufferError)):
        hmm.suffix(*a)


def test_scale_marks_unused_steps_and_bad_arguments_raise():
    logb = np.arange(2 * 3 * 2 * 2, dtype=np.float64).reshape(2, 3, 2, 2)
    ok = np.array([[1, 0, 1], [1, 1, 0]], dtype=bool)
    d, m = np.empty_like(logb), np.empty((2, 3, 2))
    hmm.scale(logb, ok, d, m, 2, 3, 2, 2)
    np.testing.assert_array_equal(m[ok], logb.max(axis=3)[ok])
    np.testing.assert_array_equal(d[ok], (logb - logb.max(axis=3, keepdims=True))[ok])
    assert not d[~ok].any() and not m[~ok].any()                      # a step not used: log b = 0
    with pytest.raises(ValueError):
        hmm.scale(logb, ok, d, m, 2, 3, 2, 3)
    with pytest.raises(TypeError):
        hmm.scale(logb, ok.astype(np.int64), d, m, 2, 3, 2, 2)


def test_more_states_than_the_kernel_holds_run_the_numpy_recursion(rng, monkeypatch):
    # 70 states: beyond the kernel's 64, the scorer takes numpy's recursion instead of raising
    sc = _scorer(70, 2, rng)
    logb = rng.normal(-3, 1, (5, 9, 2, 70))
    got = sc.suffix_loglik(logb, None, [9, 1])
    np.testing.assert_allclose(got, _numpy(sc, logb, None, [9, 1], monkeypatch), rtol=1e-12)
