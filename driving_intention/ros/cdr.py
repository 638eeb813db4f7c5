"""Fast decoding of a serialized ``driving_intention_msgs/TrackedVehicleArray`` straight into a Batch.

rclpy turns a 200-vehicle TrackedVehicleArray (about 140 kB: two 36-element covariances per
vehicle) into some 2,000 Python objects before the callback sees it; that alone takes 6-7 ms per
message (p99 about 25 ms with the garbage collections it triggers) -- more than the whole
prediction cycle. The node therefore subscribes to the serialized bytes (``raw=True``) and reads
the few fields it needs with one short loop over the vehicles (string lengths make the offsets
variable) and numpy gathers for the numbers.

The layout is plain CDR (XCDR1, as rmw_fastrtps writes it): a 4-byte encapsulation header, then
the fields in order, each aligned to its size (8 for float64) relative to the end of that header;
strings are a uint32 length that counts a trailing NUL, then the bytes.

`decode_tracked_array` returns None for anything it does not handle exactly like rclpy would
(big-endian encapsulation, a bool byte other than 0 / 1, an empty or embedded-NUL string, bytes
that are not UTF-8, a buffer too short for what it announces): the caller then falls back to
``rclpy.serialization.deserialize_message`` and `convert.tracked_array_to_batch`, which either
reads the message or raises, so a malformed message is refused exactly as before. One case is
refused here directly (`MalformedMessage`): a vehicle count that the bytes cannot hold. A test
checks that both paths give the same result on arbitrary messages.

The covariances (36 float64 after each pose's quaternion, 36 after each twist's linear and angular)
are read into ``Batch.cov`` / ``Batch.cov_notes`` by `online.validation.covariance_of`, as the rclpy path
does. Most feeds send them all zero; the compiled ``covariances_zero`` sees that in one pass over the
bytes, so such a message costs no gather at all (without the extension: one gather of both matrices of
every vehicle, then covariance_of's own zero test).

The loop over the vehicles runs compiled when the optional extension ros/_wire.c was built (setup.py),
in Python otherwise; the two give the same result (test/test_wire.py).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from ..online import Batch
from ..online.validation import covariance_of, no_covariance
from .convert import (QUAT_NORM2_MAX, QUAT_NORM2_MIN, REASON_QUATERNION, REASON_QUATERNION_NONFINITE,
                      REASON_TWIST)

_BASE = 4                                  # the encapsulation header
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_POSE_BYTES = (3 + 4 + 36) * 8             # Point, Quaternion, covariance[36]
_TWIST_BYTES = (3 + 3 + 36) * 8            # linear, angular, covariance[36]
_TAIL_BYTES = 3 * 4                        # float32 length, width, existence_probability
_MIN_VEHICLE_BYTES = 4 + 1 + _POSE_BYTES + 1 + _TWIST_BYTES + _TAIL_BYTES
# from a vehicle's (8-aligned) pose to its end: pose, has_twist, padding to 8, twist, tail
_VEHICLE_REST = ((((_POSE_BYTES + 1 + 7) & ~7) + _TWIST_BYTES + 3) & ~3) + _TAIL_BYTES
# the float64 words from a vehicle's pose covariance to the end of its twist covariance: the pose
# covariance, the has_twist byte's word, the twist's linear and angular, the twist covariance
_COV_FIRST = 3 + 4                         # the pose covariance, in words after the (8-aligned) pose
_TWIST_COV = (((_POSE_BYTES + 1 + 7) & ~7) // 8 + 3 + 3) - _COV_FIRST   # the twist covariance in the block
_COV_WORDS = _TWIST_COV + 36


try:
    from . import _wire                    # the compiled per-vehicle loops (optional)
except ImportError:                        # pragma: no cover - a build without a C compiler
    _wire = None


def compiled() -> bool:
    """Whether the wire format's per-vehicle loops run compiled (ros/_wire.c)."""
    return _wire is not None


class MalformedMessage(ValueError):
    pass


# encapsulation ids other than plain little-endian CDR (big endian, XCDR2, parameter lists): left to rclpy
OTHER_ENCAPSULATIONS = frozenset((0x00, 0x02, 0x03, 0x06, 0x07, 0x08, 0x09, 0x0A, 0x0B))


def read_string(buf: bytes, at: int, end: int, message: str, what: str) -> tuple[str, int]:
    """(text, absolute offset after it) of the CDR string whose length is at absolute (4-aligned) offset ``at``,
    read as rclpy reads it (up to its first NUL); MalformedMessage naming ``message`` and ``what`` otherwise."""
    if at + 4 > end:
        raise MalformedMessage(f"{message}: truncated at the length of {what} ({end} bytes)")
    (n,) = _U32.unpack_from(buf, at)
    at += 4
    if n > end - at:
        raise MalformedMessage(f"{message}: {what} announces {n} bytes, {end - at} left")
    if n == 0:                                      # fastcdr writes and reads this as ""
        return "", at
    raw = buf[at:at + n]
    if raw[-1] != 0:
        raise MalformedMessage(f"{message}: {what} without its terminating NUL")
    cut = raw.find(b"\x00")                         # rclpy's C strings end at the first NUL
    return raw[:cut].decode("utf-8", "replace"), at + n


def read_header(buf: bytes, message: str) -> tuple[int, int, str, int] | None:
    """(sec, nanosec, frame_id, absolute offset after it) of a serialized message that starts with a
    std_msgs/Header; None for an encapsulation left to rclpy (`OTHER_ENCAPSULATIONS`); MalformedMessage
    naming ``message`` for bytes that cannot be one."""
    end = len(buf)
    if end < 4:
        raise MalformedMessage(f"{message}: {end} bytes, shorter than the encapsulation header")
    if buf[0:2] != b"\x00\x01":
        if buf[0] == 0 and buf[1] in OTHER_ENCAPSULATIONS:
            return None
        raise MalformedMessage(f"{message}: unknown encapsulation 0x{buf[0:2].hex()}")
    if end < 12:
        raise MalformedMessage(f"{message}: truncated in its header stamp ({end} bytes)")
    sec, nanosec = _STAMP.unpack_from(buf, 4)
    frame_id, o = read_string(buf, 12, end, message, "header.frame_id")
    return sec, nanosec, frame_id, o


@dataclass
class Decoded:
    sec: int
    nanosec: int
    frame_id: str
    batch: Batch

    @property
    def stamp(self) -> float:
        return self.sec + self.nanosec * 1e-9


def _string(buf: bytes, o: int, end: int):
    """(text, new offset) of the CDR string at relative offset o, or None."""
    o = (o + 3) & ~3
    if _BASE + o + 4 > end:
        return None
    (n,) = _U32.unpack_from(buf, _BASE + o)
    o += 4
    if n == 0 or _BASE + o + n > end:
        return None
    raw = buf[_BASE + o:_BASE + o + n]
    if raw.find(b"\x00") != n - 1:
        return None
    try:
        return raw[:-1].decode("utf-8"), o + n
    except UnicodeDecodeError:
        return None


def _vehicle_ids(buf: bytes, o: int, n: int, end: int):
    """(ids, pose offsets, offset after the vehicles) of the n vehicles from relative offset o, or
    (None, None, o) for anything rclpy should read (the loop of ros/_wire.c, in Python)."""
    ids = [None] * n
    at = [0] * n                            # each vehicle's pose offset; the rest follows from it
    unpack, base = _U32.unpack_from, _BASE
    for i in range(n):                      # _string, inlined: the id, then the fixed-size rest
        o = (o + 3) & ~3
        if base + o + 4 > end:
            return None, None, o
        (m,) = unpack(buf, base + o)
        o += 4
        if m == 0 or base + o + m > end:
            return None, None, o
        raw = buf[base + o:base + o + m]
        if raw.find(b"\x00") != m - 1:
            return None, None, o
        try:
            ids[i] = raw[:-1].decode("utf-8")
        except UnicodeDecodeError:
            return None, None, o
        o = (o + m + 7) & ~7
        at[i] = o
        o += _VEHICLE_REST
    return ids, np.array(at, dtype=np.int64), o


def decode_tracked_array(buf) -> Decoded | None:
    """The stamp, frame and vehicles of a serialized TrackedVehicleArray; None = use rclpy instead."""
    if not isinstance(buf, bytes):
        buf = bytes(buf)
    end = len(buf)
    if end < _BASE + 16 or buf[0:2] != b"\x00\x01":        # CDR little endian only
        return None
    sec, nanosec = _STAMP.unpack_from(buf, _BASE)
    got = _string(buf, 8, end)
    if got is None:
        return None
    frame_id, o = got
    o = (o + 3) & ~3
    if _BASE + o + 4 > end:
        return None
    (n,) = _U32.unpack_from(buf, _BASE + o)
    o += 4
    if n * _MIN_VEHICLE_BYTES > end - _BASE - o:
        # more vehicles than the bytes can hold: malformed for certain, and not worth an allocation
        raise MalformedMessage(f"TrackedVehicleArray announces {n} vehicles in {end} bytes")
    if _wire is not None:
        got = _wire.vehicle_ids(buf, o, n)
        if got is None:
            return None
        ids, at, o = got
        pose_at = np.frombuffer(at, dtype=np.int64)
    else:
        ids, pose_at, o = _vehicle_ids(buf, o, n, end)
        if ids is None:
            return None
    flag_at = pose_at + _POSE_BYTES
    twist_at = (flag_at + 1 + 7) & ~7
    tail_at = (twist_at + _TWIST_BYTES + 3) & ~3
    if _BASE + o > end:
        return None
    f8 = np.frombuffer(buf, dtype="<f8", count=(end - _BASE) // 8, offset=_BASE)
    f4 = np.frombuffer(buf, dtype="<f4", count=(end - _BASE) // 4, offset=_BASE)
    u1 = np.frombuffer(buf, dtype=np.uint8)
    has_twist = u1[_BASE + flag_at]
    if np.any(has_twist > 1):
        return None
    has_twist = has_twist.astype(bool)
    p = pose_at // 8
    x, y = f8[p], f8[p + 1]
    qx, qy, qz, qw = f8[p + 3], f8[p + 4], f8[p + 5], f8[p + 6]
    with np.errstate(invalid="ignore", over="ignore"):
        heading = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        norm2 = qx * qx + qy * qy + qz * qz + qw * qw
    speed = np.where(has_twist, f8[twist_at // 8], np.nan)
    t = tail_at // 4
    length = f4[t].astype(np.float64)
    width = f4[t + 1].astype(np.float64)
    if n and (_wire is None or not _wire.covariances_zero(buf, at)):
        # each vehicle's block of words from its pose covariance to the end of its twist covariance
        words = np.ndarray((f8.size - _COV_WORDS + 1, _COV_WORDS), dtype="<f8", buffer=buf, offset=_BASE,
                           strides=(8, 8))
        block = words[p + _COV_FIRST]
        cov, cov_notes = covariance_of(block[:, :36], block[:, _TWIST_COV:], has_twist)
    else:
        cov, cov_notes = no_covariance(n), None
    reasons = None
    bad_q = ~np.isfinite(norm2)
    odd_q = ~bad_q & ~((norm2 >= QUAT_NORM2_MIN) & (norm2 <= QUAT_NORM2_MAX))
    bad_t = ~bad_q & ~odd_q & has_twist & ~np.isfinite(speed)
    if bad_q.any() or odd_q.any() or bad_t.any():
        reasons = [""] * n
        for i in np.flatnonzero(bad_q):
            reasons[i] = REASON_QUATERNION_NONFINITE
        for i in np.flatnonzero(odd_q):
            reasons[i] = REASON_QUATERNION
        for i in np.flatnonzero(bad_t):
            reasons[i] = REASON_TWIST
    return Decoded(sec, nanosec, frame_id, Batch(ids, x, y, heading, speed, length, width, reasons, cov, cov_notes))
