"""A vehicle's state at a window's end, as the predicted paths start from it: the smoothed state (the rule of
the windows' steps, resample.py) moved on by the smoothing's lag.

The windows' states are the mean of the trajectory over the last ``smooth_s`` (resample.states_at): on a
noisy track that mean is sqrt(5) times less noisy than a position, but it lies where the vehicle was about
``lag_s = (n - 1) x 0.1 s / 2`` earlier (0.2 s for the default 0.5 s: 3 m at 15 m/s). `ahead` moves it on
along its heading by speed x lag: for a vehicle at constant velocity that is exactly its position at the
window's end, through a tracker's or a GNSS unit's error the error of the mean. The node's answers (x, y,
heading of VehicleIntention's paths, markers) and the offline paths' evaluation (path_eval.py) use it.
"""
from __future__ import annotations

import numpy as np

from ..resample import SUB_DT, States, n_sub_steps


def lag_s(smooth_s: float) -> float:
    """How far behind the query time the smoothed state lies for a trajectory at constant velocity [s]."""
    return (n_sub_steps(smooth_s) - 1) * SUB_DT / 2.0


def ahead(st: States, smooth_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of the smoothed states ``st`` moved on by the smoothing's lag along their heading (speed unknown:
    not moved)."""
    dt = lag_s(smooth_s)
    sp = np.where(np.isfinite(st.speed), st.speed, 0.0)
    return st.x + dt * sp * np.cos(st.heading), st.y + dt * sp * np.sin(st.heading)
