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
The per-configuration scalar formulas (``sinc_terms``, one segment's eqs. 1-2 with their derivatives, the
tilt map and its Jacobian, the unrolled two-segment χ and J) are compiled C on Python floats
(``cbha_kinematics._kernel``, built from _kernel.c by ``bash scripts/setup.sh`` / colcon build: numpy's
per-call overhead dominates at 5×6 and CPython's float arithmetic was the IK step's largest stage); the
chain of any segment count composes them in Python. ``batch_tip_pose`` states eqs. 1-4 again, vectorised
over N configurations in numpy: the independent check of the kernel (test/test_kernel.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any, NamedTuple

import numpy as np

from .geometry import TUBE_ANGLES_RAD, ManipulatorGeometry, validate_lengths, validate_lengths_batch

try:
    from . import _kernel
except ImportError as _missing:  # no fallback: the Python-float copies of these formulas are gone
    raise ImportError(
        "cbha_kinematics._kernel, the compiled kinematics and IK kernel (cbha_kinematics/_kernel.c), is "
        "not built: run `bash scripts/setup.sh` (or `colcon build --symlink-install`) in the repository; it "
        "needs a C compiler and the Python headers (docs/install.md)"
    ) from _missing

sinc_terms = _kernel.sinc_terms  # t = θ² -> (A = sin θ/θ, B = (1 − cos θ)/θ², dA/dt, dB/dt), series near 0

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


def tilt_from_z_axis(a: Any) -> np.ndarray:
    """Tilt vector (θx, θy) of a unit z axis a (the χ angles of eq. 4 as defined in this module)."""
    return np.array(tilt_of_z_axis(*(float(v) for v in a)))


def tilt_of_z_axis(ax: float, ay: float, az: float) -> tuple[float, float]:
    """``tilt_from_z_axis`` in Python floats: (θx, θy) of the unit z axis (ax, ay, az)."""
    g = _kernel.tilt_gain(ax, ay, az)
    return g * ax, g * ay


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
    cg = _compiled(geometry)
    return np.array([_eq1(lv[3 * k], lv[3 * k + 1], lv[3 * k + 2], cg.c1[k], cg.c2[k]) for k in range(cg.n)])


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
    for k, r in enumerate(_radii(geometry)):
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
    """Torsion-free R and p of eq. 2 (module docstring) from A, B (t = θ²); floats or arrays.

    R = [[r00, r01, r02], [r01, r11, r12], [−r02, −r12, r22]] is returned as the 6-tuple
    (r00, r01, r02, r11, r12, r22) (``_full`` expands it); its third column (r02, r12, r22) is the z axis.
    """
    Bu, Bv = B * u, B * v
    return (1.0 - Bu * u, -Bu * v, A * u, 1.0 - Bv * v, A * v, 1.0 - B * t), (s * Bu, s * Bv, s * A)


def _full(m: tuple[Any, ...]) -> tuple[Any, ...]:
    """Row-major 9-tuple of a 3x3 matrix given in ``_bend``'s 6-tuple form."""
    m0, m1, m2, m3, m4, m5 = m
    return (m0, m1, m2, m1, m3, m4, -m2, -m4, m5)


def _segment_rp(
    u: float, v: float, s: float, torsion_free: bool
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Eq. 2 as a row-major 9-tuple R and p (the printed twist Rz(β) appended unless ``torsion_free``)."""
    t = u * u + v * v
    A, B, _, _ = sinc_terms(t)
    R6, p = _bend(u, v, s, t, A, B)
    R = _full(R6)
    if not torsion_free:
        R = _post_rz(R, *_cos_sin_beta(u, v, t))
    return R, p


def _cos_sin_beta(u: float, v: float, t: float) -> tuple[float, float]:
    if t == 0.0:
        return 1.0, 0.0  # atan2(0, 0) = 0, as numpy/C evaluate the printed eq. 1
    th = math.sqrt(t)
    return u / th, v / th


def _post_rz(R: tuple[Any, ...], c: Any, s: Any) -> tuple[Any, ...]:
    """R·Rz(β) for a row-major 3x3 tuple."""
    return (
        R[0] * c + R[1] * s, -R[0] * s + R[1] * c, R[2],
        R[3] * c + R[4] * s, -R[3] * s + R[4] * c, R[5],
        R[6] * c + R[7] * s, -R[6] * s + R[7] * c, R[8],
    )  # fmt: skip


# ----------------------------------------------------------------------------------------------------
# eqs. 2-6: the chain, pure-Python floats
# ----------------------------------------------------------------------------------------------------
Vec3 = tuple[float, float, float]
Rows = list[list[float]]


def _mv(R: Sequence[Any], x: Any, y: Any, z: Any) -> tuple[Any, Any, Any]:
    """R·(x, y, z) for a row-major 3x3 R (floats or arrays)."""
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


_EYE: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def _radii(geometry: ManipulatorGeometry) -> tuple[float, ...]:
    """r per segment (``ManipulatorGeometry`` stores a tuple after validation)."""
    r = geometry.tube_circle_radius_m
    return r if isinstance(r, tuple) else (float(r),) * geometry.segment_count


class PoseJacobian(NamedTuple):
    """χ (eq. 4) and rows of J = dχ/dl (eqs. 5-6) at one configuration, in Python floats (the IK's input).

    ``rows[i]`` = dχ[first_row + i]/dl (one float per tube), ``first_row = 5 − len(rows)``: all five rows
    (``with_tilt=True``, the 'pose' task) or only the position rows d(x, y, z)/dl (``with_tilt=False``).
    A tuple (χ, rows): the plain tuple ``_kernel.two_segment`` returns has the same fields.
    """

    chi: tuple[float, float, float, float, float]  # [θx, θy, x, y, z] (rad, rad, m, m, m)
    rows: Rows

    @property
    def first_row(self) -> int:
        """Index in χ of the coordinate of ``rows[0]`` (0: full Jacobian, 2: position rows)."""
        return 5 - len(self.rows)


class _Compiled:
    """Per-geometry constants for the float fast path (cached on the geometry object)."""

    __slots__ = ("c1", "c2", "kernel", "mount", "n", "offset", "pose_jacobian", "torsion_free")

    def __init__(self, g: ManipulatorGeometry) -> None:
        self.n = g.segment_count
        self.c1 = tuple(1.0 / (3.0 * r) for r in _radii(g))
        self.c2 = tuple(1.0 / (_SQRT3 * r) for r in _radii(g))
        self.torsion_free = g.torsion_free
        self.mount = tuple(g.mount_rotation.ravel().tolist()) if g.has_mount else None
        self.offset = g.mount_offset_m
        # two torsion-free segments (the CBHA): the unrolled C kernel and its constants; else the chain
        two = self.n == 2 and self.torsion_free
        self.kernel = _kernel.geometry_constants(self.c1, self.c2, self.mount, self.offset) if two else None
        self.pose_jacobian = _two_segment_kernel if two else _pose_jacobian_chain


def _compiled(geometry: ManipulatorGeometry) -> _Compiled:
    """Cached per-geometry constants."""
    c = geometry.__dict__.get("_compiled")
    if c is None:
        c = _Compiled(geometry)
        object.__setattr__(geometry, "_compiled", c)
    return c


def _rotate_to_world(cg: _Compiled, d: Sequence[Any]) -> tuple[Any, ...]:
    """M·d: a base-frame direction (or derivative) vector in the world frame, M = Ry(mount_pitch_rad) of
    eq. 3's H_1b^w (floats or arrays). The one place the mount rotation is applied."""
    M = cg.mount
    return tuple(d) if M is None else _mv(M, *d)


def _to_world(cg: _Compiled, p: Sequence[Any], a: Sequence[Any]) -> tuple[tuple[Any, ...], tuple[Any, ...]]:
    """Tip position p and z axis a, base frame -> world frame: (M·p + o, M·a), o = mount_offset_m."""
    o = cg.offset
    px, py, pz = _rotate_to_world(cg, p)
    return (px + o[0], py + o[1], pz + o[2]), _rotate_to_world(cg, a)


def _rows_to_world(cg: _Compiled, rows: Rows) -> Rows:
    """The three Jacobian rows dX/dl of a base-frame vector X, rotated into the world frame (M·dX/dl)."""
    if cg.mount is None:
        return rows
    cols = [_rotate_to_world(cg, c) for c in zip(*rows, strict=True)]
    return [list(r) for r in zip(*cols, strict=True)]


def _segment_with_derivs(
    lengths: Sequence[float], c1: float, c2: float, torsion_free: bool
) -> tuple[tuple[float, ...], ...]:
    """R, p and dR/du, dR/dv, dp/du, dp/dv, dp/ds of one segment, R as row-major 9-tuples (general chain)."""
    l1, l2, l3 = lengths
    u, v, _ = _eq1(l1, l2, l3, c1, c2)
    t = u * u + v * v
    terms, dR = _kernel.segment_terms(l1, l2, l3, c1, c2)
    R, Ru, Rv = _full(terms[0:6]), _full(dR[0:6]), _full(dR[6:12])
    p, pu, pv, ps = terms[6:9], terms[9:12], terms[12:15], terms[15:18]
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


def _chain(
    cg: _Compiled, l: Sequence[float], jacobian: bool  # noqa: E741
) -> tuple[tuple[float, ...], tuple[float, ...], Rows, Rows]:
    """Eq. 3 for any segment count: tip position p and z axis a (world frame) and, with ``jacobian``, the
    rows dp/dl, da/dl (world frame) by the recursion P_k = p_k + R_k·P_{k+1}, A_k = R_k·A_{k+1}."""
    n = cg.n
    segs: list[tuple[tuple[float, ...], ...]] = []
    for k in range(n):
        if jacobian:
            segs.append(_segment_with_derivs(l[3 * k : 3 * k + 3], cg.c1[k], cg.c2[k], cg.torsion_free))
        else:
            u, v, s = _eq1(l[3 * k], l[3 * k + 1], l[3 * k + 2], cg.c1[k], cg.c2[k])
            segs.append(_segment_rp(u, v, s, cg.torsion_free))
    # backward: P_k = p_k + R_k P_{k+1}, A_k = R_k A_{k+1}
    Px = Py = Pz = 0.0
    Ax, Ay, Az = 0.0, 0.0, 1.0
    after: list[tuple[float, ...]] = [()] * n
    for k in range(n - 1, -1, -1):
        R, p = segs[k][0], segs[k][1]
        after[k] = (Px, Py, Pz, Ax, Ay, Az)
        Px, Py, Pz = (p[0] + R[0] * Px + R[1] * Py + R[2] * Pz, p[1] + R[3] * Px + R[4] * Py + R[5] * Pz,
                      p[2] + R[6] * Px + R[7] * Py + R[8] * Pz)  # fmt: skip
        Ax, Ay, Az = _mv(R, Ax, Ay, Az)
    tip, axis = _to_world(cg, (Px, Py, Pz), (Ax, Ay, Az))
    if not jacobian:
        return tip, axis, [], []
    Jp: Rows = [[], [], []]
    Ja: Rows = [[], [], []]
    Q = _EYE
    third = 1.0 / 3.0
    for k in range(n):
        R, _, Ru, Rv, pu, pv, ps = segs[k]
        bx, by, bz, cx, cy, cz = after[k]
        # derivative vectors in segment k's base frame, then rotated into the arm's base frame by Q
        gpu = _mv(Q, *_add(pu, _mv(Ru, bx, by, bz)))
        gpv = _mv(Q, *_add(pv, _mv(Rv, bx, by, bz)))
        gps = _mv(Q, *ps)
        gau, gav = _mv(Q, *_mv(Ru, cx, cy, cz)), _mv(Q, *_mv(Rv, cx, cy, cz))
        c1, c2 = cg.c1[k], cg.c2[k]
        for i in range(3):  # dq/dl of eq. 1: ∂θx/∂l = c1·(−2, 1, 1), ∂θy/∂l = c2·(0, −1, 1), ∂s/∂l = 1/3
            du, dv, ds = gpu[i] * c1, gpv[i] * c2, gps[i] * third
            Jp[i] += (ds - 2.0 * du, du - dv + ds, du + dv + ds)
            du, dv = gau[i] * c1, gav[i] * c2
            Ja[i] += (-2.0 * du, du - dv, du + dv)
        if k + 1 < n:
            Q = _mm(Q, R)
    return tip, axis, _rows_to_world(cg, Jp), _rows_to_world(cg, Ja)


def _add(a: Sequence[float], b: Sequence[float]) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _pose_jacobian_chain(cg: _Compiled, l: Sequence[float], with_tilt: bool) -> PoseJacobian:  # noqa: E741
    """χ and J from the general chain (any segment count, either torsion model)."""
    p, a, Jp, Ja = _chain(cg, l, True)
    if not with_tilt:
        g = _kernel.tilt_gain(*a)
        return PoseJacobian((g * a[0], g * a[1], p[0], p[1], p[2]), Jp)
    tx, ty, T0, T1 = _kernel.tilt_jacobian(*a)
    X, Y, Z = Ja
    J0 = [T0[0] * x + T0[1] * y + T0[2] * z for x, y, z in zip(X, Y, Z, strict=True)]
    J1 = [T1[0] * x + T1[1] * y + T1[2] * z for x, y, z in zip(X, Y, Z, strict=True)]
    return PoseJacobian((tx, ty, p[0], p[1], p[2]), [J0, J1, *Jp])


def _two_segment_kernel(cg: _Compiled, l: Sequence[float], with_tilt: bool) -> PoseJacobian:  # noqa: E741
    """χ and J of two torsion-free segments, unrolled in C (``_kernel.two_segment``; tested equal to
    ``_chain``'s formulas and to central differences of ``batch_tip_pose``).

    Stages: eq. 2 per segment (``_kernel.segment_terms``) -> eq. 3, tip p = p1 + R1·p2, axis a = R1·a2, and
    their derivatives in each segment's q = (θx, θy, s), pre-scaled by dq/dl of eq. 1 -> world frame
    (M·p + o, M·a, as ``_to_world``) -> tube columns (∂s − 2∂θx, ∂θx − ∂θy + ∂s, ∂θx + ∂θy + ∂s) -> tilt rows
    (``_kernel.tilt_jacobian``, applied to the derivative vectors before the tube columns).
    """
    assert cg.kernel is not None  # _Compiled picks this function only for such a geometry
    return PoseJacobian(*_kernel.two_segment(cg.kernel, l, with_tilt))


def pose_jacobian(
    lengths: Sequence[float], geometry: ManipulatorGeometry, with_tilt: bool = True
) -> PoseJacobian:
    """χ and J = dχ/dl (eqs. 4-6) as a ``PoseJacobian`` of Python floats: the IK's hot path.

    ``lengths``: tube lengths [m] already checked (``validate_lengths``), e.g. a list of floats.
    ``with_tilt=False`` skips the tilt rows (the 'position' task needs only d(x, y, z)/dl).
    """
    cg = _compiled(geometry)
    return cg.pose_jacobian(cg, lengths, with_tilt)


def pose_jacobian_function(
    geometry: ManipulatorGeometry,
) -> Callable[[Sequence[float], bool], tuple[tuple[float, ...], Rows]]:
    """``pose_jacobian`` bound to one geometry, f(lengths, with_tilt) -> (χ, rows), for loops that call it at
    a high rate (the IK step): no per-call lookup of the geometry's constants; for two torsion-free segments
    the kernel itself (a plain tuple of a ``PoseJacobian``'s fields), else a ``PoseJacobian``."""
    cg = _compiled(geometry)
    if cg.kernel is not None:
        return partial(_kernel.two_segment, cg.kernel)
    return partial(cg.pose_jacobian, cg)


# ----------------------------------------------------------------------------------------------------
# public per-configuration API
# ----------------------------------------------------------------------------------------------------
def _as_floats(lengths: Any, geometry: ManipulatorGeometry, check_limits: bool) -> list[float]:
    return validate_lengths(lengths, geometry, check_limits=check_limits).tolist()


def segment_transforms(lengths: Any, geometry: ManipulatorGeometry, *, check_limits: bool = False
                       ) -> list[np.ndarray]:
    """Eq. 2 per segment: H_k (4, 4), the end of segment k in the frame of the end of segment k - 1 (the arm
    base for k = 1), with the geometry's torsion model (the TF frames cbha_segment_k)."""
    l = _as_floats(lengths, geometry, check_limits)  # noqa: E741
    cg = _compiled(geometry)
    out = []
    for k in range(cg.n):
        u, v, s = _eq1(l[3 * k], l[3 * k + 1], l[3 * k + 2], cg.c1[k], cg.c2[k])
        out.append(segment_transform(u, v, s, torsion_free=cg.torsion_free))
    return out


def chain_frames(lengths: Sequence[float], geometry: ManipulatorGeometry
                 ) -> tuple[list[tuple[tuple[float, ...], tuple[float, ...]]], tuple[float, ...], Vec3]:
    """``segment_transforms`` and ``tip_transform`` in Python floats, for validated lengths (no checks).

    Returns ([(R_k, p_k) per segment], R_tip, p_tip): R a row-major 9-tuple, p a 3-tuple; segment k in the
    frame of the end of segment k − 1 (eq. 2), the tip in the world frame (eq. 3, the base transform
    included): the same numbers as the (4, 4) arrays (test_kinematics holds them equal), without numpy's
    per-call cost (fk_node, once per measurement). Two torsion-free segments: ``_kernel.two_segment_frames``.
    """
    cg = _compiled(geometry)
    if cg.kernel is not None:
        return _kernel.two_segment_frames(cg.kernel, lengths)
    return _chain_frames(cg, lengths)


def _chain_frames(cg: _Compiled, lengths: Sequence[float]
                  ) -> tuple[list[tuple[tuple[float, ...], tuple[float, ...]]], tuple[float, ...], Vec3]:
    """``chain_frames`` for any segment count and torsion model, composed in Python."""
    Q = cg.mount if cg.mount is not None else _EYE
    P: Vec3 = (float(cg.offset[0]), float(cg.offset[1]), float(cg.offset[2]))
    segments = []
    for k in range(cg.n):
        u, v, s = _eq1(lengths[3 * k], lengths[3 * k + 1], lengths[3 * k + 2], cg.c1[k], cg.c2[k])
        R, p = _segment_rp(u, v, s, cg.torsion_free)
        segments.append((R, p))
        P = _add(P, _mv(Q, *p))
        Q = _mm(Q, R)
    return segments, Q, P


def tip_transform(lengths: Any, geometry: ManipulatorGeometry, *, check_limits: bool = False) -> np.ndarray:
    """Eq. 3: H_2h^w (4, 4), the tip frame in the world frame (base transform included)."""
    H = geometry.base_transform
    for segment in segment_transforms(lengths, geometry, check_limits=check_limits):
        H = H @ segment
    return H


def tip_pose(lengths: Any, geometry: ManipulatorGeometry, *, check_limits: bool = False) -> np.ndarray:
    """Eq. 4: χ = [θx, θy, x, y, z] (rad, rad, m, m, m); tilt as defined in the module docstring."""
    l = _as_floats(lengths, geometry, check_limits)  # noqa: E741
    cg = _compiled(geometry)
    if cg.kernel is not None:
        return np.array(_kernel.two_segment_pose(cg.kernel, l))
    (px, py, pz), (ax, ay, az), _, _ = _chain(cg, l, False)
    g = _kernel.tilt_gain(ax, ay, az)
    return np.array([g * ax, g * ay, px, py, pz])


def pose_and_jacobian(
    lengths: Any, geometry: ManipulatorGeometry, *, check_limits: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """χ (5,) and the analytic Jacobian J = dχ/dl (5, tube_count) of eqs. 5-6, exact at the straight pose."""
    pj = pose_jacobian(_as_floats(lengths, geometry, check_limits), geometry)
    return np.array(pj.chi), np.array(pj.rows)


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
    return _tube_points(geometry, *_arc_frames(lengths, geometry, points_per_segment))


def backbone_and_tube_points(
    lengths: Any, geometry: ManipulatorGeometry, points_per_segment: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """(``backbone_points``, ``tube_points``) from one ``_arc_frames`` (fk_node's markers need both)."""
    rot, pos = _arc_frames(lengths, geometry, points_per_segment)
    return pos, _tube_points(geometry, rot, pos)


def _tube_points(geometry: ManipulatorGeometry, rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Tube centre lines from the backbone frames of ``_arc_frames`` (``tube_points``)."""
    out = np.empty((geometry.tube_count, pos.shape[1], 3))
    for k, r in enumerate(_radii(geometry)):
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
    """Eqs. 1-4 vectorised over the rows of L (the recursion of ``_chain`` on arrays)."""
    N = L.shape[0]
    Px: Any = np.zeros(N)
    Py: Any = np.zeros(N)
    Pz: Any = np.zeros(N)
    Ax: Any = np.zeros(N)
    Ay: Any = np.zeros(N)
    Az: Any = np.ones(N)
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
        R6, p = _bend(u, v, s, t, A, B)
        R = _full(R6)
        if not cg.torsion_free:
            th = np.sqrt(t)
            with np.errstate(divide="ignore", invalid="ignore"):
                c = np.where(t > 0.0, u / th, 1.0)
                sn = np.where(t > 0.0, v / th, 0.0)
            R = _post_rz(R, c, sn)
        Px, Py, Pz = (p[0] + R[0] * Px + R[1] * Py + R[2] * Pz, p[1] + R[3] * Px + R[4] * Py + R[5] * Pz,
                      p[2] + R[6] * Px + R[7] * Py + R[8] * Pz)  # fmt: skip
        Ax, Ay, Az = _mv(R, Ax, Ay, Az)
    (Px, Py, Pz), (Ax, Ay, Az) = _to_world(cg, (Px, Py, Pz), (Ax, Ay, Az))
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
    cg = _compiled(geometry)
    if L.shape[0] <= chunk:
        return _batch_chunk(L, cg)
    return np.concatenate([_batch_chunk(L[i : i + chunk], cg) for i in range(0, L.shape[0], chunk)])
