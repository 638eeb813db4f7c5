"""Property-based tests (hypothesis) of the window, feature and scoring code over arbitrary finite and
non-finite input: no exception, and every answer either carries probabilities that are finite and sum
to 1, or says why not (a status and a reason, or NaN marking "not scored")."""
from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from driving_intention.features import RegionParams, Snapshot, columns, compute_rows
from driving_intention.lanes import Lane, LaneMap, ngsim_lane_map
from driving_intention.models import Scorer
from driving_intention.online import (STATUS_INSUFFICIENT_HISTORY, STATUS_INVALID_INPUT, STATUS_OFF_MAP, STATUS_OK,
                                      UNKNOWN, Batch, OnlineConfig, OnlinePredictor)
from helpers import small_model

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                       HealthCheck.data_too_large])
LANE_W = 3.6576

# any float, with the interesting ones made likely
weird = st.one_of(st.sampled_from([0.0, -0.0, 1e-300, -1e-12, 1e12, -1e12, 1e300, -1e300, np.nan, np.inf, -np.inf,
                                   1e7, -1e7, 9.9e6]),
                  st.floats(allow_nan=True, allow_infinity=True, width=64))


@functools.lru_cache(maxsize=None)
def _models():
    from driving_intention.models import load_model
    from driving_intention.paths import default_model_path
    return {"continuous": small_model("continuous"), "discrete": small_model("discrete"),
            "default": load_model(default_model_path())}


@functools.lru_cache(maxsize=None)
def _lane_map():
    return ngsim_lane_map()


def check_answer(ans, n, hysteresis=0.0):
    assert len(ans.ids) == n and ans.status.shape == (n,) and ans.prob.shape == (n, 3)
    assert len(ans.reason) == n and ans.loglik.shape == (n, 3) and len(ans.lane_id) == n
    for i in range(n):
        s = int(ans.status[i])
        assert s in (STATUS_OK, STATUS_INSUFFICIENT_HISTORY, STATUS_OFF_MAP, STATUS_INVALID_INPUT)
        if s == STATUS_OK:
            p = ans.prob[i]
            assert np.all(np.isfinite(p)) and np.all(p >= 0) and abs(p.sum() - 1.0) < 1e-9, p
            assert np.all(np.isfinite(ans.loglik[i])) and ans.intention[i] in (0, 1, 2)
            best = int(np.argmax(p))
            assert ans.intention[i] == best or p[best] - p[ans.intention[i]] < hysteresis
            assert ans.steps_observed[i] + ans.steps_interpolated[i] == 9 and ans.lane_id[i] != "" and ans.reason[i] == ""
        else:
            assert np.all(np.isnan(ans.prob[i])) and ans.intention[i] == UNKNOWN and ans.reason[i], (s, ans.reason[i])
            if s == STATUS_OFF_MAP:
                assert ans.lane_id[i] == ""


# ---------------------------------------------------------------------- the online cycle
POOL = ["a", "b", "c", "d", "e"]


@st.composite
def streams(draw):
    """60 messages at 0.1 s steps of five vehicles on the map, with perturbations: bad stamps, bad
    values of any field, vehicles missing, ids empty / repeated / not strings, extra vehicles."""
    n_msg = 60
    events = draw(st.lists(st.tuples(st.integers(0, n_msg - 1),
                                     st.sampled_from(["stamp", "value", "drop", "dup", "empty", "nonstr", "extra",
                                                      "jump", "empty_msg", "offmap"]),
                                     st.integers(0, 4), st.integers(0, 6), weird), max_size=25))
    stamp_kind = draw(st.lists(st.sampled_from(["repeat", "back", "far_back", "future", "zero", "neg", "nan", "inf"]),
                               min_size=25, max_size=25))
    return n_msg, events, stamp_kind


def _message(k, events, stamp_kind, base):
    t = base + round(k * 0.1, 1)
    ids = list(POOL)
    x = np.array([10.0 + 30 * i + 15.0 * k * 0.1 for i in range(5)])
    y = np.array([-(1 + i % 6 - 0.5) * LANE_W for i in range(5)])
    cols = [x, y, np.zeros(5), np.full(5, 15.0), np.full(5, 4.5), np.full(5, 1.8)]
    drop = set()
    for j, (at, kind, veh, field, value) in enumerate(events):
        if at != k:
            continue
        if kind == "stamp":
            sk = stamp_kind[j % len(stamp_kind)]
            t = {"repeat": t - 0.1, "back": t - 0.35, "far_back": t - 50.0, "future": t + 1e4, "zero": 0.0,
                 "neg": -5.0, "nan": math.nan, "inf": math.inf}[sk]
        elif kind == "value":
            cols[field % 6][veh] = value
        elif kind == "drop":
            drop.add(veh)
        elif kind == "dup":
            ids.append(ids[veh])
            for c in cols:
                c.resize(c.size + 1, refcheck=False)
                c[-1] = value if np.isfinite(value) else c[veh]
        elif kind == "empty":
            ids[veh] = ""
        elif kind == "nonstr":
            ids[veh] = veh
        elif kind == "extra":
            ids.append(f"x{field}")
            vals = [value, -LANE_W * 2, 0.0, value, 4.5, 1.8]
            for c, v in zip(cols, vals):
                c.resize(c.size + 1, refcheck=False)
                c[-1] = v
        elif kind == "jump":
            cols[0][veh] += 100.0
        elif kind == "offmap":
            cols[1][veh] = 5e4
    keep = [i for i in range(len(ids)) if i not in drop]
    if any(kind == "empty_msg" and at == k for at, kind, *_ in events):
        keep = []
    return t, Batch.of([ids[i] for i in keep], *(c[keep] for c in cols))


@pytest.mark.parametrize("kind", ["continuous", "discrete", "default"])
@FAST
@given(data=streams(), base=st.sampled_from([1_000_000.0, 1.2e9, 3.0]), hysteresis=st.sampled_from([0.0, 0.3]))
def test_online_update_never_fails_and_answers_honestly(kind, data, base, hysteresis):
    n_msg, events, stamp_kind = data
    op = OnlinePredictor(_models()[kind], _lane_map(), OnlineConfig(hysteresis=hysteresis))
    last_seen: dict = {}
    for k in range(n_msg):
        t, batch = _message(k, events, stamp_kind, base)
        ans = op.update(t, batch)
        check_answer(ans, len(batch), hysteresis)
        if ans.accepted:
            for i, vid in enumerate(batch.ids):
                if ans.status[i] != STATUS_INVALID_INPUT:
                    last_seen[vid] = t
            alive = {v for v, s in last_seen.items() if t - s <= op.cfg.stale_s}
            assert op.tracked <= len(alive)
        else:
            assert np.all(ans.status == STATUS_INVALID_INPUT) and ans.message_reason
        assert op.tracked <= 2 * len(POOL) + 7
    # without perturbations every vehicle is predicted at the end
    if not events:
        assert np.all(ans.status == STATUS_OK)


@FAST
@given(values=st.lists(st.tuples(weird, weird, weird, weird, weird, weird), min_size=0, max_size=30),
       stamp=weird, max_vehicles=st.integers(1, 8))
def test_online_single_messages_of_arbitrary_values(values, stamp, max_vehicles):
    op = OnlinePredictor(_models()["continuous"], _lane_map(), OnlineConfig(max_vehicles=max_vehicles))
    n = len(values)
    a = np.array(values, dtype=np.float64).reshape(n, 6)
    ids = [f"v{i % 12}" for i in range(n)]
    for t in (stamp, 1e6, 1e6 + 0.1):
        ans = op.update(t, Batch.of(ids, *a.T))
        check_answer(ans, n)
        taken = np.count_nonzero(ans.status != STATUS_INVALID_INPUT)
        assert taken <= max_vehicles
        assert op.tracked <= len(set(ids))


# ---------------------------------------------------------------------- feature rows
@FAST
@given(values=st.lists(st.tuples(weird, weird, weird, weird, weird), min_size=0, max_size=25),
       on_map=st.lists(st.tuples(st.floats(0, 640), st.floats(-29.0, -0.1), st.floats(-0.5, 0.5),
                                 st.floats(0, 40), st.floats(2, 20)), max_size=10),
       fs=st.sampled_from(["target.v1", "target.v2", "target+surround.v1", "target+surround+speed.v2"]))
def test_compute_rows_never_fails(values, on_map, fs):
    rows_in = values + on_map
    n = len(rows_in)
    a = np.array(rows_in, dtype=np.float64).reshape(n, 5)
    lm = _lane_map()
    with np.errstate(all="ignore"):      # arbitrary input may overflow; the result must stay well-formed
        r = compute_rows(lm, Snapshot(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], np.full(n, 1.8)), fs,
                         RegionParams(), chunk=7)
    F = len(columns(fs))
    assert r.values.shape == (n, F) and r.lane.shape == (n,)
    assert np.all((r.lane >= -1) & (r.lane < len(lm.lanes)))
    off = r.lane < 0
    assert np.all(np.isnan(r.values[off, 1:4]))          # theta, d1, d2: unknown off the map
    # the vehicles given on the map with sane values have fully finite rows
    sane = np.zeros(n, bool)
    sane[len(values):] = True
    sane &= ~off
    assert np.all(np.isfinite(r.values[sane])), r.values[sane]


# ---------------------------------------------------------------------- scoring
@pytest.mark.parametrize("kind", ["continuous", "discrete", "default"])
@FAST
@given(data=st.data())
def test_scorer_probabilities_are_finite_and_sum_to_one_or_nan(kind, data):
    m = _models()[kind]
    sc = Scorer(m)
    F = len(columns(m.feature_set))
    n = data.draw(st.integers(0, 12))
    scale = data.draw(st.sampled_from([1.0, 1e3, 1e8, 1e200]))
    base = data.draw(st.lists(st.floats(-5, 5), min_size=n * 9 * F, max_size=n * 9 * F))
    X = np.array(base, dtype=np.float64).reshape(n, 9, F) * scale
    for _ in range(data.draw(st.integers(0, 20))):
        if n:
            X[data.draw(st.integers(0, n - 1)), data.draw(st.integers(0, 8)), data.draw(st.integers(0, F - 1))] = \
                data.draw(weird)
    hl = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool)
    hr = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool)
    with np.errstate(all="ignore"):
        res = sc.score(X, has_left=hl, has_right=hr, chunk=data.draw(st.integers(1, 5)))
    assert res.prob.shape == (n, 3) and res.loglik.shape == (n, 3) and res.steps_used.shape == (n,)
    for i in range(n):
        p = res.prob[i]
        if np.all(np.isfinite(p)):
            assert np.all(p >= 0) and abs(p.sum() - 1.0) < 1e-9
            assert np.all(np.isfinite(res.loglik[i]))
            if m.decision.get("topology_mask"):
                assert (hl[i] or p[0] == 0) and (hr[i] or p[1] == 0)
        else:
            # not scored: all NaN, and so is the log-likelihood (no usable step in a part the decision reads)
            assert np.all(np.isnan(p)) and np.all(np.isnan(res.loglik[i])), (p, res.loglik[i])
        if m.decision["type"] == "bayes":
            assert np.all(np.isfinite(p)) == (res.steps_used[i] > 0)


# ---------------------------------------------------------------------- lane map queries
@FAST
@given(xs=st.lists(weird, max_size=30), ys=st.lists(weird, max_size=30))
def test_locate_never_fails(xs, ys):
    n = min(len(xs), len(ys))
    lm = LaneMap([Lane("a", [[0, 0], [50, 10], [100, 0]], [[0, -3.5], [50, 6.5], [100, -3.5]])])
    loc = lm.locate(np.array(xs[:n]), np.array(ys[:n]))
    assert loc.lane.shape == (n,)
    on = loc.lane >= 0
    assert np.all(np.isfinite(loc.d1[on]) & np.isfinite(loc.d2[on]) & np.isfinite(loc.direction[on]))
    assert np.all(np.isnan(loc.d1[~on]))


# ---------------------------------------------------------------------- ROS message conversion (no ROS context)
@FAST
@given(values=st.lists(st.tuples(weird, weird, weird, weird, weird, weird, weird, st.booleans(), st.text(max_size=3)),
                       max_size=12))
def test_message_round_trip_of_arbitrary_values(values):
    from driving_intention_msgs.msg import TrackedVehicle, TrackedVehicleArray
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import Header

    from driving_intention.ros.convert import answer_to_msg, sec_to_stamp, tracked_array_to_batch
    msg = TrackedVehicleArray(header=Header(stamp=sec_to_stamp(1e6), frame_id="map"))
    out = []
    for x, y, qz, qw, sp, ln, wd, tw, vid in values:
        with np.errstate(over="ignore"):          # float32 fields: out-of-range values become inf
            ln32, wd32 = float(np.float32(ln)), float(np.float32(wd))
        v = TrackedVehicle(id=vid, length=ln32, width=wd32, has_twist=tw)
        v.pose.pose.position.x, v.pose.pose.position.y = float(x), float(y)
        v.pose.pose.orientation.z, v.pose.pose.orientation.w = float(qz), float(qw)
        v.twist.twist.linear.x = float(sp)
        out.append(v)
    msg.vehicles = out
    msg = deserialize_message(serialize_message(msg), TrackedVehicleArray)
    stamp, frame, batch = tracked_array_to_batch(msg)
    op = OnlinePredictor(_models()["default"], _lane_map())
    with np.errstate(all="ignore"):
        ans = op.update(stamp, batch)
    check_answer(ans, len(batch))
    reply = answer_to_msg(ans, Header(stamp=msg.header.stamp, frame_id="map"), "m")
    back = deserialize_message(serialize_message(reply), type(reply))
    ids = [v.id for v in back.intentions]
    assert len(ids) == len(set(ids)) and "" not in ids
    for v, i in zip(back.intentions, [batch.ids.index(v.id) for v in back.intentions]):
        assert v.status == ans.status[i]
