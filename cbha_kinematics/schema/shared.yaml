# Parameters every node declares (config/cbha.yaml's '/**' section): the arm's geometry.
# Format: cbha_kinematics/parameters.py. ManipulatorGeometry's defaults are held equal to these by a test.
"/**":
  geometry:
    segment_count:
      type: int
      default_value: 2
      description: "number of segments [-]"
      read_only: true
      validation:
        bounds<>: [1, 8]
    tube_circle_radius_m:
      type: double_array
      default_value: [0.0309, 0.0309]
      description: "radius of the circle the three tube centres sit on, per segment [m]"
      read_only: true
      validation:
        bounds<>: [0.001, 0.5]
    tube_length_min_m:
      type: double
      default_value: 0.09
      description: "shortest tube length [m]"
      read_only: true
      validation:
        bounds<>: [0.001, 2.0]
    tube_length_max_m:
      type: double
      default_value: 0.125
      description: "longest tube length [m]"
      read_only: true
      validation:
        bounds<>: [0.001, 2.0]
    mount_pitch_rad:
      type: double
      default_value: 0.0
      description: "pitch of the arm base about the world y axis [rad] (Robotino-XT: 0.837758)"
      read_only: true
      validation:
        bounds<>: [-3.141592653589793, 3.141592653589793]
    mount_offset_m:
      type: double_array
      default_value: [0.0, 0.0, 0.0]
      description: "arm base origin in the world frame [m] (cbha calibrate fits it)"
      read_only: true
      validation:
        bounds<>: [-10.0, 10.0]
    tube_length_offset_m:
      type: double_array
      default_value: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
      description: >-
        string-sensor zero offsets per tube: model length = reading + offset [m] (cbha calibrate fits them)
      read_only: true
      validation:
        bounds<>: [-0.05, 0.05]
    torsion_free:
      type: bool
      default_value: true
      description: "true: torsion-free segments Rz(b)Ry(ks)Rz(-b); false: the paper's printed eq. 2"
      read_only: true
