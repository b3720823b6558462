# trajectory_node (nodes/trajectory_node.py). trajectory.<name>.<key> come from the trajectory classes'
# defaults in trajectories.py (parameters.trajectory_parameter_specs). Format: cbha_kinematics/parameters.py.
trajectory_node:
  trajectory:
    name:
      type: string
      default_value: circle
      description: "trajectory to play: circle, line, figure_eight, waypoints, hold"
  rate_hz:
    type: double
    default_value: 100.0
    description: "setpoint publish rate [Hz]"
    read_only: true
    validation:
      bounds<>: [1.0, 2000.0]
  lead_s:
    type: double
    default_value: 0.0
    description: "setpoints are stamped and sampled this far ahead of now [s]"
    validation:
      bounds<>: [0.0, 10.0]
  autostart:
    type: bool
    default_value: false
    description: "start the trajectory at node start (else: the start service)"
  loop:
    type: bool
    default_value: false
    description: restart from t = 0 at the end of the trajectory
  hold_at_end:
    type: bool
    default_value: true
    description: "after the end (no loop), keep publishing the final point at rest"
  frame_id:
    type: string
    default_value: cbha_base
    description: header.frame_id of the setpoints (frame of tip_pose)
  reachability_samples:
    type: int
    default_value: 120
    description: "samples of the reachability check before a start [-]"
    validation:
      bounds<>: [2, 10000]
  diagnostics_period_s:
    type: double
    default_value: 1.0
    description: "period of the /diagnostics status [s]"
    read_only: true
    validation:
      bounds<>: [0.05, 60.0]
  feedback_period_s:
    type: double
    default_value: 0.05
    description: "action feedback period (>= 10 Hz) [s]"
    read_only: true
    validation:
      bounds<>: [0.001, 0.1]
  goal:
    max_approach_speed_m_s:
      type: double
      default_value: 0.02
      description: "peak speed of the approach to a goal's first point [m/s]"
      validation:
        bounds<>: [0.0001, 1.0]
    min_approach_s:
      type: double
      default_value: 0.5
      description: "shortest approach [s]"
      validation:
        bounds<>: [0.0, 60.0]
    approach_threshold_m:
      type: double
      default_value: 0.0005
      description: "no approach when the setpoint is closer than this to the first point [m]"
      validation:
        bounds<>: [0.0, 0.1]
    goal_tolerance_m:
      type: double
      default_value: 0.002
      description: "default goal tolerance: the tip must end this close to the last point [m]"
      validation:
        bounds<>: [1.0e-05, 0.1]
    goal_time_tolerance_s:
      type: double
      default_value: 1.0
      description: "default time after the last point to reach the goal tolerance [s]"
      validation:
        bounds<>: [0.0, 60.0]
    stop_time_s:
      type: double
      default_value: 0.3
      description: "cancel / abort: the setpoint velocity ramps to zero over this time [s]"
      validation:
        bounds<>: [0.01, 5.0]
    path_speed_m_s:
      type: double
      default_value: 0.02
      description: "trajectory/path with all-zero stamps: waypoints spaced at this speed [m/s]"
      validation:
        bounds<>: [0.0001, 1.0]
