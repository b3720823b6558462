"""Topic and frame names of the suite, defined once (nodes, recorder, replay and validation share them).

Message types per topic are listed as ROS type names (strings), so this module stays rclpy-free.
"""

# Desired trajectory setpoints (trajectory_node -> ik_node).
SETPOINT = "/cbha/setpoint"
# Commanded tube lengths (ik_node -> driver_node).
LENGTH_SETPOINT = "/cbha/tube_lengths/setpoint"
# Measured tube lengths (driver_node -> ik_node, fk_node) and the same as a JointState.
LENGTH_MEASURED = "/cbha/tube_lengths/measured"
JOINT_STATES = "/cbha/joint_states"
# Tube pressures (driver_node).
PRESSURES = "/cbha/tube_pressures"
# IK status every cycle (ik_node).
IK_STATUS = "/cbha/ik/status"
# Tip pose (fk_node): 5-DOF, PoseStamped, backbone markers.
TIP_POSE = "/cbha/tip_pose"
TIP_POSE_STAMPED = "/cbha/tip_pose_stamped"
BACKBONE_MARKERS = "/cbha/backbone_markers"
# Diagnostics (every node), the ROS standard topic.
DIAGNOSTICS = "/diagnostics"

BASE_FRAME = "cbha_base"
TIP_FRAME = "cbha_tip"

# Topic -> ROS message type name, for the recorder and replay.
TOPIC_TYPES: dict[str, str] = {
    SETPOINT: "cbha_msgs/msg/TrajectorySetpoint",
    LENGTH_SETPOINT: "cbha_msgs/msg/TubeLengths",
    LENGTH_MEASURED: "cbha_msgs/msg/TubeLengths",
    JOINT_STATES: "sensor_msgs/msg/JointState",
    PRESSURES: "cbha_msgs/msg/TubePressures",
    IK_STATUS: "cbha_msgs/msg/IKStatus",
    TIP_POSE: "cbha_msgs/msg/TipPose",
    TIP_POSE_STAMPED: "geometry_msgs/msg/PoseStamped",
    BACKBONE_MARKERS: "visualization_msgs/msg/MarkerArray",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
}
