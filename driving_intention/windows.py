"""Per-vehicle feature rows on the 0.5 s grid, offline (whole scenes) -- the same rule the node uses.

The rule, shared with the live node (online/) so that both give the same windows for the same data:

1. *States* (resample.py): a vehicle's state at a grid time is the mean of its trajectory,
   interpolated between its observations, at the 5 sub-times s, s - 0.1, ..., s - 0.4 s (the
   smoothing of smooth_s = 0.5 s at the training data's 10 Hz; on 10 Hz data this is the mean of
   the 0.5 s bin that ends at s, at any other rate the same filter). Observations more than
   `MAX_GAP_S` apart are not interpolated across.
2. *Grid*: window steps sit on absolute multiples of step_s (0.5 s); a step inside the vehicle's
   track (first to last observation) takes its state there, a step outside it is missing.
3. *Rows*: the feature row of every vehicle at a grid time is computed from the states of all
   vehicles at that time (features.compute_rows), so surrounding vehicles are taken at the same
   time as the target.

`scene_series` applies this to every vehicle of a scene and returns its grid rows and lanes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    lane: np.ndarray       # (n,) lane index, -1 off the map
    observed: np.ndarray   # (n,) bool: an observation at the step time (else interpolated)
    step_s: float = STEP_S

    @property
    def t(self) -> np.ndarray:
        return self.k * self.step_s


def track_values(track: Track) -> np.ndarray:
    """(n, 5) x, y, cos(heading), sin(heading), speed: what resample.states_at interpolates."""
    return np.stack([track.x, track.y, np.cos(track.heading), np.sin(track.heading), track.speed], axis=1)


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
    for tr in tracks:
        k0 = int(np.ceil((tr.t_start - TIME_TOL) / step_s))
        k1 = int(np.floor((tr.t_end + TIME_TOL) / step_s))
        ks = np.arange(k0, k1 + 1, dtype=np.int64)
        st = grid_states(tr, ks * step_s, smooth_s, max_gap_s)
        per.append((ks[st.covered], st, st.covered))
    lengths = np.array([tr.length for tr in tracks])
    widths = np.array([tr.width for tr in tracks])
    # every covered (track, grid step) pair
    v_of = np.concatenate([np.full(int(c.sum()), v, dtype=np.int64) for v, (_, _, c) in enumerate(per)]) \
        if per else np.zeros(0, dtype=np.int64)
    k_of = np.concatenate([ks for ks, _, _ in per]) if per else np.zeros(0, dtype=np.int64)
    cat = lambda name: np.concatenate([getattr(st, name)[c] for _, st, c in per]) if per else np.zeros(0)  # noqa: E731
    x, y, h, v = cat("x"), cat("y"), cat("heading"), cat("speed")
    exact = np.concatenate([st.exact[c] for _, st, c in per]) if per else np.zeros(0, bool)
    values = np.empty((k_of.size, len(columns(fs))))
    lane = np.empty(k_of.size, dtype=np.int64)
    # rows of a target-only set do not depend on other vehicles: one batch for the whole scene
    groups = [np.arange(k_of.size)] if fs.startswith("target.") else \
        np.split(np.argsort(k_of, kind="stable"), np.flatnonzero(np.diff(np.sort(k_of, kind="stable"))) + 1)
    for idx in groups:
        if idx.size == 0:
            continue
        snap = Snapshot(x[idx], y[idx], h[idx], v[idx], lengths[v_of[idx]], widths[v_of[idx]])
        rows = compute_rows(scene.lane_map, snap, fs, params)
        values[idx] = rows.values
        lane[idx] = rows.lane
    out = []
    start = 0
    for vi, (tr, (ks, _, _)) in enumerate(zip(tracks, per)):
        n = ks.size
        if n:
            sl = slice(start, start + n)
            out.append(VehicleSeries(tr.vehicle_id, ks, values[sl], lane[sl], exact[sl], step_s))
        start += n
    return out
