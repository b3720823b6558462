"""The simulated CBHA closed loop on a real ROS 2 Jazzy install: every node in its own process.

    ros2 launch cbha_kinematics cbha_sim.launch.py
    ros2 launch cbha_kinematics cbha_sim.launch.py use_composition:=true
    ros2 launch cbha_kinematics cbha_sim.launch.py autostart_trajectory:=true bag_name:=circle_01
    ros2 launch cbha_kinematics cbha_sim.launch.py params_file:=/path/my.yaml gains_preset:=paper
    ros2 launch cbha_kinematics cbha_sim.launch.py use_sim_time:=true realtime_factor:=1.0

Nodes (package cbha_kinematics; names, start order and gain presets from cbha_kinematics/names.py, as
`cbha run` uses them): recorder_node, driver_node, fk_node, ik_node, trajectory_node. Each gets
the same parameter files, in this order (later files win): ``params_file`` (default
share/cbha_kinematics/config/cbha.yaml), then the ``gains_preset`` file, as in ``cbha run --gains``:
'none' (default: cbha.yaml's gains), 'paper' (config/paper_gains.yaml, the paper's W and K), any
config/<PRESET>.yaml name, or a path. Then per-node overrides from the launch arguments: recorder_node
``bag_path`` = <bag_dir>/<bag_name> (empty name: the recorder picks bags/run_<date>_<time>) and
``params_file`` (stored in the bag's metadata); trajectory_node ``autostart``. With ``use_sim_time:=true``
every node runs on simulated time in lockstep, driver_node publishing /clock (the parameters
``config.sim_time_parameters`` gives, as `cbha run --sim-time`; the clock runs from the start, at most
``realtime_factor`` simulated seconds per wall second, 0 = as fast as the nodes keep up).

The recorder starts first, so the bag holds the run from its first message.

``use_composition:=true`` (as nav2's bringup names it): driver_node, fk_node, ik_node and trajectory_node in
one process, ``suite_node``, delivering to each other in-process (65-75 % of the CPU; what
`cbha run` does by default); the recorder stays its own process. Each node keeps its name and parameters:
the per-node overrides then go in a params file with one section per node (a temporary directory), since
a parameter dict given to a process would reach all of its nodes. respawn restarts the whole process.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from cbha_kinematics.config import sim_time_parameters
from cbha_kinematics.names import COMPOSABLE_NODES, DEFAULT_NAMESPACE, GAIN_PRESETS, NODES, TRAJECTORY_START
from launch import LaunchContext, LaunchDescription

PACKAGE = "cbha_kinematics"


def _config(name: str) -> str:
    return os.path.join(get_package_share_directory(PACKAGE), "config", name)


def _preset_file(preset: str) -> str:
    """'' for none; an existing path as is; else share/cbha_kinematics/config/<preset>.yaml."""
    name = GAIN_PRESETS.get(preset, preset)
    if not name or os.path.isfile(name):
        return name
    return _config(f"{name}.yaml")


def _nodes(context: LaunchContext) -> list[Node]:
    """One Node action per executable, all with the same params files (resolved launch arguments)."""
    params_file = LaunchConfiguration("params_file").perform(context)
    gains_preset = _preset_file(LaunchConfiguration("gains_preset").perform(context).strip())
    bag_name = LaunchConfiguration("bag_name").perform(context)
    bag_dir = LaunchConfiguration("bag_dir").perform(context)
    namespace = LaunchConfiguration("namespace").perform(context).strip() or DEFAULT_NAMESPACE
    autostart = LaunchConfiguration("autostart_trajectory").perform(context).strip().lower()
    if autostart not in ("true", "false"):
        raise ValueError(f"autostart_trajectory must be true or false, got {autostart!r}")
    sim_time = LaunchConfiguration("use_sim_time").perform(context).strip().lower()
    if sim_time not in ("true", "false"):
        raise ValueError(f"use_sim_time must be true or false, got {sim_time!r}")
    composed = LaunchConfiguration("use_composition").perform(context).strip().lower()
    if composed not in ("true", "false"):
        raise ValueError(f"use_composition must be true or false, got {composed!r}")
    factor_text = LaunchConfiguration("realtime_factor").perform(context).strip()
    try:
        realtime_factor = float(factor_text)
    except ValueError:
        raise ValueError(f"realtime_factor must be a number >= 0, got {factor_text!r}") from None
    if not realtime_factor >= 0.0:
        raise ValueError(f"realtime_factor must be a number >= 0, got {factor_text!r}")
    files = [params_file] + ([gains_preset] if gains_preset else [])
    for path in files:
        if not os.path.isfile(path):
            raise FileNotFoundError(f"cbha_sim.launch.py: parameter file not found: {path}")

    overrides: dict[str, dict[str, object]] = {
        "recorder_node": {
            "bag_path": os.path.join(bag_dir, bag_name) if bag_name else "",
            "params_file": params_file,
        },
        "trajectory_node": {"autostart": autostart == "true"},
    }
    if sim_time == "true":
        for name in NODES:
            overrides[name] = {**overrides.get(name, {}),
                               **sim_time_parameters(name, files, overrides, realtime_factor)}
    separate = [n for n in NODES if composed == "false" or n not in COMPOSABLE_NODES]
    actions = [
        Node(
            package=PACKAGE,
            executable=name,
            name=name,
            namespace=namespace,
            output="screen",
            emulate_tty=True,
            respawn=True,  # a node that exits is started again (cbha run --respawn does the same)
            respawn_delay=0.5,
            parameters=[*files, *([overrides[name]] if name in overrides else [])],
        )
        for name in separate
    ]
    if composed == "true":
        from cbha_kinematics.cli.process_group import write_overrides_file

        folder = Path(tempfile.mkdtemp(prefix="cbha_launch_"))
        own = [str(write_overrides_file(folder / f"{n}.yaml", n, overrides[n]))
               for n in COMPOSABLE_NODES if overrides.get(n)]
        actions.insert(1, Node(  # after the recorder, as the separate nodes start
            package=PACKAGE,
            executable="suite_node",  # no name=: a node-name remap would rename every node in it
            namespace=namespace,
            arguments=["--nodes", ",".join(COMPOSABLE_NODES)],
            output="screen",
            emulate_tty=True,
            respawn=True,
            respawn_delay=0.5,
            parameters=[*files, *own],
        ))
    return actions


def generate_launch_description() -> LaunchDescription:
    """Launch arguments (params_file, gains_preset, bag_name, bag_dir, namespace, autostart_trajectory,
    use_sim_time, realtime_factor) and the nodes."""
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "params_file", default_value=_config("cbha.yaml"),
                description="ROS 2 params file every node reads (the suite's single source of defaults)",
            ),
            DeclareLaunchArgument(
                "gains_preset", default_value="none",
                description="IK gains preset applied after params_file: none, paper "
                            "(config/paper_gains.yaml), a config/<PRESET>.yaml name, or a path",
            ),
            DeclareLaunchArgument(
                "bag_name", default_value="",
                description="name of the bag the recorder writes under bag_dir ('' = run_<date>_<time>)",
            ),
            DeclareLaunchArgument("bag_dir", default_value="bags", description="folder of the bags"),
            DeclareLaunchArgument(
                "namespace", default_value=DEFAULT_NAMESPACE,
                description="namespace of the arm: every topic, service and action under it (/diagnostics "
                            "stays global); one launch per arm, e.g. namespace:=/arm1 and namespace:=/arm2",
            ),
            DeclareLaunchArgument(
                "autostart_trajectory", default_value="false",
                description="true: trajectory_node starts its trajectory at once (else call "
                            f"{TRAJECTORY_START})",
            ),
            DeclareLaunchArgument(
                "use_sim_time", default_value="false",
                description="true: simulated time in lockstep, driver_node publishes /clock "
                            "(as cbha run --sim-time)",
            ),
            DeclareLaunchArgument(
                "use_composition", default_value="false",
                description="true: driver, fk, ik and trajectory nodes in one process (suite_node, "
                            "in-process delivery, as cbha run's default); false: each node its own process",
            ),
            DeclareLaunchArgument(
                "realtime_factor", default_value="0.0",
                description="with use_sim_time: at most this many simulated seconds per wall second "
                            "(0 = as fast as the nodes keep up, 1 = paced to the wall clock)",
            ),
            OpaqueFunction(function=_nodes),
        ]
    )
