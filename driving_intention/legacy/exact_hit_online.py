"""The previous live cycle (exact-hit windows; driving_intention/online.py up to commit 5ce40d3), kept
only as the side-by-side baseline of `driving-intention bench` (node_cycle: "previous code path").
The node does not use it: a window step counted only when an observation lay within
time_tolerance_s of it, and stamps were ordered per message (issue 16: it went silent on other
rates, jitter and asynchronous V2V). Its input checks and answers are those of that version.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import asdict, dataclass, field

import numpy as np

from ..features import RegionParams, Snapshot, compute_rows
from ..lanes import LaneMap
from ..models.model import IntentionModel
from ..models.scorer import Scorer
from ..online.config import ConfigError
from ..online.validation import Batch, vehicle_reasons
from ..resample import TIME_EPS

# status codes (same values as driving_intention_msgs/VehicleIntention)
STATUS_OK, STATUS_INSUFFICIENT_HISTORY, STATUS_OFF_MAP, STATUS_INVALID_INPUT = 0, 1, 2, 3
LEFT, RIGHT, KEEP, UNKNOWN = 0, 1, 2, 255


@dataclass
class OnlineConfig:
    step_s: float = 0.5
    window_steps: int = 9
    smooth_s: float = 0.5
    stale_s: float = 2.0
    min_observed_steps: int = 9
    time_tolerance_s: float = 0.01
    row_spacing_s: float = 0.05
    hysteresis: float = 0.0
    log_prior: list | None = None           # added to the decision's class log-odds (None = as trained)
    max_vehicles: int = 2000
    max_abs_coordinate_m: float = 1e7
    max_speed_mps: float = 90.0
    max_dimension_m: float = 40.0
    reset_backward_s: float = 1.0
    max_forward_jump_s: float = 30.0
    confirm_jump_messages: int = 3
    region: dict = field(default_factory=dict)

    def validate(self, model: IntentionModel | None = None) -> "OnlineConfig":
        def need(c, msg):
            if not c:
                raise ConfigError(msg)
        for k in ("step_s", "smooth_s", "stale_s", "time_tolerance_s", "row_spacing_s", "max_abs_coordinate_m",
                  "max_speed_mps", "max_dimension_m", "reset_backward_s", "max_forward_jump_s"):
            v = getattr(self, k)
            need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0,
                 f"{k} must be a non-negative number, got {v!r}")
        need(self.step_s > 0, "step_s must be positive")
        need(self.stale_s > 0, "stale_s must be positive")
        for k in ("window_steps", "min_observed_steps", "max_vehicles", "confirm_jump_messages"):
            v = getattr(self, k)
            need(isinstance(v, int) and not isinstance(v, bool) and v >= 1, f"{k} must be a positive integer, got {v!r}")
        need(self.min_observed_steps <= self.window_steps,
             f"min_observed_steps ({self.min_observed_steps}) cannot exceed window_steps ({self.window_steps})")
        need(self.time_tolerance_s < self.step_s / 2, "time_tolerance_s must be below half a step")
        need(0 <= self.hysteresis < 1, f"hysteresis must be in [0, 1), got {self.hysteresis!r}")
        if self.log_prior is not None:
            lp = self.log_prior
            need(isinstance(lp, (list, tuple)) and len(lp) == 3
                 and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in lp),
                 f"log_prior must be three finite numbers (left, right, keep) or empty, got {lp!r}")
        if model is not None:
            trained = model.meta.get("settings", {})
            if trained:
                for k in ("smooth_s",):
                    if k in trained and abs(float(trained[k]) - getattr(self, k)) > 1e-9:
                        raise ConfigError(f"{k} = {getattr(self, k)} differs from the model's training ({trained[k]})")
            if abs(self.step_s - 0.5) > 1e-9 or self.window_steps != 9:
                # the models are trained on 9 x 0.5 s windows (EVALUATION.md)
                raise ConfigError("the bundled models are trained on window_steps = 9 of step_s = 0.5")
        try:
            RegionParams(**self.region).validate()
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"region: {exc}") from None
        return self

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Answer:
    """The prediction cycle's result for one message (arrays aligned with ``ids``)."""

    stamp: float
    ids: list
    status: np.ndarray
    reason: list
    intention: np.ndarray
    prob: np.ndarray
    loglik: np.ndarray
    steps_observed: np.ndarray
    steps_interpolated: np.ndarray
    lane_id: list
    accepted: bool = True
    message_reason: str = ""
    rejected: Counter = field(default_factory=Counter)
    message_cause: str = ""          # a fixed key for message_reason (counting, logging once per cause)
    notices: Counter = field(default_factory=Counter)   # events that are not rejections (history restarts)


class VehicleTable:
    """Fixed-size per-vehicle histories in arrays indexed by slot."""

    def __init__(self, n_feat: int, C: int, Q: int, raw_len: int, row_len: int, capacity: int = 64):
        self.n_feat, self.C, self.Q = n_feat, C, Q
        self.raw_len, self.row_len = raw_len, row_len
        self.slot: dict[str, int] = {}
        self.free: list[int] = []
        self.cap = 0
        self._alloc(capacity)

    def _alloc(self, cap: int) -> None:
        old = self.cap
        def grow(a, shape, fill):
            b = np.full((cap,) + shape, fill, dtype=a.dtype if a is not None else np.float64)
            if a is not None:
                b[:old] = a
            return b
        g = lambda name, shape, fill=np.nan: setattr(self, name, grow(getattr(self, name, None), shape, fill))  # noqa: E731
        g("raw_t", (self.raw_len,), -np.inf)
        g("raw", (self.raw_len, 5))              # x, y, cos h, sin h, speed
        g("raw_n", (), 0.0)
        g("row_t", (self.row_len,), -np.inf)
        g("rows", (self.row_len, self.n_feat))
        g("logb", (self.row_len, self.C, self.Q))
        g("row_lane", (self.row_len,), -1.0)
        g("row_ptr", (), 0.0)
        g("last_t", (), -np.inf)
        g("last_xy", (2,))
        g("prev_int", (), float(UNKNOWN))
        self.free.extend(range(cap - 1, old - 1, -1))
        self.cap = cap

    def slots_for(self, ids: list) -> np.ndarray:
        out = np.empty(len(ids), dtype=np.int64)
        for i, vid in enumerate(ids):
            s = self.slot.get(vid)
            if s is None:
                if not self.free:
                    self._alloc(self.cap * 2)
                s = self.free.pop()
                self.slot[vid] = s
                self.clear(np.array([s]))
            out[i] = s
        return out

    def clear(self, slots: np.ndarray) -> None:
        self.raw_t[slots] = -np.inf
        self.raw_n[slots] = 0
        self.row_t[slots] = -np.inf
        self.row_ptr[slots] = 0
        self.last_t[slots] = -np.inf
        self.prev_int[slots] = UNKNOWN

    def drop(self, ids: list) -> None:
        for vid in ids:
            s = self.slot.pop(vid)
            self.clear(np.array([s]))
            self.free.append(s)

    def reset(self) -> None:
        self.drop(list(self.slot))

    def __len__(self) -> int:
        return len(self.slot)


class OnlinePredictor:
    def __init__(self, model: IntentionModel, lane_map: LaneMap, config: OnlineConfig | None = None):
        self.lane_map = lane_map
        self.cfg = (config or OnlineConfig()).validate(model)
        self.model = model
        # class log-prior shift: p(c) <- p(c) exp(s_c) / sum; works the same for every decision
        # (bayes: a change of the priors; logistic: a shift of the intercepts)
        self._prior_weight = None
        if self.cfg.log_prior is not None and any(float(v) != 0.0 for v in self.cfg.log_prior):
            s = np.asarray(self.cfg.log_prior, dtype=np.float64)
            self._prior_weight = np.exp(s - s.max())
        self.region = RegionParams(**(self.cfg.region or model.meta.get("settings", {}).get("region") or {}))
        self.scorer = Scorer(model)
        from ..models.decision import context_columns
        self._context = bool(context_columns(model))
        from ..features import columns
        self.n_feat = len(columns(model.feature_set))
        span = (self.cfg.window_steps - 1) * self.cfg.step_s + self.cfg.step_s
        row_len = int(math.ceil(span / max(self.cfg.row_spacing_s, 1e-3))) + 2
        self.table = VehicleTable(self.n_feat, self.scorer.C, self.scorer.Q, raw_len=32, row_len=row_len)
        self.last_stamp = -np.inf
        self._pending_jump: list[float] = []
        self.counters = Counter()
        self.rejections = Counter()
        self._notices = Counter()
        self.over_limit_reason = f"beyond max_vehicles = {self.cfg.max_vehicles} vehicles in one message"

    # ------------------------------------------------------------------ public
    def update(self, stamp: float, batch: Batch) -> Answer:
        cfg = self.cfg
        self._check_batch(batch)
        self.counters["messages"] += 1
        self._notices = Counter()
        ok, reason = self._check_stamp(stamp)
        if not ok:
            self.rejections[reason] += 1
            return self._reject_message(stamp, batch, reason)
        n = len(batch)
        self.last_stamp = stamp
        valid, reasons = self._validate(batch)
        if int(valid.sum()) > cfg.max_vehicles:
            self._limit(batch, valid, reasons)
        for r in reasons:
            if r:
                self.rejections[r] += 1
        ids = batch.ids
        acc = np.flatnonzero(valid)
        status = np.full(n, STATUS_INVALID_INPUT, dtype=np.int64)
        out_prob = np.full((n, 3), np.nan)
        out_ll = np.full((n, 3), np.nan)
        obs = np.zeros(n, dtype=np.int64)
        interp = np.zeros(n, dtype=np.int64)
        intention = np.full(n, UNKNOWN, dtype=np.int64)
        lane_ids = [""] * n
        if acc.size:
            acc_ids = [ids[i] for i in acc]
            slots = self.table.slots_for(acc_ids)
            st = self._observe(stamp, slots, batch, acc)
            rows = compute_rows(self.lane_map, st, self.model.feature_set, self.region)
            logb = self.scorer.log_emissions(rows.values)
            self._store_rows(stamp, slots, rows.values, logb, rows.lane)
            logb_w, present, n_obs, n_int, first_lane, rows_w = self._window_logb(stamp, slots)
            lane = rows.lane
            on_map = lane >= 0
            # a change to a side is possible if the lane at the end or at the start of the window has a
            # neighbour there (the same rule as samples.py); nothing is masked off the map
            lm = self.lane_map
            fl_ok = first_lane >= 0
            hl = ~on_map | lm.has_left[np.maximum(lane, 0)] | (fl_ok & lm.has_left[np.maximum(first_lane, 0)])
            hr = ~on_map | lm.has_right[np.maximum(lane, 0)] | (fl_ok & lm.has_right[np.maximum(first_lane, 0)])
            ll, prob, _ = self.scorer.decide_logb(logb_w, present, hl, hr, rows=rows_w)
            if self._prior_weight is not None:
                prob = prob * self._prior_weight[None, :]
                with np.errstate(invalid="ignore", divide="ignore"):
                    prob = prob / prob.sum(axis=1, keepdims=True)
            enough = n_obs >= cfg.min_observed_steps
            good = enough & on_map & np.all(np.isfinite(prob), axis=1)
            st_acc = np.where(~on_map, STATUS_OFF_MAP,
                              np.where(~enough, STATUS_INSUFFICIENT_HISTORY,
                                       np.where(good, STATUS_OK, STATUS_INSUFFICIENT_HISTORY)))
            best = self._intention(slots, prob, good)
            status[acc] = st_acc
            out_prob[acc[good]] = prob[good]
            out_ll[acc[good]] = ll[good]
            intention[acc[good]] = best[good]
            obs[acc] = n_obs
            interp[acc] = n_int
            for j, i in enumerate(acc):
                lane_ids[i] = self.lane_map.lanes[lane[j]].lane_id if lane[j] >= 0 else ""
            self.counters["predictions"] += int(good.sum())
            self.counters["not_ready"] += int((st_acc == STATUS_INSUFFICIENT_HISTORY).sum())
            self.counters["off_map"] += int((st_acc == STATUS_OFF_MAP).sum())
        reason_list = []
        for i in range(n):
            if status[i] == STATUS_INVALID_INPUT:
                reason_list.append(reasons[i])
            elif status[i] == STATUS_OFF_MAP:
                reason_list.append("not on any lane of the lane map")
            elif status[i] == STATUS_INSUFFICIENT_HISTORY:
                reason_list.append(f"{obs[i]} of {cfg.window_steps} window steps observed "
                                   f"(min_observed_steps = {cfg.min_observed_steps})")
            else:
                reason_list.append("")
        self._evict(stamp)
        return Answer(stamp, list(ids), status, reason_list, intention, out_prob, out_ll, obs, interp, lane_ids,
                      rejected=Counter(r for r in reasons if r), notices=self._notices)

    def reject(self, stamp: float, batch: Batch, reason: str, cause: str) -> Answer:
        """Answer a message that the caller refuses as a whole (e.g. in the wrong frame): every vehicle
        gets STATUS_INVALID_INPUT with ``reason``; counted once under ``cause``."""
        self.counters["messages"] += 1
        self.rejections[cause] += 1
        return self._reject_message(stamp, batch, reason, cause)

    def restart(self) -> None:
        """Forget every vehicle's history (after an internal error, the state is not trusted)."""
        self.table.reset()
        self._pending_jump.clear()
        self.last_stamp = -np.inf
        self.counters["restarts"] += 1

    def set_lane_map(self, lane_map: LaneMap) -> None:
        """Use another lane map from now on; every window restarts (lane ids change meaning)."""
        self.lane_map = lane_map
        self.table.reset()
        self.counters["lane_map_changes"] += 1

    @property
    def tracked(self) -> int:
        return len(self.table)

    # ------------------------------------------------------------------ stamps
    def _check_stamp(self, stamp: float) -> tuple[bool, str]:
        cfg = self.cfg
        if not (isinstance(stamp, (int, float, np.floating, np.integer)) and not isinstance(stamp, bool)
                and math.isfinite(stamp)):
            return False, "non-finite stamp"
        if stamp == 0:
            return False, "stamp of zero (unset header stamp)"
        if stamp < 0:
            return False, "negative stamp"
        last = self.last_stamp
        if not math.isfinite(last):
            return True, ""
        jump = (stamp < last - cfg.reset_backward_s) or (stamp > last + cfg.max_forward_jump_s)
        if jump:
            p = self._pending_jump
            if p and (stamp <= p[-1] or stamp - p[-1] > cfg.max_forward_jump_s):
                p.clear()
            p.append(stamp)
            if len(p) >= cfg.confirm_jump_messages:
                p.clear()
                self.table.reset()
                self.counters["time_resets"] += 1
                self.last_stamp = -np.inf
                return True, ""
            return False, ("stamp jumped backwards" if stamp < last else "stamp jumped far into the future")
        self._pending_jump.clear()
        if stamp == last:
            return True, ""   # a second message at the same time: vehicles already seen are duplicates
        if stamp < last:
            return False, "stamp older than the previous message (out of order)"
        return True, ""

    def _reject_message(self, stamp, batch: Batch, reason: str, cause: str | None = None) -> Answer:
        n = len(batch)
        return Answer(stamp, list(batch.ids), np.full(n, STATUS_INVALID_INPUT), [reason] * n,
                      np.full(n, UNKNOWN), np.full((n, 3), np.nan), np.full((n, 3), np.nan),
                      np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), [""] * n,
                      accepted=False, message_reason=reason, rejected=Counter({reason: n}),
                      message_cause=cause or reason)

    # ------------------------------------------------------------------ validation
    @staticmethod
    def _check_batch(b: Batch) -> None:
        """A Batch whose arrays disagree in length is a programming error of the caller."""
        n = len(b.ids)
        for name in ("x", "y", "heading", "speed", "length", "width"):
            a = getattr(b, name)
            if np.ndim(a) != 1 or len(a) != n:
                raise ValueError(f"Batch.{name} has shape {np.shape(a)}, expected ({n},)")
        if b.reasons is not None and len(b.reasons) != n:
            raise ValueError(f"Batch.reasons has {len(b.reasons)} entries, expected {n}")

    def _limit(self, b: Batch, valid: np.ndarray, reasons: list) -> None:
        """Keep at most max_vehicles valid vehicles: tracked ones first, then new ones, each in message
        order; the others are rejected (their cost would make every later answer late)."""
        idx = np.flatnonzero(valid)
        known = np.fromiter((b.ids[i] in self.table.slot for i in idx), dtype=bool, count=idx.size)
        order = np.r_[idx[known], idx[~known]]
        for i in order[self.cfg.max_vehicles:]:
            valid[i] = False
            reasons[i] = self.over_limit_reason

    def _validate(self, b: Batch) -> tuple[np.ndarray, list]:
        reasons = vehicle_reasons(b, self.cfg)
        valid = np.array([r == "" for r in reasons], dtype=bool)
        # observations not newer than the vehicle's last one (duplicates within a stamp)
        if valid.any():
            idx = np.flatnonzero(valid)
            slots = np.array([self.table.slot.get(b.ids[i], -1) for i in idx])
            known = slots >= 0
            if known.any():
                lt = np.full(idx.size, -np.inf)
                lt[known] = self.table.last_t[slots[known]]
                dup = lt >= self.last_stamp
                for j in np.flatnonzero(dup):
                    reasons[idx[j]] = "duplicate observation (vehicle already seen at this stamp)"
                    valid[idx[j]] = False
        return valid, reasons

    # ------------------------------------------------------------------ history
    def _observe(self, t: float, slots: np.ndarray, b: Batch, acc: np.ndarray) -> Snapshot:
        T = self.table
        cfg = self.cfg
        x, y, h = b.x[acc], b.y[acc], b.heading[acc]
        sp = b.speed[acc].copy()
        lt = T.last_t[slots]
        dt = t - lt
        has_prev = np.isfinite(lt) & (dt > 0)
        dist = np.where(has_prev, np.hypot(x - T.last_xy[slots, 0], y - T.last_xy[slots, 1]), 0.0)
        implied = np.where(has_prev, dist / np.where(has_prev, dt, 1.0), 0.0)
        # a jump no vehicle can make (or a long gap): start the vehicle's history afresh
        jump = has_prev & (implied > cfg.max_speed_mps)
        gap = np.isfinite(lt) & (dt > cfg.stale_s)
        restart = jump | gap
        if jump.any():
            self.rejections["position jump (history restarted)"] += int(jump.sum())
            self._notices["position jump (history restarted)"] += int(jump.sum())
        if restart.any():
            T.clear(slots[restart])
            has_prev &= ~restart
        unknown = np.isnan(sp)
        sp[unknown & has_prev] = implied[unknown & has_prev]
        # raw ring: shift left, append at the end
        rt = T.raw_t[slots]
        raw = T.raw[slots]
        rt = np.roll(rt, -1, axis=1)
        raw = np.roll(raw, -1, axis=1)
        rt[:, -1] = t
        raw[:, -1] = np.stack([x, y, np.cos(h), np.sin(h), sp], axis=1)
        T.raw_t[slots] = rt
        T.raw[slots] = raw
        T.last_t[slots] = t
        T.last_xy[slots] = np.stack([x, y], axis=1)
        w = rt >= t - cfg.smooth_s + TIME_EPS if cfg.smooth_s > 0 else rt >= t
        cnt = w.sum(axis=1)
        wf = w[:, :, None]
        vals = np.where(wf, raw, 0.0)
        sums = vals.sum(axis=1)
        # speed: mean of the known speeds in the window (NaN when none is known yet)
        spd = raw[:, :, 4]
        spd_ok = w & np.isfinite(spd)
        sp_mean = np.where(spd_ok.sum(1) > 0, np.where(spd_ok, spd, 0.0).sum(1) / np.maximum(spd_ok.sum(1), 1), np.nan)
        # positions: mean relative to the newest one (precision with large coordinates)
        rel = np.where(wf[:, :, :1], raw[:, :, :2] - raw[:, -1:, :2], 0.0).sum(axis=1) / cnt[:, None]
        return Snapshot(x + rel[:, 0], y + rel[:, 1], np.arctan2(sums[:, 3], sums[:, 2]), sp_mean,
                        b.length[acc], b.width[acc])

    def _store_rows(self, t: float, slots: np.ndarray, rows: np.ndarray, logb: np.ndarray, lane: np.ndarray) -> None:
        T = self.table
        ptr = T.row_ptr[slots].astype(np.int64)
        L = T.row_len
        prev = T.row_t[slots, (ptr - 1) % L]
        keep = ~(t - prev < self.cfg.row_spacing_s - 1e-9)      # thin rows that come too close together
        s = slots[keep]
        p = ptr[keep] % L
        T.row_t[s, p] = t
        T.rows[s, p] = rows[keep]
        T.logb[s, p] = logb[keep]
        T.row_lane[s, p] = lane[keep]
        T.row_ptr[s] = ptr[keep] + 1

    def _window_logb(self, t: float, slots: np.ndarray):
        """Log-emissions of every vehicle's window steps: stored rows at the step times, or
        interpolated between the stored rows around them, or missing (NaN); and the window's
        feature rows alike when the decision reads context columns (else None)."""
        cfg = self.cfg
        T = self.table
        W = cfg.window_steps
        rel_steps = -(W - 1 - np.arange(W)) * cfg.step_s                             # (W,) relative to t
        N, L = slots.size, T.row_len
        # each vehicle's ring in time order (oldest first), times relative to t
        order = (T.row_ptr[slots].astype(np.int64)[:, None] + np.arange(L)[None, :]) % L
        ts = np.take_along_axis(T.row_t[slots], order, axis=1) - t                    # (N, L), -inf = empty
        span = 1e4                                                                    # keeps rows apart
        key = (np.maximum(ts, -span / 4) + (np.arange(N) * span)[:, None]).ravel()
        q = (rel_steps[None, :] + (np.arange(N) * span)[:, None])                     # (N, W)
        j = np.searchsorted(key, q.ravel(), side="left").reshape(N, W)               # first row >= step
        row0 = (np.arange(N) * L)[:, None]
        has_r = j < row0 + L
        has_l = j > row0
        jr = np.clip(j, row0, row0 + L - 1) - row0                                    # position in sorted ring
        jl = np.clip(j - 1, row0, row0 + L - 1) - row0
        tr = np.where(has_r, np.take_along_axis(ts, jr, axis=1), np.inf)
        tl = np.where(has_l, np.take_along_axis(ts, jl, axis=1), -np.inf)
        dr = tr - rel_steps[None, :]
        dl = tl - rel_steps[None, :]
        use_r = dr <= -dl
        nearest = np.where(use_r, dr, -dl)
        observed = np.isfinite(nearest) & (nearest <= cfg.time_tolerance_s)
        near = np.take_along_axis(order, np.where(use_r, jr, jl), axis=1)            # ring index
        i0 = np.take_along_axis(order, jl, axis=1)
        i1 = np.take_along_axis(order, jr, axis=1)
        interp = ~observed & np.isfinite(dl) & np.isfinite(dr) & (dr - dl <= 2 * cfg.step_s)
        sl = slots[:, None]
        logb = T.logb[sl, near]                                                       # (N, W, C, Q)
        logb[~observed] = np.nan
        if interp.any():
            a, k = np.nonzero(interp)
            s = slots[a]
            r0 = T.rows[s, i0[a, k]]
            r1 = T.rows[s, i1[a, k]]
            w = (-dl[a, k] / (dr[a, k] - dl[a, k]))[:, None]
            logb[a, k] = self.scorer.log_emissions((1 - w) * r0 + w * r1)
        present = np.all(np.isfinite(logb), axis=(2, 3))
        rows = None
        if self._context:                                    # the decision reads feature rows too
            rows = T.rows[sl, near]                                                   # (N, W, F)
            if interp.any():
                rows[a, k] = (1 - w) * r0 + w * r1
            rows[~present] = np.nan
        lanes = np.where(observed, T.row_lane[sl, near], T.row_lane[sl, i0])
        first = np.argmax(present, axis=1)
        first_lane = np.where(present.any(axis=1), lanes[np.arange(N), first], -1).astype(np.int64)
        return logb, present, (observed & present).sum(1), (interp & present).sum(1), first_lane, rows

    def _intention(self, slots, prob, good) -> np.ndarray:
        best = np.where(good, np.nanargmax(np.where(good[:, None], prob, 0.0), axis=1), UNKNOWN)
        h = self.cfg.hysteresis
        if h > 0:
            prev = self.table.prev_int[slots].astype(np.int64)
            has = good & (prev != UNKNOWN)
            pp = np.where(has, prob[np.arange(len(prob)), np.where(has, prev, 0)], 0.0)
            pb = np.where(good, prob[np.arange(len(prob)), np.where(good, best, 0)], 0.0)
            stay = has & (pb - pp < h)
            best = np.where(stay, prev, best)
        self.table.prev_int[slots] = np.where(good, best, self.table.prev_int[slots])
        return best

    def _evict(self, t: float) -> None:
        T = self.table
        if not T.slot:
            return
        ids = list(T.slot)
        lt = T.last_t[np.fromiter((T.slot[i] for i in ids), dtype=np.int64, count=len(ids))]
        stale = [ids[j] for j in np.flatnonzero(t - lt > self.cfg.stale_s)]
        if stale:
            T.drop(stale)
            self.counters["evicted"] += len(stale)
