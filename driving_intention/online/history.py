"""Per-vehicle history of the live cycle, in arrays indexed by slot (no per-vehicle objects).

Two stores per vehicle:

* **observations** -- its last ``history_len`` stamped observations (x, y, cos/sin of the heading,
  speed, and the variances its message reported: var_x, cov_xy, var_y, var_yaw, var_speed, NaN where
  none), sorted by stamp, newest last. In-order observations are appended for all vehicles of a
  cycle at once; an observation older than the vehicle's newest (asynchronous V2V, a late array)
  is put in its place when it is at most ``reorder_allowance_s`` older and not a duplicate, else
  refused (`OnlinePredictor` counts why). States at any time come from resample.states_at, the
  rule the offline windows use; noise estimates from estimation/noise.py.
* **grid rows** -- a ring of the feature rows, emission log-densities, lanes and noise estimates of the vehicle
  at grid times (multiples of ``grid_s``), so a window step is computed once, not in every cycle.
  An entry is *final* when it was computed with an observation at or after its time (its state
  was interpolated, not extrapolated) or with a gap on both sides; a provisional entry (the
  newest step, extrapolated) is computed again when the vehicle has new observations.
"""
from __future__ import annotations

import numpy as np

from ..estimation import noise as noise_estimate
from ..resample import SUB_DT, TIME_EPS, States, n_sub_steps, states_at

EMPTY_K = np.iinfo(np.int64).min
UNKNOWN = 255
N_VALUES = noise_estimate.N_VALUES      # an observation's values (x, y, cos, sin, speed, five variances)


def _padded(vals: np.ndarray) -> np.ndarray:
    """Observation values (n, V <= N_VALUES) with the missing ones (the reported variances) NaN."""
    vals = np.asarray(vals, dtype=np.float64)
    if vals.shape[-1] == N_VALUES:
        return vals
    out = np.full(vals.shape[:-1] + (N_VALUES,), np.nan)
    out[..., :vals.shape[-1]] = vals
    return out


class VehicleHistory:
    def __init__(self, n_feat: int, C: int, Q: int, history_len: int = 64, ring: int = 48, capacity: int = 64):
        self.n_feat, self.C, self.Q = n_feat, C, Q
        self.K, self.R = history_len, ring
        self.slot: dict[str, int] = {}
        self.free: list[int] = []
        self.cap = 0
        self._alloc(capacity)

    # ------------------------------------------------------------------ slots
    def _alloc(self, cap: int) -> None:
        old = self.cap

        def g(name, shape, fill, dtype=np.float64):
            a = getattr(self, name, None)
            b = np.full((cap,) + shape, fill, dtype=dtype)
            if a is not None:
                b[:old] = a
            setattr(self, name, b)
        K, R = self.K, self.R
        # observations in a buffer twice as long: the vehicle's K newest are at head .. head + K - 1, an
        # append moves head on by one and writes one place; every K appends the K are moved back to 0
        g("obs_t", (2 * K,), -np.inf)
        g("obs_v", (2 * K, N_VALUES), np.nan)
        g("head", (), 0, np.int64)
        g("newest", (), -np.inf)
        g("first", (), np.inf)
        g("ck", (R,), EMPTY_K, np.int64)          # grid index held by each ring place
        g("cfinal", (R,), False, bool)
        g("csrc", (R,), -np.inf)                   # the vehicle's newest stamp when the entry was computed
        g("ccov", (R,), False, bool)
        g("cexact", (R,), False, bool)
        g("cextrap", (R,), False, bool)
        g("crows", (R, self.n_feat), np.nan)
        g("clogb", (R, self.C, self.Q), np.nan)
        g("cfin", (R,), False, bool)              # all of the entry's emissions finite
        g("clane", (R,), -1, np.int64)
        g("cwhite", (R,), np.nan)                 # noise estimates at the entry's time (estimation/noise.py)
        g("cdrift", (R,), np.nan)
        g("cmargin", (R,), 0.0)                   # the lane assignment's margin (estimation/map_matching.py)
        g("cstate", (R, 4), np.nan)               # the smoothed state there: x, y, heading, speed
        g("prev_int", (), UNKNOWN, np.int64)
        g("length", (), 4.5)
        g("width", (), 1.8)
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

    def known(self, ids: list) -> np.ndarray:
        """Slot of each id, -1 for vehicles not tracked."""
        return np.fromiter((self.slot.get(v, -1) for v in ids), dtype=np.int64, count=len(ids))

    def clear(self, slots: np.ndarray) -> None:
        self.obs_t[slots] = -np.inf
        self.obs_v[slots] = np.nan
        self.head[slots] = 0
        self.newest[slots] = -np.inf
        self.first[slots] = np.inf
        self.ck[slots] = EMPTY_K
        self.cfinal[slots] = False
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

    def tracked_slots(self) -> tuple[list, np.ndarray]:
        ids = list(self.slot)
        return ids, np.fromiter((self.slot[i] for i in ids), dtype=np.int64, count=len(ids))

    # ------------------------------------------------------------------ observations
    def window(self, slots: np.ndarray, last: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The observations (times (n, L), values (n, L, 5)) of vehicles ``slots``, oldest first: all K,
        or the ``last`` L."""
        K = self.K
        L = K if last is None else min(int(last), K)
        f = (slots * (2 * K) + self.head[slots])[:, None] + np.arange(K - L, K)   # flat places in (cap, 2K)
        return self.obs_t.reshape(-1).take(f), self.obs_v.reshape(-1, self.obs_v.shape[-1]).take(f, axis=0)

    def times(self, slot: int) -> np.ndarray:
        """One vehicle's K observation times, oldest first (a view)."""
        h = int(self.head[slot])
        return self.obs_t[slot, h:h + self.K]

    def values(self, slot: int) -> np.ndarray:
        h = int(self.head[slot])
        return self.obs_v[slot, h:h + self.K]

    def newest_values(self, slots: np.ndarray) -> np.ndarray:
        """(n, N_VALUES) each vehicle's newest observation."""
        return self.obs_v[slots, self.head[slots] + self.K - 1]

    def append(self, slots: np.ndarray, t: float, vals: np.ndarray) -> None:
        """Observations at stamp ``t`` newer than each vehicle's newest (one per slot, vals (n, V): the first V
        of the N_VALUES values, the others not reported)."""
        if slots.size == 0:
            return
        vals = _padded(vals)
        K = self.K
        h = self.head[slots]
        full = h >= K
        if full.any():                              # back to the buffer's start (every K appends)
            fs = slots[full]
            self.obs_t[fs, :K] = self.obs_t[fs, K:]
            self.obs_v[fs, :K] = self.obs_v[fs, K:]
            self.obs_t[fs, K:] = -np.inf
            self.obs_v[fs, K:] = np.nan
            h = np.where(full, 0, h)
        h = h + 1
        self.obs_t[slots, h + K - 1] = t
        self.obs_v[slots, h + K - 1] = vals
        self.head[slots] = h
        self.newest[slots] = t
        self.first[slots] = np.minimum(self.first[slots], t)

    def insert(self, slot: int, t: float, val: np.ndarray) -> None:
        """One observation older than the vehicle's newest, put in its place (the oldest falls out)."""
        val = _padded(np.asarray(val)[None, :])[0]
        ot = self.times(slot)                      # views: written in place
        ov = self.values(slot)
        pos = int(np.searchsorted(ot, t))          # ot[pos - 1] < t < ot[pos]
        if pos == 0:
            return                                 # older than everything kept
        ot[:pos - 1] = ot[1:pos].copy()
        ov[:pos - 1] = ov[1:pos].copy()
        ot[pos - 1] = t
        ov[pos - 1] = val
        self.first[slot] = min(self.first[slot], t)

    def has_observation_at(self, slot: int, t: float) -> bool:
        return bool(np.any(np.abs(self.times(slot) - t) <= TIME_EPS))

    def neighbours(self, slot: int, t: float) -> tuple[np.ndarray | None, float, np.ndarray | None, float]:
        """The vehicle's observations just before and after ``t`` (value, stamp), None where there is none."""
        ot = self.times(slot)
        ov = self.values(slot)
        pos = int(np.searchsorted(ot, t))
        lo = (ov[pos - 1].copy(), float(ot[pos - 1])) if pos > 0 and np.isfinite(ot[pos - 1]) else (None, -np.inf)
        hi = (ov[pos].copy(), float(ot[pos])) if pos < self.K else (None, np.inf)
        return lo[0], lo[1], hi[0], hi[1]

    def states(self, slots: np.ndarray, q: np.ndarray, smooth_s: float, max_gap_s: float,
               max_extrapolation_s: float) -> States:
        """Smoothed states of vehicles ``slots`` at times ``q`` (one each; resample.states_at).

        Only the newest observations the queries can reach go to states_at: per vehicle those after its
        earliest smoothing sub-time and the last one at or before it (the same result; the older ones
        are never read, and a full history is 5 x history_len values per vehicle)."""
        if slots.size == 0:
            ot, ov = self.window(slots)
            return states_at(ot, ov, q, smooth_s, max_gap_s, max_extrapolation_s)
        q = np.asarray(q, dtype=np.float64)
        earliest = q - SUB_DT * (n_sub_steps(smooth_s) - 1)
        # (the times of the buffer's other half are older than the window or -inf: not after earliest)
        after = (self.obs_t[slots] > earliest[:, None] + TIME_EPS).sum(axis=1)
        ot, ov = self.window(slots, int(after.max()) + 1)
        return states_at(ot, ov, q, smooth_s, max_gap_s, max_extrapolation_s)

    def noise(self, slots: np.ndarray, q: np.ndarray) -> noise_estimate.Noise:
        """Noise estimates of vehicles ``slots`` at times ``q`` (estimation.noise: the observations of the last
        SPAN_S seconds, at most MAX_OBS of them, as the offline windows read them)."""
        q = np.asarray(q, dtype=np.float64)
        got = noise_estimate.estimate_history(self.obs_t, self.obs_v, self.head, slots, q, self.K)
        if got is not None:                    # compiled: read in place, no copy of the windows
            return got
        after = (self.obs_t[slots] > q[:, None] + TIME_EPS).sum(axis=1) if slots.size else np.zeros(0, np.int64)
        ot, ov = self.window(slots, min(self.K, int(after.max(initial=0)) + noise_estimate.MAX_OBS))
        return noise_estimate.estimate(ot, ov, q)

    # ------------------------------------------------------------------ grid rows
    def _ring_places(self, slots: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Flat places in the ring arrays (cap * R, ...) of grid indices k of vehicles ``slots``."""
        return slots * self.R + k % self.R

    def _ring_taker(self, slots: np.ndarray, k: np.ndarray):
        """A function taking the entries (N, W, ...) of grid indices k (N, W) of vehicles ``slots`` from a
        ring array (cap, R, ...): one ``take`` on flat ring places instead of a two-array fancy index (half
        the time)."""
        f = self._ring_places(slots[:, None], k).ravel()
        sh = k.shape

        def take(a):
            return a.reshape((-1,) + a.shape[2:]).take(f, axis=0).reshape(sh + a.shape[2:])
        return take

    def cached(self, slots: np.ndarray, k: np.ndarray) -> np.ndarray:
        """(N, W) bool: the entry of grid index k[n, w] of vehicle slots[n] can be used as it is."""
        take = self._ring_taker(slots, k)
        return (take(self.ck) == k) & (take(self.cfinal) | (take(self.csrc) == self.newest[slots][:, None]))

    def store(self, slots: np.ndarray, k: np.ndarray, st: States, rows: np.ndarray, logb: np.ndarray,
              lane: np.ndarray, final: np.ndarray, white: np.ndarray, drift: np.ndarray, margin: np.ndarray) -> None:
        f = self._ring_places(slots, k)               # one index array per write

        def put(a, v):
            a.reshape((-1,) + a.shape[2:])[f] = v
        put(self.ck, k)
        put(self.cfinal, final)
        put(self.csrc, self.newest[slots])
        put(self.ccov, st.covered)
        put(self.cexact, st.exact)
        put(self.cextrap, st.extrapolated)
        put(self.crows, rows)
        put(self.clogb, logb)
        put(self.cfin, np.isfinite(logb.reshape(len(logb), -1).sum(axis=1)))   # finite sum: all finite
        put(self.clane, lane)
        put(self.cwhite, white)
        put(self.cdrift, drift)
        put(self.cmargin, margin)
        put(self.cstate, np.stack([st.x, st.y, st.heading, st.speed], axis=1))

    def previous(self, slots: np.ndarray, k: np.ndarray, d1: int, d2: int) -> tuple[np.ndarray, np.ndarray]:
        """The lane and lane width (d1 + d2 of the feature row; columns ``d1``, ``d2``) of the ring entries of
        grid indices k (n,) of vehicles ``slots``: -1 / NaN where the ring does not hold a covered entry there."""
        f = self._ring_places(slots, k)
        held = (self.ck.reshape(-1)[f] == k) & self.ccov.reshape(-1)[f]
        rows = self.crows.reshape(-1, self.n_feat)[f]
        lane = np.where(held, self.clane.reshape(-1)[f], -1)
        return lane, np.where(held & (lane >= 0), rows[:, d1] + rows[:, d2], np.nan)

    def window_end(self, slots: np.ndarray, k: np.ndarray) -> tuple[States, np.ndarray, np.ndarray]:
        """(smoothed states, white, drift) of the ring entries of grid indices k (n,) of vehicles ``slots`` -- the
        windows' newest steps: covered where the ring holds a covered entry there, NaN elsewhere."""
        f = self._ring_places(slots, k)
        held = (self.ck.reshape(-1)[f] == k) & self.ccov.reshape(-1)[f]
        a = self.cstate.reshape(-1, 4)[f]
        a[~held] = np.nan
        no = np.zeros(held.size, dtype=bool)
        return (States(a[:, 0], a[:, 1], a[:, 2], a[:, 3], held, no, no), self.cwhite.reshape(-1)[f],
                self.cdrift.reshape(-1)[f])

    def noise_at(self, slots: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(white, drift, margin) of the ring entries of grid indices k (n,) of vehicles ``slots``: NaN, NaN, 0
        where the ring does not hold one there."""
        f = self._ring_places(slots, k)
        held = self.ck.reshape(-1)[f] == k
        return (np.where(held, self.cwhite.reshape(-1)[f], np.nan), np.where(held, self.cdrift.reshape(-1)[f], np.nan),
                np.where(held, self.cmargin.reshape(-1)[f], 0.0))

    def gather(self, slots: np.ndarray, k: np.ndarray):
        """The window entries (N, W, ...) of grid indices k (N, W): covered, exact, extrapolated, feature
        rows, emissions, lane, emissions all finite."""
        take = self._ring_taker(slots, k)
        return (take(self.ccov), take(self.cexact), take(self.cextrap), take(self.crows), take(self.clogb),
                take(self.clane), take(self.cfin))
