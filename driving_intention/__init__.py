"""driving_intention: lane-change intention prediction with per-intention HMMs.

The core (lanes, features, windows, samples, models, evaluation, datasets) is plain Python +
numpy and never imports rclpy; the ROS 2 shell lives in driving_intention.ros.
"""
__version__ = "0.3.0"
