"""The workspace is laid out as colcon and `ros2 run` expect on a real Jazzy install.

`ros2 run PKG EXE` resolves get_package_prefix(PKG)/lib/PKG/EXE; the ament index must list both
packages; every console script declared in setup.py must resolve that way and answer --help (the
cbha command) or start, join the ROS graph and stop cleanly on SIGINT (the nodes).
"""

from __future__ import annotations

import ast
import os
import subprocess
import time
from pathlib import Path

import pytest
from ament_index_python.packages import (
    get_package_prefix,
    get_package_share_directory,
    get_packages_with_prefixes,
)
from catkin_pkg.package import parse_package
from helpers.ros_env import REPO, child_env, spawn, stop

from cbha_kinematics.names import COMPOSABLE_NODES, SUITE_PROCESS

PACKAGE = "cbha_kinematics"


def declared_console_scripts() -> dict[str, str]:
    """name -> 'module:function' from setup.py's CONSOLE_SCRIPTS (parsed, not imported)."""
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(
            getattr(t, "id", "") == "CONSOLE_SCRIPTS" for t in node.targets
        ):
            entries = ast.literal_eval(node.value)
            return dict(entry.replace(" ", "").split("=", 1) for entry in entries)
    raise AssertionError("setup.py declares no CONSOLE_SCRIPTS")


SCRIPTS = declared_console_scripts()
NODES = sorted(name for name in SCRIPTS if name.endswith("_node"))


def ros2_run_path(exe: str) -> Path:
    """Exactly ros2run's lookup: get_package_prefix(pkg) + /lib/<pkg>/<exe>."""
    return Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE / exe


def test_ament_index_lists_both_packages_with_their_manifests():
    packages = get_packages_with_prefixes()
    for pkg in (PACKAGE, "cbha_msgs"):
        assert pkg in packages, f"{pkg} missing from the ament index"
        manifest = Path(get_package_share_directory(pkg)) / "package.xml"
        assert parse_package(str(manifest)).name == pkg


def test_package_manifest_is_format_3_and_declares_runtime_dependencies():
    manifest = parse_package(str(REPO / "package.xml"))
    assert manifest.package_format == 3
    assert manifest.get_build_type() == "ament_python"
    exec_deps = {d.name for d in manifest.exec_depends + manifest.build_export_depends} | {
        d.name for d in manifest.run_depends
    }
    for dep in (
        "rclpy",
        "cbha_msgs",
        "geometry_msgs",
        "sensor_msgs",
        "visualization_msgs",
        "diagnostic_msgs",
    ):
        assert dep in exec_deps, f"package.xml lacks a runtime dependency on {dep}"


def test_installed_config_and_launch_files_are_the_sources():
    share = Path(get_package_share_directory(PACKAGE))
    for source in [*REPO.glob("config/*.yaml"), *REPO.glob("launch/*.launch.py")]:
        installed = share / source.parent.name / source.name
        assert installed.is_file(), f"{source.name} is not installed to {installed.parent}"
        assert installed.read_bytes() == source.read_bytes()


@pytest.mark.parametrize("exe", sorted(SCRIPTS))
def test_every_executable_resolves_as_ros2_run_would(exe):
    path = ros2_run_path(exe)
    assert path.is_file(), f"{path} does not exist"
    assert os.access(path, os.X_OK), f"{path} is not executable"


def test_cbha_command_answers_help(ros_domain):
    result = subprocess.run(
        [str(ros2_run_path("cbha")), "--help"],
        capture_output=True,
        text=True,
        env=child_env(ros_domain),
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "usage: cbha" in result.stdout


@pytest.mark.ros
@pytest.mark.parametrize("exe", NODES)
def test_every_node_starts_joins_the_graph_and_stops_on_sigint(exe, tmp_path, ros_domain):
    import rclpy

    extra = ["--ros-args", "--params-file", str(REPO / "config/cbha.yaml")]
    if exe == "recorder_node":
        extra += ["-p", f"bag_path:={tmp_path / 'bag'}"]
    proc = spawn([str(ros2_run_path(exe)), *extra], ros_domain, tmp_path / "node.log")
    # suite_node is a process, not a node: the graph shows the nodes it holds (all four by default)
    expected = set(COMPOSABLE_NODES) if exe == SUITE_PROCESS else {exe}
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        probe = rclpy.create_node("cbha_graph_probe", context=context)
        deadline = time.monotonic() + 30
        names: list[str] = []
        while time.monotonic() < deadline and proc.poll() is None:
            names = probe.get_node_names()
            if expected <= set(names):
                break
            time.sleep(0.1)
        log = (tmp_path / "node.log").read_text
        assert proc.poll() is None, f"{exe} exited with {proc.returncode}:\n{log()}"
        assert expected <= set(names), f"{expected} never appeared in the ROS graph (saw {names}):\n{log()}"
    finally:
        rclpy.try_shutdown(context=context)
        code = stop(proc, timeout_s=10)
    assert code == 0, (
        f"{exe} did not stop cleanly on SIGINT (exit {code}):\n{(tmp_path / 'node.log').read_text()}"
    )
