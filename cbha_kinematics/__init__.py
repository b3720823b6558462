"""cbha: ROS 2 Jazzy node suite for the Robotino-XT CBHA two-segment pneumatic continuum manipulator.

The pure core (no rclpy import): geometry, kinematics, ik, trajectories, workspace, pneumatics, bag.
The thin ROS layer: nodes/ (one module per node) and cli/ (the `cbha` command).
"""

__version__ = "0.1.0"
