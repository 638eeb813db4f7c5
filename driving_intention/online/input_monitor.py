"""Is the live input like what the model was trained on? (out-of-distribution monitor)

Every answered vehicle's newest window row is tested against the model's recorded input ranges
(models/input_ranges.py). Over the last ``window_s`` of stamp time the monitor keeps, per column,
how many of the vehicle answers had that input below / above the training range. ``alerts()``
names the columns whose share stays at or above ``warn_share`` once at least ``min_answers``
answers are in the window: the node logs a warning once per column and side, and reports the shares
in its diagnostics, so a user learns from the node that the model does not fit the road.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from ..models.input_ranges import InputRanges


@dataclass
class Alert:
    column: str
    side: str           # "above" | "below"
    share: float        # of the vehicle answers in the window
    typical: float      # mean value of the column over the window's answers outside on that side
    lo: float           # the training's 1st / 99th percentiles
    hi: float

    def text(self, window_s: float, data: str) -> str:
        return (f"{self.share:.0%} of the vehicles answered in the last {window_s:g} s have {self.column} "
                f"{self.side} the model's training range ({self.lo:.3g} .. {self.hi:.3g}, 1st-99th percentile of "
                f"{data}; typical value here {self.typical:.3g}): the model may not fit this road or feed")


class InputMonitor:
    def __init__(self, ranges: InputRanges | None, window_s: float = 10.0, warn_share: float = 0.2,
                 min_answers: int = 50):
        self.ranges = ranges
        self.window_s = float(window_s)
        self.warn_share = float(warn_share)
        self.min_answers = int(min_answers)
        self._entries: deque = deque()   # (t, n, any_out, below (K,), above (K,), sum_below (K,), sum_above (K,))
        K = len(ranges.names) if ranges else 0
        self._n = 0
        self._any = 0
        self._below = np.zeros(K, dtype=np.int64)
        self._above = np.zeros(K, dtype=np.int64)
        self._sum_below = np.zeros(K)
        self._sum_above = np.zeros(K)
        self.total_answers = 0        # since start: answers seen, with any column outside, per column and side
        self.total_outside = 0
        self.total_below = np.zeros(K, dtype=np.int64)
        self.total_above = np.zeros(K, dtype=np.int64)

    @property
    def active(self) -> bool:
        return self.ranges is not None

    def add(self, t: float, rows: np.ndarray) -> None:
        """The newest rows (n, F_all) of the vehicles answered at stamp time ``t``."""
        if self.ranges is None or rows.shape[0] == 0:
            self._expire(t)
            return
        below, above = self.ranges.outside(rows)
        vals = np.asarray(rows, dtype=np.float64)[:, self.ranges.index]
        any_out = int((below | above).any(axis=1).sum())
        b, a = below.sum(axis=0), above.sum(axis=0)
        sb = np.where(below, vals, 0.0).sum(axis=0)
        sa = np.where(above, vals, 0.0).sum(axis=0)
        n = int(rows.shape[0])
        self._entries.append((t, n, any_out, b, a, sb, sa))
        self._n += n
        self._any += any_out
        self._below += b
        self._above += a
        self._sum_below += sb
        self._sum_above += sa
        self.total_answers += n
        self.total_outside += any_out
        self.total_below += b
        self.total_above += a
        self._expire(t)

    def _expire(self, t: float) -> None:
        while self._entries and (self._entries[0][0] <= t - self.window_s or self._entries[0][0] > t + 1e-9):
            _, n, any_out, b, a, sb, sa = self._entries.popleft()
            self._n -= n
            self._any -= any_out
            self._below -= b
            self._above -= a
            self._sum_below -= sb
            self._sum_above -= sa

    def reset(self) -> None:
        """Forget the window (a time reset of the input)."""
        while self._entries:
            self._expire(float("inf"))

    def shares(self) -> dict:
        """Share of the window's vehicle answers with any / each column outside its range."""
        if self.ranges is None:
            return {}
        n = max(self._n, 1)
        out = {"answers": self._n, "any": self._any / n}
        for j, name in enumerate(self.ranges.names):
            out[name] = float((self._below[j] + self._above[j]) / n)
        return out

    def alerts(self) -> list[Alert]:
        if self.ranges is None or self._n < self.min_answers:
            return []
        out = []
        r = self.ranges
        for j, name in enumerate(r.names):
            for side, cnt, tot in (("below", self._below[j], self._sum_below[j]),
                                   ("above", self._above[j], self._sum_above[j])):
                share = cnt / self._n
                if cnt and share >= self.warn_share:
                    out.append(Alert(name, side, float(share), float(tot / cnt), float(r.p_lo[j]), float(r.p_hi[j])))
        return out
