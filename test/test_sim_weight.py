"""Windows from simulated data folders in training (issue 17): the source every window carries
(SampleSet.simulated, set by cli.load_samples from the folder's kind), the decision's sample weight of
simulated windows (training settings sim_weight, sim_lc_weight) and the share of them the HMMs train on
(sim_hmm_share)."""
from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from driving_intention.models.train import SettingsError, train
from driving_intention.samples import KEEP, SampleSet

from helpers import context_settings, real_and_simulated


def _same_model(a, b):
    A, B = a.arrays(), b.arrays()
    assert A.keys() == B.keys()
    for k in A:
        assert np.array_equal(A[k], B[k]), k
    assert a.decision == b.decision and a.model_id() == b.model_id()


def test_concat_and_subset_carry_the_source():
    real, sim, both = real_and_simulated()
    assert real.simulated is None                          # not known: counts as real
    assert both.simulated.dtype == bool and both.simulated.sum() == len(sim) and not both.simulated[:len(real)].any()
    sub = both.subset(np.arange(len(both)) % 3 == 0)
    assert np.array_equal(sub.simulated, both.simulated[::3])
    assert SampleSet.concat([real, real]).simulated is None


def test_sim_weight_one_trains_bit_identical_to_no_setting():
    """sim_weight 1 and sim_hmm_share 1 (the defaults) are today's training exactly, and a set that knows
    its simulated windows trains the same as one that does not."""
    _, _, both = real_and_simulated()
    unknown = dataclasses.replace(both, simulated=None)
    d = context_settings().to_dict()
    assert d["sim_weight"] == 1.0 and d["sim_hmm_share"] == 1.0
    assert d["sim_lc_weight"] is None
    plain = train(unknown, context_settings())
    _same_model(plain, train(both, context_settings(sim_weight=1.0, sim_hmm_share=1.0, sim_lc_weight=None)))
    _same_model(plain, train(both, context_settings()))
    assert train(both, context_settings()).meta["training"]["windows_simulated"]["hmm"] == \
        train(both, context_settings()).meta["training"]["windows_simulated"]["available"]


def test_sim_weight_reaches_the_regression_and_the_mlp_members(monkeypatch):
    from sklearn.linear_model import LogisticRegression
    from sklearn.neural_network import MLPClassifier

    _, sim, both = real_and_simulated()
    seen = {"lr": [], "mlp": []}
    for key, cls in (("lr", LogisticRegression), ("mlp", MLPClassifier)):
        orig = cls.fit

        def spy(self, X, y, sample_weight=None, _orig=orig, _key=key):
            seen[_key].append(None if sample_weight is None else np.asarray(sample_weight, float).copy())
            return _orig(self, X, y, sample_weight=sample_weight)
        monkeypatch.setattr(cls, "fit", spy)
    s = context_settings(sim_weight=0.25, lc_weight=0.5)
    m = train(both, s)
    base = np.where(both.y == KEEP, 1.0, 0.5)
    want = base * np.where(both.simulated, 0.25, 1.0)
    for key in ("lr", "mlp"):
        full = [w for w in seen[key] if w is not None and w.size == len(both)]
        assert full, key
        np.testing.assert_array_equal(full[-1], want)
    assert m.meta["decision_fit"]["sim_weight"] == 0.25
    # the weight moves the decision, not the HMMs
    ref = train(both, context_settings(lc_weight=0.5))
    for k in ("means", "covars", "transmat", "startprob", "mean", "scale"):
        assert np.array_equal(m.arrays()[k], ref.arrays()[k]), k
    assert not np.allclose(m.decision_arrays["W"], ref.decision_arrays["W"])
    # the simulated lane-change windows' own weight (sim_lc_weight), times sim_weight
    seen["lr"].clear()
    m = train(both, context_settings(sim_weight=0.5, lc_weight=0.5, sim_lc_weight=0.1))
    want = np.where(both.simulated, np.where(both.y == KEEP, 0.5, 0.05), base)
    np.testing.assert_allclose([w for w in seen["lr"] if w is not None and w.size == len(both)][-1], want, rtol=0,
                               atol=1e-15)
    assert m.meta["decision_fit"]["sim_lc_weight"] == 0.1


def test_sim_hmm_share_zero_trains_the_hmms_on_real_windows_only():
    real, sim, both = real_and_simulated()
    m = train(both, context_settings(sim_hmm_share=0.0))
    r = train(real, context_settings())
    for k in ("means", "covars", "transmat", "startprob", "mean", "scale"):
        assert np.array_equal(m.arrays()[k], r.arrays()[k]), k
    ws = m.meta["training"]["windows_simulated"]
    assert ws["hmm"] == {"left": 0, "right": 0, "keep": 0} and ws["available"]["keep"] == int(np.sum(sim.y == KEEP))
    half = train(both, context_settings(sim_hmm_share=0.5)).meta["training"]["windows_simulated"]
    for c in ("left", "right", "keep"):
        assert half["hmm"][c] == round(0.5 * half["available"][c])


@pytest.mark.parametrize("kw, msg", [({"sim_weight": 0}, "sim_weight must be a positive number"),
                                     ({"sim_weight": True}, "sim_weight must be a positive number"),
                                     ({"sim_hmm_share": 1.5}, "sim_hmm_share must be a number in 0..1"),
                                     ({"sim_lc_weight": -1}, "sim_lc_weight must be null, per_horizon or a positive"),
                                     ({"sim_weight": 0.5, "decision": "bayes", "decision_context": [],
                                       "decision_mlp": 0}, "sim_weight needs decision: logistic")])
def test_settings_refuse_bad_source_weights(kw, msg):
    with pytest.raises(SettingsError, match=msg):
        context_settings(**kw)


def test_load_samples_marks_windows_by_folder_kind(vehicles_dir, tmp_path, monkeypatch):
    """A folder of a simulated kind gives simulated windows (and after-change windows), a real one
    real windows; --max-windows thins the simulated folder only; the after-change windows trained
    as keep keep their source."""
    from driving_intention import cli, datasets
    from driving_intention.models.train import TrainSettings as TS

    for name in ("real", "sim"):
        (tmp_path / name).mkdir()
        for p in sorted(vehicles_dir.glob("*.csv"))[:25]:
            shutil.copy(p, tmp_path / name / p.name)
    orig = datasets.load_folder

    def fake(d, **kw):               # the same vehicles, the second folder reported as a SUMO run
        res = orig(d, **kw)
        return dataclasses.replace(res, kind="sumo") if d.name == "sim" else res
    monkeypatch.setattr(datasets, "load_folder", fake)
    fs = "target.v2"
    s, desc, ac = cli.load_samples([tmp_path / "real", tmp_path / "sim"], fs, after_change=True, progress=False)
    n = len(s) // 2
    assert [d["kind"] for d in desc] == ["ngsim_csv", "sumo"]
    assert not s.simulated[:n].any() and s.simulated[n:].all()
    assert ac.simulated.sum() * 2 == len(ac) and len(ac) > 0
    tr = cli.training_set(s, TS(after_change_keep=True, feature_set=fs).validate(), ac)
    assert tr.simulated.sum() == n + ac.simulated.sum()
    cap = n // 2
    t, desc, _ = cli.load_samples([tmp_path / "real", tmp_path / "sim"], fs, after_change=True, progress=False,
                                  max_windows=cap)
    assert len(t) == n + cap and t.simulated.sum() == cap and desc[0]["samples"] == n


def test_bands_merge_by_the_windows_the_hmms_see():
    """With per-band HMMs a band short of real windows is merged as before, however many simulated windows
    it has, when the HMMs train on real windows only (a fold of the small CommonRoad set)."""
    from driving_intention.models.train import components

    real, sim, both = real_and_simulated()
    hr = np.round(real.h, 1)
    few = (real.y == 1) & (hr == 3.0)           # right changes at 3 s: one real window left
    drop = np.flatnonzero(few)[1:]
    real_small = real.subset(~np.isin(np.arange(len(real)), drop))
    mixed = SampleSet.concat([real_small, sim])
    bands = [[0.0], [0.5], [1.0], [1.5], [2.0], [2.5], [3.0]]
    s_all = context_settings(bands=bands, min_band_windows=2)
    s_real = context_settings(bands=bands, min_band_windows=2, sim_hmm_share=0.0)
    right = lambda comps: [b for c, b in comps if c == 1]          # noqa: E731
    assert [3.0] in right(components(mixed, s_all))                 # counted with the simulated windows
    assert [3.0] not in right(components(mixed, s_real))            # merged into 2.5 s: one real window
    assert right(components(mixed, s_real)) == right(components(real_small, s_all))
    train(mixed, s_real)                                            # no band with a single window
