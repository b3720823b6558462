# Status of one resolved-rate IK cycle (eq. 7), in the spirit of MoveIt Servo's status codes.
int8 OK = 0                   # tracking the setpoint
int8 WAITING_FOR_SETPOINT = 1 # no setpoint received yet: holding the measured lengths
int8 STALE_SETPOINT = 2       # newest setpoint older than the timeout: decelerating, then holding
int8 NO_FEEDBACK = 3          # no (or stale) measured tube lengths: holding the last command
int8 NEAR_SINGULARITY = 4     # J badly conditioned: damped least squares active
int8 TUBE_LIMIT = 5           # a tube is at a length limit: command clamped
int8 RATE_LIMITED = 6         # the step was scaled down to respect the tube-rate limit
int8 UNREACHABLE = 7          # the target lies outside the workspace: converging to the closest point
int8 INVALID_INPUT = 8        # NaN/Inf, wrong-sized, implausible or badly stamped input rejected: holding
int8 DUPLICATE_DRIVER = 9     # more than one publisher of measured lengths: holding the last command
int8 TRACKER_LOST = 10        # feedback tracker: no tracker frame for the timeout: on the model + last bias
# Servo streaming (servo/twist, servo/pose), in the spirit of MoveIt Servo's status:
int8 DECELERATING = 11        # servo command stale (servo.command_timeout_s) or zero: velocity ramping to 0
int8 HALTED = 12              # servo stopped: holding the last servo target
int8 POSE_ACHIEVED = 13       # servo/pose target reached within servo.pose_tolerance_m: holding it

std_msgs/Header header
# Most severe condition of this cycle: one of the constants above.
int8 code
# Human-readable reason for the code.
string message

# Task-space error x_d - x: [theta_x, theta_y] in rad, [x, y, z] in m (position-only task: tilt is 0).
float64[] task_error
# Norm of the position error [m].
float64 position_error
# Condition number of the weighted Jacobian J W^-1/2 [-] and Yoshikawa manipulability sqrt(det(J J^T)).
float64 condition_number
float64 manipulability
# Damping lambda used in the damped least-squares solve [-] (0 = plain pseudo-inverse).
float64 damping

# Per tube (TubeLengths order): true where the command is at the lower / upper length limit.
bool[] at_lower_limit
bool[] at_upper_limit
# Scale applied to the whole step by the tube-rate limit (1 = not limited) [-].
float64 rate_scale

# Measured period since the previous cycle [s] and compute time of this cycle [s].
float64 cycle_period
float64 compute_time
