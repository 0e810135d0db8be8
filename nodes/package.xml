<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>safemav</name>
  <version>0.1.0</version>
  <description>safemav onboard nodes: estimation, tracking, mission, MPC, NMPC, allocation, fault identification, arm, MAVLink, simulator, recording.</description>
  <maintainer email="safemav@example.org">safemav developers</maintainer>
  <license>BSD-3-Clause</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>safemav_interfaces</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>px4_msgs</exec_depend>  <!-- interfaces/px4_msgs: the px4_dds link -->
  <!-- Python, from the distribution (rosdep keys); tests/unit/test_package_manifest.py keeps this list whole -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-serial</exec_depend>
  <!-- Python, from pip with tools/requirements-onboard.txt (README, "On the real onboard computer"): casadi,
       daqp, numba, pymavlink, eclipse-zenoh, mcap, mcap-ros2-support, rosbags; the pins are tested there -->
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
