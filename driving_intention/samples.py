"""Labelled 9-step windows exactly as ../shared/EVALUATION.md defines them.

On each vehicle's 0.5 s grid rows (windows.scene_series; a grid step's lane is the lane holding the
vehicle's smoothed reference point, i.e. the mean of its 0.5 s bin of 10 Hz states):

* Lane *runs*: maximal stretches of consecutive grid steps whose lanes are the same or successors
  of each other (a lanelet split is no lane change). A run of n steps lasts n x 0.5 s.
* A **lane change** at ``t_c`` (the first step of a run) when the run before it lasted >= 1.0 s,
  the new run lasts >= 1.0 s, and the new lane is the left (right) neighbour of the old one in the
  driving direction -> LEFT (RIGHT). Other moves (non-adjacent lanes, off the map) and flicker
  (runs shorter than 1.0 s on either side) are no lane changes: no sample comes from them.
* For prediction time h in HORIZONS_S, the lane-change sample is the 9-step window whose last step
  is ``t_c - h``, wholly inside the vehicle's grid rows, with every step before ``t_c`` in the old
  run. At h = 0 its last step is already in the new lane.
* A **keep** sample is a window inside one run, starting >= 2.0 s after that run began (when the
  run began with a lane transition inside the track), followed by >= 5.0 s more in the same run
  within the track; along a run they are taken greedily at most every 2.0 s. The same keep
  samples serve every h.
* **After-change** windows (false-alarm check, reported beside the headline metrics): for every
  lane change at ``t_c``, the windows whose last step is ``t_c + k x 0.5 s``, k = 1 ... 4, wholly
  inside the vehicle's grid segment, with the new run going on for >= 3.0 s after the last step.
  Truth keep. They live in a separate AfterChangeSet (build_after_change) and are never part of
  build_samples' output, training, accuracy, macro-F1 or the confusion matrix.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from .features import RegionParams, columns, resolve_feature_set
from .lanes import REL_LEFT, REL_RIGHT, REL_SAME
from .tracks import Scene
from .windows import SMOOTH_S, STEP_S, WINDOW_STEPS, VehicleSeries, scene_series

LABELS = ("left", "right", "keep")
LEFT, RIGHT, KEEP = 0, 1, 2
HORIZONS_S = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0)
MIN_RUN_S = 1.0
KEEP_AFTER_CHANGE_S = 2.0
KEEP_AHEAD_S = 5.0
KEEP_EVERY_S = 2.0


@dataclass
class SampleSet:
    """Windows (n, T, F) with labels; keep samples have h = NaN (they serve every horizon)."""

    X: np.ndarray
    y: np.ndarray
    h: np.ndarray
    group: np.ndarray
    scene: np.ndarray
    vehicle: np.ndarray
    t_end: np.ndarray
    lane_id: np.ndarray
    has_left: np.ndarray
    has_right: np.ndarray
    feature_set: str
    columns: tuple = ()
    meta: dict = field(default_factory=dict)
    # time from the vehicle's previous lane change to the window's end [s] (NaN: none before it; for a
    # lane-change sample the change it is labelled with does not count): the double changes of an
    # overtaking manoeuvre (evaluation.second_change_report). None where not known (ground-truth lists)
    since_change_s: np.ndarray | None = None
    # per window: True when it comes from a simulated data folder (cli.load_samples marks every window by
    # its folder's kind; training setting sim_weight / sim_hmm_share). None: not known, all count as real
    simulated: np.ndarray | None = None
    # (n, 2) per window the estimated white and drifting position error at its last step [m]
    # (estimation/noise.py); None where not known (ground-truth lists)
    noise: np.ndarray | None = None
    # per window: -1 for the windows of the data as loaded (clean, or observed with the evaluation's error),
    # i >= 0 for its training copy re-observed with the training setting noise_levels[i] (never tested); None: -1
    level: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.y.size)

    def subset(self, mask) -> "SampleSet":
        m = np.asarray(mask)
        return SampleSet(self.X[m], self.y[m], self.h[m], self.group[m], self.scene[m], self.vehicle[m],
                         self.t_end[m], self.lane_id[m], self.has_left[m], self.has_right[m],
                         self.feature_set, self.columns, dict(self.meta),
                         None if self.since_change_s is None else self.since_change_s[m],
                         None if self.simulated is None else self.simulated[m],
                         None if self.noise is None else self.noise[m],
                         None if self.level is None else self.level[m])

    @property
    def evaluated(self) -> np.ndarray:
        """(n,) bool: the windows of the data as loaded, not a training copy (`level` -1)."""
        return np.ones(len(self), dtype=bool) if self.level is None else np.asarray(self.level) < 0

    def at_horizon(self, h: float) -> "SampleSet":
        """Lane-change samples of prediction time h plus all keep samples."""
        return self.subset((self.y == KEEP) | np.isclose(self.h, h))

    def counts(self) -> dict:
        out = {"keep": int(np.sum(self.y == KEEP))}
        for h in HORIZONS_S:
            sel = np.isclose(self.h, h)
            out[f"{h:.1f}"] = {"left": int(np.sum(sel & (self.y == LEFT))),
                               "right": int(np.sum(sel & (self.y == RIGHT)))}
        return out

    @staticmethod
    def concat(sets: list["SampleSet"]) -> "SampleSet":
        sets = [s for s in sets if s is not None]
        if not sets:
            raise ValueError("no sample sets to concatenate")
        f = sets[0]
        cat = lambda name: np.concatenate([getattr(s, name) for s in sets])  # noqa: E731
        known = all(s.since_change_s is not None for s in sets)
        # the source is kept when any part knows it (a part that does not counts as real)
        sim = None if all(s.simulated is None for s in sets) else np.concatenate(
            [np.zeros(len(s), dtype=bool) if s.simulated is None else np.asarray(s.simulated, dtype=bool) for s in sets])
        noise = None if not all(s.noise is not None for s in sets) else np.concatenate(
            [np.asarray(s.noise, dtype=np.float64).reshape(len(s), 2) for s in sets])
        level = None if all(s.level is None for s in sets) else np.concatenate(
            [np.full(len(s), -1, dtype=np.int64) if s.level is None else np.asarray(s.level, dtype=np.int64) for s in sets])
        return SampleSet(cat("X"), cat("y"), cat("h"), cat("group"), cat("scene"), cat("vehicle"),
                         cat("t_end"), cat("lane_id"), cat("has_left"), cat("has_right"),
                         f.feature_set, f.columns, dict(f.meta), cat("since_change_s") if known else None, sim, noise,
                         level)


def fold_of(group: str, k: int) -> int:
    """Deterministic fold of a split group: md5 of its id modulo k (EVALUATION.md)."""
    return int(hashlib.md5(str(group).encode()).hexdigest(), 16) % k


def runs(lane: np.ndarray, rel: np.ndarray) -> list[tuple[int, int, int]]:
    """(start, end_exclusive, lane) of the lane runs of one contiguous grid segment."""
    out = []
    n = lane.size
    if n == 0:
        return out
    start = 0
    for i in range(1, n + 1):
        if i < n:
            a, b = lane[i - 1], lane[i]
            same = (a == b) or (a >= 0 and b >= 0 and rel[a, b] == REL_SAME)
            if same:
                continue
        out.append((start, i, int(lane[start])))
        start = i
    return out


@dataclass
class Event:
    """A lane change found on a vehicle's grid (index of t_c in the series)."""

    vehicle_id: str
    index: int
    t_c: float
    label: int
    from_lane: int
    to_lane: int


def label_series(series: VehicleSeries, rel: np.ndarray, step_s: float = STEP_S,
                 T: int = WINDOW_STEPS, horizons=HORIZONS_S):
    """Lane-change events, lane-change samples (end index, label, h) and keep samples (end index)."""
    min_run = int(round(MIN_RUN_S / step_s))
    keep_gap = int(round(KEEP_AFTER_CHANGE_S / step_s))
    keep_ahead = int(round(KEEP_AHEAD_S / step_s))
    keep_every = int(round(KEEP_EVERY_S / step_s))
    events, lc, keep = [], [], []
    k = series.k
    # contiguous segments of the grid (a track with a gap is two segments)
    breaks = np.flatnonzero(np.diff(k) != 1) + 1
    bounds = np.r_[0, breaks, k.size]
    for a, b in zip(bounds[:-1], bounds[1:]):
        lanes = series.label_lane[a:b]
        rs = runs(lanes, rel)
        for r, (s0, s1, ln) in enumerate(rs):
            # lane change into run r from run r - 1
            if r > 0:
                p0, p1, _ = rs[r - 1]
                # compare the lanes on both sides of the crossing (a run can span lanelet successors)
                pl, ln = int(lanes[s0 - 1]), int(lanes[s0])
                if (pl >= 0 and ln >= 0 and (p1 - p0) >= min_run and (s1 - s0) >= min_run
                        and rel[pl, ln] in (REL_LEFT, REL_RIGHT)):
                    label = LEFT if rel[pl, ln] == REL_LEFT else RIGHT
                    c = a + s0
                    events.append(Event(series.vehicle_id, c, float(k[c] * step_s), label, pl, ln))
                    for h in horizons:
                        e = c - int(round(h / step_s))
                        st = e - (T - 1)
                        if st >= a + p0 and e < b:   # inside the track, steps before t_c in the old run
                            lc.append((e, label, float(h)))
            # keep windows inside run r
            if ln < 0:
                continue
            first = s0 + (keep_gap if r > 0 else 0)
            st = first
            while True:
                e = st + T - 1
                if e + keep_ahead > s1 - 1:
                    break
                keep.append(a + e)
                st += keep_every
    return events, lc, keep


class _Windows:
    """The windows of one scene being collected (scene_samples, scene_after_change): per window its rows,
    end time, lane id, sides, vehicle and its position error's estimates; ``fields(y, h)`` gives SampleSet's
    positional fields.

    ``observed`` (a Scene: the same tracks re-observed with an error, estimation.error_model.reobserve): the
    labels come from ``scene`` (its series), the rows, lanes and noise estimates from the observed scene's
    series at the same grid steps -- the windows a live node would see of the same motion through that error."""

    def __init__(self, scene: Scene, feature_set: str, params: RegionParams, smooth_s: float,
                 series: list[VehicleSeries] | None, observed: Scene | None = None):
        self.scene = scene
        self.fs = resolve_feature_set(feature_set)
        self.cols = columns(self.fs)
        self.series = series if series is not None else scene_series(scene, self.fs, params, smooth_s=smooth_s)
        self.observed = None if observed is None else \
            {o.vehicle_id: o for o in scene_series(observed, self.fs, params, smooth_s=smooth_s)}
        self.rel = scene.lane_map.relation_matrix
        self.X, self.t_end, self.lane_id, self.hl, self.hr, self.veh, self.noise = [], [], [], [], [], [], []

    def add(self, s: VehicleSeries, e: int, T: int = WINDOW_STEPS) -> bool:
        """The window of series ``s`` ending at index ``e``; False when the observed scene has no such window."""
        lm = self.scene.lane_map
        o, j = s, e
        if self.observed is not None:
            o = self.observed.get(s.vehicle_id)
            if o is None:
                return False
            if o.k.size == s.k.size and np.array_equal(o.k, s.k):
                j = e
            else:
                j = int(np.searchsorted(o.k, s.k[e]))
                if j >= o.k.size or o.k[j] != s.k[e]:
                    return False
            if j - T + 1 < 0 or o.k[j] - o.k[j - T + 1] != T - 1:
                return False
        self.X.append(o.rows[j - T + 1:j + 1])
        self.t_end.append(float(s.k[e] * s.step_s))
        li = int(o.lane[j])
        lf = int(o.lane[j - T + 1])
        self.lane_id.append(lm.lanes[li].lane_id if li >= 0 else "")
        # a change to a side is possible when the lane at the start or at the end of the window has a
        # neighbour there (at h = 0 the window ends in the new lane)
        self.hl.append(bool(any(lm.has_left[i] for i in (li, lf) if i >= 0)))
        self.hr.append(bool(any(lm.has_right[i] for i in (li, lf) if i >= 0)))
        self.veh.append(s.vehicle_id)
        self.noise.append((np.nan, np.nan) if o.white is None else (float(o.white[j]), float(o.drift[j])))
        return True

    def fields(self, y, h) -> tuple:
        n = len(self.t_end)
        sc = self.scene
        return (np.array(self.X, dtype=np.float64).reshape(n, WINDOW_STEPS, len(self.cols)),
                np.asarray(y, dtype=np.int64), np.asarray(h, dtype=np.float64),
                np.array([sc.group] * n, dtype=object), np.array([sc.scene_id] * n, dtype=object),
                np.array(self.veh, dtype=object), np.array(self.t_end, dtype=np.float64),
                np.array(self.lane_id, dtype=object), np.array(self.hl, dtype=bool), np.array(self.hr, dtype=bool),
                self.fs, self.cols)

    @property
    def noise_array(self) -> np.ndarray:
        return np.array(self.noise, dtype=np.float64).reshape(len(self.noise), 2)


def since_change(t_c: np.ndarray, t_end: float, h: float) -> float:
    """Time from the latest lane change before a sample to its window end (``t_c`` the vehicle's
    change times, sorted); a lane-change sample (h finite) does not count its own change."""
    own = t_end + h if np.isfinite(h) else np.inf
    before = t_c[(t_c <= t_end + 1e-9) & (t_c < own - 1e-9)]
    return float(t_end - before[-1]) if before.size else float("nan")


def scene_samples(scene: Scene, feature_set: str, params: RegionParams = RegionParams(),
                  smooth_s: float = SMOOTH_S, series: list[VehicleSeries] | None = None,
                  observed: Scene | None = None) -> SampleSet:
    """The scene's samples; with ``observed`` (the scene re-observed with an error) their windows as observed
    (labels from ``scene``; _Windows)."""
    w = _Windows(scene, feature_set, params, smooth_s, series, observed)
    y, h, since = [], [], []
    for s in w.series:
        events, lc, keep = label_series(s, w.rel)
        t_c = np.array(sorted(ev.t_c for ev in events), dtype=np.float64)
        items = [(e, lab, hh) for e, lab, hh in lc] + [(e, KEEP, np.nan) for e in keep]
        for e, lab, hh in items:
            if w.add(s, e):
                y.append(lab); h.append(hh)
                since.append(since_change(t_c, w.t_end[-1], hh))
    return SampleSet(*w.fields(y, h), since_change_s=np.array(since, dtype=np.float64), noise=w.noise_array)


def build_samples(scenes: list[Scene], feature_set: str, params: RegionParams = RegionParams(),
                  smooth_s: float = SMOOTH_S, progress: bool = False, observe=None, seed: int = 0) -> SampleSet:
    """The samples of ``scenes``; with ``observe`` (an estimation.ErrorModel) their windows re-observed with
    that error (seed ``seed``), the labels from the clean scenes."""
    return build_samples_and_after_change(scenes, feature_set, params, smooth_s, progress, observe, seed,
                                          after_change=False)


# ---------------------------------------------------------------------- after-change windows
AFTER_STEPS = (1, 2, 3, 4)          # k: last step at t_c + k * 0.5 s
AFTER_STAY_S = 3.0                  # the vehicle stays in the new lane this long after the last step


@dataclass
class AfterChangeSet(SampleSet):
    """Windows just after a lane change (EVALUATION.md "Windows just after a lane change").

    Truth keep (y = KEEP, h = NaN) but kept apart from every headline SampleSet: build_samples never
    returns them, and ``meta["after_change"]`` is True. ``after_k`` is k (last step at t_c + k x
    0.5 s), ``change`` the direction (LEFT / RIGHT) of the preceding lane change.
    """

    after_k: np.ndarray = None
    change: np.ndarray = None

    @property
    def after_s(self) -> np.ndarray:
        return self.after_k * STEP_S

    def subset(self, mask) -> "AfterChangeSet":
        m = np.asarray(mask)
        base = SampleSet.subset(self, m)
        return AfterChangeSet(**{f: getattr(base, f) for f in base.__dataclass_fields__},
                              after_k=self.after_k[m], change=self.change[m])

    @staticmethod
    def concat(sets: list["AfterChangeSet"]) -> "AfterChangeSet":
        sets = [s for s in sets if s is not None]
        base = SampleSet.concat(sets)
        return AfterChangeSet(**{f: getattr(base, f) for f in base.__dataclass_fields__},
                              after_k=np.concatenate([s.after_k for s in sets]),
                              change=np.concatenate([s.change for s in sets]))


def after_change_series(series: VehicleSeries, rel: np.ndarray, step_s: float = STEP_S, T: int = WINDOW_STEPS,
                        ks=AFTER_STEPS, stay_s: float = AFTER_STAY_S) -> list[tuple[int, int, int]]:
    """(end index, direction of the change, k) of a vehicle's after-change windows.

    For every lane change of label_series at index c: the window ending at c + k, wholly inside the
    contiguous grid segment, with the run that starts at c going on for >= stay_s after its last step.
    """
    stay = int(round(stay_s / step_s))
    events, _, _ = label_series(series, rel, step_s, T)
    k = series.k
    breaks = np.flatnonzero(np.diff(k) != 1) + 1
    bounds = np.r_[0, breaks, k.size]
    out = []
    for ev in events:
        c = ev.index
        seg = int(np.searchsorted(bounds, c, side="right")) - 1
        a, b = int(bounds[seg]), int(bounds[seg + 1])
        run_end = next(a + s1 for s0, s1, _ in runs(series.label_lane[a:b], rel) if a + s0 == c)   # exclusive
        for kk in ks:
            e = c + kk
            if e - (T - 1) >= a and e + stay <= run_end - 1:
                out.append((e, ev.label, int(kk)))
    return out


def scene_after_change(scene: Scene, feature_set: str, params: RegionParams = RegionParams(),
                       smooth_s: float = SMOOTH_S, series: list[VehicleSeries] | None = None,
                       observed: Scene | None = None) -> AfterChangeSet:
    w = _Windows(scene, feature_set, params, smooth_s, series, observed)
    ak, ch = [], []
    for s in w.series:
        for e, lab, kk in after_change_series(s, w.rel):
            if w.add(s, e):
                ak.append(kk)
                ch.append(lab)
    n = len(ak)
    return AfterChangeSet(*w.fields(np.full(n, KEEP), np.full(n, np.nan)), {"after_change": True},
                          since_change_s=np.array(ak, dtype=np.float64) * STEP_S, noise=w.noise_array,
                          after_k=np.array(ak, dtype=np.int64), change=np.array(ch, dtype=np.int64))


def build_after_change(scenes: list[Scene], feature_set: str, params: RegionParams = RegionParams(),
                       smooth_s: float = SMOOTH_S, observe=None, seed: int = 0) -> AfterChangeSet:
    """The after-change windows of all scenes (never part of build_samples' output)."""
    return build_samples_and_after_change(scenes, feature_set, params, smooth_s, False, observe, seed,
                                          samples=False)


def build_samples_and_after_change(scenes: list[Scene], feature_set: str, params: RegionParams = RegionParams(),
                                   smooth_s: float = SMOOTH_S, progress: bool = False, observe=None, seed: int = 0,
                                   samples: bool = True, after_change: bool = True):
    """(build_samples(...), build_after_change(...)) from one pass of scene_series per scene (one of them when
    ``samples`` / ``after_change`` says so); with ``observe`` (an estimation.ErrorModel) the windows of every
    scene re-observed with that error (estimation.error_model.reobserve, seed ``seed``), labelled by the clean
    scenes."""
    from .estimation.error_model import reobserve

    fs = resolve_feature_set(feature_set)
    noisy = observe is not None and not observe.clean
    it = scenes
    if progress:
        from .progress import bar as tqdm
        desc = f"windows ({fs}{', ' + observe.describe() if noisy else ''})"
        it = tqdm(scenes, desc=desc, unit="scene", leave=False)
    sets, acs = [], []
    for sc in it:
        ser = scene_series(sc, fs, params, smooth_s=smooth_s)
        obs = reobserve(sc, observe, seed) if noisy else None
        if samples:
            sets.append(scene_samples(sc, feature_set, params, smooth_s, series=ser, observed=obs))
        if after_change:
            acs.append(scene_after_change(sc, feature_set, params, smooth_s, series=ser, observed=obs))
    meta = {"feature_set": fs, "smooth_s": smooth_s, "region_params": params.to_dict(), "n_scenes": len(scenes)}
    if noisy:
        meta["observed_with"] = {**observe.to_dict(), "seed": int(seed)}
    out = ac = None
    if samples:
        out = SampleSet.concat(sets)
        out.meta = dict(meta)
    if after_change:
        ac = AfterChangeSet.concat(acs)
        ac.meta = dict(meta, after_change=True)
    if not after_change:
        return out
    if not samples:
        return ac
    return out, ac


def with_after_change_keep(samples: SampleSet, ac: AfterChangeSet) -> SampleSet:
    """Training windows plus the after-change windows of the same groups as keep windows (training
    setting ``after_change_keep``); the groups of a held-out fold stay out. The after-change windows
    come last and ``meta["after_change_keep"]`` counts them."""
    groups = set(samples.group.tolist())
    sub = ac.subset(np.fromiter((g in groups for g in ac.group), dtype=bool, count=len(ac)))
    out = SampleSet.concat([samples, sub])
    out.meta = dict(samples.meta, after_change_keep=len(sub))
    return out


def scene_windows(scenes: list[Scene], feature_set: str, params: RegionParams = RegionParams(),
                  smooth_s: float = SMOOTH_S, progress: bool = False, observe=None, observe_seed: int = 0,
                  noise_levels=(), noise_seed: int = 1000, simulated: bool = False, max_windows: int | None = None,
                  thin_seed: str = ""):
    """(samples, after-change windows, description) of one data set's scenes, as training and evaluation take
    them: the windows as loaded (clean, or re-observed with ``observe`` and seed ``observe_seed``; ``level`` -1)
    and, per training error level i of ``noise_levels``, a copy re-observed with seed noise_seed + i (``level``
    i; its windows with a step off the map -- carried beyond every lane by the error -- left out and counted).
    ``simulated`` marks the windows' source; ``max_windows`` thins every part to at most that many windows (a
    uniform random subset seeded by ``thin_seed`` and the level; the after-change windows by the same fraction)."""
    import zlib

    parts = [(observe, observe_seed, -1)] + [(m, noise_seed + i, i) for i, m in enumerate(noise_levels)]
    sets, acs, desc = [], [], {}
    for model, seed, lev in parts:
        s, ac = build_samples_and_after_change(scenes, feature_set, params, smooth_s, progress=progress,
                                               observe=model, seed=seed)
        s.level = np.full(len(s), lev, dtype=np.int64)
        ac.level = np.full(len(ac), lev, dtype=np.int64)
        if lev >= 0:                   # a training copy: its windows must all be on the map
            ok = np.all(np.isfinite(s.X.reshape(len(s), -1)), axis=1)
            ok_ac = np.all(np.isfinite(ac.X.reshape(len(ac), -1)), axis=1)
            desc.setdefault("noise_copies", []).append(
                {"level": model.to_dict(), "samples": int(ok.sum()), "off_map_left_out": int((~ok).sum())})
            s, ac = s.subset(ok), ac.subset(ok_ac)
        s.simulated = np.full(len(s), simulated)      # the windows' source (training: sim_weight, sim_hmm_share)
        ac.simulated = np.full(len(ac), simulated)
        n_all = len(s)
        if max_windows is not None and n_all > max_windows:
            crc = zlib.crc32(str(thin_seed).encode())
            rng = np.random.default_rng(crc if lev < 0 else [crc, lev])
            s = s.subset(np.sort(rng.choice(n_all, max_windows, replace=False)))
            m = int(round(len(ac) * max_windows / n_all))
            ac = ac.subset(np.sort(rng.choice(len(ac), m, replace=False)))
        sets.append(s)
        acs.append(ac)
        if lev < 0:
            desc.update({"samples": len(s), **({"samples_before_max_windows": n_all} if len(s) < n_all else {}),
                         **({"observed_with": {**model.to_dict(), "seed": int(seed)}}
                            if model is not None and not model.clean else {})})
    return SampleSet.concat(sets), AfterChangeSet.concat(acs), desc
