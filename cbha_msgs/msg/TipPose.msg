# 5-DOF tip pose chi = [theta_x, theta_y, x, y, z] of the paper's eq. 4 (no torsion: theta_z = 0).
# header.stamp: stamp of the tube-length measurement the pose was computed from.
# header.frame_id: the frame the pose is expressed in (arm base, or world when a mount is set).
std_msgs/Header header
# Frame attached to the tip (end plate of the last segment).
string child_frame_id

# Tilt vector of the tip z axis a = (a_x, a_y, a_z) [rad] (docs/kinematics.md, eq. 4):
# (theta_x, theta_y) = phi * (a_x, a_y) / sqrt(a_x^2 + a_y^2), phi = angle between a and the base z axis;
# for one segment theta_x = kappa*s*cos(beta), theta_y = kappa*s*sin(beta).
float64 theta_x
float64 theta_y
# Tip position [m].
geometry_msgs/Point position
# Unit vector of the tip z axis in header.frame_id [-].
geometry_msgs/Vector3 z_axis
