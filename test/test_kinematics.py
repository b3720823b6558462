"""Forward kinematics and Jacobian (eqs. 1-6) against independent truths.

Truth for FK: numerical integration of the constant-curvature backbone ODE dp/dσ = R·e_z,
dR/dσ = R·[ω]×, with the body curvature ω and arc length s solved from a *different* formulation of
the tube lengths (a tube at offset d stretches by (ω × d)_z per unit length: a 3×3 linear system, not
eq. 1). Truth for the Jacobian: central differences.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from cbha_kinematics import kinematics as kin
from cbha_kinematics.geometry import TUBE_ANGLES_RAD, ManipulatorGeometry

G = ManipulatorGeometry()
lengths_in_limits = st.lists(st.floats(0.090, 0.125), min_size=6, max_size=6).map(np.array)


def _skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def ode_tip(lengths, geometry, points=False):
    """Tip frame by integrating the backbone ODE segment by segment (torsion-free chaining)."""
    R = geometry.base_transform[:3, :3].copy()
    p = geometry.base_transform[:3, 3].copy()
    for k, r in enumerate(geometry.tube_circle_radius_m):
        l = np.asarray(lengths[3 * k : 3 * k + 3])  # noqa: E741
        # l_j = s + r (a sin φ_j − b cos φ_j),  (a, b) = s·(ωx, ωy)
        M = np.array([[1.0, r * math.sin(phi), -r * math.cos(phi)] for phi in TUBE_ANGLES_RAD])
        s, a, b = np.linalg.solve(M, l)
        w = np.array([a / s, b / s, 0.0])
        W = _skew(w)

        def rhs(_t, y, W=W):
            Rm = y[3:].reshape(3, 3)
            return np.concatenate([Rm[:, 2], (Rm @ W).ravel()])

        sol = solve_ivp(
            rhs, (0.0, s), np.concatenate([p, R.ravel()]), method="DOP853", rtol=1e-13, atol=1e-15
        )
        y = sol.y[:, -1]
        p, R = y[:3], y[3:].reshape(3, 3)
    return p, R


def fd_jacobian(lengths, geometry, h=1e-6):
    J = np.empty((5, geometry.tube_count))
    for i in range(geometry.tube_count):
        d = np.zeros(geometry.tube_count)
        d[i] = h
        J[:, i] = (kin.tip_pose(lengths + d, geometry) - kin.tip_pose(lengths - d, geometry)) / (2 * h)
    return J


def near_straight(eps_rad, direction_rad=0.7, geometry=G):
    """Lengths whose segments are bent by eps_rad (segment 1) and 2·eps_rad (segment 2)."""
    c, s = math.cos(direction_rad), math.sin(direction_rad)
    arc = [(eps_rad * c, eps_rad * s, 0.105), (2 * eps_rad * c, -2 * eps_rad * s, 0.11)]
    return kin.lengths_from_arc(arc, geometry)


# ---------------------------------------------------------------------------------------------- FK truth
@settings(max_examples=40, deadline=None)
@given(lengths_in_limits)
def test_fk_equals_backbone_ode_integration(lengths):
    p, R = ode_tip(lengths, G)
    H = kin.tip_transform(lengths, G)
    assert np.abs(H[:3, 3] - p).max() <= 1e-9
    assert np.abs(H[:3, :3] - R).max() <= 1e-9
    np.testing.assert_allclose(kin.tip_pose(lengths, G)[2:], p, rtol=0, atol=1e-9)


@pytest.mark.parametrize("eps", [0.0, 1e-12, 1e-9, 1e-6, 1e-3])
def test_fk_at_and_near_the_straight_pose_equals_ode(eps):
    lengths = near_straight(eps)
    p, R = ode_tip(lengths, G)
    H = kin.tip_transform(lengths, G)
    assert np.all(np.isfinite(H))
    assert np.abs(H[:3, 3] - p).max() <= 1e-9
    assert np.abs(H[:3, :3] - R).max() <= 1e-9


def test_equal_lengths_give_straight_arm_with_tip_at_sum_of_lengths():
    lengths = np.array([0.1, 0.1, 0.1, 0.12, 0.12, 0.12])
    H = kin.tip_transform(lengths, G)
    np.testing.assert_allclose(H[:3, :3], np.eye(3), atol=1e-15)
    np.testing.assert_allclose(H[:3, 3], [0.0, 0.0, 0.22], atol=1e-15)
    np.testing.assert_allclose(kin.tip_pose(lengths, G), [0.0, 0.0, 0.0, 0.0, 0.22], atol=1e-15)


def test_single_segment_bent_in_the_xz_plane_matches_hand_derivation():
    # One segment, r = 30 mm; l1 = s − r·θ, l2 = l3 = s + r·θ/2 bends it by θ toward +x (β = 0).
    g = ManipulatorGeometry(segment_count=1, tube_circle_radius_m=0.03, tube_length_min_m=0.05,
                            tube_length_max_m=0.2)  # fmt: skip
    s, theta, r = 0.1, math.pi / 6, 0.03
    lengths = [s - r * theta, s + r * theta / 2, s + r * theta / 2]
    rho = s / theta  # radius of the arc
    H = kin.tip_transform(lengths, g)
    np.testing.assert_allclose(
        H[:3, 3], [rho * (1 - math.cos(theta)), 0.0, rho * math.sin(theta)], atol=1e-15
    )
    c, sn = math.cos(theta), math.sin(theta)
    np.testing.assert_allclose(H[:3, :3], [[c, 0, sn], [0, 1, 0], [-sn, 0, c]], atol=1e-15)
    np.testing.assert_allclose(kin.tip_pose(lengths, g)[:2], [theta, 0.0], atol=1e-15)


def test_single_segment_bent_toward_tube_2_direction():
    # l2 shortest, l1 = l3: the segment bends toward tube 2 at 120°.
    g = ManipulatorGeometry(segment_count=1)
    arc = kin.arc_parameters_skb([0.11, 0.10, 0.11], g)[0]
    assert arc[2] == pytest.approx(math.radians(120.0), abs=1e-12)
    tip = kin.tip_pose([0.11, 0.10, 0.11], g)
    assert math.atan2(tip[3], tip[2]) == pytest.approx(math.radians(120.0), abs=1e-12)


# ---------------------------------------------------------------------------------------------- eq. 1
@settings(max_examples=50, deadline=None)
@given(lengths_in_limits)
def test_eq1_matches_printed_formulas_and_inverts(lengths):
    r = G.tube_circle_radius_m[0]
    skb = kin.arc_parameters_skb(lengths, G)
    for k in range(2):
        l1, l2, l3 = lengths[3 * k : 3 * k + 3]
        s = (l1 + l2 + l3) / 3
        beta = math.atan2(math.sqrt(3) * (l3 - l2), l2 + l3 - 2 * l1)
        radicand = l1**2 + l2**2 + l3**2 - l1 * l2 - l2 * l3 - l3 * l1  # may round below 0 when equal
        kappa = 2 * math.sqrt(max(radicand, 0.0)) / ((l1 + l2 + l3) * r)
        assert skb[k, 0] == pytest.approx(s, abs=1e-15)
        # the printed κ suffers cancellation under the square root near κ = 0 (~1e-7 1/m)
        assert skb[k, 1] == pytest.approx(kappa, rel=1e-9, abs=1e-6)
        if kappa > 1e-6:
            assert math.remainder(skb[k, 2] - beta, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(kin.lengths_from_arc(kin.arc_parameters(lengths, G), G), lengths, atol=1e-15)
    np.testing.assert_allclose(kin.lengths_from_skb(skb, G), lengths, atol=1e-15)


def test_printed_kappa_is_not_exact_at_straight_pose_but_ours_is():
    # equal tube lengths: the printed radicand of κ rounds to a nonzero value (here negative: the printed
    # formula raises a math domain error; for 0.11286479 it gives κ = 3.6e-7 1/m instead of 0)
    for value in (0.10433082, 0.11286479):
        l1 = l2 = l3 = value
        radicand = l1**2 + l2**2 + l3**2 - l1 * l2 - l2 * l3 - l3 * l1
        assert radicand != 0.0
        ours = kin.arc_parameters_skb([value] * 6, G)[:, 1]
        assert ours.tolist() == [0.0, 0.0]


def test_straight_pose_has_zero_bending_and_beta_zero():
    skb = kin.arc_parameters_skb(G.home_lengths(), G)
    np.testing.assert_allclose(skb, [[0.1075, 0.0, 0.0], [0.1075, 0.0, 0.0]], atol=1e-15)


# ---------------------------------------------------------------------------------------------- eq. 2 forms
def _printed_eq2(s, kappa, beta):
    """The printed eq. 2: Rz(β)·Ry(κs) with position [cosβ(1−cos κs)/κ, sinβ(1−cos κs)/κ, sin κs/κ]."""
    cb, sb, ck, sk = math.cos(beta), math.sin(beta), math.cos(kappa * s), math.sin(kappa * s)
    return np.array([[ck * cb, -sb, sk * cb, cb * (1 - ck) / kappa],
                     [ck * sb, cb, sk * sb, sb * (1 - ck) / kappa],
                     [-sk, 0.0, ck, sk / kappa], [0, 0, 0, 1]])  # fmt: skip


@settings(max_examples=30, deadline=None)
@given(lengths_in_limits)
def test_printed_form_equals_transcribed_eq2_product(lengths):
    g = G.replace(torsion_free=False)
    skb = kin.arc_parameters_skb(lengths, g)
    if np.any(skb[:, 1] < 1e-3):
        return
    H = _printed_eq2(*skb[0]) @ _printed_eq2(*skb[1])
    np.testing.assert_allclose(kin.tip_transform(lengths, g), H, atol=1e-12)
    np.testing.assert_allclose(kin.tip_pose(lengths, g)[2:], H[:3, 3], atol=1e-12)


def test_torsion_free_and_printed_forms_agree_for_one_segment_and_differ_for_two():
    lengths = np.array([0.095, 0.12, 0.11, 0.115, 0.1, 0.092])
    g1 = ManipulatorGeometry(segment_count=1)
    for l3 in (lengths[:3], lengths[3:]):
        np.testing.assert_allclose(
            kin.tip_pose(l3, g1), kin.tip_pose(l3, g1.replace(torsion_free=False)), atol=1e-15
        )
    d = np.linalg.norm(
        kin.tip_pose(lengths, G)[2:] - kin.tip_pose(lengths, G.replace(torsion_free=False))[2:]
    )
    assert d > 1e-3  # millimetres apart: the missing Rz(−β) twists segment 2


@settings(max_examples=30, deadline=None)
@given(st.floats(-1.2, 1.2), st.floats(-1.2, 1.2), st.floats(0.05, 0.2))
def test_segment_transform_is_a_rigid_transform(tx, ty, s):
    H = kin.segment_transform(tx, ty, s)
    np.testing.assert_allclose(H[:3, :3] @ H[:3, :3].T, np.eye(3), atol=1e-14)
    assert np.linalg.det(H[:3, :3]) == pytest.approx(1.0, abs=1e-14)
    # torsion-free: the rotation axis lies in the base xy plane, so R is symmetric about the swap
    # R[0,1] = R[1,0] and R[2,j] = −R[j,2]
    R = H[:3, :3]
    assert R[0, 1] == pytest.approx(R[1, 0], abs=1e-15)
    assert R[2, 0] == pytest.approx(-R[0, 2], abs=1e-15)


# ---------------------------------------------------------------------------------------------- tilt
@settings(max_examples=50, deadline=None)
@given(st.floats(-2.5, 2.5), st.floats(-2.5, 2.5))
def test_tilt_map_round_trip(tx, ty):
    if math.hypot(tx, ty) >= math.pi - 1e-3:
        return
    a = kin.z_axis_from_tilt([tx, ty])
    assert np.linalg.norm(a) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(kin.tilt_from_z_axis(a), [tx, ty], atol=1e-12)


def test_tilt_of_one_segment_equals_its_bending_components():
    g = ManipulatorGeometry(segment_count=1)
    lengths = [0.095, 0.121, 0.108]
    np.testing.assert_allclose(
        kin.tip_pose(lengths, g)[:2], kin.arc_parameters(lengths, g)[0, :2], atol=1e-15
    )


def test_mount_rotates_pose_into_world():
    g = G.replace(mount_pitch_rad=math.radians(48.0))
    lengths = np.array([0.1, 0.1, 0.1, 0.1, 0.1, 0.1])
    np.testing.assert_allclose(kin.tip_pose(lengths, g),
                               [math.radians(48), 0, 0.2 * math.sin(math.radians(48)), 0,
                                0.2 * math.cos(math.radians(48))], atol=1e-15)  # fmt: skip


# ---------------------------------------------------------------------------------------------- Jacobian
def _rel_err(J, Jn):
    return np.abs(J - Jn).max() / np.abs(Jn).max()


@settings(max_examples=40, deadline=None)
@given(lengths_in_limits, st.sampled_from(["default", "mount", "printed", "three"]))
def test_jacobian_equals_central_differences(lengths, variant):
    g = {"default": G, "mount": G.replace(mount_pitch_rad=0.84), "printed": G.replace(torsion_free=False),
         "three": ManipulatorGeometry(segment_count=3, tube_circle_radius_m=0.03)}[variant]  # fmt: skip
    if variant == "three":
        lengths = np.concatenate([lengths, lengths[::-1][:3]])
    h = 1e-6
    if variant == "printed":
        skb = kin.arc_parameters_skb(lengths, g)
        if np.any(skb[:, 1] < 1e-2):
            return  # the printed form is not differentiable at κ = 0 (β jumps)
        # near κ = 0 the twist β varies on the length scale θ·r: central differences err by ~(h/(θ·r))²
        h = min(h, 1e-3 * float(np.min(skb[:, 0] * skb[:, 1])) * G.tube_circle_radius_m[0])
    chi, J = kin.pose_and_jacobian(lengths, g)
    np.testing.assert_allclose(chi, kin.tip_pose(lengths, g), atol=1e-15)
    assert _rel_err(J, fd_jacobian(lengths, g, h)) <= 1e-6


@pytest.mark.parametrize("eps", [0.0, 1e-12, 1e-9, 1e-6])
def test_jacobian_exact_at_and_near_straight_pose(eps):
    lengths = near_straight(eps)
    _, J = kin.pose_and_jacobian(lengths, G)
    assert np.all(np.isfinite(J))
    assert _rel_err(J, fd_jacobian(lengths, G)) <= 1e-6
    # hand-derived straight-pose columns: bending segment 1 by dθx moves the tip by (s1/2 + s2)·dθx
    if eps == 0.0:
        c1 = 1.0 / (3 * G.tube_circle_radius_m[0])
        s1, s2 = 0.105, 0.11
        assert J[2, 0] == pytest.approx(-2 * c1 * (s1 / 2 + s2), rel=1e-12)
        assert J[4, 0] == pytest.approx(1 / 3, rel=1e-12)
        assert J[0, 0] == pytest.approx(-2 * c1, rel=1e-12)


@pytest.mark.parametrize("geometry", [G, G.replace(mount_pitch_rad=0.8378, mount_offset_m=(0.1, 0.0, 0.3))])
def test_fast_two_segment_path_equals_general_chain(geometry):
    rng = np.random.default_rng(7)
    cg = kin._compiled(geometry)
    assert cg.pose_jacobian is kin._two_segment_kernel  # what kin.pose_jacobian runs for this geometry
    for lengths in [*rng.uniform(0.09, 0.125, (20, 6)), geometry.home_lengths()]:
        general = kin._pose_jacobian_chain(cg, lengths.tolist(), True)
        fast = kin.pose_jacobian(lengths.tolist(), geometry)
        np.testing.assert_allclose(general.chi, fast.chi, atol=1e-16)
        np.testing.assert_allclose(general.rows, fast.rows, atol=1e-14)
        assert fast.first_row == 0 and len(fast.rows) == 5
        position = kin.pose_jacobian(lengths.tolist(), geometry, with_tilt=False)  # position rows only
        assert position.first_row == 2 and len(position.rows) == 3
        np.testing.assert_allclose(position.chi, fast.chi, atol=1e-16)
        np.testing.assert_allclose(position.rows, fast.rows[2:], atol=0)
        chain_position = kin._pose_jacobian_chain(cg, lengths.tolist(), False)
        np.testing.assert_allclose(chain_position.rows, general.rows[2:], atol=0)


@pytest.mark.parametrize("variant", ["default", "mount", "printed", "three"])
def test_float_chain_frames_equal_the_4x4_transforms(variant):
    """chain_frames (fk_node's per-input path, Python floats) gives segment_transforms' and tip_transform's
    numbers, and tilt_of_z_axis gives tip_pose's tilt, for every torsion model, a mount and 3 segments."""
    g = {"default": G, "mount": G.replace(mount_pitch_rad=0.8378, mount_offset_m=(0.1, 0.2, 0.3)),
         "printed": G.replace(torsion_free=False),
         "three": ManipulatorGeometry(segment_count=3, tube_circle_radius_m=0.03)}[variant]  # fmt: skip
    rng = np.random.default_rng(11)
    for lengths in [*rng.uniform(0.09, 0.125, (30, g.tube_count)), g.home_lengths()]:
        segments, R, p = kin.chain_frames(lengths.tolist(), g)
        for (R_k, p_k), H_k in zip(segments, kin.segment_transforms(lengths, g), strict=True):
            np.testing.assert_allclose(np.reshape(R_k, (3, 3)), H_k[:3, :3], atol=1e-15)
            np.testing.assert_allclose(p_k, H_k[:3, 3], atol=1e-16)
        H = kin.tip_transform(lengths, g)
        np.testing.assert_allclose(np.reshape(R, (3, 3)), H[:3, :3], atol=1e-14)
        np.testing.assert_allclose(p, H[:3, 3], atol=1e-15)
        np.testing.assert_allclose(kin.tilt_of_z_axis(R[2], R[5], R[8]), kin.tip_pose(lengths, g)[:2],
                                   atol=1e-14)


def test_backbone_and_tube_points_are_the_two_functions():
    lengths = np.array([0.1, 0.11, 0.12, 0.095, 0.124, 0.105])
    backbone, tubes = kin.backbone_and_tube_points(lengths, G, 9)
    np.testing.assert_array_equal(backbone, kin.backbone_points(lengths, G, 9))
    np.testing.assert_array_equal(tubes, kin.tube_points(lengths, G, 9))


# ---------------------------------------------------------------------------------------------- batch
@pytest.mark.parametrize("variant", ["default", "mount", "printed", "one"])
def test_batch_fk_equals_per_sample_fk(variant):
    g = {"default": G, "mount": G.replace(mount_pitch_rad=0.84, mount_offset_m=(0.1, 0.2, 0.3)),
         "printed": G.replace(torsion_free=False),
         "one": ManipulatorGeometry(segment_count=1)}[variant]  # fmt: skip
    rng = np.random.default_rng(3)
    L = rng.uniform(0.09, 0.125, (500, g.tube_count))
    L[0] = g.home_lengths()
    L[1] = near_straight(1e-9, geometry=G)[: g.tube_count] if g.segment_count == 2 else L[1]
    out = kin.batch_tip_pose(L, g, chunk=128)
    loop = np.array([kin.tip_pose(x, g) for x in L])
    np.testing.assert_allclose(out, loop, atol=1e-15, rtol=0)
    assert out.shape == (500, 5)


def test_batch_fk_rejects_bad_rows():
    L = np.full((3, 6), 0.1)
    L[1, 2] = -1.0
    with pytest.raises(ValueError, match="row 1, l13"):
        kin.batch_tip_pose(L, G)


# ---------------------------------------------------------------------------------------------- backbone
@settings(max_examples=20, deadline=None)
@given(lengths_in_limits)
def test_backbone_points_lie_on_arcs_and_end_at_the_tip(lengths):
    pts = kin.backbone_points(lengths, G, points_per_segment=9)
    assert pts.shape == (2, 9, 3)
    np.testing.assert_allclose(pts[0, 0], [0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(pts[0, -1], pts[1, 0], atol=1e-15)
    np.testing.assert_allclose(pts[-1, -1], kin.tip_pose(lengths, G)[2:], atol=1e-15)
    # constant curvature: consecutive equal arc steps give equal chords
    for k in range(2):
        chords = np.linalg.norm(np.diff(pts[k], axis=0), axis=1)
        np.testing.assert_allclose(chords, chords[0], rtol=1e-9)
    # and the sum of chords approaches the arc length s from below
    s = kin.arc_parameters(lengths, G)[:, 2]
    fine = kin.backbone_points(lengths, G, points_per_segment=400)
    for k in range(2):
        total = np.linalg.norm(np.diff(fine[k], axis=0), axis=1).sum()
        assert s[k] - 1e-6 <= total <= s[k] + 1e-12


def test_backbone_matches_ode_midpoint():
    lengths = np.array([0.095, 0.12, 0.11, 0.115, 0.1, 0.092])
    pts = kin.backbone_points(lengths, G, points_per_segment=3)
    # the midpoint of segment 1 is the ODE integrated over half of segment 1
    arc = kin.arc_parameters(lengths, G)
    half = kin.lengths_from_arc([[arc[0, 0] / 2, arc[0, 1] / 2, arc[0, 2] / 2], [0, 0, 1e-9]], G)
    g1 = ManipulatorGeometry(segment_count=1, tube_length_min_m=1e-3)
    p, _ = ode_tip(half[:3], g1)
    np.testing.assert_allclose(pts[0, 1], p, atol=1e-9)


def test_backbone_rejects_too_few_points():
    with pytest.raises(ValueError, match="points_per_segment"):
        kin.backbone_points(G.home_lengths(), G, points_per_segment=1)


# ---------------------------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("lengths", "fragment"),
    [([0.1] * 5, "expected 6"), ([0.1, 0.1, float("nan"), 0.1, 0.1, 0.1], "l13"), ([0.1] * 5 + [0.0], "l23")],
)
@pytest.mark.parametrize("fn", [kin.tip_transform, kin.tip_pose, kin.pose_and_jacobian, kin.backbone_points])
def test_kinematics_reject_bad_lengths_naming_the_tube(fn, lengths, fragment):
    with pytest.raises(ValueError, match=fragment):
        fn(lengths, G)


def test_limits_checked_only_on_request():
    kin.tip_pose([0.2] * 6, G)  # FK of any positive lengths is defined
    with pytest.raises(ValueError, match="outside the tube limits"):
        kin.tip_pose([0.2] * 6, G, check_limits=True)


@settings(max_examples=40, deadline=None)
@given(
    st.floats(-0.7, 0.7),
    st.floats(-0.7, 0.7),
    st.floats(0.09, 0.125),
    st.floats(-0.7, 0.7),
    st.floats(-0.7, 0.7),
)
def test_arc_to_lengths_to_arc_round_trip(tx1, ty1, s1, tx2, ty2):
    arc = np.array([[tx1, ty1, s1], [tx2, ty2, 0.11]])
    np.testing.assert_allclose(kin.arc_parameters(kin.lengths_from_arc(arc, G), G), arc, atol=1e-14)


@settings(max_examples=30, deadline=None)
@given(lengths_in_limits)
def test_paper_transcription_agrees_with_both_torsion_models(lengths):
    from cbha_kinematics import paper_reference as paper

    r = G.tube_circle_radius_m[0]
    if np.any(kin.arc_parameters_skb(lengths, G)[:, 1] < 1e-3):
        return  # the transcription is 0/0 at the straight pose
    np.testing.assert_allclose(
        paper.eq3(lengths, r, torsion_free=True), kin.tip_transform(lengths, G), atol=1e-12
    )
    np.testing.assert_allclose(
        paper.eq3(lengths, r), kin.tip_transform(lengths, G.replace(torsion_free=False)), atol=1e-12
    )
    # its numerical Jacobian of the position rows matches our analytic one (printed model)
    Jp = paper.numerical_jacobian(lengths, r, h=1e-6, torsion_free=True)[2:]
    np.testing.assert_allclose(Jp, kin.pose_and_jacobian(lengths, G)[1][2:], atol=1e-6)


def test_paper_transcription_fails_at_the_straight_pose_where_ours_is_exact():
    from cbha_kinematics import paper_reference as paper

    with pytest.raises(ZeroDivisionError):
        paper.eq2(0.1, 0.0, 0.0)  # κ = 0: (1 − cos 0)/0
    np.testing.assert_allclose(kin.segment_transform(0.0, 0.0, 0.1)[:3, 3], [0, 0, 0.1], atol=0)


# ---------------------------------------------------------------------------------------------- tubes
def _plate_frames(lengths, geometry):
    """End-plate frames (4, 4) of each segment by tip_transform of the truncated arm (not _arc_frames)."""
    frames = []
    for k in range(geometry.segment_count):
        n = 3 * k + 3
        radii = geometry.tube_circle_radius_m[: k + 1]
        sub = geometry.replace(segment_count=k + 1, tube_circle_radius_m=radii,
                               tube_length_min_m=geometry.tube_length_min_m[:n],
                               tube_length_max_m=geometry.tube_length_max_m[:n])
        frames.append(kin.tip_transform(lengths[:n], sub))
    return frames


@settings(max_examples=25, deadline=None)
@given(lengths_in_limits, st.sampled_from([0.0, 0.837758]))
def test_tube_points_sit_on_the_tube_circle_of_every_end_plate(lengths, mount):
    geometry = G.replace(mount_pitch_rad=mount)
    tubes = kin.tube_points(lengths, geometry, points_per_segment=7)
    backbone = kin.backbone_points(lengths, geometry, points_per_segment=7)
    assert tubes.shape == (6, 7, 3)
    bases = [geometry.base_transform, *_plate_frames(lengths, geometry)]
    for k, r in enumerate(geometry.tube_circle_radius_m):
        for end, plate in ((0, bases[k]), (-1, bases[k + 1])):  # base plate and end plate of segment k
            np.testing.assert_allclose(backbone[k, end], plate[:3, 3], atol=1e-14)
            for j, phi in enumerate(TUBE_ANGLES_RAD):
                d = tubes[3 * k + j, end] - plate[:3, 3]
                assert np.linalg.norm(d) == pytest.approx(r, abs=1e-14)  # on the tube circle
                assert abs(d @ plate[:3, 2]) < 1e-14  # in the plate's plane
                # torsion-free: at the angle φ_j of the plate's own x, y axes
                np.testing.assert_allclose(d @ plate[:3, :3], [r * math.cos(phi), r * math.sin(phi), 0.0],
                                           atol=1e-14)


def _polyline_length(points):
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


@settings(max_examples=25, deadline=None)
@given(lengths_in_limits)
def test_tube_polyline_length_converges_to_the_commanded_length(lengths):
    """Tube j bends with the backbone on a circle of radius ρ = l_j/θ through the segment's angle θ, so
    m points (m − 1 equal chords of angle Δ = θ/(m − 1)) give exactly l_j·sin(Δ/2)/(Δ/2): the polyline is
    shorter than l_j by at most l_j·Δ²/24 (sin x ≥ x − x³/6), which → 0 as m grows."""
    theta = np.hypot(*kin.arc_parameters(lengths, G)[:, :2].T)
    previous = np.full(6, np.inf)
    for m in (3, 9, 33, 129):
        tubes = kin.tube_points(lengths, G, points_per_segment=m)
        for i in range(6):
            l_ij, delta = lengths[i], theta[i // 3] / (m - 1)
            got = _polyline_length(tubes[i])
            exact = l_ij * (math.sin(delta / 2) / (delta / 2) if delta > 0 else 1.0)
            assert got == pytest.approx(exact, abs=1e-13)
            assert l_ij - l_ij * delta**2 / 24 - 1e-13 <= got <= l_ij + 1e-13
            assert l_ij - got <= previous[i] + 1e-15
            previous[i] = l_ij - got
    assert np.all(previous < 2e-6)  # 129 points: within 2 µm of every commanded length


def test_tube_points_of_the_straight_arm_are_vertical_lines_on_the_tube_circle():
    r = G.tube_circle_radius_m[0]
    tubes = kin.tube_points([0.1] * 6, G, points_per_segment=5)
    for k in range(2):
        for j, phi in enumerate(TUBE_ANGLES_RAD):
            expected = [[r * math.cos(phi), r * math.sin(phi), 0.1 * k + 0.025 * i] for i in range(5)]
            np.testing.assert_allclose(tubes[3 * k + j], expected, rtol=0, atol=1e-16)


def test_tube_points_reject_bad_input():
    with pytest.raises(ValueError, match="points_per_segment"):
        kin.tube_points(G.home_lengths(), G, points_per_segment=1)
    with pytest.raises(ValueError, match="l22"):
        kin.tube_points([0.1, 0.1, 0.1, 0.1, float("nan"), 0.1], G)
