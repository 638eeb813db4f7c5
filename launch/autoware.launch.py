"""Launch the driving_intention predictor in an Autoware stack (full ROS 2 installs with Autoware's messages:
launch / launch_ros are not on PyPI).

The Autoware mode (input_type tracked_objects): the tracker's TrackedObjects in, PredictedObjects out where
Autoware's planning reads its prediction (in place of map_based_prediction), the package's own
VehicleIntentionArray beside it.

    ros2 launch driving_intention autoware.launch.py                   # the map from /map/vector_map
    ros2 launch driving_intention autoware.launch.py lane_map_file:=/path/to/autoware_map_folder   # a start map too
    ros2 launch driving_intention autoware.launch.py vector_map_topic:="" lane_map_file:=/path/to/lanelet2_map.osm \
        lanelet2_origin:=35.68,139.77                                   # a file only: never replaced
    ros2 launch driving_intention autoware.launch.py use_lifecycle:=true    # managed node, unconfigured
    ros2 launch driving_intention autoware.launch.py --show-args           # every argument, described

Set ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_DOMAIN_ID in the environment as your system requires.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node

NODE_NAME = "driving_intention_predictor"

ARGUMENTS = (
    ("params_file", os.path.join(get_package_share_directory("driving_intention"), "config", "predictor.yaml"),
     "parameter file of the predictor (/**: ros__parameters); the arguments below override it"),
    ("vector_map_topic", "/map/vector_map",
     "topic of Autoware's Lanelet2 map (autoware_map_msgs/LaneletMapBin, latched, from Autoware's map loader): each "
     "map there replaces the predictor's (docs/lanelet2.md); empty = none (then the map is lane_map_file's only)"),
    ("lane_map_file", "", "lane map to start with: an Autoware map folder (lanelet2_map.osm + "
                          "map_projector_info.yaml), a Lanelet2 map (.osm, with lanelet2_origin) or a YAML/JSON lane "
                          "map, absolute or relative to the package's config/; empty with vector_map_topic set = none "
                          "(every vehicle is answered STATUS_OFF_MAP until the vector map arrives); empty without = "
                          "the parameter file's lane_map_file (by default the bundled US-101 map)"),
    ("lanelet2_origin", "", "latitude,longitude of the UTM origin of a Lanelet2 lane_map_file (.osm), e.g. "
                            "35.68,139.77 (the map_projector_info of Autoware's map); empty = the parameter "
                            "file's lanelet2_origin (docs/lanelet2.md)"),
    ("model_file", "", "model file (.npz); empty = the parameter file's model_file (by default the bundled "
                       "config/models/default.npz)"),
    ("input_topic", "/perception/object_recognition/tracking/objects",
     "topic of Autoware's autoware_perception_msgs/TrackedObjects (the multi-object tracker's output)"),
    ("predicted_objects_topic", "/perception/object_recognition/objects",
     "topic the autoware_perception_msgs/PredictedObjects go to (every tracked object, a path per intention for "
     "each vehicle)"),
    ("output_topic", "/perception/object_recognition/prediction/vehicle_intentions",
     "topic of the package's VehicleIntentionArray (the vehicles' intention probabilities and paths)"),
    ("vehicle_labels", "car,truck,bus,trailer,motorcycle",
     "comma-separated ObjectClassification label names whose objects are predicted; the others get a "
     "constant-velocity path"),
    ("use_lifecycle", "false", "true: start the managed node predictor_lifecycle (unconfigured; bring it up with "
                               "configure / activate, e.g. from a lifecycle manager); false: the plain predictor"),
    ("use_sim_time", "false", "take ROS time from /clock (rosbag play --clock, a simulator); the predictor's "
                              "own timing comes from message stamps either way"),
    ("log_level", "info", "log level of the node: debug, info, warn, error or fatal"),
)


def _true(text: str) -> bool:
    return text.strip().lower() in ("true", "1", "yes")


def _predictor(context):
    arg = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    overrides = {"use_sim_time": _true(arg["use_sim_time"]), "input_type": "tracked_objects",
                 "input_topic": arg["input_topic"], "predicted_objects_topic": arg["predicted_objects_topic"],
                 "output_topic": arg["output_topic"], "vehicle_labels": arg["vehicle_labels"]}
    for key in ("model_file", "lane_map_file"):
        if arg[key]:
            overrides[key] = arg[key]
    if arg["vector_map_topic"].strip():
        overrides["vector_map_topic"] = arg["vector_map_topic"].strip()
        overrides.setdefault("lane_map_file", "")      # not the parameter file's map: Autoware's comes on the topic
    if arg["lanelet2_origin"].strip():
        overrides["lanelet2_origin"] = [float(v) for v in arg["lanelet2_origin"].split(",")]
    common = dict(package="driving_intention", name=NODE_NAME, namespace="", output="screen", emulate_tty=True,
                  parameters=[arg["params_file"], overrides],
                  arguments=["--ros-args", "--log-level", arg["log_level"]])
    if _true(arg["use_lifecycle"]):
        return [LifecycleNode(executable="predictor_lifecycle", **common)]
    return [Node(executable="predictor", **common)]


def generate_launch_description():
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=desc) for name, default, desc in ARGUMENTS]
        + [OpaqueFunction(function=_predictor)])
