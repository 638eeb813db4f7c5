"""Settings of the live prediction cycle (`OnlineConfig`), checked once at start-up."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from ..features import RegionParams
from ..models.model import IntentionModel


class ConfigError(ValueError):
    pass


@dataclass
class OnlineConfig:
    # the window (the bundled models are trained on 9 steps of 0.5 s, states smoothed over 0.5 s)
    step_s: float = 0.5
    window_steps: int = 9
    smooth_s: float = 0.5
    # windows resampled from each vehicle's own observations (resample.py)
    grid_s: float = 0.1              # window steps sit on multiples of this; an answer's window ends at
    #                                  the multiple nearest to its cycle time
    max_gap_s: float = 1.0           # observations further apart are not interpolated across
    max_extrapolation_s: float = 0.2  # the newest step may lie this far after a vehicle's newest observation
    min_covered_steps: int = 9       # covered window steps needed before a vehicle is predicted
    reorder_allowance_s: float = 0.5  # an observation this much older than its vehicle's newest is put in place
    history_len: int = 64            # observations kept per vehicle
    stale_s: float = 2.0
    # the answer
    hysteresis: float = 0.0
    log_prior: list | None = None           # added to the decision's class log-odds (None = as trained)
    # bad input
    max_vehicles: int = 2000
    max_abs_coordinate_m: float = 1e7
    max_speed_mps: float = 90.0
    max_dimension_m: float = 40.0
    reset_backward_s: float = 1.0
    max_forward_jump_s: float = 30.0
    confirm_jump_messages: int = 3
    region: dict = field(default_factory=dict)
    # is the input like the training data? (online/input_monitor.py)
    ood_window_s: float = 10.0       # stamp time over which the out-of-range shares are counted
    ood_warn_share: float = 0.2      # a column outside its training range for this share of answers: warning
    ood_min_answers: int = 50        # ... once the window holds at least this many vehicle answers
    # several predictors sharing one feed: this one answers the vehicles whose id's CRC-32 is i modulo n
    # and uses every vehicle as surrounding context; (0, 1) = all
    partition: tuple = (0, 1)
    # predicted paths (predicted_paths.py): one per intention the topology allows, for answered vehicles
    paths: bool = False
    path_horizon_s: float = 5.0
    path_step_s: float = 0.5

    @property
    def grid_per_step(self) -> int:
        return int(round(self.step_s / self.grid_s))

    def validate(self, model: IntentionModel | None = None) -> "OnlineConfig":
        def need(c, msg):
            if not c:
                raise ConfigError(msg)
        for k in ("step_s", "smooth_s", "stale_s", "grid_s", "max_gap_s", "max_extrapolation_s",
                  "reorder_allowance_s", "max_abs_coordinate_m", "max_speed_mps", "max_dimension_m",
                  "reset_backward_s", "max_forward_jump_s"):
            v = getattr(self, k)
            need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0,
                 f"{k} must be a non-negative number, got {v!r}")
        need(self.step_s > 0, "step_s must be positive")
        need(self.stale_s > 0, "stale_s must be positive")
        need(self.max_gap_s > 0, "max_gap_s must be positive")
        need(self.grid_s > 0 and abs(self.step_s / self.grid_s - round(self.step_s / self.grid_s)) < 1e-6,
             f"grid_s ({self.grid_s}) must divide step_s ({self.step_s}) into a whole number of parts")
        need(self.grid_s >= 0.01, f"grid_s must be at least 0.01 s, got {self.grid_s}")
        need(self.max_extrapolation_s < self.step_s,
             f"max_extrapolation_s ({self.max_extrapolation_s}) must be below step_s ({self.step_s})")
        need(self.reorder_allowance_s < self.reset_backward_s,
             f"reorder_allowance_s ({self.reorder_allowance_s}) must be below reset_backward_s "
             f"({self.reset_backward_s}): older stamps are a jump of the clock")
        need(isinstance(self.ood_window_s, (int, float)) and not isinstance(self.ood_window_s, bool)
             and math.isfinite(self.ood_window_s) and self.ood_window_s > 0,
             f"ood_window_s must be a positive number, got {self.ood_window_s!r}")
        need(isinstance(self.ood_warn_share, (int, float)) and not isinstance(self.ood_warn_share, bool)
             and 0 < self.ood_warn_share <= 1, f"ood_warn_share must be in (0, 1], got {self.ood_warn_share!r}")
        for k in ("window_steps", "min_covered_steps", "max_vehicles", "confirm_jump_messages", "history_len",
                  "ood_min_answers"):
            v = getattr(self, k)
            need(isinstance(v, int) and not isinstance(v, bool) and v >= 1, f"{k} must be a positive integer, got {v!r}")
        need(self.history_len >= 8, f"history_len must be at least 8, got {self.history_len}")
        need(self.min_covered_steps <= self.window_steps,
             f"min_covered_steps ({self.min_covered_steps}) cannot exceed window_steps ({self.window_steps})")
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
        need(isinstance(self.paths, bool), f"paths must be true or false, got {self.paths!r}")
        pt = self.partition
        need(isinstance(pt, tuple) and len(pt) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in pt)
             and 1 <= pt[1] <= 1024 and 0 <= pt[0] < pt[1],
             f"partition must be (i, n) with 0 <= i < n <= 1024, got {pt!r}")
        try:
            from ..predicted_paths import PathSettings
            PathSettings(horizon_s=self.path_horizon_s, step_s=self.path_step_s).validate()
        except ValueError as exc:
            raise ConfigError(str(exc).replace("horizon_s", "path_horizon_s").replace("step_s", "path_step_s")) \
                from None
        try:
            RegionParams(**self.region).validate()
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"region: {exc}") from None
        return self

    def to_dict(self) -> dict:
        return asdict(self)
