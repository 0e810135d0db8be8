cmake_minimum_required(VERSION 3.8)
project(safemav_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/MotorCommands.msg"
  "msg/MotorHealth.msg"
  "msg/AttitudeThrust.msg"
  "msg/TargetState.msg"
  "msg/MissionState.msg"
  "msg/SolverStats.msg"
  "msg/ArmCommand.msg"
  "msg/FcuState.msg"
  "srv/Arm.srv"
  "srv/SetMissionMode.srv"
  "srv/InjectFault.srv"
  DEPENDENCIES std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
