"""What a model's training inputs covered, recorded in the model file, and the test of live input
against it (the out-of-distribution warning of the node, online/input_monitor.py).

``model.meta["input_ranges"]`` (written by models/train.py, plain JSON like the rest of the meta):

* ``columns``: the feature columns the model reads (the HMMs' ``column_index`` and the decision's
  context columns), by name; ``index`` their positions in the feature set's row,
* ``lo`` / ``hi``: the PCT_LO-th and PCT_HI-th percentiles of every training row (all steps of all
  training windows) per column, and ``pct`` = [PCT_LO, PCT_HI],
* ``margin``: a row value counts as outside when it lies more than margin x (hi - lo) below lo or
  above hi (so the training data itself is outside for well under 2 % of its rows per column),
* ``rows``: how many rows the percentiles come from, ``data``: the training data (folder names
  and kinds, from the training command), ``feature_set``.

A model file without ``input_ranges`` (trained before they were recorded) still loads; the node then
reports that it cannot tell (`InputRanges.from_model` returns None).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..features import columns as feature_columns
from .model import ModelError

PCT_LO, PCT_HI = 1.0, 99.0
MARGIN = 0.1


def read_columns(model) -> list[int]:
    """Feature-row positions the model reads as values: its HMM columns, then the decision's context
    columns (unless the decision reads them relative to their window mean: their level is not an input)."""
    cols = [int(c) for c in model.column_index]
    if model.decision.get("context_relative", False):
        return cols
    for c in model.decision.get("context_columns", []) or []:
        if int(c) not in cols:
            cols.append(int(c))
    return cols


def training_ranges(X: np.ndarray, feature_set: str, cols: list[int], data=None) -> dict:
    """The ``input_ranges`` record of training windows ``X`` (N, T, F_all) for the columns ``cols``."""
    names = feature_columns(feature_set)
    rows = np.asarray(X, dtype=np.float64)[:, :, cols].reshape(-1, len(cols))
    lo, hi = [], []
    for j in range(len(cols)):
        v = rows[:, j]
        v = v[np.isfinite(v)]
        if v.size < 2:
            raise ModelError(f"no finite training values of column {names[cols[j]]} to record its range")
        lo.append(float(np.percentile(v, PCT_LO)))
        hi.append(float(np.percentile(v, PCT_HI)))
    return {"feature_set": feature_set, "columns": [names[c] for c in cols], "index": [int(c) for c in cols],
            "pct": [PCT_LO, PCT_HI], "lo": lo, "hi": hi, "margin": MARGIN, "rows": int(rows.shape[0]),
            "data": [{"name": str(d.get("path", "")).rstrip("/").split("/")[-1], "kind": d.get("kind")}
                     for d in (data or [])]}


def data_names(data: list) -> str:
    """The training data's folder names of an ``input_ranges`` record, for messages."""
    return ", ".join(d.get("name", "?") for d in data or []) or "unrecorded data"


@dataclass
class InputRanges:
    """A model's input ranges, ready to test rows: ``outside(rows)`` -> (below, above), (N, K) bool."""

    names: list
    index: np.ndarray
    lo: np.ndarray            # the bounds with the margin applied
    hi: np.ndarray
    p_lo: np.ndarray          # the recorded percentiles
    p_hi: np.ndarray
    data: list

    @staticmethod
    def from_model(model) -> "InputRanges | None":
        d = model.meta.get("input_ranges")
        if d is None:
            return None
        try:
            names = [str(n) for n in d["columns"]]
            index = np.asarray(d["index"], dtype=np.int64)
            p_lo = np.asarray(d["lo"], dtype=np.float64)
            p_hi = np.asarray(d["hi"], dtype=np.float64)
            margin = float(d.get("margin", MARGIN))
        except (KeyError, TypeError, ValueError) as exc:
            raise ModelError(f"meta.input_ranges is malformed ({exc})") from None
        K = len(names)
        n_feat = len(feature_columns(model.feature_set))
        if not (index.shape == p_lo.shape == p_hi.shape == (K,)) or K == 0:
            raise ModelError("meta.input_ranges: columns, index, lo and hi must have one entry per column")
        if np.any(index < 0) or np.any(index >= n_feat) or [feature_columns(model.feature_set)[i] for i in index] != names:
            raise ModelError(f"meta.input_ranges: columns {names} are not those of {model.feature_set} at {index.tolist()}")
        if not (np.all(np.isfinite(p_lo)) and np.all(np.isfinite(p_hi)) and np.all(p_lo <= p_hi)) or \
                not (np.isfinite(margin) and margin >= 0):
            raise ModelError("meta.input_ranges: lo <= hi must be finite, margin >= 0")
        span = p_hi - p_lo
        return InputRanges(names, index, p_lo - margin * span, p_hi + margin * span, p_lo, p_hi,
                           list(d.get("data") or []))

    def outside(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """rows (N, F_all) -> (below, above) (N, K): the value lies beyond the range (NaN: neither)."""
        v = np.asarray(rows, dtype=np.float64)[:, self.index]
        with np.errstate(invalid="ignore"):
            return v < self.lo[None, :], v > self.hi[None, :]

    def describe(self) -> str:
        src = data_names(self.data)
        parts = [f"{n} {a:.3g}..{b:.3g}" for n, a, b in zip(self.names, self.p_lo, self.p_hi)]
        return f"trained on {src}; 1st-99th percentiles: " + ", ".join(parts)
