# One desired-trajectory sample for the IK node: x_d and its time derivative (eq. 7).
# header.stamp: time at which the tip should be at `position`; stale setpoints are detected from it.
std_msgs/Header header

# Desired tip position [m] and velocity [m/s] in header.frame_id.
geometry_msgs/Point position
geometry_msgs/Vector3 velocity

# Optional desired tilt vector, as in TipPose (used by the 5-DOF task only when has_tilt is true) [rad],
# and its rate [rad/s].
bool has_tilt
float64 theta_x
float64 theta_y
float64 theta_x_rate
float64 theta_y_rate

# Name of the trajectory this sample belongs to (e.g. "circle") and its time since start [s].
string trajectory_name
float64 trajectory_time
