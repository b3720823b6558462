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

# driver_node: simulated pneumatic tubes (cbha_kinematics/pneumatics.py, docs/pneumatics.md has the derivations).
/**/driver_node:
  ros__parameters:
    driver:
      autostart: true            # configure + activate at start-up (no lifecycle manager in `cbha run`)
      sensor_rate_hz: 200.0      # string-sensor publish rate [Hz] (sustains 500 Hz)
      diagnostics_rate_hz: 1.0   # /diagnostics rate [Hz]
      deactivate_mode: hold      # hold: keep the regulator pressures; vent: pressures -> 0, tubes -> l_min
      initial_length_m: 0.0      # initial length of every tube [m]; 0 = geometry home (mid-range 107.5 mm)
      realtime_priority: 45      # SCHED_FIFO priority (0 = normal; refused -> warning); below ik_node's 50
      # lumped: the tip is where the tube lengths put it; cosserat: a Cosserat rod under gravity (PyElastica)
      # is the arm, and a simulated tracker publishes its true tip (docs/pneumatics.md, "Cosserat-rod plant").
      plant: lumped
    plant:                       # driver.plant cosserat only; derivations in docs/pneumatics.md
      elements_per_segment: 10   # 20 elements: nodes on the CC arcs within 0.02 mm (weightless)
      time_step_s: 0.0002        # PositionVerlet; the axial-wave limit is ~3.3e-4 s at 10 elements/segment
      segment_mass_kg: 0.3       # assumed (bellows, plates, tubing of one segment)
      tube_stiffness_n_per_m: 0.0  # 0 = the pneumatic static model's wall stiffness k (9353 N/m)
      poisson_ratio: 0.5         # shear modulus E/3 (PyElastica's default for soft rods)
      damping_ratio: 0.5         # first bending mode (~8.7 Hz)
      gravity_m_s2: 9.81
      mount_pitch_rad: 0.837758  # the Robotino-XT's 48 deg mount (the plant's truth, not the model's)
      actuation_interval_s: 0.001
    tracker:                     # simulated motion capture of the true tip -> /cbha/tip_pose_tracked
      enabled: true
      rate_hz: 120.0
      noise_std_m: 0.0001        # 0.1 mm per axis
      orientation_noise_std_rad: 0.001
      latency_s: 0.008           # header.stamp = capture time; published 8 ms later
      dropout_probability: 0.01
      seed: 1
    pneumatics:
      # Static pressure -> length model, Table 1: V = 1.52e5 mm^3 at 90 mm, 2.046e5 mm^3 at 125 mm.
      volume_min_m3: 1.52e-4
      volume_max_m3: 2.046e-4
      full_pressure_pa: 200000.0   # 2 bar (compressor maximum, paper Sect. 3) gives the longest length
      supply_pressure_pa: 200000.0 # compressor: at most 2 bar
      supply_tau_s: 0.3            # supply rise / bleed-down time constant (assumed)
      supply_min_pa: 50000.0       # supply below 0.5 bar -> SUPPLY_LOSS
      # Proportional regulator (assumed typical VPPM-class valve on a ~0.2 l chamber).
      regulator_tau_s: 0.05
      transport_delay_s: 0.005
      slew_rate_pa_s: 2000000.0    # 20 bar/s
      mechanical_tau_s: 0.02       # tube length lags its pressure rest length
      substep_s: 0.001             # 1 kHz physics + inner loop
      max_elapsed_s: 0.25           # longest stall replayed in one callback (250 substeps)
      # Inner length loop: feedforward (inverse static model) + lead + PI with anti-windup.
      kp_pa_per_m: 1.1e+7          # loop gain kp * dl/dp ~ 2 (dl/dp ~ 35 mm / 2 bar)
      ki_pa_per_m_s: 5.5e+7        # integral time 0.2 s
      lead_time_s: -1.0            # < 0: auto = regulator_tau + mechanical_tau + transport_delay (75 ms)
      rate_filter_tau_s: 0.005
      velocity_window_s: 0.05      # line fit over the last 50 ms of readings -> JointState.velocity
      max_setpoint_rate_m_s: 0.2
      max_extrapolation_s: 0.05
      setpoint_timeout_s: 0.5
      # String sensors.
      noise_std_m: 5.0e-5          # 0.05 mm
      quantization_m: 1.0e-5       # 0.01 mm
      seed: 0
      # Fault detection.
      leak_detect_pa: 5000.0
      leak_detect_tau_s: 0.5
      stuck_detect_s: 0.5
    fault:
      leak_tube: -1                # tube index 0..5, -1 = none
      leak_rate_per_s: 2.0
      stuck_sensor_tube: -1
      supply_loss: false

# ik_node: resolved-rate IK (cbha_kinematics/ik.py, docs/kinematics.md). The same defaults drive `cbha ik/track`.
/**/ik_node:
  ros__parameters:
    # The cycle around the IK step (cbha_kinematics/ik_loop.py, docs/nodes.md); the rate is ik.rate_hz.
    setpoint_timeout_s: 0.2       # setpoint older than this (header stamp): decelerate, hold, STALE_SETPOINT [s]
    feedback_timeout_s: 0.25      # measured lengths older than this (arrival): hold, NO_FEEDBACK [s]
    stop_ramp_s: 0.1              # stale/invalid input: tube rates ramp to zero over this time [s]
    max_extrapolation_s: 0.1      # x_d extrapolated along the setpoint velocity by its age, at most this [s]
    lead_time_s: 0.0              # task-space lead; 0: the driver's inner-loop lead compensates the lag [s]
    feedback: commanded           # x of eq. 7: commanded = FK(l_cmd) | measured | hybrid | tracker (docs/nodes.md)
    correction_gain: 0.0          # hybrid only: outer integral gain on the measured tip error [1/s]
    correction_limit_m: 0.005     # hybrid only: bound of that correction [m]
    tracker_timeout_s: 0.1        # tracker only: no tracker frame this long -> TRACKER_LOST, model + last bias [s]
    tracker_filter_tau_s: 0.05    # tracker only: low-pass of the model bias (tracked tip - FK(l_cmd)) [s]
    tracker_bias_limit_m: 0.02    # tracker only: bound of that bias [m]
    tracker_plant_delay_s: 0.02   # tracker only: the tip's response delay (rod lag ~ damping/omega1^2) [s]
    plant_delay_s: 0.0            # not tracker: the tip's delay behind a command; IK leads by it [s]
    following_error_warn_m: 0.005 # warn when a measured length is this far from the command [m]
    realtime_priority: 50         # SCHED_FIFO priority of the cycle thread (0 = normal; refused -> warning)
    diagnostics_period_s: 1.0     # /diagnostics period [s]
    log_throttle_s: 1.0           # repeated log lines of one kind at most once per this period [s]
    servo:                        # servo/twist, servo/pose streaming (docs/commands.md)
      command_timeout_s: 0.1      # a command older than this (receipt time) decelerates to a halt [s]
      stop_ramp_s: 0.1            # stale or zero command: velocity ramps to zero over this time [s]
      max_speed_m_s: 0.05         # tip speed limit: faster twists are scaled down; pose approach speed [m/s]
      max_tilt_rate_rad_s: 0.5    # tilt-rate limit (pose task) [rad/s]
      pose_gain: 4.0              # servo/pose: speed = min(max_speed, gain * distance) [1/s]
      pose_tolerance_m: 0.0005    # servo/pose: POSE_ACHIEVED within this distance [m]
      max_lead_m: 0.005           # servo target at most this far ahead of FK(command): no wind-up [m]
    ik:
      # position: track (x, y, z) only, the 3 redundant DOF keep the tubes centred (default);
      # pose: the paper's 5-DOF chi = [theta_x, theta_y, x, y, z] (eq. 4).
      task: position
      # Joint weights W (eq. 8), one per tube (or one for all), multiplied by the Chan & Dubey factors.
      joint_weights: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
      # Gains K (eq. 9) in chi order [theta_x, theta_y, x, y, z] [1/s]; tilt gains only used by task: pose.
      gains: [1.0, 1.0, 40.0, 40.0, 40.0]
      singular_value_threshold: 0.05  # epsilon: damping starts when sigma_min(J W^-1/2) < epsilon
      damping_max: 0.05               # lambda_max of the damped least squares
      max_tube_rate_m_s: 0.1          # per-step tube-rate limit: the whole step is scaled [m/s]
      limit_margin_m: 0.0005          # commands stay in [min + margin, max - margin] [m]
      joint_limit_avoidance: true     # Chan & Dubey (1995) weighted least norm
      limit_direction_test: false     # true: factor only while |dH/dx| grows (chatters, docs/kinematics.md)
      limit_avoidance_gain: 1.0       # w_i = 1 + gain * |dH/dx_i| (x = normalised length)
      nullspace_gain: 1.0             # position task: centring motion k * (home - l) in the null space [1/s]
      unreachable_error_m: 0.002      # tubes on a limit and error above this -> UNREACHABLE
      rate_hz: 100.0                  # control rate [Hz] (ik_node timer; cbha track step)

# fk_node: measured tube lengths -> tip pose (TipPose + PoseStamped, every input) and backbone markers.
/**/fk_node:
  ros__parameters:
    marker_rate_hz: 20.0              # MarkerArray rate [Hz] (newest valid input; 0 = no markers)
    backbone_points_per_segment: 16   # points per segment arc in the markers [-]
    diagnostics_period_s: 1.0         # /diagnostics period [s]: received/published/rejected counters
    log_throttle_s: 1.0               # bad-input log lines at most once per this period per reason [s]
    frame_id: ''                      # '' = the input's frame (cbha_base); with a mount, the world frame's name
    realtime_priority: 40             # SCHED_FIFO for fk_node's threads (below ik_node's 50; 0 = normal; refused -> warning)

# trajectory_node: desired setpoints from cbha_kinematics/trajectories.py; services /cbha/trajectory/{start,stop,select}.
/**/trajectory_node:
  ros__parameters:
    rate_hz: 100.0          # setpoint rate [Hz]
    lead_s: 0.0             # stamp = now + lead_s, position = trajectory(stamp - start) [s]
    autostart: false        # false: `cbha run` / a user calls /cbha/trajectory/start
    loop: false             # restart at t = 0 after duration_s
    hold_at_end: true       # after the end: keep publishing the final point at rest (IK holds there)
    frame_id: cbha_base
    reachability_samples: 120   # point-IK samples checked before every start
    feedback_period_s: 0.05     # action feedback period (>= 10 Hz) [s]
    goal:                       # follow_tip_trajectory goals and trajectory/path (docs/commands.md)
      max_approach_speed_m_s: 0.02   # peak speed of the approach to the first point [m/s]
      min_approach_s: 0.5            # shortest approach [s]
      approach_threshold_m: 0.0005   # no approach closer than this to the first point [m]
      goal_tolerance_m: 0.002        # default goal tolerance (goal_tolerance_m = 0) [m]
      goal_time_tolerance_s: 1.0     # default time after the end to get within it [s]
      stop_time_s: 0.3               # cancel / abort: velocity ramps to zero over this time [s]
      path_speed_m_s: 0.02           # trajectory/path with all-zero stamps: spacing speed [m/s]
    trajectory:
      name: circle          # circle | line | figure_eight | waypoints | hold | excitation
      # Eq. 10: x = 0.09 cos(2 pi t / 12), y = -0.005 + 0.09 sin(2 pi t / 12), z = 0.18 m (paper: 0.52 rad/s).
      circle:
        period_s: 12.0
        radius_m: 0.09
        center_m: [0.0, -0.005, 0.18]
        phase_rad: 0.0
        duration_s: 12.0
      # line, figure_eight at z = 0.2 m (= trajectories.py): at z = 0.18 m they pass the axis, 3.8 mm out of reach.
      line:
        start_m: [0.06, -0.005, 0.2]
        end_m: [-0.06, -0.005, 0.2]
        duration_s: 6.0
        back_and_forth: true
      figure_eight:
        period_s: 12.0
        amplitude_m: 0.06
        center_m: [0.0, -0.005, 0.2]
        duration_s: 12.0
      waypoints:
        file: ''            # YAML/CSV waypoint file (config/waypoints_example.yaml); wins over the list below
        waypoints: [0.0, 0.0, 0.0, 0.215, 1.0, 0.0, 0.0, 0.215]   # flat [t, x, y, z, ...] [s, m]
      hold:                 # a fixed point for duration_s (then hold_at_end / loop)
        position_m: [0.0, 0.0, 0.215]
        duration_s: 1.0
      # Calibration data (cbha calibrate, docs/calibration.md): a Lissajous sweep of the workspace, 60 s.
      excitation:
        azimuth_period_s: 10.0
        radius_period_s: 23.0
        height_period_s: 17.0
        radius_mid_m: 0.06
        radius_amplitude_m: 0.033
        height_amplitude_m: 0.010
        height_slope: 0.3
        center_m: [0.0, -0.005, 0.195]
        duration_s: 60.0
