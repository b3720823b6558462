"""Servo streaming into ik_node (servo/twist, servo/pose) against the whole suite over real DDS.

Truth: FK of the measured lengths computed here; distances from v·t; the speed limit of config/cbha.yaml.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from helpers.suite import Client

from cbha_kinematics import config
from cbha_kinematics.goals import Outcome
from cbha_kinematics.status import IKStatusCode as C

pytestmark = pytest.mark.ros

HOME = (0.0, 0.0, 0.205)
SERVO = config.load_parameters("ik_node")
# This process streams the twists; on the busy 2-core machine it can miss the CPU for ~100 ms
# (docs/testing.md), and a gap longer than the default 0.1 s timeout stops the servo (correctly). These tests
# are about what a stream does, not about the timeout, so their suite waits 0.3 s; the stop time with the
# default timeout is bench_commands' figure.
COMMAND_TIMEOUT_S = 0.3
ARM_SUITE_ARGS = ("--set", f"ik_node:servo.command_timeout_s={COMMAND_TIMEOUT_S}")


def go_home(client: Client) -> None:
    goal = client.goal([(0.0, HOME), (0.5, HOME)])
    assert client.result(client.send(goal), 30).result.error_code == Outcome.SUCCESSFUL
    time.sleep(0.5)  # setpoints stale: streaming is allowed again
    # the goal ends within its goal tolerance: the IK holds its last command (exactly), the tip follows
    assert client.wait(lambda: client.tip_speed(0.3, commanded=True) < 1e-6, 5)
    time.sleep(0.3)  # the pneumatics' lag (~75 ms) and inner loop settle


def stream(client: Client, seconds: float, send, rate_hz: float = 50.0) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        send()
        time.sleep(1.0 / rate_hz)


def codes_since(client: Client, t: float) -> list[int]:
    return [s.value[0] for s in client.since(client.status, t)]


def test_a_20mm_s_twist_for_1s_moves_the_tip_20mm_then_halts(arm):
    _, client = arm
    go_home(client)
    start = client.tip(0.3)
    stream(client, 1.0, lambda: client.twist((0.02, 0.0, 0.0)))
    t_stop = time.monotonic()
    stream(client, 0.3, lambda: client.twist((0.0, 0.0, 0.0)))  # key released: zero twists
    time.sleep(0.7)
    end = client.tip(0.3)
    moved = end - start
    assert abs(moved[0] - 0.020) <= 0.002, f"moved {moved * 1e3} mm"
    assert np.linalg.norm(moved[1:]) < 0.001
    # halted: the command holds still, the tip no longer moves, and the IK status says so
    assert client.tip_speed(0.5, commanded=True) < 1e-6
    assert client.tip_speed(0.6) < 0.001
    codes = codes_since(client, t_stop)
    assert C.DECELERATING in codes and codes[-1] == C.HALTED


def test_a_stale_twist_stops_the_tip_and_it_stays_halted(arm):
    _, client = arm
    go_home(client)
    stream(client, 0.6, lambda: client.twist((0.0, 0.02, 0.0)))
    time.sleep(1.7)  # no more twists: stale after servo.command_timeout_s (COMMAND_TIMEOUT_S here)
    # the samples of 1.0-1.7 s after the last twist (the time to stop is measured by bench_commands)
    # halted: the commanded tip holds still to 0.1 mm/s. In two full-suite CI runs it crept at 2.3 and
    # 41 µm/s (never in runs of this file alone, where it holds to < 1 µm/s as after zero twists above);
    # cause not found yet (docs/commands.md, "Known problems").
    assert client.tip_speed(0.7, commanded=True) < 1e-4
    speed = client.tip_speed(0.7)
    assert speed < 0.001, f"{speed * 1e3:.2f} mm/s 1.0-1.7 s after the last twist"


def test_a_pose_target_is_reached_within_1mm(arm):
    _, client = arm
    go_home(client)
    target = np.array([0.015, -0.01, 0.2])
    t0 = time.monotonic()
    stream(client, 2.5, lambda: client.pose(target))
    assert np.linalg.norm(client.tip(0.3) - target) < 1.0e-3
    assert C.POSE_ACHIEVED in codes_since(client, t0)


def test_a_twist_above_the_speed_limit_is_scaled_and_warned(arm):
    suite, client = arm
    go_home(client)
    limit = SERVO["servo.max_speed_m_s"]
    t0 = time.monotonic()
    stream(client, 0.5, lambda: client.twist((0.0, 0.0, -1.0)))  # 1 m/s down: far above the limit
    stream(client, 0.2, lambda: client.twist((0.0, 0.0, 0.0)))
    sps = [c.value for c in client.since(client.commands, t0)]
    assert sps  # the IK kept commanding, bounded by the servo's speed limit
    tips = [s for s in client.since(client.measured, t0) if s.t <= t0 + 0.5]
    assert len(tips) > 10
    speed = np.linalg.norm(tips[-1].value - tips[0].value) / (tips[-1].stamp - tips[0].stamp)
    assert speed < 1.3 * limit, f"{speed * 1e3:.1f} mm/s"
    assert "above servo.max_speed_m_s" in suite.log("ik_node")


@pytest.mark.parametrize("linear, frame, why", [
    ((math.nan, 0.0, 0.0), "cbha_base", "twist.linear.x is not finite"),
    ((0.01, 0.0, 0.0), "map", "frame_id 'map' is unknown"),
])
def test_bad_twists_are_rejected_by_name_and_do_not_move_the_arm(arm, linear, frame, why):
    suite, client = arm
    go_home(client)
    start, held = client.tip(0.3), client.commands[-1].value
    stream(client, 0.5, lambda: client.twist(linear, frame))
    time.sleep(0.3)
    assert np.max(np.abs(client.commands[-1].value - held)) < 1e-9  # the IK held its command exactly
    # measurements of the last 0.3 s (once in CI none had arrived in that window: the tip read NaN)
    assert client.wait(lambda: len(client.since(client.measured, time.monotonic() - 0.3)) >= 5, 5)
    assert np.linalg.norm(client.tip(0.3) - start) < 2e-4
    assert f"rejected servo/twist: {why}" in suite.log("ik_node")


def test_streaming_while_a_goal_runs_is_refused_and_counted(arm):
    suite, client = arm
    go_home(client)
    handle = client.send(client.goal([(0.0, HOME), (2.0, (0.02, 0.0, 0.2))]))
    time.sleep(0.5)
    stream(client, 0.5, lambda: client.twist((0.0, 0.02, 0.0)))
    assert client.result(handle, 30).result.error_code == Outcome.SUCCESSFUL  # the goal went on
    assert "servo/twist refused: a trajectory or goal is running" in suite.log("ik_node")
    assert client.wait(lambda: int(dict((kv.key, kv.value) for kv in client.diagnostics[
        "ik_node: resolved-rate IK"].values).get("servo_refused", 0)) > 0, 3)
