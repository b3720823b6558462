# fk_node (nodes/fk_node.py): all read at start. Format: cbha_kinematics/parameters.py.
fk_node:
  publish_tf:
    type: bool
    default_value: true
    description: >-
      publish /tf (cbha_base -> cbha_segment_k -> cbha_tip, every input, its stamp) and /tf_static
      (world -> cbha_base, geometry.mount_pitch_rad); docs/tf.md
    read_only: true
  marker_rate_hz:
    type: double
    default_value: 20.0
    description: "backbone MarkerArray publish rate [Hz] (0 = no markers)"
    read_only: true
    validation:
      bounds<>: [0.0, 1000.0]
  backbone_points_per_segment:
    type: int
    default_value: 16
    description: "points per segment arc in the markers [-]"
    read_only: true
    validation:
      bounds<>: [2, 512]
  frame_id:
    type: string
    default_value: ""
    description: >-
      frame of the poses and markers ('' = the input's frame_id, else cbha_base; set the world frame's name
      when geometry.mount_pitch_rad is set)
    read_only: true
  realtime_priority:
    type: int
    default_value: 0
    description: >-
      SCHED_FIFO priority of the node's threads (1..99, needs CAP_SYS_NICE or an rtprio limit; 0 = normal
      scheduling)
    read_only: true
    validation:
      bounds<>: [0, 99]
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
    description: "minimum period between repeated bad-input log lines [s]"
    read_only: true
    validation:
      bounds<>: [0.01, 3600.0]
  max_stamp_age_s:
    type: double
    default_value: 1.0
    description: "measured lengths stamped longer ago than this (node clock) are rejected [s]"
    read_only: true
    validation:
      bounds<>: [0.001, 1.0e+10]
  max_future_stamp_s:
    type: double
    default_from: "cbha_kinematics.stamps:MAX_FUTURE_STAMP_S"
    description: "measured lengths stamped further ahead of the node clock than this are rejected [s]"
    read_only: true
    validation:
      bounds<>: [0.0, 3600.0]
