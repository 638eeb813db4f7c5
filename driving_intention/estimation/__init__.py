"""State estimation under noisy positions, without ROS: the error model of real feeds (`error_model`).

This module is the facade: import from here.
"""
from .error_model import ErrorModel, ErrorModelError, gauss_markov

__all__ = ["ErrorModel", "ErrorModelError", "gauss_markov"]
