"""suite_node: several of the suite's nodes in one process (the default of `cbha run`).

    ros2 run cbha_kinematics suite_node [--nodes driver_node,fk_node,ik_node,trajectory_node] \\
        --ros-args --params-file config/cbha.yaml -r __ns:=/cbha

rclpy has no component containers; this is its form of composition (ros2/examples' ``composed.py``): the
nodes are the same classes as their own executables, each keeps its name, parameters (its section of the
params files), topics, services and actions, and they spin on one events executor. Messages between them
are delivered in-process by Fast DDS, which is where the per-node processes spent most of their CPU
(docs/performance.md "Composition"). The recorder is not composed: it stays its own process, so a crash
of the control process cannot lose what was recorded.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence

from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from cbha_kinematics.names import COMPOSABLE_NODES


def node_factory(name: str) -> Callable[[], Node]:
    """The class of the node ``name``: ``NODE_CLASS`` of the module ``cbha_kinematics.nodes.<name>``
    (imported on use: a process loads what it runs); ValueError unless ``name`` is in COMPOSABLE_NODES."""
    if name not in COMPOSABLE_NODES:
        raise ValueError(f"suite_node cannot hold {name!r}: choose from {', '.join(COMPOSABLE_NODES)}")
    return importlib.import_module(f"cbha_kinematics.nodes.{name}").NODE_CLASS


def parse_nodes(text: str) -> list[str]:
    """``driver_node,fk_node`` -> the names, in the suite's order (the driver first: the clock master under
    simulated time comes up before its followers); ValueError for an unknown or repeated name."""
    listed = [n.strip() for n in text.split(",") if n.strip()]
    if not listed:
        raise ValueError("--nodes: no node named")
    for n in listed:
        if n not in COMPOSABLE_NODES:
            raise ValueError(f"--nodes: unknown node {n!r} (choose from {', '.join(COMPOSABLE_NODES)})")
    if len(set(listed)) != len(listed):
        raise ValueError(f"--nodes: a node named twice in {text!r}")
    return [n for n in COMPOSABLE_NODES if n in listed]


def main(args: Sequence[str] | None = None) -> int:
    import argparse

    from cbha_kinematics.nodes.common import run_nodes

    argv = list(args if args is not None else sys.argv)
    parser = argparse.ArgumentParser(prog="suite_node", description=__doc__.split("\n", 1)[0])
    parser.add_argument("--nodes", default=",".join(COMPOSABLE_NODES), metavar="NODE,...",
                        help=f"the nodes to run in this process (default: {','.join(COMPOSABLE_NODES)})")
    options = parser.parse_args(remove_ros_args(argv)[1:])
    try:
        factories = [(n, node_factory(n)) for n in parse_nodes(options.nodes)]
    except ValueError as exc:
        parser.error(str(exc))
    return run_nodes(factories, argv)


if __name__ == "__main__":
    sys.exit(main())
