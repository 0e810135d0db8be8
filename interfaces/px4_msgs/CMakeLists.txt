cmake_minimum_required(VERSION 3.8)
project(px4_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)

# Every msg/*.msg (tools/safemav_tools/px4_msgs_sync.py writes the set; no list to keep in step).
file(GLOB _px4_msg_files RELATIVE "${CMAKE_CURRENT_SOURCE_DIR}" CONFIGURE_DEPENDS "msg/*.msg")
list(SORT _px4_msg_files)
rosidl_generate_interfaces(${PROJECT_NAME} ${_px4_msg_files})

ament_export_dependencies(rosidl_default_runtime)
ament_package()
