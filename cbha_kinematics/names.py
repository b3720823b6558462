"""Every name of the suite, defined once: topics, frames, services, actions, nodes, gain presets.

Used by the nodes, the recorder, replay and validation, `cbha run` and launch/cbha_sim.launch.py, so a name
changes in one place. Message types per topic are ROS type names (strings): this module stays rclpy-free.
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
# Tracked tip (driver_node: simulated motion capture of the Cosserat plant's true tip; on hardware a tracker).
TIP_TRACKED = "/cbha/tip_pose_tracked"
# Topics only some configurations publish (TIP_TRACKED: driver.plant = cosserat with tracker.enabled).
OPTIONAL_TOPICS = frozenset({TIP_TRACKED})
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
    TIP_TRACKED: "geometry_msgs/msg/PoseStamped",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
}

# --- services ----------------------------------------------------------------------------------
# trajectory_node (std_srvs/srv/Trigger each): start the configured trajectory, stop it, select the
# configured trajectory.name without starting.
TRAJECTORY_START = "/cbha/trajectory/start"
TRAJECTORY_STOP = "/cbha/trajectory/stop"
TRAJECTORY_SELECT = "/cbha/trajectory/select"

# --- nodes -------------------------------------------------------------------------------------
RECORDER_NODE = "recorder_node"
DRIVER_NODE = "driver_node"
FK_NODE = "fk_node"
IK_NODE = "ik_node"
TRAJECTORY_NODE = "trajectory_node"
# The nodes of the closed loop in start order (`cbha run`, the launch file): the recorder first, so the bag
# holds the run from its first message; the producers last.
NODES = (RECORDER_NODE, DRIVER_NODE, FK_NODE, IK_NODE, TRAJECTORY_NODE)

# --- gain presets ------------------------------------------------------------------------------
# `--gains PRESET` (cbha run/ik/track) and the launch file's gains_preset: preset -> config/<file>.yaml
# overlaid on config/cbha.yaml ('' = none: cbha.yaml's own gains). Another name is read as config/<name>.yaml.
GAIN_PRESETS = {"none": "", "paper": "paper_gains"}
