"""IK status codes, mirrored from cbha_msgs/msg/IKStatus.msg (pure: the core uses them without ROS).

test/test_interfaces.py checks that these values equal the generated message constants.
"""

from enum import IntEnum


class IKStatusCode(IntEnum):
    """What one resolved-rate cycle did (MoveIt Servo style: one code, the most severe condition)."""

    OK = 0
    WAITING_FOR_SETPOINT = 1
    STALE_SETPOINT = 2
    NO_FEEDBACK = 3
    NEAR_SINGULARITY = 4
    TUBE_LIMIT = 5
    RATE_LIMITED = 6
    UNREACHABLE = 7
    INVALID_INPUT = 8
    DUPLICATE_DRIVER = 9
    TRACKER_LOST = 10
    DECELERATING = 11
    HALTED = 12
    POSE_ACHIEVED = 13
