"""The state of a vehicle at any time, from its own stamped observations -- the one rule that the
offline windows (windows.py) and the live node's history (online/history.py) share.

A vehicle's *smoothed state* at time ``s`` is the mean of its trajectory, linearly interpolated
between its observations, at the ``n_sub`` sub-times ``s, s - sub_dt, ..., s - (n_sub - 1) sub_dt``
(``sub_dt`` = 0.1 s, the sample period of the training data; ``n_sub = smooth_s / sub_dt`` = 5).
On 10 Hz data whose stamps sit on the sub-times this is exactly the mean of the 5 observations of
the 0.5 s bin that ends at ``s`` (the rule the bundled models were trained with). At any other
rate or with jittered stamps it is the same filter of the same motion, up to interpolation error:
a 0.5 s mean of 1 sample at 2 Hz or of 25 samples at 50 Hz would be a different filter (other
lag, other noise), which is why the mean is not taken over the raw observations.

Per sub-time:

* an observation within ``TIME_EPS`` of it is taken as it is;
* between two observations at most ``max_gap_s`` apart, the state is interpolated (x, y, the
  heading's unit vector and the speed, each linearly);
* after the newest observation by at most ``max_extrapolation_s``, it is extrapolated from the
  newest observation (constant speed along its heading; heading and speed held); the query time
  itself (not the earlier sub-times) may also lie up to ``max_extrapolation_s`` before the first
  observation, extrapolated back from it (a window's oldest step, when a track's first message was
  lost or its clock phase starts it just after a grid time);
* otherwise (before the first observation, in a longer gap, further ahead) it is *not available*
  and left out of the mean.

The state at ``s`` is *covered* when the sub-time ``s`` itself is available; a covered state is the
mean over its available sub-times (at the start of a track there are fewer, as in the old rule).
A state is *exact* when an observation lies at ``s``, *extrapolated* when ``s`` lies after the
newest observation or before the first. Heading comes from the mean unit vector; speeds that are NaN (unknown) are
left out of the speed mean.

`states_at` runs compiled when the optional extension _resample.c was built (setup.py), in numpy
otherwise; the two give the same states (test/test_resample_kernel.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SUB_DT = 0.1        # s, sub-sample period of the smoothing mean (the training data's 10 Hz)
TIME_EPS = 1e-6     # s: stamps this close are equal (float64 keeps ~2e-7 s at epoch-sized stamps)
EXACT_TOL = 1e-3    # s: an observation this close to a step time is "at" it (reported as observed)
X, Y, COS, SIN, SPEED = range(5)

try:
    from . import _resample                # the compiled rule (optional)
except ImportError:                        # pragma: no cover - a build without a C compiler
    _resample = None


def n_sub_steps(smooth_s: float, sub_dt: float = SUB_DT) -> int:
    """Sub-times of the smoothing mean (1 = no smoothing)."""
    return max(1, int(round(smooth_s / sub_dt))) if smooth_s > 0 else 1


@dataclass
class States:
    """Smoothed states at P query times (arrays of shape (P,))."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    covered: np.ndarray        # bool: the query time itself is available
    exact: np.ndarray          # bool: an observation within EXACT_TOL of the query time
    extrapolated: np.ndarray   # bool: the query time lies after the newest observation


def states_at(t: np.ndarray, vals: np.ndarray, q: np.ndarray, smooth_s: float, max_gap_s: float,
              max_extrapolation_s: float, sub_dt: float = SUB_DT) -> States:
    """Smoothed states at query times ``q`` (P,) from observation windows ``t`` (P, K), sorted
    ascending per row, empty places ``-inf`` (at the front), and their values ``vals`` (P, K, 5):
    x, y, cos(heading), sin(heading), speed (NaN = unknown). Row p holds the observations that
    query p may need (module docstring)."""
    t = np.asarray(t, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    P, K = t.shape
    n = n_sub_steps(smooth_s, sub_dt)
    if _resample is not None and K >= 1 and n <= _resample.MAX_SUB_TIMES and np.shape(vals)[-1] >= 5:
        return _states_compiled(t, vals, q, n, sub_dt, max_gap_s, max_extrapolation_s)
    return _states_numpy(t, vals, q, n, sub_dt, max_gap_s, max_extrapolation_s)


def _states_compiled(t, vals, q, n, sub_dt, max_gap_s, max_extrapolation_s) -> States:
    P, K = t.shape
    vals = np.ascontiguousarray(vals, dtype=np.float64)
    out = np.empty((5, P))
    flags = np.empty((3, P), dtype=bool)
    _resample.states(np.ascontiguousarray(t), vals, np.ascontiguousarray(q), out, flags, P, K, vals.shape[-1], n,
                     float(sub_dt), float(max_gap_s), float(max_extrapolation_s))
    heading = np.where(flags[0], np.arctan2(out[4], out[3]), np.nan)
    return States(out[0], out[1], heading, out[2], flags[0], flags[1], flags[2])


def _states_numpy(t, vals, q, n, sub_dt, max_gap_s, max_extrapolation_s) -> States:
    P, K = t.shape
    s = q[:, None] - sub_dt * np.arange(n)[None, :]                       # (P, n) sub-times
    # index of the last observation at or before each sub-time (within TIME_EPS), -1 = none
    left = (t[:, None, :] <= s[:, :, None] + TIME_EPS).sum(axis=2) - 1    # (P, n)
    base = (np.arange(P) * K)[:, None]                                   # flat places: one take per array
    li = base + np.maximum(left, 0)
    ri = base + np.minimum(left + 1, K - 1)
    tf = t.ravel()
    tl = np.where(left >= 0, tf.take(li), -np.inf)
    has_r = (left + 1 <= K - 1)
    tr = np.where(has_r, tf.take(ri), np.inf)
    has_l = np.isfinite(tl)
    has_r &= np.isfinite(tr)
    exact = has_l & (s - tl <= TIME_EPS)
    interp = has_l & has_r & ~exact & (tr - tl <= max_gap_s + TIME_EPS)
    extrap = has_l & ~has_r & ~exact & (s - tl <= max_extrapolation_s + TIME_EPS)
    # the query time itself (not the smoothing's earlier sub-times) may also lie before the first
    # observation by up to max_extrapolation_s: a window's oldest step when the first message of a
    # track was lost or its clock phase starts it just after a grid time
    back = ~has_l & has_r & (np.arange(n)[None, :] == 0) & (tr - s <= max_extrapolation_s + TIME_EPS) & \
        (tr - s > TIME_EPS)
    avail = exact | interp | extrap | back
    vals = np.asarray(vals)
    vf = vals.reshape(P * K, vals.shape[-1])
    vl = vf.take(li, axis=0)                                              # (P, n, 5)
    vr = vf.take(ri, axis=0)
    # before the first observation: the value of the first observation (moved back below)
    vl = np.where((~has_l & has_r)[:, :, None], vr, vl)
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(interp, (s - tl) / np.where(interp, tr - tl, 1.0), 0.0)[:, :, None]
    v = np.where(interp[:, :, None], (1.0 - w) * vl + w * vr, vl)
    if extrap.any() or back.any():
        extrap = extrap | back
        dt = np.where(back, s - tr, np.where(extrap, s - tl, 0.0))
        sp = np.where(np.isfinite(vl[:, :, SPEED]), vl[:, :, SPEED], 0.0)
        c, sn = vl[:, :, COS], vl[:, :, SIN]
        norm = np.hypot(c, sn)
        norm = np.where(norm > 0, norm, 1.0)
        v = v.copy()
        v[:, :, X] = np.where(extrap, vl[:, :, X] + sp * dt * c / norm, v[:, :, X])
        v[:, :, Y] = np.where(extrap, vl[:, :, Y] + sp * dt * sn / norm, v[:, :, Y])
    cnt = avail.sum(axis=1)
    den = np.maximum(cnt, 1)
    # positions relative to the newest sub-time's value (precision with large coordinates)
    x0 = np.where(avail[:, 0], v[:, 0, X], 0.0)
    y0 = np.where(avail[:, 0], v[:, 0, Y], 0.0)
    mx = np.where(avail, v[:, :, X] - x0[:, None], 0.0).sum(1) / den + x0
    my = np.where(avail, v[:, :, Y] - y0[:, None], 0.0).sum(1) / den + y0
    mc = np.where(avail, v[:, :, COS], 0.0).sum(1)
    ms = np.where(avail, v[:, :, SIN], 0.0).sum(1)
    spd = v[:, :, SPEED]
    sp_ok = avail & np.isfinite(spd)
    n_sp = sp_ok.sum(1)
    msp = np.where(n_sp > 0, np.where(sp_ok, spd, 0.0).sum(1) / np.maximum(n_sp, 1), np.nan)
    covered = avail[:, 0]
    near = (has_l[:, 0] & (q - tl[:, 0] <= EXACT_TOL)) | (has_r[:, 0] & (tr[:, 0] - q <= EXACT_TOL))
    nan = np.nan
    return States(np.where(covered, mx, nan), np.where(covered, my, nan),
                  np.where(covered, np.arctan2(ms, mc), nan), np.where(covered, msp, nan),
                  covered, covered & near & ~extrap[:, 0], covered & extrap[:, 0])


def track_windows(t: np.ndarray, vals: np.ndarray, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """For a track's sorted times ``t`` (n,) and values (n, 5), the (P, k) observation windows that
    end at the first observation after each query time (what `states_at` needs, padded -inf)."""
    t = np.asarray(t, dtype=np.float64)
    hi = np.searchsorted(t, np.asarray(q, dtype=np.float64) + TIME_EPS, side="right")   # first obs > q
    idx = np.minimum(hi, t.size - 1)[:, None] - np.arange(k - 1, -1, -1)[None, :]      # (P, k), ascending
    ok = idx >= 0
    idx = np.maximum(idx, 0)
    return np.where(ok, t[idx], -np.inf), np.where(ok[:, :, None], vals[idx], np.nan)


def window_len(smooth_s: float, max_gap_s: float, typical_dt: float, sub_dt: float = SUB_DT) -> int:
    """Observations a window of `track_windows` must hold for data sampled every ``typical_dt``."""
    span = (n_sub_steps(smooth_s, sub_dt) - 1) * sub_dt + max_gap_s
    return int(np.ceil(span / max(typical_dt, 1e-3))) + 3
