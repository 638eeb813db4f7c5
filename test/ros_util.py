"""Test-side ROS helpers: a client node that publishes input and collects the predictor's output."""
from __future__ import annotations

import subprocess
import time
import uuid

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from driving_intention_msgs.msg import TrackedVehicleArray, VehicleIntentionArray
from nav_msgs.msg import Odometry
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

RELIABLE = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
                      history=HistoryPolicy.KEEP_LAST, depth=1000)


def topics():
    """Unique topic names for one test, so tests never hear each other."""
    ns = "/t" + uuid.uuid4().hex[:10]
    return {"input_topic": f"{ns}/tracked", "odometry_topic": f"{ns}/odom", "output_topic": f"{ns}/intentions",
            "markers_topic": f"{ns}/markers", "diagnostics_topic": f"{ns}/diagnostics"}


class Client:
    def __init__(self, t: dict, input_type: str = "tracked_vehicles"):
        self.node = rclpy.create_node("test_client_" + uuid.uuid4().hex[:6])
        self.answers: list[VehicleIntentionArray] = []
        self.diags: list[DiagnosticArray] = []
        self.node.create_subscription(VehicleIntentionArray, t["output_topic"], self.answers.append, RELIABLE)
        self.node.create_subscription(DiagnosticArray, t["diagnostics_topic"], self.diags.append, 100)
        if input_type == "odometry":
            self.pub = self.node.create_publisher(Odometry, t["odometry_topic"], RELIABLE)
        else:
            self.pub = self.node.create_publisher(TrackedVehicleArray, t["input_topic"], RELIABLE)

    def wait_matched(self, timeout=20.0, settle=0.0):
        """Until the predictor's input subscription and its output publisher are seen; then spin ``settle``
        seconds more: the output publisher matches our subscription too (on a loaded machine after its
        first answer otherwise)."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            rclpy.spin_once(self.node, timeout_sec=0.05)
            if self.pub.get_subscription_count() > 0 and self.node.count_publishers(self.answers_topic()) > 0:
                self.spin(settle)
                return
        raise TimeoutError("predictor did not match the test client")

    def answers_topic(self):
        return [s for s in self.node.subscriptions if s.msg_type is VehicleIntentionArray][0].topic_name

    def publish(self, msg, spin=0.0):
        self.pub.publish(msg)
        self.spin(spin)

    def spin(self, seconds=0.0):
        end = time.time() + seconds
        rclpy.spin_once(self.node, timeout_sec=0)
        while time.time() < end:
            rclpy.spin_once(self.node, timeout_sec=0.01)

    def wait_answers(self, n, timeout=20.0):
        deadline = time.time() + timeout
        while len(self.answers) < n and time.time() < deadline:
            rclpy.spin_once(self.node, timeout_sec=0.05)
        return self.answers

    def close(self):
        self.node.destroy_node()


def by_id(answer: VehicleIntentionArray) -> dict:
    return {v.id: v for v in answer.intentions}


def probs(v) -> np.ndarray:
    return np.array([v.probability_left, v.probability_right, v.probability_keep], dtype=np.float64)


def ngsim_lane_y(lane: int) -> float:
    """Centre of NGSIM lane `lane` (1 = leftmost) in the map frame of the 12 ft lane map."""
    return -(lane - 0.5) * 3.6576


def odometry(vid: str, stamp: float, x: float, lane: int, speed: float = 12.0, frame: str = "map") -> Odometry:
    """A nav_msgs/Odometry of vehicle `vid` at `stamp`, driving along lane `lane` with heading 0."""
    from driving_intention.ros.convert import quat_of_yaw, sec_to_stamp
    m = Odometry()
    m.header.stamp = sec_to_stamp(stamp)
    m.header.frame_id = frame
    m.child_frame_id = vid
    m.pose.pose.position.x = float(x)
    m.pose.pose.position.y = ngsim_lane_y(lane)
    m.pose.pose.orientation = quat_of_yaw(0.0)
    m.twist.twist.linear.x = float(speed)
    return m


def call(node, srv_type, name: str, request, timeout: float = 20.0):
    """Call service ``name`` of type ``srv_type`` from ``node`` over DDS and return the response."""
    cli = node.create_client(srv_type, name)
    try:
        if not cli.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f"service {name} not available after {timeout} s")
        fut = cli.call_async(request)
        deadline = time.time() + timeout
        while not fut.done() and time.time() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        if not fut.done():
            raise TimeoutError(f"no response from {name} after {timeout} s")
        return fut.result()
    finally:
        node.destroy_client(cli)


def set_parameters(node, target: str, values: dict):
    """``ros2 param set`` over DDS: SetParameters on node ``target``; the list of SetParametersResult."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    return call(node, SetParameters, f"{target}/set_parameters", req).results


def get_parameters(node, target: str, names: list) -> dict:
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    res = call(node, GetParameters, f"{target}/get_parameters", GetParameters.Request(names=list(names)))
    return {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}


def run_to_exit(proc, timeout: float = 30.0):
    """(exit code or None if it was still running after ``timeout`` s and was stopped, its log) of a
    launcher.RosProcess started here: for start-ups that must fail."""
    proc.start()
    try:
        rc = proc.proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.stop()
        rc = None
    return rc, proc.log()
