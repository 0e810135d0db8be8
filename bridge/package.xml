<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>safemav_bridge</name>
  <version>0.1.0</version>
  <description>safemav Zenoh bridge (onboard telemetry out, authenticated validated commands in, link-loss policy) and the ground-station client.</description>
  <maintainer email="safemav@example.org">safemav developers</maintainer>
  <license>BSD-3-Clause</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>safemav</exec_depend>
  <exec_depend>safemav_interfaces</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>openssl</exec_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
