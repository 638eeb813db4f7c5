"""The live cycle's windows do not depend on the feed's timing (issue 16): any rate from 2 to 50 Hz,
jittered stamps, lost messages and de-synchronised per-vehicle input give the windows of an exact
10 Hz feed of the same motion, to within interpolation error (in-process, no ROS)."""
from __future__ import annotations

import numpy as np
import pytest

from driving_intention.lanes import NGSIM_LANE_WIDTH_M, ngsim_lane_map
from driving_intention.models import load_model
from driving_intention.online import STATUS_OK, Batch, OnlinePredictor
from driving_intention.paths import default_model_path

T0 = 1_000_000.0
IDS = ["a", "b", "c"]


def motion(t):
    """Three vehicles; "a" drifts left across most of a lane over 6 s (smooth), the others keep."""
    u = np.asarray(t, float) - T0
    y0 = np.array([-2.5, -3.5, -1.5]) * NGSIM_LANE_WIDTH_M
    x = 10.0 + np.array([0.0, 30.0, 60.0])[:, None] + np.array([15.0, 13.0, 14.0])[:, None] * u[None, :]
    lat = np.zeros((3, u.size))
    lat[0] = 1.5 * (1 + np.tanh((u - 7.0) / 1.5))          # up to 3 m to the left, peak rate 1 m/s
    y = y0[:, None] + lat
    vlat = np.zeros((3, u.size))
    vlat[0] = 1.5 / 1.5 / np.cosh((u - 7.0) / 1.5) ** 2
    vx = np.array([15.0, 13.0, 14.0])[:, None] * np.ones_like(u)[None, :]
    return x, y, np.arctan2(vlat, vx), np.hypot(vx, vlat)


def run(stamps_per_vehicle, model, query):
    """Feed per-vehicle stamps as the node does with Odometry (observe each, a cycle every 0.1 s of stamp
    time); returns {query time: (window rows, covered, status, prob)}."""
    op = OnlinePredictor(model, ngsim_lane_map())
    events = sorted((s, i) for i, st in enumerate(stamps_per_vehicle) for s in st)
    out = {}
    cycles = [round(T0 + c, 1) for c in np.arange(0.1, 12.0, 0.1)]     # the node's 10 Hz cycle
    ci = 0
    wanted = set(query)
    for s, i in events:
        while ci < len(cycles) and cycles[ci] + 0.1 <= s:        # 0.1 s behind the newest stamp
            r = _cycle(op, cycles[ci])
            if cycles[ci] in wanted:
                out[cycles[ci]] = r
            ci += 1
        x, y, h, v = motion([s])
        op.observe(s, Batch.of([IDS[i]], x[i], y[i], h[i], v[i], [4.5], [1.8]))
    for c in cycles[ci:]:                                        # the feed has ended: the last cycles
        if c in wanted:
            out[c] = _cycle(op, c)
    return out


def _cycle(op, t):
    ans = op.cycle(t)
    slots = op.history.known(ans.ids)
    kk = np.ascontiguousarray(op._window_k(t, len(ans.ids)))
    cov, _, _, rows, _, _, _ = op.history.gather(slots, kk)
    if not set(IDS) <= set(ans.ids):
        return None                                              # before every vehicle has reported
    order = [ans.ids.index(v) for v in IDS]
    return rows[order], cov[order], ans.status[order], ans.prob[order]


@pytest.fixture(scope="module")
def model():
    return load_model(default_model_path())


@pytest.fixture(scope="module")
def exact(model):
    st = [np.round(T0 + np.arange(0, 12.0, 0.1), 6)] * 3
    return run(st, model, QUERY)


QUERY = [round(T0 + q, 1) for q in np.arange(5.0, 11.6, 0.5)]
# columns of target.v2: v, theta, d1, d2, vlat; tolerances of linear interpolation between samples dt
# apart of this motion (lateral acceleration <= 0.8 m/s^2): 0.8 dt^2 / 8 m, plus float noise
FEEDS = {
    "2 Hz": (2.0, 0.0, 0.0, False), "5 Hz": (5.0, 0.0, 0.0, False), "12.5 Hz": (12.5, 0.0, 0.0, False),
    "15 Hz": (15.0, 0.0, 0.0, False), "20 Hz": (20.0, 0.0, 0.0, False), "50 Hz": (50.0, 0.0, 0.0, False),
    "10 Hz +-30 ms": (10.0, 0.03, 0.0, False), "10 Hz 20 % lost": (10.0, 0.0, 0.2, False),
    "10 Hz de-synchronised": (10.0, 0.0, 0.0, True), "15 Hz +-15 ms 10 % lost, de-synchronised": (15.0, 0.015, 0.1, True),
}


@pytest.mark.parametrize("name", list(FEEDS))
def test_windows_of_any_feed_are_those_of_the_exact_10_hz_feed(model, exact, name):
    rate, jitter, drop, desync = FEEDS[name]
    rng = np.random.default_rng(11)
    st = []
    for i in range(3):
        phase = rng.uniform(0, 1 / rate) if desync else 0.0
        s = T0 + phase + np.arange(0, 12.0, 1 / rate)
        s = s + rng.uniform(-jitter, jitter, s.size)
        s = s[rng.random(s.size) >= drop]
        st.append(np.sort(s))
    got = run(st, model, QUERY)
    # the largest gap between a vehicle's samples bounds the interpolation error
    gap = max(float(np.diff(s).max()) for s in st)
    pos_tol = 0.8 * gap ** 2 / 8 + 1e-6
    worst = np.zeros(5)
    for q in QUERY:
        r0, c0, s0, p0 = exact[q]
        r1, c1, s1, p1 = got[q]
        assert c0.all() and c1.all(), (name, q)
        assert np.all(s0 == STATUS_OK) and np.all(s1 == STATUS_OK), (name, q, s1)
        worst = np.maximum(worst, np.abs(r1 - r0).max(axis=(0, 1)))
        assert np.abs(p1 - p0).max() < 0.1, (name, q, p0, p1)
    v, theta, d1, d2, vlat = worst
    assert d1 <= pos_tol and d2 <= pos_tol, (name, worst, pos_tol)
    assert theta <= 0.01 and vlat <= 0.15 and v <= 0.02, (name, worst)
    print(f"{name}: largest sample gap {gap:.3f} s, worst |row - exact row| v {v:.2e} theta {theta:.2e} "
          f"d1 {d1:.2e} d2 {d2:.2e} vlat {vlat:.2e} (position tolerance {pos_tol:.2e} m)")
