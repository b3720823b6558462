# How a path of trajectory/path (nav_msgs/Path) ended: the same fields as the result of
# cbha_msgs/action/FollowTipTrajectory (same code values).
std_msgs/Header header

int32 SUCCESSFUL = 0
int32 INVALID_GOAL = -1
int32 PATH_TOLERANCE_VIOLATED = -4
int32 GOAL_TOLERANCE_VIOLATED = -5
int32 DRIVER_FAULT = -10
int32 PREEMPTED = -11
int32 CANCELED = -12

# One of the codes above, and why (empty on success).
int32 error_code
string error_string
# Tip error |FK(measured tube lengths) - desired| over the path (the approach excluded): mean, maximum and at
# the end [m]; the number of measurements in them [-]; time from the start of the path's execution [s].
float64 mean_error_m
float64 max_error_m
float64 final_error_m
uint32 samples
float64 duration_s
