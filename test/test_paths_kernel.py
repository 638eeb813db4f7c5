"""The compiled predicted paths (_paths.c) equal PathPredictor's numpy paths to rounding -- positions within
1e-9 m, the yaw quaternions within 1e-9 and unit, the same paths ranked the same way -- for moving, standing and
reversing vehicles, rows without a path (no lane on a side), vehicles finishing a change, with and without the
kept offset, on the US-101 map and on a Lanelet2-like curved road; bad arguments to the kernel raise, never
crash. (Lengths there are sqrt(x^2 + y^2), numpy's SIMD absolute value differs in the last place, and the
half-angle vector step + |step| of a vehicle driving against its route amplifies that: hence 1e-9, not 1 ulp.)"""
from __future__ import annotations

import shutil

import numpy as np
import pytest

import driving_intention.predicted_paths as pp_mod
from driving_intention.lanes import Lane, LaneMap
from driving_intention.paths import config_file
from driving_intention.predicted_paths import PathPredictor, PathSettings

kernel = pytest.importorskip("driving_intention._paths", reason="_paths.c is not built (no C compiler?)")


def test_the_extension_is_built_where_a_compiler_is():
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler on this machine: the numpy paths run")
    assert pp_mod._paths is not None


@pytest.fixture(scope="module")
def ngsim():
    return LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml"))


def _curved(n_lanes=3, w=3.5):
    a = np.linspace(-np.pi / 2, 0.6, 60)
    lanes = []
    for i in range(n_lanes):
        r0, r1 = 80 + i * w, 80 + (i + 1) * w
        lanes.append(Lane(f"c{i}", np.c_[r0 * np.cos(a), r0 * np.sin(a)], np.c_[r1 * np.cos(a), r1 * np.sin(a)],
                          f"c{i - 1}" if i else None, f"c{i + 1}" if i < n_lanes - 1 else None))
    return LaneMap(lanes)


def _vehicles(rng, m: LaneMap, n):
    pts = np.concatenate([0.5 * (ln.left + ln.right) for ln in m.lanes])
    p = pts[rng.integers(0, len(pts), n)] + rng.normal(0, 0.8, (n, 2))
    x, y = p[:, 0], p[:, 1]
    loc = m.locate(x, y)
    lane = loc.lane
    heading = np.where(np.isfinite(loc.direction), loc.direction, 0.0) + rng.normal(0, 0.05, n)
    heading[::7] += np.pi                                  # some reversing
    speed = rng.uniform(0, 35, n)
    speed[::5] = 0.0                                       # some standing: steps below 1 mm
    speed[1::11] = 1e-4
    prob = rng.dirichlet(np.ones(3), n)
    ttlc = np.where(rng.random(n) < 0.3, np.nan, rng.uniform(0, 3, n))
    origin = np.where(rng.random(n) < 0.2, np.clip(lane + rng.choice([-1, 1], n), 0, len(m.lanes) - 1), lane)
    return lane, x, y, heading, speed, prob, ttlc, origin


@pytest.mark.parametrize("which", ["ngsim", "curved"])
@pytest.mark.parametrize("settings", [PathSettings(), PathSettings(horizon_s=3.0, step_s=0.1),
                                      PathSettings(horizon_s=0.5, step_s=0.5, keep_offset=False)])
def test_compiled_paths_equal_numpy(which, settings, ngsim, rng, monkeypatch):
    m = ngsim if which == "ngsim" else _curved()
    pred = PathPredictor(m, settings)
    lane, x, y, heading, speed, prob, ttlc, origin = _vehicles(rng, m, 300)
    ok = lane >= 0
    args = (lane[ok], x[ok], y[ok], heading[ok], speed[ok], prob[ok], ttlc[ok])
    got = pred.predict(*args, origin=origin[ok])
    with monkeypatch.context() as mp:
        mp.setattr(pp_mod, "_paths", None)
        ref = pred.predict(*args, origin=origin[ok])
    a, b = got.ranked, ref.ranked
    assert a.shape == b.shape and (got.count == ref.count).all() and (got.order == ref.order).all()
    assert (got.count < 3).any()                                      # rows without a path among them
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    K = pred.settings.k
    q = a[:, :, 3:].reshape(len(a), 3, K, 7)
    np.testing.assert_allclose(np.hypot(q[..., 5], q[..., 6]), 1.0, atol=1e-12)
    assert not a[:, :, :3].any() and not q[..., 2:5].any()           # spare slots, z, qx, qy: zero


def test_vehicles_without_paths_among_them(ngsim, rng, monkeypatch):
    # predict() computes only the vehicles with paths (off the map, non-finite): the others stay blank
    pred = PathPredictor(ngsim)
    lane, x, y, heading, speed, prob, ttlc, origin = _vehicles(rng, ngsim, 50)
    speed[3] = np.nan
    lane[4] = -1
    got = pred.predict(lane, x, y, heading, speed, prob, ttlc, origin=origin)
    with monkeypatch.context() as mp:
        mp.setattr(pp_mod, "_paths", None)
        ref = pred.predict(lane, x, y, heading, speed, prob, ttlc, origin=origin)
    np.testing.assert_allclose(got.ranked, ref.ranked, rtol=0, atol=1e-9)


def _args(pred: PathPredictor, N=2):
    proj, ends, centre, normal = pred.routes.kernel_tables()
    K = pred.settings.k
    return [np.zeros((N, 3), dtype=np.int64), np.eye(3, dtype=bool)[[2, 2]], np.ones((N, 3), bool),
            np.zeros(N, bool), np.zeros(N), np.zeros(N), np.zeros(N), np.ones(N), np.ones((N, 3)), proj, ends, centre,
            normal, np.array([0.5, 1.0, 1.5, 1e-6]), np.empty((N, 3, 3 + 7 * K)), N, ends.shape[1], proj.shape[2],
            centre.shape[1], normal.shape[1], K]


def test_the_kernel_runs_on_its_arguments(ngsim):
    pred = PathPredictor(ngsim)
    a = _args(pred)
    kernel.rows(*a)
    assert np.isfinite(a[14]).all()


@pytest.mark.parametrize("i, value", [
    (0, np.full((2, 3), 99, dtype=np.int64)),           # a route outside the tables
    (0, np.zeros((2, 3), dtype=np.int32)),              # lane not int64
    (1, np.zeros((2, 3), dtype=np.int64)),              # keep not bool
    (4, np.zeros(3)),                                   # x of another size
    (9, np.zeros((9, 2, 2))),                           # proj of another size
    (14, np.empty((2, 3, 10))),                         # out too small
    (14, bytes(2 * 3 * 73 * 8)),                        # out read-only
    (20, 0),                                            # no poses
    (15, -1),
])
def test_bad_arguments_raise(ngsim, i, value):
    a = _args(PathPredictor(ngsim))
    a[i] = value
    with pytest.raises((ValueError, TypeError, BufferError)):
        kernel.rows(*a)
