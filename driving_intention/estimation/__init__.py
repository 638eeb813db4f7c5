"""State estimation under noisy positions, without ROS -- one room per concern:

* `error_model` -- ErrorModel: the position, heading and speed errors of real feeds (a tracker's white error,
  a GNSS unit's drift), which re-observe clean tracks for training, evaluation and noisy bags (LEVELS);
* `noise`       -- how noisy a vehicle's track is at a time: its white and drifting position error and heading
  error, from its own observations and the covariance its messages report;
* `map_matching` -- the lane a noisy vehicle is in: a lane that does not flip when a position crosses a line
  and comes back, a vehicle slightly off the road kept on the map;
* `state`       -- the state a window ends in, where the predicted paths start.

The windows' states themselves are resample.py's rule (the same offline and live). This module is the facade:
import from here.
"""
from .error_model import LEVELS, ErrorModel, ErrorModelError, gauss_markov, level, reobserve, vehicle_rng
from .map_matching import margin, stick, stick_series
from .noise import Noise, estimate
from .state import ahead, lag_s

__all__ = ["LEVELS", "ErrorModel", "ErrorModelError", "gauss_markov", "level", "reobserve", "vehicle_rng", "margin",
           "stick", "stick_series", "Noise", "estimate", "ahead", "lag_s"]
