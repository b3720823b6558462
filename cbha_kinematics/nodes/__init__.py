"""The ROS layer: one thin rclpy node per module (``ros2 run cbha_kinematics <node>``) and their shared glue.

``common`` holds what every node shares (QoS, parameter declaration, message conversion, run_node); a node
imports the core and ``common``, never the application layer (``cbha_kinematics.cli``).
"""

import signal as _signal
import sys as _sys
from pathlib import Path as _Path

# A node process must not die of a SIGINT/SIGTERM that arrives while it is still importing (`cbha run` stops
# the others at once when one node fails at start-up; the driver was killed mid-import, exit -2): in a node
# executable the signal is noted here, before the node module's imports, and run_node stops cleanly right
# after start-up (common.stop_on_signals reads EARLY_STOP). Other programs importing this package keep
# their own Ctrl-C.
EARLY_STOP = [False]
_NODE_EXECUTABLES = {"driver_node", "fk_node", "ik_node", "recorder_node", "suite_node", "trajectory_node",
                     "view_node"}


def _note_early_stop(_signum: int, _frame: object) -> None:
    EARLY_STOP[0] = True


if _Path(_sys.argv[0]).name in _NODE_EXECUTABLES:
    for _s in (_signal.SIGINT, _signal.SIGTERM):
        _signal.signal(_s, _note_early_stop)

__all__ = [
    "bag_player", "bag_player_args", "common", "driver_node", "fk_node", "ik_node", "recorder_node",
    "suite_node", "trajectory_node", "view_node",
]
