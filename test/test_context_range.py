"""The decision's context read only within its training range (issue 17): training settings
decision_context_range (the quantile) and decision_context_real (the context part on real windows only;
decision_context_sim_in_range: plus the simulated ones inside the real range),
the fallback on the evidence alone for every other window, its arrays in the model file."""
from __future__ import annotations

import numpy as np
import pytest

from driving_intention.models import decision as dec
from driving_intention.models.model import ModelError
from driving_intention.models.modelfile import load_model, save_model
from driving_intention.models.scorer import Scorer
from driving_intention.models.train import SettingsError, train
from driving_intention.samples import KEEP, SampleSet

from helpers import context_settings, real_and_simulated

V = 0                                            # the speed column of target.v1


def _probs(model, samples):
    return Scorer(model).score(samples.X, has_left=samples.has_left, has_right=samples.has_right).prob


def test_inside_the_range_the_context_part_decides_outside_the_fallback(tmp_path):
    real, _, both = real_and_simulated()
    m = train(both, context_settings(decision_context_range=[0.05, 0.95]))
    A = m.decision_arrays
    v = both.X[:, :, V]
    assert m.decision["context_range"] == [0.05, 0.95]
    assert np.allclose([A["ctx_lo"][0], A["ctx_hi"][0]], np.quantile(v, [0.05, 0.95]))
    # windows to test: real ones (inside), others shifted above the range, one with a single step below
    probe = real.subset(np.arange(len(real)) < 40)
    probe.X = probe.X.copy()
    probe.X[10:20, :, V] = A["ctx_hi"][0] + 1.0
    probe.X[20, 4, V] = A["ctx_lo"][0] - 0.01
    raw_inside = np.all((probe.X[:, :, V] >= A["ctx_lo"][0]) & (probe.X[:, :, V] <= A["ctx_hi"][0]), axis=1)
    assert raw_inside.sum() >= 5 and (~raw_inside).sum() >= 11

    sc = Scorer(m)
    F = probe.X.shape[2]
    logb = sc.log_emissions(probe.X.reshape(-1, F)).reshape(len(probe), 9, sc.C, sc.Q)
    ok = np.ones((len(probe), 9), bool)
    f = dec.features(m, sc.suffix_loglik(logb, ok, dec.suffix_steps(m, 9)), dec.context_features(m, probe.X, ok))
    assert np.array_equal(dec.context_inside(m, f), raw_inside)

    p = _probs(m, probe)
    # the fallback: softmax of the evidence part of f; the context part: regression + MLP members
    n_ev = A["fb_W"].shape[1]
    assert n_ev == f.shape[1] - 9
    fb = dec.softmax(f[:, :n_ev] @ A["fb_W"].T + A["fb_b"])
    ctx = dec._regression_and_members(m, f, None)
    assert np.allclose(p[~raw_inside], fb[~raw_inside], atol=1e-12)
    assert np.allclose(p[raw_inside], ctx[raw_inside], atol=1e-12)
    assert not np.allclose(fb[~raw_inside], ctx[~raw_inside], atol=1e-3)     # the two parts differ

    # what the node counts: the rows decided with the context, from the scorer's extra output
    ex: dict = {}
    sc.decide_logb(logb, ok, probe.has_left, probe.has_right, rows=probe.X, extra=ex)
    assert np.array_equal(ex["context_read"], raw_inside)

    path = save_model(m, tmp_path / "gated.npz")
    back = load_model(path)
    assert back.model_id() == m.model_id()
    assert np.array_equal(_probs(back, probe), p)


def test_a_model_without_a_range_reads_its_context_everywhere():
    _, _, both = real_and_simulated()
    m = train(both, context_settings())
    assert "context_range" not in m.decision and "fb_W" not in m.decision_arrays
    f = np.zeros((3, dec.n_features(m)))
    assert dec.context_inside(m, f) is None
    ex: dict = {}
    sc = Scorer(m)
    X = both.X[:5]
    logb = sc.log_emissions(X.reshape(-1, X.shape[2])).reshape(5, 9, sc.C, sc.Q)
    sc.decide_logb(logb, rows=X, extra=ex)
    assert ex["context_read"] is None


def test_the_context_part_trained_on_real_windows_is_the_real_only_model():
    """decision_context_real with the HMMs on real windows only: the regression, the MLP members and the
    context scaling are those of the model trained on the real windows alone, bit for bit; the
    simulated windows only reach the fallback."""
    real, _, both = real_and_simulated()
    s = context_settings(decision_context_range=[0.0, 1.0], decision_context_real=True, sim_hmm_share=0.0)
    gated = train(both, s)
    alone = train(real, s)
    for k in ("W", "b", "ctx_mean", "ctx_scale", "ctx_lo", "ctx_hi", "mlp_W1", "mlp_b1", "mlp_W2", "mlp_b2"):
        assert np.array_equal(gated.decision_arrays[k], alone.decision_arrays[k]), k
    assert np.array_equal(gated.means, alone.means)
    assert gated.meta["decision_fit"]["context_windows"] == len(real)
    assert gated.meta["decision_fit"]["fallback"]["windows"] == len(both)
    assert not np.array_equal(gated.decision_arrays["fb_W"], alone.decision_arrays["fb_W"])
    # quantiles 0 and 1: the range is the real windows' whole range, so every simulated window falls back
    assert gated.decision_arrays["ctx_lo"][0] == real.X[:, :, V].min()
    assert gated.decision_arrays["ctx_hi"][0] == real.X[:, :, V].max()


def test_simulated_windows_inside_the_real_range_also_train_the_context_part():
    """decision_context_sim_in_range: the range still comes from the real windows, and the context part
    trains on the real windows plus the simulated ones inside that range (which it decides at run time)."""
    real, sim, _ = real_and_simulated()
    sim.X = sim.X.copy()
    sim.X[::2, :, V] -= 12.0                      # half of the simulated windows at the real speeds
    both = SampleSet.concat([real, sim])
    base = dict(decision_context_range=[0.0, 1.0], decision_context_real=True, sim_hmm_share=0.0)
    only_real = train(both, context_settings(**base))
    m = train(both, context_settings(**base, decision_context_sim_in_range=True))
    A = m.decision_arrays
    for k in ("ctx_lo", "ctx_hi", "ctx_mean", "ctx_scale", "fb_W", "fb_b"):
        assert np.array_equal(A[k], only_real.decision_arrays[k]), k
    v = sim.X[:, :, V]
    inside = np.all((v >= A["ctx_lo"][0]) & (v <= A["ctx_hi"][0]), axis=1)
    n_in = int(inside.sum())
    assert 0 < n_in < len(sim)                    # the case is a real one: some inside, some out
    assert m.meta["decision_fit"]["context_windows"] == len(real) + n_in
    assert not np.array_equal(A["W"], only_real.decision_arrays["W"])
    # ... and only the simulated lane changes up to a prediction time (keep windows all)
    h_max = 1.0
    near = train(both, context_settings(**base, decision_context_sim_in_range=True, decision_context_sim_max_h=h_max))
    far = (sim.y != KEEP) & ~(sim.h <= h_max)
    assert (inside & far).sum() > 0
    assert near.meta["decision_fit"]["context_windows"] == len(real) + int((inside & ~far).sum())


@pytest.mark.parametrize("kw, msg", [
    (dict(decision_context=[], decision_context_range=[0, 0.99]), "needs decision_context"),
    (dict(decision_context_range=0.01), "two quantiles"),
    (dict(decision_context_range=[0.5, 0.5]), "two quantiles"),
    (dict(decision_context_range=[0, 1.01]), "two quantiles"),
    (dict(decision_context_range=[True, 0.9]), "two quantiles"),
    (dict(decision_context_real=True), "needs decision_context_range"),
    (dict(decision_context_range=[0, 1], decision_context_sim_in_range=True), "needs decision_context_real"),
    (dict(decision_context_range=[0, 1], decision_context_real=True, decision_context_sim_max_h=1.0),
     "needs decision_context_sim_in_range"),
    (dict(decision_context_range=[0, 1], decision_context_real=True, decision_context_sim_in_range=True,
          decision_context_sim_max_h=-1), "prediction time"),
])
def test_settings_refuse_a_bad_range(kw, msg):
    with pytest.raises(SettingsError, match=msg):
        context_settings(**kw)


@pytest.mark.parametrize("change, msg", [
    (lambda m: m.decision_arrays.pop("fb_W"), "needs the array decision.fb_W"),
    (lambda m: m.decision_arrays.__setitem__("fb_b", np.zeros(4)), r"fb_b must be finite with shape \(3,\)"),
    (lambda m: m.decision_arrays.__setitem__("ctx_lo", m.decision_arrays["ctx_hi"] + 1), "must not exceed"),
    (lambda m: m.decision_arrays.__setitem__("ctx_hi", np.array([np.nan])), "ctx_hi must be finite"),
    (lambda m: m.decision.pop("context_range"), "given without decision.context_range"),
    (lambda m: m.decision.__setitem__("context_range", [0.9, 0.1]), "two quantiles"),
])
def test_model_files_with_a_broken_range_are_refused(tmp_path, change, msg):
    _, _, both = real_and_simulated()
    m = train(both, context_settings(decision_context_range=[0.05, 0.95]))
    change(m)
    with pytest.raises(ModelError, match=msg):
        m.validate()
