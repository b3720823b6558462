"""`cbha send` goal building and `cbha jog` key mapping (no ROS graph needed; cbha_msgs imported)."""

from __future__ import annotations

import argparse

import pytest

from cbha_kinematics.cli.command_commands import goal_from_args, key_twist
from cbha_kinematics.trajectories import load_waypoints


def args(**kw) -> argparse.Namespace:
    base = {"name": "", "waypoints": None, "path_tolerance": 0.0, "goal_tolerance": 0.0,
            "goal_time_tolerance": 0.0}
    return argparse.Namespace(**{**base, **kw})


def test_a_waypoints_file_becomes_the_goal_waypoints(tmp_path):
    path = tmp_path / "w.yaml"
    path.write_text("waypoints:\n  - [0.0, 0.0, 0.0, 0.215]\n  - [1.25, 0.01, -0.02, 0.2]\n")
    goal = goal_from_args(args(waypoints=str(path), path_tolerance=0.002))
    file = load_waypoints(path)
    assert len(goal.waypoints) == 2 and goal.path_tolerance_m == 0.002 and goal.trajectory_name == ""
    w = goal.waypoints[1]
    assert (w.position.x, w.position.y, w.position.z) == tuple(file.waypoint_positions[1])
    assert (w.time_from_start.sec, w.time_from_start.nanosec) == (1, 250_000_000)
    assert goal_from_args(args(name="circle")).trajectory_name == "circle"


@pytest.mark.parametrize("kw, why", [
    ({}, "one of them"), ({"name": "circle", "waypoints": "x.yaml"}, "one of them"),
    ({"name": "circle", "path_tolerance": -1.0}, "--path-tolerance")])
def test_bad_send_arguments_are_named(kw, why):
    with pytest.raises(ValueError, match=why):
        goal_from_args(args(**kw))


def test_jog_keys_map_to_base_frame_velocities():
    assert key_twist("w", 0.01) == (0.01, 0.0, 0.0) and key_twist("\x1b[A", 0.01) == (0.01, 0.0, 0.0)
    assert key_twist("D", 0.02) == (0.0, -0.02, 0.0) and key_twist("f", 0.01) == (0.0, 0.0, -0.01)
    assert key_twist("x", 0.01) is None
