"""The live prediction cycle without ROS (the node's core), one room per concern:

* `config`     -- OnlineConfig, the cycle's settings, checked once;
* `validation` -- Batch (one message's observations), the stamp gate, per-vehicle input checks;
* `history`    -- per-vehicle observations and the ring of grid rows, in arrays by slot;
* `input_monitor` -- InputMonitor: the share of answered vehicles whose input lies outside the
  model's training ranges (the out-of-distribution warning);
* `noise_monitor` -- NoiseMonitor: the feed's position error beside the model's training (the warning
  when a feed is noisier than anything the model saw);
* `predictor`  -- OnlinePredictor: observations in, the cycle, answers out.

This module is the facade: import from here.
"""
from .config import ConfigError, OnlineConfig
from .history import UNKNOWN, VehicleHistory
from .input_monitor import Alert, InputMonitor
from .noise_monitor import NoiseMonitor
from .predictor import (KEEP, LEFT, RIGHT, STATUS_INSUFFICIENT_HISTORY, STATUS_INVALID_INPUT, STATUS_OFF_MAP,
                        STATUS_OK, Answer, OnlinePredictor, limit_blas_threads)
from .validation import Batch, StampGate, vehicle_reasons

__all__ = ["ConfigError", "OnlineConfig", "UNKNOWN", "VehicleHistory", "Alert", "InputMonitor", "NoiseMonitor", "KEEP", "LEFT", "RIGHT",
           "STATUS_INSUFFICIENT_HISTORY", "STATUS_INVALID_INPUT", "STATUS_OFF_MAP", "STATUS_OK", "Answer",
           "OnlinePredictor", "limit_blas_threads", "Batch", "StampGate", "vehicle_reasons"]
