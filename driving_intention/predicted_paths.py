"""Predicted paths along the lanes: where a vehicle will be for each intention the topology allows.

For each vehicle and each of LEFT / RIGHT / KEEP (a change needs a lane on that side), a path of
``k = horizon_s / step_s`` poses at ``step_s, 2 step_s, ...`` after the window end, in the lane map's
frame. The vehicle moves along the *route* of the target lane -- the lane's centre line continued
through its first successors, extended straight beyond the map -- at its current speed; its lateral
offset from that centre line goes smoothly to zero:

    e(t) = e0 h00(u) + D e0' h10(u),   u = min(t / D, 1)   (cubic Hermite: e(D) = e'(D) = 0)

with e0 the offset now (relative to the *target* lane's centre: about one lane width for a change),
e0' the lateral speed now (v sin of the heading relative to the lane), and D the time left of the
manoeuvre: for a change, the expected time to the line crossing (``time_to_lane_change_s``) plus
the half-duration of a lane change after the crossing (``lc_half_s``, measured on the shared lane
changes, scripts/lane_change_duration.py), for keep ``keep_settle_s``. Poses' yaw is the direction
of travel along the path. All vehicles at once: one projection per lane (numpy), two interpolations
(position, tabulated normal) over the concatenated routes, every row in the message's order.

Pure numpy, the rows of `PathPredictor._rows` compiled when the optional extension _paths.c is built (the
same paths to rounding: test/test_paths_kernel.py); no ROS. The node writes the poses into
``VehicleIntention.paths`` (ros/cdr_answer.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .lanes import REL_LEFT, REL_RIGHT, LaneMap

try:
    from . import _paths                   # the compiled rows (optional)
except ImportError:                        # pragma: no cover - a build without a C compiler
    _paths = None

LEFT, RIGHT, KEEP = 0, 1, 2
ROUTE_AHEAD_M = 400.0         # routes follow successors this far (beyond: straight on)
EXTEND_M = 2000.0             # straight extension beyond a route's end (and before its start)
DIR_DS = 0.5                  # a path's direction: the centre line's chord over +- this arc length [m]
DIR_STEP_RAD = math.radians(0.5)   # the direction table's finest turn between entries
BATCH_PROJECT_MAX = 200_000   # (pairs x route segments) up to which all pairs are projected in one batch


@dataclass
class PathSettings:
    horizon_s: float = 5.0
    step_s: float = 0.5
    lc_half_s: float = 4.0        # the lateral motion's time after the crossing. Measured settling (within
    #   0.3 m of the new lane's centre) takes 1.9 s (median of 128 shared lane changes,
    #   scripts/lane_change_duration.py), but paths that slow fit the vehicles' positions better: chosen on
    #   the CSV set's final displacement errors among 1.9, 3, 4 and 6 s (docs/paths/README.md); 6 s was
    #   0.01-0.07 m better still, but its paths do not reach the new lane within the 5 s horizon
    keep_settle_s: float = 3.0    # keep: the time to settle on the lane's centre line
    default_ttlc_s: float = 1.0   # a change with no time-to-crossing estimate
    keep_offset: bool = True      # keep the vehicle's offset from its lane's centre line (a change: from the
    #                               target lane's); False = every path ends on a centre line (Autoware-style)
    max_offset_m: float = 1.5     # offsets kept are clipped to this

    def validate(self) -> "PathSettings":
        for k in ("horizon_s", "step_s", "lc_half_s", "keep_settle_s", "default_ttlc_s", "max_offset_m"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{k} must be a positive number, got {v!r}")
        if self.horizon_s / self.step_s > 200:
            raise ValueError(f"horizon_s / step_s must give at most 200 poses, got {self.horizon_s / self.step_s:g}")
        return self

    @property
    def k(self) -> int:
        return int(math.floor(self.horizon_s / self.step_s + 1e-9))


class PathSet:
    """Paths of N vehicles: ``poses`` (N, 3, K, 7) as x, y, z, qx, qy, qz, qw per intention (LEFT, RIGHT,
    KEEP); vehicle i has paths for the intentions ``order[i, :count[i]]`` (most probable first);
    ``prob`` (N, 3).

    The path predictor hands over ``ranked`` instead: (N, 3, 3 + 7 K) with row r of vehicle i the path
    of intention ``order[i, r]``, 3 spare float64 slots (room for a serializer's 24-byte header) before
    each path's poses -- vehicle i's paths lie one after the other in memory, as the message has them
    (ros/cdr_answer.py writes them without a copy). ``poses`` is then derived when first asked for."""

    def __init__(self, poses: np.ndarray | None, order: np.ndarray, count: np.ndarray, prob: np.ndarray,
                 step_s: float, ranked: np.ndarray | None = None):
        if poses is None and ranked is None:
            raise ValueError("PathSet needs poses or ranked blocks")
        self._poses = poses
        self.order = order
        self.count = count
        self.prob = prob
        self.step_s = step_s
        self.ranked = ranked

    @property
    def poses(self) -> np.ndarray:
        if self._poses is None:
            N, _, L = self.ranked.shape
            rp = self.ranked[:, :, 3:].reshape(N, 3, (L - 3) // 7, 7)
            self._poses = np.take_along_axis(rp, np.argsort(self.order, axis=1)[:, :, None, None], axis=1)
        return self._poses

    def which(self, i: int) -> list:
        return self.order[i, :self.count[i]].tolist()

    def mask(self) -> np.ndarray:
        """(N, 3) bool: vehicle i has a path for intention c."""
        m = np.zeros(self.order.shape, bool)
        rank = np.arange(self.order.shape[1])[None, :] < self.count[:, None]
        np.put_along_axis(m, self.order, rank, axis=1)
        return m

    @property
    def k(self) -> int:
        if self.ranked is not None:
            return (self.ranked.shape[2] - 3) // 7
        return self.poses.shape[2]

    @property
    def step_bytes(self) -> bytes:
        sec = math.floor(self.step_s)
        return int(sec).to_bytes(4, "little", signed=True) + \
            int(round((self.step_s - sec) * 1e9)).to_bytes(4, "little")

    def pose_bytes(self, i: int, c: int) -> bytes:
        return self.poses[i, c].tobytes()


class Routes:
    """Every lane's route (centre line, then its successors', extended straight both ways), concatenated
    into one arc-length table so that one np.interp evaluates any lane at any arc length."""

    def __init__(self, lane_map: LaneMap):
        self.lane_map = lane_map
        n = len(lane_map.lanes)
        centres = []
        for lane in lane_map.lanes:
            left, right = np.asarray(lane.left, float), np.asarray(lane.right, float)
            m = max(len(left), len(right))
            centres.append(0.5 * (_resample(left, m) + _resample(right, m)))
        idx = lane_map.index
        succ = [[idx[s] for s in lane.successors if s in idx] for lane in lane_map.lanes]
        xs, ys, ss, self.start, self.end = [], [], [], np.zeros(n), np.zeros(n)
        base = 0.0
        for a in range(n):
            pts = [centres[a]]
            length = _length(centres[a])
            seen = {a}
            cur = a
            while length < ROUTE_AHEAD_M and succ[cur]:
                nxt = next((b for b in succ[cur] if b not in seen), None)
                if nxt is None:
                    break
                seen.add(nxt)
                pts.append(centres[nxt])
                length += _length(centres[nxt])
                cur = nxt
            p = np.concatenate(pts)
            keep = np.r_[True, np.hypot(*np.diff(p, axis=0).T) > 1e-6]
            p = p[keep]
            if len(p) < 2:
                p = np.vstack([p, p + [1e-3, 0.0]])
            d0 = _unit(p[1] - p[0])
            d1 = _unit(p[-1] - p[-2])
            p = np.vstack([p[0] - EXTEND_M * d0, p, p[-1] + EXTEND_M * d1])
            s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
            self.start[a] = base
            self.end[a] = base + s[-1]
            xs.append(p[:, 0]); ys.append(p[:, 1]); ss.append(base + s)
            base += s[-1] + 10.0                                  # a gap between routes
        self.x = np.concatenate(xs)
        self.y = np.concatenate(ys)
        self.z = self.x + 1j * self.y
        self.s = np.concatenate(ss)
        self._dir_s, dirs = _direction_table(self.s, self.z)
        self._normal_z = 1j * dirs
        self._count = np.array([len(v) for v in xs], dtype=np.int64)
        self._first = np.r_[0, np.cumsum(self._count)[:-1]].astype(np.int64)
        self._segments = []                   # per route: segment starts, vectors, squared lengths, arc lengths
        for a in range(n):
            z = self.z[self._first[a]:self._first[a] + self._count[a]]
            d = np.diff(z)
            self._segments.append((z[:-1], d, np.maximum(np.abs(d) ** 2, 1e-12),
                                   self.s[self._first[a]:self._first[a] + self._count[a] - 1]))
        # the same, padded to the longest route: one batch for all (vehicle, path) pairs when that is small
        smax = max(len(g[0]) for g in self._segments)
        self._pad = np.full((n, smax), 1e12 + 0j)                 # padding: a point nobody is near
        self._pad_d = np.full((n, smax), 1.0 + 0j)
        self._pad_L2 = np.ones((n, smax))
        self._pad_s = np.zeros((n, smax))
        for a, (p0, d, L2, s_at) in enumerate(self._segments):
            self._pad[a, :len(p0)], self._pad_d[a, :len(p0)] = p0, d
            self._pad_L2[a, :len(p0)], self._pad_s[a, :len(p0)] = L2, s_at
        self._pad_cd = np.conj(self._pad_d) / self._pad_L2            # r * cd = (along + i left) / length^2
        self._pad_len = np.sqrt(self._pad_L2)
        self._pad_th = np.angle(self._pad_d)
        rel = lane_map.relation_matrix
        self.target = np.full((n, 3), -1, dtype=np.int64)
        self.target[:, KEEP] = np.arange(n)
        for a in range(n):
            for c, side, code in ((LEFT, lane_map.left_index, REL_LEFT), (RIGHT, lane_map.right_index, REL_RIGHT)):
                if side[a] >= 0:
                    self.target[a, c] = side[a]
                else:
                    cand = np.flatnonzero(rel[a] == code)
                    if cand.size:
                        self.target[a, c] = int(cand[0])

    def kernel_tables(self):
        """The padded segments, route ends and interpolation tables as _paths.rows reads them (built once)."""
        kt = self.__dict__.get("_kernel_tabs")
        if kt is None:
            proj = np.ascontiguousarray(np.stack([self._pad.real, self._pad.imag, self._pad_cd.real, self._pad_cd.imag,
                                                  self._pad_s, self._pad_d.real, self._pad_d.imag, self._pad_len,
                                                  self._pad_th]), dtype=np.float64)
            ends = np.ascontiguousarray(np.stack([self.start, self.end]), dtype=np.float64)
            centre = np.ascontiguousarray(np.stack([self.s, self.z.real, self.z.imag]), dtype=np.float64)
            normal = np.ascontiguousarray(np.stack([self._dir_s, self._normal_z.real, self._normal_z.imag]),
                                          dtype=np.float64)
            kt = self.__dict__["_kernel_tabs"] = (proj, ends, centre, normal)
        return kt

    def project(self, lane: np.ndarray, x: np.ndarray, y: np.ndarray):
        """Global arc length, signed lateral offset (left positive) and route direction of points on
        routes ``lane`` (aligned arrays; lane >= 0)."""
        return self.project_z(lane, x + 1j * y)

    def project_z(self, lane: np.ndarray, q_all: np.ndarray):
        """`project` of points given as complex numbers x + iy."""
        if len(lane) * self._pad.shape[1] <= BATCH_PROJECT_MAX:
            return self._project_batch(lane, q_all)
        s = np.full(len(lane), np.nan)
        e = np.full(len(lane), np.nan)
        th = np.full(len(lane), np.nan)
        for a in np.unique(lane):
            sel = np.flatnonzero(lane == a)
            p0, d, L2, s_at = self._segments[a]
            r = q_all[sel][:, None] - p0[None, :]                                   # (n, S)
            w = r * np.conj(d)[None, :]                                             # along + i * left
            u = np.clip(w.real / L2[None, :], 0.0, 1.0)
            off = r - u * d[None, :]
            dist2 = off.real ** 2 + off.imag ** 2
            j = np.argmin(dist2, axis=1)
            rows = np.arange(len(sel))
            s[sel] = s_at[j] + u[rows, j] * np.sqrt(L2[j])
            e[sel] = np.sign(w[rows, j].imag) * np.sqrt(dist2[rows, j])
            th[sel] = np.angle(d[j])
        return s, e, th

    def _project_batch(self, lane: np.ndarray, q: np.ndarray):
        r = q[:, None] - self._pad[lane]                                                # (m, S)
        w = r * self._pad_cd[lane]                                                     # (along + i left) / L^2
        u = np.clip(w.real, 0.0, 1.0)
        dist2 = np.abs(r - u * self._pad_d[lane]) ** 2
        j = np.argmin(dist2, axis=1)
        rows = np.arange(len(lane))
        s = self._pad_s[lane, j] + u[rows, j] * self._pad_len[lane, j]
        e = np.sign(w[rows, j].imag) * np.sqrt(dist2[rows, j])
        return s, e, self._pad_th[lane, j]

    def point(self, lane: np.ndarray, s: np.ndarray):
        """Position and unit left normal (i x the direction; unit to 1e-5, `_direction_table`), as complex
        numbers x + iy, at global arc length s (clipped to each lane's route)."""
        lo, hi = self.start[lane], self.end[lane] - 1e-6
        if s.ndim > lo.ndim:
            lo, hi = lo[:, None], hi[:, None]
        s = np.clip(s, lo, hi)
        return np.interp(s, self.s, self.z), np.interp(s, self._dir_s, self._normal_z)


def _direction_table(s: np.ndarray, z: np.ndarray):
    """Arc lengths and unit directions from which one np.interp gives a route's direction at any arc
    length: the chord c(s + DIR_DS) - c(s - DIR_DS), normalised. The chord is piecewise linear in s with
    knots at the table's arc lengths +- DIR_DS; between knots whose chords turn by more than
    DIR_STEP_RAD / 2 the chord is sampled more finely, so the interpolated unit vectors are unit to 1e-5
    and point within DIR_STEP_RAD / 2 of the chord (test/test_predicted_paths.py): no normalisation
    per path point."""
    knots = np.unique(np.r_[s - DIR_DS, s + DIR_DS])
    chord = np.interp(knots + DIR_DS, s, z) - np.interp(knots - DIR_DS, s, z)
    # beyond the table's ends the chord vanishes: there the direction is the nearest one that does not
    live = np.flatnonzero(np.abs(chord) > 1e-9)
    if live.size:
        chord = chord[live[np.clip(np.searchsorted(live, np.arange(len(chord))), 0, live.size - 1)]]
    turn = np.abs(np.angle(chord[1:] * np.conj(chord[:-1])))
    # a chord blended linearly between two directions turns fastest half-way: twice the steps
    reps = np.clip(np.ceil(2.0 * turn / DIR_STEP_RAD), 1, 512).astype(np.int64)
    seg = np.repeat(np.arange(len(turn)), reps)
    frac = (np.arange(len(seg)) - np.repeat(np.cumsum(reps) - reps, reps)) / reps[seg]
    at = np.r_[knots[seg] + frac * np.diff(knots)[seg], knots[-1]]
    ch = np.r_[chord[seg] + frac * np.diff(chord)[seg], chord[-1]]
    return at, ch / np.maximum(np.abs(ch), 1e-12)


def _resample(p: np.ndarray, m: int) -> np.ndarray:
    if len(p) == m:
        return p
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
    t = np.linspace(0.0, s[-1], m)
    return np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], axis=1)


def _length(p: np.ndarray) -> float:
    return float(np.hypot(*np.diff(p, axis=0).T).sum())


def _unit(v: np.ndarray) -> np.ndarray:
    n = math.hypot(v[0], v[1])
    return v / n if n > 1e-12 else np.array([1.0, 0.0])


class PathPredictor:
    def __init__(self, lane_map: LaneMap, settings: PathSettings | None = None):
        self.settings = (settings or PathSettings()).validate()
        self.routes = Routes(lane_map)
        self.compiled = _paths is not None          # the compiled rows (False: numpy's)

    def predict(self, lane: np.ndarray, x: np.ndarray, y: np.ndarray, heading: np.ndarray, speed: np.ndarray,
                prob: np.ndarray, ttlc: np.ndarray | None = None, ok: np.ndarray | None = None,
                origin: np.ndarray | None = None) -> PathSet:
        """Paths of N vehicles (lane index on the map, position, heading [rad], speed [m/s], the three
        probabilities, the expected time to the crossing [s] or NaN); ``ok`` (N,) which to predict.
        ``origin`` (N,): the lane at the window's first step. A vehicle that crossed into ``lane`` from
        its neighbour ``origin`` during the window is finishing that change: the path of that direction
        ends in ``lane`` itself (the model calls the change it sees, not a second one)."""
        st = self.settings
        N, K = len(lane), st.k
        lane = np.asarray(lane, np.int64)
        x, y = np.asarray(x, float), np.asarray(y, float)
        heading, speed = np.asarray(heading, float), np.asarray(speed, float)
        p = np.asarray(prob, float)
        ok = np.ones(N, bool) if ok is None else np.asarray(ok, bool)
        ok = ok & (lane >= 0) & np.isfinite(x + y + speed + heading)
        target = self.routes.target
        tgt = np.where(ok[:, None], target[np.maximum(lane, 0)], -1)                    # (N, 3)
        moved = np.zeros(N, bool)
        if origin is not None and ok.any():
            o = np.asarray(origin, np.int64)
            # crossed from its origin lane o towards c: the path of c ends in the lane it is in now
            crossed = (ok & (o >= 0) & (o != lane))[:, None] & (target[np.maximum(o, 0), :2] == lane[:, None])
            moved = crossed.any(axis=1)
            tgt[:, :2] = np.where(crossed, lane[:, None], tgt[:, :2])
        has = tgt >= 0
        count = has.sum(axis=1)
        # the paths of each vehicle, most probable first: row r of vehicle i is intention order[i, r]
        key = np.where(has, np.where(np.isnan(p), 0.0, p), -1.0)
        order = np.argsort(-key, axis=1, kind="stable")
        tc = None if ttlc is None else np.asarray(ttlc, float)
        if K and ok.all():
            ranked = self._rows(lane, x, y, heading, speed, tc, tgt, order, moved)
        else:                              # only the vehicles with paths are computed; the others' rows blank
            ranked = np.zeros((N, 3, 3 + 7 * K))
            ranked[:, :, 3 + 6::7] = 1.0
            V = np.flatnonzero(ok)
            if K and V.size:
                ranked[V] = self._rows(lane[V], x[V], y[V], heading[V], speed[V], None if tc is None else tc[V],
                                       tgt[V], order[V], moved[V])
        return PathSet(None, order, count, p, st.step_s, ranked)

    def _lateral_time(self, keep: np.ndarray, ttlc, N: int) -> np.ndarray:
        """(N, 3) the time left of each row's lateral motion: keep_settle_s for keep, else the expected time to the
        crossing (default_ttlc_s where unknown) plus lc_half_s, at least one step."""
        st = self.settings
        if ttlc is None:
            tt = np.full(N, st.default_ttlc_s)
        else:
            tt = np.where(np.isfinite(ttlc), np.maximum(ttlc, 0.0), st.default_ttlc_s)
        return np.where(keep, st.keep_settle_s, np.maximum(tt + st.lc_half_s, st.step_s)[:, None])

    def _rows_compiled(self, routes, x, y, heading, speed, ttlc, hr, keep, moved) -> np.ndarray:
        """`_rows` by _paths.rows: the same arithmetic per path in one loop (lengths and interpolation to rounding)."""
        st = self.settings
        N, K = len(routes), st.k
        r = np.ascontiguousarray(routes, dtype=np.int64)
        D = np.ascontiguousarray(self._lateral_time(keep, ttlc, N), dtype=np.float64)
        proj, ends, centre, normal = self.routes.kernel_tables()
        settings = np.array([st.step_s, 1.0 if st.keep_offset else 0.0, st.max_offset_m, 1e-6])
        ranked = np.empty((N, 3, 3 + 7 * K))                   # every element written by the kernel
        f = np.ascontiguousarray
        _paths.rows(r, f(keep), f(hr), f(moved, dtype=bool), f(x, dtype=np.float64), f(y, dtype=np.float64),
                    f(heading, dtype=np.float64), f(speed, dtype=np.float64), D, proj, ends, centre, normal, settings,
                    ranked, N, ends.shape[1], proj.shape[2], centre.shape[1], normal.shape[1], K)
        return ranked

    def _rows(self, lane, x, y, heading, speed, ttlc, tgt, order, moved) -> np.ndarray:
        """The ranked path blocks (N, 3, 3 + 7 K) of vehicles that all get paths (`predict`)."""
        st = self.settings
        N, K = len(lane), st.k
        # every (vehicle, rank) row is computed (a row without a path follows the vehicle's own lane, or
        # lane 0, and is blanked at the end): (N, 3, K) arrays, no gathering and scattering of rows
        tr = tgt[np.arange(N)[:, None], order]
        hr = tr >= 0
        keep = order == KEEP                                                              # (N, 3)
        routes = np.where(hr, tr, np.maximum(lane, 0)[:, None])                          # (N, 3) each row's route
        if self.compiled and _paths is not None:
            return self._rows_compiled(routes, x, y, heading, speed, ttlc, hr, keep, moved)
        # zeros: the 3 spare slots and the poses' z, qx, qy stay 0
        ranked = np.zeros((N, 3, 3 + 7 * K))
        r = routes.reshape(-1)
        z0 = np.repeat(x + 1j * y, 3)
        s0, e0, th = self.routes.project_z(r, z0)
        s0, e0, th = s0.reshape(N, 3), e0.reshape(N, 3), th.reshape(N, 3)
        rel = np.exp(1j * (heading[:, None] - th))                     # the heading relative to the lane
        v = np.maximum(speed, 0.0)[:, None]
        D = self._lateral_time(keep, ttlc, N)
        # where the lateral motion ends: a change keeps the vehicle's offset from its lane's centre line
        # (vehicles do not drive on a map's centre lines; a change moves them by the lane spacing)
        if st.keep_offset:
            own = np.clip(e0[keep], -st.max_offset_m, st.max_offset_m)                   # one keep row each
            e_end = np.where(keep, e0, own[:, None])
        else:
            e_end = np.zeros((N, 3))
        # a vehicle that changed lanes during the window settles on its new lane's centre line (its offset
        # now is what is left of the change, not where it drives)
        e_end[moved] = 0.0
        # e(t) = e_end + (e0 - e_end) h00(u) + D e0' h10(u) as a cubic in u (Horner): e0 + u (g1 + u (g2 + u g3))
        de = e0 - e_end
        g1 = D * v * rel.imag                                                            # D x the lateral speed
        g2 = -3.0 * de - 2.0 * g1
        g3 = 2.0 * de + g1
        t = st.step_s * np.arange(1, K + 1)
        u = np.minimum(t / D[..., None], 1.0)                                            # (N, 3, K)
        e = e0[..., None] + u * (g1[..., None] + u * (g2[..., None] + u * g3[..., None]))
        sl = s0[..., None] + (v * rel.real)[..., None] * t
        c, nrm = self.routes.point(r, sl.reshape(3 * N, K))
        q = c + nrm * e.reshape(3 * N, K)
        step = np.empty_like(q)
        step[:, 0] = q[:, 0] - z0
        np.subtract(q[:, 1:], q[:, :-1], out=step[:, 1:])
        # the yaw is the direction of the step from the previous pose (the lane's where the vehicle stands
        # still); its quaternion (0, 0, sin(yaw / 2), cos(yaw / 2)) from the half-angle vector
        # step / |step| + 1, which points along step + |step|
        n = np.abs(step)
        h = step + n
        still = n <= 1e-3
        if still.any():
            h[still] = 1.0 - 1j * nrm[still]                                             # direction + 1
        m = np.abs(h)
        back = m <= 1e-9                                                                  # yaw = pi
        inv = 1.0 / np.where(back, 1.0, m)
        out = ranked[:, :, 3:].reshape(3 * N, K, 7)
        out[:, :, 0] = q.real
        out[:, :, 1] = q.imag
        np.multiply(h.imag, inv, out=out[:, :, 5])
        np.multiply(h.real, inv, out=out[:, :, 6])
        if back.any():
            out[:, :, 5][back] = 1.0
            out[:, :, 6][back] = 0.0
        blank = ~hr.reshape(-1)
        if blank.any():
            out[blank] = 0.0
            out[blank, :, 6] = 1.0
        return ranked
