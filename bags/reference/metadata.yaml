rosbag2_bagfile_information:
  version: 8
  storage_identifier: mcap
  relative_file_paths:
  - reference.mcap
  duration:
    nanoseconds: 13117570977
  starting_time:
    nanoseconds_since_epoch: 1797197636657174821
  message_count: 17171
  topics_with_message_count:
  - topic_metadata:
      name: /cbha/tube_lengths/measured
      type: cbha_msgs/msg/TubeLengths
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false"
      type_description_hash: RIHS01_939ad237dc8881ab5e4c79151044f08259896fa44ffc7e41c6bf414dfe9908e6
    message_count: 2624
  - topic_metadata:
      name: /cbha/setpoint
      type: cbha_msgs/msg/TrajectorySetpoint
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false"
      type_description_hash: RIHS01_53d23752ed5c3f592350e88336542028bc8f8aa01bfe035b1c49e8bbc8f08726
    message_count: 1309
  - topic_metadata:
      name: /cbha/tube_lengths/setpoint
      type: cbha_msgs/msg/TubeLengths
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false"
      type_description_hash: RIHS01_939ad237dc8881ab5e4c79151044f08259896fa44ffc7e41c6bf414dfe9908e6
    message_count: 1312
  - topic_metadata:
      name: /cbha/joint_states
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false"
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 2624
  - topic_metadata:
      name: /cbha/tube_pressures
      type: cbha_msgs/msg/TubePressures
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false"
      type_description_hash: RIHS01_69ab0c79ff008824731afe005f05f1e2212bd004279fe59ac501ee45cdd0a156
    message_count: 2624
  - topic_metadata:
      name: /cbha/ik/status
      type: cbha_msgs/msg/IKStatus
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false"
      type_description_hash: RIHS01_d61e531a548c6021e41e8eabbf8681b68d346f248967bc35feff6d910154782a
    message_count: 1312
  - topic_metadata:
      name: /cbha/tip_pose
      type: cbha_msgs/msg/TipPose
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false"
      type_description_hash: RIHS01_3893ab62d543468d51055a6c7eeb45633de6be4866ff4b8b77fa55e1338b99dd
    message_count: 2624
  - topic_metadata:
      name: /cbha/tip_pose_stamped
      type: geometry_msgs/msg/PoseStamped
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false"
      type_description_hash: RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8
    message_count: 2624
  - topic_metadata:
      name: /cbha/backbone_markers
      type: visualization_msgs/msg/MarkerArray
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false"
      type_description_hash: RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf
    message_count: 66
  - topic_metadata:
      name: /diagnostics
      type: diagnostic_msgs/msg/DiagnosticArray
      serialization_format: cdr
      offered_qos_profiles: "- history: 3\n  depth: 0\n  reliability: 1\n  durability:\
        \ 2\n  deadline:\n    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions:\
        \ false\n- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n\
        \    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec:\
        \ 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false\n\
        - history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n\
        \    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec:\
        \ 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false\n\
        - history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n  deadline:\n\
        \    sec: 9223372036\n    nsec: 854775807\n  lifespan:\n    sec: 9223372036\n\
        \    nsec: 854775807\n  liveliness: 1\n  liveliness_lease_duration:\n    sec:\
        \ 9223372036\n    nsec: 854775807\n  avoid_ros_namespace_conventions: false"
      type_description_hash: RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
    message_count: 52
  compression_format: ''
  compression_mode: ''
  files:
  - path: reference.mcap
    starting_time:
      nanoseconds_since_epoch: 1797197636657174821
    duration:
      nanoseconds: 13117570977
    message_count: 17171
  custom_data:
    cbha.geometry: '{"mount_pitch_rad": 0.0, "segment_count": 2, "torsion_free": true,
      "tube_circle_radius_m": [0.0309, 0.0309], "tube_length_max_m": 0.125, "tube_length_min_m":
      0.09}'
    cbha.parameters_yaml: "# cbha: the single source of defaults for every node (ros2\
      \ run ... --ros-args --params-file) and the cbha CLI.\n# SI units. The /** section\
      \ is shared by all nodes; each node has its own section below.\n/**:\n  ros__parameters:\n\
      \    geometry:\n      segment_count: 2\n      # Tube-circle radius r per segment\
      \ [m]. Table 1: tube cross-section ~ volume/length\n      # (1.52e5 mm^3 / 90\
      \ mm = 1689 mm^2, 2.046e5 / 125 = 1637 mm^2; ~1660 mm^2) -> tube diameter\n\
      \      # ~46 mm; tube centres sit one tube radius (23 mm) inside the 107.8/2\
      \ = 53.9 mm segment radius:\n      # r = 53.9 - 23.0 = 30.9 mm. (r = 53.9 mm\
      \ makes the paper's circle unreachable: docs/kinematics.md.)\n      tube_circle_radius_m:\
      \ [0.0309, 0.0309]\n      # Tube length limits [m] (Table 1: 90-125 mm).\n \
      \     tube_length_min_m: 0.090\n      tube_length_max_m: 0.125\n      # Mount\
      \ of the arm base in the world frame: pitch about the world y axis [rad]\n \
      \     # (the Robotino-XT's 48 deg mount is 0.837758; 0 = poses in the arm's\
      \ own base frame, as in the paper).\n      mount_pitch_rad: 0.0\n      # true:\
      \ torsion-free segments Rz(b) Ry(ks) Rz(-b) (physical); false: the printed eq.\
      \ 2 (paper reproduction).\n      torsion_free: true\n\n# driver_node: simulated\
      \ pneumatic tubes (cbha_kinematics/pneumatics.py, docs/pneumatics.md has the\
      \ derivations).\ndriver_node:\n  ros__parameters:\n    driver:\n      autostart:\
      \ true            # configure + activate at start-up (no lifecycle manager in\
      \ `cbha run`)\n      sensor_rate_hz: 200.0      # string-sensor publish rate\
      \ [Hz] (sustains 500 Hz)\n      diagnostics_rate_hz: 1.0   # /diagnostics rate\
      \ [Hz]\n      deactivate_mode: hold      # hold: keep the regulator pressures;\
      \ vent: pressures -> 0, tubes -> l_min\n      initial_length_m: 0.0      # initial\
      \ length of every tube [m]; 0 = geometry home (mid-range 107.5 mm)\n      realtime_priority:\
      \ 45      # SCHED_FIFO priority (0 = normal; refused -> warning); below ik_node's\
      \ 50\n    pneumatics:\n      # Static pressure -> length model, Table 1: V =\
      \ 1.52e5 mm^3 at 90 mm, 2.046e5 mm^3 at 125 mm.\n      volume_min_m3: 1.52e-4\n\
      \      volume_max_m3: 2.046e-4\n      full_pressure_pa: 200000.0   # 2 bar (compressor\
      \ maximum, paper Sect. 3) gives the longest length\n      supply_pressure_pa:\
      \ 200000.0 # compressor: at most 2 bar\n      supply_tau_s: 0.3            #\
      \ supply rise / bleed-down time constant (assumed)\n      supply_min_pa: 50000.0\
      \       # supply below 0.5 bar -> SUPPLY_LOSS\n      # Proportional regulator\
      \ (assumed typical VPPM-class valve on a ~0.2 l chamber).\n      regulator_tau_s:\
      \ 0.05\n      transport_delay_s: 0.005\n      slew_rate_pa_s: 2000000.0    #\
      \ 20 bar/s\n      mechanical_tau_s: 0.02       # tube length lags its pressure\
      \ rest length\n      substep_s: 0.001             # 1 kHz physics + inner loop\n\
      \      max_elapsed_s: 0.25           # longest stall replayed in one callback\
      \ (250 substeps)\n      # Inner length loop: feedforward (inverse static model)\
      \ + lead + PI with anti-windup.\n      kp_pa_per_m: 1.1e7           # loop gain\
      \ kp * dl/dp ~ 2 (dl/dp ~ 35 mm / 2 bar)\n      ki_pa_per_m_s: 5.5e7       \
      \  # integral time 0.2 s\n      lead_time_s: -1.0            # < 0: auto = regulator_tau\
      \ + mechanical_tau + transport_delay (75 ms)\n      rate_filter_tau_s: 0.02\n\
      \      velocity_window_s: 0.05      # line fit over the last 50 ms of readings\
      \ -> JointState.velocity\n      max_setpoint_rate_m_s: 0.2\n      max_extrapolation_s:\
      \ 0.05\n      setpoint_timeout_s: 0.5\n      # String sensors.\n      noise_std_m:\
      \ 5.0e-5          # 0.05 mm\n      quantization_m: 1.0e-5       # 0.01 mm\n\
      \      seed: 0\n      # Fault detection.\n      leak_detect_pa: 5000.0\n   \
      \   leak_detect_tau_s: 0.5\n      stuck_detect_s: 0.5\n    fault:\n      leak_tube:\
      \ -1                # tube index 0..5, -1 = none\n      leak_rate_per_s: 2.0\n\
      \      stuck_sensor_tube: -1\n      supply_loss: false\n\n# ik_node: resolved-rate\
      \ IK (cbha_kinematics/ik.py, docs/kinematics.md). The same defaults drive `cbha\
      \ ik/track`.\nik_node:\n  ros__parameters:\n    # The cycle around the IK step\
      \ (cbha_kinematics/ik_loop.py, docs/nodes.md); the rate is ik.rate_hz.\n   \
      \ setpoint_timeout_s: 0.2       # setpoint older than this (header stamp): decelerate,\
      \ hold, STALE_SETPOINT [s]\n    feedback_timeout_s: 0.25      # measured lengths\
      \ older than this (arrival): hold, NO_FEEDBACK [s]\n    stop_ramp_s: 0.1   \
      \           # stale/invalid input: tube rates ramp to zero over this time [s]\n\
      \    max_extrapolation_s: 0.1      # x_d extrapolated along the setpoint velocity\
      \ by its age, at most this [s]\n    lead_time_s: 0.0              # task-space\
      \ lead; 0: the driver's inner-loop lead compensates the lag [s]\n    feedback:\
      \ commanded           # x of eq. 7: commanded = FK(l_cmd) | measured | hybrid\
      \ (docs/nodes.md)\n    correction_gain: 0.0          # hybrid only: outer integral\
      \ gain on the measured tip error [1/s]\n    correction_limit_m: 0.005     #\
      \ hybrid only: bound of that correction [m]\n    following_error_warn_m: 0.005\
      \ # warn when a measured length is this far from the command [m]\n    realtime_priority:\
      \ 50         # SCHED_FIFO priority of the cycle thread (0 = normal; refused\
      \ -> warning)\n    diagnostics_period_s: 1.0     # /diagnostics period [s]\n\
      \    log_throttle_s: 1.0           # repeated log lines of one kind at most\
      \ once per this period [s]\n    ik:\n      # position: track (x, y, z) only,\
      \ the 3 redundant DOF keep the tubes centred (default);\n      # pose: the paper's\
      \ 5-DOF chi = [theta_x, theta_y, x, y, z] (eq. 4).\n      task: position\n \
      \     # Joint weights W (eq. 8), one per tube (or one for all), multiplied by\
      \ the Chan & Dubey factors.\n      joint_weights: [1.0, 1.0, 1.0, 1.0, 1.0,\
      \ 1.0]\n      # Gains K (eq. 9) in chi order [theta_x, theta_y, x, y, z] [1/s];\
      \ tilt gains only used by task: pose.\n      gains: [1.0, 1.0, 40.0, 40.0, 40.0]\n\
      \      singular_value_threshold: 0.05  # epsilon: damping starts when sigma_min(J\
      \ W^-1/2) < epsilon\n      damping_max: 0.05               # lambda_max of the\
      \ damped least squares\n      max_tube_rate_m_s: 0.1          # per-step tube-rate\
      \ limit: the whole step is scaled [m/s]\n      limit_margin_m: 0.0005      \
      \    # commands stay in [min + margin, max - margin] [m]\n      joint_limit_avoidance:\
      \ true     # Chan & Dubey (1995) weighted least norm\n      limit_avoidance_gain:\
      \ 1.0       # w_i = 1 + gain * |dH/dx_i| (x = normalised length)\n      nullspace_gain:\
      \ 1.0             # position task: centring motion k * (home - l) in the null\
      \ space [1/s]\n      unreachable_error_m: 0.002      # tubes on a limit and\
      \ error above this -> UNREACHABLE\n      rate_hz: 100.0                  # control\
      \ rate [Hz] (ik_node timer; cbha track step)\n\n# fk_node: measured tube lengths\
      \ -> tip pose (TipPose + PoseStamped, every input) and backbone markers.\nfk_node:\n\
      \  ros__parameters:\n    marker_rate_hz: 20.0              # MarkerArray rate\
      \ [Hz] (newest valid input; 0 = no markers)\n    backbone_points_per_segment:\
      \ 16   # points per segment arc in the markers [-]\n    diagnostics_period_s:\
      \ 1.0         # /diagnostics period [s]: received/published/rejected counters\n\
      \    log_throttle_s: 1.0               # bad-input log lines at most once per\
      \ this period per reason [s]\n    frame_id: ''                      # '' = the\
      \ input's frame (cbha_base); with a mount, the world frame's name\n    realtime_priority:\
      \ 40             # SCHED_FIFO for fk_node's threads (below ik_node's 50; 0 =\
      \ normal; refused -> warning)\n\n# trajectory_node: desired setpoints from cbha_kinematics/trajectories.py;\
      \ services /cbha/trajectory/{start,stop,select}.\ntrajectory_node:\n  ros__parameters:\n\
      \    rate_hz: 100.0          # setpoint rate [Hz]\n    lead_s: 0.0         \
      \    # stamp = now + lead_s, position = trajectory(stamp - start) [s]\n    autostart:\
      \ false        # false: `cbha run` / a user calls /cbha/trajectory/start\n \
      \   loop: false             # restart at t = 0 after duration_s\n    hold_at_end:\
      \ true       # after the end: keep publishing the final point at rest (IK holds\
      \ there)\n    frame_id: cbha_base\n    reachability_samples: 120   # point-IK\
      \ samples checked before every start\n    trajectory:\n      name: circle  \
      \        # circle | line | figure_eight | waypoints | hold\n      # Eq. 10:\
      \ x = 0.09 cos(2 pi t / 12), y = -0.005 + 0.09 sin(2 pi t / 12), z = 0.18 m\
      \ (paper: 0.52 rad/s).\n      circle:\n        period_s: 12.0\n        radius_m:\
      \ 0.09\n        center_m: [0.0, -0.005, 0.18]\n        phase_rad: 0.0\n    \
      \    duration_s: 12.0\n      # line, figure_eight at z = 0.2 m (= trajectories.py):\
      \ at z = 0.18 m they pass the axis, 3.8 mm out of reach.\n      line:\n    \
      \    start_m: [0.06, -0.005, 0.2]\n        end_m: [-0.06, -0.005, 0.2]\n   \
      \     duration_s: 6.0\n        back_and_forth: true\n      figure_eight:\n \
      \       period_s: 12.0\n        amplitude_m: 0.06\n        center_m: [0.0, -0.005,\
      \ 0.2]\n        duration_s: 12.0\n      waypoints:\n        file: ''       \
      \     # YAML/CSV waypoint file (config/waypoints_example.yaml); wins over the\
      \ list below\n        waypoints: [0.0, 0.0, 0.0, 0.215, 1.0, 0.0, 0.0, 0.215]\
      \   # flat [t, x, y, z, ...] [s, m]\n      hold:                 # a fixed point\
      \ for duration_s (then hold_at_end / loop)\n        position_m: [0.0, 0.0, 0.215]\n\
      \        duration_s: 1.0\n"
    cbha.params_file: config/cbha.yaml
    cbha.run_name: ref_raw3
  ros_distro: rosbags
