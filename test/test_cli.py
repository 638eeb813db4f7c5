"""The CLI end to end on a slice of the real per-vehicle set: train, evaluate, cv, inspect."""
import json
import shutil
import subprocess
import sys

import pytest

KEYS = ("horizons_s", "accuracy", "macro_f1", "balanced_accuracy", "recall", "n", "confusion", "brier", "ece")


def run(*args, check=True):
    r = subprocess.run([sys.executable, "-m", "driving_intention", *map(str, args)], capture_output=True,
                       text=True, timeout=600)
    if check:
        assert r.returncode == 0, r.stderr[-3000:]
    return r


@pytest.fixture(scope="module")
def slice_dir(vehicles_dir, tmp_path_factory):
    d = tmp_path_factory.mktemp("vehicles")
    for p in sorted(vehicles_dir.glob("*.csv"))[:80]:
        shutil.copy(p, d / p.name)
    return d


def test_train_evaluate_cv_inspect(slice_dir, tmp_path):
    model = tmp_path / "m.npz"
    r = run("train", "--data", slice_dir, "--out", model, "--config", "config/train/discrete.yaml",
            "--set", "keep_max=400", "--set", "n_iter=5")
    assert "trained" in r.stdout and model.is_file()
    out = tmp_path / "ev.json"
    run("evaluate", "--model", model, "--data", slice_dir, "--json", out, "--plots", tmp_path / "plots")
    rep = json.loads(out.read_text())
    for k in KEYS:
        assert k in rep, k
    assert rep["horizons_s"] == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    assert len(rep["macro_f1"]) == 7 and all(0 <= v <= 1 for v in rep["macro_f1"])
    assert sum(map(sum, rep["confusion"][0])) == rep["n"]["left"][0] + rep["n"]["right"][0] + rep["n"]["keep"][0]
    for png in ("scores_vs_horizon.png", "confusion.png", "reliability.png"):
        assert (tmp_path / "plots" / png).stat().st_size > 1000
    cvj = tmp_path / "cv.json"
    run("cv", "--data", slice_dir, "--config", "config/train/discrete.yaml", "--set", "keep_max=300",
        "--set", "n_iter=3", "--folds", "3", "--json", cvj)
    cv = json.loads(cvj.read_text())
    for k in ("accuracy", "macro_f1", "balanced_accuracy", "brier", "ece"):
        assert set(cv[k]) == {"mean", "std"} and len(cv[k]["mean"]) == 7
    assert len(cv["folds"]) == 3 and "pooled" in cv
    info = json.loads(run("inspect", model).stdout)
    assert info["kind"] == "discrete" and info["meta"]["settings"]["codebook"] == 32


def test_cli_errors_are_one_line(tmp_path):
    r = run("evaluate", "--model", tmp_path / "none.npz", "--data", tmp_path, "--json", tmp_path / "x.json",
            check=False)
    assert r.returncode == 2 and "model file not found" in r.stderr and "Traceback" not in r.stderr
    r = run("train", "--data", tmp_path, "--out", tmp_path / "m.npz", "--set", "states=0", check=False)
    assert r.returncode == 2 and "states must be a positive integer" in r.stderr
    r = run("train", "--data", tmp_path, "--out", tmp_path / "m.npz", check=False)
    assert r.returncode == 2 and "no known dataset format" in r.stderr


def test_noise_levels_train_and_cv_noise_score_the_same_windows_through_an_error(slice_dir, tmp_path):
    """A model trained with noise_levels records them and the noise its windows showed; cv --noise scores the
    same samples observed through the error with the same fold models (labels from the clean data)."""
    model = tmp_path / "n.npz"
    run("train", "--data", slice_dir, "--out", model, "--config", "config/train/discrete.yaml",
        "--set", "keep_max=300", "--set", "n_iter=3", "--set", "noise_levels=[white0.3]")
    meta = json.loads(run("inspect", model).stdout)["meta"]
    assert meta["noise"]["levels"][0]["white_m"] == 0.3
    lo, hi = meta["noise"]["white"]
    assert lo < 0.01 and 0.25 < hi < 0.45                # clean windows and their 0.3 m copies
    cvj = tmp_path / "cv.json"
    r = run("cv", "--data", slice_dir, "--config", "config/train/discrete.yaml", "--set", "keep_max=300",
            "--set", "n_iter=3", "--set", "noise_levels=[white0.3]", "--folds", "3", "--noise", "drift1.0",
            "--json", cvj)
    assert "observed through drift1.0" in r.stdout
    cv = json.loads(cvj.read_text())
    t = cv["tests"]["drift1.0"]
    assert t["noise"]["drift_m"] == 1.0 and len(t["folds"]) == 3
    # every sample of the clean data is there observed, scored or counted as without an answer (off the map)
    missing = t["pooled"].get("n_unanswered_by", {"keep": [0], "left": [0], "right": [0]})
    for lab in ("keep", "left", "right"):
        assert t["n"][lab][0] + missing[lab][0] == cv["n"][lab][0], lab
    assert cv["macro_f1"]["mean"][0] != t["macro_f1"]["mean"][0]
    bad = run("cv", "--data", slice_dir, "--json", cvj, "--noise", "bogus", check=False)
    assert bad.returncode == 2 and "unknown error level" in bad.stderr


def test_paths_noise_trains_on_the_clean_windows_and_scores_the_observed_ones(slice_dir, tmp_path):
    """paths --noise: the fold models learn from the windows as cv trains on them and answer the same windows
    observed through the error; windows without an answer (off the map at a step) are counted, not scored."""
    out = {}
    for name, extra in (("clean", []), ("drift", ["--noise", "drift1.5"])):
        j = tmp_path / f"{name}.json"
        run("paths", "--data", slice_dir, "--config", "config/train/default.yaml", "--set", "keep_max=300",
            "--set", "n_iter=3", "--set", "decision_mlp=0", "--set", "decision_C=1.0", "--set", "bands=[[0.0,0.5,1.0,1.5,2.0,2.5,3.0]]",
            "--folds", "2", "--json", j,
            *extra)
        out[name] = json.loads(j.read_text())
    assert out["clean"]["noise"] is None and out["drift"]["noise"]["drift_m"] == 1.5
    assert out["clean"]["n_unanswered"] == 0
    fde = [out[k]["paths"]["all"]["constant_velocity"]["mean_m"][0] for k in ("clean", "drift")]
    assert fde[1] > fde[0]          # the paths start from positions 1.5 m off: their errors grow
    n = [out[k]["paths"]["all"]["most_probable"]["n"][0] + out[k]["n_unanswered"] for k in ("clean", "drift")]
    assert n[0] >= n[1] > 0
