cmake_minimum_required(VERSION 3.8)
project(cbha_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TubeLengths.msg"
  "msg/TubePressures.msg"
  "msg/TipPose.msg"
  "msg/TrajectorySetpoint.msg"
  "msg/IKStatus.msg"
  "msg/TipWaypoint.msg"
  "msg/TrajectoryOutcome.msg"
  "action/FollowTipTrajectory.action"
  DEPENDENCIES std_msgs geometry_msgs builtin_interfaces action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
