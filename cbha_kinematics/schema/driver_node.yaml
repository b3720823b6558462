# driver_node (nodes/driver_node.py). pneumatics.*: pneumatics.PneumaticsConfig's fields and defaults (tube count
# and length limits come from geometry.*); fault.*: pneumatics.Faults. Format: cbha_kinematics/parameters.py.
driver_node:
  driver:
    autostart:
      type: bool
      default_value: true
      description: configure and activate at start-up (no lifecycle manager)
    sensor_rate_hz:
      type: double
      default_value: 200.0
      description: "publish rate of lengths, joint states, pressures [Hz]"
      validation:
        bounds<>: [1.0, 1000.0]
    diagnostics_rate_hz:
      type: double
      default_value: 1.0
      description: "diagnostics publish rate [Hz]"
      validation:
        bounds<>: [0.1, 10.0]
    deactivate_mode:
      type: string
      default_value: hold
      description: "on deactivate: 'hold' or 'vent' the pressures"
      validation:
        one_of<>: [[hold, vent]]
    realtime_priority:
      type: int
      default_value: 0
      description: >-
        SCHED_FIFO priority of the executor thread (1..99, needs CAP_SYS_NICE; keeps the simulated plant on
        time when the CPU is contended); 0 = normal
      read_only: true
      validation:
        bounds<>: [0, 99]
    initial_length_m:
      type: double
      default_value: 0.0
      description: "initial length of every tube [m]; 0 = geometry home"
      validation:
        bounds<>: [0.0, 2.0]
    state_file:
      type: string
      default_value: ""
      description: >-
        file the simulated tubes' lengths are kept in (float64 each, rewritten with every published
        measurement): a restarted driver resumes from it, not the initial lengths ('' = none)
      read_only: true
    max_future_stamp_s:
      type: double
      default_from: "cbha_kinematics.stamps:MAX_FUTURE_STAMP_S"
      description: >-
        length setpoints stamped further ahead of the node clock than this are rejected (INVALID_INPUT) [s]
      read_only: true
      validation:
        bounds<>: [0.0, 3600.0]
    allowed_commanders:
      type: string_array
      default_value: [""]
      description: >-
        node names allowed to publish length setpoints (e.g. ['/ik_node']; [''] = any one); with more than one
        publisher, or one not listed, the driver holds and reports DUPLICATE_COMMANDER
      read_only: true
    max_setpoint_age_s:
      type: double
      default_value: 1.0
      description: >-
        length setpoints stamped longer ago than this are rejected (INVALID_INPUT); arrival gaps:
        pneumatics.setpoint_timeout_s [s]
      read_only: true
      validation:
        bounds<>: [0.001, 1.0e+10]
    plant:
      type: string
      default_value: lumped
      description: >-
        arm model: 'lumped' (tip = tube lengths' CC shape) or 'cosserat' (Cosserat rod under gravity + tracker
        on /cbha/tip_pose_tracked)
      validation:
        one_of<>: [[lumped, cosserat]]
  pneumatics:
    volume_min_m3:
      type: double
      default_value: 1.52e-4
      description: "chamber volume at the shortest length [m^3] (Table 1: 1.52e5 mm^3)"
      validation:
        bounds<>: [1.0e-7, 0.01]
    volume_max_m3:
      type: double
      default_value: 2.046e-4
      description: "chamber volume at the longest length [m^3] (Table 1: 2.046e5 mm^3)"
      validation:
        bounds<>: [1.0e-7, 0.01]
    full_pressure_pa:
      type: double
      default_value: 2.0e+5
      description: "gauge pressure whose rest length is the longest length [Pa] (2 bar)"
      validation:
        bounds<>: [1000.0, 1.0e+6]
    supply_pressure_pa:
      type: double
      default_value: 2.0e+5
      description: "nominal supply (compressor) gauge pressure [Pa] (at most 2 bar)"
      validation:
        bounds<>: [1000.0, 2.0e+5]
    supply_tau_s:
      type: double
      default_value: 0.3
      description: "time constant of the supply rise / decay after supply loss [s]"
      validation:
        bounds<>: [0.001, 100.0]
    supply_min_pa:
      type: double
      default_value: 50000.0
      description: "supply below this is reported as SUPPLY_LOSS [Pa]"
      validation:
        bounds<>: [0.0, 2.0e+5]
    regulator_tau_s:
      type: double
      default_value: 0.05
      description: "proportional regulator first-order lag [s]"
      validation:
        bounds<>: [1.0e-4, 10.0]
    transport_delay_s:
      type: double
      default_value: 0.005
      description: "transport delay command -> regulator [s] (rounded to substeps)"
      validation:
        bounds<>: [0.0, 1.0]
    slew_rate_pa_s:
      type: double
      default_value: 2.0e+6
      description: "regulator slew limit [Pa/s]"
      validation:
        bounds<>: [1.0, 1.0e+9]
    mechanical_tau_s:
      type: double
      default_value: 0.02
      description: "lag of the length behind its pressure rest length [s] (0: none)"
      validation:
        bounds<>: [0.0, 10.0]
    substep_s:
      type: double
      default_value: 0.001
      description: "physics/inner-loop substep [s]"
      validation:
        bounds<>: [1.0e-5, 0.01]
    max_elapsed_s:
      type: double
      default_value: 0.25
      description: "most model time advanced per timer callback [s]"
      validation:
        bounds<>: [0.001, 10.0]
    kp_pa_per_m:
      type: double
      default_value: 1.1e+7
      description: >-
        inner length loop proportional gain [Pa/m] (loop gain kp·dl/dp ≈ 2; dl/dp ≈ 35 mm / 2 bar)
      validation:
        bounds<>: [0.0, 1.0e+10]
    ki_pa_per_m_s:
      type: double
      default_value: 5.5e+7
      description: "inner length loop integral gain [Pa/(m s)] (integral time kp/ki = 0.2 s)"
      validation:
        bounds<>: [0.0, 1.0e+11]
    lead_time_s:
      type: double
      default_value: -1.0
      description: "setpoint-rate lead [s]; < 0: auto = regulator_tau + mechanical_tau + delay"
      validation:
        bounds<>: [-1.0, 1.0]
    rate_filter_tau_s:
      type: double
      default_value: 0.005
      description: "low-pass time constant of the setpoint-rate estimate [s]"
      validation:
        bounds<>: [0.0, 1.0]
    velocity_window_s:
      type: double
      default_value: 0.05
      description: "window of the line fit giving JointState.velocity [s]"
      validation:
        bounds<>: [0.0, 1.0]
    max_setpoint_rate_m_s:
      type: double
      default_value: 0.2
      description: "clamp of the setpoint-rate estimate [m/s]"
      validation:
        bounds<>: [0.0, 10.0]
    max_extrapolation_s:
      type: double
      default_value: 0.05
      description: "setpoints are extrapolated along their rate at most this long [s]"
      validation:
        bounds<>: [0.0, 1.0]
    setpoint_timeout_s:
      type: double
      default_value: 0.5
      description: "no setpoint for this long: hold the last one [s]"
      validation:
        bounds<>: [0.0, 60.0]
    noise_std_m:
      type: double
      default_value: 5.0e-5
      description: "string-sensor noise standard deviation [m]"
      validation:
        bounds<>: [0.0, 0.01]
    quantization_m:
      type: double
      default_value: 1.0e-5
      description: "string-sensor quantisation step [m] (0 = none)"
      validation:
        bounds<>: [0.0, 0.01]
    seed:
      type: int
      default_value: 0
      description: "seed of the sensor-noise RNG [-]"
      validation:
        bounds<>: [0, 2147483647]
    leak_detect_pa:
      type: double
      default_value: 5000.0
      description: "filtered sealed-chamber minus chamber pressure that flags a leak [Pa]"
      validation:
        bounds<>: [0.0, 2.0e+5]
    leak_detect_tau_s:
      type: double
      default_value: 0.5
      description: "filter time constant of the leak detector [s]"
      validation:
        bounds<>: [0.001, 100.0]
    stuck_detect_s:
      type: double
      default_value: 0.5
      description: "an unchanged sensor reading for this long flags a stuck sensor [s]"
      validation:
        bounds<>: [0.001, 100.0]
  fault:
    leak_tube:
      type: int
      default_value: -1
      description: "tube index 0..n-1 with a chamber leak, -1 = none"
      validation:
        bounds<>: [-1, 63]
    leak_rate_per_s:
      type: double
      default_value: 2.0
      description: "leak: fraction of chamber pressure lost per second [1/s]"
      validation:
        bounds<>: [0.0, 100.0]
    stuck_sensor_tube:
      type: int
      default_value: -1
      description: "tube index whose string sensor freezes, -1 = none"
      validation:
        bounds<>: [-1, 63]
    supply_loss:
      type: bool
      default_value: false
      description: "true: the compressor supply is lost (decays to 0)"
  sim:
    publish_clock:
      type: bool
      default_value: true
      description: >-
        with use_sim_time: this node is the clock master (publishes /clock in lockstep); false: follow an
        external /clock
      read_only: true
    realtime_factor:
      type: double
      default_value: 0.0
      description: >-
        simulated seconds per wall second the clock may run at most (1 = paced to the wall clock; 0 = as fast
        as the nodes keep up) [-]
      validation:
        bounds<>: [0.0, 1000.0]
    pause_at_s:
      type: double
      default_value: -1.0
      description: >-
        the clock holds once it reaches this simulated time [s] (< 0: never); set it again at run time to
        resume
      validation:
        bounds<>: [-1.0, 1.0e+9]
    command_period_s:
      type: double
      default_value: 0.01
      description: >-
        lockstep period of the length setpoints (1 / ik.rate_hz): a tick waits for the setpoint due at or
        before it [s]
      read_only: true
      validation:
        bounds<>: [1.0e-4, 10.0]
    stall_timeout_s:
      type: double
      default_value: 1.0
      description: "a lockstep wait longer than this (wall) is reported as a stall [s]"
      read_only: true
      validation:
        bounds<>: [0.01, 3600.0]
    await_commands:
      type: bool
      default_value: false
      description: >-
        true: a length-setpoint publisher is announced (cbha run starts ik_node): the first tick's
        measurements go out only once one (subscribed to them) is in the graph, and the clock leaves its start
        only with the command stamped at it; false: until the first command the clock runs at most at real time
      read_only: true
    follower_slack_s:
      type: double
      default_value: 0.1
      description: >-
        how far simulated time may run ahead of fk_node's newest tip pose (fk_node is outside the tick's
        chain: its lag is bounded, so it never falls behind its stale-stamp limit) [s]
      read_only: true
      validation:
        bounds<>: [0.0, 3600.0]
  plant:
    elements_per_segment:
      type: int
      default_from: "cbha_kinematics.rod_plant:RodPlantConfig.elements_per_segment"
      description: "Cosserat elements per segment [-]"
      validation:
        bounds<>: [2, 100]
    time_step_s:
      type: double
      default_from: "cbha_kinematics.rod_plant:RodPlantConfig.time_step_s"
      description: "explicit (PositionVerlet) time step [s]; too large diverges"
      validation:
        bounds<>: [1.0e-6, 0.01]
    segment_mass_kg:
      type: double
      default_from: "cbha_kinematics.rod_plant:RodPlantConfig.segment_mass_kg"
      description: "mass of one segment [kg] (assumed)"
      validation:
        bounds<>: [0.001, 10.0]
    tube_stiffness_n_per_m:
      type: double
      default_from: "cbha_kinematics.rod_plant:RodPlantConfig.tube_stiffness_n_per_m"
      description: "axial stiffness k of one tube [N/m]; 0 = the pneumatic static model's"
      validation:
        bounds<>: [0.0, 1.0e+6]
    poisson_ratio:
      type: double
      default_from: "cbha_kinematics.rod_plant:RodPlantConfig.poisson_ratio"
      description: "Poisson ratio of the equivalent section (shear modulus E/(2(1+nu))) [-]"
      validation:
        bounds<>: [0.0, 0.5]
    damping_ratio:
      type: double
      default_from: "cbha_kinematics.rod_plant:RodPlantConfig.damping_ratio"
      description: "damping ratio of the first bending mode [-]"
      validation:
        bounds<>: [0.0, 10.0]
    gravity_m_s2:
      type: double
      default_from: "cbha_kinematics.rod_plant:RodPlantConfig.gravity_m_s2"
      description: "gravitational acceleration, world -z [m/s^2] (0 = weightless)"
      validation:
        bounds<>: [0.0, 100.0]
    mount_pitch_rad:
      type: double
      default_from: "cbha_kinematics.rod_plant:RodPlantConfig.mount_pitch_rad"
      description: "true mount pitch of the arm base about the world y axis [rad] (Robotino-XT 48 deg)"
      validation:
        bounds<>: [-3.2, 3.2]
    actuation_interval_s:
      type: double
      default_from: "cbha_kinematics.rod_plant:RodPlantConfig.actuation_interval_s"
      description: "the rod's rest strains follow the tube lengths every this long [s]"
      validation:
        bounds<>: [1.0e-5, 0.1]
  tracker:
    enabled:
      type: bool
      default_from: "cbha_kinematics.tracker:TrackerConfig.enabled"
      description: publish the tracked tip (driver.plant cosserat only)
    rate_hz:
      type: double
      default_from: "cbha_kinematics.tracker:TrackerConfig.rate_hz"
      description: "tracker frame rate [Hz]"
      validation:
        bounds<>: [1.0, 1000.0]
    noise_std_m:
      type: double
      default_from: "cbha_kinematics.tracker:TrackerConfig.noise_std_m"
      description: "position noise per axis, standard deviation [m]"
      validation:
        bounds<>: [0.0, 0.01]
    orientation_noise_std_rad:
      type: double
      default_from: "cbha_kinematics.tracker:TrackerConfig.orientation_noise_std_rad"
      description: "orientation noise per axis, standard deviation [rad]"
      validation:
        bounds<>: [0.0, 0.5]
    latency_s:
      type: double
      default_from: "cbha_kinematics.tracker:TrackerConfig.latency_s"
      description: "capture -> publication latency; header.stamp = capture time [s]"
      validation:
        bounds<>: [0.0, 1.0]
    dropout_probability:
      type: double
      default_from: "cbha_kinematics.tracker:TrackerConfig.dropout_probability"
      description: "probability that a frame is lost [-]"
      validation:
        bounds<>: [0.0, 0.99]
    seed:
      type: int
      default_from: "cbha_kinematics.tracker:TrackerConfig.seed"
      description: "seed of the tracker's noise/dropout RNG [-]"
      validation:
        bounds<>: [0, 2147483647]
