"""Every name of the suite, defined once: topics, frames, services, actions, nodes, gain presets.

Used by the nodes, the recorder, replay and validation, `cbha run` and launch/cbha_sim.launch.py, so a name
changes in one place. Message types per topic are ROS type names (strings): this module stays rclpy-free.

Every topic, service and action name is relative to the node namespace: the constants are the full names in
the default namespace ``/cbha`` (what a bag of a default run holds); nodes create ``relative(NAME)``
(``setpoint``), so ``--ros-args -r __ns:=/arm1`` (``cbha run --namespace /arm1``, the launch file's
``namespace``) moves a whole arm to ``/arm1/...``. ``/diagnostics`` stays global (the ROS convention), its
statuses carry the arm as ``hardware_id``.
"""

import re

DEFAULT_NAMESPACE = "/cbha"

# Desired trajectory setpoints (trajectory_node -> ik_node).
SETPOINT = "/cbha/setpoint"
# The end of a setpoint stream (trajectory_node -> ik_node, std_msgs/Header stamped as the stream's last
# setpoint): no setpoint follows until the next trajectory or goal; under simulated time ik_node then does
# not wait for one (docs/simtime.md "The end of a setpoint stream").
SETPOINT_END = "/cbha/setpoint/end"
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
# Topics not in every run: TIP_TRACKED only with driver.plant = cosserat and tracker.enabled; SETPOINT_END
# only when a setpoint stream ends (not in a looping run, nor in bags recorded before it existed).
OPTIONAL_TOPICS = frozenset({TIP_TRACKED, SETPOINT_END})
# Diagnostics (every node), the ROS standard topic.
DIAGNOSTICS = "/diagnostics"

# Commands beyond the setpoint stream (docs/commands.md): a timed path executed like an action goal, and its
# outcome (trajectory_node); servo streaming for tele-operation and visual servoing (ik_node).
PATH = "/cbha/trajectory/path"
PATH_OUTCOME = "/cbha/trajectory/outcome"
SERVO_TWIST = "/cbha/servo/twist"
SERVO_POSE = "/cbha/servo/pose"

BASE_FRAME = "cbha_base"
TIP_FRAME = "cbha_tip"
WORLD_FRAME = "world"  # parent of cbha_base on /tf_static (geometry.mount_pitch_rad)
# TF (tf2_msgs/TFMessage, global names as in every ROS system): fk_node's frame chain and the static mount.
# The frames of an arm outside the default namespace carry its namespace as a prefix (tf_prefix, as
# robot_state_publisher's frame_prefix): /arm1 -> arm1/cbha_base ... arm1/cbha_tip; see frame().
TF = "/tf"
TF_STATIC = "/tf_static"


def frame_prefix(namespace: str) -> str:
    """Prefix of the arm's TF frame names: '' in the default namespace, else the namespace + '/'.

    ``frame_prefix('/cbha') == ''``, ``frame_prefix('/lab/arm1') == 'lab/arm1/'`` (no leading slash: tf2
    frame ids have none). The shared parent WORLD_FRAME has no prefix.
    """
    ns = namespace.strip("/")
    return "" if ns in ("", DEFAULT_NAMESPACE.strip("/")) else ns + "/"


def frame(name: str, namespace: str) -> str:
    """TF frame ``name`` (BASE_FRAME, TIP_FRAME, a segment_frame) of the arm in ``namespace``."""
    return frame_prefix(namespace) + name


def segment_frame(segment: int, segment_count: int) -> str:
    """TF frame at the end of segment ``segment`` (1-based): cbha_segment_<k>, the last one is cbha_tip."""
    return TIP_FRAME if segment == segment_count else f"cbha_segment_{segment}"

# Topic -> ROS message type name, for the recorder and replay.
TOPIC_TYPES: dict[str, str] = {
    SETPOINT: "cbha_msgs/msg/TrajectorySetpoint",
    SETPOINT_END: "std_msgs/msg/Header",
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
# What the recorder records by default: the suite's topics and the TF topics (docs/tf.md).
RECORDED_TYPES: dict[str, str] = {**TOPIC_TYPES, TF: "tf2_msgs/msg/TFMessage",
                                  TF_STATIC: "tf2_msgs/msg/TFMessage"}

# --- services ----------------------------------------------------------------------------------
# trajectory_node (std_srvs/srv/Trigger each): start the configured trajectory, stop it, select the
# configured trajectory.name without starting.
TRAJECTORY_START = "/cbha/trajectory/start"
TRAJECTORY_STOP = "/cbha/trajectory/stop"
TRAJECTORY_SELECT = "/cbha/trajectory/select"

# --- actions -----------------------------------------------------------------------------------
# trajectory_node: cbha_msgs/action/FollowTipTrajectory.
FOLLOW_TIP_TRAJECTORY = "/cbha/follow_tip_trajectory"

# --- nodes -------------------------------------------------------------------------------------
RECORDER_NODE = "recorder_node"
DRIVER_NODE = "driver_node"
FK_NODE = "fk_node"
IK_NODE = "ik_node"
TRAJECTORY_NODE = "trajectory_node"
# The nodes of the closed loop in start order (`cbha run`, the launch file): the recorder first, so the bag
# holds the run from its first message; the producers last.
NODES = (RECORDER_NODE, DRIVER_NODE, FK_NODE, IK_NODE, TRAJECTORY_NODE)
# The nodes one suite_node process can hold (`cbha run`'s default, launch use_composition:=true), in their
# start order (the driver, /clock's master under simulated time, first); the recorder is never composed.
COMPOSABLE_NODES = (DRIVER_NODE, FK_NODE, IK_NODE, TRAJECTORY_NODE)
SUITE_PROCESS = "suite_node"

# --- gain presets ------------------------------------------------------------------------------
# `--gains PRESET` (cbha run/ik/track) and the launch file's gains_preset: preset -> config/<file>.yaml
# overlaid on config/cbha.yaml ('' = none: cbha.yaml's own gains). Another name is read as config/<name>.yaml.
GAIN_PRESETS = {"none": "", "paper": "paper_gains"}


# --- namespaces --------------------------------------------------------------------------------
def relative(name: str) -> str:
    """The name a node creates: a default-namespace name made relative; a global name as it is.

    ``relative('/cbha/setpoint') == 'setpoint'``; ``relative('/diagnostics') == '/diagnostics'``.
    """
    prefix = DEFAULT_NAMESPACE + "/"
    return name[len(prefix):] if name.startswith(prefix) else name


def in_namespace(name: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """Full name of a suite name (default-namespace or relative) for the arm in ``namespace``.

    ``in_namespace('/cbha/setpoint', '/arm1') == '/arm1/setpoint'``; global names stay as they are.
    """
    rel = relative(name)
    if rel.startswith("/"):
        return rel
    return f"{normalize_namespace(namespace).rstrip('/')}/{rel}"


def normalize_namespace(namespace: str) -> str:
    """'/arm1', 'arm1', '/lab/arm1/' -> '/arm1', '/arm1', '/lab/arm1'; ValueError for an invalid ROS name."""
    parts = namespace.strip().strip("/").split("/")
    for part in parts:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", part):
            raise ValueError(f"namespace {namespace!r}: tokens are [A-Za-z_][A-Za-z0-9_]*, separated by '/' "
                             "(e.g. /arm1)")
    return "/" + "/".join(parts)


def hardware_id(namespace: str) -> str:
    """diagnostic_msgs hardware_id of the arm in ``namespace``: '/cbha' -> 'cbha', '/lab/a1' -> 'lab/a1'."""
    return namespace.strip("/") or DEFAULT_NAMESPACE.strip("/")
