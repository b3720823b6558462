"""The one source of defaults: ROS 2 parameter YAML files in config/, read by the nodes and the CLI.

A file holds a ``/**`` section (shared by every node: geometry, limits) and one ``/**/<node>`` section per
node (``/**/`` so that it matches the node in any namespace: ``/cbha``, ``/arm1``, ...).
``load_parameters`` returns what a node named ``node_name`` would receive from
``--ros-args --params-file FILE``: the shared section overlaid by its own, as flat dotted keys
(``geometry.tube_length_min_m``), exactly as rclpy names nested parameters.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

PACKAGE = "cbha_kinematics"
DEFAULT_CONFIG_NAME = "cbha.yaml"
# libyaml's loader when PyYAML was built with it (the wheels are): the same documents, ~10x less CPU than
# the pure-Python SafeLoader (the parameter schema, parsed at every node's start, cost ~0.1 s).
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_yaml(text: str) -> Any:
    """``yaml.safe_load(text)`` with libyaml's C loader where available (same result, same errors)."""
    return yaml.load(text, Loader=_YAML_LOADER)


def config_dir() -> Path:
    """config/ of the source tree, or share/cbha_kinematics/config of an installed package."""
    source = Path(__file__).resolve().parent.parent / "config"
    if (source / DEFAULT_CONFIG_NAME).is_file():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE)) / "config"
    except Exception as exc:  # pragma: no cover - only on a broken install
        raise FileNotFoundError(
            f"cannot find {DEFAULT_CONFIG_NAME}: not in {source} and package {PACKAGE} is not installed"
        ) from exc


def default_config_path() -> Path:
    """Path of config/cbha.yaml (override with the CBHA_CONFIG environment variable)."""
    env = os.environ.get("CBHA_CONFIG")
    return Path(env) if env else config_dir() / DEFAULT_CONFIG_NAME


def preset_path(name: str) -> Path:
    """config/<name>.yaml, e.g. preset_path('paper_gains')."""
    path = config_dir() / f"{name}.yaml"
    if not path.is_file():
        available = sorted(p.stem for p in config_dir().glob("*.yaml"))
        raise FileNotFoundError(f"no preset {name!r} in {config_dir()} (available: {', '.join(available)})")
    return path


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping -> flat dotted keys, as rclpy names nested parameters."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def _section(document: Mapping[str, Any], key: str, path: Path) -> dict[str, Any]:
    section = document.get(key)
    if section is None:
        return {}
    if not isinstance(section, Mapping) or "ros__parameters" not in section:
        raise ValueError(f"{path}: section {key!r} must hold a 'ros__parameters' mapping")
    return flatten(section["ros__parameters"] or {})


def load_parameters(node_name: str, *paths: str | os.PathLike[str],
                    namespace: str = "/cbha") -> dict[str, Any]:
    """Parameters a node called ``node_name`` in ``namespace`` gets from these params files, later files
    winning. Sections that match it: ``/**``, ``/**/<node>`` (the form config/cbha.yaml uses: any
    namespace), ``<namespace>/<node>``, and ``<node>`` / ``/<node>`` (which rclpy matches only for a node in
    the root namespace; read here for old files).

    With no path, config/cbha.yaml. Raises FileNotFoundError or ValueError naming the file.
    """
    files = [Path(p) for p in paths] or [default_config_path()]
    params: dict[str, Any] = {}
    for path in files:
        if not path.is_file():
            raise FileNotFoundError(f"parameter file not found: {path}")
        document = load_yaml(path.read_text()) or {}
        if not isinstance(document, Mapping):
            raise ValueError(f"{path}: expected a mapping of node names to 'ros__parameters'")
        own = f"{namespace.rstrip('/')}/{node_name}"
        for key in ("/**", node_name, f"/{node_name}", f"/**/{node_name}", own):
            params.update(_section(document, key, path))
    return params


def subtree(params: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """The keys under ``prefix.`` with the prefix removed (``subtree(p, 'geometry')``)."""
    cut = prefix + "."
    return {k[len(cut):]: v for k, v in params.items() if k.startswith(cut)}


def sim_time_parameters(node_name: str, paths: Sequence[str | os.PathLike[str]],
                        overrides: Mapping[str, Mapping[str, Any]] | None = None,
                        realtime_factor: float = 0.0, pause_at_s: float = -1.0,
                        await_commands: bool = False) -> dict[str, Any]:
    """Parameters of ``node_name`` for a simulated-time run (docs/simtime.md; `cbha run --sim-time`, the
    launch file's ``use_sim_time:=true``).

    use_sim_time for every node; the lockstep periods from the nodes' own rates in the params files
    ``paths`` (+ per-node ``overrides``); the clock master's real-time factor (0 = as fast as possible) and
    pause (< 0: never); ``await_commands``: ik_node is started with the master, so the first tick's command
    is owed from the start (``sim.await_commands``); no SCHED_FIFO (a lockstep run computes flat out:
    real-time priority would only starve the recorder).
    """
    extra = overrides or {}

    def rate_hz(node: str, key: str, default: float) -> float:
        params = load_parameters(node, *paths)
        params.update(extra.get(node, {}))
        return float(params.get(key, default))

    out: dict[str, Any] = {"use_sim_time": True}
    priority = {"driver_node": "driver.realtime_priority", "ik_node": "realtime_priority",
                "fk_node": "realtime_priority"}.get(node_name)
    if priority:
        out[priority] = 0
    if node_name == "driver_node":
        out.update({"sim.pause_at_s": float(pause_at_s), "sim.realtime_factor": float(realtime_factor),
                    "sim.command_period_s": 1.0 / rate_hz("ik_node", "ik.rate_hz", 100.0),
                    "sim.await_commands": bool(await_commands)})
    elif node_name == "ik_node":
        out.update({"lockstep.setpoint_period_s": 1.0 / rate_hz("trajectory_node", "rate_hz", 100.0),
                    "lockstep.measurement_period_s":
                        1.0 / rate_hz("driver_node", "driver.sensor_rate_hz", 200.0)})
    return out
