"""The logistic decision's context columns: feature columns (e.g. the speed v) the decision reads at
every window step next to the HMM evidence (models/decision.py)."""
from __future__ import annotations

import numpy as np
import pytest

from driving_intention.models import ModelError, load_model, save_model
from driving_intention.models import decision as dec
from driving_intention.models.scorer import Scorer
from driving_intention.models.train import SettingsError, TrainSettings, train
from driving_intention.samples import KEEP

from helpers import synthetic_samples


def _samples():
    """Lane changers drive slower than lane keepers; the HMMs see only theta, d1, d2."""
    s = synthetic_samples(n_per_class=40, seed=3)
    rng = np.random.default_rng(5)
    v = np.where(s.y == KEEP, 17.0, 12.0)[:, None] + rng.normal(0, 1.0, (len(s), 9))
    s.X[:, :, 0] = v
    return s


def _settings(**kw):
    base = dict(kind="continuous", states=2, mixtures=1, columns=["theta", "d1", "d2"], decision="logistic",
                suffix_steps=[9, 1], decision_C=1.0, lc_weight=1.0, n_iter=5, n_jobs=1, seed=0)
    base.update(kw)
    return TrainSettings(**base).validate()


@pytest.fixture(scope="module")
def models():
    s = _samples()
    return s, train(s, _settings(decision_context=["v"])), train(s, _settings())


def test_context_model_records_its_columns_and_reads_the_speed(models):
    s, ctx, plain = models
    assert ctx.decision["context_columns"] == [0] and ctx.decision["context_names"] == ["v"]
    assert ctx.decision["context_steps"] == 9
    assert ctx.decision_arrays["W"].shape == (3, dec.n_features(plain) + 9)
    # same windows, only the speed changed: the context model's answer moves, the plain one's does not
    w = s.X[s.y == KEEP][:20].copy()
    slow = w.copy()
    slow[:, :, 0] = 10.0
    p_ctx, p_ctx_slow = Scorer(ctx).score(w).prob, Scorer(ctx).score(slow).prob
    p_plain, p_plain_slow = Scorer(plain).score(w).prob, Scorer(plain).score(slow).prob
    np.testing.assert_allclose(p_plain, p_plain_slow)
    assert np.all(p_ctx_slow[:, KEEP] < p_ctx[:, KEEP])
    np.testing.assert_allclose(p_ctx.sum(axis=1), 1.0, atol=1e-12)


def test_context_helps_where_the_speed_carries_the_class(models):
    s, ctx, plain = models
    test = _samples()                      # same generator: the speed separates the classes
    test.X[:, :, 1:] = test.X[::-1, :, 1:]  # lateral motion scrambled: only v is left to tell
    y = test.y                             # the labels still follow v
    acc = lambda m: float(np.mean(Scorer(m).score(test.X).prob.argmax(1) == y))  # noqa: E731
    keep_vs_change = lambda m: float(np.mean((Scorer(m).score(test.X).prob.argmax(1) == KEEP) == (y == KEEP)))  # noqa: E731
    assert keep_vs_change(ctx) > 0.9
    assert keep_vs_change(ctx) > keep_vs_change(plain) + 0.2
    assert acc(ctx) > acc(plain)


def test_missing_steps_take_the_mean_of_the_present_ones(models):
    _, ctx, _ = models
    rows = np.tile(np.array([14.0, 0.0, 1.8, 1.8])[None, None, :], (2, 9, 1))
    rows[0, :, 0] = np.arange(9) + 10.0
    present = np.ones((2, 9), bool)
    present[0, [2, 5]] = False
    rows[0, [2, 5]] = np.nan
    z = dec.context_features(ctx, rows, present)
    m, sd = ctx.decision_arrays["ctx_mean"][0], ctx.decision_arrays["ctx_scale"][0]
    v = np.arange(9) + 10.0
    filled = v.copy()
    filled[[2, 5]] = np.delete(v, [2, 5]).mean()
    np.testing.assert_allclose(z[0], np.clip((filled - m) / sd, -dec.CTX_CLIP, dec.CTX_CLIP))
    np.testing.assert_allclose(z[1], np.clip((14.0 - m) / sd, -dec.CTX_CLIP, dec.CTX_CLIP))
    # an absurd speed is clipped, not extrapolated
    rows[1, :, 0] = 1e6
    assert np.all(dec.context_features(ctx, rows, present)[1] == dec.CTX_CLIP)


def test_scoring_a_context_model_without_rows_is_an_error(models):
    s, ctx, _ = models
    sc = Scorer(ctx)
    N, T, F = 4, 9, s.X.shape[2]
    logb = sc.log_emissions(s.X[:N].reshape(-1, F)).reshape(N, T, sc.C, sc.Q)
    with pytest.raises(ValueError, match="context columns"):
        sc.decide_logb(logb)
    _, p, _ = sc.decide_logb(logb, rows=s.X[:N])
    np.testing.assert_allclose(p, sc.score(s.X[:N]).prob)


def test_round_trip_and_broken_context_is_refused(models, tmp_path):
    s, ctx, _ = models
    back = load_model(save_model(ctx, tmp_path / "ctx.npz"))
    np.testing.assert_array_equal(Scorer(back).score(s.X).prob, Scorer(ctx).score(s.X).prob)
    import copy
    for change, msg in [
        (lambda m: m.decision.update(context_columns=[7]), "context_columns"),
        (lambda m: m.decision.update(context_columns=[0, 0]), "context_columns"),
        (lambda m: m.decision.update(context_steps=0), "context_steps"),
        (lambda m: m.decision.update(context_names=["theta"]), "context_names"),
        (lambda m: m.decision_arrays.update(ctx_scale=np.array([-1.0])), "ctx_scale"),
        (lambda m: m.decision_arrays.update(ctx_mean=np.array([np.nan])), "ctx_mean"),
        (lambda m: m.decision_arrays.pop("ctx_mean"), "ctx_mean"),
    ]:
        bad = copy.deepcopy(ctx)
        change(bad)
        with pytest.raises(ModelError, match=msg):
            bad.validate()


def test_settings_refuse_unknown_context_columns():
    with pytest.raises(SettingsError, match="decision_context"):
        _settings(decision_context=["speed"])
    with pytest.raises(SettingsError, match="decision_context"):
        _settings(decision="bayes", decision_context=["v"])


def test_mlp_members_at_runtime_equal_scikit_learn(rng):
    from types import SimpleNamespace

    from driving_intention.models.train import fit_mlp_members

    f = rng.normal(0, 1, (300, 5))
    y = np.where(f[:, 0] + 0.5 * f[:, 1] ** 2 > 1, 0, np.where(f[:, 2] > 0.8, 1, 2))
    mu, sd = f.mean(0), f.std(0)
    fz = (f - mu) / sd
    holder = SimpleNamespace(decision={"type": "logistic"}, decision_arrays={}, meta={})
    fitted = fit_mlp_members(holder, fz, mu, sd, y, np.ones(len(y)),
                             TrainSettings(decision="logistic", decision_mlp=2, decision_mlp_hidden=8))
    assert holder.decision["mlp_members"] == 2 and len(fitted) == 2
    logits = dec.mlp_logits(holder, f)
    for i, m in enumerate(fitted):
        np.testing.assert_allclose(np.exp(dec.log_softmax(logits[i])), m.predict_proba(fz), atol=1e-10)
    # two classes only: the single logistic output becomes two logits, the third class gets ~0
    y2 = np.where(y == 1, 2, y)
    holder2 = SimpleNamespace(decision={"type": "logistic"}, decision_arrays={}, meta={})
    (m2,) = fit_mlp_members(holder2, fz, mu, sd, y2, np.ones(len(y)),
                            TrainSettings(decision="logistic", decision_mlp=1, decision_mlp_hidden=8))
    p = np.exp(dec.log_softmax(dec.mlp_logits(holder2, f)[0]))
    np.testing.assert_allclose(p[:, [0, 2]], m2.predict_proba(fz), atol=1e-10)
    assert np.all(p[:, 1] < 1e-9)


def test_context_model_with_mlp_members(models, tmp_path):
    s, _, _ = models
    m = train(s, _settings(decision_context=["v"], decision_mlp=2, decision_mlp_hidden=8))
    assert m.decision["mlp_members"] == 2
    p = Scorer(m).score(s.X).prob
    np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-12)
    back = load_model(save_model(m, tmp_path / "mlp.npz"))
    np.testing.assert_array_equal(Scorer(back).score(s.X).prob, p)
    import copy
    for change, msg in [(lambda d: d.decision_arrays.pop("mlp_W2"), "mlp_W2"),
                        (lambda d: d.decision_arrays.update(mlp_b1=np.zeros((2, 3))), "mlp_b1 has shape"),
                        (lambda d: d.decision.update(mlp_members=-1), "mlp_members"),
                        (lambda d: d.decision.update(mlp_members=0), "without decision.mlp_members")]:
        bad = copy.deepcopy(m)
        change(bad)
        with pytest.raises(ModelError, match=msg):
            bad.validate()


def test_node_window_rows_match_its_emissions_with_interpolated_steps():
    """The node's window rows (what the decision reads as context) are the rows whose emissions it
    scores, also where a step lies between two observations and is interpolated."""
    from driving_intention.lanes import NGSIM_LANE_WIDTH_M, ngsim_lane_map
    from driving_intention.online import Batch, OnlinePredictor
    from driving_intention.paths import default_model_path

    model = load_model(default_model_path())
    assert dec.context_columns(model), "the default model reads context columns"
    op = OnlinePredictor(model, ngsim_lane_map())
    y0 = -2.5 * NGSIM_LANE_WIDTH_M
    t = 500.0
    for k in range(20):                    # every 0.3 s: most 0.5 s steps fall between observations
        t = 500.0 + 0.3 * k
        ans = op.update(t, Batch.of(["a", "b"], [10 + 14 * 0.3 * k, 50 + 12 * 0.3 * k], [y0, y0 + 0.02 * k],
                                    [0.0, 0.05], [14.0 - 0.1 * k, 12.0], [4.5] * 2, [1.8] * 2))
    slots = op.history.slots_for(["a", "b"])
    kk = np.ascontiguousarray(op._window_k(t, 2))
    cov, exact, _, rows, logb, _, _ = op.history.gather(slots, kk)
    assert (cov & ~exact).sum() > 0 and cov.all()
    np.testing.assert_allclose(op.scorer.log_emissions(rows.reshape(-1, rows.shape[2])).reshape(logb.shape), logb,
                               rtol=1e-9, atol=1e-9)
    # the speeds the decision reads fall off as the vehicle slowed, interpolated in between
    v = rows[0, :, 0]
    assert np.all(np.diff(v) < 0)
    assert np.all(np.isfinite(ans.prob[ans.status == 0]))


def test_relative_context_reads_the_speed_profile_not_its_level():
    """decision_context_relative: the decision reads v minus its window mean: the same windows at any speed
    level give the same answer (a road with other speeds), a window that slows down another one; the
    model's input ranges then leave the level of v out."""
    from driving_intention.models.input_ranges import read_columns
    s = _samples()
    rng = np.random.default_rng(9)
    # lane changers slow down over the window, keepers hold their speed; the levels overlap
    slope = np.where(s.y == KEEP, 0.0, -0.4)[:, None] * np.arange(9)[None, :]
    s.X[:, :, 0] = rng.uniform(10, 20, (len(s), 1)) + slope + rng.normal(0, 0.1, (len(s), 9))
    rel = train(s, _settings(decision_context=["v"], decision_context_relative=True))
    assert rel.decision["context_relative"] is True and rel.decision_arrays["ctx_mean"] == pytest.approx([0.0], abs=1e-9)
    w = s.X[:30].copy()
    p = Scorer(rel).score(w).prob
    for shift in (-8.0, 15.0):
        faster = w.copy()
        faster[:, :, 0] += shift
        np.testing.assert_allclose(Scorer(rel).score(faster).prob, p, rtol=0, atol=1e-9)
    braking = w.copy()
    braking[:, :, 0] = 15.0 - 0.4 * np.arange(9)
    steady = w.copy()
    steady[:, :, 0] = 15.0
    assert np.all(Scorer(rel).score(braking).prob[:, KEEP] < Scorer(rel).score(steady).prob[:, KEEP])
    # the values relative to the window mean, missing steps at the mean (0)
    present = np.ones((2, 9), bool)
    present[1, 4] = False
    rows = np.tile(np.array([14.0, 0.0, 1.8, 1.8])[None, None, :], (2, 9, 1))
    rows[:, :, 0] = np.arange(9) + 10.0
    vals = dec.context_values(rel.decision, rows, present)[..., 0]
    np.testing.assert_allclose(vals[0], np.arange(9) - 4.0)
    assert vals[1, 4] == 0.0 and vals[1].sum() == pytest.approx(0.0)
    assert 0 not in read_columns(rel)                          # v's level is not an input of this model
    with pytest.raises(SettingsError):
        _settings(decision_context=["v"], decision_context_relative="yes")
