"""The `cbha` command (application layer): argument parsing, printing and process orchestration.

Every computation lives in the core; the nodes it starts are the ROS layer's (``cbha_kinematics.nodes``).
"""

__all__ = ["bag_commands", "calibrate_command", "command_commands", "kinematics_commands", "main",
           "process_group", "run_command", "view_command"]
