"""`cbha replay` options reach the player (finding: --wait-for-subscribers was parsed but never passed on)."""

from __future__ import annotations

import argparse
import inspect
import subprocess
import time
from pathlib import Path

import pytest
from helpers.ros_env import child_env

from cbha_kinematics.bag.synthetic import synthetic_run, write_bag
from cbha_kinematics.nodes.bag_player_args import add_replay_arguments, replay_options


def test_every_replay_option_is_a_keyword_of_replay() -> None:
    """The parsed options and replay()'s keywords are the same set (nothing parsed and dropped)."""
    from cbha_kinematics.nodes.bag_player import replay

    parser = argparse.ArgumentParser()
    add_replay_arguments(parser)
    args = parser.parse_args(["b", "--wait-for-subscribers", "7", "--rate", "2", "--delay", "0", "--clock"])
    options = replay_options(args)
    keywords = set(inspect.signature(replay).parameters) - {"bag", "stop", "node_name"}
    assert set(options) == keywords
    assert options["wait_for_subscribers_s"] == 7.0 and options["rate"] == 2.0 and options["clock"] is True
    dests = {a.dest for a in parser._actions if a.dest not in ("help", "bag")}
    assert len(dests) == len(options)  # one keyword per option


@pytest.mark.ros
def test_replay_wait_for_subscribers_is_passed_on(tmp_path: Path, ros_domain: int) -> None:
    """No subscriber on a fresh domain: `--wait-for-subscribers 1` must give up after ~1 s with an error
    naming the topics, not play the bag to nobody."""
    bag = tmp_path / "src"
    write_bag(bag, list(synthetic_run(0.5)))
    t = time.monotonic()
    proc = subprocess.run(
        ["cbha", "replay", str(bag), "--topics", "/cbha/setpoint", "--wait-for-subscribers", "1"],
        env=child_env(ros_domain),
        capture_output=True,
        text=True,
        timeout=60,
    )
    elapsed = time.monotonic() - t
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "no subscriber on /cbha/setpoint after 1.0 s" in proc.stderr
    assert "replayed" not in proc.stdout and elapsed >= 1.0
