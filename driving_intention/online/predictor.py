"""The live prediction cycle, without ROS: stamped observations in, one answer per vehicle out.

Two ways in, one cycle:

* `OnlinePredictor.update(stamp, batch)` -- one TrackedVehicleArray: its vehicles are observed
  and answered at once, one answer per message.
* `OnlinePredictor.observe(stamp, batch)` + `OnlinePredictor.cycle(t)` -- per-vehicle input
  (V2V Odometry): every message is observed when it arrives, whatever its order; the node runs a
  cycle of its own (every 1 / output_rate_hz of stamp time) that answers every tracked vehicle
  with its state interpolated to the same instant.

A cycle at time t:

1. the window ends at the grid time g nearest to t (a multiple of ``grid_s``); its steps are
   g - (T-1-k) * step_s, k = 0 ... T-1;
2. each vehicle's state at a step is resampled from its own observations (resample.py: the same
   rule as the offline windows, so any feed rate and any jitter give the windows of an exact 10 Hz
   feed of the same motion, up to interpolation error): interpolated between observations at
   most ``max_gap_s`` apart, extrapolated by at most ``max_extrapolation_s`` after the newest one,
   else the step is missing (marginalised by the scorer);
3. feature rows at a step are computed from the states of all tracked vehicles at that instant
   (surrounding vehicles compare vehicles at the same time) and kept per vehicle in a ring of grid
   rows (online/history.py), with their emission log-densities under all intention models, so
   each step is computed once (an extrapolated one again when new observations arrive);
4. one forward pass scores all vehicles under all models (models/scorer.py) and the decision gives
   probabilities; a vehicle is answered STATUS_OK when at least ``min_covered_steps`` steps, the
   newest among them, are covered;
5. the newest rows of the answered vehicles go to the input monitor (online/input_monitor.py): the
   share of answers whose input lies outside the model's training ranges, for the node's warning.

Input checks (online/validation.py) come first: a message's stamp against the feed's clock, every
vehicle's values; then order per vehicle: an observation newer than the vehicle's newest is
appended, one older by at most ``reorder_allowance_s`` is put in its place ("late observation",
counted as a notice), an older one or a repeat of a stamp is refused and counted. Refused vehicles
are answered STATUS_INVALID_INPUT with the reason. More valid vehicles than ``max_vehicles`` in a
message: the tracked ones first, then new ones in message order; the others are refused.
A vehicle unseen for ``stale_s`` (by stamps, against the newest stamp of the feed) is dropped; a
jump no vehicle can make, or a gap longer than ``stale_s``, restarts its history.

Time comes only from the stamps given to `update` / `observe` / `cycle`.
"""
from __future__ import annotations

import math
import zlib
from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

from ..estimation import map_matching
from ..estimation.noise import VAR_X, VAR_Y
from ..estimation.state import ahead
from ..features import RegionParams, Snapshot, columns, compute_rows
from ..lanes import LaneMap
from ..models.input_ranges import InputRanges
from ..models.model import IntentionModel
from ..models.scorer import Scorer
from ..predicted_paths import PathPredictor, PathSettings
from ..resample import TIME_EPS
from .config import ConfigError, OnlineConfig  # noqa: F401 (re-exported)
from .history import N_VALUES, UNKNOWN, VehicleHistory
from .input_monitor import InputMonitor
from .noise_monitor import NoiseMonitor
from .validation import MAX_STAMP_S, Batch, StampGate, reports_covariance, vehicle_reasons

# status codes (same values as driving_intention_msgs/VehicleIntention)
STATUS_OK, STATUS_INSUFFICIENT_HISTORY, STATUS_OFF_MAP, STATUS_INVALID_INPUT = 0, 1, 2, 3
LEFT, RIGHT, KEEP = 0, 1, 2

LATE = "late observation (older than the vehicle's newest; put in its place)"
TOO_LATE = "observation older than the vehicle's newest by more than reorder_allowance_s"
DUPLICATE = "duplicate observation (vehicle already seen at this stamp)"
JUMP = "position jump (history restarted)"
LATE_JUMP = "late observation implies an impossible speed"


def limit_blas_threads(n: int = 1):
    """Run the numpy BLAS on ``n`` threads (the node and its benchmark call this at start); returns
    the limiter (``.restore_original_limits()`` undoes it) or None.

    The per-cycle matrices are small (a few hundred rows): a second BLAS thread buys nothing and,
    when the cores are shared with the tracker or a publisher, its spin-waiting made the soak's
    cycle p99 2.3x slower (25-28 ms against 11-12 ms, `driving-intention soak --messages 6000`
    with and without OPENBLAS_NUM_THREADS=1 at commit 515663e, before this function existed)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:                      # scikit-learn brings threadpoolctl; without it, leave as is
        return None
    return threadpool_limits(limits=n, user_api="blas")


@dataclass
class Answer:
    """The prediction cycle's result (arrays aligned with ``ids``)."""

    stamp: float
    ids: list
    status: np.ndarray
    reason: list
    intention: np.ndarray
    prob: np.ndarray
    loglik: np.ndarray
    steps_observed: np.ndarray        # covered steps with an observation at the step time
    steps_interpolated: np.ndarray    # covered steps interpolated (or, the newest, extrapolated)
    lane_id: list
    accepted: bool = True
    message_reason: str = ""
    rejected: Counter = field(default_factory=Counter)
    message_cause: str = ""          # a fixed key for message_reason (counting, logging once per cause)
    notices: Counter = field(default_factory=Counter)   # events that are not rejections (restarts, late data)
    window_end: float = math.nan     # the grid time the windows end at
    x: np.ndarray | None = None      # position answered: the estimated state at the window end (the smoothed
    #                                  state moved on by its lag, estimation/state.py); NaN where there is none
    y: np.ndarray | None = None
    heading: np.ndarray | None = None
    ttlc: np.ndarray | None = None    # expected time to the line crossing [s]; NaN: keep most likely / no answer
    lane_index: np.ndarray | None = None   # lane (index into the lane map) at the window end; -1: none
    speed: np.ndarray | None = None   # speed at the window end (the feature v) [m/s]
    origin_lane: np.ndarray | None = None  # lane at the window's first covered step; -1: none
    paths: object | None = None       # predicted_paths.PathSet when the predictor makes paths


def _fill(ans: Answer, idx: np.ndarray, part: Answer) -> None:
    """Put the answers of a part (aligned with ``idx``) into ``ans``."""
    for name in ("status", "intention", "prob", "loglik", "steps_observed", "steps_interpolated", "x", "y", "heading",
                 "ttlc", "lane_index", "speed", "origin_lane"):
        getattr(ans, name)[idx] = getattr(part, name)
    for j, i in enumerate(idx):
        ans.reason[i] = part.reason[j]
        ans.lane_id[i] = part.lane_id[j]


class OnlinePredictor:
    def __init__(self, model: IntentionModel, lane_map: LaneMap, config: OnlineConfig | None = None):
        self.lane_map = lane_map
        self._lane_names = self._names(lane_map)
        self.cfg = (config or OnlineConfig()).validate(model)
        self.model = model
        self._prior_weight = self._prior(self.cfg)
        self.region = RegionParams(**(self.cfg.region or model.meta.get("settings", {}).get("region") or {}))
        self.scorer = Scorer(model)
        from ..models.decision import context_columns
        self._context = bool(context_columns(model))
        self._target_only = model.feature_set.startswith("target.")
        self.n_feat = len(columns(model.feature_set))
        cols = list(columns(model.feature_set))
        self._v_col = cols.index("v") if "v" in cols else None
        self._d_cols = (cols.index("d1"), cols.index("d2")) if "d1" in cols and "d2" in cols else None
        self.paths = self._path_predictor(lane_map, self.cfg)
        span_k = (self.cfg.window_steps - 1) * self.cfg.grid_per_step + 1
        self.history = VehicleHistory(self.n_feat, self.scorer.C, self.scorer.Q, history_len=self.cfg.history_len,
                                      ring=span_k + 8)
        self.gate = StampGate(self.cfg)
        self.monitor = InputMonitor(InputRanges.from_model(model), self.cfg.ood_window_s, self.cfg.ood_warn_share,
                                    self.cfg.ood_min_answers)
        self.noise_monitor = NoiseMonitor(model.meta.get("noise"), self.cfg.ood_window_s, self.cfg.ood_warn_share,
                                          self.cfg.ood_min_answers)
        self.counters = Counter()
        self.rejections = Counter()
        self._notices = Counter()
        self._pending: dict = {}          # observe(): vehicles whose latest message was refused -> reason
        self._recency: float | None = None   # update(): surrounding vehicles must be in the newest message
        self.over_limit_reason = f"beyond max_vehicles = {self.cfg.max_vehicles} vehicles in one message"

    @staticmethod
    def _names(lane_map: LaneMap) -> np.ndarray:
        """Lane ids by lane index, then "" (index -1: no lane)."""
        return np.array([ln.lane_id for ln in lane_map.lanes] + [""], dtype=object)

    @staticmethod
    def _path_predictor(lane_map: LaneMap, cfg: OnlineConfig):
        if not cfg.paths:
            return None
        return PathPredictor(lane_map, PathSettings(horizon_s=cfg.path_horizon_s, step_s=cfg.path_step_s))

    def _add_paths(self, ans: Answer, speed_fallback: np.ndarray | None = None) -> None:
        """The answered vehicles' predicted paths (ans.paths), when the predictor makes paths."""
        if self.paths is None or not len(ans.ids):
            return
        speed = ans.speed
        if speed_fallback is not None:
            speed = np.where(np.isfinite(speed), speed, speed_fallback)
        ans.paths = self.paths.predict(ans.lane_index, ans.x, ans.y, ans.heading, speed, ans.prob, ans.ttlc,
                                       ok=ans.status == STATUS_OK, origin=ans.origin_lane)

    def _mine(self, ids) -> np.ndarray | None:
        """Which of ``ids`` this predictor answers under ``vehicle_partition`` (i, n): those whose id's
        CRC-32 is i modulo n (the same in every process, unlike Python's hash); None = all."""
        i, n = self.cfg.partition
        if n == 1:
            return None
        return np.fromiter(((zlib.crc32(v.encode("utf-8", "surrogatepass")) % n == i) if isinstance(v, str) else i == 0
                            for v in ids), dtype=bool, count=len(ids))

    # settings a running predictor can change (the node's live parameters); the others shape its state
    FIXED = ("step_s", "window_steps", "smooth_s", "grid_s", "history_len", "region", "partition")

    @staticmethod
    def _prior(cfg: OnlineConfig):
        """Class log-prior shift: p(c) <- p(c) exp(s_c) / sum; works the same for every decision (bayes: a
        change of the priors; logistic: a shift of the intercepts). None = as trained."""
        if cfg.log_prior is None or all(float(v) == 0.0 for v in cfg.log_prior):
            return None
        s = np.asarray(cfg.log_prior, dtype=np.float64)
        return np.exp(s - s.max())

    def check_retune(self, config: OnlineConfig) -> OnlineConfig:
        """``config`` validated as a change of this running predictor's settings (ConfigError if a
        setting that shapes its state would change, or a value is invalid)."""
        for k in self.FIXED:
            if getattr(config, k) != getattr(self.cfg, k):
                raise ConfigError(f"{k} cannot change while the predictor runs")
        return replace(config).validate(self.model)

    def retune(self, config: OnlineConfig) -> None:
        """Apply new settings from the next cycle on (windows, vehicles and counters are kept)."""
        cfg = self.check_retune(config)
        old, self.cfg = self.cfg, cfg
        self.gate.cfg = cfg
        self._prior_weight = self._prior(cfg)
        for mon in (self.monitor, self.noise_monitor):
            mon.window_s = float(cfg.ood_window_s)
            mon.warn_share = float(cfg.ood_warn_share)
            mon.min_answers = int(cfg.ood_min_answers)
        self.over_limit_reason = f"beyond max_vehicles = {cfg.max_vehicles} vehicles in one message"
        if (cfg.paths, cfg.path_horizon_s, cfg.path_step_s) != (old.paths, old.path_horizon_s, old.path_step_s):
            self.paths = self._path_predictor(self.lane_map, cfg)

    @property
    def tracked(self) -> int:
        return len(self.history)

    @property
    def newest_stamp(self) -> float:
        return self.gate.newest

    # ------------------------------------------------------------------ public
    def update(self, stamp: float, batch: Batch) -> Answer:
        """One message of all vehicles at ``stamp`` (TrackedVehicleArray): observe and answer them."""
        mine = self._mine(batch.ids)
        if mine is not None and self._target_only:
            # a partition of a model without surrounding-vehicle features: the other vehicles are no one's
            # context here, so they are left to their own predictor (checked, counted, tracked and answered there)
            batch.check_shapes()
            batch, mine = batch.subset(np.flatnonzero(mine)), None
        took, reason = self._take_in(stamp, batch)
        if took is None:
            return self._reject_message(stamp, batch, reason)
        valid, reasons, acc_slots = took
        if mine is not None:               # a partition: every vehicle is context, only ours are answered
            acc_slots = acc_slots[mine[valid]]
            keep = np.flatnonzero(mine)
            batch = batch.subset(keep)
            valid, reasons = valid[keep], [reasons[i] for i in keep]
        n = len(batch)
        acc = np.flatnonzero(valid)
        if acc.size:
            self._recency = TIME_EPS
            try:
                part = self._answer(stamp, acc_slots)
            finally:
                self._recency = None
            if acc.size == n:            # the usual message, every vehicle accepted: the part is the answer
                ans = part               # (its reasons are those of the accepted vehicles, as below)
                ans.ids = list(batch.ids)
            else:
                ans = self._blank(stamp, batch.ids, reasons)
                _fill(ans, acc, part)
                ans.window_end = part.window_end
            miss = acc[~np.isfinite(ans.x[acc])]    # (a state at the window end is always there for a vehicle
            if miss.size:                            # observed at its stamp; in case: the observation itself)
                ans.x[miss], ans.y[miss], ans.heading[miss] = batch.x[miss], batch.y[miss], batch.heading[miss]
        else:
            ans = self._blank(stamp, batch.ids, reasons)
            ans.window_end = self._grid_time(stamp)
        assert len(ans.ids) == n
        self._add_paths(ans, batch.speed)
        self._evict()
        ans.rejected = Counter(filter(None, reasons))
        ans.notices = self._notices
        return ans

    def observe(self, stamp: float, batch: Batch) -> Answer:
        """Observations of per-vehicle input (Odometry), answered later by `cycle`. The result says what
        was refused (status STATUS_INVALID_INPUT and a reason per refused vehicle, 0 = accepted)."""
        took, reason = self._take_in(stamp, batch)
        if took is None:
            for vid in batch.ids:
                self._pending[vid] = reason
            return self._reject_message(stamp, batch, reason)
        valid, reasons, _ = took
        for i, vid in enumerate(batch.ids):
            if valid[i]:
                self._pending.pop(vid, None)
            elif isinstance(vid, str) and vid:
                self._pending[vid] = reasons[i]
        ans = self._blank(stamp, batch.ids, reasons)
        ans.status[valid] = STATUS_OK
        self._evict()
        ans.rejected = Counter(filter(None, reasons))
        ans.notices = self._notices
        return ans

    def cycle(self, t: float) -> Answer:
        """Answer every tracked vehicle at time ``t`` (per-vehicle input); vehicles whose latest message
        was refused since the last cycle are answered STATUS_INVALID_INPUT."""
        self.counters["cycles"] += 1
        self._notices = Counter()
        self._evict(t)
        ids, slots = self.history.tracked_slots()
        pend = self._pending
        self._pending = {}
        mine = self._mine(ids)
        if mine is not None:               # a partition: every vehicle is context, only ours are answered
            ids, slots = [v for v, m in zip(ids, mine) if m], slots[mine]
            pend = {v: r for (v, r), m in zip(pend.items(), self._mine(list(pend))) if m}
        keep = np.fromiter((vid not in pend for vid in ids), dtype=bool, count=len(ids))
        ids_ok = [vid for vid, k in zip(ids, keep) if k]
        part = self._answer(t, slots[keep]) if keep.any() else None
        out_ids = ids_ok + list(pend)
        ans = self._blank(t, out_ids, [""] * len(ids_ok) + [pend[v] for v in pend])
        if part is not None:
            _fill(ans, np.arange(len(ids_ok)), part)
        ans.window_end = self._grid_time(t)
        self._add_paths(ans)
        ans.notices = self._notices
        return ans

    def reject(self, stamp: float, batch: Batch, reason: str, cause: str) -> Answer:
        """Answer a message that the caller refuses as a whole (e.g. in the wrong frame): every vehicle
        gets STATUS_INVALID_INPUT with ``reason``; counted once under ``cause``. With per-vehicle input
        the next `cycle` answers its vehicles so too."""
        self.counters["messages"] += 1
        self.rejections[cause] += 1
        for vid in batch.ids:
            if isinstance(vid, str) and vid:
                self._pending[vid] = reason
        return self._reject_message(stamp, batch, reason, cause)

    def restart(self) -> None:
        """Forget every vehicle's history (after an internal error, the state is not trusted)."""
        self.history.reset()
        self.gate.reset()
        self.monitor.reset()
        self.noise_monitor.reset()
        self._pending.clear()
        self.counters["restarts"] += 1

    def set_lane_map(self, lane_map: LaneMap) -> None:
        """Use another lane map from now on; every window restarts (lane ids change meaning)."""
        self.lane_map = lane_map
        self._lane_names = self._names(lane_map)
        self.paths = self._path_predictor(lane_map, self.cfg)
        self.history.reset()
        self.counters["lane_map_changes"] += 1

    # ------------------------------------------------------------------ input
    def _take_in(self, stamp, batch: Batch):
        """A message's stamp through the gate, then its vehicles: ((accepted mask, reasons, slots), "") or
        (None, the reason the whole message is refused)."""
        batch.check_shapes()
        self.counters["messages"] += 1
        self._notices = Counter()
        ok, reason = self._gate(stamp)
        if not ok:
            self.rejections[reason] += 1
            return None, reason
        return self._accept(stamp, batch), ""

    def _gate(self, stamp) -> tuple[bool, str]:
        ok, reason, reset = self.gate.check(stamp)
        if reset:
            self.history.reset()
            self.monitor.reset()
            self.noise_monitor.reset()
            self.counters["time_resets"] += 1
        return ok, reason

    def _accept(self, stamp: float, b: Batch) -> tuple[np.ndarray, list, np.ndarray]:
        """Validate, order per vehicle, limit, and take in the observations; (accepted mask, reasons, slots
        of the accepted vehicles in message order)."""
        cfg = self.cfg
        H = self.history
        reasons = vehicle_reasons(b, cfg)
        if b.cov_notes is not None:          # covariances ignored (the vehicles are taken): counted, logged once
            for i, note in enumerate(b.cov_notes):
                if note and not reasons[i]:
                    self.counters["covariance_ignored"] += 1
                    for part in note.split("; "):
                        self._notices[part] += 1
        n = len(b)
        valid = np.array([r == "" for r in reasons], dtype=bool)
        idx = np.flatnonzero(valid)
        slots = H.known([b.ids[i] for i in idx]) if idx.size else np.zeros(0, dtype=np.int64)
        first_idx, known = idx, slots
        newest = np.where(slots >= 0, H.newest[np.maximum(slots, 0)], -np.inf)
        late = (slots >= 0) & (stamp <= newest + TIME_EPS)
        for j in np.flatnonzero(late):
            s = int(slots[j])
            i = idx[j]
            if stamp < newest[j] - cfg.reorder_allowance_s:
                reasons[i] = TOO_LATE
            elif H.has_observation_at(s, stamp):
                reasons[i] = DUPLICATE
            if reasons[i]:
                valid[i] = False
        if int(valid.sum()) > cfg.max_vehicles:
            self._limit(b, valid, reasons)
        idx = np.flatnonzero(valid)
        if idx.size == 0:
            self._count(reasons)
            return valid, reasons, np.zeros(0, dtype=np.int64)
        kn = np.full(n, -1, dtype=np.int64)     # the slots looked up above, for the vehicles still valid
        kn[first_idx] = known
        slots = kn[idx]
        new = np.flatnonzero(slots < 0)
        if new.size:
            slots[new] = H.slots_for([b.ids[i] for i in idx[new]])
        H.length[slots] = b.length[idx]
        H.width[slots] = b.width[idx]
        vals = np.full((idx.size, N_VALUES), np.nan)
        vals[:, 0], vals[:, 1], vals[:, 2], vals[:, 3], vals[:, 4] = (b.x[idx], b.y[idx], np.cos(b.heading[idx]),
                                                                      np.sin(b.heading[idx]), b.speed[idx])
        if reports_covariance(b.cov):
            vals[:, 5:] = b.cov[idx]
        in_order = ~(H.newest[slots] >= stamp - TIME_EPS)
        if in_order.any():
            self._append(stamp, slots[in_order], vals[in_order])
        for j in np.flatnonzero(~in_order):
            if not self._insert_late(int(slots[j]), stamp, vals[j]):
                reasons[idx[j]] = LATE_JUMP
                valid[idx[j]] = False
        self._count(reasons)
        return valid, reasons, slots[valid[idx]]

    def _count(self, reasons: list) -> None:
        self.rejections.update(filter(None, reasons))

    def _limit(self, b: Batch, valid: np.ndarray, reasons: list) -> None:
        """Keep at most max_vehicles valid vehicles: tracked ones first, then new ones, each in message
        order; the others are rejected (their cost would make every later answer late)."""
        idx = np.flatnonzero(valid)
        known = np.fromiter((b.ids[i] in self.history.slot for i in idx), dtype=bool, count=idx.size)
        order = np.r_[idx[known], idx[~known]]
        for i in order[self.cfg.max_vehicles:]:
            valid[i] = False
            reasons[i] = self.over_limit_reason

    def _append(self, t: float, slots: np.ndarray, vals: np.ndarray) -> None:
        cfg = self.cfg
        H = self.history
        lt = H.newest[slots]
        dt = t - lt
        has_prev = np.isfinite(lt) & (dt > 0)
        last = H.newest_values(slots)
        dist = np.where(has_prev, np.hypot(vals[:, 0] - last[:, 0], vals[:, 1] - last[:, 1]), 0.0)
        implied = np.where(has_prev, dist / np.where(has_prev, dt, 1.0), 0.0)
        # a jump no vehicle can make (or a long gap): start the vehicle's history afresh
        jump = has_prev & (implied > cfg.max_speed_mps)
        gap = np.isfinite(lt) & (dt > cfg.stale_s)
        restart = jump | gap
        if jump.any():
            self.rejections[JUMP] += int(jump.sum())
            self._notices[JUMP] += int(jump.sum())
        if restart.any():
            H.clear(slots[restart])
            has_prev &= ~restart
        unknown = np.isnan(vals[:, 4])
        fill = unknown & has_prev & (dt <= cfg.max_gap_s)
        if fill.any():
            vals = vals.copy()
            vals[fill, 4] = implied[fill]
        H.append(slots, t, vals)

    def _insert_late(self, slot: int, t: float, val: np.ndarray) -> bool:
        H = self.history
        lo, tlo, hi, thi = H.neighbours(slot, t)
        for nb, tn in ((lo, tlo), (hi, thi)):
            if nb is not None and math.isfinite(tn) and abs(t - tn) > 0:
                if math.hypot(val[0] - nb[0], val[1] - nb[1]) / abs(t - tn) > self.cfg.max_speed_mps:
                    return False
        if math.isnan(val[4]) and lo is not None and t - tlo <= self.cfg.max_gap_s:
            val = val.copy()
            val[4] = math.hypot(val[0] - lo[0], val[1] - lo[1]) / (t - tlo)
        H.insert(slot, t, val)
        self.counters["late_observations"] += 1
        self._notices[LATE] += 1
        return True

    def _evict(self, t: float | None = None) -> None:
        H = self.history
        if not H.slot:
            return
        now = self.gate.newest if t is None else max(t, self.gate.newest)
        ids, slots = H.tracked_slots()
        stale = [ids[j] for j in np.flatnonzero(now - H.newest[slots] > self.cfg.stale_s)]
        if stale:
            H.drop(stale)
            self.counters["evicted"] += len(stale)

    # ------------------------------------------------------------------ the cycle
    def _grid_k(self, t: float) -> int:
        return int(math.floor(t / self.cfg.grid_s + 0.5))

    def _grid_time(self, t: float) -> float:
        if not abs(t) < MAX_STAMP_S:            # a refused absurd stamp: no grid time (int() would overflow)
            return math.nan
        return self._grid_k(t) * self.cfg.grid_s

    def _window_k(self, t: float, n: int) -> np.ndarray:
        cfg = self.cfg
        k_end = self._grid_k(t)
        ks = k_end - (cfg.window_steps - 1 - np.arange(cfg.window_steps)) * cfg.grid_per_step
        return np.broadcast_to(ks, (n, cfg.window_steps))

    def _ensure_rows(self, slots: np.ndarray, kk: np.ndarray) -> None:
        """Compute the grid rows of (slot, grid index) pairs that are not usable from the ring."""
        H = self.history
        cfg = self.cfg
        need = ~H.cached(slots, kk)
        if not need.any():
            return
        a, w = np.nonzero(need)
        ps = slots[a]            # distinct pairs: a cycle's slots are distinct, a window's steps too
        pk = kk[a, w]
        g = pk * cfg.grid_s
        st = H.states(ps, g, cfg.smooth_s, cfg.max_gap_s, cfg.max_extrapolation_s)
        nz = H.noise(ps, g)
        m = map_matching.margin(nz.white, nz.drift, nz.reported)
        newest = H.newest[ps]
        final = (newest >= g - TIME_EPS) | (H.first[ps] > g + TIME_EPS)
        rows = np.full((ps.size, self.n_feat), np.nan)
        lane = np.full(ps.size, -1, dtype=np.int64)
        cov = np.flatnonzero(st.covered)
        if cov.size:
            if self._target_only:
                groups = [cov]
            else:
                order = cov[np.argsort(pk[cov], kind="stable")]
                groups = np.split(order, np.flatnonzero(np.diff(pk[order])) + 1)
            for grp in groups:
                r, ln = self._rows_of(ps[grp], g[grp], st, grp, m[grp], pk[grp[0]])
                rows[grp] = r
                lane[grp] = ln
            self._stick(ps, pk, cov, rows, lane, m)
        logb = np.full((ps.size, self.scorer.C, self.scorer.Q), np.nan)
        if cov.size:
            logb[cov] = self.scorer.log_emissions(rows[cov])
        H.store(ps, pk, st, rows, logb, lane, final, nz.white, nz.drift, m)

    def _stick(self, ps: np.ndarray, pk: np.ndarray, cov: np.ndarray, rows: np.ndarray, lane: np.ndarray,
               m: np.ndarray) -> None:
        """The sticky lane (estimation/map_matching.py) of the new rows ``cov``, in time order: a step's previous
        step (step_s earlier) comes from this call when it is among the new rows (a vehicle's first window),
        else from the ring."""
        cand = cov[m[cov] > 0]
        if not cand.size or self._d_cols is None:
            return
        i1, i2 = self._d_cols
        gps = self.cfg.grid_per_step
        H = self.history
        order = cand[np.argsort(pk[cand], kind="stable")]
        groups = np.split(order, np.flatnonzero(np.diff(pk[order])) + 1)
        if len(groups) > 1:        # (slot, grid index) keys of this call's rows, for the previous steps among them
            base = int(pk.min()) - gps
            span = int(pk.max()) - base + 1
            keys = ps * span + (pk - base)
            sorter = np.argsort(keys, kind="stable")
            sorted_keys = keys[sorter]
        for grp in groups:
            prev_k = pk[grp] - gps
            prev_lane, prev_width = H.previous(ps[grp], prev_k, i1, i2)
            if len(groups) > 1:
                q = ps[grp] * span + (prev_k - base)
                pos = np.minimum(np.searchsorted(sorted_keys, q), sorted_keys.size - 1)
                here = sorted_keys[pos] == q
                if here.any():
                    j = sorter[pos[here]]
                    prev_lane[here] = lane[j]
                    prev_width[here] = np.where(lane[j] >= 0, rows[j, i1] + rows[j, i2], np.nan)
            lane[grp], rows[grp, i1], rows[grp, i2] = map_matching.stick(self.lane_map, lane[grp], rows[grp, i1],
                                                                         rows[grp, i2], prev_lane, prev_width, m[grp])

    def _rows_of(self, ps: np.ndarray, g: np.ndarray, st, grp: np.ndarray, margin: np.ndarray, k: int):
        """Feature rows of the pairs ``grp`` (all at one grid time, index ``k``, unless the set is target-only),
        each vehicle placed on the lane map with its lane assignment's ``margin``."""
        H = self.history
        lengths, widths = H.length[ps], H.width[ps]
        if self._target_only:
            snap = Snapshot(st.x[grp], st.y[grp], st.heading[grp], st.speed[grp], lengths, widths, margin)
            rows = compute_rows(self.lane_map, snap, self.model.feature_set, self.region)
            return rows.values, rows.lane
        # surrounding vehicles: every tracked vehicle's state at the same instant
        cfg = self.cfg
        _, all_slots = H.tracked_slots()
        others = np.setdiff1d(all_slots, ps)
        ctx = H.states(others, np.full(others.size, g[0]), cfg.smooth_s, cfg.max_gap_s, cfg.max_extrapolation_s)
        keep = ctx.covered
        if self._recency is not None:
            # one message holds every vehicle there is: a vehicle missing from the newest one has left
            # (its state is not extrapolated into the scene); observed at or after g, it was there
            nw = H.newest[others]
            keep &= (nw >= g[0] - TIME_EPS) | (nw >= self.gate.newest - self._recency)
        o = others[keep]
        # the other vehicles' margins: their own at this grid time, where the ring holds them
        _, _, o_margin = H.noise_at(o, np.full(o.size, k, dtype=np.int64))
        snap = Snapshot(np.r_[st.x[grp], ctx.x[keep]], np.r_[st.y[grp], ctx.y[keep]],
                        np.r_[st.heading[grp], ctx.heading[keep]], np.r_[st.speed[grp], ctx.speed[keep]],
                        np.r_[lengths, H.length[o]], np.r_[widths, H.width[o]], np.r_[margin, o_margin])
        rows = compute_rows(self.lane_map, snap, self.model.feature_set, self.region)
        m = grp.size
        return rows.values[:m], rows.lane[:m]

    def _answer(self, t: float, slots: np.ndarray) -> Answer:
        """Predict the vehicles ``slots`` at time ``t`` (all tracked, observations taken in), with their states
        at the window end (the answer's x, y, heading: estimation/state.py)."""
        cfg = self.cfg
        H = self.history
        N = slots.size
        W = cfg.window_steps
        kk = np.ascontiguousarray(self._window_k(t, N))
        self._ensure_rows(slots, kk)
        cov, exact, extrap, rows_w, logb_w, lane_w, fin = H.gather(slots, kk)
        present = cov & fin
        n_cov = present.sum(1)
        n_exact = (present & exact).sum(1)
        newest_ok = present[:, -1]
        # the lane now: at the newest covered step (off the map a step is covered but has no emissions)
        last = W - 1 - np.argmax(cov[:, ::-1], axis=1)
        any_c = cov.any(axis=1)
        any_p = present.any(axis=1)
        row0 = np.arange(N) * W                        # flat places of the windows' steps in lane_w
        lane_f = lane_w.reshape(-1)
        lane = np.where(any_c, lane_f.take(row0 + last), -1)
        first = np.argmax(present, axis=1)
        first_lane = np.where(any_p, lane_f.take(row0 + first), -1).astype(np.int64)
        on_map = lane >= 0
        lm = self.lane_map
        fl_ok = first_lane >= 0
        # a change to a side is possible if the lane at the end or at the start of the window has a
        # neighbour there (the same rule as samples.py); nothing is masked off the map
        hl = ~on_map | lm.has_left[np.maximum(lane, 0)] | (fl_ok & lm.has_left[np.maximum(first_lane, 0)])
        hr = ~on_map | lm.has_right[np.maximum(lane, 0)] | (fl_ok & lm.has_right[np.maximum(first_lane, 0)])
        enough = (n_cov >= cfg.min_covered_steps) & newest_ok
        score = enough & on_map
        read = None                                    # the decision read its context (v) for these
        every = N > 0 and bool(score.all())            # (then no copies of the windows' arrays)
        if every or score.any():
            sel = slice(None) if every else score
            rows_s = None
            if self._context:
                rows_s = rows_w[sel].copy()
                rows_s[~present[sel]] = np.nan
            ex: dict = {}
            d_ll, d_prob, _ = self.scorer.decide_logb(logb_w[sel], present[sel], hl[sel], hr[sel],
                                                      rows=rows_s, extra=ex, finite=True)
            read = ex.get("context_read")
        if every:                                      # the decision's arrays are the answer's
            ll, prob, ttlc = d_ll, d_prob, np.asarray(ex["ttlc"], dtype=np.float64)
        else:
            ll = np.full((N, 3), np.nan)
            prob = np.full((N, 3), np.nan)
            ttlc = np.full(N, np.nan)
            if score.any():
                ll[sel], prob[sel], ttlc[sel] = d_ll, d_prob, ex["ttlc"]
                if read is not None:
                    read_all = np.zeros(N, dtype=bool)
                    read_all[sel] = read
                    read = read_all
        if self._prior_weight is not None:
            prob = prob * self._prior_weight[None, :]
            with np.errstate(invalid="ignore", divide="ignore"):
                prob = prob / prob.sum(axis=1, keepdims=True)
        good = score & np.all(np.isfinite(prob), axis=1)
        self.monitor.add(t, rows_w[good, -1, :])        # the newest rows of the answered vehicles
        end, white, drift = H.window_end(slots, kk[:, -1])     # the state and the noise at the window end
        if good.any():
            newest = H.newest_values(slots[good])
            self.noise_monitor.add(t, white[good], drift[good],
                                   np.isfinite(newest[:, VAR_X]) & np.isfinite(newest[:, VAR_Y]))
        status = np.where(cov[:, -1] & ~on_map, STATUS_OFF_MAP,
                          np.where(good, STATUS_OK, STATUS_INSUFFICIENT_HISTORY))
        best = self._intention(slots, prob, good)
        if not good.all():
            prob[~good] = np.nan
            ll[~good] = np.nan
            ttlc[~good] = np.nan
        reason = [""] * N
        for j in np.flatnonzero(status != STATUS_OK).tolist():
            if status[j] == STATUS_OFF_MAP:
                reason[j] = "not on any lane of the lane map"
            elif not newest_ok[j]:
                reason[j] = (f"no state at the window end (last observation more than max_extrapolation_s = "
                             f"{cfg.max_extrapolation_s:g} s before it)")
            else:
                reason[j] = f"{n_cov[j]} of {W} window steps covered (min_covered_steps = {cfg.min_covered_steps})"
        lane_ids = self._lane_names[lane].tolist()                 # lane -1: the last entry, ""
        self.counters["predictions"] += int(good.sum())
        if read is not None:            # a decision with a context range: answers decided by its fallback
            self.counters["decided_without_context"] += int((good & ~read).sum())
        self.counters["not_ready"] += int((status == STATUS_INSUFFICIENT_HISTORY).sum())
        self.counters["off_map"] += int((status == STATUS_OFF_MAP).sum())
        nan = np.full(N, np.nan)
        # the position answered (markers, the start of the predicted paths): the smoothed state at the window end
        # moved on by the smoothing's lag (estimation/state.py: a noisy position's error averaged, no lag)
        if N:
            end.x, end.y = ahead(end, cfg.smooth_s)
        else:
            end = None
        speed = rows_w[:, -1, self._v_col] if self._v_col is not None and N else nan
        return Answer(t, [None] * N, status, reason, np.where(good, best, UNKNOWN), prob, ll,
                      n_exact, n_cov - n_exact, lane_ids, window_end=float(kk[0, -1] * cfg.grid_s) if N else math.nan,
                      x=end.x if end else nan, y=end.y if end else nan, heading=end.heading if end else nan,
                      ttlc=ttlc, lane_index=np.where(on_map, lane, -1).astype(np.int64), speed=speed,
                      origin_lane=first_lane)

    def _intention(self, slots, prob, good) -> np.ndarray:
        H = self.history
        every = bool(good.all())
        # (a good row's probabilities are finite; the others answer UNKNOWN whatever argmax says)
        am = np.argmax(prob if every else np.where(good[:, None], prob, 0.0), axis=1)
        best = am if every else np.where(good, am, UNKNOWN)
        h = self.cfg.hysteresis
        if h > 0:
            prev = H.prev_int[slots].astype(np.int64)
            has = good & (prev != UNKNOWN)
            pf = prob.reshape(-1)
            row3 = np.arange(len(prob)) * 3
            pp = np.where(has, pf.take(row3 + np.where(has, prev, 0)), 0.0)
            pb = np.where(good, pf.take(row3 + am), 0.0)
            stay = has & (pb - pp < h)
            best = np.where(stay, prev, best)
        H.prev_int[slots] = np.where(good, best, H.prev_int[slots])
        return best

    # ------------------------------------------------------------------ answers
    def _blank(self, stamp: float, ids: list, reasons: list) -> Answer:
        n = len(ids)
        return Answer(stamp, list(ids), np.full(n, STATUS_INVALID_INPUT, dtype=np.int64), list(reasons),
                      np.full(n, UNKNOWN, dtype=np.int64), np.full((n, 3), np.nan), np.full((n, 3), np.nan),
                      np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64), [""] * n,
                      x=np.full(n, np.nan), y=np.full(n, np.nan), heading=np.full(n, np.nan),
                      ttlc=np.full(n, np.nan), lane_index=np.full(n, -1, dtype=np.int64), speed=np.full(n, np.nan),
                      origin_lane=np.full(n, -1, dtype=np.int64))

    def _reject_message(self, stamp, batch: Batch, reason: str, cause: str | None = None) -> Answer:
        ans = self._blank(stamp, batch.ids, [reason] * len(batch))
        ans.accepted = False
        ans.message_reason = reason
        ans.rejected = Counter({reason: len(batch)})
        ans.message_cause = cause or reason
        ans.window_end = self._grid_time(stamp) if isinstance(stamp, (int, float)) and math.isfinite(stamp) else math.nan
        return ans
