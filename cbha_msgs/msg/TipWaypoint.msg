# One timed waypoint of a tip trajectory (cbha_msgs/action/FollowTipTrajectory), in the arm's base frame.

# Tip position [m].
geometry_msgs/Point position
# true: also command the tip tilt (theta_x, theta_y) [rad] (tracked by the 5-DOF task, ik.task: pose).
bool has_tilt
float64 theta_x
float64 theta_y
# Time of this waypoint, measured from the first waypoint of the goal (strictly increasing) [s].
builtin_interfaces/Duration time_from_start
