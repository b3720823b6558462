# ik_node (nodes/ik_node.py). ik.*: ik.IKConfig's fields and defaults; the ungrouped cycle parameters:
# ik_loop.LoopSettings (the cycle rate is ik.rate_hz). Format: cbha_kinematics/parameters.py.
ik_node:
  setpoint_timeout_s:
    type: double
    default_value: 0.2
    description: "a setpoint older than this (header stamp vs now) is stale: decelerate and hold [s]"
    validation:
      bounds<>: [0.001, 60.0]
  feedback_timeout_s:
    type: double
    default_value: 0.25
    description: "measured lengths older than this (arrival time): hold the command, NO_FEEDBACK [s]"
    validation:
      bounds<>: [0.001, 60.0]
  stop_ramp_s:
    type: double
    default_value: 0.1
    description: "stale/invalid setpoint: the tube rates ramp linearly to zero over this time [s]"
    validation:
      bounds<>: [0.0, 10.0]
  max_extrapolation_s:
    type: double
    default_value: 0.1
    description: "x_d is extrapolated along the setpoint velocity by its age, at most this much [s]"
    validation:
      bounds<>: [0.0, 1.0]
  lead_time_s:
    type: double
    default_value: 0.0
    description: >-
      task-space lead: the IK aims at x_d(t + lead) (actuator lag compensation on top of the driver's
      inner-loop lead) [s]
    validation:
      bounds<>: [-0.5, 0.5]
  feedback:
    type: string
    default_value: commanded
    description: >-
      task-space feedback x of eq. 7: 'commanded' = FK(l_cmd), 'measured' = FK(measured lengths), 'hybrid' =
      FK(l_cmd) + an outer integral correction from the measured tip error
    validation:
      one_of<>: [[commanded, measured, hybrid, tracker]]
  correction_gain:
    type: double
    default_value: 0.0
    description: "hybrid: integral gain of the outer correction from the measured tip error [1/s]"
    validation:
      bounds<>: [0.0, 100.0]
  correction_limit_m:
    type: double
    default_value: 0.005
    description: "hybrid: bound of the outer correction [m]"
    validation:
      bounds<>: [0.0, 0.1]
  tracker_timeout_s:
    type: double
    default_value: 0.1
    description: "tracker: no frame for this long (arrival): TRACKER_LOST, the model with the last bias [s]"
    validation:
      bounds<>: [0.001, 10.0]
  tracker_filter_tau_s:
    type: double
    default_value: 0.05
    description: "tracker: low-pass time constant of the model bias [s]"
    validation:
      bounds<>: [0.0, 10.0]
  tracker_bias_limit_m:
    type: double
    default_value: 0.02
    description: "tracker: bound of the model bias [m]"
    validation:
      bounds<>: [0.0, 0.2]
  tracker_plant_delay_s:
    type: double
    default_value: 0.02
    description: >-
      tracker: the tip's response delay to a command (frames are compared with FK(l_cmd) this much before
      their stamp; the IK leads by it) [s]
    validation:
      bounds<>: [0.0, 0.5]
  plant_delay_s:
    type: double
    default_value: 0.0
    description: >-
      the tip's response delay to a command: in every feedback mode but 'tracker' (which uses
      tracker_plant_delay_s) the IK leads its target by it less one cycle period (its command already aims
      one period ahead); cbha calibrate fits it and writes it into its overlay; 0 = no delay assumed [s]
    validation:
      bounds<>: [0.0, 0.5]
  realtime_priority:
    type: int
    default_value: 0
    description: "SCHED_FIFO priority of the cycle thread (1..99, needs CAP_SYS_NICE); 0 = normal scheduling"
    read_only: true
    validation:
      bounds<>: [0, 99]
  following_error_warn_m:
    type: double
    default_value: 0.005
    description: >-
      warn (log + diagnostics) when a measured tube length is this far from the command: the driver is not
      following (supply loss, fault) [m]
    read_only: true
    validation:
      bounds<>: [1.0e-4, 0.1]
  diagnostics_period_s:
    type: double
    default_value: 1.0
    description: "period of the /diagnostics status [s]"
    read_only: true
    validation:
      bounds<>: [0.05, 60.0]
  log_throttle_s:
    type: double
    default_value: 1.0
    description: "minimum period between repeated log lines of one kind [s]"
    read_only: true
    validation:
      bounds<>: [0.01, 3600.0]
  max_measurement_age_s:
    type: double
    default_value: 1.0
    description: >-
      measured lengths stamped longer ago than this (node clock) are rejected (INVALID_INPUT); arrival gaps:
      feedback_timeout_s [s]
    read_only: true
    validation:
      bounds<>: [0.001, 1.0e+10]
  max_future_stamp_s:
    type: double
    default_from: "cbha_kinematics.stamps:MAX_FUTURE_STAMP_S"
    description: >-
      setpoints and measured lengths stamped further ahead of the node clock than this are rejected
      (INVALID_INPUT) [s]
    read_only: true
    validation:
      bounds<>: [0.0, 3600.0]
  ik:
    task:
      type: string
      default_value: position
      description: >-
        IK task: 'position' (x, y, z; redundancy centres the tubes) or 'pose' (the paper's 5-DOF chi)
      validation:
        one_of<>: [[position, pose]]
    joint_weights:
      type: double_array
      default_value: [1.0]
      description: >-
        W of eqs. 7-8: one weight per tube, or one for every tube (> 0; larger = that tube moves less) [-]
      validation:
        bounds<>: [1.0e-6, 1.0e+6]
    gains:
      type: double_array
      default_value: [1.0, 1.0, 40.0, 40.0, 40.0]
      description: "K of eqs. 7, 9: gains for [theta_x, theta_y, x, y, z] [1/s]"
      validation:
        bounds<>: [0.0, 10000.0]
    singular_value_threshold:
      type: double
      default_value: 0.05
      description: "damped least squares starts below this smallest singular value of J W^-1/2 [-]"
      validation:
        bounds<>: [1.0e-9, 10.0]
    damping_max:
      type: double
      default_value: 0.05
      description: "damping lambda at a singularity [-]"
      validation:
        bounds<>: [0.0, 10.0]
    max_tube_rate_m_s:
      type: double
      default_value: 0.1
      description: "tube-rate limit: the whole step is scaled to respect it [m/s]"
      validation:
        bounds<>: [1.0e-6, 10.0]
    limit_margin_m:
      type: double
      default_value: 5.0e-4
      description: "commands stay this far inside the tube limits [m]"
      validation:
        bounds<>: [0.0, 0.01]
    joint_limit_avoidance:
      type: bool
      default_value: true
      description: "Chan-Dubey weighted least norm: W grows as a tube approaches a limit"
    limit_direction_test:
      type: bool
      default_value: false
      description: "Chan-Dubey's direction test: the limit factor only while |dH/dl| grows (switches every cycle on the circle: period-2 tube chatter); false = on every step"
    limit_avoidance_gain:
      type: double
      default_value: 1.0
      description: "gain g of the joint-limit weighting 1 + g |dH/dl| [-]"
      validation:
        bounds<>: [0.0, 1.0e+6]
    nullspace_gain:
      type: double
      default_value: 1.0
      description: "position task: null-space centring gain towards the home lengths [1/s]"
      validation:
        bounds<>: [0.0, 1000.0]
    unreachable_error_m:
      type: double
      default_value: 0.002
      description: "clamped at a limit with a larger position error than this = UNREACHABLE [m]"
      validation:
        bounds<>: [0.0, 1.0]
    rate_hz:
      type: double
      default_value: 100.0
      description: "IK cycle (timer) rate [Hz]"
      validation:
        bounds<>: [1.0, 2000.0]
  lockstep:
    setpoint_period_s:
      type: double
      default_value: 0.01
      description: >-
        period of the setpoint stream (1 / trajectory_node rate_hz): a cycle waits for the setpoint due at or
        before it [s]
      read_only: true
      validation:
        bounds<>: [1.0e-4, 10.0]
    measurement_period_s:
      type: double
      default_value: 0.005
      description: >-
        period of the measured lengths (1 / driver sensor_rate_hz): a cycle waits for the measurement due at
        or before it [s]
      read_only: true
      validation:
        bounds<>: [1.0e-4, 10.0]
    input_timeout_s:
      type: double
      default_value: 2.0
      description: >-
        an input missing this long (wall) is logged and treated as ended; the cycle runs without it [s]
      read_only: true
      validation:
        bounds<>: [0.01, 3600.0]
  servo:
    command_timeout_s:
      type: double
      default_value: 0.1
      description: "a servo command older than this (receipt time) decelerates to a halt [s]"
      validation:
        bounds<>: [0.001, 10.0]
    stop_ramp_s:
      type: double
      default_value: 0.1
      description: "servo: stale or zero command, the velocity ramps to zero over this time [s]"
      validation:
        bounds<>: [0.0, 5.0]
    max_speed_m_s:
      type: double
      default_value: 0.05
      description: "servo: tip speed limit (faster twists are scaled down; pose approach speed) [m/s]"
      validation:
        bounds<>: [0.0001, 1.0]
    max_tilt_rate_rad_s:
      type: double
      default_value: 0.5
      description: "servo: tilt-rate limit of the pose task [rad/s]"
      validation:
        bounds<>: [0.0, 10.0]
    pose_gain:
      type: double
      default_value: 4.0
      description: "servo/pose: approach speed = min(max_speed, gain * distance) [1/s]"
      validation:
        bounds<>: [0.001, 100.0]
    pose_tolerance_m:
      type: double
      default_value: 0.0005
      description: "servo/pose: POSE_ACHIEVED within this distance [m]"
      validation:
        bounds<>: [1.0e-06, 0.05]
    max_lead_m:
      type: double
      default_value: 0.005
      description: "servo target at most this far ahead of FK(command): no wind-up at limits [m]"
      validation:
        bounds<>: [0.0001, 0.1]
