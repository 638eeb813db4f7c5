"""The compiled per-vehicle loops of the wire format (ros/_wire.c) and their Python twins in ros/cdr.py
and ros/cdr_answer.py give the same results on arbitrary messages and answers (test_cdr and
test_cdr_answer check whichever is in use against rclpy); the set-up builds the extension wherever a C
compiler is; bad arguments to it raise, never crash."""
from __future__ import annotations

import math
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytest.importorskip("rclpy")
from driving_intention_msgs.msg import TrackedVehicleArray  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from driving_intention.ros import cdr, cdr_answer  # noqa: E402

from test_cdr import text as id_text, vehicles  # noqa: E402
from test_cdr_answer import _answer, text, vehicle  # noqa: E402

pytestmark = pytest.mark.ros
wire = pytest.importorskip("driving_intention.ros._wire", reason="the C extension is not built (no compiler?)")


def test_the_extension_is_built_where_a_compiler_is():
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler on this machine: the Python loops run")
    assert cdr.compiled() and cdr_answer._wire is not None


def _both(monkeypatch, f):
    """f() with the compiled loops, then with the Python loops."""
    a = f()
    with monkeypatch.context() as m:
        m.setattr(cdr, "_wire", None)
        m.setattr(cdr_answer, "_wire", None)
        b = f()
    return a, b


def _same_decoded(a, b):
    if a is None or b is None:
        assert a is None and b is None
        return
    assert (a.sec, a.nanosec, a.frame_id) == (b.sec, b.nanosec, b.frame_id)
    assert a.batch.ids == b.batch.ids
    for name in ("x", "y", "heading", "speed", "length", "width", "cov"):
        np.testing.assert_array_equal(getattr(a.batch, name), getattr(b.batch, name))
    assert a.batch.reasons == b.batch.reasons
    assert a.batch.cov_notes == b.batch.cov_notes


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(vs=st.lists(vehicles(), max_size=6), frame=id_text, cut=st.integers(0, 400), flip=st.integers(0, 400),
       byte=st.integers(0, 255))
def test_decoder_loops_agree_on_messages_whole_cut_and_corrupted(monkeypatch, vs, frame, cut, flip, byte):
    msg = TrackedVehicleArray(vehicles=vs)
    msg.header.frame_id = frame
    raw = serialize_message(msg)
    for buf in (raw, raw[:max(len(raw) - cut, 0)],
                raw[:flip % len(raw)] + bytes((byte,)) + raw[flip % len(raw) + 1:]):
        def dec(buf=buf):
            try:
                return cdr.decode_tracked_array(buf)
            except cdr.MalformedMessage as exc:
                return str(exc)
        a, b = _both(monkeypatch, dec)
        if isinstance(a, str) or isinstance(b, str):
            assert a == b
        else:
            _same_decoded(a, b)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(vs=st.lists(vehicle, max_size=8), sec=st.integers(0, 2 ** 31 - 1), ns=st.integers(0, 999_999_999),
       frame=text, window_end=st.one_of(st.just(math.nan), st.floats(0, 2e9)), k=st.integers(0, 12),
       with_paths=st.booleans(), seed=st.integers(0, 1000))
def test_answer_writers_agree(monkeypatch, vs, sec, ns, frame, window_end, k, with_paths, seed):
    ans = _answer(vs, window_end, k, 0.5, with_paths, np.random.default_rng(seed))
    with np.errstate(over="ignore", invalid="ignore"):
        a, b = _both(monkeypatch, lambda: cdr_answer.encode_answer(ans, sec, ns, frame, "m"))
    assert a == b


@settings(max_examples=60, deadline=None)
@given(vs=st.lists(vehicles(), min_size=1, max_size=6), frame=id_text)
def test_covariances_zero_is_numpys_any(vs, frame):
    msg = TrackedVehicleArray(vehicles=vs)
    msg.header.frame_id = frame
    raw = serialize_message(msg)
    o = (8 + 4 + len(frame.encode()) + 1 + 3) & ~3
    got = wire.vehicle_ids(raw, o + 4, len(vs))
    assert got is not None
    every = np.array([list(v.pose.covariance) + list(v.twist.covariance) for v in vs])
    assert wire.covariances_zero(raw, got[1]) == (not np.any(every))


def test_covariances_zero_refuses_offsets_outside_the_buffer():
    from driving_intention_msgs.msg import TrackedVehicle
    raw = serialize_message(TrackedVehicleArray(vehicles=[TrackedVehicle(id="a", length=4.0, width=2.0)]))
    with pytest.raises(ValueError, match="outside"):
        wire.covariances_zero(raw, np.array([len(raw) - 8], np.int64).tobytes())
    with pytest.raises(ValueError, match="outside"):
        wire.covariances_zero(raw, np.array([-8], np.int64).tobytes())
    with pytest.raises(ValueError, match="int64"):
        wire.covariances_zero(raw, b"\x00" * 7)
    assert wire.covariances_zero(raw, b"") is True


def _args(n=2):
    mid = np.zeros((n, 52), np.uint8)
    heads = np.zeros((n, 8), np.uint8)
    return [0, np.arange(n, dtype=np.int64), ["a"] * n, np.zeros(n, np.int64), [""] * n,
            np.full(n, 2, np.int64), mid, ["l"] * n, heads, None]


def test_bad_arguments_raise_instead_of_crashing():
    a = _args()
    a[3][1] = 256                                    # a status outside a byte (bytes((256,)) raises too)
    with pytest.raises(ValueError, match="0..255"):
        wire.entries(*a)
    a = _args()
    a[1] = np.array([0, 5], np.int64)
    with pytest.raises(IndexError):
        wire.entries(*a)
    a = _args()
    a[6] = np.zeros((1, 52), np.uint8)               # fewer middles than vehicles
    with pytest.raises(ValueError, match="mid"):
        wire.entries(*a)
    a = _args()
    a[4] = ["", 3]                                   # a reason that is not a string
    with pytest.raises(TypeError):
        wire.entries(*a)
    a = _args()
    a[0] = 2
    with pytest.raises(ValueError, match="4-aligned"):
        wire.entries(*a)
    a = _args()
    a[9] = (np.zeros(10, np.uint8), np.zeros(2, np.int64), np.ones(2, np.int64), 80)   # paths past the end
    with pytest.raises(ValueError, match="outside"):
        wire.entries(*a)
    assert wire.vehicle_ids(b"\x00\x01\x00\x00", 0, 3) is None
    assert wire.vehicle_ids(b"", -1, 0) is None


def test_entries_go_to_each_ids_first_occurrence(monkeypatch):
    ids = ["a", "", "a", None, "b", 7, "b", "c"]
    a, b = _both(monkeypatch, lambda: cdr_answer._first_ids(ids).tolist())
    assert a == b == [0, 4, 7]
