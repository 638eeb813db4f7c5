"""The node's Autoware mode (``input_type: tracked_objects``): Autoware's tracker output in, Autoware's
prediction output out, with the package's own VehicleIntentionArray beside it.

One autoware_perception_msgs/TrackedObjects message (its bytes read by ros/autoware_cdr.py) becomes

* the predictor's Batch of its **vehicles** -- the objects whose most probable classification is one of
  ``vehicle_labels`` -- with id = the uuid's hex, length / width from the shape, the speed from the twist
  in the object's frame and the pose covariance (``AutowareDecoded.batch``);
* and, after the cycle, one autoware_perception_msgs/PredictedObjects with the input's header and
  **every** input object in the input's order (`object_paths`): a predicted vehicle (STATUS_OK) gets one
  PredictedPath per intention its lanes allow, most probable first, ``confidence`` = the intention's
  probability renormalised over the paths given; every other object -- another class, a vehicle with too
  little history, off the map or invalid, a message refused as a whole -- one constant-velocity path of
  confidence 1. Paths follow Autoware's convention: pose 0 is the object at the header stamp (t = 0),
  then one pose every ``path_step_s`` up to ``path_horizon_s``. The package's paths start one step after
  the window end (the grid time nearest the stamp, at most grid_s / 2 away) from the estimated state
  there; here that state is prepended as pose 0 and the whole path moved along itself by (stamp -
  window end), so that pose k lies at stamp + k step. The path predictor is planar: every pose gets the
  object's z. With ``publish_paths: false`` no lane paths are made: every object gets its
  constant-velocity path.

**orientation_availability** (`MotionHeadings`). AVAILABLE: the yaw of the pose and the signed speed of
the twist, as given. SIGN_UNKNOWN (the tracker knows the box's axis, not which end is the front): the yaw
is flipped by pi when the object's motion points the other way. UNAVAILABLE: the heading is the direction
of the motion. The motion is the displacement since a reference position the shell keeps per uuid (taken
again each time the object has moved MIN_MOTION_M from it, forgotten after ``stale_s`` unseen); before an
object has moved that far, the last such direction, or for a new object the twist's direction in the
map frame (yaw + atan2(vy, vx): a negative vx points backwards). For both the speed is |twist| (the
object moves along its heading), and the orientation quaternion of the paths is the heading's. An
UNAVAILABLE orientation is not needed, so a quaternion that is not normalised is not a reason to refuse
the object then.

**Malformed objects** are answered, never a crash: an all-zero uuid (an unset id) is refused by the
predictor as a vehicle (STATUS_INVALID_INPUT, counted under "all-zero object uuid"), as are a vehicle's
non-finite pose or a shape of zero size (the predictor's own checks); an object of another class with
such a problem, or with an unknown label (not an ObjectClassification label) or no classification at
all, is counted here (`ObjectInput.problems`, the node adds them to the diagnostics' rejected counts and
logs each cause once). Every one of them gets its constant-velocity path in PredictedObjects.

Everything per message is numpy over all objects; the per-uuid dictionary of `MotionHeadings` is looked up
only for objects whose orientation is not AVAILABLE.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..online import STATUS_OK, Batch
from .autoware_cdr import AutowareDecoded, ObjectPaths, constant_velocity_paths, decode_tracked_objects
from .convert import REASON_QUATERNION, REASON_QUATERNION_NONFINITE
from .parameters import OBJECT_LABELS, StartupError, vehicle_label_values

UNAVAILABLE, SIGN_UNKNOWN, AVAILABLE = 0, 1, 2       # autoware_perception_msgs/TrackedObjectKinematics
MAX_LABEL = max(OBJECT_LABELS.values())
MIN_MOTION_M = 1.0        # a displacement this long gives a direction of motion [m]

REASON_ZERO_UUID = "all-zero object uuid"
PROBLEM_LABEL = "unknown classification label"
PROBLEM_NO_CLASS = "object without classification"
PROBLEM_POSE = "non-vehicle object: non-finite pose"
PROBLEM_SIZE = "non-vehicle object: shape of zero or non-finite size"


def classes():
    """Autoware's message classes (autoware_msgs.require()); StartupError with its one line when absent."""
    from . import autoware_msgs
    try:
        return autoware_msgs.require()
    except RuntimeError as exc:
        raise StartupError(str(exc)) from None


def read_tracked_objects(raw, msg_type) -> AutowareDecoded:
    """A TrackedObjects, as the raw subscription gives it (bytes) or as a message object, decoded. Bytes
    autoware_cdr does not read (another encapsulation: big endian, XCDR2) are deserialized by rclpy and
    serialized again, which gives the plain little-endian CDR the decoder reads (and the PredictedObjects
    writer copies from). MalformedMessage / rclpy's errors for bytes that are no TrackedObjects."""
    from rclpy.serialization import deserialize_message, serialize_message
    if isinstance(raw, (bytes, bytearray, memoryview)):
        dec = decode_tracked_objects(raw)
        if dec is not None:
            return dec
        raw = deserialize_message(bytes(raw), msg_type)
    dec = decode_tracked_objects(serialize_message(raw))
    if dec is None:                                  # pragma: no cover - rclpy writes plain CDR
        raise ValueError("TrackedObjects: rclpy's serialization is not plain little-endian CDR")
    return dec


class MotionHeadings:
    """Heading and speed of objects whose orientation is SIGN_UNKNOWN or UNAVAILABLE (module docstring),
    from the motion between their observations: per uuid a reference position, the last direction of
    motion and when it was last seen, in arrays by slot."""

    def __init__(self, capacity: int = 64):
        self.slot: dict = {}
        self._grow(capacity)
        self._pruned = -math.inf

    def _grow(self, n: int) -> None:
        old = getattr(self, "ref_x", None)
        m = 0 if old is None else old.size
        for name, fill in (("ref_x", np.nan), ("ref_y", np.nan), ("motion", np.nan), ("seen", np.nan)):
            a = np.full(n, fill)
            if m:
                a[:m] = getattr(self, name)
            setattr(self, name, a)

    def _slots(self, ids: list) -> np.ndarray:
        slot = self.slot
        s = np.fromiter((slot.get(v, -1) for v in ids), dtype=np.int64, count=len(ids))
        new = np.flatnonzero(s < 0)
        if new.size:
            for j in new.tolist():
                v = ids[j]
                k = slot.get(v)                      # the same uuid twice in one message
                if k is None:
                    k = slot[v] = len(slot)
                s[j] = k
            if len(slot) > self.ref_x.size:
                self._grow(max(2 * self.ref_x.size, len(slot)))
            fresh = s[new]
            self.seen[fresh] = np.nan                # a new slot (or a reused index): no reference yet
        return s

    def _prune(self, stamp: float, keep_s: float) -> None:
        """Forget the uuids unseen for keep_s (at most once per keep_s of stamp time)."""
        if abs(stamp - self._pruned) < max(keep_s, 1.0):
            return
        self._pruned = stamp
        if not self.slot:
            return
        with np.errstate(invalid="ignore"):
            live = np.abs(stamp - self.seen) <= keep_s
        keep = [(v, k) for v, k in self.slot.items() if live[k]]
        if len(keep) == len(self.slot):
            return
        old = np.array([k for _, k in keep], dtype=np.int64)
        for name in ("ref_x", "ref_y", "motion", "seen"):
            a = getattr(self, name)
            b = np.full(a.size, np.nan)
            b[:old.size] = a[old]
            setattr(self, name, b)
        self.slot = {v: j for j, (v, _) in enumerate(keep)}

    def update(self, stamp: float, ids: list, x, y, yaw, vx, vy, availability, track, keep_s: float):
        """(heading, speed) of these objects (aligned arrays; ``track``: whose uuid may keep a state -- not
        an all-zero one); their references move on."""
        self._prune(stamp, keep_s)
        m = len(ids)
        motion = np.full(m, np.nan)
        with np.errstate(invalid="ignore"):
            t = np.flatnonzero(np.asarray(track, bool) & np.isfinite(x) & np.isfinite(y))
        if t.size:
            s = self._slots([ids[i] for i in t.tolist()])
            xt, yt = x[t], y[t]
            with np.errstate(invalid="ignore"):
                stale = ~(np.abs(stamp - self.seen[s]) <= keep_s)      # new, or unseen too long: start again
            if stale.any():
                st = s[stale]
                self.ref_x[st], self.ref_y[st], self.motion[st] = xt[stale], yt[stale], np.nan
            dx, dy = xt - self.ref_x[s], yt - self.ref_y[s]
            moved = np.hypot(dx, dy) >= MIN_MOTION_M
            if moved.any():
                mv = s[moved]
                self.motion[mv] = np.arctan2(dy[moved], dx[moved])
                self.ref_x[mv], self.ref_y[mv] = xt[moved], yt[moved]
            self.seen[s] = stamp
            motion[t] = self.motion[s]
        with np.errstate(invalid="ignore"):
            guess = np.isnan(motion)                  # not moved far enough yet: the twist's direction
            motion[guess] = (yaw + np.arctan2(vy, vx))[guess]
            sign = np.asarray(availability) == SIGN_UNKNOWN
            flip = np.cos(yaw - motion) < 0
            heading = np.where(sign, np.where(flip, yaw + math.pi, yaw), motion)
            heading = np.remainder(heading + math.pi, 2.0 * math.pi) - math.pi
            speed = np.hypot(vx, vy)
        return heading, speed


class _Kinematics:
    """The fields `constant_velocity_paths` reads, with the headings and speeds the shell decided on."""

    __slots__ = ("x", "y", "z", "qx", "qy", "qz", "qw", "heading", "speed")

    def __init__(self, **kw):
        for k, v in kw.items():
            setattr(self, k, v)

    def __len__(self) -> int:
        return len(self.x)


@dataclass(eq=False)
class ObjectInput:
    """One TrackedObjects message taken apart: its decoded arrays, which objects are vehicles (indices,
    in message order) and their Batch, every object's heading / speed / orientation as used, and the
    problems of the objects that are not vehicles (cause -> count)."""

    dec: AutowareDecoded
    vehicles: np.ndarray
    batch: Batch
    kin: _Kinematics
    problems: Counter


class ObjectShell:
    """What the node keeps for the Autoware mode: the vehicle labels and the per-uuid motion state."""

    def __init__(self, vehicle_labels: str):
        self.labels = vehicle_label_values(vehicle_labels)
        self._is_vehicle = np.zeros(257, dtype=bool)             # by label + 1 (label -1: no classification)
        self._is_vehicle[np.array(self.labels) + 1] = True
        self.headings = MotionHeadings()

    def take(self, dec: AutowareDecoded, keep_s: float) -> ObjectInput:
        n = len(dec)
        label = np.clip(dec.label, -1, 255)
        is_vehicle = self._is_vehicle[label + 1]
        zero_id = ~dec.uuid.any(axis=1)
        heading, speed = dec.heading, dec.speed
        qx, qy, qz, qw = dec.qx, dec.qy, dec.qz, dec.qw
        avail = dec.orientation_availability
        derive = np.flatnonzero(avail != AVAILABLE)
        if derive.size:
            h, sp = self.headings.update(dec.stamp, [dec.ids[i] for i in derive.tolist()], dec.x[derive],
                                         dec.y[derive], dec.heading[derive], dec.vx[derive], dec.vy[derive],
                                         avail[derive], ~zero_id[derive], keep_s)
            heading, speed = heading.copy(), speed.copy()
            heading[derive], speed[derive] = h, sp
            qx, qy, qz, qw = qx.copy(), qy.copy(), qz.copy(), qw.copy()
            qx[derive] = qy[derive] = 0.0
            qz[derive], qw[derive] = np.sin(0.5 * h), np.cos(0.5 * h)
        kin = _Kinematics(x=dec.x, y=dec.y, z=dec.z, qx=qx, qy=qy, qz=qz, qw=qw, heading=heading, speed=speed)
        batch = dec.batch()
        batch.heading, batch.speed = heading, speed
        if zero_id.any() or (derive.size and batch.reasons is not None):
            reasons = batch.reasons or [""] * n
            if batch.reasons is not None:                        # no orientation needed where none is given
                for i in np.flatnonzero(avail == UNAVAILABLE).tolist():
                    if reasons[i] in (REASON_QUATERNION, REASON_QUATERNION_NONFINITE):
                        reasons[i] = ""
            for i in np.flatnonzero(zero_id).tolist():
                reasons[i] = REASON_ZERO_UUID
            batch.reasons = reasons if any(reasons) else None
        vehicles = np.flatnonzero(is_vehicle)
        if vehicles.size != n:
            batch = batch.subset(vehicles)
        return ObjectInput(dec, vehicles, batch, kin, self._problems(dec, is_vehicle, zero_id))

    @staticmethod
    def _problems(dec: AutowareDecoded, is_vehicle: np.ndarray, zero_id: np.ndarray) -> Counter:
        """The causes of the objects that are not vehicles and malformed (vehicles: the predictor's)."""
        other = ~is_vehicle
        if not other.any():
            return Counter()
        with np.errstate(invalid="ignore"):
            pose = np.isfinite(np.stack((dec.x, dec.y, dec.z, dec.qx, dec.qy, dec.qz, dec.qw))).all(axis=0)
            size = np.isfinite(dec.length) & np.isfinite(dec.width) & (dec.length > 0) & (dec.width > 0)
        code = np.select([zero_id, dec.label > MAX_LABEL, dec.label < 0, ~pose, ~size], [1, 2, 3, 4, 5], 0)
        code = code[other]
        if not code.any():
            return Counter()
        texts = (None, REASON_ZERO_UUID, PROBLEM_LABEL, PROBLEM_NO_CLASS, PROBLEM_POSE, PROBLEM_SIZE)
        values, counts = np.unique(code[code > 0], return_counts=True)
        return Counter({texts[v]: int(c) for v, c in zip(values.tolist(), counts.tolist())})


def object_paths(obj: ObjectInput, ans, horizon_s: float, step_s: float) -> ObjectPaths:
    """The PredictedPaths of every object of ``obj`` (module docstring) from the predictor's answer for
    its vehicles (``ans`` aligned with ``obj.vehicles``; None: no answer, e.g. after an internal error)."""
    dec = obj.dec
    n = len(dec)
    ps = getattr(ans, "paths", None)
    if ans is not None and len(ans.ids) != obj.vehicles.size:
        ps = None                                               # not aligned with the vehicles: no paths
    if ps is not None:
        K, step = ps.k, float(ps.step_s)
    else:
        K, step = int(math.floor(horizon_s / step_s + 1e-9)), float(step_s)
    ok = np.zeros(0, dtype=np.int64)
    if ps is not None:
        with np.errstate(invalid="ignore"):
            ok = np.flatnonzero((ans.status == STATUS_OK) & (ps.count > 0) & np.isfinite(ans.x) &
                                np.isfinite(ans.y) & np.isfinite(ans.heading))
    m = ok.size
    every = m == n > 0                                          # the usual message: every object a predicted vehicle
    # one constant-velocity path each, at t = 0, step, ..., K step: (n, 1, K + 1, 7)
    cv = None if every else constant_velocity_paths(obj.kin, (K + 0.5) * step, step)
    if not m:
        return ObjectPaths(cv, np.ones((n, 1), dtype=np.float32), step, np.ones(n, dtype=np.int64))
    at = obj.vehicles[ok]
    conf = np.zeros((n, 3), dtype=np.float32)
    conf[:, 0] = 1.0
    count = np.ones(n, dtype=np.int64)
    poses = np.empty((n, 3, K + 1, 7))
    out = poses if every else np.empty((m, 3, K + 1, 7))
    sel = slice(None) if m == len(ps.count) else ok             # (a basic slice: views, no gathering)
    order = ps.order[sel]
    if ps.ranked is not None:                                   # row r: the path of intention order[r]
        out[:, :, 1:] = ps.ranked[sel, :, 3:].reshape(m, 3, K, 7)
    else:
        out[:, :, 1:] = np.take_along_axis(ps.poses[sel], order[:, :, None, None], axis=1)
    h = ans.heading[sel]
    first = out[:, :, 0]
    first[:, :, 0] = ans.x[sel][:, None]
    first[:, :, 1] = ans.y[sel][:, None]
    first[:, :, 3:5] = 0.0
    first[:, :, 5] = np.sin(0.5 * h)[:, None]
    first[:, :, 6] = np.cos(0.5 * h)[:, None]
    out[:, :, :, 2] = (dec.z if every else dec.z[at])[:, None, None]
    # from the window end to the stamp: each pose moved along its path by (stamp - window end)
    we = getattr(ans, "window_end", math.nan)
    f = (dec.stamp - we) / step if math.isfinite(we) else 0.0
    if K and 1e-9 < abs(f) <= 1.0:
        xy = out[:, :, :, :2]
        d = xy[:, :, 1:] - xy[:, :, :-1]                        # (m, 3, K, 2): each step of the path
        d *= f
        if f > 0:
            xy[:, :, -1] += d[:, :, -1]                         # the last pose: on along its last step
            xy[:, :, :-1] += d
        else:
            xy[:, :, 0] += d[:, :, 0]                           # the first pose: back along the first step
            xy[:, :, 1:] += d
    if not every:
        poses[:, 0] = cv[:, 0]
        poses[at] = out
    c = ps.count[sel]
    given = np.arange(3)[None, :] < c[:, None]
    with np.errstate(invalid="ignore"):
        p = np.take_along_axis(np.asarray(ps.prob, dtype=np.float64)[sel], order, axis=1)
        p = np.where(given & np.isfinite(p), np.maximum(p, 0.0), 0.0)
        total = p.sum(axis=1, keepdims=True)
        p = np.where(total > 0, p / np.where(total > 0, total, 1.0), given / c[:, None])
    conf[at] = p
    count[at] = c
    return ObjectPaths(poses, conf, step, count)
