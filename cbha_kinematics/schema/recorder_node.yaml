# recorder_node (nodes/recorder_node.py): all read at start. Format: cbha_kinematics/parameters.py.
recorder_node:
  bag_path:
    type: string
    default_value: ""
    description: "bag directory to create ('' = bags/run_<date>_<time>)"
    read_only: true
  topics:
    type: string_array
    default_from: "cbha_kinematics.names:TOPIC_TYPES"
    description: >-
      topics to record, of names.RECORDED_TYPES (default: every topic of names.TOPIC_TYPES; cbha run adds
      /tf and /tf_static; names of the default namespace /cbha or relative, recorded in the recorder's
      namespace)
    read_only: true
  compression:
    type: string
    default_value: zstd
    description: "MCAP chunk compression: 'zstd' or 'none'"
    read_only: true
    validation:
      one_of<>: [[zstd, none]]
  chunk_size_bytes:
    type: int
    default_from: "cbha_kinematics.bag.writer:DEFAULT_CHUNK_SIZE_BYTES"
    description: "MCAP chunk size [bytes]"
    read_only: true
  max_chunk_age_s:
    type: double
    default_from: "cbha_kinematics.bag.writer:DEFAULT_MAX_CHUNK_AGE_S"
    description: "a chunk is closed (written, flushed) once it is older than this [s]"
    read_only: true
  params_file:
    type: string
    default_value: ""
    description: "params file stored in the bag ('' = config/cbha.yaml)"
    read_only: true
