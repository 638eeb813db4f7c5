"""The covariances the input messages carry (online/validation.py `covariance_of`, `Batch.cov` /
`Batch.cov_notes`): zero ones are "not given" at almost no cost, valid ones pass through, broken ones
(non-finite, asymmetric, not positive semi-definite, absurd) are ignored with a fixed note and never refuse
their vehicle -- in the pure function, in the Odometry conversion, and over real DDS through the installed
node (a vehicle with a broken covariance is still predicted)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from driving_intention.online import Batch
from driving_intention.online.validation import (COV_COLUMNS, COV_NOTES, NOTE_POSE_NONFINITE, NOTE_POSE_NOT_PSD,
                                                 NOTE_POSE_POSITION, NOTE_POSE_YAW, NOTE_TWIST_NONFINITE,
                                                 NOTE_TWIST_NOT_PSD, NOTE_TWIST_SPEED, covariance_of)

NAN = math.nan


def pose(var_x=0.0, var_y=0.0, var_yaw=0.0, cov_xy=0.0) -> np.ndarray:
    c = np.zeros((6, 6))
    c[0, 0], c[1, 1], c[5, 5] = var_x, var_y, var_yaw
    c[0, 1] = c[1, 0] = cov_xy
    return c.ravel()


def twist(var_speed=0.0) -> np.ndarray:
    c = np.zeros(36)
    c[0] = var_speed
    return c


def one(p, t=None, has_twist=True):
    cov, notes = covariance_of(np.array([p]), np.array([twist() if t is None else t]), np.array([has_twist]))
    assert cov.shape == (1, 5)
    return cov[0], (notes or [""])[0]


# ---------------------------------------------------------------------- the rules
def test_zero_covariances_are_not_given_and_cost_no_eigenvalues(monkeypatch):
    def no(*a, **k):
        raise AssertionError("eigvalsh called for zero covariances")
    monkeypatch.setattr(np.linalg, "eigvalsh", no)
    z = np.zeros((200, 36))
    cov, notes = covariance_of(z, z, np.ones(200, bool))
    assert cov.shape == (200, 5) and np.isnan(cov).all() and notes is None
    with pytest.raises(ValueError):                 # the shared all-NaN block is read-only
        cov[0, 0] = 1.0
    neg = np.full((3, 36), -0.0)                     # -0.0 is zero too
    cov, notes = covariance_of(neg, neg, np.ones(3, bool))
    assert np.isnan(cov).all() and notes is None
    cov, notes = covariance_of(np.zeros((0, 36)), np.zeros((0, 36)), np.zeros(0, bool))
    assert cov.shape == (0, 5) and notes is None


def test_valid_covariances_pass_through():
    a = np.random.default_rng(3).normal(0, 0.4, (6, 6))
    c = a @ a.T
    t = np.zeros((6, 6))
    t[0, 0], t[5, 5], t[0, 5] = 0.09, 0.01, t[5, 0]
    cov, note = one(c.ravel(), t.ravel())
    np.testing.assert_allclose(cov, [c[0, 0], c[0, 1], c[1, 1], c[5, 5], 0.09])
    assert note == ""
    assert list(COV_COLUMNS) == ["var_x", "cov_xy", "var_y", "var_yaw", "var_speed"]
    # a diagonal entry of 0 in a valid matrix: that component is not reported
    cov, note = one(pose(var_x=0.25, var_y=0.25), twist(0.0))
    assert np.array_equal(cov, [0.25, 0.0, 0.25, NAN, NAN], equal_nan=True) and note == ""
    cov, note = one(pose(var_yaw=0.001))
    assert np.array_equal(cov, [NAN, NAN, NAN, 0.001, NAN], equal_nan=True) and note == ""
    # symmetric within 1e-9 relative; positive semi-definite within 1e-9 of the diagonal
    p = pose(1.0, 1.0, 0.1, cov_xy=1.0)                 # rank-deficient: smallest eigenvalue 0
    p[6] += 1e-12
    cov, note = one(p)
    assert note == "" and cov[1] == pytest.approx(1.0)
    # the twist only where has_twist
    cov, note = one(pose(1, 1, 0.1), twist(math.nan), has_twist=False)
    assert note == "" and np.isnan(cov[4])
    cov, note = one(pose(1, 1, 0.1), twist(4.0), has_twist=False)
    assert np.isnan(cov[4])


@pytest.mark.parametrize("p, t, note", [
    (pose(NAN, 1, 0.1), None, NOTE_POSE_NONFINITE),
    (pose(1, 1, math.inf), None, NOTE_POSE_NONFINITE),
    (pose(1, 1, 0.1) + np.eye(1, 36, 20).ravel() * NAN, None, NOTE_POSE_NONFINITE),   # off the 3 entries read
    (pose(1, 1, 0.1) + np.eye(1, 36, 1).ravel() * 0.5, None, NOTE_POSE_NOT_PSD),      # asymmetric
    (pose(1, 1, 0.1, cov_xy=2.0), None, NOTE_POSE_NOT_PSD),                           # eigenvalue -1
    (pose(-1, 1, 0.1), None, NOTE_POSE_NOT_PSD),                                      # a negative variance
    (pose(cov_xy=0.3), None, NOTE_POSE_NOT_PSD),                                      # zero diagonal
    (pose(1e6, 1, 0.1), None, NOTE_POSE_POSITION),
    (pose(1, 2e4, 0.1), None, NOTE_POSE_POSITION),
    (pose(1, 1, 10.0), None, NOTE_POSE_YAW),
    (pose(1e300, 1e300, 1e300), None, NOTE_POSE_POSITION),
    (pose(1, 1, 0.1), twist(NAN), NOTE_TWIST_NONFINITE),
    (pose(1, 1, 0.1), twist(-0.5), NOTE_TWIST_NOT_PSD),
    (pose(1, 1, 0.1), twist(1e6), NOTE_TWIST_SPEED),
])
def test_broken_covariances_are_ignored_with_a_fixed_note(p, t, note):
    cov, got = one(p, t)
    assert got == note and note in COV_NOTES
    if "pose covariance" in note:
        assert np.isnan(cov[:4]).all()
    else:
        assert np.isnan(cov[4]) and np.array_equal(cov[:4], [1, 0, 1, 0.1])     # the pose is still read


def test_both_matrices_broken_and_a_mix_of_vehicles():
    P = np.array([pose(0.04, 0.04, 0.001), pose(NAN), np.zeros(36), pose(1, 1, 0.1, cov_xy=5.0), pose(2, 3, 0.2)])
    T = np.array([twist(0.01), twist(NAN), twist(0.25), np.zeros(36), twist(1e9)])
    cov, notes = covariance_of(P, T, np.array([True, True, True, True, True]))
    assert notes == ["", f"{NOTE_POSE_NONFINITE}; {NOTE_TWIST_NONFINITE}", "", NOTE_POSE_NOT_PSD, NOTE_TWIST_SPEED]
    want = [[0.04, 0, 0.04, 0.001, 0.01], [NAN] * 5, [NAN, NAN, NAN, NAN, 0.25], [NAN] * 5, [2, 0, 3, 0.2, NAN]]
    assert np.array_equal(cov, np.array(want, dtype=float), equal_nan=True)


entry = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 1.0, -1.0, 1e-300]))


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 6).flatmap(lambda n: st.tuples(
    st.lists(st.lists(entry, min_size=36, max_size=36), min_size=n, max_size=n),
    st.lists(st.lists(entry, min_size=36, max_size=36), min_size=n, max_size=n),
    st.lists(st.booleans(), min_size=n, max_size=n))))
def test_any_values_give_variances_or_notes_never_an_exception(args):
    P, T, ht = (np.array(a, dtype=float) for a in args)
    cov, notes = covariance_of(P, T, ht.astype(bool))
    n = len(P)
    assert cov.shape == (n, 5) and (notes is None or len(notes) == n)
    ok = np.isfinite(cov)
    assert np.all(np.isnan(cov[~ok]))                                   # a number or NaN, nothing else
    assert np.all(cov[:, [0, 2, 3, 4]][ok[:, [0, 2, 3, 4]]] > 0)         # reported variances are positive
    for i, note in enumerate(notes or [""] * n):
        for part in filter(None, note.split("; ")):
            assert part in COV_NOTES
        if "pose covariance" in note:
            assert np.isnan(cov[i, :4]).all()


def test_batches_keep_cov_and_notes_consistent():
    b = Batch.of(["a", "b", "c"], [1, 2, 3], [0, 0, 0], [0, 0, 0], [10, 10, 10], [4.5] * 3, [1.8] * 3,
                 cov=np.arange(15.0).reshape(3, 5), cov_notes=["", NOTE_POSE_NOT_PSD, ""])
    b.check_shapes()
    s = b.subset(np.array([2, 1]))
    assert s.cov.tolist() == [list(range(10, 15)), list(range(5, 10))] and s.cov_notes == ["", NOTE_POSE_NOT_PSD]
    plain = Batch.of(["a"], [1], [0], [0], [10], [4.5], [1.8])
    assert plain.cov is None and plain.cov_notes is None
    assert plain.subset(np.array([0])).cov is None and plain.subset(np.array([0])).cov_notes is None
    plain.check_shapes()
    bad = Batch.of(["a", "b"], [1, 2], [0, 0], [0, 0], [1, 1], [4.5] * 2, [1.8] * 2, cov=np.zeros((3, 5)))
    with pytest.raises(ValueError, match="Batch.cov has shape"):
        bad.check_shapes()
    bad = Batch.of(["a"], [1], [0], [0], [1], [4.5], [1.8], cov_notes=["", ""])
    with pytest.raises(ValueError, match="cov_notes"):
        bad.check_shapes()


def test_odometry_conversion_reads_the_covariances():
    pytest.importorskip("rclpy")
    from ros_util import odometry

    from driving_intention.ros.convert import odometry_to_obs
    m = odometry("car", 1_000_000.0, 10.0, 2)
    ob = odometry_to_obs(m, 4.5, 1.8)
    assert len(ob) == 11 and np.isnan(ob[9]).all() and ob[10] == ""
    m.pose.covariance = pose(0.5, 0.7, 0.02, cov_xy=0.1).tolist()
    m.twist.covariance = twist(0.3).tolist()
    ob = odometry_to_obs(m, 4.5, 1.8)
    np.testing.assert_allclose(ob[9], [0.5, 0.1, 0.7, 0.02, 0.3])
    assert ob[10] == ""
    m.pose.covariance = pose(1e6, 1, 0.1).tolist()
    ob = odometry_to_obs(m, 4.5, 1.8)
    assert np.isnan(ob[9][:4]).all() and ob[9][4] == 0.3 and ob[10] == NOTE_POSE_POSITION
    assert ob[3:9] == (10.0 + 0.0, m.pose.pose.position.y, 0.0, 12.0, 4.5, 1.8)


# ---------------------------------------------------------------------- over real DDS
def _broken():
    """(id, lane, x at t = 0, pose covariance, twist covariance) of vehicles whose covariance is broken."""
    asym = pose(1, 1, 0.1)
    asym[1] = 0.5
    return [("cov_nan", 5, 100.0, pose(NAN, 1, 0.1), twist()),
            ("cov_asym", 5, 140.0, asym, twist()),
            ("cov_negeig", 1, 20.0, pose(1, 1, 0.1, cov_xy=2.0), twist()),
            ("cov_huge", 1, 60.0, pose(1e6, 1e6, 0.1), twist(1e6)),
            ("cov_twist", 5, 180.0, pose(), twist(NAN)),
            ("cov_ok", 1, 100.0, pose(0.09, 0.09, 0.0003), twist(0.04))]


@pytest.mark.ros
def test_a_broken_covariance_does_not_refuse_its_vehicle_over_dds(ros):
    from driving_intention.ros.launcher import Predictor
    from ros_util import Client, by_id, topics
    from test_hardening import BASE, SPEED, Session, array, good_vehicles, lane_y, vehicle

    t = topics()
    with Predictor({**t, "input_qos": "reliable", "input_qos_depth": 100}) as node:
        node.wait_ready()
        c = Client(t)
        c.wait_matched()
        s = Session(node, c)
        last = None
        for k in range(46):                              # 0.0 .. 4.5 s: every vehicle gets its 9 window steps
            tt = round(k * 0.1, 1)
            extra = []
            for vid, lane, x0, pc, tc in _broken():
                v = vehicle(vid, x0 + SPEED * tt, lane_y(lane))
                v.pose.covariance = pc.tolist()
                v.twist.covariance = tc.tolist()
                extra.append(v)
            ans, _ = s.send(array(BASE + tt, good_vehicles(tt) + extra))
            got = by_id(ans)
            for vid, *_ in _broken():
                assert got[vid].status != 3, (tt, vid, got[vid].status_reason)     # never INVALID_INPUT
            last = got
        for vid, *_ in _broken():
            assert last[vid].status == 0, (vid, last[vid].status_reason)        # predicted like the others
        assert "Traceback" not in node.log()
        c.close()


@pytest.mark.ros
def test_a_broken_covariance_in_odometry_does_not_refuse_its_vehicle_over_dds(ros):
    from driving_intention.ros.launcher import Predictor
    from ros_util import Client, by_id, odometry, topics
    from test_hardening import BASE, well_formed

    t = topics()
    with Predictor({**t, "input_type": "odometry", "input_qos": "reliable", "input_qos_depth": 100}) as node:
        node.wait_ready()
        c = Client(t, input_type="odometry")
        c.wait_matched()
        stamps = np.round(np.arange(0, 5.01, 0.1), 1)
        for s in stamps:
            a = odometry("car_nan", BASE + s, 10.0 + 12.0 * s, 2)
            a.pose.covariance = pose(NAN, 1, 0.1).tolist()
            b = odometry("car_ok", BASE + s, 30.0 + 12.0 * s, 3)
            b.pose.covariance = pose(0.25, 0.25, 0.001).tolist()
            b.twist.covariance = twist(0.01).tolist()
            c.publish(a)
            c.publish(b)
            c.spin(0.01)
        ans = c.wait_answers(len(stamps) - 2)
        assert len(ans) >= len(stamps) - 2, node.log()[-2000:]
        for a in ans:
            well_formed(a)
            for v in a.intentions:
                assert v.status != 3, (v.id, v.status_reason)
        got = {round(a.header.stamp.sec + a.header.stamp.nanosec * 1e-9 - BASE, 1): by_id(a) for a in ans}
        late = got[max(got)]
        assert late["car_nan"].status == 0 and late["car_ok"].status == 0, {k: v.status_reason for k, v in late.items()}
        assert "Traceback" not in node.log()
        c.close()
