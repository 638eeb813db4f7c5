<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>driving_intention</name>
  <version>0.3.0</version>
  <description>
    Lane-change intention prediction (left / right / keep) for the vehicles around an autonomous
    vehicle: per-intention hidden Markov models over 4 s of tracked poses against a lane map.
  </description>
  <maintainer email="driving-intention@example.com">driving_intention developers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>driving_intention_msgs</depend>
  <depend>std_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>rosgraph_msgs</depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <!-- Not in rosdep's base keys: installed from PyPI (requirements.txt). -->
  <exec_depend>python3-hmmlearn-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
