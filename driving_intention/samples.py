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

    def __len__(self) -> int:
        return int(self.y.size)

    def subset(self, mask) -> "SampleSet":
        m = np.asarray(mask)
        return SampleSet(self.X[m], self.y[m], self.h[m], self.group[m], self.scene[m], self.vehicle[m],
                         self.t_end[m], self.lane_id[m], self.has_left[m], self.has_right[m],
                         self.feature_set, self.columns, dict(self.meta),
                         None if self.since_change_s is None else self.since_change_s[m],
                         None if self.simulated is None else self.simulated[m])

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
        return SampleSet(cat("X"), cat("y"), cat("h"), cat("group"), cat("scene"), cat("vehicle"),
                         cat("t_end"), cat("lane_id"), cat("has_left"), cat("has_right"),
                         f.feature_set, f.columns, dict(f.meta), cat("since_change_s") if known else None, sim)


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
        lanes = series.lane[a:b]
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
    end time, lane id, sides and vehicle; ``fields(y, h)`` gives SampleSet's positional fields."""

    def __init__(self, scene: Scene, feature_set: str, params: RegionParams, smooth_s: float,
                 series: list[VehicleSeries] | None):
        self.scene = scene
        self.fs = resolve_feature_set(feature_set)
        self.cols = columns(self.fs)
        self.series = series if series is not None else scene_series(scene, self.fs, params, smooth_s=smooth_s)
        self.rel = scene.lane_map.relation_matrix
        self.X, self.t_end, self.lane_id, self.hl, self.hr, self.veh = [], [], [], [], [], []

    def add(self, s: VehicleSeries, e: int, T: int = WINDOW_STEPS) -> None:
        """The window of series ``s`` ending at index ``e``."""
        lm = self.scene.lane_map
        self.X.append(s.rows[e - T + 1:e + 1])
        self.t_end.append(float(s.k[e] * s.step_s))
        li = int(s.lane[e])
        lf = int(s.lane[e - T + 1])
        self.lane_id.append(lm.lanes[li].lane_id if li >= 0 else "")
        # a change to a side is possible when the lane at the start or at the end of the window has a
        # neighbour there (at h = 0 the window ends in the new lane)
        self.hl.append(bool(any(lm.has_left[i] for i in (li, lf) if i >= 0)))
        self.hr.append(bool(any(lm.has_right[i] for i in (li, lf) if i >= 0)))
        self.veh.append(s.vehicle_id)

    def fields(self, y, h) -> tuple:
        n = len(self.t_end)
        sc = self.scene
        return (np.array(self.X, dtype=np.float64).reshape(n, WINDOW_STEPS, len(self.cols)),
                np.asarray(y, dtype=np.int64), np.asarray(h, dtype=np.float64),
                np.array([sc.group] * n, dtype=object), np.array([sc.scene_id] * n, dtype=object),
                np.array(self.veh, dtype=object), np.array(self.t_end, dtype=np.float64),
                np.array(self.lane_id, dtype=object), np.array(self.hl, dtype=bool), np.array(self.hr, dtype=bool),
                self.fs, self.cols)


def since_change(t_c: np.ndarray, t_end: float, h: float) -> float:
    """Time from the latest lane change before a sample to its window end (``t_c`` the vehicle's
    change times, sorted); a lane-change sample (h finite) does not count its own change."""
    own = t_end + h if np.isfinite(h) else np.inf
    before = t_c[(t_c <= t_end + 1e-9) & (t_c < own - 1e-9)]
    return float(t_end - before[-1]) if before.size else float("nan")


def scene_samples(scene: Scene, feature_set: str, params: RegionParams = RegionParams(),
                  smooth_s: float = SMOOTH_S, series: list[VehicleSeries] | None = None) -> SampleSet:
    w = _Windows(scene, feature_set, params, smooth_s, series)
    y, h, since = [], [], []
    for s in w.series:
        events, lc, keep = label_series(s, w.rel)
        t_c = np.array(sorted(ev.t_c for ev in events), dtype=np.float64)
        items = [(e, lab, hh) for e, lab, hh in lc] + [(e, KEEP, np.nan) for e in keep]
        for e, lab, hh in items:
            w.add(s, e)
            y.append(lab); h.append(hh)
            since.append(since_change(t_c, w.t_end[-1], hh))
    return SampleSet(*w.fields(y, h), since_change_s=np.array(since, dtype=np.float64))


def build_samples(scenes: list[Scene], feature_set: str, params: RegionParams = RegionParams(),
                  smooth_s: float = SMOOTH_S, progress: bool = False) -> SampleSet:
    it = scenes
    if progress:
        from .progress import bar as tqdm
        it = tqdm(scenes, desc=f"windows ({resolve_feature_set(feature_set)})", unit="scene", leave=False)
    sets = [scene_samples(sc, feature_set, params, smooth_s) for sc in it]
    out = SampleSet.concat(sets)
    out.meta = {"feature_set": resolve_feature_set(feature_set), "smooth_s": smooth_s,
                "region_params": params.to_dict(), "n_scenes": len(scenes)}
    return out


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
        run_end = next(a + s1 for s0, s1, _ in runs(series.lane[a:b], rel) if a + s0 == c)   # exclusive
        for kk in ks:
            e = c + kk
            if e - (T - 1) >= a and e + stay <= run_end - 1:
                out.append((e, ev.label, int(kk)))
    return out


def scene_after_change(scene: Scene, feature_set: str, params: RegionParams = RegionParams(),
                       smooth_s: float = SMOOTH_S, series: list[VehicleSeries] | None = None) -> AfterChangeSet:
    w = _Windows(scene, feature_set, params, smooth_s, series)
    ak, ch = [], []
    for s in w.series:
        for e, lab, kk in after_change_series(s, w.rel):
            w.add(s, e)
            ak.append(kk)
            ch.append(lab)
    n = len(ak)
    return AfterChangeSet(*w.fields(np.full(n, KEEP), np.full(n, np.nan)), {"after_change": True},
                          since_change_s=np.array(ak, dtype=np.float64) * STEP_S,
                          after_k=np.array(ak, dtype=np.int64), change=np.array(ch, dtype=np.int64))


def build_after_change(scenes: list[Scene], feature_set: str, params: RegionParams = RegionParams(),
                       smooth_s: float = SMOOTH_S) -> AfterChangeSet:
    """The after-change windows of all scenes (never part of build_samples' output)."""
    out = AfterChangeSet.concat([scene_after_change(sc, feature_set, params, smooth_s) for sc in scenes])
    out.meta = {"after_change": True, "feature_set": resolve_feature_set(feature_set), "smooth_s": smooth_s,
                "region_params": params.to_dict(), "n_scenes": len(scenes)}
    return out


def build_samples_and_after_change(scenes: list[Scene], feature_set: str, params: RegionParams = RegionParams(),
                                   smooth_s: float = SMOOTH_S, progress: bool = False):
    """(build_samples(...), build_after_change(...)) from one pass of scene_series per scene."""
    fs = resolve_feature_set(feature_set)
    it = scenes
    if progress:
        from .progress import bar as tqdm
        it = tqdm(scenes, desc=f"windows ({fs})", unit="scene", leave=False)
    sets, acs = [], []
    for sc in it:
        ser = scene_series(sc, fs, params, smooth_s=smooth_s)
        sets.append(scene_samples(sc, feature_set, params, smooth_s, series=ser))
        acs.append(scene_after_change(sc, feature_set, params, smooth_s, series=ser))
    out = SampleSet.concat(sets)
    out.meta = {"feature_set": fs, "smooth_s": smooth_s, "region_params": params.to_dict(), "n_scenes": len(scenes)}
    ac = AfterChangeSet.concat(acs)
    ac.meta = dict(out.meta, after_change=True)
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
