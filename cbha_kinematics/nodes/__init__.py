"""The ROS layer: one thin rclpy node per module (``ros2 run cbha_kinematics <node>``) and their shared glue.

``common`` holds what every node shares (QoS, parameter declaration, message conversion, run_node); a node
imports the core and ``common``, never the application layer (``cbha_kinematics.cli``).
"""

__all__ = [
    "bag_player", "bag_player_args", "common", "driver_node", "fk_node", "ik_node", "recorder_node",
    "trajectory_node", "view_node",
]
