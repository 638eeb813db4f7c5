"""Is the feed noisier than what the model was trained for? (the position-error monitor of the node)

Every answered vehicle's position error at its window end -- white and drifting, as estimation/noise.py
estimates it from the track and the covariance its messages report -- is kept over the last ``window_s`` of
stamp time. `summary()` gives their medians and the share of answers beyond the model's training (the 99th
percentile of its training windows' estimates, ``model.meta["noise"]``, with `MARGIN`); `alert()` a text when
that share stays at or above ``warn_share`` once at least ``min_answers`` answers are in the window: the node
logs it once and reports the figures in its diagnostics, so a user learns from the node that the feed is
noisier than anything the model saw (and which model file would fit: one trained with ``noise_levels`` that
cover the feed; for a GNSS-based V2X feed the bundled config/models/v2x.npz).
"""
from __future__ import annotations

from collections import deque

import numpy as np

MARGIN = 0.25        # an estimate counts as beyond the training when above (1 + MARGIN) x its 99th percentile + 0.05 m
FLOOR_M = 0.05
REPORTED_DRIFT_M = 0.3   # a model trained without reported covariances: a reported drift above this is beyond it


class NoiseMonitor:
    def __init__(self, noise_meta: dict | None, window_s: float = 10.0, warn_share: float = 0.2,
                 min_answers: int = 50):
        meta = noise_meta or {}
        self.levels = list(meta.get("levels") or [])
        hi = {k: (meta.get(k) or [None, None])[1] for k in ("white", "drift")}
        self.trained = {k: (None if v is None else float(v)) for k, v in hi.items()}
        self.limit = {k: (None if v is None else (1.0 + MARGIN) * v + FLOOR_M) for k, v in self.trained.items()}
        # a drift the messages report (their covariance) is held against the levels trained with a reported
        # covariance, not against the track-only estimates of the training windows: those read real tracks'
        # own unexplained lateral motion as drift (the CSV set's clean tracks up to 1.2 m at their 99th
        # percentile), which would hide a GNSS feed's reported metre of drift from a model that never saw one
        rep = [float(lv.get("drift_m") or 0.0) for lv in self.levels if lv.get("covariance", True)]
        self.reported_limit = (1.0 + MARGIN) * max(rep) + FLOOR_M if rep else REPORTED_DRIFT_M
        self.window_s = float(window_s)
        self.warn_share = float(warn_share)
        self.min_answers = int(min_answers)
        self._entries: deque = deque()       # (t, white (n,), drift (n,), reported (n,) bool)

    @property
    def active(self) -> bool:
        return self.trained["white"] is not None and self.trained["drift"] is not None

    def add(self, t: float, white: np.ndarray, drift: np.ndarray, reported: np.ndarray | None = None) -> None:
        """The estimates of the vehicles answered at stamp time ``t`` (NaN: none); ``reported``: whose messages
        report a covariance (their drift is the reported error less the white one; None: none do)."""
        white = np.asarray(white, dtype=np.float64)
        if white.size:                       # (the caller's arrays are its own: kept as they are)
            rep = np.zeros(white.size, dtype=bool) if reported is None else np.asarray(reported, dtype=bool)
            self._entries.append((t, white, np.asarray(drift, dtype=np.float64), rep))
        while self._entries and (self._entries[0][0] <= t - self.window_s or self._entries[0][0] > t + 1e-9):
            self._entries.popleft()

    def reset(self) -> None:
        self._entries.clear()

    def summary(self) -> dict:
        """Medians of the window's estimates, how many there are, and (when the model records its training) the
        share of them beyond it, per kind."""
        out = {"answers": 0}
        if not self._entries:
            return out
        rep = np.concatenate([e[3] for e in self._entries])
        for j, name in ((1, "white"), (2, "drift")):
            v = np.concatenate([e[j] for e in self._entries])
            ok = np.isfinite(v)
            out["answers"] = max(out["answers"], int(ok.sum()))
            out[f"{name}_median"] = float(np.median(v[ok])) if ok.any() else None
            lim = self.limit[name]
            if not ok.any() or lim is None:
                out[f"{name}_beyond_training"] = None
                continue
            if name == "drift":                  # a reported drift against the reported levels (see __init__)
                lim = np.where(rep, self.reported_limit, lim)[ok]
            out[f"{name}_beyond_training"] = float(np.mean(v[ok] > lim))
        return out

    def alert(self) -> str | None:
        """A warning text when the feed is noisier than the model's training, else None."""
        if not self.active:
            return None
        s = self.summary()
        if s["answers"] < self.min_answers:
            return None
        over = [k for k in ("white", "drift") if (s.get(f"{k}_beyond_training") or 0.0) >= self.warn_share]
        if not over:
            return None
        parts = [f"{k} position error median {s[f'{k}_median']:.2f} m, {s[f'{k}_beyond_training']:.0%} of the answers "
                 f"beyond the model's training (99th percentile {self.trained[k]:.2f} m)" for k in over]
        return (f"the feed is noisier than anything the model was trained on in the last {self.window_s:g} s: "
                + "; ".join(parts) + ": predictions degrade; use a model trained with noise_levels that cover "
                "this feed (a GNSS-based V2X feed: model_file models/v2x.npz)")
