"""Constant-curvature kinematics of the CBHA (paper eqs. 1-6), singularity-free, SI units.

Arc parameters (eq. 1, rewritten): instead of (s, β, κ) each segment uses its *bending components*

    θx = κs·cosβ = (l2 + l3 − 2·l1) / (3r),    θy = κs·sinβ = (l3 − l2) / (√3·r),    s = (l1 + l2 + l3) / 3,

all three linear in the tube lengths (exactly eq. 1: κs = √(θx² + θy²), β = atan2(θy, θx)). With
θ² = θx² + θy², A = sin θ/θ and B = (1 − cos θ)/θ² (both evaluated by series near θ = 0) the segment
transform (eq. 2) is, torsion-free (Rz(β)·Ry(κs)·Rz(−β), a rotation by θ about (−θy, θx, 0)/θ):

    R = [[1 − B·θx²,  −B·θx·θy,   A·θx],
         [−B·θx·θy,   1 − B·θy²,  A·θy],
         [−A·θx,      −A·θy,      1 − B·θ²]],      p = s·(B·θx, B·θy, A),

exact and finite at the straight pose where eqs. 1-2 divide by κ = 0 and β is undefined. The printed
eq. 2 is Rz(β)·Ry(κs) = R·Rz(β) (no Rz(−β)): same tip of a single segment, but it twists the next
segment's base by β, so two-segment tips differ (``ManipulatorGeometry.torsion_free = False``).

Tip pose χ = [θx, θy, x, y, z] (eq. 4; θz ≡ 0, no torsion): (x, y, z) is the tip position in the world
frame (base transform H_1b^w applied), and (θx, θy) is the *tilt vector* of the tip z axis a:
φ = atan2(√(ax² + ay²), az) is the angle between a and the world z axis, and
(θx, θy) = φ·(ax, ay)/√(ax² + ay²). For one segment it equals the segment's bending components
exactly; it is smooth for every tilt below 180° (the printed atan2(−H23, H33), atan2(−H13, H33) of eq. 4
wrap at 90°, and the arm reaches ≈ 87° of tilt). For small tilts paper θx ≈ −θy(ours), paper θy ≈ −θx(ours).

The Jacobian dχ/dl (eqs. 5-6) is analytic: segment derivatives by the chain rule through the recursion
P_k = p_k + R_k·P_{k+1}, A_k = R_k·A_{k+1} (tip position and z axis), and dq/dl is a constant matrix.
The per-configuration functions use plain Python floats (numpy call overhead dominates at 5×6);
``batch_tip_pose`` is fully vectorised over N configurations.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .geometry import TUBE_ANGLES_RAD, ManipulatorGeometry, validate_lengths, validate_lengths_batch

_SQRT3 = math.sqrt(3.0)
_SERIES_T = 1e-2  # below θ² = 0.01 the series are used (truncation error < 1e-16)
_SERIES_Q = 1e-4  # below (ρ/az)² = 1e-4 the tilt-map series are used


# ----------------------------------------------------------------------------------------------------
# scalar helpers (series-safe)
# ----------------------------------------------------------------------------------------------------
def _sinc_series(t):
    """Taylor series of A = sin θ/θ and B = (1 − cos θ)/θ² in t = θ² < _SERIES_T (floats or arrays)."""
    return (1.0 + t * (-1 / 6 + t * (1 / 120 + t * (-1 / 5040 + t * (1 / 362880 - t / 39916800)))),
            0.5 + t * (-1 / 24 + t * (1 / 720 + t * (-1 / 40320 + t * (1 / 3628800 - t / 479001600)))))


def _tilt_series(q):
    """Taylor series of atan(√q)/√q in q < _SERIES_Q (floats or arrays): g = φ/ρ = this / az."""
    return 1.0 + q * (-1 / 3 + q * (1 / 5 + q * (-1 / 7 + q * (1 / 9))))


def sinc_terms(t: float) -> tuple[float, float, float, float]:
    """For t = θ²: A = sin θ/θ, B = (1 − cos θ)/θ² and their derivatives dA/dt, dB/dt (series near 0)."""
    if t < _SERIES_T:
        A, B = _sinc_series(t)
        dA = -1 / 6 + t * (1 / 60 + t * (-1 / 1680 + t * (1 / 90720 - t / 7983360)))
        dB = -1 / 24 + t * (1 / 360 + t * (-1 / 13440 + t * (1 / 907200 - t / 95800320)))
        return A, B, dA, dB
    th = math.sqrt(t)
    sn, cs = math.sin(th), math.cos(th)
    A = sn / th
    B = (1.0 - cs) / t  # t >= 0.01: cancellation costs < 3e-14 relative
    return A, B, (cs - A) / (2.0 * t), (A - 2.0 * B) / (2.0 * t)


def _tilt_terms(ax: float, ay: float, az: float) -> tuple[float, float, float]:
    """g = φ/ρ, h = d g/dρ / ρ and m = 1/(ρ² + az²) for the tilt map (θx, θy) = g·(ax, ay)."""
    rho2 = ax * ax + ay * ay
    n2 = rho2 + az * az
    if az > 0.0 and rho2 < _SERIES_Q * az * az:
        q = rho2 / (az * az)
        g = _tilt_series(q) / az
        h = (-2 / 3 + q * (4 / 5 + q * (-6 / 7 + q * (8 / 9 - q * (10 / 11))))) / (az * az * az)
        return g, h, 1.0 / n2
    rho = math.sqrt(rho2)
    phi = math.atan2(rho, az)
    g = phi / rho
    h = (rho * az / n2 - phi) / (rho2 * rho)
    return g, h, 1.0 / n2


def _tilt_gain(ax: float, ay: float, az: float) -> float:
    """g = φ/ρ of the tilt map only (see ``_tilt_terms``)."""
    rho2 = ax * ax + ay * ay
    if az > 0.0 and rho2 < _SERIES_Q * az * az:
        return _tilt_series(rho2 / (az * az)) / az
    rho = math.sqrt(rho2)
    return math.atan2(rho, az) / rho


def tilt_from_z_axis(a: Any) -> np.ndarray:
    """Tilt vector (θx, θy) of a unit z axis a (the χ angles of eq. 4 as defined in this module)."""
    ax, ay, az = (float(v) for v in a)
    g = _tilt_gain(ax, ay, az)
    return np.array([g * ax, g * ay])


def z_axis_from_tilt(tilt: Any) -> np.ndarray:
    """Inverse of ``tilt_from_z_axis``: the unit z axis with tilt vector (θx, θy)."""
    tx, ty = (float(v) for v in tilt)
    t = tx * tx + ty * ty
    A, B, _, _ = sinc_terms(t)
    return np.array([A * tx, A * ty, 1.0 - B * t])


# ----------------------------------------------------------------------------------------------------
# eq. 1 and its inverse
# ----------------------------------------------------------------------------------------------------
def _eq1(l1, l2, l3, c1, c2):
    """Eq. 1 as bending components (module docstring): θx, θy, s of one segment from its three tube
    lengths, with c1 = 1/(3r), c2 = 1/(√3·r) (``_Compiled``); floats or arrays."""
    return (l2 + l3 - 2.0 * l1) * c1, (l3 - l2) * c2, (l1 + l2 + l3) * (1.0 / 3.0)


def arc_parameters(lengths: Any, geometry: ManipulatorGeometry, *, check_limits: bool = False) -> np.ndarray:
    """Eq. 1, singularity-free: (segment_count, 3) rows [θx, θy, s] = [κs·cosβ, κs·sinβ, s] (rad, rad, m)."""
    lv = validate_lengths(lengths, geometry, check_limits=check_limits).tolist()
    cg = compiled(geometry)
    return np.array([_eq1(*lv[3 * k : 3 * k + 3], cg.c1[k], cg.c2[k]) for k in range(cg.n)])


def arc_parameters_skb(lengths: Any, geometry: ManipulatorGeometry) -> np.ndarray:
    """Eq. 1 as printed: (segment_count, 3) rows [s, κ, β]; β := 0 at the straight pose (κ = 0)."""
    q = arc_parameters(lengths, geometry)
    out = np.empty_like(q)
    for k, (tx, ty, s) in enumerate(q):
        theta = math.hypot(tx, ty)
        out[k] = (s, theta / s, math.atan2(ty, tx) if theta > 0.0 else 0.0)
    return out


def lengths_from_arc(arc: Any, geometry: ManipulatorGeometry) -> np.ndarray:
    """Inverse of eq. 1: rows [θx, θy, s] -> tube lengths l_j = s − r·(θx·cos φ_j + θy·sin φ_j)."""
    q = np.asarray(arc, dtype=float)
    if q.shape != (geometry.segment_count, 3):
        raise ValueError(f"arc: expected shape ({geometry.segment_count}, 3) rows [θx, θy, s], got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("arc: parameters must be finite")
    out = np.empty(geometry.tube_count)
    for k, r in enumerate(geometry.tube_circle_radius_m):
        tx, ty, s = q[k]
        for j, phi in enumerate(TUBE_ANGLES_RAD):
            out[3 * k + j] = s - r * (tx * math.cos(phi) + ty * math.sin(phi))
    return out


def lengths_from_skb(skb: Any, geometry: ManipulatorGeometry) -> np.ndarray:
    """Inverse of printed eq. 1: rows [s, κ, β] -> tube lengths."""
    q = np.asarray(skb, dtype=float)
    if q.shape != (geometry.segment_count, 3):
        raise ValueError(f"skb: expected shape ({geometry.segment_count}, 3) rows [s, κ, β], got {q.shape}")
    arc = np.column_stack([q[:, 1] * q[:, 0] * np.cos(q[:, 2]), q[:, 1] * q[:, 0] * np.sin(q[:, 2]), q[:, 0]])
    return lengths_from_arc(arc, geometry)


# ----------------------------------------------------------------------------------------------------
# eq. 2: one segment
# ----------------------------------------------------------------------------------------------------
def segment_transform(theta_x: float, theta_y: float, s: float, *, torsion_free: bool = True) -> np.ndarray:
    """Eq. 2: H_ih^ib (4, 4) from bending components and arc length (series-safe at the straight pose)."""
    R, p = _segment_rp(float(theta_x), float(theta_y), float(s), torsion_free)
    H = np.eye(4)
    H[:3, :3] = np.reshape(R, (3, 3))
    H[:3, 3] = p
    return H


def _bend(u, v, s, t, A, B):
    """Torsion-free R (row-major 9-tuple) and p of eq. 2 (module docstring) from A, B: floats or arrays."""
    Bu, Bv, Au, Av = B * u, B * v, A * u, A * v
    R = (1.0 - Bu * u, -Bu * v, Au, -Bu * v, 1.0 - Bv * v, Av, -Au, -Av, 1.0 - B * t)
    return R, (s * Bu, s * Bv, s * A)


def _segment_rp(
    u: float, v: float, s: float, torsion_free: bool
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    t = u * u + v * v
    A, B, _, _ = sinc_terms(t)
    R, p = _bend(u, v, s, t, A, B)
    if not torsion_free:
        R = _post_rz(R, *_cos_sin_beta(u, v, t))
    return R, p


def _cos_sin_beta(u: float, v: float, t: float) -> tuple[float, float]:
    if t == 0.0:
        return 1.0, 0.0  # atan2(0, 0) = 0, as numpy/C evaluate the printed eq. 1
    th = math.sqrt(t)
    return u / th, v / th


def _post_rz(R: tuple[float, ...], c: float, s: float) -> tuple[float, ...]:
    """R·Rz(β) for a row-major 3x3 tuple."""
    return (
        R[0] * c + R[1] * s, -R[0] * s + R[1] * c, R[2],
        R[3] * c + R[4] * s, -R[3] * s + R[4] * c, R[5],
        R[6] * c + R[7] * s, -R[6] * s + R[7] * c, R[8],
    )  # fmt: skip


# ----------------------------------------------------------------------------------------------------
# eqs. 2-6: the chain, pure-Python floats
# ----------------------------------------------------------------------------------------------------
def _mv(R: tuple[float, ...] | list[float], x: float, y: float, z: float) -> tuple[float, float, float]:
    return (R[0] * x + R[1] * y + R[2] * z, R[3] * x + R[4] * y + R[5] * z, R[6] * x + R[7] * y + R[8] * z)


def _mm(P: tuple[float, ...], R: tuple[float, ...]) -> tuple[float, ...]:
    return (
        P[0] * R[0] + P[1] * R[3] + P[2] * R[6], P[0] * R[1] + P[1] * R[4] + P[2] * R[7],
        P[0] * R[2] + P[1] * R[5] + P[2] * R[8],
        P[3] * R[0] + P[4] * R[3] + P[5] * R[6], P[3] * R[1] + P[4] * R[4] + P[5] * R[7],
        P[3] * R[2] + P[4] * R[5] + P[5] * R[8],
        P[6] * R[0] + P[7] * R[3] + P[8] * R[6], P[6] * R[1] + P[7] * R[4] + P[8] * R[7],
        P[6] * R[2] + P[7] * R[5] + P[8] * R[8],
    )  # fmt: skip


_EYE = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


class _Compiled:
    """Per-geometry constants for the float fast path (cached on the geometry object)."""

    __slots__ = ("c1", "c2", "mount", "n", "offset", "torsion_free")

    def __init__(self, g: ManipulatorGeometry) -> None:
        self.n = g.segment_count
        self.c1 = tuple(1.0 / (3.0 * r) for r in g.tube_circle_radius_m)
        self.c2 = tuple(1.0 / (_SQRT3 * r) for r in g.tube_circle_radius_m)
        self.torsion_free = g.torsion_free
        self.mount = tuple(g.mount_rotation.ravel().tolist()) if g.has_mount else None
        self.offset = g.mount_offset_m


def compiled(geometry: ManipulatorGeometry) -> _Compiled:
    """Cached per-geometry constants (internal; used by ik.py)."""
    c = geometry.__dict__.get("_compiled")
    if c is None:
        c = _Compiled(geometry)
        object.__setattr__(geometry, "_compiled", c)
    return c


def _segment_with_derivs(u: float, v: float, s: float, torsion_free: bool):
    """R, p and dR/du, dR/dv, dp/du, dp/dv, dp/ds of one segment (eq. 2 differentiated)."""
    t = u * u + v * v
    A, B, dA, dB = sinc_terms(t)
    uu, vv, uv = u * u, v * v, u * v
    R, p = _bend(u, v, s, t, A, B)
    # d/du and d/dv with dA/du = 2u·A', dB/du = 2u·B'
    e = 2.0 * dB
    f = 2.0 * dA
    r12u = -v * (e * uu + B)
    r12v = -u * (e * vv + B)
    Ru = (-2.0 * u * (dB * uu + B), r12u, f * uu + A, r12u, -e * u * vv, f * uv, -(f * uu + A), -f * uv,
          -2.0 * u * (dB * t + B))  # fmt: skip
    Rv = (-e * v * uu, r12v, f * uv, r12v, -2.0 * v * (dB * vv + B), f * vv + A, -f * uv, -(f * vv + A),
          -2.0 * v * (dB * t + B))  # fmt: skip
    pu = (s * (e * uu + B), s * e * uv, s * f * u)
    pv = (s * e * uv, s * (e * vv + B), s * f * v)
    ps = (B * u, B * v, A)
    if not torsion_free:
        c, sn = _cos_sin_beta(u, v, t)
        Rt = _post_rz(R, c, sn)
        # d(R·Rz(β)) = dR·Rz(β) + R·dRz/dβ·dβ ; R·dRz/dβ = R·Rz(β)·[[0,-1,0],[1,0,0],[0,0,0]]
        if t > 0.0:
            bu, bv = -v / t, u / t
        else:
            bu = bv = 0.0
        G = (Rt[1], -Rt[0], 0.0, Rt[4], -Rt[3], 0.0, Rt[7], -Rt[6], 0.0)
        Ru = tuple(a + bu * b for a, b in zip(_post_rz(Ru, c, sn), G, strict=True))
        Rv = tuple(a + bv * b for a, b in zip(_post_rz(Rv, c, sn), G, strict=True))
        R = Rt
    return R, p, Ru, Rv, pu, pv, ps


def _chain(cg: _Compiled, l: list[float] | tuple[float, ...], jacobian: bool):  # noqa: E741
    """Tip position p, z axis a (world frame) and, with ``jacobian``, dp/dl, da/dl as 3 rows of lists."""
    n = cg.n
    segs = []
    for k in range(n):
        u, v, s = _eq1(l[3 * k], l[3 * k + 1], l[3 * k + 2], cg.c1[k], cg.c2[k])
        if jacobian:
            segs.append(_segment_with_derivs(u, v, s, cg.torsion_free))
        else:
            segs.append(_segment_rp(u, v, s, cg.torsion_free))
    # backward: P_k = p_k + R_k P_{k+1}, A_k = R_k A_{k+1}
    Px = Py = Pz = 0.0
    Ax, Ay, Az = 0.0, 0.0, 1.0
    after = [None] * n
    for k in range(n - 1, -1, -1):
        R, p = segs[k][0], segs[k][1]
        after[k] = (Px, Py, Pz, Ax, Ay, Az)
        Px, Py, Pz = (p[0] + R[0] * Px + R[1] * Py + R[2] * Pz, p[1] + R[3] * Px + R[4] * Py + R[5] * Pz,
                      p[2] + R[6] * Px + R[7] * Py + R[8] * Pz)  # fmt: skip
        Ax, Ay, Az = _mv(R, Ax, Ay, Az)
    M = cg.mount
    if M is not None:
        Px, Py, Pz = _mv(M, Px, Py, Pz)
        o = cg.offset
        Px, Py, Pz = Px + o[0], Py + o[1], Pz + o[2]
        Ax, Ay, Az = _mv(M, Ax, Ay, Az)
    if not jacobian:
        return (Px, Py, Pz), (Ax, Ay, Az), None, None
    Jp: list[list[float]] = [[], [], []]
    Ja: list[list[float]] = [[], [], []]
    Q = M if M is not None else _EYE
    for k in range(n):
        R, _, Ru, Rv, pu, pv, ps = segs[k]
        bx, by, bz, cx, cy, cz = after[k]
        # local derivative vectors (segment-k base frame)
        lpu = (pu[0] + Ru[0] * bx + Ru[1] * by + Ru[2] * bz, pu[1] + Ru[3] * bx + Ru[4] * by + Ru[5] * bz,
               pu[2] + Ru[6] * bx + Ru[7] * by + Ru[8] * bz)  # fmt: skip
        lpv = (pv[0] + Rv[0] * bx + Rv[1] * by + Rv[2] * bz, pv[1] + Rv[3] * bx + Rv[4] * by + Rv[5] * bz,
               pv[2] + Rv[6] * bx + Rv[7] * by + Rv[8] * bz)  # fmt: skip
        lau = _mv(Ru, cx, cy, cz)
        lav = _mv(Rv, cx, cy, cz)
        gpu, gpv, gps = _mv(Q, *lpu), _mv(Q, *lpv), _mv(Q, *ps)
        gau, gav = _mv(Q, *lau), _mv(Q, *lav)
        c1, c2 = cg.c1[k], cg.c2[k]
        third = 1.0 / 3.0
        for i in range(3):
            du, dv, ds = gpu[i] * c1, gpv[i] * c2, gps[i] * third
            Jp[i] += (ds - 2.0 * du, du - dv + ds, du + dv + ds)
            du, dv = gau[i] * c1, gav[i] * c2
            Ja[i] += (-2.0 * du, du - dv, du + dv)
        if k + 1 < n:
            Q = _mm(Q, R)
    return (Px, Py, Pz), (Ax, Ay, Az), Jp, Ja


def _pose_jacobian_floats(cg: _Compiled, l, want_tilt_jac: bool = True):  # noqa: E741
    """χ (5 floats) and J (5 rows of n floats; tilt rows None if not wanted): the IK's hot path."""
    (px, py, pz), (ax, ay, az), Jp, Ja = _chain(cg, l, True)
    g, h, m = _tilt_terms(ax, ay, az)
    chi = (g * ax, g * ay, px, py, pz)
    if not want_tilt_jac:
        return chi, [None, None, Jp[0], Jp[1], Jp[2]]
    # d tilt_i / d a_j = g δij + a_i a_j h (j = x, y);  d tilt_i / d az = −a_i·m
    hx, hy = h * ax, h * ay
    Tx = (g + hx * ax, hx * ay, -ax * m)
    Ty = (hy * ax, g + hy * ay, -ay * m)
    J0 = [Tx[0] * a + Tx[1] * b + Tx[2] * c for a, b, c in zip(Ja[0], Ja[1], Ja[2], strict=True)]
    J1 = [Ty[0] * a + Ty[1] * b + Ty[2] * c for a, b, c in zip(Ja[0], Ja[1], Ja[2], strict=True)]
    return chi, [J0, J1, Jp[0], Jp[1], Jp[2]]


def _two_segment_fast(cg: _Compiled, l, want_tilt_jac: bool):  # noqa: E741
    """Hand-unrolled χ and J for two torsion-free segments, any mount (the IK's default path).

    Same formulas as ``_chain`` (tested equal); about twice as fast in CPython.
    """
    l1, l2, l3, l4, l5, l6 = l
    c1, c2 = cg.c1, cg.c2
    # segment 2 (tip segment): p2, a2 and their derivatives
    u = (l5 + l6 - 2.0 * l4) * c1[1]
    v = (l6 - l5) * c2[1]
    s = (l4 + l5 + l6) * (1.0 / 3.0)
    t = u * u + v * v
    A, B, dA, dB = sinc_terms(t)
    e, f = 2.0 * dB, 2.0 * dA
    euv = e * u * v
    p2x, p2y, p2z = s * B * u, s * B * v, s * A
    a2x, a2y, a2z = A * u, A * v, 1.0 - B * t
    # d/du, d/dv, d/ds of p2 (segment-2 base frame)
    q2u = (s * (e * u * u + B), s * euv, s * f * u)
    q2v = (s * euv, s * (e * v * v + B), s * f * v)
    q2s = (B * u, B * v, A)
    if want_tilt_jac:  # d/du, d/dv of a2
        fuv = f * u * v
        w = dB * t + B
        b2u = (f * u * u + A, fuv, -2.0 * u * w)
        b2v = (fuv, f * v * v + A, -2.0 * v * w)
    # segment 1: full R1 and derivatives
    u = (l2 + l3 - 2.0 * l1) * c1[0]
    v = (l3 - l2) * c2[0]
    s1 = (l1 + l2 + l3) * (1.0 / 3.0)
    t = u * u + v * v
    A, B, dA, dB = sinc_terms(t)
    e, f = 2.0 * dB, 2.0 * dA
    uu, vv, uv = u * u, v * v, u * v
    Bu, Bv, Au, Av = B * u, B * v, A * u, A * v
    r00, r01, r02 = 1.0 - Bu * u, -Bu * v, Au
    r11, r12 = 1.0 - Bv * v, Av
    r22 = 1.0 - B * t
    # R1 = [[r00, r01, r02], [r01, r11, r12], [-r02, -r12, r22]]
    px = s1 * Bu + r00 * p2x + r01 * p2y + r02 * p2z
    py = s1 * Bv + r01 * p2x + r11 * p2y + r12 * p2z
    pz = s1 * A - r02 * p2x - r12 * p2y + r22 * p2z
    ax = r00 * a2x + r01 * a2y + r02 * a2z
    ay = r01 * a2x + r11 * a2y + r12 * a2z
    az = -r02 * a2x - r12 * a2y + r22 * a2z
    w = dB * t + B
    # dR1/du and dR1/dv (row-major) applied to p2 and a2
    m01u = -v * (e * uu + B)
    m00u, m02u, m11u, m12u, m22u = -2.0 * u * (dB * uu + B), f * uu + A, -e * u * vv, f * uv, -2.0 * u * w
    m01v = -u * (e * vv + B)
    m00v, m02v, m11v, m12v, m22v = -e * v * uu, f * uv, -2.0 * v * (dB * vv + B), f * vv + A, -2.0 * v * w
    # dR/dq = [[m00, m01, m02], [m01, m11, m12], [-m02, -m12, m22]]
    k1, k2, third = c1[0], c2[0], 1.0 / 3.0
    # segment-1 derivatives of the tip position (base frame), pre-scaled by dq/dl
    ux = (s1 * (e * uu + B) + m00u * p2x + m01u * p2y + m02u * p2z) * k1
    uy = (s1 * e * uv + m01u * p2x + m11u * p2y + m12u * p2z) * k1
    uz = (s1 * f * u - m02u * p2x - m12u * p2y + m22u * p2z) * k1
    vx = (s1 * e * uv + m00v * p2x + m01v * p2y + m02v * p2z) * k2
    vy = (s1 * (e * vv + B) + m01v * p2x + m11v * p2y + m12v * p2z) * k2
    vz = (s1 * f * v - m02v * p2x - m12v * p2y + m22v * p2z) * k2
    sx, sy, sz = Bu * third, Bv * third, A * third
    # segment-2 derivatives rotated by R1, pre-scaled
    k1, k2 = c1[1], c2[1]
    qa, qb, qc = q2u
    Ux = (r00 * qa + r01 * qb + r02 * qc) * k1
    Uy = (r01 * qa + r11 * qb + r12 * qc) * k1
    Uz = (-r02 * qa - r12 * qb + r22 * qc) * k1
    qa, qb, qc = q2v
    Vx = (r00 * qa + r01 * qb + r02 * qc) * k2
    Vy = (r01 * qa + r11 * qb + r12 * qc) * k2
    Vz = (-r02 * qa - r12 * qb + r22 * qc) * k2
    qa, qb, qc = q2s
    Sx = (r00 * qa + r01 * qb + r02 * qc) * third
    Sy = (r01 * qa + r11 * qb + r12 * qc) * third
    Sz = (-r02 * qa - r12 * qb + r22 * qc) * third
    J2 = [sx - 2.0 * ux, ux - vx + sx, ux + vx + sx, Sx - 2.0 * Ux, Ux - Vx + Sx, Ux + Vx + Sx]
    J3 = [sy - 2.0 * uy, uy - vy + sy, uy + vy + sy, Sy - 2.0 * Uy, Uy - Vy + Sy, Uy + Vy + Sy]
    J4 = [sz - 2.0 * uz, uz - vz + sz, uz + vz + sz, Sz - 2.0 * Uz, Uz - Vz + Sz, Uz + Vz + Sz]
    M = cg.mount
    if M is not None:  # world <- base: rotate p, a and the position rows, add the offset
        o = cg.offset
        px, py, pz = (M[0] * px + M[1] * py + M[2] * pz + o[0], M[3] * px + M[4] * py + M[5] * pz + o[1],
                      M[6] * px + M[7] * py + M[8] * pz + o[2])  # fmt: skip
        ax, ay, az = (M[0] * ax + M[1] * ay + M[2] * az, M[3] * ax + M[4] * ay + M[5] * az,
                      M[6] * ax + M[7] * ay + M[8] * az)  # fmt: skip
        J2, J3, J4 = (
            [M[0] * x + M[1] * y + M[2] * z for x, y, z in zip(J2, J3, J4)],  # noqa: B905
            [M[3] * x + M[4] * y + M[5] * z for x, y, z in zip(J2, J3, J4)],  # noqa: B905
            [M[6] * x + M[7] * y + M[8] * z for x, y, z in zip(J2, J3, J4)],  # noqa: B905
        )
    if not want_tilt_jac:
        g = _tilt_gain(ax, ay, az)
        return (g * ax, g * ay, px, py, pz), [None, None, J2, J3, J4]
    g, h, m = _tilt_terms(ax, ay, az)
    chi = (g * ax, g * ay, px, py, pz)
    # tip z-axis derivatives (base frame) and the tilt map's derivative (world frame) · mount rotation
    hx, hy = h * ax, h * ay
    T0 = (g + hx * ax, hx * ay, -ax * m)
    T1 = (hy * ax, g + hy * ay, -ay * m)
    if M is not None:
        T0 = (T0[0] * M[0] + T0[1] * M[3] + T0[2] * M[6], T0[0] * M[1] + T0[1] * M[4] + T0[2] * M[7],
              T0[0] * M[2] + T0[1] * M[5] + T0[2] * M[8])  # fmt: skip
        T1 = (T1[0] * M[0] + T1[1] * M[3] + T1[2] * M[6], T1[0] * M[1] + T1[1] * M[4] + T1[2] * M[7],
              T1[0] * M[2] + T1[1] * M[5] + T1[2] * M[8])  # fmt: skip
    au = (m00u * a2x + m01u * a2y + m02u * a2z, m01u * a2x + m11u * a2y + m12u * a2z,
          -m02u * a2x - m12u * a2y + m22u * a2z)  # fmt: skip
    av = (m00v * a2x + m01v * a2y + m02v * a2z, m01v * a2x + m11v * a2y + m12v * a2z,
          -m02v * a2x - m12v * a2y + m22v * a2z)  # fmt: skip
    bu = (r00 * b2u[0] + r01 * b2u[1] + r02 * b2u[2], r01 * b2u[0] + r11 * b2u[1] + r12 * b2u[2],
          -r02 * b2u[0] - r12 * b2u[1] + r22 * b2u[2])  # fmt: skip
    bv = (r00 * b2v[0] + r01 * b2v[1] + r02 * b2v[2], r01 * b2v[0] + r11 * b2v[1] + r12 * b2v[2],
          -r02 * b2v[0] - r12 * b2v[1] + r22 * b2v[2])  # fmt: skip
    J0 = []
    J1 = []
    for T, J in ((T0, J0), (T1, J1)):
        x1 = (T[0] * au[0] + T[1] * au[1] + T[2] * au[2]) * c1[0]
        y1 = (T[0] * av[0] + T[1] * av[1] + T[2] * av[2]) * c2[0]
        x2 = (T[0] * bu[0] + T[1] * bu[1] + T[2] * bu[2]) * c1[1]
        y2 = (T[0] * bv[0] + T[1] * bv[1] + T[2] * bv[2]) * c2[1]
        J.extend((-2.0 * x1, x1 - y1, x1 + y1, -2.0 * x2, x2 - y2, x2 + y2))
    return chi, [J0, J1, J2, J3, J4]


def pose_jacobian_floats(cg: _Compiled, l, want_tilt_jac: bool = True):  # noqa: E741
    """χ and J as Python floats (rows of lists) for a validated length list: the IK's hot path."""
    return pose_jacobian_function(cg)(cg, l, want_tilt_jac)


def pose_jacobian_function(cg: _Compiled):
    """The fastest implementation for this geometry: f(cg, lengths_list, want_tilt_jac) -> (χ, J)."""
    if cg.n == 2 and cg.torsion_free:
        return _two_segment_fast
    return _pose_jacobian_floats


# ----------------------------------------------------------------------------------------------------
# public per-configuration API
# ----------------------------------------------------------------------------------------------------
def _as_floats(lengths: Any, geometry: ManipulatorGeometry, check_limits: bool) -> list[float]:
    return validate_lengths(lengths, geometry, check_limits=check_limits).tolist()


def tip_transform(lengths: Any, geometry: ManipulatorGeometry, *, check_limits: bool = False) -> np.ndarray:
    """Eq. 3: H_2h^w (4, 4), the tip frame in the world frame (base transform included)."""
    l = _as_floats(lengths, geometry, check_limits)  # noqa: E741
    cg = compiled(geometry)
    H = geometry.base_transform
    for k in range(cg.n):
        u, v, s = _eq1(*l[3 * k : 3 * k + 3], cg.c1[k], cg.c2[k])
        H = H @ segment_transform(u, v, s, torsion_free=cg.torsion_free)
    return H


def tip_pose(lengths: Any, geometry: ManipulatorGeometry, *, check_limits: bool = False) -> np.ndarray:
    """Eq. 4: χ = [θx, θy, x, y, z] (rad, rad, m, m, m); tilt as defined in the module docstring."""
    cg = compiled(geometry)
    (px, py, pz), (ax, ay, az), _, _ = _chain(cg, _as_floats(lengths, geometry, check_limits), False)
    g = _tilt_gain(ax, ay, az)
    return np.array([g * ax, g * ay, px, py, pz])


def pose_and_jacobian(
    lengths: Any, geometry: ManipulatorGeometry, *, check_limits: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """χ (5,) and the analytic Jacobian J = dχ/dl (5, tube_count) of eqs. 5-6, exact at the straight pose."""
    chi, J = pose_jacobian_floats(compiled(geometry), _as_floats(lengths, geometry, check_limits))
    return np.array(chi), np.array(J)


def _arc_frames(
    lengths: Any, geometry: ManipulatorGeometry, points_per_segment: int
) -> tuple[np.ndarray, np.ndarray]:
    """Backbone frames along every arc: rotations (n, m, 3, 3) and positions (n, m, 3) in the world frame.

    Frame i of segment k is H_base·Π_{j<k} H_j·H(σθx, σθy, σs) with σ = i/(m − 1): the segment transform
    of eq. 2 (``_segment_rp``, torsion-free: the arc's own frame) at a fraction σ of the arc (constant
    curvature: the bending grows linearly with the arc length), chained by eq. 3 (``geometry.torsion_free``
    decides the next segment's base frame). The one code path of ``backbone_points`` and ``tube_points``.
    """
    if not isinstance(points_per_segment, (int, np.integer)) or points_per_segment < 2:
        raise ValueError(f"points_per_segment must be an integer >= 2, got {points_per_segment!r}")
    q = arc_parameters(lengths, geometry)
    sig = np.linspace(0.0, 1.0, int(points_per_segment)).tolist()
    rot = np.empty((geometry.segment_count, len(sig), 3, 3))
    pos = np.empty((geometry.segment_count, len(sig), 3))
    H = geometry.base_transform
    for k, (u, v, s) in enumerate(q.tolist()):
        local = [_segment_rp(f * u, f * v, f * s, True) for f in sig]
        R_loc = np.array([R for R, _ in local]).reshape(-1, 3, 3)
        p_loc = np.array([p for _, p in local])
        rot[k] = H[:3, :3] @ R_loc
        pos[k] = p_loc @ H[:3, :3].T + H[:3, 3]
        H = H @ segment_transform(u, v, s, torsion_free=geometry.torsion_free)
    return rot, pos


def backbone_points(
    lengths: Any, geometry: ManipulatorGeometry, points_per_segment: int = 16
) -> np.ndarray:
    """Points along every arc, (segment_count, points_per_segment, 3) [m] in the world frame.

    Row k runs from the base of segment k to its tip (both included; points_per_segment >= 2), so the
    last point of a segment equals the first of the next and the very last point is the tip
    (eq. 2 at fractions of the arc, ``_arc_frames``).
    """
    return _arc_frames(lengths, geometry, points_per_segment)[1]


def tube_points(
    lengths: Any, geometry: ManipulatorGeometry, points_per_segment: int = 16
) -> np.ndarray:
    """Tube centre lines, (tube_count, points_per_segment, 3) [m] in the world frame (as backbone_points).

    Row 3k + j is tube j of segment k (tube order of the lengths): under the constant-curvature model it
    runs parallel to segment k's backbone at the offset r_k·(cos φ_j, sin φ_j, 0), φ_j = 120°·j, in the
    arc's torsion-free frame (``_arc_frames``), from the segment's base plate to its end plate. Its arc
    length is then l_kj = s − r·(θx cos φ_j + θy sin φ_j), eq. 1 (the polyline approaches it from below).
    """
    rot, pos = _arc_frames(lengths, geometry, points_per_segment)
    out = np.empty((geometry.tube_count, pos.shape[1], 3))
    for k, r in enumerate(geometry.tube_circle_radius_m):
        for j, phi in enumerate(TUBE_ANGLES_RAD):
            offset = np.array([r * math.cos(phi), r * math.sin(phi), 0.0])
            out[3 * k + j] = pos[k] + rot[k] @ offset
    return out


# ----------------------------------------------------------------------------------------------------
# batch FK (vectorised over N)
# ----------------------------------------------------------------------------------------------------
def _sinc_ab_vec(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised A = sin θ/θ, B = (1 − cos θ)/θ² for t = θ² (series below 0.01)."""
    t = np.asarray(t, dtype=float)
    small = t < _SERIES_T
    th = np.sqrt(t)
    with np.errstate(divide="ignore", invalid="ignore"):
        A = np.sin(th) / th
        half = np.sin(0.5 * th)
        B = 2.0 * half * half / t
    if small.any():
        A[small], B[small] = _sinc_series(t[small])
    return A, B


def _batch_chunk(L: np.ndarray, cg: _Compiled) -> np.ndarray:
    N = L.shape[0]
    Px = np.zeros(N)
    Py = np.zeros(N)
    Pz = np.zeros(N)
    Ax = np.zeros(N)
    Ay = np.zeros(N)
    Az = np.ones(N)
    first = True
    for k in range(cg.n - 1, -1, -1):
        u, v, s = _eq1(L[:, 3 * k], L[:, 3 * k + 1], L[:, 3 * k + 2], cg.c1[k], cg.c2[k])
        t = u * u + v * v
        A, B = _sinc_ab_vec(t)
        if first:  # P = p_n, A = third column of R_n (as _bend)
            Px, Py, Pz = s * (B * u), s * (B * v), s * A
            Ax, Ay, Az = A * u, A * v, 1.0 - B * t
            first = False
            continue  # the last segment's own frame (and printed twist) does not move the tip
        R, p = _bend(u, v, s, t, A, B)
        if not cg.torsion_free:
            th = np.sqrt(t)
            with np.errstate(divide="ignore", invalid="ignore"):
                c = np.where(t > 0.0, u / th, 1.0)
                sn = np.where(t > 0.0, v / th, 0.0)
            R = _post_rz(R, c, sn)
        Px, Py, Pz = (p[0] + R[0] * Px + R[1] * Py + R[2] * Pz, p[1] + R[3] * Px + R[4] * Py + R[5] * Pz,
                      p[2] + R[6] * Px + R[7] * Py + R[8] * Pz)  # fmt: skip
        Ax, Ay, Az = _mv(R, Ax, Ay, Az)
    M = cg.mount
    if M is not None:
        o = cg.offset
        Px, Py, Pz = _mv(M, Px, Py, Pz)
        Px, Py, Pz = Px + o[0], Py + o[1], Pz + o[2]
        Ax, Ay, Az = _mv(M, Ax, Ay, Az)
    rho2 = Ax * Ax + Ay * Ay
    rho = np.sqrt(rho2)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.arctan2(rho, Az) / rho
    small = (Az > 0.0) & (rho2 < _SERIES_Q * Az * Az)
    if small.any():
        g[small] = _tilt_series(rho2[small] / (Az[small] * Az[small])) / Az[small]
    out = np.empty((N, 5))
    out[:, 0] = g * Ax
    out[:, 1] = g * Ay
    out[:, 2] = Px
    out[:, 3] = Py
    out[:, 4] = Pz
    return out


def batch_tip_pose(
    lengths_2d: Any, geometry: ManipulatorGeometry, *, chunk: int = 32768, check_limits: bool = False
) -> np.ndarray:
    """Vectorised eq. 4 for N configurations: (N, tube_count) lengths -> (N, 5) poses χ."""
    L = validate_lengths_batch(lengths_2d, geometry, check_limits=check_limits)
    cg = compiled(geometry)
    if L.shape[0] <= chunk:
        return _batch_chunk(L, cg)
    return np.concatenate([_batch_chunk(L[i : i + chunk], cg) for i in range(0, L.shape[0], chunk)])
