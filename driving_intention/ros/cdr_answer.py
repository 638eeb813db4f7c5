"""Writing a ``driving_intention_msgs/VehicleIntentionArray`` straight to its serialized (CDR) bytes.

The reverse of ros/cdr.py: instead of building a VehicleIntention object per vehicle and a Pose per
predicted point (6,000 Python objects for 200 vehicles with paths) and letting rclpy serialize
them, the node writes the bytes from the Answer's arrays and publishes them raw (rclpy's
``Publisher.publish`` takes serialized bytes). Plain CDR (XCDR1, little endian, as rmw_fastrtps
writes it): a 4-byte encapsulation header, then the fields in order, each aligned to its size
relative to the end of that header; strings are a uint32 length counting a trailing NUL, then the
bytes; padding is written as zeros. A test checks the bytes equal rclpy's ``serialize_message`` of the
same answer built through convert.answer_to_msg, on arbitrary answers, except for the padding bytes
(which rclpy leaves uninitialised) (test/test_cdr_answer.py).
"""
from __future__ import annotations

import math
import struct

import numpy as np

_HEAD = b"\x00\x01\x00\x00"              # CDR little endian, no options
_I32U32 = struct.Struct("<iI")
_U32 = struct.Struct("<I")
_STEPS = struct.Struct("<3B")
_PAD = (b"", b"\x00", b"\x00\x00", b"\x00\x00\x00", b"\x00" * 4, b"\x00" * 5, b"\x00" * 6, b"\x00" * 7)


class _Writer:
    __slots__ = ("parts", "n", "pads")

    def __init__(self, pads: list | None = None):
        self.parts = [_HEAD]
        self.n = 0                             # bytes written after the encapsulation header
        self.pads = pads                       # (offset in the buffer, length) of every padding, if asked

    def align(self, a: int) -> None:
        pad = (-self.n) & (a - 1)
        if pad:
            if self.pads is not None:
                self.pads.append((4 + self.n, pad))
            self.parts.append(_PAD[pad])
            self.n += pad

    def raw(self, b: bytes) -> None:
        self.parts.append(b)
        self.n += len(b)

    def string(self, s: str) -> None:
        b = s.encode("utf-8")
        if b"\x00" in b:                      # a C string: rclpy ends it at the first NUL too
            b = b[:b.index(b"\x00")]
        self.align(4)
        self.parts.append(_U32.pack(len(b) + 1))
        self.parts.append(b)
        self.parts.append(b"\x00")
        self.n += 5 + len(b)

    def u32(self, v: int) -> None:
        self.align(4)
        self.parts.append(_U32.pack(v))
        self.n += 4


def _stamp(t: float) -> tuple[int, int]:
    """(sec, nanosec) of a time in seconds, as convert.sec_to_stamp rounds it."""
    sec = math.floor(t)
    ns = int(round((t - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    return int(sec), ns


class _Tails:
    """Every vehicle's last fields -- time_to_lane_change_s, the path count and its PredictedPaths --
    written for all vehicles at once with numpy (the path predictor leaves 24 bytes free before each
    path's poses for this); the per-vehicle loop only slices them. A path block's
    padding depends on where it starts modulo 8: from an 8-aligned start (A) the 20 bytes of intention,
    pad, probability, time_step and pose count are followed by 4 bytes of padding, from a start at 4
    modulo 8 (B) by none; the poses (56 bytes each) keep every later path 8-aligned (A)."""

    def __init__(self, paths, pprob, ttlc):
        N, k = paths.poses.shape[0], paths.k
        blocks = paths.blocks
        if blocks is None:                     # a PathSet made elsewhere: lay its poses out the same way
            blocks = np.zeros((N, 3, 3 + 7 * k))
            blocks[:, :, 3:] = paths.poses.reshape(N, 3, 7 * k)
        u8 = blocks.view(np.uint8)             # (N, 3, 24 + 56 k): the A block of every (vehicle, intention)
        head = u8[:, :, :24]
        head[...] = 0
        head[:, :, 0] = np.arange(3, dtype=np.uint8)[None, :]
        head[:, :, 4:8] = np.ascontiguousarray(pprob, dtype="<f4").view(np.uint8).reshape(N, 3, 4)
        head[:, :, 8:16] = np.frombuffer(paths.step_bytes, np.uint8)
        head[:, :, 16:20] = np.frombuffer(_U32.pack(k), np.uint8)
        count = np.asarray(paths.count, np.int64)
        vi = np.repeat(np.arange(N), count)
        first = np.r_[0, np.cumsum(count)[:-1]]
        ci = paths.order[vi, np.arange(len(vi)) - first[vi]]
        self.la = 24 + 56 * k
        # every path's A block, vehicle by vehicle, most probable first (memoryview: slices do not copy)
        self.a = memoryview(np.ascontiguousarray(u8[vi, ci]).reshape(-1))
        self.a_at = (first * self.la).tolist()
        self.count = count.tolist()
        heads = np.zeros((N, 8), np.uint8)
        heads[:, :4] = np.ascontiguousarray(ttlc, dtype="<f4").view(np.uint8).reshape(N, 4)
        heads[:, 4:8] = count.astype("<u4").view(np.uint8).reshape(N, 4)
        self.heads = memoryview(heads.reshape(-1))

    def append(self, parts: list, i: int, n: int) -> int:
        """Append vehicle i's tail for a start at offset n (4-aligned); returns its length."""
        parts.append(self.heads[8 * i:8 * i + 8])
        c = self.count[i]
        if not c:
            return 8
        a0, la = self.a_at[i], self.la
        if n % 8 == 0:
            parts.append(self.a[a0:a0 + c * la])
            return 8 + c * la
        parts.append(self.a[a0:a0 + 20])       # the first path starts at 4 modulo 8: no padding before
        parts.append(self.a[a0 + 24:a0 + c * la])   # its poses (a B block), the others as they are
        return 8 + c * la - 4


def encode_answer(ans, sec: int, nanosec: int, frame_id: str, model_id: str, pads: list | None = None) -> bytes:
    """The serialized VehicleIntentionArray of an online.Answer (header stamp sec / nanosec, frame_id):
    one entry per identifiable vehicle, the first of an id, like convert.answer_to_msg. ``pads`` (a
    list) receives the padding bytes' places (rclpy leaves them uninitialised; tests compare the rest)."""
    w = _Writer(pads)
    w.raw(_I32U32.pack(sec, nanosec))
    w.string(frame_id)
    w.string(model_id)
    we = getattr(ans, "window_end", math.nan)
    end = _I32U32.pack(sec, nanosec) if not math.isfinite(we) else _I32U32.pack(*_stamp(we))
    keep = []
    seen = set()
    for i, vid in enumerate(ans.ids):
        if isinstance(vid, str) and vid != "" and vid not in seen:
            seen.add(vid)
            keep.append(i)
    w.u32(len(keep))
    with np.errstate(over="ignore", invalid="ignore"):
        prob = ans.prob.astype(np.float32)
    ll = np.ascontiguousarray(ans.loglik, dtype="<f8")
    status = ans.status.tolist()
    intention = ans.intention.tolist()
    obs = ans.steps_observed.tolist()
    interp = ans.steps_interpolated.tolist()
    ttlc = getattr(ans, "ttlc", None)
    with np.errstate(over="ignore", invalid="ignore"):
        ttlc = np.full(len(ans.ids), np.nan, dtype=np.float32) if ttlc is None else ttlc.astype(np.float32)
    paths = getattr(ans, "paths", None)
    if paths is not None:
        with np.errstate(over="ignore"):
            pprob = paths.prob.astype(np.float32)
    parts = w.parts
    pack_steps, pack_u32 = _STEPS.pack, _U32.pack
    fast = _Tails(paths, pprob, ttlc) if paths is not None and paths.k and pads is None else None
    for i in keep:
        w.string(ans.ids[i])
        parts.append(bytes((status[i],)))
        w.n += 1
        w.string(str(ans.reason[i]))
        parts.append(bytes((intention[i],)))
        w.n += 1
        w.align(4)
        parts.append(prob[i].tobytes())
        w.n += 12
        w.align(8)
        parts.append(ll[i].tobytes())
        parts.append(end)
        parts.append(pack_steps(9, obs[i], interp[i]))
        w.n += 24 + 8 + 3
        w.string(str(ans.lane_id[i]))
        w.align(4)
        if fast is not None:                   # ttlc, the path count and the paths, prebuilt (_Tails)
            w.n += fast.append(parts, i, w.n)
            continue
        parts.append(ttlc[i].tobytes())
        w.n += 4
        if paths is None:
            parts.append(pack_u32(0))
            w.n += 4
            continue
        which = paths.which(i)
        parts.append(pack_u32(len(which)))
        w.n += 4
        for c in which:
            parts.append(bytes((c,)))
            w.n += 1
            w.align(4)
            parts.append(pprob[i, c].tobytes())
            parts.append(paths.step_bytes)
            parts.append(pack_u32(paths.k))
            w.n += 16
            if paths.k:
                w.align(8)
                parts.append(paths.pose_bytes(i, c))
                w.n += 56 * paths.k
    return b"".join(parts)
