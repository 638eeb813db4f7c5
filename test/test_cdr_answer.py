"""The node writes its VehicleIntentionArray bytes itself (ros/cdr_answer.py): they must be exactly what
rclpy's serializer makes of the same answer as a message (convert.answer_to_msg), for arbitrary answers,
with and without predicted paths; and rclpy must read them back."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from driving_intention.online import Answer
from driving_intention.predicted_paths import PathSet

pytestmark = pytest.mark.ros

floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.sampled_from([0.0, -0.0, 1.5]))
text = st.text(max_size=6)
vehicle = st.tuples(text, st.integers(0, 3), text, st.sampled_from([0, 1, 2, 255]),
                    st.tuples(floats, floats, floats), st.tuples(floats, floats, floats),
                    st.integers(0, 9), st.integers(0, 9), text, floats,
                    st.lists(st.sampled_from([0, 1, 2]), max_size=3, unique=True))


def _answer(vs, window_end, k, step, with_paths, rng):
    n = len(vs)
    ans = Answer(1.0, [v[0] for v in vs], np.array([v[1] for v in vs], dtype=np.int64), [v[2] for v in vs],
                 np.array([v[3] for v in vs], dtype=np.int64), np.array([v[4] for v in vs], dtype=float).reshape(n, 3),
                 np.array([v[5] for v in vs], dtype=float).reshape(n, 3), np.array([v[6] for v in vs], dtype=np.int64),
                 np.array([v[7] for v in vs], dtype=np.int64), [v[8] for v in vs], window_end=window_end)
    with np.errstate(over="ignore"):
        ans.ttlc = np.array([v[9] for v in vs], dtype=float)
    if with_paths:
        poses = rng.normal(size=(n, 3, k, 7)) * 100
        order = np.zeros((n, 3), dtype=np.int64)
        count = np.zeros(n, dtype=np.int64)
        for i, v in enumerate(vs):
            cs = v[10] + [c for c in (0, 1, 2) if c not in v[10]]
            order[i] = cs
            count[i] = len(v[10])
        ans.paths = PathSet(poses, order, count, np.nan_to_num(ans.prob, nan=0.5), step)
    return ans


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(vs=st.lists(vehicle, max_size=8), sec=st.integers(0, 2 ** 31 - 1), ns=st.integers(0, 999_999_999),
       frame=text, model_id=text, window_end=st.one_of(st.just(math.nan), st.floats(0, 2e9)),
       k=st.integers(0, 12), step=st.sampled_from([0.1, 0.5, 1.0, 2.25]), with_paths=st.booleans(),
       seed=st.integers(0, 1000))
def test_written_bytes_equal_rclpy_serializer(vs, sec, ns, frame, model_id, window_end, k, step, with_paths, seed):
    from builtin_interfaces.msg import Time
    from driving_intention_msgs.msg import VehicleIntentionArray
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import Header

    from driving_intention.ros.cdr_answer import encode_answer
    from driving_intention.ros.convert import answer_to_msg
    ans = _answer(vs, window_end, k, step, with_paths, np.random.default_rng(seed))
    header = Header(stamp=Time(sec=sec, nanosec=ns), frame_id=frame)
    with np.errstate(over="ignore", invalid="ignore"):
        ref = bytearray(serialize_message(answer_to_msg(ans, header, model_id)))
        pads: list = []
        got = encode_answer(ans, sec, ns, frame, model_id, pads=pads)
    assert len(got) == len(ref)
    masked = bytearray(got)
    for at, n in pads:               # rclpy leaves padding uninitialised: compare every other byte
        assert got[at:at + n] == b"\x00" * n
        ref[at:at + n] = masked[at:at + n]
    assert bytes(ref) == got
    with np.errstate(over="ignore", invalid="ignore"):
        assert encode_answer(ans, sec, ns, frame, model_id) == got      # the node's fast path: the same bytes
        if with_paths:                 # the path predictor's layout (paths in rank order, header room)
            P = ans.paths
            n = len(P.order)
            ranked = np.zeros((n, 3, 3 + 7 * k))
            ranked[:, :, 3:] = P.poses[np.arange(n)[:, None], P.order].reshape(n, 3, 7 * k)
            ans.paths = PathSet(None, P.order, P.count, P.prob, P.step_s, ranked)
            np.testing.assert_array_equal(ans.paths.poses, P.poses)
            assert encode_answer(ans, sec, ns, frame, model_id) == got
    back = deserialize_message(got, VehicleIntentionArray)
    assert back.model_id == model_id.split("\x00")[0] and back.header.frame_id == frame.split("\x00")[0]


def test_paths_of_the_live_cycle_round_trip():
    """Paths from the online predictor on a real lane map, written and read back by rclpy."""
    from driving_intention_msgs.msg import VehicleIntentionArray
    from rclpy.serialization import deserialize_message

    from driving_intention.lanes import LaneMap
    from driving_intention.models import load_model
    from driving_intention.online import Batch, OnlineConfig, OnlinePredictor, STATUS_OK
    from driving_intention.paths import config_file, default_model_path
    from driving_intention.ros.cdr_answer import encode_answer
    op = OnlinePredictor(load_model(default_model_path()), LaneMap.load(config_file("lanes/us101_ngsim_12ft.yaml")),
                         OnlineConfig(paths=True))
    y = np.array([-1.5, -2.5, -3.5]) * 3.6576
    for j in range(60):
        t = 1e6 + 0.1 * j
        x = 10 + 15 * 0.1 * j + np.array([0.0, 30.0, 60.0])
        ans = op.update(t, Batch(["a", "b", "c"], x, y, np.zeros(3), np.full(3, 15.0), np.full(3, 4.5), np.full(3, 1.8)))
    assert (ans.status == STATUS_OK).all()
    back = deserialize_message(encode_answer(ans, 1, 2, "map", "m"), VehicleIntentionArray)
    for i, v in enumerate(back.intentions):
        assert len(v.paths) == 3                                   # lanes 2-4 have both neighbours
        assert [p.intention for p in v.paths] == ans.paths.which(i)
        assert v.paths[0].intention == v.intention                 # most probable first
        assert len(v.paths[0].poses) == 10 and v.paths[0].time_step.nanosec == 500_000_000
        keep = next(p for p in v.paths if p.intention == 2)
        assert keep.poses[-1].position.x == pytest.approx(x[i] + 15 * 5.0, abs=1.0)
        assert keep.poses[-1].position.y == pytest.approx(y[i], abs=0.05)
        left = next(p for p in v.paths if p.intention == 0)
        assert left.poses[-1].position.y == pytest.approx(y[i] + 3.6576, abs=0.05)   # in the left lane
        assert v.intention != 2 or math.isnan(v.time_to_lane_change_s)
