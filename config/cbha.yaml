# cbha: the single source of defaults for every node (ros2 run ... --ros-args --params-file) and the cbha CLI.
# SI units. The /** section is shared by all nodes; each node has its own section below.
/**:
  ros__parameters:
    geometry:
      segment_count: 2
      # Tube-circle radius r per segment [m]. Table 1: tube cross-section ~ volume/length
      # (1.52e5 mm^3 / 90 mm = 1689 mm^2, 2.046e5 / 125 = 1637 mm^2; ~1660 mm^2) -> tube diameter
      # ~46 mm; tube centres sit one tube radius (23 mm) inside the 107.8/2 = 53.9 mm segment radius:
      # r = 53.9 - 23.0 = 30.9 mm. (r = 53.9 mm makes the paper's circle unreachable: docs/kinematics.md.)
      tube_circle_radius_m: [0.0309, 0.0309]
      # Tube length limits [m] (Table 1: 90-125 mm).
      tube_length_min_m: 0.090
      tube_length_max_m: 0.125
      # Mount of the arm base in the world frame: pitch about the world y axis [rad]
      # (the Robotino-XT's 48 deg mount is 0.837758; 0 = poses in the arm's own base frame, as in the paper).
      mount_pitch_rad: 0.0
      # true: torsion-free segments Rz(b) Ry(ks) Rz(-b) (physical); false: the printed eq. 2 (paper reproduction).
      torsion_free: true
