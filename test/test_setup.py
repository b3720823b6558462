"""The project's own setup is idempotent and its env file alone is enough to use the workspace."""

from __future__ import annotations

import subprocess

from helpers.ros_env import REPO


def run_bash(script: str, clean_env: bool = False) -> subprocess.CompletedProcess:
    env = {"HOME": "/root", "PATH": "/usr/local/bin:/usr/bin:/bin"} if clean_env else None
    return subprocess.run(
        ["bash", "-c", script], cwd=REPO, capture_output=True, text=True, env=env, timeout=600
    )


def test_setup_rerun_changes_nothing():
    """A second run neither recreates the venv nor rebuilds: it only says it is ready."""
    first = run_bash("bash scripts/setup.sh")
    assert first.returncode == 0, first.stderr
    before = (REPO / "install/cbha_msgs/lib/libcbha_msgs__rosidl_generator_c.so").stat().st_mtime_ns
    second = run_bash("bash scripts/setup.sh")
    assert second.returncode == 0, second.stderr
    assert "creating" not in second.stdout and "colcon build" not in second.stdout, second.stdout
    assert (REPO / "install/cbha_msgs/lib/libcbha_msgs__rosidl_generator_c.so").stat().st_mtime_ns == before


def test_env_file_alone_gives_rclpy_cbha_msgs_and_the_executables():
    """From a bare environment (no venv, no ROS variables), sourcing env.sh is all it takes."""
    script = (
        "set -euo pipefail; source ./env.sh; "
        "python -c 'import rclpy, cbha_msgs.msg, cbha_kinematics; "
        "rclpy.init(); rclpy.shutdown(); print(\"ok\")'; "
        "command -v cbha; command -v ik_node; echo $ROS_AUTOMATIC_DISCOVERY_RANGE $RMW_IMPLEMENTATION "
        '$_ROS_WHEELS_BOOTSTRAP_COMPLETE; test -w "$ROS_LOG_DIR" && echo log-writable'
    )
    result = run_bash(script, clean_env=True)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.split()
    assert lines[0] == "ok"
    assert lines[1].endswith("install/cbha_kinematics/lib/cbha_kinematics/cbha")
    assert "LOCALHOST" in lines and "rmw_fastrtps_cpp" in lines and "log-writable" in lines
