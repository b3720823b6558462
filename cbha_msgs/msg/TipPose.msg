# 5-DOF tip pose chi = [theta_x, theta_y, x, y, z] of the paper's eq. 4 (no torsion: theta_z = 0).
# header.stamp: stamp of the tube-length measurement the pose was computed from.
# header.frame_id: the frame the pose is expressed in (arm base, or world when a mount is set).
std_msgs/Header header
# Frame attached to the tip (end plate of the last segment).
string child_frame_id

# Tilt of the tip z axis a = (a_x, a_y, a_z) [rad]: theta_x = atan2(-a_y, a_z), theta_y = atan2(a_x, a_z).
float64 theta_x
float64 theta_y
# Tip position [m].
geometry_msgs/Point position
# Unit vector of the tip z axis in header.frame_id [-].
geometry_msgs/Vector3 z_axis
