"""The command line of bag_player (= `cbha replay`), without rclpy, so `cbha` builds its parser without ROS.

``add_replay_arguments`` defines the options once; ``replay_options`` turns parsed arguments into the
keywords of ``bag_player.replay`` (every option reaches it: a test holds the two lists equal).
"""

from __future__ import annotations

import argparse
from typing import Any


def add_replay_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of `cbha replay` and of bag_player's own main."""
    parser.add_argument("bag", help="bag directory (rosbag2, MCAP or SQLite)")
    parser.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    parser.add_argument(
        "--topics", nargs="+", default=None, metavar="TOPIC", help="only these topics (default: all)"
    )
    parser.add_argument(
        "--delay", type=float, default=0.5, help="wait before the first message [s] (discovery)"
    )
    parser.add_argument("--clock", action="store_true", help="also publish /clock with the bag time")
    parser.add_argument(
        "--wait-for-subscribers",
        type=float,
        default=0.0,
        metavar="S",
        help="first wait up to S seconds until every topic has a subscriber (0: do not wait)",
    )


def replay_options(args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments of ``bag_player.replay`` from parsed replay arguments (all but the bag)."""
    return {
        "rate": args.rate,
        "topics": args.topics,
        "delay_s": args.delay,
        "clock": args.clock,
        "wait_for_subscribers_s": args.wait_for_subscribers,
    }
