"""cbha: ROS 2 Jazzy node suite for the Robotino-XT CBHA two-segment pneumatic continuum manipulator.

Three layers, each importing only the ones before it (test/test_layers.py holds this):

- the core (this package's modules, ``bag`` and ``sim``; no rclpy): geometry, kinematics, ik,
  ik_reference, ik_loop, trajectories, workspace, pneumatics, pneumatics_reference, rod_plant, tracker,
  calibration, truth, paper_reference, stamps, lockstep, status, config, names, parameters (the
  parameter schema, schema/*.yaml), bag, sim (simulations on the core: IK
  tracking, the pneumatics demo);
- the ROS layer ``nodes`` (one module per node, shared glue in ``nodes/common.py``);
- the application layer ``cli`` (the ``cbha`` command and its process orchestration).

``__all__`` lists the core's public modules (``from cbha_kinematics import *`` imports no rclpy).
"""

__version__ = "0.1.0"

__all__ = [
    "bag",
    "calibration",
    "cdr",
    "config",
    "geometry",
    "goals",
    "ik",
    "ik_loop",
    "ik_reference",
    "kinematics",
    "lockstep",
    "names",
    "paper_reference",
    "parameters",
    "pneumatics",
    "pneumatics_reference",
    "rod_plant",
    "servo",
    "sim",
    "stamps",
    "status",
    "tracker",
    "trajectories",
    "truth",
    "view_scene",
    "workspace",
]
