"""`cbha` entry point: one sub-command module per area, each adding its parsers.

Sub-command modules expose ``register(subparsers)``; each parser sets ``func(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Modules that register sub-commands (in --help order).
COMMAND_MODULES = (
    "cbha_kinematics.cli.kinematics_commands",  # fk, ik, track, workspace
    "cbha_kinematics.cli.run_command",  # run
    "cbha_kinematics.cli.command_commands",  # send, jog
    "cbha_kinematics.cli.bag_commands",  # record, replay, validate, bag
    "cbha_kinematics.cli.calibrate_command",  # calibrate
    "cbha_kinematics.cli.view_command",  # view
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cbha",
        description="cbha: kinematics, simulation, recording and validation for the Robotino-XT CBHA.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"cbha {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
