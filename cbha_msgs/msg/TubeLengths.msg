# Lengths of every tube of the CBHA, measured (string sensors) or commanded (setpoints).
# header.stamp: time of measurement (or of the command); header.frame_id: base frame of the arm.
std_msgs/Header header

# Tube lengths [m], segment-major: [l11, l12, l13, l21, l22, l23] for two segments
# (tube j of segment i sits at angle 120 deg * (j - 1) about the segment axis).
float64[] lengths
