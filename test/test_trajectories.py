"""Trajectories: eq. 10 circle, line, figure-eight, min-jerk waypoints, construction, reachability."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cbha_kinematics import config
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.trajectories import (
    TRAJECTORIES,
    CircleTrajectory,
    check_reachable,
    load_waypoints,
    make_trajectory,
    min_jerk,
    trajectory_from_parameters,
)

G = ManipulatorGeometry()


def _fd_velocity(traj, t, h=1e-6):
    return (traj.sample(t + h).position - traj.sample(t - h).position) / (2 * h)


def test_circle_is_eq_10():
    c = make_trajectory("circle")
    w = 2 * math.pi / 12
    for t in (0.0, 1.0, 3.0, 7.5, 12.0):
        x, y, z = c.sample(t).position * 1e3  # mm, as printed
        assert x == pytest.approx(90 * math.cos(w * t), abs=1e-9)
        assert y == pytest.approx(-5 + 90 * math.sin(w * t), abs=1e-9)
        assert z == pytest.approx(180.0, abs=1e-12)
    assert c.duration_s == 12.0
    np.testing.assert_allclose(c.sample(0.0).position, c.sample(12.0).position, atol=1e-15)
    assert c.sample(0.0).tilt is None


@settings(max_examples=30, deadline=None)
@given(st.sampled_from(["circle", "line", "figure_eight", "waypoints", "hold", "excitation"]),
       st.floats(0.01, 11.9))
def test_velocity_is_the_derivative_of_position(name, t):
    params = {"waypoints": [0, 0, 0, 0.2, 2, 0.02, 0, 0.19, 5, 0.0, 0.03, 0.2, 12, 0, 0, 0.2]}
    traj = make_trajectory(name, **(params if name == "waypoints" else {}))
    np.testing.assert_allclose(traj.sample(t).velocity, _fd_velocity(traj, t), atol=1e-8)


def test_circle_speed_is_radius_times_omega():
    c = CircleTrajectory(period_s=6.0, radius_m=0.05)
    for t in np.linspace(0, 6, 7):
        assert np.linalg.norm(c.sample(t).velocity) == pytest.approx(0.05 * 2 * math.pi / 6, rel=1e-12)


def test_min_jerk_profile_properties():
    assert min_jerk(0.0) == (0.0, 0.0) and min_jerk(1.0) == (1.0, 0.0)
    assert min_jerk(0.5)[0] == pytest.approx(0.5)
    assert min_jerk(0.5)[1] == pytest.approx(1.875)  # peak speed 15/8 of the mean
    taus = np.linspace(0, 1, 101)
    s = [min_jerk(x)[0] for x in taus]
    assert all(b >= a for a, b in itertools.pairwise(s))
    # acceleration is zero at both ends (finite difference of ds)
    h = 1e-6
    assert (min_jerk(h)[1] - min_jerk(0)[1]) / h == pytest.approx(0.0, abs=1e-4)


def test_waypoints_pass_through_points_with_zero_velocity():
    traj = make_trajectory(
        "waypoints", waypoints=[[0, 0, 0, 0.2], [1.5, 0.02, 0, 0.2], [4, 0.02, 0.03, 0.18]]
    )
    for t, p in ((0.0, [0, 0, 0.2]), (1.5, [0.02, 0, 0.2]), (4.0, [0.02, 0.03, 0.18])):
        np.testing.assert_allclose(traj.sample(t).position, p, atol=1e-15)
        np.testing.assert_allclose(traj.sample(t).velocity, 0.0, atol=1e-15)
    np.testing.assert_allclose(traj.sample(10.0).position, [0.02, 0.03, 0.18])  # holds the last
    np.testing.assert_allclose(traj.sample(-1.0).position, [0, 0, 0.2])  # holds the first
    assert traj.duration_s == 4.0


def test_line_goes_there_and_back():
    line = make_trajectory("line", start_m=[0.05, 0, 0.2], end_m=[-0.05, 0, 0.2], duration_s=4.0)
    np.testing.assert_allclose(line.sample(2.0).position, [-0.05, 0, 0.2], atol=1e-15)
    np.testing.assert_allclose(line.sample(4.0).position, [0.05, 0, 0.2], atol=1e-15)
    one_way = make_trajectory("line", start_m=[0.05, 0, 0.2], end_m=[-0.05, 0, 0.2], back_and_forth=False)
    np.testing.assert_allclose(one_way.sample(one_way.duration_s).position, [-0.05, 0, 0.2], atol=1e-15)


def test_figure_eight_crosses_its_centre_twice_per_period():
    f = make_trajectory("figure8", period_s=8.0, amplitude_m=0.04, center_m=[0, 0, 0.2])
    for t in (0.0, 4.0, 8.0):
        np.testing.assert_allclose(f.sample(t).position, [0, 0, 0.2], atol=1e-15)
    assert f.sample(2.0).position[0] == pytest.approx(0.04)


def test_hold_is_the_point_at_rest_for_its_duration():
    hold = make_trajectory("hold", position_m=[0.01, -0.02, 0.2], duration_s=2.5)
    assert hold.name == "hold" and hold.duration_s == 2.5
    for t in (-1.0, 0.0, 0.7, 2.5, 40.0):
        sample = hold.sample(t)
        assert sample.position.tolist() == [0.01, -0.02, 0.2]
        assert sample.velocity.tolist() == [0.0, 0.0, 0.0] and sample.tilt is None
    assert hold.positions(hold.times(2.0)).tolist() == [[0.01, -0.02, 0.2]] * 6  # t = 0, 0.5, ..., 2.5
    # ROS parameters (as trajectory_node and cbha run build it) round-trip; defaults for the rest
    again = trajectory_from_parameters("hold", hold.params)
    assert again.params == hold.params == {"position_m": [0.01, -0.02, 0.2], "duration_s": 2.5}
    default = trajectory_from_parameters("hold", {"position_m": [], "duration_s": None})
    assert default.params == {"position_m": [0.0, 0.0, 0.215], "duration_s": 1.0}
    # the default holds the straight arm at mid-length tubes (2 x 107.5 mm): reachable with those tubes
    rep = check_reachable(default, G, samples=3)
    assert rep.reachable and rep.lengths == pytest.approx(np.full((3, 6), 0.1075), abs=1e-9), rep.message


def test_from_parameters_like_ros(tmp_path):
    t = trajectory_from_parameters("circle", {"period_s": 10.0, "radius_m": 0.05, "center_m": [0, 0, 0.2],
                                              "phase_rad": 0.0, "duration_s": 20.0})  # fmt: skip
    assert t.duration_s == 20.0 and t.sample(0).position[0] == pytest.approx(0.05)
    flat = trajectory_from_parameters("waypoints", {"waypoints": [0, 0, 0, 0.2, 1, 0.01, 0, 0.2], "file": ""})
    assert flat.duration_s == 1.0


def test_waypoints_from_yaml_and_csv(tmp_path):
    y = tmp_path / "w.yaml"
    y.write_text(
        "waypoints:\n  - {t: 0.0, position: [0.0, 0.0, 0.2]}\n  - {t: 2.0, position: [0.01, 0.0, 0.2]}\n"
    )
    c = tmp_path / "w.csv"
    c.write_text("t_s,x_m,y_m,z_m\n0,0,0,0.2\n2,0.01,0,0.2\n")
    for path in (y, c):
        traj = load_waypoints(path)
        np.testing.assert_allclose(traj.sample(2.0).position, [0.01, 0, 0.2])
        np.testing.assert_allclose(
            make_trajectory("waypoints", file=str(path)).sample(1.0).position, [0.005, 0, 0.2]
        )
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z\n0,0,0,0\n")
    with pytest.raises(ValueError, match="header"):
        load_waypoints(bad)
    with pytest.raises(ValueError, match="not found"):
        load_waypoints(tmp_path / "missing.yaml")


@pytest.mark.parametrize(
    ("name", "params", "fragment"),
    [
        ("spiral", {}, "unknown name"),
        ("circle", {"period_s": 0.0}, "period_s"),
        ("circle", {"radius_m": float("nan")}, "radius_m"),
        ("circle", {"center_m": [0, 0]}, "center_m"),
        ("circle", {"speed": 1.0}, "bad parameters"),
        ("waypoints", {"waypoints": [0, 0, 0, 0.2, 0, 0, 0, 0.2]}, "strictly increasing"),
        ("waypoints", {"waypoints": [0, 0, 0]}, "groups"),
        ("line", {"duration_s": -1}, "duration_s"),
        ("hold", {"position_m": [0.0, 0.2]}, "position_m"),
        ("hold", {"duration_s": 0.0}, "duration_s"),
        ("hold", {"speed": 1.0}, "bad parameters"),
    ],
)
def test_bad_parameters_name_the_parameter(name, params, fragment):
    with pytest.raises(ValueError, match=fragment):
        make_trajectory(name, **params)


def test_sample_rejects_nan_time():
    with pytest.raises(ValueError, match="t_s"):
        make_trajectory("circle").sample(float("nan"))


# ---------------------------------------------------------------------------------------------- reachability
def test_paper_circle_is_reachable_with_derived_radius():
    rep = check_reachable(make_trajectory("circle"), G, samples=40)
    assert rep.reachable, rep.message
    assert rep.tube_min_m >= 0.090 and rep.tube_max_m <= 0.125


def test_excitation_covers_the_workspace_in_about_a_minute():
    """Six turns: every azimuth sector of 30° is visited at small and large radii and at several heights."""
    ex = make_trajectory("excitation")
    assert 55.0 <= ex.duration_s <= 65.0
    t = ex.times(20.0)
    p = ex.positions(t) - np.array([0.0, -0.005, 0.0])
    rho = np.hypot(p[:, 0], p[:, 1])
    sector = (np.degrees(np.arctan2(p[:, 1], p[:, 0])) // 30).astype(int)
    for k in range(-6, 6):
        in_sector = sector == k
        assert rho[in_sector].min() < 0.045 and rho[in_sector].max() > 0.075, k
    assert np.ptp(p[:, 2]) > 0.025
    assert not np.allclose(ex.sample(0.0).position, ex.sample(ex.duration_s).position, atol=1e-3)


@pytest.mark.parametrize("name", ["circle", "line", "figure_eight", "hold", "excitation"])
def test_default_trajectories_are_reachable(name):
    rep = check_reachable(make_trajectory(name), G, samples=30, margin_m=0.0005)
    assert rep.reachable, rep.message


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_configured_trajectories_are_reachable(name):
    """Every trajectory_node default of config/cbha.yaml, built as the node and ``cbha run`` build it, is
    reachable with the configured geometry and the IK's 0.5 mm limit margin (the params file wins over the
    core's defaults, so a stale copy there would be what actually runs)."""
    params = config.load_parameters("trajectory_node")
    sub = config.subtree(params, f"trajectory.{name}")
    if name == "waypoints" and sub.get("file"):
        sub.pop("waypoints", None)
    trajectory = trajectory_from_parameters(name, sub)
    geometry = ManipulatorGeometry.from_parameters(config.subtree(params, "geometry"))
    rep = check_reachable(trajectory, geometry, samples=120, margin_m=0.0005)
    assert rep.reachable, rep.message


def test_paper_circle_is_unreachable_with_53_9_mm_radius():
    rep = check_reachable(make_trajectory("circle"), G.replace(tube_circle_radius_m=0.0539), samples=24)
    assert not rep.reachable
    assert rep.max_error_m > 0.01  # centimetres short, not a rounding matter
    assert "UNREACHABLE" in rep.message


def test_reachability_flags_only_the_unreachable_part():
    # a line from a reachable point up to z = 0.26 m (beyond 2 x 125 mm)
    line = make_trajectory(
        "line", start_m=[0, 0, 0.2], end_m=[0, 0, 0.26], duration_s=2.0, back_and_forth=False
    )
    rep = check_reachable(line, G, samples=21)
    assert not rep.reachable
    assert rep.worst_time_s == pytest.approx(2.0)
    assert rep.max_error_m == pytest.approx(0.01, abs=1e-6)
    assert 0.0 not in rep.unreachable_times_s
