"""The compiled kernel (cbha_kinematics._kernel, _kernel.c) against independent truths.

Truths: kinematics' numpy batch FK (``batch_tip_pose``: eqs. 1-4 vectorised, its own sinc and tilt series)
for χ; Richardson-extrapolated central differences of that batch FK for J = dχ/dl; numpy formulas and
differences for the scalar helpers (sinc terms, one segment, tilt map); numpy's eigvalsh / solve and the
numpy reference step (``ik_reference``) for the IK stages. Configurations: random within the limits, the
straight pose and points 1e-9 / 1e-12 rad from it (where the series take over), with and without a mount.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from helpers.ros_env import REPO
from hypothesis import given, settings
from hypothesis import strategies as st

from cbha_kinematics import _kernel
from cbha_kinematics import kinematics as kin
from cbha_kinematics.geometry import TUBE_ANGLES_RAD, ManipulatorGeometry
from cbha_kinematics.ik import IKConfig, ResolvedRateIK, damping
from cbha_kinematics.ik_reference import reference_step

G = ManipulatorGeometry()
MOUNTED = G.replace(mount_pitch_rad=0.8378, mount_offset_m=(0.1, -0.05, 0.3))
GEOMETRIES = {"default": G, "mounted": MOUNTED, "offset only": G.replace(mount_offset_m=(0.0, 0.02, 0.5))}


def _near_straight(g: ManipulatorGeometry) -> list[np.ndarray]:
    """The straight pose and both segments bent by ~1e-9 and ~1e-12 rad (series branches of every helper)."""
    near = [kin.lengths_from_arc([[e * 0.6, e * 0.8, 0.105], [-e, 2 * e, 0.11]], g) for e in (1e-9, 1e-12)]
    return [g.home_lengths(), *near, kin.lengths_from_arc([[1e-9, 0.0, 0.1], [0.0, 0.0, 0.1]], g)]


def _configs(g: ManipulatorGeometry, n: int = 40, seed: int = 5) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [*rng.uniform(0.09, 0.125, (n, 6)), *_near_straight(g)]


def _jacobian_truth(lengths: np.ndarray, g: ManipulatorGeometry, h: float = 2e-5) -> np.ndarray:
    """dχ/dl by central differences of the numpy batch FK, Richardson-extrapolated (error O(h⁴))."""
    def central(step):
        d = np.eye(6) * step
        X = kin.batch_tip_pose(np.vstack([lengths + d, lengths - d]), g)
        return ((X[:6] - X[6:]) / (2 * step)).T

    return (4.0 * central(h / 2) - central(h)) / 3.0


# ------------------------------------------------------------------------------------- FK + J (eqs. 1-6)
@pytest.mark.parametrize("name", GEOMETRIES)
def test_two_segment_pose_equals_the_numpy_batch_fk(name):
    g = GEOMETRIES[name]
    cg = kin._compiled(g)
    configs = _configs(g)
    truth = kin.batch_tip_pose(np.array(configs), g)
    for lengths, expected in zip(configs, truth, strict=True):
        chi, rows = _kernel.two_segment(cg.kernel, lengths.tolist(), True)
        np.testing.assert_allclose(chi, expected, rtol=0, atol=5e-16)
        chi3, rows3 = _kernel.two_segment(cg.kernel, lengths.tolist(), False)
        assert chi3 == chi and rows3 == rows[2:]  # the position task's rows: the same numbers
        assert _kernel.two_segment_pose(cg.kernel, lengths.tolist()) == chi
        np.testing.assert_array_equal(kin.tip_pose(lengths, g), chi)


@pytest.mark.parametrize("name", GEOMETRIES)
def test_two_segment_jacobian_equals_central_differences_of_the_batch_fk(name):
    g = GEOMETRIES[name]
    cg = kin._compiled(g)
    worst = 0.0
    for lengths in _configs(g, n=25):
        _, rows = _kernel.two_segment(cg.kernel, lengths.tolist(), True)
        J, Jn = np.array(rows), _jacobian_truth(lengths, g)
        worst = max(worst, np.abs(J - Jn).max() / np.abs(Jn).max())
    assert worst < 1e-9, worst


def test_straight_pose_jacobian_is_the_closed_form():
    """At the straight pose J has a closed form (θ = 0): dz/dl = 1/3 per tube; dθx/dl of segment 1's tubes
    = c1·(−2, 1, 1), dθy/dl = c2·(0, −1, 1), c1 = 1/(3r), c2 = 1/(√3 r), and segment 2 the same."""
    cg = kin._compiled(G)
    chi, rows = _kernel.two_segment(cg.kernel, G.home_lengths().tolist(), True)
    r = G.tube_circle_radius_m[0]
    c1, c2 = 1 / (3 * r), 1 / (math.sqrt(3) * r)
    assert chi[:4] == (0.0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(rows[0], [-2 * c1, c1, c1] * 2, rtol=1e-15)
    np.testing.assert_allclose(rows[1], [0.0, -c2, c2] * 2, rtol=1e-15, atol=1e-15)
    np.testing.assert_allclose(rows[4], [1 / 3] * 6, rtol=1e-15)


@pytest.mark.parametrize("name", GEOMETRIES)
def test_two_segment_frames_equal_the_python_chain_and_the_4x4_transforms(name):
    """chain_frames (fk_node's per-input path) in C: the numbers of the Python composition of any segment
    count to the last bit, and those of segment_transforms / tip_transform (numpy 4x4 products)."""
    g = GEOMETRIES[name]
    cg = kin._compiled(g)
    for lengths in _configs(g, n=20):
        frames = _kernel.two_segment_frames(cg.kernel, lengths.tolist())
        assert kin.chain_frames(lengths.tolist(), g) == frames
        assert kin._chain_frames(cg, lengths.tolist()) == frames
        segments, R, p = frames
        for (Rk, pk), H in zip(segments, kin.segment_transforms(lengths, g), strict=True):
            np.testing.assert_allclose(np.reshape(Rk, (3, 3)), H[:3, :3], rtol=0, atol=1e-16)
            np.testing.assert_allclose(pk, H[:3, 3], rtol=0, atol=1e-17)
        H = kin.tip_transform(lengths, g)
        np.testing.assert_allclose(np.reshape(R, (3, 3)), H[:3, :3], rtol=0, atol=5e-16)
        np.testing.assert_allclose(p, H[:3, 3], rtol=0, atol=5e-16)
        np.testing.assert_allclose(p, kin.batch_tip_pose(lengths[None], g)[0, 2:], rtol=0, atol=5e-16)


@pytest.mark.parametrize("t", [0.0, 1e-24, 1e-18, 1e-9, 1e-4, 0.009999999, 0.01, 0.010000001, 0.3, 2.0, 9.0])
def test_sinc_terms_equal_numpy(t):
    """A = sin θ/θ, B = (1 − cos θ)/θ² and dA/dt = (θ cos θ − sin θ)/(2θ³),
    dB/dt = (θ sin θ − 2(1 − cos θ))/(2θ⁴) in numpy (1 − cos θ = 2 sin²(θ/2), no cancellation) above
    t = 1e-4, their Taylor series below."""
    A, B, dA, dB = kin.sinc_terms(t)
    if t >= 1e-4:
        th = np.sqrt(t)
        omc = 2.0 * np.sin(th / 2) ** 2
        truth = (np.sin(th) / th, omc / t, (th * np.cos(th) - np.sin(th)) / (2 * th**3),
                 (th * np.sin(th) - 2.0 * omc) / (2 * t * t))  # fmt: skip
        # the derivatives' closed forms ((cos θ − A)/(2t), (A − 2B)/(2t)) cancel ~t/12: ~3e-11 at t = 0.01
        tol = (2e-15, 2e-15, 3e-13 / t, 3e-13 / t)
    else:
        truth = (1 - t / 6 + t * t / 120, 0.5 - t / 24 + t * t / 720, -1 / 6 + t / 60, -1 / 24 + t / 360)
        tol = (1e-16,) * 4
    for got, want, rel in zip((A, B, dA, dB), truth, tol, strict=True):
        assert got == pytest.approx(want, rel=max(rel, 2e-16))


def test_sinc_terms_are_continuous_where_the_series_end():
    """A, B to the closed form's cancellation there (< 3e-14, kinematics); dA/dt, dB/dt to their closed
    forms' (~1e-11, bench (c)'s J figure)."""
    below, at = kin.sinc_terms(np.nextafter(0.01, 0.0)), kin.sinc_terms(0.01)
    np.testing.assert_allclose(below[:2], at[:2], rtol=3e-14)
    np.testing.assert_allclose(below[2:], at[2:], rtol=5e-11)


def test_segment_terms_equal_numpy_and_central_differences():
    """One segment: R, p of eq. 2 against numpy's matrix form Rz(β)·Ry(θ)·Rz(−β), p by the arc; the
    derivatives against central differences in q = (θx, θy, s)."""
    rng = np.random.default_rng(3)
    c1, c2 = kin._compiled(G).c1[0], kin._compiled(G).c2[0]
    for l1, l2, l3 in [*rng.uniform(0.09, 0.125, (20, 3)), (0.1, 0.1, 0.1), (0.1, 0.1 + 1e-11, 0.1)]:
        Rp, dR = _kernel.segment_terms(l1, l2, l3, c1, c2)
        u, v, s = (l2 + l3 - 2 * l1) * c1, (l3 - l2) * c2, (l1 + l2 + l3) / 3
        th, beta = math.hypot(u, v), math.atan2(v, u)
        Rz = lambda b: np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]])  # noqa: E731
        Ry = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
        R = Rz(beta) @ Ry @ Rz(-beta)
        r00, r01, r02, r11, r12, r22 = Rp[:6]
        np.testing.assert_allclose([[r00, r01, r02], [r01, r11, r12], [-r02, -r12, r22]], R, atol=2e-16)
        k = s / th if th > 0 else 0.0  # radius of curvature, p = k·(cosβ(1 − cos θ), sinβ(1 − cos θ), sin θ)
        p = [k * np.cos(beta) * (1 - np.cos(th)), k * np.sin(beta) * (1 - np.cos(th)), k * np.sin(th)]
        np.testing.assert_allclose(Rp[6:9], p if th > 1e-6 else [s * u / 2, s * v / 2, s], atol=1e-16)

        def terms(q):
            uu, vv, ss = q  # lengths from q by eq. 1's inverse, back through the kernel
            r = 1 / (3 * c1)
            ls = [ss - r * (uu * math.cos(f) + vv * math.sin(f)) for f in TUBE_ANGLES_RAD]
            return np.array(_kernel.segment_terms(*ls, c1, c2)[0][:9])

        for j, dp, dRj in ((0, Rp[9:12], dR[:6]), (1, Rp[12:15], dR[6:]), (2, Rp[15:18], None)):
            e = np.zeros(3)
            e[j] = 1e-6
            q = np.array([u, v, s])
            num = (terms(q + e) - terms(q - e)) / 2e-6
            np.testing.assert_allclose(dp, num[6:9], atol=1e-9)
            if dRj is not None:
                np.testing.assert_allclose(dRj, num[:6], atol=1e-9)
    Rp, dR = _kernel.segment_terms(0.1, 0.11, 0.12, c1, c2, False)
    assert dR == () and Rp == _kernel.segment_terms(0.1, 0.11, 0.12, c1, c2)[0]


def test_tilt_map_and_its_jacobian_equal_numpy_and_central_differences():
    rng = np.random.default_rng(9)
    axes = [*rng.normal(size=(30, 3)), (1e-9, 2e-9, 1.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.3, -0.2, -1.0)]
    for a in axes:
        a = np.asarray(a, float) / np.linalg.norm(a)
        rho = np.hypot(a[0], a[1])
        expected = np.arctan2(rho, a[2]) * a[:2] / rho if rho > 0 else np.zeros(2)
        g = _kernel.tilt_gain(*a)
        np.testing.assert_allclose(g * a[:2], expected, rtol=1e-15, atol=1e-300)
        tx, ty, T0, T1 = _kernel.tilt_jacobian(*a)
        assert (tx, ty) == (g * a[0], g * a[1])
        num = np.empty((2, 3))
        for j in range(3):
            d = np.zeros(3)
            d[j] = 1e-7
            p, m = _kernel.tilt_gain(*(a + d)), _kernel.tilt_gain(*(a - d))
            num[:, j] = (p * (a + d)[:2] - m * (a - d)[:2]) / 2e-7
        np.testing.assert_allclose([T0, T1], num, atol=1e-7)


# --------------------------------------------------------------------------------- the IK stages' algebra
def _upper(A):
    return [float(A[i, j]) for i in range(len(A)) for j in range(i, len(A))]


def _check_eigvals(A, tol=2e-13):
    ev = np.array(_kernel.eigvals5(_upper(A)))
    truth = np.linalg.eigvalsh(A)
    scale = max(np.abs(truth).max(), 1e-300)
    assert np.all(np.diff(ev) >= 0.0), ev
    np.testing.assert_allclose(ev, truth, rtol=0, atol=tol * scale)
    return ev, truth


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=30, max_size=30), st.integers(1, 5), st.floats(1e-16, 1e-2))
def test_eigvals5_of_near_singular_gram_matrices_equal_eigvalsh(entries, rank, tiny):
    """Gram matrices J Jᵀ of rank 1-5 plus a tiny full-rank part: eigenvalues to ~1e-13 of λ_max."""
    J = np.array(entries).reshape(5, 6)
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    s[rank:] *= tiny
    Jr = (U * s) @ Vt
    _check_eigvals(Jr @ Jr.T)


def test_eigvals5_of_the_ik_gram_matrices_and_special_cases():
    rng = np.random.default_rng(4)
    for lengths in _configs(G):
        _, rows = kin.pose_jacobian(lengths.tolist(), G)
        J = np.array(rows)
        _check_eigvals(J @ np.diag(rng.uniform(0.05, 2.0, 6)) @ J.T)
    Q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
    graded = Q @ np.diag([1.0, 1e-4, 1e-8, 1e-12, 1e-16]) @ Q.T
    repeated = Q @ np.diag([2, 2, 2, 1, 1.0]) @ Q.T
    indefinite = Q @ np.diag([-1.0, 0.0, 1e-9, 5.0, -3.0]) @ Q.T
    for A in (np.eye(5), np.zeros((5, 5)), np.diag([3.0, 1.0, 2.0, 1.0, 3.0]), repeated, graded, indefinite,
              1e-200 * graded, 1e150 * graded):
        _check_eigvals(A)
    ev, _ = _check_eigvals(np.diag([5.0, 4.0, 3.0, 2.0, 1.0]))
    assert ev.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0]  # diagonal: exact


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=30, max_size=30), st.floats(1e-8, 1.0), st.floats(0.0, 0.1))
def test_cholesky_and_damped_solve5_equal_numpy(entries, shrink, lam2):
    J = np.array(entries).reshape(5, 6)
    winv = np.linspace(0.3, 1.7, 6)
    A = J @ np.diag(winv) @ J.T + shrink * np.eye(5)
    r = np.array([0.3, -1.0, 2.0, 0.5, -0.7])
    l0 = np.linspace(-1e-3, 1e-3, 6)
    M = A + lam2 * np.eye(5)
    y = np.linalg.solve(M, r)
    cond = np.linalg.cond(M)
    got = np.array(_kernel.cholesky_solve5(_upper(A), lam2, r.tolist()))
    np.testing.assert_allclose(got, y, rtol=0, atol=1e-14 * cond * np.abs(y).max())
    rates = _kernel.damped_solve5(_upper(A), lam2, J.tolist(), winv.tolist(), l0.tolist(), r.tolist())
    expected = l0 + winv * (J.T @ got)
    np.testing.assert_allclose(rates, expected, rtol=1e-14, atol=1e-14 * np.abs(J.T @ got).max())
    indefinite = _upper(A - 2.0 * np.linalg.eigvalsh(A)[0] * np.eye(5) - np.eye(5))
    assert _kernel.cholesky_solve5(indefinite, 0.0, r.tolist()) is None
    no_motion = _kernel.damped_solve5(indefinite, 0.0, J.tolist(), winv.tolist(), l0.tolist(), r.tolist())
    assert no_motion == l0.tolist()


@pytest.mark.parametrize("task", ["position", "pose"])
@pytest.mark.parametrize("direction_test", [False, True])
def test_limit_weights_equal_the_numpy_formulas(task, direction_test):
    """Stage 2 against the formulas of ik_reference in numpy: W⁻¹, |∂H/∂x|, l̇0, r = v − J l̇0, A."""
    cfg = IKConfig(task=task, limit_direction_test=direction_test, nullspace_gain=0.7,
                   limit_avoidance_gain=0.3)  # fmt: skip
    ik = ResolvedRateIK(G, cfg)
    lim = ik._limits
    rng = np.random.default_rng(12)
    lower, upper = G.model_lower, G.model_upper
    for lengths in [*rng.uniform(0.0895, 0.1255, (30, 6)), G.home_lengths()]:
        _, rows = kin.pose_jacobian(lengths.tolist(), G, task == "pose")
        J = np.array(rows)
        v = rng.normal(size=len(rows))
        prev = rng.uniform(0.0, 40.0, 6) if direction_test else None
        winv, grads, l0, r, A = _kernel.limit_weights(rows, v.tolist(), lengths.tolist(), lim,
                                                      None if prev is None else prev.tolist())  # fmt: skip
        x = np.clip((lengths - lower) / (upper - lower), 1e-6, 0.999999)
        grad = np.abs((2.0 * x - 1.0) / (4.0 * x**2 * (1.0 - x) ** 2))
        grows = grad >= prev if prev is not None else np.ones(6, bool)
        w = 1.0 / np.asarray(cfg.weights_for(6))
        w = np.where(grows, w / (1.0 + cfg.limit_avoidance_gain * grad), w)
        kn = cfg.nullspace_gain if task == "position" else 0.0
        q = kn * (G.model_lengths(G.home_lengths()) - lengths)
        np.testing.assert_allclose(grads, grad, rtol=1e-13)
        np.testing.assert_allclose(winv, w, rtol=1e-14)
        np.testing.assert_allclose(l0, q, rtol=1e-14, atol=1e-18)
        np.testing.assert_allclose(r, v - J @ q, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(A, _upper(J @ np.diag(w) @ J.T), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("task", ["position", "pose"])
def test_steps_equal_the_numpy_reference_near_the_straight_pose(task):
    """The whole step, kernel stages included, against ik_reference at and next to the straight pose."""
    cfg = IKConfig(task=task)
    ik = ResolvedRateIK(G, cfg)
    for lengths in _near_straight(G):
        x_d = kin.batch_tip_pose(lengths[None], G)[0] + np.array([0.01, -0.02, 1e-3, -2e-3, 1e-3])
        v = np.array([0.0, 0.0, 0.02, 0.0, -0.01])
        ik.reset()
        got = ik.step(lengths, x_d, v, 0.005)
        ref, _ = reference_step(G, cfg, lengths, x_d, v, 0.005)
        np.testing.assert_allclose(got.lengths, ref.lengths, rtol=0, atol=1e-15)
        np.testing.assert_allclose(got.rates, ref.rates, rtol=1e-12, atol=1e-15)
        assert got.code == ref.code and got.damping == pytest.approx(ref.damping, rel=1e-9, abs=1e-15)
        # 5x5 by Jacobi: λ to ~1e-16 λ_max; 3x3 by the trig closed form (~√eps, as test_ik allows)
        rel = 1e-9 if task == "pose" else 1e-5
        assert got.condition_number**-2 == pytest.approx(ref.condition_number**-2, rel=rel, abs=1e-13)


def test_damping_of_a_rank_deficient_5x5_gram():
    """λ² from the Jacobi spectrum of a singular A (rank 4): full damping, λ_min ≈ 0 to ~1e-16 λ_max."""
    rng = np.random.default_rng(8)
    J = rng.normal(size=(4, 6))
    J = np.vstack([J, J[0] + J[1]])  # row 5 = row 1 + row 2
    A = J @ J.T
    lam2, lmax, lmin, _ = damping(tuple(_upper(A)), 0.01, 0.05)
    assert abs(lmin) <= 1e-14 * lmax and lmax == pytest.approx(np.linalg.eigvalsh(A)[-1], rel=1e-14)
    assert lam2 == pytest.approx(0.05**2, rel=1e-10)


# ------------------------------------------------------------------------------------------- bad inputs
def test_bad_inputs_raise_errors_that_name_them():
    k = kin._compiled(G).kernel
    good = G.home_lengths().tolist()
    cases = [
        (lambda: _kernel.two_segment(k, good[:5], True), ValueError, "lengths: expected 6 numbers, got 5"),
        (lambda: _kernel.two_segment(k, [*good[:5], math.nan], True), ValueError, r"lengths\[5\] is not fin"),
        (lambda: _kernel.two_segment(k, [*good[:5], math.inf], True), ValueError, r"lengths\[5\] is not fin"),
        (lambda: _kernel.two_segment(k, [*good[:2], -0.1, *good[3:]], True), ValueError,
         r"lengths\[2\] must be > 0 m"),
        (lambda: _kernel.two_segment(k, [*good[:5], "x"], True), TypeError, r"lengths\[5\]: expected a num"),
        (lambda: _kernel.two_segment(b"short", good, True), TypeError, "geometry_constants"),
        (lambda: _kernel.two_segment(k, 0.1, True), TypeError, "lengths: expected a sequence"),
        (lambda: _kernel.two_segment(k, good), TypeError, r"takes 3 arguments \(2 given\)"),
        (lambda: _kernel.two_segment_pose(k, [math.nan] * 6), ValueError, "not finite"),
        (lambda: _kernel.two_segment_frames(k, good[1:]), ValueError, "lengths: expected 6 numbers, got 5"),
        (lambda: _kernel.eigvals5([1.0] * 14), ValueError, "A: expected 15 numbers, got 14"),
        (lambda: _kernel.eigvals5([*[1.0] * 14, math.nan]), ValueError, r"A\[14\] is not finite"),
        (lambda: _kernel.cholesky_solve5([1.0] * 15, math.nan, [0.0] * 5), ValueError, "lam2 is not finite"),
        (lambda: _kernel.cholesky_solve5([1.0] * 15, 0.0, [0.0] * 4), ValueError, "r: expected 5 numbers"),
        (lambda: _kernel.damped_solve5([1.0] * 15, 0.0, [[0.0] * 6] * 3, [1.0] * 6, [0.0] * 6, [0.0] * 5),
         ValueError, "rows: expected 5 Jacobian rows, got 3"),
        (lambda: _kernel.damped_solve5([1.0] * 15, 0.0, [[0.0] * 6] * 5, [1.0] * 5, [0.0] * 6, [0.0] * 5),
         ValueError, r"rows: expected 5 numbers, got 6"),
        (lambda: _kernel.limit_weights([[0.0] * 6] * 4, [0.0] * 4, good, (), None), TypeError, "LimitTerms"),
        (lambda: _kernel.tilt_gain(0.0, 0.0, -1.0), ValueError, "undefined"),
        (lambda: _kernel.sinc_terms(-1.0), ValueError, "must be >= 0, got -1.0"),
        (lambda: _kernel.segment_terms(0.1, 0.1, math.nan, 1.0, 1.0), ValueError, "l3 is not finite"),
        (lambda: _kernel.geometry_constants((1.0,), (1.0, 2.0), None, (0.0, 0.0, 0.0)), ValueError,
         "c1: expected 2 numbers, got 1"),
    ]
    for call, error, message in cases:
        with pytest.raises(error, match=message):
            call()
    lim = ResolvedRateIK(G, IKConfig())._limits
    with pytest.raises(ValueError, match="rows: expected 3 or 5 Jacobian rows, got 4"):
        _kernel.limit_weights([[0.0] * 6] * 4, [0.0] * 4, good, lim, None)
    with pytest.raises(ValueError, match="previous_gradient: expected 6 numbers"):
        _kernel.limit_weights([[0.0] * 6] * 3, [0.0] * 3, good, lim, [0.0])
    # numpy arrays are sequences too (no copy needed by the caller)
    assert _kernel.two_segment_pose(k, np.array(good)) == _kernel.two_segment_pose(k, good)


def test_a_missing_kernel_is_an_import_error_that_names_the_fix():
    """No silent fallback: without the compiled module, importing the kinematics fails and says what to
    run."""
    code = ("import sys; sys.modules['cbha_kinematics._kernel'] = None\n"
            "try:\n    import cbha_kinematics.kinematics\n"
            "except ImportError as e:\n    print(e)\n")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "bash scripts/setup.sh" in out.stdout and "colcon build" in out.stdout, out.stdout
    assert "C compiler" in out.stdout
