"""Writing a ``driving_intention_msgs/VehicleIntentionArray`` straight to its serialized (CDR) bytes.

The reverse of ros/cdr.py: instead of building a VehicleIntention object per vehicle and a Pose per
predicted point (6,000 Python objects for 200 vehicles with paths) and letting rclpy serialize
them, the node writes the bytes from the Answer's arrays and publishes them raw (rclpy's
``Publisher.publish`` takes serialized bytes). Plain CDR (XCDR1, little endian, as rmw_fastrtps
writes it): a 4-byte encapsulation header, then the fields in order, each aligned to its size
relative to the end of that header; strings are a uint32 length counting a trailing NUL, then the
bytes; padding is written as zeros. A test checks the bytes equal rclpy's ``serialize_message`` of the
same answer built through convert.answer_to_msg, on arbitrary answers, except for the padding bytes
(which rclpy leaves uninitialised) (test/test_cdr_answer.py). The loop over the vehicles runs compiled
when the optional extension ros/_wire.c was built (setup.py), in Python otherwise: the same bytes
(test/test_wire.py).
"""
from __future__ import annotations

import math
import struct

import numpy as np

try:
    from . import _wire                    # the compiled per-vehicle loops (optional)
except ImportError:                        # pragma: no cover - a build without a C compiler
    _wire = None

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
        b = _chunk(s, False)
        self.align(4)
        self.parts.append(b)
        self.n += len(b)

    def u32(self, v: int) -> None:
        self.align(4)
        self.parts.append(_U32.pack(v))
        self.n += 4


_CHUNKS: dict = {}                        # string -> its CDR bytes (length, bytes, NUL), padded to 4 or not
_CHUNKS_MAX = 4096                        # (under 1 MB; cleared when full: ids come and go)
_SRI: dict = {}                           # (status, reason, intention, offset % 4) -> their bytes


def _chunk(s: str, pad: bool) -> bytes:
    """A string's CDR bytes for a start at a 4-aligned offset, with the padding to the next 4-aligned
    offset when ``pad`` (ids, reasons and lane ids repeat from message to message: cached)."""
    key = (s, pad)
    b = _CHUNKS.get(key)
    if b is None:
        raw = s.encode("utf-8")
        if b"\x00" in raw:                   # a C string: rclpy ends it at the first NUL too
            raw = raw[:raw.index(b"\x00")]
        b = _U32.pack(len(raw) + 1) + raw + b"\x00"
        if pad:
            b += _PAD[(-len(b)) & 3]
        if len(_CHUNKS) >= _CHUNKS_MAX:
            _CHUNKS.clear()
        _CHUNKS[key] = b
    return b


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
    path's poses for this, and lays a vehicle's paths out in the message's order); the per-vehicle loop
    of `_entries` only slices them. A path block's padding depends on where it starts modulo 8: from an
    8-aligned start (A) the 20 bytes of intention, pad, probability, time_step and pose count are
    followed by 4 bytes of padding, from a start at 4 modulo 8 (B) by none; the poses (56 bytes each)
    keep every later path 8-aligned (A)."""

    def __init__(self, paths, pprob, ttlc):
        N, k = len(paths.order), paths.k
        self.la = 24 + 56 * k
        ranked = paths.ranked
        if ranked is None:                     # a PathSet made elsewhere: lay its poses out the same way
            ranked = np.zeros((N, 3, 3 + 7 * k))
            ranked[:, :, 3:] = paths.poses[np.arange(N)[:, None], paths.order].reshape(N, 3, 7 * k)
        u8 = ranked.view(np.uint8)             # (N, 3, 24 + 56 k): the A block of every (vehicle, rank)
        self._heads(u8, paths.order, pprob[np.arange(N)[:, None], paths.order], paths, k)
        self.a = memoryview(u8.reshape(-1))    # slices of it do not copy
        self.a_at = np.arange(0, 3 * self.la * N, 3 * self.la, dtype=np.int64)
        self.count = np.ascontiguousarray(paths.count, np.int64)
        self.heads = _tail_heads(ttlc, paths.count)

    @staticmethod
    def _heads(u8, intention, prob, paths, k) -> None:
        """The 24 bytes before each path's poses: intention, padding, probability, time_step, pose count."""
        N = u8.shape[0]
        head = u8[:, :, :24]
        head[...] = np.frombuffer(b"\x00" * 8 + paths.step_bytes + _U32.pack(k) + b"\x00" * 4, np.uint8)
        head[:, :, 0] = intention
        head[:, :, 4:8] = np.ascontiguousarray(prob, dtype="<f4").view(np.uint8).reshape(N, 3, 4)


def _tail_heads(ttlc, count) -> memoryview:
    """Every vehicle's time_to_lane_change_s (float32) and path count (uint32): 8 bytes each."""
    N = len(ttlc)
    heads = np.zeros((N, 8), np.uint8)
    heads[:, :4] = np.ascontiguousarray(ttlc, dtype="<f4").view(np.uint8).reshape(N, 4)
    if count is not None:
        heads[:, 4:8] = np.asarray(count, "<u4").view(np.uint8).reshape(N, 4)
    return memoryview(heads.reshape(-1))


def _entries(parts: list, n: int, ans, keep: np.ndarray, prob, ll, end: bytes, ttlc, paths, pprob) -> None:
    """The VehicleIntention entries ``keep`` of an answer, appended to ``parts`` from offset n (4-aligned):
    the fixed-size middle of every entry (probabilities, log-likelihoods, window end, step counts) in two
    numpy layouts (entry at 0 or 4 modulo 8), strings as cached chunks, the tails from `_Tails`."""
    N = len(ans.ids)
    mid = np.zeros((N, 52), np.uint8)          # from an 8-aligned start: prob, 4 pad, ll, end, steps, 1 pad
    mid[:, 0:12] = np.ascontiguousarray(prob, "<f4").view(np.uint8).reshape(N, 12)
    mid[:, 16:40] = ll.view(np.uint8).reshape(N, 24)
    mid[:, 40:48] = np.frombuffer(end, np.uint8)
    mid[:, 48] = 9
    mid[:, 49] = ans.steps_observed
    mid[:, 50] = ans.steps_interpolated
    if paths is not None and paths.k:
        tails = _Tails(paths, pprob, ttlc)
    else:                                      # no paths, or paths without poses (20 bytes each, below)
        heads = _tail_heads(ttlc, None if paths is None else paths.count)
        tails = None
    if _wire is not None and (paths is None or tails is not None):      # the loop below, compiled
        parts.append(_wire.entries(
            n, keep, list(ans.ids), np.ascontiguousarray(ans.status, np.int64),
            list(map(str, ans.reason)), np.ascontiguousarray(ans.intention, np.int64), mid,
            list(map(str, ans.lane_id)), heads if tails is None else tails.heads,
            None if tails is None else (tails.a, tails.a_at, tails.count, tails.la)))
        return
    ma = memoryview(mid.reshape(-1))
    mb = memoryview(np.ascontiguousarray(np.delete(mid, np.s_[12:16], axis=1)).reshape(-1))  # 4 mod 8
    status, intention = ans.status.tolist(), ans.intention.tolist()
    reason, lane_id, ids = ans.reason, ans.lane_id, ans.ids
    chunk, append, sri, chunks = _chunk, parts.append, _SRI, _CHUNKS
    if tails is not None:                      # the tails' pieces as locals (the loop's hot part)
        t_heads, t_a, t_at, t_count, la = tails.heads, tails.a, tails.a_at.tolist(), tails.count.tolist(), tails.la
    for i in keep.tolist():
        c = chunks.get((ids[i], False)) or chunk(ids[i], False)
        append(c)
        n += len(c)
        # status (uint8), the reason string (4-aligned), intention (uint8), padding to 4: cached by
        # (status, reason, intention, offset modulo 4)
        key = (status[i], reason[i], intention[i], n & 3)
        b = sri.get(key)
        if b is None:
            b = bytes((status[i],)) + _PAD[(-(n + 1)) & 3] + chunk(str(reason[i]), False) + bytes((intention[i],))
            b += _PAD[(-(n + len(b))) & 3]
            if len(sri) >= _CHUNKS_MAX:
                sri.clear()
            sri[key] = b
        append(b)
        n += len(b)
        if n & 7:
            append(mb[48 * i:48 * i + 48])
            n += 48
        else:
            append(ma[52 * i:52 * i + 52])
            n += 52
        c = chunks.get((lane_id[i], True)) or chunk(str(lane_id[i]), True)
        append(c)
        n += len(c)
        if tails is not None:                  # the tail: its 8-byte head, then the paths' blocks
            append(t_heads[8 * i:8 * i + 8])
            k = t_count[i]
            if k:
                a0 = t_at[i]
                if n & 7:                      # the first path starts at 4 modulo 8: no padding
                    append(t_a[a0:a0 + 20])
                    append(t_a[a0 + 24:a0 + k * la])
                    n += 4 + k * la
                else:
                    append(t_a[a0:a0 + k * la])
                    n += 8 + k * la
            else:
                n += 8
            continue
        append(heads[8 * i:8 * i + 8])
        n += 8
        if paths is not None:
            for c in paths.which(i):           # no poses: intention, padding, probability, time_step, 0
                append(bytes((c,)) + b"\x00\x00\x00" + pprob[i, c].tobytes() + paths.step_bytes + _U32.pack(0))
                n += 20


def _first_ids(ids) -> np.ndarray:
    """The indices (int64) of the ids that get an entry: each non-empty string id's first occurrence."""
    if _wire is not None:
        return np.frombuffer(_wire.first_ids(list(ids)), np.int64)
    keep = []
    seen = set()
    for i, vid in enumerate(ids):
        if isinstance(vid, str) and vid != "" and vid not in seen:
            seen.add(vid)
            keep.append(i)
    return np.array(keep, dtype=np.int64)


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
    keep = _first_ids(ans.ids)
    w.u32(len(keep))
    with np.errstate(over="ignore", invalid="ignore"):
        prob = ans.prob.astype(np.float32)
    ll = np.ascontiguousarray(ans.loglik, dtype="<f8")
    ttlc = getattr(ans, "ttlc", None)
    with np.errstate(over="ignore", invalid="ignore"):
        ttlc = np.full(len(ans.ids), np.nan, dtype=np.float32) if ttlc is None else ttlc.astype(np.float32)
    paths = getattr(ans, "paths", None)
    if paths is not None:
        with np.errstate(over="ignore"):
            pprob = paths.prob.astype(np.float32)
    parts = w.parts
    if pads is None:                           # the node's path: the same bytes, fewer Python steps per vehicle
        _entries(parts, w.n, ans, keep, prob, ll, end, ttlc, paths, pprob if paths is not None else None)
        return b"".join(parts)
    # the reference writer, field by field (its padding places go to ``pads``)
    pack_steps, pack_u32 = _STEPS.pack, _U32.pack
    status = ans.status.tolist()
    intention = ans.intention.tolist()
    obs = ans.steps_observed.tolist()
    interp = ans.steps_interpolated.tolist()
    for i in keep.tolist():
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
