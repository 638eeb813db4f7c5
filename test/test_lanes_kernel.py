"""The compiled lane search (_lanes.c) gives LaneMap.locate's numpy results to the last bit -- lane, both line
offsets, direction and arc length -- on the bundled US-101 map, on curved and generated maps, for points on,
between, beside, exactly at the edges of and far off the lanes, and for non-finite and absurd coordinates; bad
arguments to it raise, never crash."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driving_intention import lanes
from driving_intention.lanes import Lane, LaneMap
from driving_intention.paths import config_file

kernel = pytest.importorskip("driving_intention._lanes", reason="_lanes.c is not built (no C compiler?)")
FIELDS = ("lane", "d1", "d2", "direction", "s")


def test_the_extension_is_built_where_a_compiler_is():
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler on this machine: the numpy search runs")
    assert lanes._lanes is not None


def _same(m: LaneMap, x, y, tol=None):
    x, y = np.asarray(x, float), np.asarray(y, float)
    t = m.tolerance if tol is None else tol
    a, b = m._locate_compiled(x, y, t), m._locate_numpy(x, y, t)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    return a


def _wavy(rng, n_lanes, length, w=3.6, k=30):
    """A road of n_lanes lanes along a random smooth curve."""
    s = np.linspace(0, length, k)
    ang = np.cumsum(rng.normal(0, 0.03, k))
    c = np.c_[np.r_[0, np.cumsum(np.cos(ang[:-1]) * np.diff(s))], np.r_[0, np.cumsum(np.sin(ang[:-1]) * np.diff(s))]]
    nrm = np.c_[-np.sin(ang), np.cos(ang)]
    ls = []
    for i in range(n_lanes):
        left, right = c - nrm * (i * w), c - nrm * ((i + 1) * w)
        ls.append(Lane(f"L{i}", left, right, f"L{i-1}" if i else None, f"L{i+1}" if i < n_lanes - 1 else None))
    return LaneMap(ls)


def _points(rng, m: LaneMap, n):
    pts = np.concatenate([np.concatenate([ln.left, ln.right]) for ln in m.lanes])
    lo, hi = pts.min(0) - 10, pts.max(0) + 10
    p = rng.uniform(lo, hi, (n, 2))
    # on the bounds' vertices and edges exactly, and just beside them
    v = pts[rng.integers(0, len(pts), n // 4)]
    p = np.concatenate([p, v, v + rng.normal(0, 0.3, v.shape)])
    return p[:, 0], p[:, 1]


def test_us101_map_bit_for_bit(rng):
    m = LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml"))
    x, y = _points(rng, m, 5000)
    loc = _same(m, x, y)
    assert (loc.lane >= 0).mean() > 0.3                      # many points on lanes, many off
    _same(m, x, y, tol=0.0)
    _same(m, x, y, tol=2.0)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), n_lanes=st.integers(1, 5), length=st.floats(20.0, 600.0))
def test_generated_maps_bit_for_bit(seed, n_lanes, length):
    rng = np.random.default_rng(seed)
    m = _wavy(rng, n_lanes, length)
    x, y = _points(rng, m, 300)
    _same(m, x, y)


def test_non_finite_and_absurd_points_and_no_points():
    m = _wavy(np.random.default_rng(0), 3, 100.0)
    x = np.array([np.nan, np.inf, -np.inf, 1e16, -1e300, 5.0, 0.0])
    y = np.array([0.0, 0.0, 1.0, -1.0, 0.0, np.nan, -1e16])
    loc = _same(m, x, y)
    assert (loc.lane == -1).all()
    _same(m, [], [])


def test_locate_uses_the_kernel():
    m = _wavy(np.random.default_rng(1), 2, 50.0)
    x, y = _points(np.random.default_rng(2), m, 50)
    a, b = m.locate(x, y), m._locate_numpy(x, y, m.tolerance)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def _args(m: LaneMap, n=4):
    grid, keys, table, edges, quads = m._kernel_tables()
    return [np.zeros(n), np.zeros(n), grid, keys, table, edges, quads, 0.5, np.empty(n, dtype=np.int64),
            np.empty((4, n)), n, keys.size, table.shape[1], edges.shape[0]]


@pytest.mark.parametrize("i, value", [
    (0, np.zeros(5)),                               # x of another size
    (1, np.zeros(4, dtype=np.float32)),             # y not float64
    (3, "keys"),                                    # not a buffer
    (8, np.empty(4, dtype=np.int32)),               # lane not int64
    (9, np.empty((3, 4))),                          # out too small
    (9, bytes(4 * 4 * 8)),                          # out read-only
    (13, 1),                                        # fewer quads than the table names
    (10, -1),
])
def test_bad_arguments_raise(i, value):
    a = _args(_wavy(np.random.default_rng(0), 3, 100.0))
    a[i] = value
    with pytest.raises((ValueError, TypeError, BufferError)):
        kernel.locate(*a)
