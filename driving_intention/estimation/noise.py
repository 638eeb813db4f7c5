"""How noisy is a vehicle's track? The error of its positions, estimated at any time from its own recent
observations and the covariance its messages report -- the same rule offline and in the live cycle.

At a step time ``q`` the estimate reads the vehicle's observations of the last `SPAN_S` seconds (at most the
`MAX_OBS` newest, as the live history keeps them) in a local frame along their mean heading:

* **white** error [m]: the spread of each position across the track (lateral coordinate) against the
  straight line through its two neighbours (the second difference, normalised for uneven spacing; its mean
  size times sqrt(pi / 2): at 10 Hz a real trajectory bends by millimetres between samples, a tracker's error
  by decimetres). Where the
  messages report a position variance it caps the estimate (a reported 0.3 m is never read as 0.5 m).
* **drift** [m]: the slow part of the error, as a GNSS receiver's is. Where the messages report a position
  variance, the part of it the white error does not explain: sqrt(reported^2 - white^2). Where they report
  none, from the track: over 1 s (`DRIFT_LAG_S`) the lateral position moves by what the headings say it moved
  plus the white error plus the drift's own change; what is left of the spread of those 1 s differences
  (their median: a lane change's seconds do not count) is the drift's rate, read as a level with the
  correlation time `DRIFT_TAU_S` of GNSS errors
  (rate = level * sqrt(2 (1 - exp(-1 s / tau)))).
* **heading** error [rad]: the same spread of the headings (the sine of their angle to the frame).

`estimate` runs compiled when the optional extension estimation/_noise.c was built (setup.py), in numpy
otherwise; the two give the same estimates to rounding (test/test_noise_kernel.py).

A track with fewer than `MIN_OBS` observations in the span has no estimate (NaN) unless its messages report
a variance. The estimates are the feature columns ``noise_white`` / ``noise_drift`` of the ``*.v3`` feature
sets (features.py): the model learns what each level does to the other columns, the live node reports them
in its diagnostics and warns when a feed is noisier than the model's training (online/input_monitor.py),
and they set the margin of the lane assignment (estimation/map_matching.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SPAN_S = 6.0              # s of observations before a step that the estimate reads
MAX_OBS = 32              # ... at most this many (the newest: 3.2 s at 10 Hz)
MIN_OBS = 5               # fewer in the span: no estimate from the track
DRIFT_LAG_S = 1.0         # s between the positions whose differences show the drift
DRIFT_TAU_S = 20.0        # s, the correlation time that turns the drift's 1 s rate into its level
MEAN_ABS = 1.2533141373155003   # sqrt(pi / 2): std / mean |N(0, std)|
MEDIAN_CHI2_1 = 0.4549364231195725   # median of a chi-square with one degree of freedom
INV_SQRT_1_5 = 0.816496580927726     # the error's std over the residual's at even spacing
EVEN_TOL = 1e-6                      # a middle observation this close to halfway counts as evenly spaced
TIME_EPS = 1e-6
# the columns of an observation's values that the estimate reads (online/history.py, windows.py)
X, Y, COS, SIN, SPEED, VAR_X, COV_XY, VAR_Y, VAR_YAW, VAR_SPEED = range(10)
N_VALUES = 10
RATE_PER_LEVEL = 0.3123157873028067       # sqrt(2 (1 - exp(-DRIFT_LAG_S / DRIFT_TAU_S))): the 1 s rate per unit level

try:
    from . import _noise                   # the compiled rule (optional)
except ImportError:                        # pragma: no cover - a build without a C compiler
    _noise = None


@dataclass
class Noise:
    """Noise estimates at P step times (arrays of shape (P,); NaN = no estimate)."""

    white: np.ndarray         # white position error std [m]
    drift: np.ndarray         # slowly drifting position error std [m]
    heading: np.ndarray       # heading error std [rad]
    reported: np.ndarray      # the position std the newest message in the span reports [m] (NaN: none)

    @property
    def position(self) -> np.ndarray:
        """The position error's total std [m]."""
        return np.hypot(self.white, self.drift)


def _median(a: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the median of the entries ``ok`` of ``a`` (NaN where there are none) and how many there are."""
    n = ok.sum(axis=1)
    P, K = a.shape
    if K == 0:
        return np.full(P, np.nan), n
    b = np.where(ok, a, np.inf)
    b.sort(axis=1)
    rows = np.arange(P)
    lo = np.minimum(np.maximum((n - 1) // 2, 0), K - 1)
    hi = np.minimum(np.maximum(n // 2, 0), K - 1)
    return np.where(n > 0, 0.5 * (b[rows, lo] + b[rows, hi]), np.nan), n


def _spread(r: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the std of Gaussian residuals from their mean size (mean |r| x sqrt(pi / 2)) of the entries ``ok``
    and how many there are."""
    n = ok.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(ok, np.abs(r), 0.0).sum(axis=1) / n * MEAN_ABS, np.nan), n


def _second_difference(z: np.ndarray, t: np.ndarray, ok: np.ndarray):
    """Each interior value against the line through its neighbours, normalised so that white noise of std s
    gives residuals of std s: (residuals (P, K-2), usable (P, K-2))."""
    use = ok[:, :-2] & ok[:, 1:-1] & ok[:, 2:]
    with np.errstate(invalid="ignore", divide="ignore"):
        span = np.where(use, t[:, 2:] - t[:, :-2], 1.0)
        a = np.where(use, (t[:, 2:] - t[:, 1:-1]) / span, 0.5)
    even = np.abs(a - 0.5) < EVEN_TOL            # even spacing (to stamp rounding): the constant norm
    a = np.where(even, 0.5, a)
    b = 1.0 - a
    r = np.where(even, np.abs(z[:, 1:-1] - (a * z[:, :-2] + b * z[:, 2:])) * INV_SQRT_1_5,
                 np.abs(z[:, 1:-1] - (a * z[:, :-2] + b * z[:, 2:])) / np.sqrt(1.0 + a * a + b * b))
    return np.where(use, r, 0.0), use


def estimate_history(obs_t: np.ndarray, obs_v: np.ndarray, head: np.ndarray, slots: np.ndarray, q: np.ndarray,
                     K: int) -> Noise | None:
    """`estimate` of vehicles ``slots`` read in place from the live history's buffers (online/history.py: the K
    newest observations of slot s at obs_t[s, head[s]:head[s] + K]); None without the compiled kernel."""
    if _noise is None or MAX_OBS > _noise.MAX_OBS:
        return None
    P = slots.size
    out = np.empty((4, P))
    _noise.estimate_history(obs_t, obs_v, head, np.ascontiguousarray(slots, dtype=np.int64),
                            np.ascontiguousarray(q, dtype=np.float64), out, P, obs_t.shape[0], K, obs_v.shape[-1],
                            float(SPAN_S))
    return Noise(out[0], out[1], out[2], out[3])


def estimate(t: np.ndarray, vals: np.ndarray, q: np.ndarray, span_s: float = SPAN_S) -> Noise:
    """Noise estimates at query times ``q`` (P,) from observation windows ``t`` (P, K), ascending per row,
    empty places -inf at the front, and their values ``vals`` (P, K, >= 10): x, y, cos / sin of the heading,
    speed (NaN = unknown), and the reported var_x, cov_xy, var_y, var_yaw, var_speed (NaN = none)."""
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    vals = np.asarray(vals, dtype=np.float64)
    P, K = t.shape
    nan = np.full(P, np.nan)
    if P == 0 or K == 0:
        return Noise(nan, nan.copy(), nan.copy(), nan.copy())
    if _noise is not None and vals.shape[-1] >= N_VALUES and MAX_OBS <= _noise.MAX_OBS:
        out = np.empty((4, P))
        _noise.estimate(np.ascontiguousarray(t), np.ascontiguousarray(vals), np.ascontiguousarray(q), out, P, K,
                        vals.shape[-1], float(span_s))
        return Noise(out[0], out[1], out[2], out[3])
    return _estimate_numpy(t, vals, q, span_s)


def _estimate_numpy(t: np.ndarray, vals: np.ndarray, q: np.ndarray, span_s: float) -> Noise:
    P, K = t.shape
    nan = np.full(P, np.nan)
    ok = (t <= q[:, None] + TIME_EPS) & (t >= q[:, None] - span_s - TIME_EPS)
    if K > MAX_OBS:                 # the newest MAX_OBS at or before the step
        ok &= np.cumsum(ok[:, ::-1], axis=1)[:, ::-1] <= MAX_OBS
    n_ok = ok.sum(axis=1)
    # the local frame: the observations' mean heading, positions relative to the newest usable one
    c = np.where(ok, vals[:, :, COS], 0.0).sum(axis=1)
    s = np.where(ok, vals[:, :, SIN], 0.0).sum(axis=1)
    norm = np.hypot(c, s)
    norm = np.where(norm > 0, norm, 1.0)
    c, s = c / norm, s / norm
    last = K - 1 - np.argmax(ok[:, ::-1], axis=1)
    rows = np.arange(P)
    x0 = vals[rows, last, X]
    y0 = vals[rows, last, Y]
    dx = np.where(ok, vals[:, :, X] - x0[:, None], 0.0)
    dy = np.where(ok, vals[:, :, Y] - y0[:, None], 0.0)
    lat = -dx * s[:, None] + dy * c[:, None]
    tt = np.where(ok, t - q[:, None], 0.0)
    r, use = _second_difference(lat, tt, ok)
    white, n_r = _spread(r, use)
    # headings relative to the frame, as the sine of the angle (within the few degrees a span turns, the angle)
    rel = np.where(ok, vals[:, :, SIN] * c[:, None] - vals[:, :, COS] * s[:, None], 0.0)
    rh, use_h = _second_difference(rel, tt, ok)
    heading, _ = _spread(rh, use_h)
    # drift: 1 s differences of the lateral position against the headings' lateral motion
    sp = vals[:, :, SPEED]
    sp = np.where(ok & np.isfinite(sp), sp, 0.0)
    u = sp * rel
    seg = np.where(ok[:, 1:] & ok[:, :-1], 0.5 * (u[:, 1:] + u[:, :-1]) * (tt[:, 1:] - tt[:, :-1]), 0.0)
    cum = np.concatenate([np.zeros((P, 1)), np.cumsum(seg, axis=1)], axis=1)
    first = np.argmax(ok, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):      # the mean spacing of the observations in the span
        step = np.where(n_ok > 1, (t[rows, last] - t[rows, first]) / np.maximum(n_ok - 1, 1), np.nan)
    lag = np.where(np.isfinite(step) & (step > 0), np.rint(DRIFT_LAG_S / np.where(step > 0, step, 1.0)), 0)
    lag = np.clip(lag, 1, max(K - 1, 1)).astype(np.int64)
    j2 = np.arange(K)[None, :] + lag[:, None]
    inside = j2 < K
    j2c = np.minimum(j2, K - 1)
    take = lambda a: np.take_along_axis(a, j2c, axis=1)      # noqa: E731
    pair = ok & inside & take(ok)
    dtp = np.where(pair, take(tt) - tt, 0.0)
    pair &= np.abs(dtp - DRIFT_LAG_S) <= 0.3 * DRIFT_LAG_S
    d = np.where(pair, (take(lat) - lat) - (take(cum) - cum), 0.0)
    med2, n_p = _median(d * d, pair)
    vbar = np.where(n_ok > 0, sp.sum(axis=1) / np.maximum(n_ok, 1), 0.0)
    with np.errstate(invalid="ignore"):
        head_int = (vbar * np.nan_to_num(heading)) ** 2 * np.where(np.isfinite(step), step, 0.1) * DRIFT_LAG_S
        excess = med2 / MEDIAN_CHI2_1 - 2.0 * np.nan_to_num(white) ** 2 - head_int
        drift_track = np.sqrt(np.maximum(excess, 0.0)) / RATE_PER_LEVEL
    enough = n_ok >= MIN_OBS
    white = np.where(enough & (n_r >= 3), white, np.nan)
    heading = np.where(enough & (n_r >= 3), heading, np.nan)
    drift_track = np.where(enough & (n_p >= 3), drift_track, np.nan)
    # what the newest message in the span reports
    vx, vy = vals[rows, last, VAR_X], vals[rows, last, VAR_Y]
    with np.errstate(invalid="ignore"):
        rep = np.where((n_ok > 0) & np.isfinite(vx) & np.isfinite(vy), np.sqrt(np.maximum(0.5 * (vx + vy), 0.0)),
                       np.nan)
        vyaw = vals[rows, last, VAR_YAW]
        rep_h = np.where((n_ok > 0) & np.isfinite(vyaw), np.sqrt(np.maximum(vyaw, 0.0)), np.nan)
    has = np.isfinite(rep)
    w = np.where(has, np.where(np.isfinite(white), np.minimum(white, rep), rep), white)
    drift = np.where(has, np.sqrt(np.maximum(rep * rep - np.nan_to_num(w) ** 2, 0.0)), drift_track)
    heading = np.where(np.isfinite(rep_h), np.where(np.isfinite(heading), np.minimum(heading, rep_h), rep_h), heading)
    return Noise(w, drift, heading, rep)
