"""NGSIM per-vehicle CSV files (one vehicle per file, 10 Hz) -> one `Scene` per vehicle.

Columns used: ``Vehicle_ID``, ``Global_Time`` [ms], ``local_x(m)`` (lateral, from the left road
edge, growing to the right), ``local_y(m)`` (along the road), ``v_Vel(m)`` [m/s]. Map frame:
x = local_y, y = -local_x, so that +y is the driver's left and the 12 ft lane rule of
EVALUATION.md (lane = floor(local_x / 3.6576) + 1, lane 1 leftmost) is the lane map
`lanes.ngsim_lane_map()`. Heading comes from the displacement over the previous 0.5 s (the files
have none). Vehicle size is not in the files: 4.5 m x 1.8 m is assumed and recorded in the scene
meta. Each vehicle is its own scene and split group (EVALUATION.md: split by vehicle); only a
subset of traffic is present, so these scenes carry no surrounding vehicles.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ..lanes import LaneMap, ngsim_lane_map
from ..tracks import Scene, Track, TrackError, heading_from_displacement

REQUIRED = ("Vehicle_ID", "Global_Time", "local_x(m)", "local_y(m)", "v_Vel(m)")
DEFAULT_LENGTH_M = 4.5
DEFAULT_WIDTH_M = 1.8


class NgsimCsvError(ValueError):
    """A per-vehicle CSV file that cannot be read; the message names file and line."""


def is_ngsim_csv(path: Path) -> bool:
    try:
        with open(path, newline="") as f:
            header = f.readline()
    except (OSError, UnicodeDecodeError):
        return False
    cols = [c.strip() for c in header.split(",")]
    return all(c in cols for c in REQUIRED)


_MAP: LaneMap | None = None


def shared_lane_map() -> LaneMap:
    global _MAP
    if _MAP is None:
        _MAP = ngsim_lane_map()
    return _MAP


def read_vehicle(path: str | Path, lane_map: LaneMap | None = None) -> Scene:
    path = Path(path)
    try:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            try:
                header = [c.strip() for c in next(reader)]
            except StopIteration:
                raise NgsimCsvError(f"{path}: empty file") from None
            missing = [c for c in REQUIRED if c not in header]
            if missing:
                raise NgsimCsvError(f"{path}: missing column(s) {missing}")
            col = {c: header.index(c) for c in REQUIRED}
            rows = []
            lines = []
            for rec in reader:
                lineno = reader.line_num
                if not rec or all(not c.strip() for c in rec):
                    continue
                try:
                    row = (rec[col["Vehicle_ID"]].strip(), float(rec[col["Global_Time"]]),
                           float(rec[col["local_x(m)"]]), float(rec[col["local_y(m)"]]),
                           float(rec[col["v_Vel(m)"]]))
                except (ValueError, IndexError):
                    raise NgsimCsvError(f"{path}: line {lineno}: malformed row {rec[:6]!r}") from None
                if not all(math.isfinite(v) for v in row[1:]):
                    raise NgsimCsvError(f"{path}: line {lineno}: non-finite value in {rec[:8]!r}")
                rows.append(row)
                lines.append(lineno)
    except csv.Error as exc:
        raise NgsimCsvError(f"{path}: line {reader.line_num}: malformed CSV ({exc})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise NgsimCsvError(f"{path}: cannot read ({exc})") from None
    if not rows:
        raise NgsimCsvError(f"{path}: no data rows")
    ids = {r[0] for r in rows}
    if len(ids) != 1:
        raise NgsimCsvError(f"{path}: expected one vehicle per file, found ids {sorted(ids)[:5]}")
    vid = rows[0][0]
    a = np.array([r[1:] for r in rows], dtype=np.float64)
    order = np.argsort(a[:, 0], kind="stable")
    a = a[order]
    t = a[:, 0] / 1000.0
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        l0, l1 = sorted((lines[order[k]], lines[order[k + 1]]))
        raise NgsimCsvError(f"{path}: Global_Time not strictly increasing: lines {l0} and {l1} have the same "
                            f"time {a[k, 0]:g}")
    x = a[:, 2]
    y = -a[:, 1]
    heading = heading_from_displacement(t, x, y, lag_s=0.5)
    try:
        track = Track(vid, t, x, y, heading, a[:, 3], DEFAULT_LENGTH_M, DEFAULT_WIDTH_M)
    except TrackError as exc:
        raise NgsimCsvError(f"{path}: {exc}") from None
    return Scene(scene_id=f"ngsim_vehicle_{vid}", tracks=[track], lane_map=lane_map or shared_lane_map(),
                 group=vid, source=str(path), dt=0.1,
                 meta={"format": "ngsim_csv", "assumed_size_m": [DEFAULT_LENGTH_M, DEFAULT_WIDTH_M]})
