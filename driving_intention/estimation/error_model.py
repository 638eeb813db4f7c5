"""Position, heading and speed errors of real feeds, as a model that re-observes clean tracks.

Real inputs are not as clean as NGSIM's video extraction: a lidar / camera tracker's positions wander by
0.1-0.5 m from one frame to the next (white error), a V2V / V2I feed carries GNSS positions whose error
of 1-2 m drifts slowly (SAE J2945/1 asks for 1.5 m; without RTK the error of a receiver is correlated
over tens of seconds), and headings are off by 1-3 degrees. `ErrorModel` adds such errors to a track:

* ``white_m``: independent Gaussian error per observation and axis (x, y), std [m];
* ``drift_m`` / ``drift_tau_s``: a first-order Gauss-Markov error per vehicle and axis, stationary std
  [m] and correlation time [s]: e(t_k) = a e(t_{k-1}) + sqrt(1 - a^2) drift_m w_k, a = exp(-dt / tau),
  started from its stationary distribution, at the vehicle's own observation times (any spacing);
* ``heading_deg``: white Gaussian heading error, std [degrees];
* ``speed_mps``: white Gaussian speed error, std [m/s] (speeds stay >= 0);
* ``covariance``: whether the error is also reported (as a tracker or V2X unit would put it into the
  message covariance: position variance white^2 + drift^2 per axis, yaw variance, speed variance) or
  left zero, as many trackers and V2X units do.

The same model re-observes the training windows (training setting ``noise_levels``), the windows of an
offline evaluation (``evaluate`` / ``cv --noise``) and the noisy feeds of ``driving-intention bag`` / ``feeds``.
One vehicle's errors come from a generator of its own (`vehicle_rng`: the seed, the scene and the vehicle), so
an exact-timing bag and the offline re-observation of the same data with the same seed carry the same errors.
`LEVELS` names the error levels the project measures (``white0.3``, ``drift1.0``, ...).
"""
from __future__ import annotations

import math
import zlib
from dataclasses import asdict, dataclass, replace

import numpy as np

MAX_WHITE_M = 20.0
MAX_DRIFT_M = 50.0
MAX_HEADING_DEG = 45.0
MAX_SPEED_MPS = 10.0


class ErrorModelError(ValueError):
    pass


@dataclass(frozen=True)
class ErrorModel:
    white_m: float = 0.0
    drift_m: float = 0.0
    drift_tau_s: float = 20.0
    heading_deg: float = 0.0
    speed_mps: float = 0.0
    covariance: bool = True

    @property
    def clean(self) -> bool:
        return self.white_m == 0 and self.drift_m == 0 and self.heading_deg == 0 and self.speed_mps == 0

    @property
    def position_sigma_m(self) -> float:
        """The position error's total std per axis (white and drift together) [m]."""
        return math.hypot(self.white_m, self.drift_m)

    def validate(self) -> "ErrorModel":
        def need(ok, text):
            if not ok:
                raise ErrorModelError(text)
        for name, hi in (("white_m", MAX_WHITE_M), ("drift_m", MAX_DRIFT_M), ("heading_deg", MAX_HEADING_DEG),
                         ("speed_mps", MAX_SPEED_MPS)):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0 <= v <= hi,
                 f"{name} must be a number in [0, {hi:g}], got {v!r}")
        v = self.drift_tau_s
        need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0.1 <= v <= 3600,
             f"drift_tau_s must be a number in [0.1, 3600] s, got {v!r}")
        need(isinstance(self.covariance, bool), f"covariance must be true or false, got {self.covariance!r}")
        return self

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ErrorModel":
        unknown = sorted(set(d) - set(cls.__dataclass_fields__))
        if unknown:
            raise ErrorModelError(f"unknown error model key(s) {unknown}; known: {sorted(cls.__dataclass_fields__)}")
        return cls(**d).validate()

    def describe(self) -> str:
        if self.clean:
            return "no error"
        parts = []
        if self.white_m:
            parts.append(f"white {self.white_m:g} m")
        if self.drift_m:
            parts.append(f"drift {self.drift_m:g} m ({self.drift_tau_s:g} s)")
        if self.heading_deg:
            parts.append(f"heading {self.heading_deg:g} deg")
        if self.speed_mps:
            parts.append(f"speed {self.speed_mps:g} m/s")
        parts.append("covariance set" if self.covariance else "covariance zero")
        return ", ".join(parts)

    # ------------------------------------------------------------------ applying it
    def errors(self, t: np.ndarray, rng: np.random.Generator) -> dict:
        """The errors of one vehicle observed at times ``t`` (n,): dx, dy [m], dheading [rad], dspeed [m/s].
        Always drawn in the same order, so one seed gives one feed whatever the levels."""
        t = np.asarray(t, dtype=np.float64)
        n = t.size
        white = rng.standard_normal((2, n))
        drift_w = rng.standard_normal((2, n))
        head = rng.standard_normal(n)
        speed = rng.standard_normal(n)
        dx = self.white_m * white[0]
        dy = self.white_m * white[1]
        if self.drift_m > 0 and n:
            e = gauss_markov(t, self.drift_m, self.drift_tau_s, drift_w)
            dx = dx + e[0]
            dy = dy + e[1]
        return {"dx": dx, "dy": dy, "dheading": math.radians(self.heading_deg) * head,
                "dspeed": self.speed_mps * speed}

    def observe(self, t, x, y, heading, speed, rng: np.random.Generator):
        """(x, y, heading, speed, covariance) of one vehicle re-observed with this error; covariance is
        (n, 3): position variance per axis, yaw variance, speed variance (zeros when ``covariance`` is
        false)."""
        e = self.errors(t, rng)
        n = np.asarray(t).size
        h = np.asarray(heading, dtype=np.float64) + e["dheading"]
        h = (h + math.pi) % (2 * math.pi) - math.pi
        sp = np.asarray(speed, dtype=np.float64)
        sp = np.where(np.isfinite(sp), np.maximum(sp + e["dspeed"], 0.0), sp)
        cov = np.zeros((n, 3))
        if self.covariance:
            cov[:] = (self.white_m ** 2 + self.drift_m ** 2, math.radians(self.heading_deg) ** 2, self.speed_mps ** 2)
        return np.asarray(x, dtype=np.float64) + e["dx"], np.asarray(y, dtype=np.float64) + e["dy"], h, sp, cov


def gauss_markov(t: np.ndarray, sigma: float, tau: float, w: np.ndarray) -> np.ndarray:
    """A stationary first-order Gauss-Markov process of std ``sigma`` and correlation time ``tau`` at the
    times ``t`` (n,), driven by the standard normal draws ``w`` (..., n); returns the same shape as w."""
    w = np.asarray(w, dtype=np.float64)
    n = t.size
    out = np.empty_like(w)
    if n == 0:
        return out
    a = np.exp(-np.diff(t) / tau)
    b = sigma * np.sqrt(1.0 - a * a)
    out[..., 0] = sigma * w[..., 0]
    for k in range(1, n):
        out[..., k] = a[k - 1] * out[..., k - 1] + b[k - 1] * w[..., k]
    return out


def vehicle_rng(seed: int, scene_id: str, vehicle_id) -> np.random.Generator:
    """The generator of one vehicle's errors (the same for a bag and an offline re-observation)."""
    return np.random.default_rng([int(seed), 7, zlib.crc32(str(scene_id).encode()),
                                  zlib.crc32(str(vehicle_id).encode())])


def reobserve(scene, model: ErrorModel, seed: int = 0):
    """``scene`` with every track re-observed with ``model`` at its own times (`vehicle_rng`): a new Scene whose
    tracks carry the covariance the model reports (Track.cov; None when it reports none). The clean scene is
    returned as it is for a clean model."""
    from ..tracks import Scene, Track

    if model.clean:
        return scene
    tracks = []
    for tr in scene.tracks:
        if not len(tr):
            tracks.append(tr)
            continue
        x, y, h, v, c = model.observe(tr.t - tr.t[0], tr.x, tr.y, tr.heading, tr.speed,
                                      vehicle_rng(seed, scene.scene_id, tr.vehicle_id))
        cov = covariance_rows(c) if model.covariance else None
        tracks.append(Track(tr.vehicle_id, tr.t, x, y, h, v, tr.length, tr.width, cov=cov))
    return Scene(scene.scene_id, tracks, scene.lane_map, scene.group, scene.source, scene.dt, dict(scene.meta))


def covariance_rows(c: np.ndarray) -> np.ndarray:
    """(n, 5) rows of Batch.cov / Track.cov (var_x, cov_xy, var_y, var_yaw, var_speed; NaN = not reported)
    of `ErrorModel.observe`'s (n, 3) variances."""
    c = np.asarray(c, dtype=np.float64)
    out = np.full((len(c), 5), np.nan)
    pos = np.where(c[:, 0] > 0, c[:, 0], np.nan)
    out[:, 0] = pos
    out[:, 1] = np.where(np.isfinite(pos), 0.0, np.nan)
    out[:, 2] = pos
    out[:, 3] = np.where(c[:, 1] > 0, c[:, 1], np.nan)
    out[:, 4] = np.where(c[:, 2] > 0, c[:, 2], np.nan)
    return out


# the error levels the project measures and trains on (feeds' noise variants, cv / evaluate --noise)
LEVELS = {
    "white0.1": ErrorModel(white_m=0.1, heading_deg=0.5),
    "white0.3": ErrorModel(white_m=0.3, heading_deg=1.0),
    "white0.5": ErrorModel(white_m=0.5, heading_deg=2.0),
    "white1.0": ErrorModel(white_m=1.0, heading_deg=3.0),
    "drift0.5": ErrorModel(drift_m=0.5, drift_tau_s=20.0, heading_deg=1.0),
    "drift1.0": ErrorModel(drift_m=1.0, drift_tau_s=20.0, heading_deg=2.0),
    "drift1.5": ErrorModel(drift_m=1.5, drift_tau_s=20.0, heading_deg=3.0),
}
LEVELS["drift1.0_nocov"] = replace(LEVELS["drift1.0"], covariance=False)
LEVELS["white0.3_nocov"] = replace(LEVELS["white0.3"], covariance=False)


def level(spec) -> ErrorModel:
    """An error model from a name of LEVELS, a mapping of ErrorModel fields or an ErrorModel."""
    if isinstance(spec, ErrorModel):
        return spec.validate()
    if isinstance(spec, str):
        if spec not in LEVELS:
            raise ErrorModelError(f"unknown error level {spec!r}; named ones: {', '.join(LEVELS)}")
        return LEVELS[spec]
    if isinstance(spec, dict):
        return ErrorModel.from_dict(spec)
    raise ErrorModelError(f"an error level is a name ({', '.join(LEVELS)}) or a mapping of ErrorModel fields, "
                          f"got {spec!r}")
