# The paper's W and K (Sect. 3): W = diag(1, 1, 1, 0.5, 1, 1), K = diag(0.005, 0.005, 10, 10, 0.05),
# K in chi order [theta_x, theta_y, x, y, z]. Plain eq. 7: no limit avoidance, no null-space motion.
# The paper tracks the position only ("the tip orientation is omitted"), hence task: position.
# Overlay on config/cbha.yaml: --params-file config/cbha.yaml --params-file config/paper_gains.yaml
# (`cbha track --gains paper`).
/**/ik_node:
  ros__parameters:
    ik:
      task: position
      joint_weights: [1.0, 1.0, 1.0, 0.5, 1.0, 1.0]
      gains: [0.005, 0.005, 10.0, 10.0, 0.05]
      joint_limit_avoidance: false
      nullspace_gain: 0.0
