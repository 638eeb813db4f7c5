"""Dataset-neutral trajectories: one `Track` per vehicle, a `Scene` of tracks sharing a lane map.

Every dataset reader (CommonRoad, NGSIM per-vehicle CSV, SUMO output) produces this form, and so
does the bag reader, so that samples, features and models never see a file format. Positions are
in a right-handed map frame (x, y in metres; heading in radians, counter-clockwise from +x), times
in seconds on one clock per scene (the stamps a live system would carry).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from .lanes import LaneMap


class TrackError(ValueError):
    """A track whose arrays are inconsistent (shapes, order, non-finite values)."""


@dataclass
class Track:
    """Stamped states of one vehicle, strictly increasing in time."""

    vehicle_id: str
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    length: float
    width: float
    # (n, 5) the variances each observation's message reported (var_x, cov_xy, var_y, var_yaw, var_speed,
    # online.validation.COV_COLUMNS; NaN = not reported); None = no covariance at all (most data sets)
    cov: np.ndarray | None = None

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("t", "x", "y", "heading", "speed"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.ndim != 1:
                raise TrackError(f"track {self.vehicle_id!r}: {name} must be 1-D, got shape {a.shape}")
            arrays[name] = a
        n = arrays["t"].size
        for name, a in arrays.items():
            if a.size != n:
                raise TrackError(f"track {self.vehicle_id!r}: {name} has {a.size} values, t has {n}")
            if not np.all(np.isfinite(a)):
                raise TrackError(f"track {self.vehicle_id!r}: {name} has non-finite values")
            setattr(self, name, a)
        if self.cov is not None:
            c = np.asarray(self.cov, dtype=np.float64)
            if c.shape != (n, 5):
                raise TrackError(f"track {self.vehicle_id!r}: cov must have shape ({n}, 5), got {c.shape}")
            if np.any(np.isinf(c)):
                raise TrackError(f"track {self.vehicle_id!r}: cov has infinite values (NaN = not reported)")
            self.cov = c
        if n and np.any(np.diff(arrays["t"]) <= 0):
            raise TrackError(f"track {self.vehicle_id!r}: times are not strictly increasing")
        if not (np.isfinite(self.length) and np.isfinite(self.width) and self.length > 0 and self.width > 0):
            raise TrackError(f"track {self.vehicle_id!r}: length/width must be positive, got "
                             f"{self.length}/{self.width}")
        self.vehicle_id = str(self.vehicle_id)
        self.length = float(self.length)
        self.width = float(self.width)

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def t_start(self) -> float:
        return float(self.t[0])

    @property
    def t_end(self) -> float:
        return float(self.t[-1])


@dataclass
class Scene:
    """Tracks recorded together on one lane map.

    ``group`` is the unit of cross-validation splits (EVALUATION.md: by scene for CommonRoad, by
    vehicle for the per-vehicle CSV set); ``dt`` is the native sampling step of the source.
    """

    scene_id: str
    tracks: list[Track]
    lane_map: "LaneMap"
    group: str
    source: str = ""
    dt: float = 0.1
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        ids = [tr.vehicle_id for tr in self.tracks]
        if len(set(ids)) != len(ids):
            raise TrackError(f"scene {self.scene_id!r}: repeated vehicle ids")

    @property
    def t_start(self) -> float:
        return min((tr.t_start for tr in self.tracks if len(tr)), default=0.0)

    @property
    def t_end(self) -> float:
        return max((tr.t_end for tr in self.tracks if len(tr)), default=0.0)

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start if self.tracks else 0.0


def heading_from_displacement(t: np.ndarray, x: np.ndarray, y: np.ndarray, lag_s: float = 0.5,
                              min_move_m: float = 0.05) -> np.ndarray:
    """Heading of each state from the displacement since the state ``lag_s`` earlier.

    For sources without an orientation (NGSIM CSV). The first states use the displacement to the
    state ``lag_s`` later; where the vehicle has moved less than ``min_move_m`` the previous heading
    is kept (a stopped vehicle keeps its heading).
    """
    t = np.asarray(t, float)
    n = t.size
    if n == 0:
        return np.zeros(0)
    if n == 1:
        return np.zeros(1)
    j = np.searchsorted(t, t - lag_s + 1e-9)          # first state not older than lag
    i0 = np.clip(j, 0, n - 1)
    back = np.arange(n)
    # where there is no state lag_s earlier, look forward instead
    fwd = np.clip(np.searchsorted(t, t + lag_s - 1e-9), 0, n - 1)
    a = np.where(t - t[0] >= lag_s - 1e-9, i0, back)
    b = np.where(t - t[0] >= lag_s - 1e-9, back, fwd)
    dx = x[b] - x[a]
    dy = y[b] - y[a]
    moved = np.hypot(dx, dy) >= min_move_m
    h = np.arctan2(dy, dx)
    if not moved.any():
        return np.zeros(n)
    # carry the last valid heading forward (and the first valid one backward)
    idx = np.where(moved, np.arange(n), -1)
    idx = np.maximum.accumulate(idx)
    first = int(np.argmax(moved))
    idx[idx < 0] = first
    return h[idx]
