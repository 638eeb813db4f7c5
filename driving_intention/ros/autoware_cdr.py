"""Autoware's perception messages on the wire: serialized ``autoware_perception_msgs/TrackedObjects`` read
straight into numpy arrays, ``autoware_perception_msgs/PredictedObjects`` written straight to bytes.

The Autoware counterpart of ros/cdr.py (reading) and ros/cdr_answer.py (writing). A TrackedObject carries
three 36-element covariances (1016 bytes of kinematics); rclpy would build some 30 Python objects per
object and a Pose object per predicted point. Here the reader walks the objects once in Python (the
classification and footprint lists make the offsets variable: two uint32 reads per object) and reads
every number with numpy gathers; the writer copies what a PredictedObject shares with its TrackedObject
(object_id, existence_probability, classification, the pose / twist / acceleration with covariance,
shape) byte for byte from the input and lays the predicted paths out with numpy, without a message
object.

The layout is plain CDR (XCDR1, little endian, as rmw_fastrtps writes it): a 4-byte encapsulation
header, then the fields in order, each primitive aligned to its size (8 for float64) relative to the end
of that header, no alignment of structs themselves; strings are a uint32 length that counts a trailing
NUL, then the bytes; a sequence is a uint32 count, then its elements. All offsets this module hands out
(the ``*_at`` arrays, the spans) are absolute byte offsets into the buffer (``AutowareDecoded.buf``),
encapsulation header included.

One TrackedObject, from its start s (4-aligned; 8-aligned for every object but the first):

    s+0   uuid uint8[16]          s+16 existence_probability float32     s+20 classification count
    s+24  count x (label uint8, 3 padding, probability float32)          (8 bytes each)
    kin   (8-aligned) PoseWithCovariance (43 float64), TwistWithCovariance (42), AccelWithCovariance (42)
    kin+1016 orientation_availability uint8, kin+1017 is_stationary bool, kin+1018 shape.type uint8
    kin+1020 footprint point count, kin+1024 the points (3 float32 each)
    dims  (8-aligned) shape.dimensions (3 float64), the object's end

`decode_tracked_objects` raises `MalformedMessage` (ros/cdr.py's) for bytes no conforming writer makes:
too short for what they announce (truncated; a count larger than the remaining bytes can hold), an
unknown encapsulation, a string without its terminating NUL, a bool byte other than 0 / 1. Text is
read as rclpy reads it: up to its first NUL, invalid UTF-8 replaced (U+FFFD). It returns None only for a
valid encapsulation it does not read (big endian, XCDR2, parameter lists): the caller then uses
``rclpy.serialization.deserialize_message``.

test/test_autoware_cdr.py compares both directions with rclpy's serializer on random messages.
"""
from __future__ import annotations

import math
import struct
import sys
import threading
from dataclasses import dataclass

import numpy as np

from ..online import Batch
from ..online.validation import covariance_of
from .cdr import MalformedMessage, read_header
from .convert import (QUAT_NORM2_MAX, QUAT_NORM2_MIN, REASON_QUATERNION, REASON_QUATERNION_NONFINITE,
                      REASON_TWIST)

__all__ = ("AutowareDecoded", "MalformedMessage", "ObjectPaths", "decode_tracked_objects",
           "encode_predicted_objects", "constant_velocity_paths",
           "BOUNDING_BOX", "CYLINDER", "POLYGON", "KIN_BYTES")

BOUNDING_BOX, CYLINDER, POLYGON = 0, 1, 2          # autoware_perception_msgs/Shape.type
KIN_BYTES = (43 + 42 + 42) * 8                     # pose, twist, acceleration with covariance: 1016
_KIN_WORDS = KIN_BYTES // 8
_MIN_OBJECT = 16 + 4 + 4 + KIN_BYTES + 4 + 4 + 24  # no classification, no footprint point: 1072 bytes
_MIN_PATH = 4 + 8 + 4                              # a PredictedPath without poses
_HEAD = b"\x00\x01\x00\x00"                        # CDR little endian, no options
# the other valid encapsulation ids (CDR big endian, PL_CDR BE/LE, XCDR2 plain / parameter list / delimited,
# BE/LE): not read here, left to rclpy
_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")
# the float64 words of the kinematics read into columns: position, orientation, twist linear x / y, angular z
_COLUMNS = np.array([0, 1, 2, 3, 4, 5, 6, 43, 44, 48])
_MAX_POSES = 100_000                               # per path; far beyond any prediction horizon


class _U32Reader:
    """``r[k]`` = the little-endian uint32 at byte 4 k (struct, for big-endian machines)."""

    __slots__ = ("buf",)

    def __init__(self, buf: bytes):
        self.buf = buf

    def __getitem__(self, k: int) -> int:
        return _U32.unpack_from(self.buf, 4 * k)[0]


def _u32_words(buf: bytes):
    if sys.byteorder == "little":
        return memoryview(buf)[:len(buf) & ~3].cast("I")
    return _U32Reader(buf)                          # pragma: no cover - no big-endian test machine


def _records(a, width: int) -> np.ndarray:
    """Every run of ``width`` consecutive bytes of ``a`` (bytes or a 1-D uint8 array) as one record of a
    void dtype, record k starting at byte k (a view, no copy): fancy-indexing it gathers / scatters
    fixed-size fields at arbitrary byte offsets, one memcpy per field."""
    size = len(a) if isinstance(a, bytes) else a.size
    return np.ndarray((size - width + 1,), dtype=np.dtype((np.void, width)), buffer=a, strides=(1,))


def _gather(a, at: np.ndarray, width: int, dtype=np.uint8) -> np.ndarray:
    """(len(at), width / itemsize) of dtype: the ``width`` bytes at each byte offset of ``at`` (a copy)."""
    dtype = np.dtype(dtype)
    if not len(at):
        return np.zeros((0, width // dtype.itemsize), dtype=dtype)
    return _records(a, width)[at].view(dtype).reshape(len(at), width // dtype.itemsize)


def _scatter(out: np.ndarray, at: np.ndarray, rows: np.ndarray) -> None:
    """Write row k of ``rows`` (C-contiguous, any dtype) to the bytes of ``out`` from offset at[k]."""
    if not len(at):
        return
    width = rows.nbytes // len(rows)
    _records(out, width)[at] = rows.view(np.dtype((np.void, width))).reshape(len(at))


@dataclass(eq=False)
class AutowareDecoded:
    """The objects of one TrackedObjects message, as arrays aligned with ``ids`` (N objects).

    Per object: ``uuid`` (N, 16) uint8, ``ids`` its 32-character lowercase hex, ``existence`` float64;
    ``label`` int64 the classification label of the highest probability (the first of equals; NaN
    probabilities count lowest), -1 without classification, ``label_prob`` its probability (NaN
    without); ``x, y, z, qx, qy, qz, qw`` the pose, ``heading`` its yaw; ``vx, vy`` the twist's linear
    x / y (the object's frame, as Autoware's trackers give it), ``yaw_rate`` its angular z, ``speed`` =
    +-hypot(vx, vy) with the sign of vx; ``orientation_availability`` uint8; ``is_stationary`` bool;
    ``shape_type`` uint8 and ``length, width, height`` (BOUNDING_BOX: dimensions x, y, z; CYLINDER: x, x,
    z -- x is the diameter; POLYGON: a dimension x or y that is 0 is the footprint's extent along x / y
    of the object frame, i.e. along / across the heading -- Autoware gives footprints in the object's
    frame); ``pose_cov``, ``twist_cov``, ``accel_cov`` (N, 36) views of ``kin_block``.

    Variable-length lists, flat: ``n_classes`` (N,) and ``class_label`` / ``class_prob`` / ``class_obj``
    (one entry per classification, object by object); ``n_points`` (N,) and ``points`` (P, 3) float32 /
    ``point_obj`` for the footprints.

    For byte copies (absolute offsets into ``buf``): ``object_at`` (uuid; existence at +16,
    classification count at +20), ``kin_at`` (KIN_BYTES of pose, twist and acceleration with covariance;
    ``kin_block`` (N, 127) holds those bytes as uint64 words), ``dims_at`` (shape.dimensions, 24 bytes),
    ``class_at`` / ``point_at`` (each classification / footprint point); the spans as (N, 2) (offset,
    length) arrays: `kin_span`, `classification_span` (count and entries), `shape_span` (type through
    dimensions), `footprint_span` (count and points).
    """

    sec: int
    nanosec: int
    frame_id: str
    buf: bytes
    ids: list
    uuid: np.ndarray
    existence: np.ndarray
    label: np.ndarray
    label_prob: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    qx: np.ndarray
    qy: np.ndarray
    qz: np.ndarray
    qw: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    yaw_rate: np.ndarray
    speed: np.ndarray
    orientation_availability: np.ndarray
    is_stationary: np.ndarray
    shape_type: np.ndarray
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    kin_block: np.ndarray
    object_at: np.ndarray
    kin_at: np.ndarray
    dims_at: np.ndarray
    n_classes: np.ndarray
    class_at: np.ndarray
    class_obj: np.ndarray
    class_label: np.ndarray
    class_prob: np.ndarray
    n_points: np.ndarray
    point_at: np.ndarray
    point_obj: np.ndarray
    points: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def stamp(self) -> float:
        return self.sec + self.nanosec * 1e-9

    @property
    def pose_cov(self) -> np.ndarray:
        return self.kin_block[:, 7:43].view("<f8")

    @property
    def twist_cov(self) -> np.ndarray:
        return self.kin_block[:, 49:85].view("<f8")

    @property
    def accel_cov(self) -> np.ndarray:
        return self.kin_block[:, 91:127].view("<f8")

    @property
    def kin_span(self) -> np.ndarray:
        return np.stack((self.kin_at, np.full_like(self.kin_at, KIN_BYTES)), axis=1)

    @property
    def classification_span(self) -> np.ndarray:
        return np.stack((self.object_at + 20, 4 + 8 * self.n_classes), axis=1)

    @property
    def shape_span(self) -> np.ndarray:
        return np.stack((self.kin_at + 1018, self.dims_at + 24 - (self.kin_at + 1018)), axis=1)

    @property
    def footprint_span(self) -> np.ndarray:
        return np.stack((self.kin_at + 1020, 4 + 12 * self.n_points), axis=1)

    def classifications(self, i: int) -> list:
        """[(label, probability), ...] of object i."""
        first = int(self.n_classes[:i].sum())
        k = int(self.n_classes[i])
        return list(zip(self.class_label[first:first + k].tolist(), self.class_prob[first:first + k].tolist()))

    def footprint(self, i: int) -> np.ndarray:
        """(m, 3) float32: object i's footprint points."""
        first = int(self.n_points[:i].sum())
        return self.points[first:first + int(self.n_points[i])]

    def batch(self) -> Batch:
        """The objects as an online.Batch (ids = the uuids' hex), with the reasons and covariances the
        TrackedVehicleArray path gives (ros/cdr.py): every object has a twist. Objects of every class
        are in it; filter by ``label`` first (``Batch.subset``) to predict vehicles only."""
        n = len(self.ids)
        has_twist = np.ones(n, dtype=bool)
        cov, cov_notes = covariance_of(self.pose_cov, self.twist_cov, has_twist)
        with np.errstate(invalid="ignore", over="ignore"):
            norm2 = self.qx * self.qx + self.qy * self.qy + self.qz * self.qz + self.qw * self.qw
            bad_q = ~np.isfinite(norm2)
            odd_q = ~bad_q & ~((norm2 >= QUAT_NORM2_MIN) & (norm2 <= QUAT_NORM2_MAX))
        bad_t = ~bad_q & ~odd_q & ~np.isfinite(self.speed)
        reasons = None
        if bad_q.any() or odd_q.any() or bad_t.any():
            reasons = [""] * n
            for mask, text in ((bad_q, REASON_QUATERNION_NONFINITE), (odd_q, REASON_QUATERNION), (bad_t, REASON_TWIST)):
                for i in np.flatnonzero(mask).tolist():
                    reasons[i] = text
        return Batch(list(self.ids), self.x, self.y, self.heading, self.speed, self.length, self.width, reasons,
                     cov, cov_notes)


def decode_tracked_objects(buf) -> AutowareDecoded | None:
    """The header and objects of a serialized autoware_perception_msgs/TrackedObjects (module
    docstring); None for an encapsulation this reader does not handle; MalformedMessage for bytes that
    are not a TrackedObjects."""
    if not isinstance(buf, bytes):
        buf = bytes(buf)
    end = len(buf)
    head = read_header(buf, "TrackedObjects")
    if head is None:
        return None
    sec, nanosec, frame_id, o = head
    o = (o + 3) & ~3
    if o + 4 > end:
        raise MalformedMessage(f"TrackedObjects: message truncated at its object count ({end} bytes)")
    (n,) = _U32.unpack_from(buf, o)
    o += 4
    if n * _MIN_OBJECT > end - o:
        raise MalformedMessage(f"TrackedObjects announces {n} objects in {end} bytes")
    # the walk over the objects: each one's classification count and footprint point count (absolute
    # offsets; a relative 8-alignment is an absolute offset of 4 modulo 8)
    ncs = [0] * n
    ms = [0] * n
    u32 = _u32_words(buf)
    first = o
    kin = m = 0
    for i in range(n):
        if o + 24 > end:
            raise _overrun(i, o, kin, m, end)
        nc = u32[(o + 20) >> 2]
        kin = ((o + 27 + 8 * nc) & ~7) + 4
        if kin + 1024 > end:
            if 8 * nc > end - o - 24:
                raise MalformedMessage(f"TrackedObjects: object {i} announces {nc} classifications, more than "
                                       f"the {end} bytes can hold")
            raise MalformedMessage(f"TrackedObjects: object {i} truncated in its kinematics ({end} bytes)")
        m = u32[(kin + 1020) >> 2]
        ncs[i] = nc
        ms[i] = m
        o = ((kin + 1027 + 12 * m) & ~7) + 28
    if o > end:
        raise _overrun(n, o, kin, m, end)
    nc = np.array(ncs, dtype=np.int64)
    m = np.array(ms, dtype=np.int64)
    # the same offsets, vectorised: an object starting 8-aligned has head, kinematics, flags, footprint,
    # padding to 8 when the footprint has an odd number of points, dimensions; the first object may
    # start at 4 modulo 8 and then has padding before its kinematics
    pad_p = 4 * (m & 1)
    size = 1072 + 8 * nc + 12 * m + pad_p
    pad_k = 4 if first % 8 == 0 else 0
    st = np.empty(n, dtype=np.int64)
    if n:
        size[0] += pad_k
        st[0] = first
        np.cumsum(size[:-1], out=st[1:])
        st[1:] += first
    kin = st + 24 + 8 * nc
    if n:
        kin[0] += pad_k
    dims = kin + 1024 + 12 * m + pad_p
    u1 = np.frombuffer(buf, dtype=np.uint8)
    flags = kin + 1016
    stationary = u1[flags + 1]
    if n and stationary.max() > 1:
        i = int(np.argmax(stationary > 1))
        raise MalformedMessage(f"TrackedObjects: object {i} has is_stationary byte {int(stationary[i])} (a bool "
                               f"is 0 or 1)")
    f4 = np.frombuffer(buf, dtype="<f4", count=(end - 4) >> 2, offset=4)
    block = _gather(buf, kin, KIN_BYTES, "<u8")                # (N, 127): the bytes, bit for bit
    uuid = _gather(buf, st, 16)
    d = _gather(buf, dims, 24, "<f8")
    hx = uuid.tobytes().hex()
    ids = [hx[j:j + 32] for j in range(0, 32 * n, 32)]
    existence = f4[(st + 12) >> 2].astype(np.float64)
    x, y, z, qx, qy, qz, qw, vx, vy, yaw_rate = block.view("<f8").T[_COLUMNS]     # contiguous rows of one copy
    with np.errstate(invalid="ignore", over="ignore"):
        heading = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        speed = np.hypot(vx, vy)
    np.negative(speed, out=speed, where=vx < 0)
    # classifications (flat, object by object); the label of the highest probability per object
    cfirst = np.cumsum(nc) - nc
    cobj = np.repeat(np.arange(n), nc)
    class_at = (st + 24 - 8 * cfirst)[cobj] + 8 * np.arange(cobj.size)
    class_label = u1[class_at]
    class_prob = f4[class_at >> 2]
    label = np.full(n, -1, dtype=np.int64)
    label_prob = np.full(n, np.nan)
    if class_at.size:
        has = np.flatnonzero(nc)
        key = np.where(np.isnan(class_prob), np.inf, -class_prob)
        pick = np.lexsort((key, cobj))[cfirst[has]]       # stable: the first of equal probabilities
        label[has] = class_label[pick]
        label_prob[has] = class_prob[pick]
    # footprints (flat, object by object)
    pfirst = np.cumsum(m) - m
    pobj = np.repeat(np.arange(n), m)
    point_at = (kin + 1024 - 12 * pfirst)[pobj] + 12 * np.arange(pobj.size)
    points = _gather(buf, point_at, 12, "<f4")
    shape_type = u1[flags + 2]
    length = d[:, 0].copy()
    width = np.where(shape_type == CYLINDER, d[:, 0], d[:, 1])
    height = d[:, 2].copy()
    need = (shape_type == POLYGON) & (m > 0)
    need_l = need & (length == 0)
    need_w = need & (width == 0)
    if need_l.any() or need_w.any():                       # the footprint's extent (in float64)
        has = np.flatnonzero(m)
        xy = points[:, :2].astype(np.float64)
        ext = np.zeros((n, 2))
        ext[has] = np.maximum.reduceat(xy, pfirst[has], axis=0) - np.minimum.reduceat(xy, pfirst[has], axis=0)
        length[need_l] = ext[need_l, 0]
        width[need_w] = ext[need_w, 1]
    return AutowareDecoded(
        sec, nanosec, frame_id, buf, ids, uuid, existence, label, label_prob, x, y, z, qx, qy, qz, qw, heading,
        vx, vy, yaw_rate, speed, u1[flags], stationary.astype(bool), shape_type, length, width, height, block,
        st, kin, dims, nc, class_at, cobj, class_label, class_prob, m, point_at, pobj, points)


def _overrun(i: int, o: int, kin: int, m: int, end: int) -> MalformedMessage:
    """What is wrong when object i would start at o, beyond the end of the bytes: object i - 1's shape
    overran them (its footprint count, or a truncation), or object i itself is cut short."""
    if i and o > end:
        if 12 * m > end - kin - 1024:
            return MalformedMessage(f"TrackedObjects: object {i - 1} announces {m} footprint points, more than "
                                    f"the {end} bytes can hold")
        return MalformedMessage(f"TrackedObjects: object {i - 1} truncated in its shape ({end} bytes)")
    return MalformedMessage(f"TrackedObjects: object {i} truncated before its classification ({end} bytes)")


# ------------------------------------------------------------------------------------------- writing
@dataclass
class ObjectPaths:
    """The predicted paths of N objects: object i has the paths ``poses[i, :count[i]]`` (at most P,
    each K poses x, y, z, qx, qy, qz, qw), with confidences ``confidence[i, :count[i]]`` (written as
    float32); every path's time_step is ``time_step_s``. ``count`` None = P paths for every object."""

    poses: np.ndarray                 # (N, P, K, 7) float64
    confidence: np.ndarray            # (N, P)
    time_step_s: float
    count: np.ndarray | None = None   # (N,) int in 0..P

    @classmethod
    def constant_velocity(cls, dec: AutowareDecoded, horizon_s: float, step_s: float,
                          include_now: bool = True) -> "ObjectPaths":
        """One path of confidence 1 per object: `constant_velocity_paths`."""
        poses = constant_velocity_paths(dec, horizon_s, step_s, include_now)
        n = len(poses)
        return cls(poses, np.ones((n, 1), dtype=np.float32), float(step_s), np.ones(n, dtype=np.int64))

    def checked(self, n: int):
        """(poses (N, P, K, 7) '<f8' C-contiguous, confidence (N, P) '<f4', count (N,) int64, the
        time_step's 8 bytes) for N = n objects; ValueError for arrays that do not fit."""
        poses = np.ascontiguousarray(self.poses, dtype="<f8")
        if poses.ndim != 4 or poses.shape[0] != n or poses.shape[3] != 7:
            raise ValueError(f"ObjectPaths.poses has shape {poses.shape}, expected ({n}, P, K, 7)")
        P, K = poses.shape[1], poses.shape[2]
        if K > _MAX_POSES:
            raise ValueError(f"ObjectPaths: {K} poses per path, at most {_MAX_POSES}")
        with np.errstate(over="ignore", invalid="ignore"):
            conf = np.ascontiguousarray(self.confidence, dtype="<f4")
        if conf.shape != (n, P):
            raise ValueError(f"ObjectPaths.confidence has shape {conf.shape}, expected ({n}, {P})")
        if self.count is None:
            count = np.full(n, P, dtype=np.int64)
        else:
            count = np.asarray(self.count)
            if count.shape != (n,) or not (np.issubdtype(count.dtype, np.integer) or count.dtype == bool):
                raise ValueError(f"ObjectPaths.count must be ({n},) integers, got {count.dtype} {count.shape}")
            count = count.astype(np.int64)
            if n and (count.min() < 0 or count.max() > P):
                raise ValueError(f"ObjectPaths.count must lie in 0..{P}")
        return poses, conf, count, duration_bytes(self.time_step_s)


def duration_bytes(t: float) -> bytes:
    """builtin_interfaces/Duration of t seconds (sec = floor, nanosec rounded), 8 bytes little endian."""
    if not isinstance(t, (int, float, np.integer, np.floating)) or not math.isfinite(t):
        raise ValueError(f"time step must be a finite number of seconds, got {t!r}")
    sec = math.floor(t)
    ns = int(round((t - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    if not -2 ** 31 <= sec < 2 ** 31:
        raise ValueError(f"time step {t!r} s is beyond a Duration's range")
    return _STAMP.pack(int(sec), ns)


def _string_bytes(s: str) -> bytes:
    raw = s.encode("utf-8")
    cut = raw.find(b"\x00")
    if cut >= 0:                                   # a C string: rclpy ends it at the first NUL too
        raw = raw[:cut]
    return _U32.pack(len(raw) + 1) + raw + b"\x00"


def _header(sec: int, nanosec: int, frame_id: str, n: int) -> bytes:
    """Encapsulation, stamp, frame_id and the object count: the message up to its first object."""
    try:
        b = _HEAD + _STAMP.pack(sec, nanosec) + _string_bytes(frame_id)
    except struct.error as exc:
        raise ValueError(f"header stamp ({sec!r}, {nanosec!r}) does not fit int32 / uint32") from exc
    return b + b"\x00" * ((-len(b)) & 3) + _U32.pack(n)


def encode_predicted_objects(header_sec: int, header_nanosec: int, frame_id: str, dec: AutowareDecoded,
                             paths_per_object: ObjectPaths | None, pads: list | None = None) -> bytes:
    """The serialized autoware_perception_msgs/PredictedObjects of every object of ``dec``, in order:
    object_id, existence_probability, classification, the initial pose / twist / acceleration with
    covariance and shape copied from the TrackedObjects bytes, the predicted paths from
    ``paths_per_object`` (None = no path for any object). Padding is written as zeros (classification
    padding included, whatever the input had there). ``pads`` (a list) selects the reference writer,
    field by field, which appends the (offset, length) of every padding (rclpy leaves them
    uninitialised; tests compare the rest)."""
    n = len(dec)
    if paths_per_object is None:
        paths_per_object = ObjectPaths(np.zeros((n, 0, 0, 7)), np.zeros((n, 0), np.float32), 0.0)
    poses, conf, count, dur = paths_per_object.checked(n)
    head = _header(header_sec, header_nanosec, frame_id, n)
    if pads is not None:
        text_end = 12 + 4 + int.from_bytes(head[12:16], "little")
        if len(head) - 4 > text_end:               # the padding before the object count
            pads.append((text_end, len(head) - 4 - text_end))
        return _reference(head, dec, poses, conf, count, dur, pads)
    o0 = len(head)
    if n == 0:
        return head
    P, K = poses.shape[1], poses.shape[2]
    S = 56 * K + _MIN_PATH                          # a path: pose count, poses, time_step, confidence
    nc, m, c = dec.n_classes, dec.n_points, count
    head_len = 24 + 8 * nc
    pad_b = np.where(m & 1, 0, 4)                   # before the dimensions: the footprint ends at 4 + 4 m mod 8
    size = head_len + KIN_BYTES + 4 + c * S + 8 + 12 * m + pad_b + 24
    pad_a = 4 if o0 % 8 == 0 else 0                 # the first object's kinematics (later objects start 8-aligned)
    size[0] += pad_a
    st = np.empty(n, dtype=np.int64)
    st[0] = o0
    np.cumsum(size[:-1], out=st[1:])
    st[1:] += o0
    kin = st + head_len
    kin[0] += pad_a
    T = kin + 1020 + c * S                          # the shape's type byte (4 modulo 8 relative: 0 absolute)
    D = T + 8 + 12 * m + pad_b
    out = _scratch(int(st[-1] + size[-1]))
    out[:o0] = np.frombuffer(head, dtype=np.uint8)
    if pad_a:
        out[o0 + head_len[0]:o0 + head_len[0] + 4] = 0
    buf = dec.buf
    # uuid, existence, classification count; the dimensions: 24 bytes each
    _scatter(out, np.concatenate((st, D)), _gather(buf, np.concatenate((dec.object_at, dec.dims_at)), 24))
    _scatter(out, kin, dec.kin_block)
    if dec.class_at.size:                           # classifications: label, 3 zeros, probability
        e = _gather(buf, dec.class_at, 8)
        e[:, 1:4] = 0
        _scatter(out, dec.class_at + (st - dec.object_at)[dec.class_obj], e)
    # the paths that are written: (object, rank) in the message's order
    pa = kin[:, None] + (KIN_BYTES + 4 + S * np.arange(P))         # each path's pose count
    pv = poses.reshape(n * P, 7 * K)
    if int(c.sum()) == n * P:
        pa = pa.reshape(-1)
        cf = conf.reshape(-1)
    else:
        mask = np.arange(P) < c[:, None]
        pa, cf, pv = pa[mask], conf[mask], pv[mask.reshape(-1)]
    # uint32s: path counts, the shape type with its 3 padding bytes, footprint point counts, pose counts,
    # the padding before the dimensions (every byte of the message is written: the buffer is not cleared)
    even = np.flatnonzero(pad_b)
    u32 = np.concatenate((c, dec.shape_type, m, np.full(pa.size, K, dtype=np.int64), np.zeros(even.size, np.int64)))
    _scatter(out, np.concatenate((kin + KIN_BYTES, T, T + 4, pa, D[even] - 4)), u32.astype("<u4").reshape(-1, 1))
    # 12 bytes: footprint points, each path's time_step and confidence
    tail = np.empty((pa.size, 12), dtype=np.uint8)
    tail[:, :8] = np.frombuffer(dur, dtype=np.uint8)
    tail[:, 8:] = cf.view(np.uint8).reshape(-1, 4)
    tail_at = pa + 4 + 56 * K
    if dec.point_at.size:
        tail = np.concatenate((_gather(buf, dec.point_at, 12), tail))
        tail_at = np.concatenate((dec.point_at + (T + 8 - (dec.kin_at + 1024))[dec.point_obj], tail_at))
    _scatter(out, tail_at, tail)
    if K:
        _scatter(out, pa + 4, pv)
    return out.tobytes()


_SCRATCH = threading.local()


def _scratch(n: int) -> np.ndarray:
    """n bytes (not cleared: the writer writes every byte) to write a message into: a per-thread buffer
    reused from call to call. (A fresh array of this size each time would come from mmap or a freshly
    trimmed heap, and faulting its pages in costs more than writing the message.)"""
    buf = getattr(_SCRATCH, "buf", None)
    if buf is None or buf.size < n:
        buf = _SCRATCH.buf = np.empty(max(n, 2 * (0 if buf is None else buf.size)), dtype=np.uint8)
    return buf[:n]


class _Writer:
    """The reference writer: fields one by one, padding recorded."""

    __slots__ = ("parts", "at", "pads")

    def __init__(self, head: bytes, pads: list):
        self.parts = [head]
        self.at = len(head)                         # absolute offset (the encapsulation header included)
        self.pads = pads

    def align(self, a: int) -> None:
        pad = (-(self.at - 4)) & (a - 1)
        if pad:
            self.pads.append((self.at, pad))
            self.parts.append(b"\x00" * pad)
            self.at += pad

    def raw(self, b: bytes, a: int = 1) -> None:
        self.align(a)
        self.parts.append(bytes(b))
        self.at += len(b)


def _reference(head, dec, poses, conf, count, dur, pads) -> bytes:
    w = _Writer(head, pads)
    buf = dec.buf
    K = poses.shape[2]
    for i in range(len(dec)):
        a = int(dec.object_at[i])
        w.raw(buf[a:a + 16])                                    # object_id.uuid
        w.raw(buf[a + 16:a + 20], 4)                            # existence_probability
        w.raw(buf[a + 20:a + 24], 4)                            # classification count
        for j in range(int(dec.n_classes[i])):
            e = a + 24 + 8 * j
            w.raw(buf[e:e + 1])                                 # label
            w.raw(buf[e + 4:e + 8], 4)                          # probability
        k = int(dec.kin_at[i])
        for f in range(_KIN_WORDS):                             # initial pose / twist / acceleration
            w.raw(buf[k + 8 * f:k + 8 * f + 8], 8)
        w.raw(_U32.pack(int(count[i])), 4)
        for r in range(int(count[i])):
            w.raw(_U32.pack(K), 4)
            for j in range(K):
                for f in range(7):
                    w.raw(poses[i, r, j, f].tobytes(), 8)
            w.raw(dur[:4], 4)
            w.raw(dur[4:], 4)
            w.raw(conf[i, r].tobytes(), 4)
        w.raw(buf[k + 1018:k + 1019])                           # shape.type
        mm = int(dec.n_points[i])
        w.raw(_U32.pack(mm), 4)
        for j in range(mm):
            q = k + 1024 + 12 * j
            for f in range(3):
                w.raw(buf[q + 4 * f:q + 4 * f + 4], 4)
        d = int(dec.dims_at[i])
        for f in range(3):
            w.raw(buf[d + 8 * f:d + 8 * f + 8], 8)
    return b"".join(w.parts)


def constant_velocity_paths(dec: AutowareDecoded, horizon_s: float, step_s: float,
                            include_now: bool = True) -> np.ndarray:
    """(N, 1, K, 7) poses x, y, z, qx, qy, qz, qw: each object moved from its pose along its heading at
    its (signed) speed, z and orientation kept. The poses lie at t = 0, step_s, ..., horizon_s (K =
    floor(horizon_s / step_s) + 1: Autoware's convention, the first pose the object's own) or, with
    ``include_now`` False, at step_s, ..., horizon_s (the path predictor's convention). An object whose
    speed is not finite (NaN: unknown) or whose heading is not finite stays where it is."""
    for name, v in (("horizon_s", horizon_s), ("step_s", step_s)):
        if not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v) or v <= 0:
            raise ValueError(f"{name} must be a positive number, got {v!r}")
    k = int(math.floor(horizon_s / step_s + 1e-9))
    if k > _MAX_POSES:
        raise ValueError(f"horizon_s / step_s gives {k} poses, at most {_MAX_POSES}")
    t = (np.arange(k + 1) if include_now else np.arange(1, k + 1)) * float(step_s)
    n = len(dec)
    with np.errstate(invalid="ignore", over="ignore"):
        ok = np.isfinite(dec.speed) & np.isfinite(dec.heading)
        sp = np.where(ok, dec.speed, 0.0)
        h = np.where(ok, dec.heading, 0.0)
        out = np.empty((n, 1, t.size, 7))
        out[:, 0, :, 0] = dec.x[:, None] + (sp * np.cos(h))[:, None] * t
        out[:, 0, :, 1] = dec.y[:, None] + (sp * np.sin(h))[:, None] * t
    out[:, 0, :, 2] = dec.z[:, None]
    out[:, 0, :, 3] = dec.qx[:, None]
    out[:, 0, :, 4] = dec.qy[:, None]
    out[:, 0, :, 5] = dec.qz[:, None]
    out[:, 0, :, 6] = dec.qw[:, None]
    return out
