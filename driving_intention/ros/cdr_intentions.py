"""Reading a serialized ``driving_intention_msgs/VehicleIntentionArray`` for scoring, without its paths.

The reverse of ros/cdr_answer.py, for the replayer (ros/replay.py): rclpy's ``deserialize_message``
builds a VehicleIntention object per vehicle and a Pose object per predicted point (the demo's 1,799
answers hold some 2.8 million poses; 46 s), while scoring needs a handful of numbers per vehicle. Here
one short Python loop walks the entries (strings and path counts make the offsets variable), skips each
PredictedPath by its pose count (56 bytes a pose) without reading it, and numpy gathers the numbers from
the offsets it noted.

Plain CDR (XCDR1, little endian, as rmw_fastrtps writes it): a 4-byte encapsulation header, then the
fields in order, each primitive aligned to its size relative to the end of that header (an absolute
offset of 4 is relative 0); a string is a uint32 length that counts a trailing NUL, then the bytes; a
sequence is a uint32 count, then its elements. One VehicleIntention, offsets relative:

    id string, status uint8, status_reason string, intention uint8,
    probability_left / right / keep float32 (4-aligned), log_likelihood_* float64 (8-aligned),
    window_end Time (int32 sec, uint32 nanosec), window_steps / steps_observed / steps_interpolated uint8,
    lane_id string, time_to_lane_change_s float32, paths count uint32, then per PredictedPath:
    intention uint8, probability float32, time_step Duration (int32, uint32), poses count uint32 and,
    when there are any, 8-aligned, 7 float64 per Pose.

Text is read as rclpy reads it (and ros/autoware_cdr.py): up to the first NUL, invalid UTF-8 replaced.
`decode_intentions` raises `MalformedMessage` (ros/cdr.py's) for bytes no conforming writer makes --
truncated anywhere (a string, an entry, a path, a pose run longer than the bytes left), a count larger
than the bytes can hold, a string without its terminating NUL, an unknown encapsulation -- naming the
entry and field; it returns None for a valid encapsulation it does not read (big endian, XCDR2): the
caller then deserializes with rclpy (`decode_or_deserialize`). Bytes after the message are ignored, as
rclpy ignores them.

test/test_cdr_intentions.py compares it with rclpy's deserialize_message on random messages with paths.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from .cdr import MalformedMessage, read_header, read_string

__all__ = ("Intentions", "MalformedMessage", "decode_intentions", "decode_or_deserialize")

NS = 1_000_000_000
_U32 = struct.Struct("<I")
# valid encapsulation ids this reader leaves to rclpy (CDR big endian, PL_CDR, XCDR2 variants)
# the fewest bytes an entry takes (empty strings, no path, no padding): for the count check
_MIN_ENTRY = 4 + 1 + 4 + 1 + 12 + 24 + 8 + 3 + 4 + 4 + 4
_MIN_PATH = 1 + 4 + 8 + 4
_POSE = 56


@dataclass(eq=False)
class Intentions:
    """One VehicleIntentionArray without its paths: the header, model_id and per entry (N, in message
    order) ``ids``, ``status`` (uint8), ``status_reason``, ``intention`` (uint8), ``prob`` (N, 3) float32
    left / right / keep, ``log_likelihood`` (N, 3) float64, ``window_end_ns`` int64, ``steps`` (N, 3)
    uint8 (window_steps, steps_observed, steps_interpolated), ``lane_id``, ``ttlc`` float32
    (time_to_lane_change_s), ``path_count`` and ``pose_count`` (the poses of all its paths), int64."""

    sec: int
    nanosec: int
    frame_id: str
    model_id: str
    ids: list
    status: np.ndarray
    status_reason: list
    intention: np.ndarray
    prob: np.ndarray
    log_likelihood: np.ndarray
    window_end_ns: np.ndarray
    steps: np.ndarray
    lane_id: list
    ttlc: np.ndarray
    path_count: np.ndarray
    pose_count: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    @property
    def stamp_ns(self) -> int:
        return self.sec * NS + self.nanosec


def decode_intentions(buf) -> Intentions | None:
    """The scoring fields of a serialized VehicleIntentionArray (module docstring); None for an
    encapsulation this reader leaves to rclpy; MalformedMessage for bytes that are no such message."""
    if not isinstance(buf, bytes):
        buf = bytes(buf)
    end = len(buf)
    head = read_header(buf, "VehicleIntentionArray")
    if head is None:
        return None
    sec, nanosec, frame_id, o = head
    model_id, o = read_string(buf, (o + 3) & ~3, end, "VehicleIntentionArray", "model_id")
    o = (o + 3) & ~3
    if o + 4 > end:
        raise MalformedMessage(f"VehicleIntentionArray: truncated at its entry count ({end} bytes)")
    (n,) = _U32.unpack_from(buf, o)
    o += 4
    if n * _MIN_ENTRY > end - o:
        raise MalformedMessage(f"VehicleIntentionArray announces {n} entries, more than its {end} bytes can hold")
    ids, reasons, lanes = [None] * n, [None] * n, [None] * n
    status_at = [0] * n           # absolute offsets of each entry's status, intention, probabilities,
    intent_at = [0] * n           # log-likelihoods (window end and steps follow them), ttlc
    prob_at = [0] * n
    ll_at = [0] * n
    ttlc_at = [0] * n
    npaths = [0] * n
    nposes = [0] * n
    unpack = _U32.unpack_from
    string = read_string
    for i in range(n):
        ids[i], o = string(buf, (o + 3) & ~3, end, "VehicleIntentionArray", f"entry {i}'s id")
        if o >= end:
            raise MalformedMessage(f"VehicleIntentionArray: entry {i} truncated at its status ({end} bytes)")
        status_at[i] = o
        reasons[i], o = string(buf, (o + 4) & ~3, end, "VehicleIntentionArray", f"entry {i}'s status_reason")
        intent_at[i] = o
        p = (o + 4) & ~3                          # after the intention byte, 4-aligned
        q = ((p + 12 - 4 + 7) & ~7) + 4           # the log-likelihoods, 8-aligned relative to offset 4
        if q + 35 > end:
            raise MalformedMessage(f"VehicleIntentionArray: entry {i} truncated in its probabilities, "
                                   f"log-likelihoods or window ({end} bytes)")
        prob_at[i] = p
        ll_at[i] = q
        lanes[i], o = string(buf, (q + 35 + 3) & ~3, end, "VehicleIntentionArray", f"entry {i}'s lane_id")
        o = (o + 3) & ~3
        if o + 8 > end:
            raise MalformedMessage(f"VehicleIntentionArray: entry {i} truncated at its "
                                   f"time_to_lane_change_s / path count ({end} bytes)")
        ttlc_at[i] = o
        (k,) = unpack(buf, o + 4)
        o += 8
        if k * _MIN_PATH > end - o:
            raise MalformedMessage(f"VehicleIntentionArray: entry {i} announces {k} paths, more than the "
                                   f"{end} bytes can hold")
        npaths[i] = k
        poses = 0
        for j in range(k):                        # intention, probability, time_step, pose count, poses
            o = ((o + 1 + 3) & ~3) + 12
            if o + 4 > end:
                raise MalformedMessage(f"VehicleIntentionArray: entry {i}'s path {j} truncated ({end} bytes)")
            (m,) = unpack(buf, o)
            o += 4
            if m:
                o = ((o - 4 + 7) & ~7) + 4
                if m * _POSE > end - o:
                    raise MalformedMessage(f"VehicleIntentionArray: entry {i}'s path {j} announces {m} poses, "
                                           f"{end - o} bytes left")
                o += m * _POSE
                poses += m
        nposes[i] = poses
    u1 = np.frombuffer(buf, dtype=np.uint8)
    status = u1[np.array(status_at, dtype=np.int64)] if n else np.zeros(0, np.uint8)
    intention = u1[np.array(intent_at, dtype=np.int64)] if n else np.zeros(0, np.uint8)
    pa = np.array(prob_at, dtype=np.int64)
    la = np.array(ll_at, dtype=np.int64)
    ta = np.array(ttlc_at, dtype=np.int64)
    def rec(at, w):            # the w bytes at each offset of ``at`` (one memcpy per field)
        return np.ndarray((end - w + 1,), dtype=np.dtype((np.void, w)), buffer=buf, strides=(1,))[at]

    if n:
        prob = rec(pa, 12).view("<f4").reshape(n, 3).astype(np.float32)
        ll = rec(la, 24).view("<f8").reshape(n, 3).astype(np.float64)
        we = rec(la + 24, 8)
        we_sec = we.view("<i4").reshape(n, 2)[:, 0].astype(np.int64)
        we_nsec = we.view("<u4").reshape(n, 2)[:, 1].astype(np.int64)
        steps = rec(la + 32, 3).view(np.uint8).reshape(n, 3).copy()
        ttlc = rec(ta, 4).view("<f4").reshape(n).astype(np.float32)
    else:
        prob, ll = np.zeros((0, 3), np.float32), np.zeros((0, 3))
        we_sec = we_nsec = np.zeros(0, np.int64)
        steps, ttlc = np.zeros((0, 3), np.uint8), np.zeros(0, np.float32)
    return Intentions(sec, nanosec, frame_id, model_id, ids, status.copy(), reasons, intention.copy(), prob, ll,
                      we_sec * NS + we_nsec, steps, lanes, ttlc, np.array(npaths, dtype=np.int64),
                      np.array(nposes, dtype=np.int64))


def from_message(msg) -> Intentions:
    """The same fields from a deserialized VehicleIntentionArray (rclpy's), e.g. for the encapsulations
    `decode_intentions` leaves to rclpy."""
    v = msg.intentions
    n = len(v)
    return Intentions(
        int(msg.header.stamp.sec), int(msg.header.stamp.nanosec), msg.header.frame_id, msg.model_id,
        [e.id for e in v], np.array([e.status for e in v], dtype=np.uint8), [e.status_reason for e in v],
        np.array([e.intention for e in v], dtype=np.uint8),
        np.array([(e.probability_left, e.probability_right, e.probability_keep) for e in v],
                 dtype=np.float32).reshape(n, 3),
        np.array([(e.log_likelihood_left, e.log_likelihood_right, e.log_likelihood_keep) for e in v],
                 dtype=np.float64).reshape(n, 3),
        np.array([e.window_end.sec * NS + e.window_end.nanosec for e in v], dtype=np.int64),
        np.array([(e.window_steps, e.steps_observed, e.steps_interpolated) for e in v], dtype=np.uint8).reshape(n, 3),
        [e.lane_id for e in v], np.array([e.time_to_lane_change_s for e in v], dtype=np.float32),
        np.array([len(e.paths) for e in v], dtype=np.int64),
        np.array([sum(len(p.poses) for p in e.paths) for e in v], dtype=np.int64))


def decode_or_deserialize(buf) -> Intentions:
    """`decode_intentions`, or rclpy's deserialize_message for an encapsulation it leaves to rclpy."""
    got = decode_intentions(buf)
    if got is not None:
        return got
    from driving_intention_msgs.msg import VehicleIntentionArray
    from rclpy.serialization import deserialize_message
    return from_message(deserialize_message(bytes(buf), VehicleIntentionArray))
