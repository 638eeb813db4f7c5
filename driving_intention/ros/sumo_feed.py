"""The ROS 2 node ``sumo_feed``: a live simulated V2X feed from Eclipse SUMO.

Runs the scenario of simulate.py through libsumo and publishes, per 0.1 s simulation step, one
TrackedVehicleArray with every vehicle on the road (centre poses, stamps = simulation time +
simulate.TIME_BASE), a rosgraph_msgs/Clock on /clock with the same time, and once, latched
(reliable, transient local, depth 1), the lane map as JSON (LaneMap.to_dict) in a std_msgs/String
-- what the predictor's ``lane_map`` subscription expects. It paces the simulation at ``rate`` x
real time (``rate`` <= 0: as fast as it can) and exits at the end of the simulation or on
SIGINT / SIGTERM.
"""
from __future__ import annotations

import json
import math
import signal
import sys
import tempfile
import time

import rclpy
from builtin_interfaces.msg import Time
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from driving_intention_msgs.msg import TrackedVehicleArray

from .. import ros_env
from ..simulate import Simulation, SimulationError
from .convert import make_tracked_array

# name: (default, description)
PARAMETERS = {
    "minutes": (5.0, "simulated time after the warm-up [min]"),
    "seed": (1, "SUMO random seed (the same seed gives the same traffic)"),
    "rate": (1.0, "pace as a multiple of real time; <= 0 = as fast as possible"),
    "warmup_s": (0.0, "simulated seconds run before publishing starts (fills the road)"),
    "topic": ("tracked_vehicles", "topic of the TrackedVehicleArray output"),
    "frame_id": ("map", "frame of the poses and of the published lane map"),
    "publish_clock": (True, "publish rosgraph_msgs/Clock on /clock"),
    "lane_map_topic": ("lane_map", "latched std_msgs/String with the lane map as JSON; empty = none"),
    "out_dir": ("", "folder for the generated SUMO files; empty = a temporary folder removed at exit"),
    "linger_s": (0.5, "wall seconds to stay up after the last step so subscribers get the last messages"),
    "wait_for_subscribers": (0, "publish the first step only once this many subscribers are matched on topic"),
}


class StartupError(Exception):
    pass


class SumoFeed(Node):
    def __init__(self, **kwargs):
        super().__init__("sumo_feed", **kwargs)
        for name, (default, _) in PARAMETERS.items():
            self.declare_parameter(name, default)
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        for k in ("minutes", "rate", "warmup_s", "linger_s"):
            v = p[k]
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise StartupError(f"parameter {k} must be a number, got {v!r}")
        if p["minutes"] <= 0:
            raise StartupError(f"parameter minutes must be positive, got {p['minutes']!r}")
        if p["warmup_s"] < 0 or p["linger_s"] < 0:
            raise StartupError("parameters warmup_s / linger_s must be >= 0")
        for k in ("seed", "wait_for_subscribers"):
            if not isinstance(p[k], int) or isinstance(p[k], bool):
                raise StartupError(f"parameter {k} must be an integer, got {p[k]!r}")
        if not isinstance(p["topic"], str) or not p["topic"]:
            raise StartupError("parameter topic must be a non-empty string")
        self.params = p
        self._tmp = None
        out = p["out_dir"]
        if not out:
            self._tmp = tempfile.TemporaryDirectory(prefix="sumo_feed-")
            out = self._tmp.name
        try:
            self.sim = Simulation(out, float(p["minutes"]), int(p["seed"]), float(p["warmup_s"]))
        except (SimulationError, OSError, ValueError) as exc:
            if self._tmp is not None:
                self._tmp.cleanup()
            raise StartupError(f"cannot build the SUMO scenario: {exc}") from None
        reliable = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                              history=HistoryPolicy.KEEP_LAST, depth=20)
        self.pub = self.create_publisher(TrackedVehicleArray, p["topic"], reliable)
        self.clock_pub = self.create_publisher(Clock, "/clock", reliable) if p["publish_clock"] else None
        self.map_pub = None
        if p["lane_map_topic"]:
            latched = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                                 history=HistoryPolicy.KEEP_LAST, depth=1)
            self.map_pub = self.create_publisher(String, p["lane_map_topic"], latched)
        self.steps = 0

    def publish_lane_map(self) -> None:
        if self.map_pub is None:
            return
        d = self.sim.lane_map.to_dict()
        d["frame_id"] = self.params["frame_id"]
        self.map_pub.publish(String(data=json.dumps(d)))

    def run(self) -> None:
        """Step, publish and pace until the simulation ends or the context shuts down."""
        p = self.params
        self.sim.start()
        self.publish_lane_map()
        self.sim.warm_up()
        lm = self.sim.lane_map
        self.get_logger().info(
            f"sumo_feed ready: {p['minutes']:g} min of SUMO traffic (seed {p['seed']}, rate {p['rate']:g}) on "
            f"{self.pub.topic_name}, lane map {lm.name!r} ({len(lm.lanes)} lanes) on "
            f"{self.map_pub.topic_name if self.map_pub else '(none)'}")
        need = int(p["wait_for_subscribers"])
        if need > 0 and self.pub.get_subscription_count() < need:
            self.get_logger().info(f"waiting for {need} subscriber(s) on {self.pub.topic_name}")
            while rclpy.ok() and self.pub.get_subscription_count() < need:
                rclpy.spin_once(self, timeout_sec=0.05)
        rate = float(p["rate"])
        wall0 = sim0 = None
        while rclpy.ok():
            frame = self.sim.step()
            if frame is None:
                break
            sec, nanosec = frame.stamp_parts
            if self.clock_pub is not None:
                self.clock_pub.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))
            msg = make_tracked_array(frame.stamp, p["frame_id"], frame.ids, frame.x, frame.y, frame.heading,
                                     frame.speed, frame.length, frame.width)
            msg.header.stamp = Time(sec=sec, nanosec=nanosec)
            self.pub.publish(msg)
            self.steps += 1
            rclpy.spin_once(self, timeout_sec=0)
            if rate > 0:
                if wall0 is None:
                    wall0, sim0 = time.monotonic(), frame.t
                delay = wall0 + (frame.t - sim0) / rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)

    def close(self) -> None:
        self.sim.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def main(argv=None) -> int:
    argv = sys.argv if argv is None else argv
    problem = ros_env.startup_problem()
    if problem:
        print(f"sumo_feed: refusing to start: {problem}", file=sys.stderr)
        return 2
    try:
        rclpy.init(args=argv)
    except Exception as exc:  # noqa: BLE001 - bad --ros-args: one line, no traceback
        print(f"sumo_feed: cannot initialise ROS: {exc}", file=sys.stderr)
        return 2
    stop = {"sig": None}

    def on_term(signum, frame):
        stop["sig"] = signum
        rclpy.try_shutdown()

    signal.signal(signal.SIGTERM, on_term)
    node = None
    code = 0
    finished = False
    try:
        node = SumoFeed()
        node.run()
        finished = rclpy.ok()
        if finished and node.params["linger_s"] > 0:
            end = time.monotonic() + float(node.params["linger_s"])
            while rclpy.ok() and time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.05)
    except StartupError as exc:
        print(f"sumo_feed: start-up failed: {exc}", file=sys.stderr)
        code = 2
    except SimulationError as exc:
        print(f"sumo_feed: simulation failed: {exc}", file=sys.stderr)
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:  # noqa: BLE001 - a publish after shutdown (signal during a step)
        if rclpy.ok():
            raise
        print(f"sumo_feed: stopped during a step ({type(exc).__name__})", file=sys.stderr)
    finally:
        if node is not None:
            how = "simulation finished" if finished else "interrupted"
            text = f"{how} after {node.steps} published steps"
            if rclpy.ok():
                node.get_logger().info(text)
            else:
                print(f"[sumo_feed] {text}", file=sys.stderr)
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
