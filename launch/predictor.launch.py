"""Launch the driving_intention predictor (full ROS 2 installs: launch / launch_ros are not on PyPI).

    ros2 launch driving_intention predictor.launch.py                        # config/predictor.yaml
    ros2 launch driving_intention predictor.launch.py namespace:=perception use_sim_time:=true \
        input_topic:=/perception/object_recognition/tracking/vehicles output_topic:=intentions \
        model_file:=/path/to/model.npz lane_map_file:=/path/to/lanes.yaml log_level:=debug
    ros2 launch driving_intention predictor.launch.py lifecycle:=true        # managed node, unconfigured
    ros2 launch driving_intention predictor.launch.py --show-args            # every argument, described

Set ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_DOMAIN_ID in the environment as your system requires.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

NODE_NAME = "driving_intention_predictor"
# the node's own topic names (config/predictor.yaml); input_topic / output_topic remap them
INPUT_TOPIC = "tracked_vehicles"
OUTPUT_TOPIC = "vehicle_intentions"

ARGUMENTS = (
    ("params_file", os.path.join(get_package_share_directory("driving_intention"), "config", "predictor.yaml"),
     "parameter file of the predictor (/**: ros__parameters); the arguments below override it"),
    ("use_sim_time", "false", "take ROS time from /clock (rosbag play --clock, a simulator); the predictor's "
                              "own timing comes from message stamps either way"),
    ("namespace", "", "namespace of the node and of its relative topics (input, output, markers, lane map)"),
    ("log_level", "info", "log level of the node: debug, info, warn, error or fatal"),
    ("model_file", "", "model file (.npz); empty = the parameter file's model_file (by default the bundled "
                       "config/models/default.npz)"),
    ("lane_map_file", "", "lane map (YAML/JSON, absolute or relative to the package's config/); empty = the "
                          "parameter file's lane_map_file"),
    ("lanelet2_origin", "", "latitude,longitude of the UTM origin of a Lanelet2 lane_map_file (.osm), e.g. "
                            "35.68,139.77; empty = the parameter file's lanelet2_origin (docs/lanelet2.md)"),
    ("input_topic", INPUT_TOPIC, "topic the TrackedVehicleArray input comes on (a remap of tracked_vehicles)"),
    ("output_topic", OUTPUT_TOPIC, "topic the VehicleIntentionArray output goes to (a remap of vehicle_intentions)"),
    ("lifecycle", "false", "true: start the managed node predictor_lifecycle (unconfigured; bring it up with "
                           "configure / activate, e.g. from a lifecycle manager); false: the plain predictor"),
)


def _predictor(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    overrides = {"use_sim_time": arg["use_sim_time"].strip().lower() in ("true", "1", "yes")}
    for key in ("model_file", "lane_map_file"):
        if arg[key]:
            overrides[key] = arg[key]
    if arg["lanelet2_origin"].strip():
        overrides["lanelet2_origin"] = [float(v) for v in arg["lanelet2_origin"].split(",")]
    remaps = [(a, b) for a, b in ((INPUT_TOPIC, arg["input_topic"]), (OUTPUT_TOPIC, arg["output_topic"])) if a != b]
    common = dict(package="driving_intention", name=NODE_NAME, namespace=arg["namespace"], output="screen",
                  emulate_tty=True, parameters=[arg["params_file"], overrides], remappings=remaps,
                  arguments=["--ros-args", "--log-level", arg["log_level"]])
    if arg["lifecycle"].strip().lower() in ("true", "1", "yes"):
        return [LifecycleNode(executable="predictor_lifecycle", **common)]
    return [Node(executable="predictor", **common)]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=desc) for name, default, desc in ARGUMENTS]
        + [OpaqueFunction(function=_predictor)])
