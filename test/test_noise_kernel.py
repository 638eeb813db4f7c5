"""estimation/_noise.c against estimation/noise.py's numpy form: the same noise estimates to rounding on
clean, white, drifting, unevenly sampled, short and reported-covariance tracks; bad arguments raise."""
import numpy as np
import pytest

from driving_intention.estimation import noise
from driving_intention.estimation.error_model import ErrorModel

pytestmark = pytest.mark.skipif(noise._noise is None, reason="the optional extension estimation/_noise.c is not built")


def _windows(rng, P=60, K=64, model=ErrorModel(), rate=10.0, jitter=0.0, report=False, lane_change=False):
    t = np.full((P, K), -np.inf)
    v = np.full((P, K, noise.N_VALUES), np.nan)
    q = np.empty(P)
    for p in range(P):
        n = int(rng.integers(1, K + 1))
        tt = 1000.0 + np.arange(n) / rate + rng.uniform(-jitter, jitter, n)
        tt = np.maximum.accumulate(tt + np.arange(n) * 1e-4)
        speed = 10 + 5 * rng.random()
        x = speed * (tt - tt[0])
        y = 1.5 * np.tanh((tt - tt[n // 2]) / 1.5) if lane_change else np.zeros(n)
        h = np.arctan2(np.gradient(y, tt) if n > 1 else np.zeros(n), speed)
        x, y, h, sp, cov = model.observe(tt - tt[0], x, y, h, np.full(n, speed), rng)
        t[p, K - n:] = tt
        v[p, K - n:, 0], v[p, K - n:, 1], v[p, K - n:, 2], v[p, K - n:, 3], v[p, K - n:, 4] = x, y, np.cos(h), np.sin(h), sp
        if report:
            v[p, K - n:, 5] = v[p, K - n:, 7] = cov[:, 0]
            v[p, K - n:, 6] = 0.0
            v[p, K - n:, 8] = cov[:, 1]
        q[p] = tt[-1] - rng.uniform(0, 0.5) * (tt[-1] - tt[0])
    return t, v, q


@pytest.mark.parametrize("case", [dict(), dict(model=ErrorModel(white_m=0.3, heading_deg=1.0)),
                                  dict(model=ErrorModel(drift_m=1.0, heading_deg=2.0), report=True),
                                  dict(model=ErrorModel(drift_m=1.0, heading_deg=2.0)),
                                  dict(model=ErrorModel(white_m=0.5), rate=2.0), dict(rate=20.0, jitter=0.02),
                                  dict(lane_change=True, model=ErrorModel(white_m=0.1, heading_deg=0.5), report=True)])
def test_compiled_equals_numpy(case):
    rng = np.random.default_rng(3)
    t, v, q = _windows(rng, **case)
    a = noise.estimate(t, v, q)
    b = noise._estimate_numpy(t, v, q, noise.SPAN_S)
    for name in ("white", "drift", "heading", "reported"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.array_equal(np.isnan(x), np.isnan(y)), name
        np.testing.assert_allclose(x[~np.isnan(x)], y[~np.isnan(y)], rtol=1e-9, atol=1e-12, err_msg=name)
    assert np.isfinite(a.white).any()


def test_bad_arguments_raise():
    t = np.zeros((2, 3))
    v = np.zeros((2, 3, 10))
    q = np.zeros(2)
    out = np.empty((4, 2))
    with pytest.raises(ValueError):
        noise._noise.estimate(t, v, q, out, 2, 4, 10, 6.0)          # K beyond the buffer
    with pytest.raises(ValueError):
        noise._noise.estimate(t, np.zeros((2, 3, 5)), q, out, 2, 3, 5, 6.0)   # too few values
    with pytest.raises(TypeError):
        noise._noise.estimate(t.astype(np.float32), v, q, out, 2, 3, 10, 6.0)


def test_the_live_history_read_in_place_equals_its_windows():
    """history.noise reads the ring buffers in place (estimate_history); the same estimates as the windows'."""
    from driving_intention.online.history import VehicleHistory
    rng = np.random.default_rng(5)
    H = VehicleHistory(5, 1, 1, history_len=64)
    slots = H.slots_for([f"v{i}" for i in range(30)])
    model = ErrorModel(white_m=0.3, heading_deg=1.0)
    for k in range(150):                       # past K appends: the buffer's head wraps
        t = 1000.0 + 0.1 * k
        vals = np.full((30, noise.N_VALUES), np.nan)
        vals[:, 0] = 12 * 0.1 * k + rng.normal(0, 0.3, 30)
        vals[:, 1] = rng.normal(0, 0.3, 30)
        h = rng.normal(0, 0.02, 30)
        vals[:, 2], vals[:, 3], vals[:, 4] = np.cos(h), np.sin(h), 12.0
        vals[:, 5] = vals[:, 7] = np.where(np.arange(30) % 2, 0.09, np.nan)
        H.append(slots, t, vals)
    q = 1000.0 + 0.1 * 149 - rng.uniform(0, 2, 30)
    a = H.noise(slots, q)
    ot, ov = H.window(slots)
    b = noise._estimate_numpy(ot, ov, q, noise.SPAN_S)
    for name in ("white", "drift", "heading", "reported"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-9, atol=1e-12, equal_nan=True)
    with pytest.raises(ValueError):
        noise._noise.estimate_history(H.obs_t, H.obs_v, H.head, np.array([10 ** 6]), q[:1], np.empty((4, 1)), 1,
                                      H.obs_t.shape[0], H.K, noise.N_VALUES, 6.0)
