"""goals.py (rclpy-free): goal / path validation, approach, blend and stop motions, one goal's outcome.

Truths: boundary conditions and the derivative of the quintic checked by finite differences, the stop
distance v0·T/2 (∫ v0(1 − 3τ² + 2τ³) dt), a perfect tracker has zero error, hand-made violations.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.goals import (
    BlendTrajectory,
    GoalRun,
    GoalSettings,
    Outcome,
    approach_motion,
    check_goal_reachable,
    path_trajectory,
    stop_motion,
    waypoint_trajectory,
)
from cbha_kinematics.trajectories import TrajectorySample, make_trajectory

GEOMETRY = ManipulatorGeometry.default()
SETTINGS = GoalSettings()
HOME = np.array([0.0, 0.0, 0.215])
vec = st.lists(st.floats(-0.05, 0.05), min_size=5, max_size=5).map(np.array)


def at_rest(position) -> TrajectorySample:
    return TrajectorySample(np.asarray(position, dtype=float), np.zeros(3))


@given(start=vec, rate=vec, end=vec, duration=st.floats(0.2, 5.0))
@settings(max_examples=60, deadline=None)
def test_blend_meets_its_boundary_conditions_and_its_velocity_is_the_derivative(start, rate, end, duration):
    blend = BlendTrajectory(start, rate, end, duration, has_tilt=True)
    first, last = blend.sample(0.0), blend.sample(duration)
    assert np.allclose(np.r_[first.tilt, first.position], start, atol=1e-12)
    assert np.allclose(np.r_[first.tilt_rate, first.velocity], rate, atol=1e-12)
    assert np.allclose(np.r_[last.tilt, last.position], end, atol=1e-12)
    assert np.allclose(last.velocity, 0.0) and np.allclose(last.tilt_rate, 0.0)
    h = 1e-6
    for t in np.linspace(h, duration - h, 7):
        numeric = (blend.sample(t + h).position - blend.sample(t - h).position) / (2 * h)
        assert np.allclose(numeric, blend.sample(t).velocity, atol=1e-6)
    # zero acceleration at both ends (the setpoint joins a state at rest or a running path smoothly)
    for t in (h, duration - h):
        accel = (blend.sample(t + h).velocity - blend.sample(t - h).velocity) / (2 * h)
        assert np.allclose(accel, 0.0, atol=1e-3 * (1 + np.abs(rate).max() + np.abs(end - start).max()))


def test_stop_ramps_the_velocity_down_monotonically_and_travels_v0_t_over_2():
    state = TrajectorySample(np.array([0.01, 0.0, 0.2]), np.array([0.03, -0.01, 0.0]))
    stop = stop_motion(state, 0.3)
    speeds = [np.linalg.norm(stop.sample(t).velocity) for t in np.linspace(0.0, 0.3, 31)]
    assert speeds[0] == pytest.approx(np.linalg.norm(state.velocity))
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(speeds)) and speeds[-1] == 0.0
    travelled = stop.sample(0.3).position - state.position
    assert np.allclose(travelled, state.velocity * 0.3 / 2, atol=1e-12)


def test_approach_respects_the_speed_limit_and_is_skipped_at_the_start():
    target = at_rest([0.05, -0.005, 0.18])
    approach = approach_motion(at_rest(HOME), target, SETTINGS)
    assert approach is not None
    peak = max(np.linalg.norm(approach.sample(t).velocity) for t in np.linspace(0, approach.duration_s, 400))
    assert peak <= SETTINGS.max_approach_speed_m_s * (1 + 1e-9)
    assert peak > 0.95 * SETTINGS.max_approach_speed_m_s  # not needlessly slow for a long approach
    assert approach_motion(at_rest(target.position + 1e-4), target, SETTINGS) is None


def test_waypoints_are_timed_from_the_first_and_bad_ones_are_named():
    traj = waypoint_trajectory([2.0, 3.0, 5.0], [HOME, [0.0, 0.01, 0.21], [0.01, 0.0, 0.2]])
    assert traj.duration_s == 3.0 and np.allclose(traj.sample(1.0).position, [0.0, 0.01, 0.21])
    with pytest.raises(ValueError, match=r"waypoint 1 position.y is not finite"):
        waypoint_trajectory([0.0, 1.0], [HOME, [0.0, math.nan, 0.2]])
    with pytest.raises(ValueError, match=r"waypoint 1 position.z is not finite"):
        waypoint_trajectory([0.0, 1.0], [HOME, [0.0, 0.0, math.inf]])
    with pytest.raises(ValueError, match=r"waypoint 2: time_from_start 1 s is not after waypoint 1's 2 s"):
        waypoint_trajectory([0.0, 2.0, 1.0], [HOME, HOME, HOME])
    with pytest.raises(ValueError, match=r"waypoint 1: time_from_start 1 s is not after"):
        waypoint_trajectory([1.0, 1.0], [HOME, HOME])
    with pytest.raises(ValueError, match="no waypoints"):
        waypoint_trajectory([], [])
    with pytest.raises(ValueError, match="time_from_start nan"):
        waypoint_trajectory([math.nan, 1.0], [HOME, HOME])
    with pytest.raises(ValueError, match="has_tilt must be the same"):
        waypoint_trajectory([0.0, 1.0], [HOME, HOME], [None, [0.0, 0.1]])
    single = waypoint_trajectory([0.0], [HOME])  # one waypoint: a move there
    assert np.allclose(single.sample(0.0).position, HOME) and single.duration_s > 0


def test_path_with_zero_stamps_is_spaced_by_speed_and_foreign_frames_are_refused():
    points = [[0.0, 0.0, 0.2], [0.02, 0.0, 0.2], [0.02, 0.01, 0.2]]
    traj = path_trajectory("cbha_base", [0.0, 0.0, 0.0], points, speed_m_s=0.01)
    assert traj.duration_s == pytest.approx(2.0 + 1.0)  # 20 mm and 10 mm at 10 mm/s
    assert np.allclose(traj.sample(2.0).position, points[1])
    timed = path_trajectory("", [5.0, 6.0, 8.0], points, speed_m_s=0.01)  # '' = cbha_base; relative stamps
    assert timed.duration_s == 3.0
    with pytest.raises(ValueError, match="frame_id 'map' is unknown"):
        path_trajectory("map", [0.0, 1.0], points[:2], 0.01)
    # another arm's base frame (names.frame): /arm1's node takes arm1/cbha_base, not cbha_base
    assert path_trajectory("arm1/cbha_base", [0.0, 1.0], points[:2], 0.01,
                           base_frame="arm1/cbha_base").duration_s == 1.0
    with pytest.raises(ValueError, match="'cbha_base' is unknown: poses must be in 'arm1/cbha_base'"):
        path_trajectory("cbha_base", [0.0, 1.0], points[:2], 0.01, base_frame="arm1/cbha_base")
    with pytest.raises(ValueError, match=r"waypoint 2: time_from_start 0\.5 s is not after"):
        path_trajectory("cbha_base", [0.0, 1.0, 0.5], points, 0.01)
    with pytest.raises(ValueError, match=r"pose 1 position\.x is not finite"):
        path_trajectory("cbha_base", [0.0, 1.0], [points[0], [math.nan, 0.0, 0.2]], 0.01)


def test_an_unreachable_waypoint_is_named_with_its_distance():
    traj = waypoint_trajectory([0.0, 1.0, 2.0], [HOME, [0.3, 0.0, 0.2], [0.0, 0.0, 0.2]])
    why = check_goal_reachable(traj, GEOMETRY)
    assert why.startswith("waypoint 1 (300.0, 0.0, 200.0) mm is unreachable")
    distance_mm = float(why.split(": ")[1].split(" mm")[0])
    assert 100.0 < distance_mm < 300.0  # the 300 mm point is beyond the arm's ~215 mm reach
    assert check_goal_reachable(make_trajectory("circle"), GEOMETRY) == ""


def run_goal(goal: GoalRun, t_end: float, tip=lambda t, desired: desired, dt: float = 0.005):
    """Step the goal at 200 Hz with tip(t, desired) as the measurement; the setpoints it gave."""
    t = goal.start_s
    setpoints = []
    while t < t_end and not goal.done:
        sp = goal.sample(t)
        setpoints.append((t, sp))
        goal.on_tip(t, tip(t, sp.position))
        goal.update(t)
        t += dt
    return setpoints


def test_a_perfect_tracker_succeeds_with_zero_error_and_the_approach_is_not_counted():
    path = waypoint_trajectory([0.0, 1.0], [[0.0, 0.0, 0.2], [0.01, 0.0, 0.2]])
    goal = GoalRun(path, at_rest(HOME), 10.0, SETTINGS)
    assert goal.approach is not None and goal.path_start_s > 10.5
    # 3 mm off during the approach only: not counted
    run_goal(goal, 20.0, tip=lambda t, d: d + (0.003 if t < goal.path_start_s else 0.0))
    assert goal.result is not None and goal.result.outcome == Outcome.SUCCESSFUL
    assert goal.result.max_error_m < 1e-12 and goal.result.samples >= 195
    assert goal.result.duration_s == pytest.approx(goal.path_end_s - 10.0, abs=0.01)


def test_path_tolerance_violation_stops_smoothly_then_reports():
    path = waypoint_trajectory([0.0, 2.0], [HOME, [0.02, 0.0, 0.21]])
    goal = GoalRun(path, at_rest(HOME), 0.0, SETTINGS, path_tolerance_m=0.002)
    sps = run_goal(goal, 10.0, tip=lambda t, d: d + (np.array([0.003, 0, 0]) if t > 1.0 else 0.0))
    assert goal.result is not None and goal.result.outcome == Outcome.PATH_TOLERANCE_VIOLATED
    assert "3.00 mm from the path at t = 1.0" in goal.result.message
    positions = np.array([s.position for _, s in sps])
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    assert steps.max() < 0.03 * 0.005  # no jump at the stop (path speed < 30 mm/s)
    assert np.allclose(sps[-1][1].velocity, 0.0, atol=1e-4)
    assert goal.result.duration_s == pytest.approx(1.0 + SETTINGS.stop_time_s, abs=0.02)


def test_cancel_stops_within_the_stop_time_and_goal_tolerance_is_judged():
    path = waypoint_trajectory([0.0, 2.0], [HOME, [0.02, 0.0, 0.21]])
    goal = GoalRun(path, at_rest(HOME), 0.0, SETTINGS)
    run_goal(goal, 1.0)
    goal.stop(1.0, Outcome.CANCELED, "canceled")
    run_goal_from = [goal.sample(1.0 + k * 0.005).position for k in range(100)]
    goal.update(1.0 + SETTINGS.stop_time_s)
    assert goal.result is not None and goal.result.outcome == Outcome.CANCELED
    assert np.linalg.norm(run_goal_from[-1] - run_goal_from[0]) < 0.02 * SETTINGS.stop_time_s

    late = GoalRun(path, at_rest(HOME), 0.0, SETTINGS, goal_tolerance_m=0.001, goal_time_tolerance_s=0.5)
    run_goal(late, 10.0, tip=lambda t, d: d + np.array([0.0, 0.0015, 0.0]))
    assert late.result is not None and late.result.outcome == Outcome.GOAL_TOLERANCE_VIOLATED
    assert late.result.duration_s == pytest.approx(2.5, abs=0.01)
    assert late.result.final_error_m == pytest.approx(0.0015)


def test_a_preempting_goal_blends_from_the_running_setpoint_without_a_velocity_jump():
    first = GoalRun(make_trajectory("circle"), at_rest([0.09, -0.005, 0.18]), 0.0, SETTINGS)
    now = 3.0
    state = first.sample(now)
    assert np.linalg.norm(state.velocity) > 0.04  # the circle runs at 47 mm/s
    second = GoalRun(waypoint_trajectory([0.0, 1.0], [HOME, HOME]), state, now, SETTINGS)
    first.end_now(now, Outcome.PREEMPTED, "preempted")
    assert first.result is not None and first.result.outcome == Outcome.PREEMPTED
    h = 1e-4
    assert np.allclose(second.sample(now).position, state.position)
    assert np.allclose((second.sample(now + h).position - second.sample(now).position) / h, state.velocity,
                       atol=1e-3)


def test_settings_and_tolerances_are_validated():
    with pytest.raises(ValueError, match=r"goal\.max_approach_speed_m_s must be > 0"):
        GoalSettings(max_approach_speed_m_s=0.0)
    with pytest.raises(ValueError, match=r"goal\.stop_time_s must be a finite number"):
        GoalSettings.from_parameters({"stop_time_s": math.nan})
    with pytest.raises(ValueError, match="path_tolerance_m must be finite"):
        GoalRun(make_trajectory("hold"), at_rest(HOME), 0.0, SETTINGS, path_tolerance_m=-1.0)
