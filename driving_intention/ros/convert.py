"""ROS messages <-> the core's arrays (online.Batch / online.Answer). No logic beyond conversion."""
from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from driving_intention_msgs.msg import (PredictedPath, TrackedVehicle, TrackedVehicleArray, VehicleIntention,
                                        VehicleIntentionArray)
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ..online import Answer, Batch, STATUS_OK
from ..online.validation import covariance_of, no_covariance

NAN = float("nan")


def stamp_to_sec(t) -> float:
    return float(t.sec) + float(t.nanosec) * 1e-9


def sec_to_stamp(s: float) -> Time:
    sec = int(math.floor(s))
    ns = int(round((s - sec) * 1e9))
    if ns >= 1_000_000_000:
        sec, ns = sec + 1, ns - 1_000_000_000
    return Time(sec=sec, nanosec=ns)


def yaw_of(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def quat_of_yaw(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def stamp_problem(t) -> str:
    """What is wrong with a builtin_interfaces/Time beyond what its float value shows ("" = nothing)."""
    if not 0 <= int(t.nanosec) < 1_000_000_000:
        return "header stamp nanosec out of range (>= 1e9)"
    return ""


# a pose whose orientation quaternion has a norm outside [0.9, 1.1] gives no trustworthy yaw (an
# all-zero quaternion, an unset orientation, is the common case)
QUAT_NORM2_MIN, QUAT_NORM2_MAX = 0.81, 1.21
REASON_QUATERNION = "orientation quaternion not normalised"
REASON_QUATERNION_NONFINITE = "non-finite orientation quaternion"
REASON_TWIST = "non-finite speed in the twist"


def tracked_array_to_batch(msg: TrackedVehicleArray) -> tuple[float, str, Batch]:
    vs = msg.vehicles
    n = len(vs)
    ids = [None] * n
    a = np.empty((n, 6))
    pose_cov = np.empty((n, 36))
    twist_cov = np.empty((n, 36))
    has_twist = np.empty(n, dtype=bool)
    reasons = None
    isfinite = math.isfinite
    for i, v in enumerate(vs):
        p = v.pose.pose
        q = p.orientation
        ids[i] = v.id
        pose_cov[i] = v.pose.covariance
        twist_cov[i] = v.twist.covariance
        has_twist[i] = v.has_twist
        a[i, 0] = p.position.x
        a[i, 1] = p.position.y
        a[i, 2] = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
        a[i, 3] = v.twist.twist.linear.x if v.has_twist else NAN
        a[i, 4] = v.length
        a[i, 5] = v.width
        norm2 = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w
        problem = ""
        if not isfinite(norm2):
            problem = REASON_QUATERNION_NONFINITE  # (atan2 of infinities can look like a heading)
        elif not QUAT_NORM2_MIN <= norm2 <= QUAT_NORM2_MAX:
            problem = REASON_QUATERNION
        elif v.has_twist and not isfinite(a[i, 3]):
            problem = REASON_TWIST                # NaN here must not pass as "speed unknown"
        if problem:
            if reasons is None:
                reasons = [""] * n
            reasons[i] = problem
    cov, cov_notes = covariance_of(pose_cov, twist_cov, has_twist)
    return stamp_to_sec(msg.header.stamp), msg.header.frame_id, Batch(ids, a[:, 0], a[:, 1], a[:, 2], a[:, 3],
                                                                      a[:, 4], a[:, 5], reasons, cov, cov_notes)


def odometry_to_obs(msg, default_length: float, default_width: float):
    """(stamp, frame_id, vehicle id, x, y, yaw, speed, length, width, cov, cov_note) of a nav_msgs/Odometry:
    cov the (5,) row of Batch.cov (online.validation.covariance_of; an Odometry always has its twist),
    cov_note "" or why the covariance was ignored."""
    p = msg.pose.pose
    tw = msg.twist.twist.linear
    speed = math.hypot(tw.x, tw.y) * (1.0 if tw.x >= 0 else -1.0)
    pc, tc = msg.pose.covariance, msg.twist.covariance
    if not (np.count_nonzero(pc) or np.count_nonzero(tc)):     # the usual message: both all zero
        cov, note = _NO_COVARIANCE, ""
    else:
        c, notes = covariance_of(np.asarray(pc, dtype=np.float64).reshape(1, 36),
                                 np.asarray(tc, dtype=np.float64).reshape(1, 36), _HAS_TWIST)
        cov, note = c[0], (notes[0] if notes else "")
    return (stamp_to_sec(msg.header.stamp), msg.header.frame_id, msg.child_frame_id, p.position.x, p.position.y,
            yaw_of(p.orientation), speed, default_length, default_width, cov, note)


_NO_COVARIANCE = no_covariance(1)[0]        # read-only
_HAS_TWIST = np.ones(1, dtype=bool)


def make_tracked_array(stamp: float, frame_id: str, ids, x, y, heading, speed, length, width) -> TrackedVehicleArray:
    """A TrackedVehicleArray from arrays (speed NaN = no twist). Used by feeds and tests."""
    msg = TrackedVehicleArray(header=Header(stamp=sec_to_stamp(stamp), frame_id=frame_id))
    out = []
    for i, vid in enumerate(ids):
        v = TrackedVehicle(id=str(vid), length=float(length[i]), width=float(width[i]))
        v.pose.pose.position.x = float(x[i])
        v.pose.pose.position.y = float(y[i])
        v.pose.pose.orientation = quat_of_yaw(float(heading[i]))
        sp = float(speed[i])
        if math.isfinite(sp):
            v.has_twist = True
            v.twist.twist.linear.x = sp
        out.append(v)
    msg.vehicles = out
    return msg


def answer_to_msg(ans: Answer, header: Header, model_id: str) -> VehicleIntentionArray:
    """The VehicleIntentionArray of an Answer (one entry per identifiable vehicle, first of an id).

    Built on the hot path: the entries are filled through the generated classes' slots, which
    skips the per-field type checks of their property setters (every value is converted to the
    field's Python type here, which is all those checks verify).
    """
    out = VehicleIntentionArray(header=header, model_id=model_id)
    we = getattr(ans, "window_end", math.nan)          # the bench's legacy cycle answers without one
    end = Time(sec=header.stamp.sec, nanosec=header.stamp.nanosec) if not math.isfinite(we) else sec_to_stamp(we)
    prob = ans.prob.astype(np.float32).astype(np.float64).tolist()
    ll = ans.loglik.tolist()
    status = ans.status.tolist()
    intention = ans.intention.tolist()
    obs = ans.steps_observed.tolist()
    interp = ans.steps_interpolated.tolist()
    new = VehicleIntention.__new__
    ttlc = getattr(ans, "ttlc", None)
    ttlc = [math.nan] * len(ans.ids) if ttlc is None else ttlc.astype(np.float32).astype(np.float64).tolist()
    paths = getattr(ans, "paths", None)
    items = []
    seen = set()
    for i, vid in enumerate(ans.ids):
        if not isinstance(vid, str) or vid == "" or vid in seen:
            continue  # unidentifiable or repeated: counted as rejected, answered once at most
        seen.add(vid)
        m = new(VehicleIntention)
        m._check_fields = False
        m._id = vid
        m._status = int(status[i])
        m._status_reason = str(ans.reason[i])
        m._intention = int(intention[i])
        p = prob[i]
        m._probability_left, m._probability_right, m._probability_keep = p[0], p[1], p[2]
        q = ll[i]
        m._log_likelihood_left, m._log_likelihood_right, m._log_likelihood_keep = q[0], q[1], q[2]
        m._window_end = end
        m._window_steps = 9
        m._steps_observed = int(obs[i])
        m._steps_interpolated = int(interp[i])
        m._lane_id = str(ans.lane_id[i])
        m._time_to_lane_change_s = ttlc[i]
        m._paths = [] if paths is None else path_msgs(paths, i)
        items.append(m)
    out.intentions = items
    return out


def path_msgs(paths, i: int) -> list:
    """The PredictedPath messages of vehicle i of a predicted_paths.PathSet (slow: a Pose object per
    point; the node writes the bytes directly, ros/cdr_answer.py; this is the reference it is checked
    against)."""
    sec = math.floor(paths.step_s)
    step = Duration(sec=int(sec), nanosec=int(round((paths.step_s - sec) * 1e9)))
    out = []
    for c in paths.which(i):
        poses = []
        for q in paths.poses[i, c].tolist():
            p = Pose()
            p.position.x, p.position.y, p.position.z = q[0], q[1], q[2]
            p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = q[3], q[4], q[5], q[6]
            poses.append(p)
        out.append(PredictedPath(intention=int(c), probability=float(np.float32(paths.prob[i, c])), time_step=step,
                                 poses=poses))
    return out


_COLOURS = {0: (0.1, 0.5, 1.0), 1: (1.0, 0.5, 0.1), 2: (0.2, 0.8, 0.2)}


def markers(ans: Answer, batch: Batch, header: Header, ns: str = "driving_intention", lifetime_s: float = 1.0):
    """An arrow per vehicle pointing to its likely intention (left / right / ahead) and a text label."""
    arr = MarkerArray()
    life = sec_to_stamp(lifetime_s)
    idx = {vid: i for i, vid in enumerate(batch.ids) if isinstance(vid, str)}
    out = [Marker(header=header, ns=ns, action=Marker.DELETEALL)]
    k = 0
    for i, vid in enumerate(ans.ids):
        if ans.status[i] != STATUS_OK or vid not in idx:
            continue
        j = idx[vid]
        x, y, h = float(batch.x[j]), float(batch.y[j]), float(batch.heading[j])
        it = int(ans.intention[i])
        turn = {0: math.pi / 4, 1: -math.pi / 4, 2: 0.0}[it]
        r, g, b = _COLOURS[it]
        a = Marker(header=header, ns=ns, id=k, type=Marker.ARROW, action=Marker.ADD)
        a.lifetime.sec, a.lifetime.nanosec = life.sec, life.nanosec
        L = 6.0
        a.points = [Point(x=x, y=y, z=1.0), Point(x=x + L * math.cos(h + turn), y=y + L * math.sin(h + turn), z=1.0)]
        a.scale = Vector3(x=0.4, y=0.8, z=0.8)
        a.color = ColorRGBA(r=r, g=g, b=b, a=0.9)
        t = Marker(header=header, ns=ns + "/text", id=k, type=Marker.TEXT_VIEW_FACING, action=Marker.ADD)
        t.lifetime.sec, t.lifetime.nanosec = life.sec, life.nanosec
        t.pose.position = Point(x=x, y=y, z=3.0)
        t.pose.orientation.w = 1.0
        t.scale.z = 1.2
        t.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=0.9)
        p = ans.prob[i]
        t.text = f"{vid} L{p[0]:.2f} R{p[1]:.2f} K{p[2]:.2f}"
        out += [a, t]
        paths = getattr(ans, "paths", None)
        if paths is not None and paths.count[i]:
            for c in paths.which(i):
                m = Marker(header=header, ns=ns + "/paths", id=3 * k + int(c), type=Marker.LINE_STRIP,
                           action=Marker.ADD)
                m.lifetime.sec, m.lifetime.nanosec = life.sec, life.nanosec
                m.pose.orientation.w = 1.0
                m.scale.x = 0.3
                pc = float(paths.prob[i, c]) if np.isfinite(paths.prob[i, c]) else 0.0
                r, g, b = _COLOURS[int(c)]
                m.color = ColorRGBA(r=r, g=g, b=b, a=float(0.2 + 0.8 * pc))
                m.points = [Point(x=x, y=y, z=0.5)] + [Point(x=q[0], y=q[1], z=0.5)
                                                       for q in paths.poses[i, c, :, :2].tolist()]
                out.append(m)
        k += 1
    arr.markers = out
    return arr


def diagnostics(header: Header, name: str, hardware_id: str, level: int, message: str, values: dict) -> DiagnosticArray:
    st = DiagnosticStatus(level=bytes([level]) if isinstance(DiagnosticStatus().level, bytes) else level,
                          name=name, message=message, hardware_id=hardware_id)
    st.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    return DiagnosticArray(header=header, status=[st])
