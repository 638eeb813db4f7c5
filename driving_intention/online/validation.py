"""Input checks of the live cycle: a message's stamp against the feed's clock, each vehicle's values.

Bad input is never a crash and never silent: every check returns the reason that the vehicle or
message is answered with (STATUS_INVALID_INPUT) and counted under.

* `StampGate` -- the stamp of a message (a TrackedVehicleArray, or one Odometry message) against
  the newest stamp seen so far. Non-finite, zero and negative stamps and stamps from 2^31 s on
  (beyond a ROS time) are refused. A stamp older than the newest is *normal* (asynchronous V2V: vehicles' messages overtake each other, or a
  whole array arrives late) and passes; order is checked per vehicle (online/history.py) against
  ``reorder_allowance_s``. A jump of the clock, more than ``reset_backward_s`` back or
  ``max_forward_jump_s`` ahead, is refused unless ``confirm_jump_messages`` consecutive messages
  agree on the new time, which then restarts every window (a looped or restarted recording).
* `vehicle_reasons` -- ids (a string, not empty, not repeated in one message), finite and
  plausible position, heading, speed and size, and any problem the message conversion found.
* `covariance_of` -- the position / yaw / speed variances a message's PoseWithCovariance and
  TwistWithCovariance carry (`Batch.cov`). A covariance is information, never a reason to refuse a
  vehicle: an all-zero one is "not given" (most trackers and V2X units send zeros), a broken one
  (non-finite, not symmetric positive semi-definite, absurdly large) is ignored like a missing one and
  its vehicle gets a note (`Batch.cov_notes`, one fixed text per cause) that is counted, not refused.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import OnlineConfig


@dataclass
class Batch:
    """Observations of N vehicles at one stamp (one TrackedVehicleArray, or Odometry messages)."""

    ids: list
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    speed: np.ndarray        # NaN = unknown (derived from successive positions)
    length: np.ndarray
    width: np.ndarray
    # per vehicle: a problem the conversion from the message found ("" = none), e.g. a twist
    # whose speed is NaN (which must not pass as "speed unknown") or an orientation quaternion
    # that is not normalised; None = no such problems
    reasons: list | None = None
    # (N, 5) float64, the columns COV_COLUMNS: the variances the message reports (covariance_of), NaN
    # where it gives none; None = no covariance read at all (a Batch built without a message)
    cov: np.ndarray | None = None
    # per vehicle "" or why its covariance was ignored (covariance_of; the vehicle is still taken);
    # None = no such notes
    cov_notes: list | None = None

    @staticmethod
    def of(ids, x, y, heading, speed, length, width, reasons=None, cov=None, cov_notes=None) -> "Batch":
        f = lambda a: np.asarray(a, dtype=np.float64).reshape(-1)  # noqa: E731
        return Batch(list(ids), f(x), f(y), f(heading), f(speed), f(length), f(width),
                     None if reasons is None else list(reasons),
                     None if cov is None else np.asarray(cov, dtype=np.float64).reshape(-1, len(COV_COLUMNS)),
                     None if cov_notes is None else list(cov_notes))

    def __len__(self) -> int:
        return len(self.ids)

    def subset(self, idx: np.ndarray) -> "Batch":
        """The vehicles ``idx`` (indices) of this batch."""
        return Batch([self.ids[i] for i in idx], self.x[idx], self.y[idx], self.heading[idx], self.speed[idx],
                     self.length[idx], self.width[idx], None if self.reasons is None else [self.reasons[i] for i in idx],
                     None if self.cov is None else self.cov[idx],
                     None if self.cov_notes is None else [self.cov_notes[i] for i in idx])

    def check_shapes(self) -> None:
        """A Batch whose arrays disagree in length is a programming error of the caller."""
        n = len(self.ids)
        for name in ("x", "y", "heading", "speed", "length", "width"):
            a = getattr(self, name)
            if np.ndim(a) != 1 or len(a) != n:
                raise ValueError(f"Batch.{name} has shape {np.shape(a)}, expected ({n},)")
        if self.reasons is not None and len(self.reasons) != n:
            raise ValueError(f"Batch.reasons has {len(self.reasons)} entries, expected {n}")
        if self.cov is not None and np.shape(self.cov) != (n, len(COV_COLUMNS)):
            raise ValueError(f"Batch.cov has shape {np.shape(self.cov)}, expected ({n}, {len(COV_COLUMNS)})")
        if self.cov_notes is not None and len(self.cov_notes) != n:
            raise ValueError(f"Batch.cov_notes has {len(self.cov_notes)} entries, expected {n}")


# ---------------------------------------------------------------------- covariances of the messages
COV_COLUMNS = ("var_x", "cov_xy", "var_y", "var_yaw", "var_speed")
MAX_POSITION_VAR = 100.0 ** 2            # a position std above 100 m is no measurement
MAX_YAW_VAR = math.pi ** 2               # nor a yaw std above pi
MAX_SPEED_VAR = 100.0 ** 2               # nor a speed std above 100 m/s
NOTE_POSE_NONFINITE = "non-finite pose covariance (ignored)"
NOTE_POSE_NOT_PSD = "pose covariance not symmetric positive semi-definite (ignored)"
NOTE_POSE_POSITION = "pose covariance absurd: position std above 100 m (ignored)"
NOTE_POSE_YAW = "pose covariance absurd: yaw std above pi rad (ignored)"
NOTE_TWIST_NONFINITE = "non-finite twist covariance (ignored)"
NOTE_TWIST_NOT_PSD = "twist covariance not symmetric positive semi-definite (ignored)"
NOTE_TWIST_SPEED = "twist covariance absurd: speed std above 100 m/s (ignored)"
COV_NOTES = (NOTE_POSE_NONFINITE, NOTE_POSE_NOT_PSD, NOTE_POSE_POSITION, NOTE_POSE_YAW, NOTE_TWIST_NONFINITE,
             NOTE_TWIST_NOT_PSD, NOTE_TWIST_SPEED)
_SYMMETRY_RTOL, _SYMMETRY_ATOL, _PSD_RTOL = 1e-9, 1e-12, 1e-9


_NAN_ROWS = np.full((256, len(COV_COLUMNS)), np.nan)
_NAN_ROWS.flags.writeable = False


def no_covariance(n: int) -> np.ndarray:
    """The `Batch.cov` of n vehicles whose messages give no covariance: all NaN, a read-only view of one
    shared block (the usual message allocates nothing; copy it to write into it)."""
    global _NAN_ROWS
    if n > len(_NAN_ROWS):
        rows = np.full((max(n, 2 * len(_NAN_ROWS)), len(COV_COLUMNS)), np.nan)
        rows.flags.writeable = False
        _NAN_ROWS = rows
    return _NAN_ROWS[:n]


def reports_covariance(cov: np.ndarray | None) -> bool:
    """Whether a Batch.cov may hold a reported variance (False for None and for `no_covariance`'s rows)."""
    return cov is not None and cov.base is not _NAN_ROWS


def _matrix_problems(c: np.ndarray) -> np.ndarray:
    """Per row of c (m, 36), a row-major 6x6 with a nonzero entry: 0 = a covariance matrix, 1 = an entry
    not finite, 2 = not symmetric (|C - C^T| <= 1e-9 max|C| + 1e-12) positive semi-definite (smallest
    eigenvalue >= -1e-9 max|diag C|)."""
    out = np.zeros(len(c), dtype=np.int8)
    fin = np.isfinite(c).all(axis=1)
    out[~fin] = 1
    idx = np.flatnonzero(fin)
    if idx.size:
        C = c[idx].reshape(-1, 6, 6)
        with np.errstate(over="ignore", invalid="ignore"):
            scale = np.abs(C).max(axis=(1, 2))
            sym = np.abs(C - C.transpose(0, 2, 1)).max(axis=(1, 2)) <= _SYMMETRY_RTOL * scale + _SYMMETRY_ATOL
        ok = np.zeros(idx.size, dtype=bool)
        s = np.flatnonzero(sym)
        if s.size:
            # eigenvalues of C / max|C| (entries in [-1, 1]: no overflow in LAPACK), the test scaled alike
            Cs = C[s] / scale[s, None, None]
            diag = np.abs(np.diagonal(Cs, axis1=1, axis2=2)).max(axis=1)
            try:
                low = np.linalg.eigvalsh(Cs)[:, 0]
            except np.linalg.LinAlgError:          # pragma: no cover - one by one, a failure = not PSD
                low = np.array([_smallest_eigenvalue(m) for m in Cs])
            ok[s] = low >= -_PSD_RTOL * diag
        out[idx[~ok]] = 2
    return out


def _smallest_eigenvalue(m: np.ndarray) -> float:
    try:
        return float(np.linalg.eigvalsh(m)[0])
    except np.linalg.LinAlgError:
        return -math.inf


def _reported(v: np.ndarray) -> np.ndarray:
    """A variance of a valid matrix, NaN where its diagonal entry is 0 (not reported; or, within the
    positive semi-definiteness tolerance, just below 0): a reported variance is > 0."""
    return np.where(v > 0, v, np.nan)


def covariance_of(pose_cov, twist_cov, has_twist) -> tuple[np.ndarray, list | None]:
    """(cov (N, 5), notes or None) of N vehicles' PoseWithCovariance.covariance and
    TwistWithCovariance.covariance, (N, 36) each, row-major 6x6 over (x, y, z, roll, pitch, yaw), and
    has_twist (N,) bool. cov has the columns COV_COLUMNS: var_x = C[0,0], cov_xy = (C[0,1] + C[1,0]) / 2,
    var_y = C[1,1], var_yaw = C[5,5] of the pose, var_speed = T[0,0] of the twist (forward speed).

    An all-zero matrix is not given (NaN, no note): the common case, which costs one ``np.any``. A
    matrix that is not finite, not symmetric positive semi-definite or absurd (position std above 100 m,
    yaw std above pi, speed std above 100 m/s) is ignored alike, and its vehicle's note says why (the
    texts COV_NOTES; a vehicle with both matrices broken gets both, joined by "; "). In a valid matrix a
    diagonal entry of 0 means that component is not reported (NaN; cov_xy with either variance).
    The twist's matrix is read only where has_twist. Never raises for any values of the right shapes.
    When no vehicle gives either matrix, cov is `no_covariance` (read-only)."""
    pose_cov = np.asarray(pose_cov, dtype=np.float64)
    twist_cov = np.asarray(twist_cov, dtype=np.float64)
    n = len(pose_cov)
    notes = None
    pose_cov = pose_cov.reshape(n, 36)
    twist_cov = twist_cov.reshape(n, 36)
    pose_given, twist_given = bool(n) and np.any(pose_cov), bool(n) and np.any(twist_cov)
    if not (pose_given or twist_given):
        return no_covariance(n), notes
    cov = np.full((n, len(COV_COLUMNS)), np.nan)
    if pose_given:
        given = np.flatnonzero(pose_cov.any(axis=1))
        c = pose_cov[given]
        prob = _matrix_problems(c)
        with np.errstate(invalid="ignore"):
            prob[(prob == 0) & ((c[:, 0] > MAX_POSITION_VAR) | (c[:, 7] > MAX_POSITION_VAR))] = 3
            prob[(prob == 0) & (c[:, 35] > MAX_YAW_VAR)] = 4
        good = prob == 0
        g, cg = given[good], c[good]
        vx, vy = _reported(cg[:, 0]), _reported(cg[:, 7])
        cov[g, 0] = vx
        cov[g, 1] = np.where(np.isnan(vx) | np.isnan(vy), np.nan, 0.5 * (cg[:, 1] + cg[:, 6]))
        cov[g, 2] = vy
        cov[g, 3] = _reported(cg[:, 35])
        if not good.all():
            texts = (None, NOTE_POSE_NONFINITE, NOTE_POSE_NOT_PSD, NOTE_POSE_POSITION, NOTE_POSE_YAW)
            notes = [""] * n
            for i, k in zip(given[~good].tolist(), prob[~good].tolist()):
                notes[i] = texts[k]
    if twist_given:
        given = np.flatnonzero(twist_cov.any(axis=1) & np.asarray(has_twist, dtype=bool).reshape(n))
        if given.size:
            c = twist_cov[given]
            prob = _matrix_problems(c)
            with np.errstate(invalid="ignore"):
                prob[(prob == 0) & (c[:, 0] > MAX_SPEED_VAR)] = 3
            good = prob == 0
            cov[given[good], 4] = _reported(c[good, 0])
            if not good.all():
                texts = (None, NOTE_TWIST_NONFINITE, NOTE_TWIST_NOT_PSD, NOTE_TWIST_SPEED)
                notes = notes or [""] * n
                for i, k in zip(given[~good].tolist(), prob[~good].tolist()):
                    notes[i] = f"{notes[i]}; {texts[k]}" if notes[i] else texts[k]
    return cov, notes


MAX_STAMP_S = 2.0 ** 31          # builtin_interfaces/Time.sec is an int32: no stamp of a ROS message is later


class StampGate:
    """The feed's clock: the newest stamp seen, and the rule for a message's stamp (module docstring)."""

    def __init__(self, cfg: OnlineConfig):
        self.cfg = cfg
        self.newest = -math.inf
        self._pending_jump: list[float] = []
        self.resets = 0

    def check(self, stamp) -> tuple[bool, str, bool]:
        """(accepted, reason if not, whether the clock was reset: every window must restart)."""
        cfg = self.cfg
        if not (isinstance(stamp, (int, float, np.floating, np.integer)) and not isinstance(stamp, bool)
                and math.isfinite(stamp)):
            return False, "non-finite stamp", False
        if stamp == 0:
            return False, "stamp of zero (unset header stamp)", False
        if stamp < 0:
            return False, "negative stamp", False
        if stamp >= MAX_STAMP_S:
            return False, "stamp beyond a ROS time's range (2^31 s)", False
        last = self.newest
        if not math.isfinite(last):
            self.newest = float(stamp)
            return True, "", False
        if (stamp < last - cfg.reset_backward_s) or (stamp > last + cfg.max_forward_jump_s):
            p = self._pending_jump
            if p and (stamp <= p[-1] or stamp - p[-1] > cfg.max_forward_jump_s):
                p.clear()
            p.append(float(stamp))
            if len(p) >= cfg.confirm_jump_messages:
                p.clear()
                self.resets += 1
                self.newest = float(stamp)
                return True, "", True
            return False, ("stamp jumped backwards" if stamp < last else "stamp jumped far into the future"), False
        self._pending_jump.clear()
        self.newest = max(last, float(stamp))
        return True, "", False

    def reset(self) -> None:
        self.newest = -math.inf
        self._pending_jump.clear()


def vehicle_reasons(b: Batch, cfg: OnlineConfig) -> list:
    """Per vehicle the reason it is refused ("" = valid)."""
    n = len(b)
    reasons = [""] * n
    with np.errstate(invalid="ignore"):
        bad_pos = ~(np.isfinite(b.x) & np.isfinite(b.y)) | (np.abs(b.x) > cfg.max_abs_coordinate_m) | \
            (np.abs(b.y) > cfg.max_abs_coordinate_m)
        bad_head = ~np.isfinite(b.heading)
        sp_known = ~np.isnan(b.speed)
        bad_speed = sp_known & (~np.isfinite(b.speed) | (b.speed < -1.0) | (b.speed > cfg.max_speed_mps))
        bad_size = ~(np.isfinite(b.length) & np.isfinite(b.width)) | (b.length <= 0) | (b.width <= 0) | \
            (b.length > cfg.max_dimension_m) | (b.width > cfg.max_dimension_m)
    pre = b.reasons
    ids = b.ids
    try:
        # the usual message: distinct, non-empty string ids, nothing refused before, all values plausible
        if (pre is None or not any(pre)) and not (bad_pos | bad_head | bad_speed | bad_size).any() and \
                len(set(ids)) == n and all(type(v) is str for v in ids) and "" not in ids:
            return reasons
    except TypeError:                      # an unhashable id: the loop below names it
        pass
    seen = set()
    for i, vid in enumerate(ids):
        if not isinstance(vid, str):
            reasons[i] = "vehicle id is not a string"
        elif vid == "":
            reasons[i] = "empty vehicle id"
        elif vid in seen:
            reasons[i] = "vehicle id repeated in one message"
        elif pre is not None and pre[i]:
            reasons[i] = str(pre[i])
        elif bad_pos[i]:
            reasons[i] = "non-finite or out-of-range position"
        elif bad_head[i]:
            reasons[i] = "non-finite heading"
        elif bad_speed[i]:
            reasons[i] = "non-finite, negative or implausible speed"
        elif bad_size[i]:
            reasons[i] = "length/width not positive, finite and plausible"
        if isinstance(vid, str) and vid:
            seen.add(vid)
    return reasons
