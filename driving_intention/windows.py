"""Per-vehicle feature rows on the 0.5 s grid, offline (whole scenes) -- the same rule the node uses.

The rule, shared with the live node (online/) so that both give the same windows for the same data:

1. *States* (resample.py): a vehicle's state at a grid time is the mean of its trajectory,
   interpolated between its observations, at the 5 sub-times s, s - 0.1, ..., s - 0.4 s (the
   smoothing of smooth_s = 0.5 s at the training data's 10 Hz; on 10 Hz data this is the mean of
   the 0.5 s bin that ends at s, at any other rate the same filter). Observations more than
   `MAX_GAP_S` apart are not interpolated across.
2. *Grid*: window steps sit on absolute multiples of step_s (0.5 s); a step inside the vehicle's
   track (first to last observation) takes its state there, a step outside it is missing.
3. *Noise*: the error of the vehicle's positions at the grid time, estimated from its observations of the
   last 6 s and the covariance they report (estimation/noise.py).
4. *Rows*: the feature row of every vehicle at a grid time is computed from the states of all
   vehicles at that time (features.compute_rows), so surrounding vehicles are taken at the same
   time as the target; its lane is assigned by estimation/map_matching.py (a vehicle whose noisy
   position wanders over a line and back keeps its lane; one slightly off the map is put on it), in
   time order along each vehicle's steps.

`scene_series` applies this to every vehicle of a scene and returns its grid rows and lanes: the
assigned lane that the features are relative to, and the lane holding the smoothed point itself, which
the labels use (EVALUATION.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .estimation import map_matching, noise
from .features import RegionParams, Snapshot, columns, compute_rows, resolve_feature_set
from .resample import TIME_EPS, States, states_at, track_windows, window_len  # noqa: F401 (TIME_EPS: re-export)
from .tracks import Scene, Track

STEP_S = 0.5
WINDOW_STEPS = 9
SMOOTH_S = 0.5
TIME_TOL = 1e-3   # s: a grid step this close outside a track still belongs to it
MAX_GAP_S = 1.0   # s: observations further apart are not interpolated across (the node's max_gap_s)


@dataclass
class VehicleSeries:
    """Grid rows of one vehicle: step k of the grid is time k * step_s."""

    vehicle_id: str
    k: np.ndarray          # (n,) int grid indices, increasing (gaps possible)
    rows: np.ndarray       # (n, F)
    lane: np.ndarray       # (n,) the lane assigned (the rows' d1 / d2 are relative to it), -1 off the map
    observed: np.ndarray   # (n,) bool: an observation at the step time (else interpolated)
    step_s: float = STEP_S
    point_lane: np.ndarray | None = None   # (n,) the lane holding the smoothed point (the labels'); None = lane
    white: np.ndarray | None = None        # (n,) estimated white position error [m] (estimation/noise.py)
    drift: np.ndarray | None = None        # (n,) estimated drifting position error [m]

    @property
    def label_lane(self) -> np.ndarray:
        """The lane the labels read (EVALUATION.md: the lane that holds the vehicle's reference point)."""
        return self.lane if self.point_lane is None else self.point_lane

    @property
    def t(self) -> np.ndarray:
        return self.k * self.step_s


def track_values(track: Track) -> np.ndarray:
    """(n, 10) x, y, cos(heading), sin(heading), speed -- what resample.states_at interpolates -- and the
    reported variances var_x, cov_xy, var_y, var_yaw, var_speed (NaN: none) that estimation.noise reads."""
    out = np.full((len(track), noise.N_VALUES), np.nan)
    out[:, 0], out[:, 1], out[:, 2], out[:, 3], out[:, 4] = (track.x, track.y, np.cos(track.heading),
                                                             np.sin(track.heading), track.speed)
    if track.cov is not None:
        out[:, 5:] = track.cov
    return out


def grid_noise(track: Track, g: np.ndarray) -> noise.Noise:
    """The track's noise estimates at times ``g`` (estimation.noise, windows cut from the track)."""
    tw, vw = track_windows(track.t, track_values(track), g, min(noise.MAX_OBS + 1, len(track)))
    return noise.estimate(tw, vw, g)


def grid_states(track: Track, g: np.ndarray, smooth_s: float = SMOOTH_S, max_gap_s: float = MAX_GAP_S,
                max_extrapolation_s: float = TIME_TOL) -> States:
    """The track's smoothed states at times ``g`` (resample.states_at, windows cut from the track)."""
    dts = np.diff(track.t)
    k = window_len(smooth_s, max_gap_s, float(dts.min()) if dts.size else 0.1)
    tw, vw = track_windows(track.t, track_values(track), g, min(k, len(track)))
    return states_at(tw, vw, g, smooth_s, max_gap_s, max_extrapolation_s)


def scene_series(scene: Scene, feature_set: str, params: RegionParams = RegionParams(),
                 step_s: float = STEP_S, smooth_s: float = SMOOTH_S, max_gap_s: float = MAX_GAP_S) -> list[VehicleSeries]:
    fs = resolve_feature_set(feature_set)
    tracks = [tr for tr in scene.tracks if len(tr)]
    per = []                       # per track: grid indices and states of its covered steps
    marg = []                      # ... and the lane assignment's margins there, and the noise estimates
    for tr in tracks:
        k0 = int(np.ceil((tr.t_start - TIME_TOL) / step_s))
        k1 = int(np.floor((tr.t_end + TIME_TOL) / step_s))
        ks = np.arange(k0, k1 + 1, dtype=np.int64)
        st = grid_states(tr, ks * step_s, smooth_s, max_gap_s)
        per.append((ks[st.covered], st, st.covered))
        nz = grid_noise(tr, ks[st.covered] * step_s)
        marg.append((map_matching.margin(nz.white, nz.drift, nz.reported), nz.white, nz.drift))
    lengths = np.array([tr.length for tr in tracks])
    widths = np.array([tr.width for tr in tracks])
    # every covered (track, grid step) pair
    v_of = np.concatenate([np.full(int(c.sum()), v, dtype=np.int64) for v, (_, _, c) in enumerate(per)]) \
        if per else np.zeros(0, dtype=np.int64)
    k_of = np.concatenate([ks for ks, _, _ in per]) if per else np.zeros(0, dtype=np.int64)
    cat = lambda name: np.concatenate([getattr(st, name)[c] for _, st, c in per]) if per else np.zeros(0)  # noqa: E731
    x, y, h, v = cat("x"), cat("y"), cat("heading"), cat("speed")
    exact = np.concatenate([st.exact[c] for _, st, c in per]) if per else np.zeros(0, bool)
    m_of = np.concatenate([m for m, _, _ in marg]) if marg else np.zeros(0)
    values = np.empty((k_of.size, len(columns(fs))))
    lane = np.empty(k_of.size, dtype=np.int64)
    point_lane = np.empty(k_of.size, dtype=np.int64)
    # rows of a target-only set do not depend on other vehicles: one batch for the whole scene
    groups = [np.arange(k_of.size)] if fs.startswith("target.") else \
        np.split(np.argsort(k_of, kind="stable"), np.flatnonzero(np.diff(np.sort(k_of, kind="stable"))) + 1)
    for idx in groups:
        if idx.size == 0:
            continue
        snap = Snapshot(x[idx], y[idx], h[idx], v[idx], lengths[v_of[idx]], widths[v_of[idx]], m_of[idx])
        rows = compute_rows(scene.lane_map, snap, fs, params)
        values[idx] = rows.values
        lane[idx] = rows.lane
        point_lane[idx] = rows.point_lane
    cols = columns(fs)
    i1, i2 = cols.index("d1"), cols.index("d2")
    out = []
    start = 0
    for vi, (tr, (ks, _, _), (m, white, drift)) in enumerate(zip(tracks, per, marg)):
        n = ks.size
        if n:
            sl = slice(start, start + n)
            rows_v = values[sl]
            ln, rows_v[:, i1], rows_v[:, i2] = map_matching.stick_series(scene.lane_map, ks, lane[sl], rows_v[:, i1],
                                                                         rows_v[:, i2], m, 1)
            out.append(VehicleSeries(tr.vehicle_id, ks, rows_v, ln, exact[sl], step_s, point_lane[sl], white, drift))
        start += n
    return out
