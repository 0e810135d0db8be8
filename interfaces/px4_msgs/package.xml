<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>px4_msgs</name>
  <version>0.1.0</version>
  <description>PX4's uORB messages as the uXRCE-DDS client sends and receives them (the subset the safemav
    px4_dds link uses): names, fields, types and order as PX4's msg/ definitions, comments stripped.
    Source and versions: SOURCE.md; regenerate with tools/safemav_tools/px4_msgs_sync.py.</description>
  <maintainer email="safemav@example.org">safemav developers</maintainer>
  <license>BSD-3-Clause</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
