"""`cbha record`, `cbha replay`, `cbha validate`, `cbha bag info|repair`: argument parsing and printing.

rclpy is imported only by record and replay (lazily); validate and bag work without ROS.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from cbha_kinematics.names import TOPIC_TYPES
from cbha_kinematics.nodes.bag_player_args import add_replay_arguments

DEFAULT_BAG_DIR = Path("bags")


def register(subparsers: Any) -> None:
    """Add record, replay, validate and bag to the `cbha` parser."""
    p = subparsers.add_parser(
        "record",
        help="record every cbha topic to a rosbag2 MCAP bag (Ctrl-C stops)",
        description="Record cbha topics (raw CDR) into bags/<run-name>/ "
        "(rosbag2 metadata v8, MCAP). Stops cleanly on SIGINT/SIGTERM.",
    )
    p.add_argument(
        "bag", nargs="?", default=None, help="bag directory to create (default: bags/run_<date>_<time>)"
    )
    p.add_argument(
        "--topics",
        nargs="+",
        default=None,
        metavar="TOPIC",
        help=f"topics to record (default: all {len(TOPIC_TYPES)} of cbha_kinematics.names)",
    )
    p.add_argument(
        "--params-file", default="", help="run parameters stored in the bag (default config/cbha.yaml)"
    )
    p.add_argument("--compression", choices=("zstd", "none"), default="zstd", help="per-chunk compression")
    p.add_argument("--chunk-size", type=int, default=None, help="chunk size [bytes] (default 262144)")
    p.add_argument(
        "--max-chunk-age",
        type=float,
        default=None,
        help="close a chunk at least this often [s]: bounds the loss on SIGKILL (default 0.5)",
    )
    p.set_defaults(func=cmd_record)

    p = subparsers.add_parser(
        "replay",
        help="republish a bag on DDS with its original timing",
        description="Replay a bag like `ros2 bag play`.",
    )
    add_replay_arguments(p)
    p.set_defaults(func=cmd_replay)

    p = subparsers.add_parser(
        "validate",
        help="offline validation: FK of recorded lengths vs the desired path",
        description="Recompute FK from the recorded measured tube lengths, align with "
        "the desired trajectory and report tip errors (Table 2), tube range, "
        "pressures, IK status and loop rates. No ROS needed.",
    )
    p.add_argument("bag", help="bag directory")
    p.add_argument("--json", action="store_true", help="print the report as JSON (SI units)")
    p.add_argument(
        "--plots", metavar="DIR", default=None, help="write PNG figures (Figs. 6-8 and more) to DIR"
    )
    p.add_argument(
        "--params-file",
        default=None,
        help="geometry parameters (default: those stored in the bag, else config/cbha.yaml)",
    )
    p.add_argument(
        "--trajectory",
        metavar="NAME",
        default=None,
        help="validate only the setpoints of this trajectory_name (e.g. circle: no approach move)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_validate)

    p = subparsers.add_parser("bag", help="bag utilities: info, repair, trim")
    sub = p.add_subparsers(dest="bag_command", metavar="{info,repair,trim}")
    q = sub.add_parser("info", help="topics, types, counts, duration (like `ros2 bag info`)")
    q.add_argument("bag")
    q.add_argument("--json", action="store_true")
    q.add_argument("--check", action="store_true", help="also read every message and compare with the index")
    q.set_defaults(func=cmd_info)
    q = sub.add_parser(
        "repair", help="rebuild metadata.yaml, indexes and summary of a bag whose recorder died"
    )
    q.add_argument("bag")
    q.add_argument("--no-backup", action="store_true", help="do not keep the damaged file as <file>.orig")
    q.set_defaults(func=cmd_repair)
    q = sub.add_parser("trim", help="copy a time window and/or some topics of a bag into a new bag")
    q.add_argument("bag")
    q.add_argument("output", help="new bag directory")
    q.add_argument("--topics", nargs="+", default=None, metavar="TOPIC", help="keep only these topics")
    q.add_argument("--exclude", nargs="+", default=(), metavar="TOPIC", help="drop these topics")
    q.add_argument("--start", type=float, default=None, help="from this time [s after the first message]")
    q.add_argument("--end", type=float, default=None, help="up to this time [s after the first message]")
    q.set_defaults(func=cmd_trim)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _print(text: str) -> None:
    """print, tolerating a closed pipe (`cbha validate BAG | head`)."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit


def cmd_record(args: argparse.Namespace) -> int:
    bag = args.bag or str(DEFAULT_BAG_DIR / f"run_{time.strftime('%Y%m%d_%H%M%S')}")
    if Path(bag).exists():
        raise ValueError(f"bag {bag} exists already; choose another name")
    ros_args = [
        "recorder_node",
        "--ros-args",
        "-p",
        f"bag_path:={bag}",
        "-p",
        f"compression:={args.compression}",
    ]
    if args.topics:
        unknown = [t for t in args.topics if t not in TOPIC_TYPES]
        if unknown:
            raise ValueError(f"unknown topic(s) {unknown}; known: {', '.join(TOPIC_TYPES)}")
        ros_args += ["-p", "topics:=[" + ",".join(f"'{t}'" for t in args.topics) + "]"]
    if args.params_file:
        ros_args += ["-p", f"params_file:={args.params_file}"]
    if args.chunk_size is not None:
        ros_args += ["-p", f"chunk_size_bytes:={args.chunk_size}"]
    if args.max_chunk_age is not None:
        ros_args += ["-p", f"max_chunk_age_s:={args.max_chunk_age}"]
    from cbha_kinematics.nodes import recorder_node

    return recorder_node.main(ros_args)


def cmd_replay(args: argparse.Namespace) -> int:
    from cbha_kinematics.nodes import bag_player

    return bag_player.run(args)


def cmd_validate(args: argparse.Namespace) -> int:
    from cbha_kinematics.bag.validate import validate_bag

    report = validate_bag(
        args.bag,
        trajectory=args.trajectory,
        params_file=args.params_file,
        progress=not args.no_progress and not args.json and sys.stderr.isatty(),
    )
    if args.plots:
        from cbha_kinematics.bag.plots import write_plots

        write_plots(report, args.plots)
    if args.json:
        _print(json.dumps(report.to_json_dict(), indent=2))
    else:
        _print(report.table() + (f"\nplots written to {args.plots}/" if args.plots else ""))
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    from cbha_kinematics.bag.reader import bag_info

    info = bag_info(args.bag)
    if args.check:
        from cbha_kinematics.bag.reader import check_bag

        check_bag(args.bag, progress=sys.stderr.isatty())  # BagError (exit 2) names unreadable topics
    if args.json:
        print(
            json.dumps(
                {
                    "path": str(info.path),
                    "duration_s": info.duration_s,
                    "start_ns": info.start_ns,
                    "message_count": info.message_count,
                    "message_counts": info.counts(),
                    "types": {t.name: t.msgtype for t in info.topics},
                    "size_bytes": info.size_bytes,
                    "custom_data": {k: v for k, v in info.custom_data.items() if k != "cbha.parameters_yaml"},
                },
                indent=2,
            )
        )
    else:
        _print(info.format())
    return 0


def cmd_repair(args: argparse.Namespace) -> int:
    from cbha_kinematics.bag.repair import repair_bag

    _print(repair_bag(args.bag, backup=not args.no_backup).summary())
    return 0


def cmd_trim(args: argparse.Namespace) -> int:
    from cbha_kinematics.bag.trim import trim_bag

    report = trim_bag(
        args.bag, args.output, topics=args.topics, exclude=args.exclude, start_s=args.start, end_s=args.end
    )
    _print(report.summary())
    return 0
