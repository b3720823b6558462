"""`cbha view`: the live Foxglove view (nodes/view_node.py, docs/view.md)."""

from __future__ import annotations

import argparse
from typing import Any


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "view", help="live Foxglove view of a running suite or a replay (Foxglove WebSocket server)",
        description="Serve the suite's topics to Foxglove (open ws://HOST:PORT, layout "
                    "config/cbha.foxglove.json): "
                    "backbone and tubes coloured by pressure, desired path, tip trail, tip error, IK status, "
                    "pressures.")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="TCP port (default 8765)")
    p.add_argument("--ros-args", dest="ros_args", nargs=argparse.REMAINDER, default=None, metavar="ARG",
                   help="ROS arguments for the view node, to the end of the line (e.g. --ros-args -r "
                        "__ns:=/arm1 -p use_sim_time:=true)")
    p.set_defaults(func=cmd_view)


def cmd_view(args: argparse.Namespace) -> int:
    from cbha_kinematics.nodes.common import run_node
    from cbha_kinematics.nodes.view_node import ViewNode
    ros_args = ["--ros-args", *args.ros_args] if args.ros_args is not None else []
    run_node(lambda: ViewNode(args.host, args.port), ["cbha_view", *ros_args])
