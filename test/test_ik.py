"""Resolved-rate IK (eq. 7 + DLS, WLN limit avoidance, rate limit, clamping), point IK, tracking."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cbha_kinematics import kinematics as kin
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.ik import IKConfig, ResolvedRateIK, solve_point_ik
from cbha_kinematics.sim.tracking import simulate_tracking
from cbha_kinematics.status import IKStatusCode
from cbha_kinematics.trajectories import make_trajectory

G = ManipulatorGeometry()
PLAIN = IKConfig(joint_limit_avoidance=False, nullspace_gain=0.0, max_tube_rate_m_s=10.0, limit_margin_m=0.0)
lengths_inside = st.lists(st.floats(0.095, 0.120), min_size=6, max_size=6).map(np.array)


def _weighted_min_norm(J, v, w):
    """Independent truth for eq. 7 without damping: min Σ w_i l̇_i² s.t. J l̇ = v, via numpy pinv."""
    Wh = np.diag(1 / np.sqrt(w))
    return Wh @ np.linalg.pinv(J @ Wh) @ v


@settings(max_examples=40, deadline=None)
@given(lengths_inside, st.lists(st.floats(-0.02, 0.02), min_size=3, max_size=3))
def test_position_step_is_the_weighted_least_norm_solution(lengths, vel):
    w = np.array([1.0, 1.0, 1.0, 0.5, 1.0, 1.0])
    cfg = dataclasses.replace(PLAIN, joint_weights=tuple(w), singular_value_threshold=1e-9)
    ik = ResolvedRateIK(G, cfg)
    chi, J = kin.pose_and_jacobian(lengths, G)
    dt = 1e-3
    st_ = ik.step(lengths, chi, np.r_[0.0, 0.0, vel], dt)  # x_d = x: rates from the feed-forward only
    np.testing.assert_allclose(st_.rates, _weighted_min_norm(J[2:], np.array(vel), w), atol=1e-12)
    np.testing.assert_allclose(st_.lengths, lengths + st_.rates * dt, atol=1e-15)
    assert st_.code == IKStatusCode.OK and st_.damping == 0.0


@settings(max_examples=30, deadline=None)
@given(lengths_inside, st.lists(st.floats(-0.02, 0.02), min_size=5, max_size=5))
def test_pose_step_is_the_weighted_least_norm_solution(lengths, vel):
    cfg = dataclasses.replace(PLAIN, task="pose", singular_value_threshold=1e-9)
    chi, J = kin.pose_and_jacobian(lengths, G)
    st_ = ResolvedRateIK(G, cfg).step(lengths, chi, np.array(vel), 1e-3)
    np.testing.assert_allclose(st_.rates, _weighted_min_norm(J, np.array(vel), np.ones(6)), atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(lengths_inside, st.lists(st.floats(-0.02, 0.02), min_size=3, max_size=3))
def test_nullspace_centring_does_not_change_the_task_velocity(lengths, vel):
    cfg = dataclasses.replace(PLAIN, nullspace_gain=2.0, singular_value_threshold=1e-9)
    chi, J = kin.pose_and_jacobian(lengths, G)
    st_ = ResolvedRateIK(G, cfg).step(lengths, chi, np.r_[0.0, 0.0, vel], 1e-3)
    np.testing.assert_allclose(J[2:] @ st_.rates, vel, atol=1e-12)
    # ... and it moves the tubes toward mid-range compared with the plain solution
    plain = ResolvedRateIK(G, dataclasses.replace(cfg, nullspace_gain=0.0)).step(
        lengths, chi, np.r_[0, 0, vel], 1e-3
    )
    home = G.home_lengths()
    assert np.dot(st_.rates - plain.rates, home - lengths) >= -1e-15


def test_feedback_converges_to_a_reachable_target():
    target_lengths = np.array([0.1, 0.118, 0.105, 0.112, 0.097, 0.121])
    target = kin.tip_pose(target_lengths, G)
    ik = ResolvedRateIK(G, IKConfig())
    lengths = G.home_lengths()
    for _ in range(600):
        step = ik.step(lengths, target, np.zeros(5), 0.005)
        lengths = step.lengths
    # the centring motion keeps running in the null space; its 2nd-order drift leaves ~1e-9 m
    assert np.linalg.norm(kin.tip_pose(lengths, G)[2:] - target[2:]) < 1e-8


def test_rate_limit_scales_the_whole_step_and_keeps_its_direction():
    lengths = G.home_lengths()
    x = kin.tip_pose(lengths, G)
    target = x + np.array([0, 0, 0.01, -0.005, -0.004])
    free = ResolvedRateIK(G, dataclasses.replace(IKConfig(), max_tube_rate_m_s=10.0)).step(
        lengths, target, np.zeros(5), 0.005
    )
    lim = ResolvedRateIK(G, dataclasses.replace(IKConfig(), max_tube_rate_m_s=0.01)).step(
        lengths, target, np.zeros(5), 0.005
    )
    assert lim.code == IKStatusCode.RATE_LIMITED
    assert np.abs(lim.rates).max() == pytest.approx(0.01, rel=1e-12)
    assert lim.rate_scale == pytest.approx(0.01 / np.abs(free.rates).max(), rel=1e-12)
    np.testing.assert_allclose(lim.rates, free.rates * lim.rate_scale, atol=1e-15)
    # same Cartesian direction to first order
    J = kin.pose_and_jacobian(lengths, G)[1][2:]
    a, b = J @ lim.rates, J @ free.rates
    assert np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)) == pytest.approx(1.0, abs=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.floats(0.0895, 0.1255), min_size=6, max_size=6).map(np.array),
    st.lists(st.floats(-0.15, 0.15), min_size=2, max_size=2),
    st.floats(0.12, 0.30),
    st.sampled_from(["position", "pose"]),
)
def test_commands_never_leave_the_limits(lengths, xy, z, task):
    cfg = dataclasses.replace(IKConfig(), task=task)
    ik = ResolvedRateIK(G, cfg)
    target = np.array([0.3, -0.2, xy[0], xy[1], z])
    for _ in range(3):
        step = ik.step(lengths, target, np.zeros(5), 0.01)
        lo, hi = G.lower + cfg.limit_margin_m, G.upper - cfg.limit_margin_m
        assert np.all(step.lengths >= lo - 1e-15) and np.all(step.lengths <= hi + 1e-15)
        assert np.abs(step.rates).max() <= cfg.max_tube_rate_m_s * (1 + 1e-12) + 1e-12
        np.testing.assert_array_equal(step.at_lower, step.lengths <= lo)
        np.testing.assert_array_equal(step.at_upper, step.lengths >= hi)
        assert np.all(np.isfinite(step.lengths))
        lengths = step.lengths


def test_tube_on_limit_is_reported_and_others_take_over():
    # pull the tip straight up: every tube wants to grow; near the upper limit they clamp
    lengths = np.full(6, 0.1244)
    target = np.array([0, 0, 0, 0, 0.27])
    step = ResolvedRateIK(G, IKConfig()).step(lengths, target, np.zeros(5), 0.01)
    assert step.at_upper.all()
    assert step.code == IKStatusCode.UNREACHABLE
    assert "l11" in step.message
    np.testing.assert_allclose(step.lengths, G.upper - IKConfig().limit_margin_m)


def test_damping_engages_below_the_singular_value_threshold():
    lengths = G.home_lengths()
    x = kin.tip_pose(lengths, G)
    cfg = dataclasses.replace(PLAIN, singular_value_threshold=100.0, damping_max=0.5)
    step = ResolvedRateIK(G, cfg).step(lengths, x, np.array([0, 0, 0.01, 0, 0]), 0.005)
    assert step.code == IKStatusCode.NEAR_SINGULARITY
    J = kin.pose_and_jacobian(lengths, G)[1][2:]
    sv = np.linalg.svd(J, compute_uv=False)
    lam2 = (1 - (sv[-1] / 100.0) ** 2) * 0.25
    assert step.damping == pytest.approx(math.sqrt(lam2), rel=1e-9)
    expected = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(3), [0.01, 0, 0])
    np.testing.assert_allclose(step.rates, expected, atol=1e-12)
    assert step.condition_number == pytest.approx(sv[0] / sv[-1], rel=1e-9)
    assert step.manipulability == pytest.approx(np.prod(sv), rel=1e-9)


def test_chan_dubey_weights_slow_a_tube_moving_toward_its_limit():
    ik = ResolvedRateIK(G, dataclasses.replace(IKConfig(), nullspace_gain=0.0, max_tube_rate_m_s=10.0))
    plain = ResolvedRateIK(G, PLAIN)
    lengths = np.array([0.123, 0.11, 0.1, 0.107, 0.108, 0.106])  # l11 near its upper limit
    x = kin.tip_pose(lengths, G)
    v = np.array([0, 0, 0.0, 0.0, 0.01])  # upward: every tube wants to grow
    ik.step(lengths, x, v, 1e-3)  # first call stores the gradient
    a = ik.step(lengths + 1e-4 * (lengths > 0.12), x, v, 1e-3)  # l11 moved toward the limit
    b = plain.step(lengths + 1e-4 * (lengths > 0.12), x, v, 1e-3)
    assert 0 < a.rates[0] < 0.5 * b.rates[0]


def test_position_task_ignores_nan_tilt_and_pose_task_rejects_it():
    lengths = G.home_lengths()
    xd = np.array([np.nan, np.nan, 0.0, 0.0, 0.21])
    step = ResolvedRateIK(G, IKConfig()).step(lengths, xd, np.array([np.nan, np.nan, 0, 0, 0]), 0.005)
    assert np.all(np.isfinite(step.lengths)) and step.task_error[:2].tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match=r"x_desired\[0\]"):
        ResolvedRateIK(G, IKConfig(task="pose")).step(lengths, xd, np.zeros(5), 0.005)


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (([0.1] * 5, np.zeros(5), np.zeros(5), 0.01), "lengths: expected 6"),
        (([0.1, np.nan, 0.1, 0.1, 0.1, 0.1], np.zeros(5), np.zeros(5), 0.01), r"lengths\[1\]"),
        (([0.1] * 5 + [-0.1], np.zeros(5), np.zeros(5), 0.01), "l23 must be > 0"),
        (([0.1] * 6, np.zeros(4), np.zeros(5), 0.01), "x_desired: expected 5"),
        (([0.1] * 6, np.zeros(5), [0, 0, np.inf, 0, 0], 0.01), r"xdot_desired\[2\]"),
        (([0.1] * 6, np.zeros(5), np.zeros(5), 0.0), "dt_s"),
        (([0.1] * 6, np.zeros(5), np.zeros(5), float("nan")), "dt_s"),
    ],
)
def test_step_rejects_bad_input_naming_it(args, fragment):
    with pytest.raises(ValueError, match=fragment):
        ResolvedRateIK(G, IKConfig()).step(*args)


def test_ik_config_from_parameters_and_presets():
    cfg = IKConfig.from_parameters({"task": "pose", "gains": [1, 2, 3, 4, 5], "joint_weights": [2.0]})
    assert cfg.gains == (1.0, 2.0, 3.0, 4.0, 5.0) and cfg.weights_for(6) == (2.0,) * 6
    paper = IKConfig.preset("paper_gains")
    assert paper.joint_weights == (1.0, 1.0, 1.0, 0.5, 1.0, 1.0)
    assert paper.gains == (0.005, 0.005, 10.0, 10.0, 0.05)
    assert IKConfig.default().task == "position"
    with pytest.raises(ValueError, match="unknown ik parameter"):
        IKConfig.from_parameters({"gain": 1})
    with pytest.raises(ValueError, match=r"ik\.task"):
        IKConfig(task="orientation")
    with pytest.raises(ValueError, match=r"ik\.gains"):
        IKConfig(gains=(1, 2, 3))
    with pytest.raises(ValueError, match=r"ik\.joint_weights"):
        ResolvedRateIK(G, IKConfig(joint_weights=(1, 2)))


# ---------------------------------------------------------------------------------------------- point IK
@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(0.09, 0.125), min_size=6, max_size=6).map(np.array))
def test_point_ik_round_trip(lengths):
    target = kin.tip_pose(lengths, G)[2:]
    res = solve_point_ik(target, G)
    assert res.converged, res.message
    assert res.position_error_m <= 1e-9
    np.testing.assert_allclose(kin.tip_pose(res.lengths, G)[2:], target, atol=1e-9)
    assert np.all(res.lengths >= G.lower) and np.all(res.lengths <= G.upper)


def test_point_ik_unreachable_reports_closest_point_and_limits():
    res = solve_point_ik([0.0, 0.0, 0.30], G)  # straight up beyond 2 x 125 mm
    assert not res.converged
    np.testing.assert_allclose(res.position, [0, 0, 0.25], atol=1e-9)
    assert res.position_error_m == pytest.approx(0.05, abs=1e-9)
    assert set(res.active_limits) == {f"l{k}{j} upper" for k in (1, 2) for j in (1, 2, 3)}
    assert "unreachable" in res.message and "50.000 mm" in res.message


def test_point_ik_respects_margin_and_rejects_bad_target():
    res = solve_point_ik([0.09, -0.005, 0.18], G, margin_m=0.001)
    assert res.converged
    assert res.lengths.min() >= 0.091 - 1e-15 and res.lengths.max() <= 0.124 + 1e-15
    with pytest.raises(ValueError, match="target_xyz"):
        solve_point_ik([0.0, np.nan, 0.2], G)
    with pytest.raises(ValueError, match="target_xyz: expected 3"):
        solve_point_ik([0.0, 0.2], G)


# ---------------------------------------------------------------------------------------------- tracking
def test_default_gains_track_the_paper_circle_within_targets():
    res = simulate_tracking(make_trajectory("circle"), G, IKConfig.default())
    assert res.mean_error_m <= 0.01e-3
    assert res.max_error_m <= 0.05e-3
    assert res.tube_min_m >= 0.090 and res.tube_max_m <= 0.125
    assert res.times_s[-1] == pytest.approx(12.0)


def test_paper_gains_track_worse_than_default():
    paper = simulate_tracking(make_trajectory("circle"), G, IKConfig.preset("paper_gains"))
    ours = simulate_tracking(make_trajectory("circle"), G, IKConfig.default())
    assert paper.mean_error_m > 10 * ours.mean_error_m
    assert paper.tube_min_m >= 0.090 and paper.tube_max_m <= 0.125


@pytest.mark.parametrize(
    "geometry",
    [
        G.replace(mount_pitch_rad=math.radians(48.0)),
        G.replace(torsion_free=False),
        ManipulatorGeometry(segment_count=3, tube_circle_radius_m=0.03),
    ],
    ids=["mount48", "printed", "three_segments"],
)
def test_general_geometries_use_the_same_eq7(geometry):
    rng = np.random.default_rng(11)
    ik = ResolvedRateIK(geometry, dataclasses.replace(PLAIN, singular_value_threshold=1e-9))
    for lengths in rng.uniform(0.095, 0.12, (5, geometry.tube_count)):
        chi, J = kin.pose_and_jacobian(lengths, geometry)
        vel = rng.uniform(-0.01, 0.01, 3)
        step = ik.step(lengths, chi, np.r_[0.0, 0.0, vel], 1e-3)
        np.testing.assert_allclose(
            step.rates, _weighted_min_norm(J[2:], vel, np.ones(geometry.tube_count)), atol=1e-12
        )


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=9, max_size=9), st.floats(1e-6, 1.0))
def test_closed_form_3x3_eigenvalues_and_solve_match_numpy(entries, shrink):
    from cbha_kinematics.ik import _eig_sym3, _solve_sym3

    M = np.array(entries).reshape(3, 3)
    A = M @ M.T + shrink * np.eye(3)  # symmetric positive definite, condition up to ~1e7
    lmax, lmin, det = _eig_sym3(A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2])
    ev = np.linalg.eigvalsh(A)
    # the trig closed form loses ~√eps near repeated eigenvalues: ample for the damping threshold / cond
    assert lmax == pytest.approx(ev[-1], rel=1e-7)
    assert lmin == pytest.approx(ev[0], rel=1e-6, abs=1e-7 * ev[-1])
    assert det == pytest.approx(np.linalg.det(A), rel=1e-9, abs=1e-12 * ev[-1] ** 3)
    r = np.array([0.3, -1.0, 2.0])
    y = _solve_sym3(A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2], *r)
    np.testing.assert_allclose(A @ np.array(y), r, atol=1e-9 * np.abs(A).max() * max(1.0, np.abs(y).max()))



def _upper(A):
    """The upper triangle of a square matrix, row-major: the float form of ``ik.Gram``."""
    return tuple(float(A[i, j]) for i in range(len(A)) for j in range(i, len(A)))


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=30, max_size=30), st.floats(1e-6, 1.0), st.floats(0.0, 0.1))
def test_5x5_eigenvalues_and_cholesky_solve_match_numpy(entries, shrink, lam2):
    """The 5-DOF task's 5x5 algebra in floats: eigenvalues (the kernel's Jacobi) and the damped Cholesky
    solve against numpy's eigvalsh and LU solve; a matrix that is not positive definite is reported (None),
    as dposv's info > 0."""
    from cbha_kinematics._kernel import cholesky_solve5 as _cholesky_solve5
    from cbha_kinematics._kernel import eigvals5 as _eigvals5

    M = np.array(entries).reshape(5, 6)
    A = M @ M.T + shrink * np.eye(5)  # symmetric positive definite
    np.testing.assert_allclose(_eigvals5(_upper(A)), np.linalg.eigvalsh(A), rtol=0,
                               atol=1e-13 * np.abs(A).max())  # fmt: skip
    r = np.array([0.3, -1.0, 2.0, 0.5, -0.7])
    y = np.array(_cholesky_solve5(_upper(A), lam2, r))
    expected = np.linalg.solve(A + lam2 * np.eye(5), r)
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-9 * np.abs(expected).max())
    assert _cholesky_solve5(_upper(A - 2.0 * np.linalg.eigvalsh(A)[0] * np.eye(5)), 0.0, r) is None


def test_limit_weights_forms_j_w_jt_of_both_tasks():
    """A = J W⁻¹ Jᵀ as limit_weights forms it (6 floats of 3 task rows, 15 of 5), against numpy."""
    from cbha_kinematics.ik import limit_weights

    for task in ("position", "pose"):
        ik = ResolvedRateIK(G, IKConfig(task=task))
        lengths = [0.092, 0.1, 0.11, 0.123, 0.097, 0.105]
        rows = kin.pose_jacobian(lengths, G, task == "pose").rows
        winv, _, _, _, A = limit_weights(rows, [0.0] * len(rows), lengths, ik._limits, None)
        J = np.array(rows)
        np.testing.assert_allclose(A, _upper(J @ np.diag(winv) @ J.T), rtol=1e-14, atol=1e-12)


# ---------------------------------------------------------------------------------------------- reference
REFERENCE_CASES = {
    "position": IKConfig(),
    "pose": IKConfig(task="pose"),
    "position_rate_limited": IKConfig(max_tube_rate_m_s=0.005),
    "pose_rate_limited": IKConfig(task="pose", max_tube_rate_m_s=0.005),
    "position_damped": IKConfig(singular_value_threshold=0.5, damping_max=0.2),
    "pose_damped": IKConfig(task="pose", singular_value_threshold=0.5, damping_max=0.2),
    "paper_weights": IKConfig.preset("paper_gains"),
    "position_direction_test": IKConfig(limit_direction_test=True),
    "pose_direction_test": IKConfig(task="pose", limit_direction_test=True),
}


@pytest.mark.parametrize("case", sorted(REFERENCE_CASES))
def test_fast_step_equals_the_numpy_reference(case):
    """The float fast path (stages of ik.py) and ik_reference.reference_step agree over random runs:
    random start lengths (some just outside the limits), random targets near and far (clamping and the
    active set), 4 consecutive steps each (the Chan-Dubey gradient history)."""
    from cbha_kinematics.ik_reference import reference_step

    cfg = REFERENCE_CASES[case]
    rng = np.random.default_rng(sum(map(ord, case)))
    seen = set()
    for _ in range(40):
        ik = ResolvedRateIK(G, cfg)
        lengths = rng.uniform(0.0895, 0.1255, 6)
        x = kin.tip_pose(lengths, G)
        far = rng.random() < 0.5
        target = x + np.r_[rng.normal(0, 0.05, 2), rng.normal(0, 0.03 if far else 0.001, 3)]
        rate = np.r_[rng.normal(0, 0.01, 2), rng.normal(0, 0.02, 3)]
        grad = None
        for _ in range(4):
            fast = ik.step(lengths, target, rate, 0.01)
            ref, grad = reference_step(G, cfg, lengths, target, rate, 0.01, grad)
            seen.add(fast.code)
            assert fast.code == ref.code, (fast.message, ref.message)
            assert fast.message.split(":")[0] == ref.message.split(":")[0]
            np.testing.assert_allclose(fast.lengths, ref.lengths, rtol=0, atol=1e-13)
            np.testing.assert_allclose(fast.rates, ref.rates, rtol=1e-9, atol=1e-11)
            np.testing.assert_allclose(fast.task_error, ref.task_error, rtol=0, atol=1e-15)
            np.testing.assert_array_equal(fast.at_lower, ref.at_lower)
            np.testing.assert_array_equal(fast.at_upper, ref.at_upper)
            assert fast.rate_scale == pytest.approx(ref.rate_scale, rel=1e-9)
            assert fast.damping == pytest.approx(ref.damping, rel=1e-6, abs=1e-12)
            # eigenvalues are exact to ~1e-16·λ_max: compare λ_min/λ_max = 1/cond² absolutely
            inv_c2 = ref.condition_number**-2
            assert fast.condition_number**-2 == pytest.approx(inv_c2, rel=1e-5, abs=1e-13)
            # ... and √det carries λ_min's relative error, 1e-16·λ_max/λ_min = 1e-16·cond²
            assert fast.manipulability == pytest.approx(ref.manipulability, rel=1e-5 + 1e-14 / inv_c2)
            lengths = fast.lengths
    # the runs reached the active set (tube on a limit) and more than the plain case
    assert {IKStatusCode.TUBE_LIMIT, IKStatusCode.UNREACHABLE} & seen and len(seen) >= 2, seen


def circle_commands(config: IKConfig) -> np.ndarray:
    """The IK's tube commands over the paper circle at 100 Hz, integrating its own command (feedback
    'commanded', as ik_node) from the point IK of the start."""
    g = ManipulatorGeometry.default()
    ik = ResolvedRateIK(g, config)
    trajectory = make_trajectory("circle")
    lengths = solve_point_ik(trajectory.sample(0.0).position, g).lengths
    commands = []
    for k in range(round(trajectory.duration_s / 0.01)):
        s = trajectory.sample(k * 0.01)
        lengths = ik.step(lengths, np.r_[0.0, 0.0, s.position], np.r_[0.0, 0.0, s.velocity], 0.01).lengths
        commands.append(lengths)
    return np.array(commands)


def test_the_limit_weights_do_not_make_the_tube_commands_chatter_on_the_circle():
    """A smooth path gives smooth tube commands: the second difference per 10 ms cycle of a tube moving at
    ~10 mm/s along the 12 s circle is ~1 µm. Chan & Dubey's direction test (the factor only while |∂H/∂x|
    grows) switches the factors on alternate cycles: a period-2 chatter in the null space (FK of the command
    still follows the circle), which the driver then follows imperfectly (docs/commands.md)."""
    def chatter(config: IKConfig) -> float:
        c = circle_commands(config)
        return float(np.sqrt(np.mean((c[2:] - 2.0 * c[1:-1] + c[:-2]) ** 2)))

    assert chatter(IKConfig()) < 1e-5  # measured 0.002 mm
    assert chatter(IKConfig(limit_direction_test=True)) > 1e-4  # measured 0.21 mm: the test sees the chatter
