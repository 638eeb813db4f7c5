import io
import json
import pickle
import zipfile

import numpy as np
import pytest

from driving_intention.models import ModelError, Scorer, load_model, save_model
from driving_intention.models import continuous, discrete
from driving_intention.models.modelfile import FORMAT
from helpers import small_model, synthetic_samples


@pytest.mark.parametrize("kind", ["continuous", "discrete"])
def test_scorer_equals_hmmlearn(kind):
    m = small_model(kind)
    sc = Scorer(m)
    X = synthetic_samples(seed=7).X[:60]
    ll = sc.loglik(X)
    mod = continuous if kind == "continuous" else discrete
    for c in range(3):
        h = mod.to_hmmlearn(m, c)
        for i in range(len(X)):
            obs = sc.standardize(X[i]) if kind == "continuous" else sc.codes(X[i]).reshape(-1, 1)
            assert ll[i, c] == pytest.approx(h.score(obs), abs=1e-8)


def test_scaled_forward_equals_log_forward_and_survives_underflow(rng):
    sc = Scorer(small_model("continuous"))
    logb = rng.normal(-50, 400, (40, 9, sc.C, sc.Q))        # emissions spread over hundreds of nats
    lb = logb.copy()
    np.testing.assert_allclose(sc.forward(logb), sc._forward_log(lb), rtol=1e-10, atol=1e-8)
    sc.trans = sc.trans * 0 + np.eye(sc.Q)                  # no way between states: scaled form underflows
    sc.log_trans = np.log(np.where(sc.trans > 0, sc.trans, 1e-300))
    ll = sc.forward(logb)
    assert np.all(np.isfinite(ll))
    np.testing.assert_allclose(ll, sc._forward_log(lb), rtol=1e-9, atol=1e-6)   # and right, not only finite


def _recursion(path, monkeypatch):
    """The suffix likelihoods' recursion in use: compiled (models/_hmm.c), block-diagonal products (few
    states) or batched products (many states)."""
    import driving_intention.models.scorer as scorer_mod
    if path == "compiled":
        if scorer_mod._hmm is None:
            pytest.skip("models/_hmm.c is not built (no C compiler?)")
        return
    monkeypatch.setattr(scorer_mod, "_hmm", None)
    monkeypatch.setattr(scorer_mod, "BLOCK_MAX_Q", 99 if path == "block" else 0)


@pytest.mark.parametrize("path", ["compiled", "block", "batched"])
def test_suffix_likelihoods_survive_underflow(path, rng, monkeypatch):
    # emissions over hundreds of nats, then transitions that make the scaled recursion underflow: the
    # suffix likelihoods still equal the log-space forward algorithm on each suffix
    _recursion(path, monkeypatch)
    sc = Scorer(small_model("continuous"))
    logb = rng.normal(-50, 400, (40, 9, sc.C, sc.Q))
    for trans in (None, np.eye(sc.Q) * (1 - 1e-290) + 1e-290 / sc.Q):
        if trans is not None:
            sc.trans = np.broadcast_to(trans, sc.trans.shape).copy()
            sc.log_trans = np.log(sc.trans)
            sc.__dict__.pop("_block_mats", None)
            sc.__dict__.pop("_start_cache", None)
        got = sc.suffix_loglik(logb, None, [9, 3, 1])
        for j, k in enumerate([9, 3, 1]):
            ref = sc._forward_log(logb[:, 9 - k:], sc._start_after(9 - k))
            np.testing.assert_allclose(got[:, :, j], ref, rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("kind", ["continuous", "discrete"])
def test_finite_on_any_finite_input(kind, rng):
    sc = Scorer(small_model(kind))
    X = rng.normal(0, 1, (50, 9, 4)) * 10.0 ** rng.integers(-3, 12, (50, 1, 1))
    res = sc.score(X)
    assert np.all(np.isfinite(res.loglik))
    np.testing.assert_allclose(res.prob.sum(axis=1), 1.0)


def test_missing_steps_are_marginalised():
    m = small_model("continuous")
    sc = Scorer(m)
    X = synthetic_samples(seed=3).X[:5].copy()
    X[:, :3] = np.nan                           # 3 leading steps not observed
    part = sc.loglik(X)
    # exactly: the observed tail scored from the state distribution start @ A^3
    ref = Scorer(m)
    ref.start = np.einsum("cq,cqr->cr", m.startprob, np.stack([np.linalg.matrix_power(a, 3) for a in m.transmat]))
    ref.log_start = np.log(ref.start)
    np.testing.assert_allclose(part, ref.loglik(X[:, 3:]), atol=1e-9)
    # a gap in the middle: the two observed parts joined by A^2
    Y = synthetic_samples(seed=4).X[:5].copy()
    Y[:, 4:6] = np.nan
    assert np.all(np.isfinite(sc.loglik(Y)))
    Y[:] = np.nan
    res = sc.score(Y)
    assert np.all(np.isnan(res.loglik)) and np.all(np.isnan(res.prob)) and np.all(res.steps_used == 0)


@pytest.mark.parametrize("kind", ["continuous", "discrete"])
def test_round_trip(tmp_path, kind):
    m = small_model(kind)
    p = save_model(m, tmp_path / "m.npz")
    m2 = load_model(p)
    assert m2.model_id() == m.model_id()
    X = synthetic_samples(seed=5).X[:20]
    np.testing.assert_array_equal(Scorer(m).loglik(X), Scorer(m2).loglik(X))
    assert m2.meta["training"]["windows"]["keep"] > 0


def _rewrite(src, dst, change=None, drop=(), meta=None):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for k in drop:
        arrays.pop(k)
    if change:
        change(arrays)
    if meta is not None:
        header = json.loads(arrays["__meta__"].tobytes())
        meta(header)
        arrays["__meta__"] = np.frombuffer(json.dumps(header).encode(), dtype=np.uint8)
    np.savez(dst, **arrays)
    return dst


def _set(name, fn):
    def change(a):
        a[name] = fn(a[name].copy())
    return change


BROKEN = [
    ("version", dict(meta=lambda h: h.update(version=99)), "version 99 is not supported"),
    ("format", dict(meta=lambda h: h.update(format="other")), "format is 'other'"),
    ("kind", dict(meta=lambda h: h.update(kind="neural")), "kind must be one of"),
    ("feature set", dict(meta=lambda h: h.update(feature_set="nope")), "unknown feature set"),
    ("decision", dict(meta=lambda h: h.update(decision={"type": "magic"})), "decision type"),
    ("no meta", dict(drop=("__meta__",)), "no __meta__"),
    ("missing array", dict(drop=("transmat",)), "misses the array 'transmat'"),
    ("shape", dict(change=_set("transmat", lambda a: a[:, :2, :])), "transmat has shape"),
    ("nan", dict(change=_set("means", lambda a: np.where(a == a.flat[0], np.nan, a))), "means has non-finite"),
    ("negative", dict(change=_set("startprob", lambda a: a * np.array([[-1.0] + [1.0] * (a.shape[1] - 1)]))),
     "negative probabilities"),
    ("rows", dict(change=_set("transmat", lambda a: a * 1.5)), "rows must sum to 1"),
    ("zero variance", dict(change=_set("covars", lambda a: a * 0)), "covars must be positive"),
    ("scale", dict(change=_set("scale", lambda a: -a)), "scale must be positive"),
    ("columns", dict(change=_set("column_index", lambda a: a + 10)), "column_index must hold"),
    ("unknown array", dict(change=lambda a: a.update(extra=np.zeros(2))), "unknown arrays"),
    ("string array", dict(change=lambda a: a.update(mean=np.array(["a"] * a["mean"].size))), "dtype"),
]


@pytest.mark.parametrize("name, kw, msg", BROKEN, ids=[b[0] for b in BROKEN])
def test_broken_model_files_are_refused(tmp_path, name, kw, msg):
    src = save_model(small_model("continuous"), tmp_path / "ok.npz")
    bad = _rewrite(src, tmp_path / "bad.npz", **kw)
    with pytest.raises(ModelError, match=msg):
        load_model(bad)


def test_truncated_pickle_and_object_arrays_are_refused(tmp_path):
    src = save_model(small_model("discrete"), tmp_path / "ok.npz")
    data = src.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError, match="truncated or corrupt"):
        load_model(tmp_path / "trunc.npz")
    # a pickle disguised as .npz: refused before anything is unpickled
    marker = tmp_path / "executed"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    (tmp_path / "evil.npz").write_bytes(pickle.dumps(Evil()))
    with pytest.raises(ModelError, match="pickle"):
        load_model(tmp_path / "evil.npz")
    assert not marker.exists()
    # an .npz holding an object array (which would need pickle)
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["mean"] = np.array([Evil()], dtype=object)
    np.savez(tmp_path / "obj.npz", **arrays)
    with pytest.raises(ModelError, match="pickle"):
        load_model(tmp_path / "obj.npz")
    assert not marker.exists()
    with pytest.raises(ModelError, match="not found"):
        load_model(tmp_path / "none.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ModelError, match="not an .npz"):
        load_model(tmp_path / "text.npz")


def test_header_is_json(tmp_path):
    p = save_model(small_model("continuous"), tmp_path / "m.npz")
    with zipfile.ZipFile(p) as z:
        raw = np.load(io.BytesIO(z.read("__meta__.npy")), allow_pickle=False)
    h = json.loads(raw.tobytes())
    assert h["format"] == FORMAT and h["kind"] == "continuous" and "settings" in h["meta"]


def test_variance_floor_survives_degenerate_training_data():
    # a feature that is constant in every window of one class collapses a plain GMM-HMM
    s = synthetic_samples(seed=11)
    s.X[s.y == 0, :, 3] = 1.0
    from driving_intention.models.train import TrainSettings, train
    m = train(s, TrainSettings(kind="continuous", states=3, mixtures=2, n_iter=10, n_jobs=1, var_floor=0.01))
    assert m.covars.min() >= 0.01
    res = Scorer(m).score(s.X)
    assert np.all(np.isfinite(res.loglik))


@pytest.mark.parametrize("path", ["compiled", "block", "batched"])
@pytest.mark.parametrize("kind", ["continuous", "discrete"])
def test_suffix_likelihoods_by_backward_equal_forward_on_the_suffix(kind, path, rng, monkeypatch):
    # every recursion: compiled (the node's where built), block-diagonal products (few states) and batched
    # ones (many states)
    _recursion(path, monkeypatch)
    sc = Scorer(small_model(kind))
    X = synthetic_samples(seed=9).X[:40].copy()
    X[::5, :2] = np.nan                                   # some windows miss their first steps
    N, T, F = X.shape
    logb = sc.log_emissions(X.reshape(-1, F)).reshape(N, T, sc.C, sc.Q)
    ok = np.all(np.isfinite(logb), axis=(2, 3))
    got = sc.suffix_loglik(logb, ok, [9, 5, 3, 1])
    for j, k in enumerate([9, 5, 3, 1]):
        ref = sc.forward(logb[:, T - k:], ok[:, T - k:], start=sc._start_after(T - k))
        np.testing.assert_allclose(got[:, :, j], ref, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(got[:, :, 0], sc.loglik(X), rtol=1e-10, atol=1e-8)
