# tf2_msgs/TFMessage as ROS 2 Jazzy defines it, for machines without a tf2_msgs package (no PyPI wheel
# exists). The definition is identical to Jazzy's, so the type hash (RIHS01) is too: real RViz / tf2 read
# our /tf. scripts/setup.sh builds this package only where no tf2_msgs is installed (docs/tf.md).
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
