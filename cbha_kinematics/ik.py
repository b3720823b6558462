"""Resolved-rate inverse kinematics (paper eq. 7) made fit for a real controller, and a point IK.

One step (``ResolvedRateIK.step``), with J = dχ/dl (eqs. 5-6) evaluated at the measured lengths:

    v    = ẋ_d + K·(x_d − x)                                   task velocity (eq. 7's bracket, eq. 9 gains)
    l̇0   = k_ns·(l_home − l)                                   centring motion (position task only)
    l̇    = l̇0 + W⁻¹Jᵀ (J W⁻¹ Jᵀ + λ²I)⁻¹ (v − J·l̇0)          eq. 7 + damping + null-space term

* W (eq. 8) = the configured joint weights times the Chan & Dubey (1995) weighted-least-norm factors
  1 + g·|∂H/∂x_i| (only while tube i moves toward a limit; H = Σ 1/(4x(1−x)), x = normalised length);
* λ (damped least squares, Nakamura/Maciejewski): λ² = (1 − (σ_min/ε)²)·λ_max² when the smallest
  singular value σ_min of J·W^(−1/2) drops below ε, else 0;
* the task: 'pose' is the paper's 5-DOF χ = [θx, θy, x, y, z]; 'position' (default) tracks (x, y, z)
  only and spends the 3 redundant DOF on the centring motion l̇0 (limit avoidance);
* rate limit: if any |l̇_i| exceeds max_tube_rate the whole l̇ is scaled (keeps the Cartesian direction);
* hard limits: tubes that would leave [min + margin, max − margin] are fixed on the bound and the task
  is re-solved with the others (active set); the result is finally clipped, so nothing outside the
  limits is ever commanded.

The code is these bullets as stages, one function each (FK + J -> ``task_velocity`` -> ``limit_weights`` ->
``damping`` -> ``damped_solve`` -> ``rate_scaling`` -> ``active_set`` -> ``step_status``), on one
(χ, J) of ``kinematics.pose_jacobian_function``; ``ik_reference.reference_step`` states the same step in
numpy and the tests hold the two equal. The stages work on Python floats (numpy call overhead dominates at
3×6 and 5×6). The float arithmetic of the hot stages is compiled C (``cbha_kinematics._kernel``, _kernel.c):
FK + J of two segments, ``limit_weights`` (W⁻¹, l̇0, r and A = J W⁻¹ Jᵀ in one pass), the 5-DOF task's 5×5
eigenvalues (``eigvals5``, cyclic Jacobi) and damped solve (``damped_solve5``, Cholesky); the 3-row task's
3×3 algebra is closed form in Python (``_eig_sym3``, ``_solve_sym3``); the active set's m×m algebra over the
free tubes uses numpy and LAPACK (dsyev, dposv).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from functools import cache
from operator import gt
from typing import Any, NamedTuple

import numpy as np

from .geometry import ManipulatorGeometry, tube_label, validate_lengths
from .kinematics import Rows, lengths_from_arc, pose_jacobian, pose_jacobian_function

# after .kinematics, whose import of the kernel names the fix when it is not built
from ._kernel import damped_solve5, eigvals5  # isort: skip
from ._kernel import limit_weights as _limit_weights  # isort: skip
from .parameters import defaults
from .status import IKStatusCode

TASKS = ("position", "pose")
_SHAPE5 = (5,)


_IK_DEFAULTS = defaults("ik_node", "ik")  # schema/ik_node.yaml: the one home of these defaults


@dataclass(frozen=True)
class IKConfig:
    """Parameters of the resolved-rate IK (config/cbha.yaml, section ik_node, subtree ik)."""

    task: str = _IK_DEFAULTS["task"]
    joint_weights: tuple[float, ...] | float = _IK_DEFAULTS["joint_weights"]
    gains: tuple[float, float, float, float, float] = _IK_DEFAULTS["gains"]
    singular_value_threshold: float = _IK_DEFAULTS["singular_value_threshold"]
    damping_max: float = _IK_DEFAULTS["damping_max"]
    max_tube_rate_m_s: float = _IK_DEFAULTS["max_tube_rate_m_s"]
    limit_margin_m: float = _IK_DEFAULTS["limit_margin_m"]
    joint_limit_avoidance: bool = _IK_DEFAULTS["joint_limit_avoidance"]
    limit_direction_test: bool = _IK_DEFAULTS["limit_direction_test"]
    limit_avoidance_gain: float = _IK_DEFAULTS["limit_avoidance_gain"]
    nullspace_gain: float = _IK_DEFAULTS["nullspace_gain"]
    unreachable_error_m: float = _IK_DEFAULTS["unreachable_error_m"]
    rate_hz: float = _IK_DEFAULTS["rate_hz"]

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"ik.task must be one of {TASKS}, got {self.task!r}")
        w = self.joint_weights
        w = (float(w),) if isinstance(w, (int, float)) else tuple(float(x) for x in w)
        if not w or any(not math.isfinite(x) or x <= 0.0 for x in w):
            raise ValueError(f"ik.joint_weights must be finite and > 0, got {self.joint_weights!r}")
        object.__setattr__(self, "joint_weights", w)
        k = tuple(float(x) for x in self.gains)
        if len(k) != 5 or any(not math.isfinite(x) or x < 0.0 for x in k):
            raise ValueError(
                f"ik.gains: expected 5 finite values >= 0 (order θx, θy, x, y, z), got {self.gains!r}"
            )
        object.__setattr__(self, "gains", k)
        for name in ("singular_value_threshold", "max_tube_rate_m_s", "rate_hz"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v <= 0.0:
                raise ValueError(f"ik.{name} must be a finite number > 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        for name in ("damping_max", "limit_margin_m", "limit_avoidance_gain", "nullspace_gain",
                     "unreachable_error_m"):  # fmt: skip
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0.0:
                raise ValueError(f"ik.{name} must be a finite number >= 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "joint_limit_avoidance", bool(self.joint_limit_avoidance))
        object.__setattr__(self, "limit_direction_test", bool(self.limit_direction_test))

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> IKConfig:
        """From the ``ik.*`` parameters with the prefix removed (config.subtree(p, 'ik'))."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(params) - known)
        if unknown:
            raise ValueError(
                f"unknown ik parameter(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})"
            )
        kwargs: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
        return cls(**kwargs)

    @classmethod
    def default(cls, *paths: str) -> IKConfig:
        """The ik_node's ``ik`` parameters from config/cbha.yaml (or the given params files)."""
        from .config import load_parameters, subtree

        return cls.from_parameters(subtree(load_parameters("ik_node", *paths), "ik"))

    @classmethod
    def preset(cls, name: str) -> IKConfig:
        """config/cbha.yaml overlaid by config/<name>.yaml, e.g. preset('paper_gains')."""
        from .config import default_config_path, preset_path

        return cls.default(str(default_config_path()), str(preset_path(name)))

    def weights_for(self, tube_count: int) -> tuple[float, ...]:
        """Joint weights expanded to ``tube_count`` (a single value applies to every tube)."""
        w = self.joint_weights
        assert isinstance(w, tuple)  # normalised by __post_init__
        if len(w) == 1:
            return w * tube_count
        if len(w) != tube_count:
            raise ValueError(f"ik.joint_weights: expected 1 or {tube_count} values, got {len(w)}")
        return w


@dataclass(slots=True)
class IKStep:
    """Result of one resolved-rate cycle (docs/architecture.md)."""

    lengths: np.ndarray  # commanded tube lengths [m], inside the limits
    rates: np.ndarray  # commanded tube rates [m/s] (after rate limit and clamping)
    task_error: np.ndarray  # x_d − χ (5,), before the step
    position_error_m: float  # |x_d − x| of the position part, before the step
    condition_number: float  # σ_max/σ_min of the task Jacobian J·W^(−1/2)
    manipulability: float  # √det(J W⁻¹ Jᵀ) of the task Jacobian
    damping: float  # λ used
    at_lower: np.ndarray  # (n,) bool: commanded length on the lower bound
    at_upper: np.ndarray  # (n,) bool
    rate_scale: float  # ≤ 1: the factor applied to the whole step by the rate limit
    code: IKStatusCode
    message: str


def _eig_sym3(a: float, b: float, c: float, d: float, e: float, f: float) -> tuple[float, float, float]:
    """Largest, smallest eigenvalue and determinant of [[a, b, c], [b, d, e], [c, e, f]] (Smith 1961)."""
    p1 = b * b + c * c + e * e
    q = (a + d + f) / 3.0
    aq, dq, fq = a - q, d - q, f - q
    p2 = aq * aq + dq * dq + fq * fq + 2.0 * p1
    det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    if p2 <= 1e-300:
        return q, q, det
    p = math.sqrt(p2 / 6.0)
    ip = 1.0 / p
    A, D, F, Bb, C, E = aq * ip, dq * ip, fq * ip, b * ip, c * ip, e * ip
    r = 0.5 * (A * (D * F - E * E) - Bb * (Bb * F - E * C) + C * (Bb * E - D * C))
    r = -1.0 if r < -1.0 else (1.0 if r > 1.0 else r)
    phi = math.acos(r) / 3.0
    lmax = q + 2.0 * p * math.cos(phi)
    lmin = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    lmid = 3.0 * q - lmax - lmin
    if lmid > 0.0 and lmax > 0.0:
        lmin = det / (lmax * lmid)  # more accurate than the trig form when ill-conditioned
    return lmax, lmin, det


def _solve_sym3(a, b, c, d, e, f, r0, r1, r2) -> tuple[float, float, float]:
    """[[a, b, c], [b, d, e], [c, e, f]]⁻¹ · r by cofactors (matrix symmetric positive definite)."""
    A00 = d * f - e * e
    A01 = c * e - b * f
    A02 = b * e - c * d
    A11 = a * f - c * c
    A12 = b * c - a * e
    A22 = a * d - b * b
    det = a * A00 + b * A01 + c * A02
    if det == 0.0:  # only with damping_max = 0 and a rank-deficient active set: no motion
        return 0.0, 0.0, 0.0
    idet = 1.0 / det
    return ((A00 * r0 + A01 * r1 + A02 * r2) * idet, (A01 * r0 + A11 * r1 + A12 * r2) * idet,
            (A02 * r0 + A12 * r1 + A22 * r2) * idet)  # fmt: skip


def _as_list(x: Any, size: int, name: str, allow_nan: tuple[int, ...] = ()) -> list[float]:
    if isinstance(x, np.ndarray):
        vals = x.tolist() if x.ndim == 1 else None
    else:
        try:
            vals = [float(v) for v in x]
        except (TypeError, ValueError):
            vals = None
    if vals is None or len(vals) != size:
        raise ValueError(f"{name}: expected {size} numbers, got {x!r}")
    for i, v in enumerate(vals):
        if not math.isfinite(v):
            if i in allow_nan and v != v:
                vals[i] = math.nan
                continue
            raise ValueError(f"{name}[{i}] is not finite ({v})")
    return vals


# ----------------------------------------------------------------------------------------------------
# the stages of one step, pure functions chained by ``ResolvedRateIK.step`` (docs/architecture.md)
# ----------------------------------------------------------------------------------------------------
# Hot path: per-tube sequences all have the solver's tube count (``step`` checks the inputs), so their zips
# go without strict=True (B905), which costs ~0.15 µs per zip in CPython 3.11.
@dataclass(slots=True)
class WeightedGram:
    """A = J W⁻¹ Jᵀ (m, m) and J W⁻¹ (m, f) of m task rows over f tubes in numpy (``weighted_gram``; the
    active set)."""

    A: np.ndarray
    JW: np.ndarray


Gram = tuple[float, ...] | WeightedGram
# A = J W⁻¹ Jᵀ: its upper triangle, row-major, as Python floats: for 3 task rows the 6-tuple
# (a, b, c, d, e, f) of [[a, b, c], [b, d, e], [c, e, f]], for 5 the 15-tuple (A00, A01, …, A04, A11, …,
# A44) (both ``limit_weights``); over the active set's free tubes a ``WeightedGram``


class LimitTerms(NamedTuple):
    """Per-solver constants of stage 2 (``limit_weights``): [m], [1/m], [1/weight], gains, home lengths (a
    tuple: the kernel reads its fields in this order)."""

    lower: tuple[float, ...]  # l_min per tube
    inv_range: tuple[float, ...]  # 1/(l_max − l_min)
    inv_weights: tuple[float, ...]  # 1/w (eq. 8's configured joint weights)
    gain: float  # Chan & Dubey gain g (0 = no limit avoidance)
    centring_gain: float  # k_ns (0 = no centring motion: the 'pose' task)
    home: tuple[float, ...]  # l_home
    zeros: tuple[float, ...]  # the "previous gradient" of a first call


def task_velocity(
    chi: Sequence[float], rows: Rows, x_desired: Sequence[float], xdot_desired: Sequence[float],
    gains: Sequence[float],
) -> tuple[list[float], list[float]]:
    """Stage 1: task error e = x_d − χ (5,) and task velocity v = ẋ_d + K·e (eq. 7's bracket, K = eq. 9)
    over the task coordinates χ[first:], first = 5 − len(rows) (2 for the 'position' task).

    The tilt entries of e are reported as 0 where x_d has NaN tilt (only the position task allows it)."""
    err = [x_desired[0] - chi[0], x_desired[1] - chi[1], x_desired[2] - chi[2], x_desired[3] - chi[3],
           x_desired[4] - chi[4]]  # fmt: skip
    if err[0] != err[0] or err[1] != err[1]:
        err[0] = err[0] if err[0] == err[0] else 0.0
        err[1] = err[1] if err[1] == err[1] else 0.0
    if len(rows) == 3:
        return err, [xdot_desired[2] + gains[2] * err[2], xdot_desired[3] + gains[3] * err[3],
                     xdot_desired[4] + gains[4] * err[4]]  # fmt: skip
    return err, [xdot_desired[0] + gains[0] * err[0], xdot_desired[1] + gains[1] * err[1],
                 xdot_desired[2] + gains[2] * err[2], xdot_desired[3] + gains[3] * err[3],
                 xdot_desired[4] + gains[4] * err[4]]  # fmt: skip


def limit_weights(
    rows: Rows, v: Sequence[float], lengths: Sequence[float], limits: LimitTerms,
    previous_gradient: Sequence[float] | None,
) -> tuple[list[float], list[float], list[float], list[float], Gram]:
    """Stage 2, one pass over the tubes: W⁻¹ of eq. 7 (eq. 8's joint weights w × Chan & Dubey (1995)
    factors), the null-space centring motion l̇0, and the terms A, r that stages 3-4 solve with:

        x_i = (l_i − l_min,i)/(l_max,i − l_min,i),   H = Σ 1/(4x(1 − x)),   |∂H/∂x_i| = |2x − 1|/(4x²(1 − x)²)
        W⁻¹_ii = 1/(w_i·(1 + g·|∂H/∂x_i|))   on every step (``limit_direction_test`` false, the default), or
                                             with the test only while |∂H/∂x_i| grows (moving toward a
                                             limit), else 1/w_i
        l̇0 = k_ns·(l_home − l),   r = v − J·l̇0,   A = J W⁻¹ Jᵀ

    (x clipped to [1e-6, 1 − 1e-6]; without a previous gradient every factor applies; g = 0 without limit
    avoidance). The direction test switched the factors on and off on alternate cycles on the circle (the
    step it weights moves away, the next one, unweighted, back): a period-2 chatter of the tube commands in
    the null space, rms second difference 0.21 mm per cycle, 0.002 mm without it (bench/bench_servo_stop.py).
    Compiled (``_kernel.limit_weights``: one pass over the tubes, then r and A; A of 3 task rows as 6 floats,
    of 5 as 15). Returns (W⁻¹ diagonal, |∂H/∂x| for the next call, l̇0, r, A).
    """
    return _limit_weights(rows, v, lengths, limits, previous_gradient)


@cache
def _lapack() -> Any:
    """scipy.linalg.lapack (dsyev, dposv of the m×m algebra), imported on first use, not with this module:
    importing scipy.linalg costs node start-up seconds on a busy host, and only the active set needs it."""
    from scipy.linalg import lapack

    return lapack


def weighted_gram(rows: Rows, winv: Sequence[float], free: Sequence[int] | None = None) -> WeightedGram:
    """A = J_f W⁻¹ J_fᵀ (m, m) over the free tubes f (all when None): the matrix eq. 7 inverts; and J_f W⁻¹,
    whose transpose maps its solution y to the rates W⁻¹J_fᵀy (``damped_solve``)."""
    J = np.array(rows)
    if free is not None:
        J, winv = J[:, free], [winv[i] for i in free]
    JW = J * winv
    return WeightedGram(JW @ J.T, JW)


def damping(A: Gram, threshold: float, damping_max: float) -> tuple[float, float, float, float]:
    """Stage 3: spectrum of A = J W⁻¹ Jᵀ (λ = σ² of J·W^(−1/2)) and λ² of the damped least squares
    (Nakamura & Hanafusa 1986, Maciejewski & Klein 1988):

        λ² = (1 − (σ_min/ε)²)·λ_max²   if σ_min < ε,   else 0      (σ_min² = λ_min(A), ε = threshold)

    A singular A (λ_min ≤ 1e-300) that gets no damping (λ_max = 0) gets λ² = 1e-18: a finite solve.
    3x3 in closed form (``_eig_sym3``), the 15 floats of a 5x5 by cyclic Jacobi to machine precision
    (``_kernel.eigvals5``), a ``WeightedGram`` by LAPACK dsyev. Returns (λ², λ_max(A), λ_min(A), det A).
    """
    if isinstance(A, WeightedGram):
        ev = _lapack().dsyev(A.A, compute_v=0)[0].tolist()
        lmax, lmin, det = ev[-1], ev[0], math.prod(ev)
    elif len(A) == 6:
        a, b, c, d, e, f = A
        lmax, lmin, det = _eig_sym3(a, b, c, d, e, f)
    else:
        ev = eigvals5(A)
        lmax, lmin, det = ev[-1], ev[0], math.prod(ev)
    eps2 = threshold * threshold
    if lmin >= eps2:
        return 0.0, lmax, lmin, det
    lam2 = (1.0 - (lmin if lmin > 0.0 else 0.0) / eps2) * damping_max * damping_max
    if lam2 == 0.0 and lmin <= 1e-300:
        lam2 = 1e-18
    return lam2, lmax, lmin, det


def damped_solve(
    A: Gram, lam2: float, rows: Rows, winv: Sequence[float], l0: Sequence[float], r: Sequence[float]
) -> list[float]:
    """Stage 4, eq. 7 with damping and the null-space term:

        l̇ = l̇0 + W⁻¹Jᵀ y,   y = (J W⁻¹ Jᵀ + λ²I)⁻¹ r

    (y = 0, no task motion, if A + λ²I is singular: damping_max = 0 and a rank-deficient free set). 3x3 by
    cofactors (``_solve_sym3``), the 15 floats of a 5x5 by Cholesky, compiled with the rates
    (``_kernel.damped_solve5``), a ``WeightedGram`` by LAPACK dposv."""
    if isinstance(A, WeightedGram):
        M = A.A if lam2 == 0.0 else A.A + lam2 * np.eye(len(r))
        _, y, info = _lapack().dposv(M, r)
        if info != 0:
            return list(l0)
        return [q + x for q, x in zip(l0, (y @ A.JW).tolist())]  # noqa: B905  (W⁻¹Jᵀy = (J W⁻¹)ᵀ y)
    if len(A) == 6:
        a, b, c, d, e, f = A
        y0, y1, y2 = _solve_sym3(a + lam2, b, c, d + lam2, e, f + lam2, r[0], r[1], r[2])
        J0, J1, J2 = rows
        return [q + w * (j0 * y0 + j1 * y1 + j2 * y2)
                for q, w, j0, j1, j2 in zip(l0, winv, J0, J1, J2)]  # noqa: B905  # fmt: skip
    return damped_solve5(A, lam2, rows, winv, l0, r)


def rate_scaling(
    lengths: Sequence[float], rates: Sequence[float], dt: float, max_rate: float, lo: Sequence[float],
    hi: Sequence[float],
) -> tuple[float, list[float], bool]:
    """Stage 5: the whole step is scaled so that the fastest tube moves at most at the rate limit:

        s = min(1, l̇_max / max_i |l̇_i|),   l_next = l + s·l̇·dt

    (same direction in tube space, so the same Cartesian direction to first order). Returns
    (s, l_next, whether l_next leaves [lo, hi] for some tube: then the active set decides)."""
    peak = 0.0
    new = []
    leaves = False
    for li, r, a, b in zip(lengths, rates, lo, hi):  # noqa: B905  (one pass, assuming s = 1)
        x = li + r * dt
        new.append(x)
        if x < a or x > b:
            leaves = True
        if r > peak:
            peak = r
        elif -r > peak:
            peak = -r
    if peak <= max_rate:
        return 1.0, new, leaves
    s = max_rate / peak
    k = s * dt
    new = [li + r * k for li, r in zip(lengths, rates)]  # noqa: B905
    return s, new, any(map(gt, lo, new)) or any(map(gt, new, hi))


def active_set(
    rows: Rows, winv: Sequence[float], l0: Sequence[float], r: Sequence[float], lengths: Sequence[float],
    rates: Sequence[float], dt: float, lo: Sequence[float], hi: Sequence[float], max_rate: float,
    threshold: float, damping_max: float,
) -> tuple[float, list[float], list[float]]:
    """Stage 6, hard limits: fix tubes that would leave [lo, hi] on their bound, re-solve with the others.

    Repeated until no free tube leaves (at most n rounds): a violator i gets l̇_i = (bound − l_i)/dt (within
    ±l̇_max) and leaves the free set f; the free tubes solve J_f l̇_f = r − Σ_fixed J_i·(l̇_i − l̇0_i) by
    stages 3-4 over f. Returns (s, l + s·l̇·dt, l̇) of the final rates (``rate_scaling``).
    """
    n = len(rates)
    free = list(range(n))
    rates = list(rates)
    for _ in range(n):
        s, new, _leaves = rate_scaling(lengths, rates, dt, max_rate, lo, hi)
        violators = [i for i in free if not lo[i] <= new[i] <= hi[i]]
        if not violators:
            break
        for i in violators:
            bound = hi[i] if new[i] > hi[i] else lo[i]
            rate = (bound - lengths[i]) / dt
            rates[i] = max_rate if rate > max_rate else (-max_rate if rate < -max_rate else rate)
            free.remove(i)
        if not free:
            break
        fixed = [i for i in range(n) if i not in free]
        rf = [ri - sum(row[i] * (rates[i] - l0[i]) for i in fixed)
              for ri, row in zip(r, rows, strict=True)]  # fmt: skip
        A = weighted_gram(rows, winv, free)
        lam2 = damping(A, threshold, damping_max)[0]
        solved = damped_solve(A, lam2, [[row[i] for i in free] for row in rows], [winv[i] for i in free],
                              [l0[i] for i in free], rf)  # fmt: skip
        for i, rate in zip(free, solved, strict=True):
            rates[i] = rate
    s, new, _leaves = rate_scaling(lengths, rates, dt, max_rate, lo, hi)
    return s, new, rates


def step_status(
    scale: float, lam: float, cond: float, limited: bool, limit_names: Sequence[str], position_error_m: float,
    unreachable_error_m: float,
) -> tuple[IKStatusCode, str]:
    """Stage 7: the one code of a step, the most severe condition (severity = IKStatusCode value):
    UNREACHABLE (held by a limit with position error > ``unreachable_error_m``) > TUBE_LIMIT (held by a
    limit, not rate limited) > RATE_LIMITED (s < 1) > NEAR_SINGULARITY (damping on) > OK; and its message."""
    if limited and position_error_m > unreachable_error_m:
        return IKStatusCode.UNREACHABLE, (f"unreachable: {position_error_m * 1e3:.2f} mm position error with "
                                          f"{', '.join(limit_names) or 'tubes'} on the limit")  # fmt: skip
    if limited and scale >= 1.0:
        return IKStatusCode.TUBE_LIMIT, f"tube limit: {', '.join(limit_names) or 'clamped'}"
    if scale < 1.0:
        return IKStatusCode.RATE_LIMITED, f"rate limited: step scaled by {scale:.3f}"
    if lam > 0.0:
        return IKStatusCode.NEAR_SINGULARITY, f"near singular: damping {lam:.3g}, cond {cond:.3g}"
    return IKStatusCode.OK, "ok"


class ResolvedRateIK:
    """Eq. 7 resolved-rate controller; stateful only through the Chan & Dubey gradient history.

    ``step`` chains the stages above: FK + J (``kinematics.pose_jacobian_function``) -> ``task_velocity`` ->
    ``limit_weights`` (W⁻¹, centring motion, A = J W⁻¹ Jᵀ) -> ``damping`` -> ``damped_solve`` ->
    ``rate_scaling`` -> ``active_set`` (only when a tube would leave its limits) -> clip + ``step_status``.
    ``ik_reference.reference_step`` states the same step in numpy; the tests hold the two equal.
    """

    def __init__(self, geometry: ManipulatorGeometry, config: IKConfig | None = None) -> None:
        self.geometry = geometry
        self.config = cfg = config if config is not None else IKConfig()
        n = geometry.tube_count
        self._n = n
        m = cfg.limit_margin_m
        lo, hi = geometry.model_lower.tolist(), geometry.model_upper.tolist()  # the readings' limits
        if any(h - low <= 2.0 * m for low, h in zip(lo, hi, strict=True)):
            raise ValueError(f"ik.limit_margin_m = {m} leaves no room inside the tube limits")
        self._lo = tuple(x + m for x in lo)
        self._hi = tuple(x - m for x in hi)
        self._position_task = cfg.task == "position"
        self._limits = LimitTerms(
            lower=tuple(lo),
            inv_range=tuple(1.0 / (h - low) for low, h in zip(lo, hi, strict=True)),
            inv_weights=tuple(1.0 / x for x in cfg.weights_for(n)),
            gain=cfg.limit_avoidance_gain if cfg.joint_limit_avoidance else 0.0,
            centring_gain=cfg.nullspace_gain if self._position_task else 0.0,
            home=tuple(geometry.model_lengths(geometry.home_lengths()).tolist()),  # mid-range readings
            zeros=(0.0,) * n,
        )
        self._prev_grad: list[float] | None = None
        self._pose_jacobian = pose_jacobian_function(geometry)
        self._no_flags = np.zeros(n, dtype=bool)
        self._no_flags.flags.writeable = False
        self._shape = (n,)

    def reset(self) -> None:
        """Forget the joint-limit gradient history (call when the controller restarts)."""
        self._prev_grad = None

    def step(self, lengths: Any, x_desired: Any, xdot_desired: Any, dt_s: float) -> IKStep:
        """One cycle: measured lengths, desired χ and χ̇ (5,) -> commanded lengths for t + dt_s.

        ``lengths`` may lie slightly outside the limits (sensor noise): only count, finiteness and
        positivity are checked; the command is always inside [min + margin, max − margin]. With the
        'position' task the tilt entries of x_desired / xdot_desired are ignored and may be NaN.
        """
        l, xd, vd = self._inputs(lengths, x_desired, xdot_desired)  # noqa: E741
        dt = float(dt_s)
        if not (dt > 0.0 and dt < math.inf):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        cfg = self.config
        chi, rows = self._pose_jacobian(l, not self._position_task)  # χ and J, eqs. 4-6
        err, v = task_velocity(chi, rows, xd, vd, cfg.gains)
        winv, grads, l0, r, A = limit_weights(rows, v, l, self._limits, self._prev_grad)
        if cfg.joint_limit_avoidance and cfg.limit_direction_test:
            self._prev_grad = grads  # else it stays None: every factor applies (limit_weights)
        lam2, lmax, lmin, det = damping(A, cfg.singular_value_threshold, cfg.damping_max)
        rates = damped_solve(A, lam2, rows, winv, l0, r)
        scale, new, clamped = rate_scaling(l, rates, dt, cfg.max_tube_rate_m_s, self._lo, self._hi)
        if clamped:
            scale, new, rates = active_set(rows, winv, l0, r, l, rates, dt, self._lo, self._hi,
                                           cfg.max_tube_rate_m_s, cfg.singular_value_threshold,
                                           cfg.damping_max)  # fmt: skip
        cond = math.sqrt(lmax / lmin) if lmin > 0.0 else math.inf
        manip = math.sqrt(det) if det > 0.0 else 0.0
        return self._command(l, new, rates, scale, dt, err, cond, manip, math.sqrt(lam2), clamped)

    def _command(self, l: list[float], new: list[float], rates: list[float], scale: float, dt: float,  # noqa: E741
                 err: list[float], cond: float, manip: float, lam: float, clamped: bool) -> IKStep:
        """The step's result: command ``new`` = l + s·l̇·dt with the rates s·l̇, flags and status. After the
        active set (``clamped``) the command is clipped into [min + margin, max − margin]; a clipped tube's
        rate follows its clip and its flag is set."""
        pos_err = math.sqrt(err[2] * err[2] + err[3] * err[3] + err[4] * err[4])
        at_lo = at_hi = self._no_flags
        names: list[str] = []
        if clamped:
            lo, hi = self._lo, self._hi
            new = [b if x >= b else (a if x <= a else x) for x, a, b in zip(new, lo, hi, strict=True)]
            rates = [(x - li) / dt for x, li in zip(new, l, strict=True)]
            flags_lo = [x <= a for x, a in zip(new, lo, strict=True)]
            flags_hi = [x >= b for x, b in zip(new, hi, strict=True)]
            names = [tube_label(i) for i in range(self._n) if flags_lo[i] or flags_hi[i]]
            at_lo, at_hi = np.array(flags_lo), np.array(flags_hi)
        elif scale < 1.0:
            rates = [r * scale for r in rates]
        code, message = step_status(scale, lam, cond, clamped, names, pos_err,
                                    self.config.unreachable_error_m)  # fmt: skip
        return IKStep(np.array(new), np.array(rates), np.array(err), pos_err, cond, manip, lam, at_lo, at_hi,
                      scale, code, message)  # fmt: skip

    def _inputs(self, lengths: Any, x_desired: Any, xdot_desired: Any) -> tuple[list[float], ...]:
        """Lengths, x_d, ẋ_d as lists of floats; ValueError naming a bad input (NaN tilt allowed for the
        position task). Fast path: 1-D float arrays of the right size, all finite (x − x == 0 fails for NaN
        and inf), lengths > 0."""
        nd = np.ndarray
        if (
            type(lengths) is nd and type(x_desired) is nd and type(xdot_desired) is nd
            and lengths.shape == self._shape and x_desired.shape == _SHAPE5 and xdot_desired.shape == _SHAPE5
        ):  # fmt: skip
            l = lengths.tolist()  # noqa: E741
            xd = x_desired.tolist()
            vd = xdot_desired.tolist()
            tl = sum(l)
            tx = sum(xd) + sum(vd)
            if tl - tl == 0.0 and tx - tx == 0.0 and min(l) > 0.0:
                return l, xd, vd
        n = self._n
        nan_ok = (0, 1) if self._position_task else ()
        l = _as_list(lengths, n, "lengths")  # noqa: E741
        for i, v in enumerate(l):
            if v <= 0.0:
                raise ValueError(f"lengths: {tube_label(i)} must be > 0 m, got {v}")
        xd = _as_list(x_desired, 5, "x_desired", nan_ok)
        return l, xd, _as_list(xdot_desired, 5, "xdot_desired", nan_ok)


# ----------------------------------------------------------------------------------------------------
# point IK
# ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PointIKResult:
    """Outcome of ``solve_point_ik``: best lengths found and where they put the tip."""

    lengths: np.ndarray
    position: np.ndarray
    position_error_m: float
    converged: bool
    iterations: int
    active_limits: tuple[str, ...]  # e.g. ('l11 lower', 'l23 upper')
    message: str


def _lm_position(
    geometry: ManipulatorGeometry, target: Sequence[float], l: Sequence[float], lo: Sequence[float],  # noqa: E741
    hi: Sequence[float], tol: float, max_iter: int,
) -> tuple[list[float], tuple[float, float, float], float, int]:
    """Projected Levenberg-Marquardt on the tip position in the box [lo, hi], starting from l clipped into it.

    Returns (l, p, err, iters)."""
    l = [min(max(x, a), b) for x, a, b in zip(l, lo, hi, strict=True)]  # noqa: E741
    n = len(l)
    ones = [1.0] * n
    pj = pose_jacobian(l, geometry, False)
    chi = pj.chi
    e = [target[0] - chi[2], target[1] - chi[3], target[2] - chi[4]]
    err2 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
    mu = 1e-6
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        if err2 < tol * tol:
            break
        J0, J1, J2 = pj.rows
        free = []
        for i in range(n):
            g = J0[i] * e[0] + J1[i] * e[1] + J2[i] * e[2]
            if (l[i] <= lo[i] and g < 0.0) or (l[i] >= hi[i] and g > 0.0):
                continue
            free.append(i)
        if not free:
            break
        (a, b, c), (_, d, ee), (_, _, f) = weighted_gram(pj.rows, ones, free).A.tolist()  # J_f J_fᵀ
        accepted = False
        while mu < 1e3:
            y = _solve_sym3(a + mu, b, c, d + mu, ee, f + mu, e[0], e[1], e[2])
            trial = list(l)
            for i in free:
                x = l[i] + J0[i] * y[0] + J1[i] * y[1] + J2[i] * y[2]
                trial[i] = hi[i] if x > hi[i] else (lo[i] if x < lo[i] else x)
            pj_t = pose_jacobian(trial, geometry, False)
            chi_t = pj_t.chi
            e_t = [target[0] - chi_t[2], target[1] - chi_t[3], target[2] - chi_t[4]]
            err2_t = e_t[0] * e_t[0] + e_t[1] * e_t[1] + e_t[2] * e_t[2]
            if err2_t < err2:
                l, pj, chi, e, err2 = trial, pj_t, chi_t, e_t, err2_t  # noqa: E741
                mu = max(mu * 0.2, 1e-12)
                accepted = True
                break
            mu *= 10.0
        if not accepted:
            break
    return l, (chi[2], chi[3], chi[4]), math.sqrt(err2), it


def _seeds(target: Sequence[float], geometry: ManipulatorGeometry) -> list[list[float]]:
    """Deterministic restart configurations: both segments bent toward / away from the target azimuth."""
    psi = math.atan2(target[1], target[0])
    c, s = math.cos(psi), math.sin(psi)
    s_mid = float(geometry.home_lengths().mean())
    seeds = []
    for b1, b2 in ((0.3, 0.3), (0.6, 0.6), (0.6, -0.3), (-0.3, 0.6), (0.15, 0.15), (0.7, 0.0)):
        arc = []
        for k in range(geometry.segment_count):
            b = b1 if k == 0 else b2
            arc.append((b * c, b * s, s_mid))
        seeds.append(lengths_from_arc(arc, geometry).tolist())
    return seeds


def solve_point_ik(
    target_xyz: Any,
    geometry: ManipulatorGeometry,
    *,
    initial_lengths: Any = None,
    tolerance_m: float = 1e-9,
    max_iterations: int = 100,
    margin_m: float = 0.0,
    restarts: bool = True,
) -> PointIKResult:
    """Tube lengths that put the tip at ``target_xyz`` [m] (world frame), inside the limits (± margin).

    Bounded Levenberg-Marquardt from ``initial_lengths`` (default: home), then deterministic restarts
    if that does not converge. When the target is unreachable the result is the closest point found,
    with its distance and the tubes resting on a limit, and ``converged`` is False.
    """
    target = _as_list(target_xyz, 3, "target_xyz")
    tol = float(tolerance_m)
    if not (tol > 0.0 and math.isfinite(tol)):
        raise ValueError(f"tolerance_m must be a finite number > 0, got {tolerance_m!r}")
    m = float(margin_m)
    lo = [x + m for x in geometry.model_lower.tolist()]
    hi = [x - m for x in geometry.model_upper.tolist()]
    if any(h <= low for low, h in zip(lo, hi, strict=True)):
        raise ValueError(f"margin_m = {margin_m} leaves no room inside the tube limits")
    if initial_lengths is None:
        start = geometry.home_lengths().tolist()
    else:
        start = validate_lengths(
            initial_lengths, geometry, name="initial_lengths", check_limits=False
        ).tolist()
    best = _lm_position(geometry, target, start, lo, hi, tol, max_iterations)
    total = best[3]
    if best[2] > tol and restarts:
        for seed in [geometry.home_lengths().tolist(), *_seeds(target, geometry)]:
            res = _lm_position(geometry, target, seed, lo, hi, tol, max_iterations)
            total += res[3]
            if res[2] < best[2]:
                best = res
            if best[2] <= tol:
                break
    l, p, err, _ = best  # noqa: E741
    eps = 1e-12
    active = tuple(
        [f"{tube_label(i)} lower" for i in range(len(l)) if l[i] <= lo[i] + eps]
        + [f"{tube_label(i)} upper" for i in range(len(l)) if l[i] >= hi[i] - eps]
    )
    converged = err <= tol
    if converged:
        msg = f"converged: tip within {err:.2g} m of the target after {total} iterations"
    else:
        msg = (
            f"unreachable: closest point ({p[0] * 1e3:.2f}, {p[1] * 1e3:.2f}, {p[2] * 1e3:.2f}) mm is "
            f"{err * 1e3:.3f} mm from the target; tubes on a limit: {', '.join(active) or 'none'}"
        )
    return PointIKResult(np.array(l), np.array(p), err, converged, total, active, msg)
