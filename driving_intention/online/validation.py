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

    @staticmethod
    def of(ids, x, y, heading, speed, length, width, reasons=None) -> "Batch":
        f = lambda a: np.asarray(a, dtype=np.float64).reshape(-1)  # noqa: E731
        return Batch(list(ids), f(x), f(y), f(heading), f(speed), f(length), f(width),
                     None if reasons is None else list(reasons))

    def __len__(self) -> int:
        return len(self.ids)

    def subset(self, idx: np.ndarray) -> "Batch":
        """The vehicles ``idx`` (indices) of this batch."""
        return Batch([self.ids[i] for i in idx], self.x[idx], self.y[idx], self.heading[idx], self.speed[idx],
                     self.length[idx], self.width[idx], None if self.reasons is None else [self.reasons[i] for i in idx])

    def check_shapes(self) -> None:
        """A Batch whose arrays disagree in length is a programming error of the caller."""
        n = len(self.ids)
        for name in ("x", "y", "heading", "speed", "length", "width"):
            a = getattr(self, name)
            if np.ndim(a) != 1 or len(a) != n:
                raise ValueError(f"Batch.{name} has shape {np.shape(a)}, expected ({n},)")
        if self.reasons is not None and len(self.reasons) != n:
            raise ValueError(f"Batch.reasons has {len(self.reasons)} entries, expected {n}")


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
