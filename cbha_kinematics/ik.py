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

The hot path uses Python floats (numpy call overhead dominates at 3×6 / 5×6).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .geometry import ManipulatorGeometry, tube_label, validate_lengths
from .kinematics import compiled, lengths_from_arc, pose_jacobian_function
from .status import IKStatusCode

TASKS = ("position", "pose")
_SHAPE5 = (5,)


@dataclass(frozen=True)
class IKConfig:
    """Parameters of the resolved-rate IK (config/cbha.yaml, section ik_node, subtree ik)."""

    task: str = "position"
    joint_weights: tuple[float, ...] | float = 1.0
    gains: tuple[float, float, float, float, float] = (1.0, 1.0, 40.0, 40.0, 40.0)
    singular_value_threshold: float = 0.05
    damping_max: float = 0.05
    max_tube_rate_m_s: float = 0.1
    limit_margin_m: float = 0.0005
    joint_limit_avoidance: bool = True
    limit_avoidance_gain: float = 1.0
    nullspace_gain: float = 1.0
    unreachable_error_m: float = 0.002
    rate_hz: float = 100.0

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

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> IKConfig:
        """From the ``ik.*`` parameters with the prefix removed (config.subtree(p, 'ik'))."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(params) - known)
        if unknown:
            raise ValueError(
                f"unknown ik parameter(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})"
            )
        kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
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


def _cholesky_solve(A: list[list[float]], lam2: float, r: Sequence[float]) -> list[float]:
    """(A + λ²I)⁻¹ r for a small symmetric positive (semi-)definite A, by Cholesky in plain floats."""
    m = len(A)
    L = [[0.0] * m for _ in range(m)]
    for i in range(m):
        Li = L[i]
        Ai = A[i]
        for j in range(i + 1):
            Lj = L[j]
            acc = Ai[j] + (lam2 if i == j else 0.0)
            for k in range(j):
                acc -= Li[k] * Lj[k]
            if i == j:
                Li[i] = math.sqrt(acc) if acc > 1e-300 else 1e-150
            else:
                Li[j] = acc / Lj[j]
    z = [0.0] * m
    for i in range(m):
        acc = r[i]
        Li = L[i]
        for k in range(i):
            acc -= Li[k] * z[k]
        z[i] = acc / Li[i]
    y = [0.0] * m
    for i in range(m - 1, -1, -1):
        acc = z[i]
        for k in range(i + 1, m):
            acc -= L[k][i] * y[k]
        y[i] = acc / L[i][i]
    return y


def _damping(smin2: float, eps: float, lam_max: float) -> float:
    """λ² of the damped least squares from σ_min² (Maciejewski & Klein 1988 / Nakamura 1986).

    A singular matrix (σ_min² ≤ 1e-300) that gets no damping (damping_max = 0) gets λ² = 1e-18, so the
    solve stays finite.
    """
    smin = math.sqrt(smin2) if smin2 > 0.0 else 0.0
    if smin >= eps:
        lam2 = 0.0
    else:
        x = smin / eps
        lam2 = (1.0 - x * x) * lam_max * lam_max
    if lam2 == 0.0 and smin2 <= 1e-300:
        return 1e-18
    return lam2


def _status(scale: float, lam: float, cond: float) -> tuple[IKStatusCode, str]:
    """Code and message of a step no tube limit held back: RATE_LIMITED, else NEAR_SINGULARITY, else OK."""
    if scale < 1.0:
        return IKStatusCode.RATE_LIMITED, f"rate limited: step scaled by {scale:.3f}"
    if lam > 0.0:
        return IKStatusCode.NEAR_SINGULARITY, f"near singular: damping {lam:.3g}, cond {cond:.3g}"
    return IKStatusCode.OK, "ok"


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


class ResolvedRateIK:
    """Eq. 7 resolved-rate controller; stateful only through the Chan & Dubey gradient history."""

    def __init__(self, geometry: ManipulatorGeometry, config: IKConfig | None = None) -> None:
        self.geometry = geometry
        self.config = config if config is not None else IKConfig()
        self._cg = compiled(geometry)
        n = geometry.tube_count
        self._n = n
        self._w = self.config.weights_for(n)
        m = self.config.limit_margin_m
        lo, hi = geometry.tube_length_min_m, geometry.tube_length_max_m
        if any(h - low <= 2.0 * m for low, h in zip(lo, hi, strict=True)):
            raise ValueError(f"ik.limit_margin_m = {m} leaves no room inside the tube limits")
        self._lo = tuple(x + m for x in lo)
        self._hi = tuple(x - m for x in hi)
        self._range_lo, self._range = lo, tuple(h - low for low, h in zip(lo, hi, strict=True))
        self._home = tuple(geometry.home_lengths().tolist())
        self._prev_grad: list[float] | None = None
        self._position_task = self.config.task == "position"
        self._kn = self.config.nullspace_gain if self._position_task else 0.0
        self._irange = tuple(1.0 / r for r in self._range)
        self._wbinv = tuple(1.0 / x for x in self._w)
        self._no_flags = np.zeros(n, dtype=bool)
        self._no_flags.flags.writeable = False
        self._zeros = (0.0,) * n
        self._shape = (n,)
        self._eye5 = np.eye(5)
        self._fk = pose_jacobian_function(self._cg)
        self._eps2 = self.config.singular_value_threshold**2

    def reset(self) -> None:
        """Forget the joint-limit gradient history (call when the controller restarts)."""
        self._prev_grad = None

    # ------------------------------------------------------------------------------------------------
    def _weights_inv(self, l: list[float]) -> list[float]:  # noqa: E741
        """W⁻¹ diagonal: configured weights × Chan & Dubey factors."""
        w = self._w
        cfg = self.config
        if not cfg.joint_limit_avoidance:
            return [1.0 / x for x in w]
        grads = []
        out = []
        prev = self._prev_grad
        gain = cfg.limit_avoidance_gain
        for i in range(self._n):
            x = (l[i] - self._range_lo[i]) / self._range[i]
            x = 1e-6 if x < 1e-6 else (1.0 - 1e-6 if x > 1.0 - 1e-6 else x)
            y = 1.0 - x
            gr = abs((2.0 * x - 1.0) / (4.0 * x * x * y * y))
            grads.append(gr)
            if prev is None or gr >= prev[i]:
                out.append(1.0 / (w[i] * (1.0 + gain * gr)))
            else:
                out.append(1.0 / w[i])
        self._prev_grad = grads
        return out

    def step(self, lengths: Any, x_desired: Any, xdot_desired: Any, dt_s: float) -> IKStep:
        """One cycle: measured lengths, desired χ and χ̇ (5,) -> commanded lengths for t + dt_s.

        ``lengths`` may lie slightly outside the limits (sensor noise): only count, finiteness and
        positivity are checked; the command is always inside [min + margin, max − margin]. With the
        'position' task the tilt entries of x_desired / xdot_desired are ignored and may be NaN.
        """
        position_task = self._position_task
        # fast path: 1-D float arrays of the right size, all finite (x − x == 0 fails for NaN and inf)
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
            if tl - tl != 0.0 or tx - tx != 0.0 or min(l) <= 0.0:
                # NaN/inf somewhere (allowed only as NaN tilt of the position task) or a length <= 0
                l, xd, vd = self._check_slow(lengths, x_desired, xdot_desired)  # noqa: E741
        else:
            l, xd, vd = self._check_slow(lengths, x_desired, xdot_desired)  # noqa: E741
        dt = float(dt_s)
        if not (dt > 0.0 and dt < math.inf):
            raise ValueError(f"dt_s must be a finite number > 0, got {dt_s!r}")
        if position_task:
            return self._step_position(l, xd, vd, dt)
        return self._step_pose(l, xd, vd, dt)

    def _step_pose(self, l, xd, vd, dt):  # noqa: E741
        """The paper's 5-DOF task χ: FK/J in floats, the 5×5 algebra in numpy (same maths as eq. 7)."""
        cfg = self.config
        chi, J = self._fk(self._cg, l, True)
        err = [xd[0] - chi[0], xd[1] - chi[1], xd[2] - chi[2], xd[3] - chi[3], xd[4] - chi[4]]
        K = cfg.gains
        v = [vd[0] + K[0] * err[0], vd[1] + K[1] * err[1], vd[2] + K[2] * err[2], vd[3] + K[3] * err[3],
             vd[4] + K[4] * err[4]]  # fmt: skip
        winv = self._weights_inv(l)
        Jn = np.array(J)
        WJt = (Jn * winv).T  # W⁻¹Jᵀ (n, 5)
        A = Jn @ WJt
        ev = np.linalg.eigvalsh(A)
        lmax_e, lmin_e = float(ev[-1]), float(ev[0])
        det = float(ev[0] * ev[1] * ev[2] * ev[3] * ev[4])
        lam2 = 0.0
        if lmin_e < self._eps2:
            lam2 = _damping(lmin_e, cfg.singular_value_threshold, cfg.damping_max)
        if lam2 > 0.0:
            A = A + lam2 * self._eye5
        rates = (WJt @ np.linalg.solve(A, v)).tolist()
        peak = max(max(rates), -min(rates))
        rmax = cfg.max_tube_rate_m_s
        scale = rmax / peak if peak > rmax else 1.0
        clamped = any(not lo_i <= li + r * scale * dt <= hi_i
                      for li, r, lo_i, hi_i in zip(l, rates, self._lo, self._hi))  # noqa: B905  # fmt: skip
        if clamped:
            rates, scale = self._active_set(J, winv, self._zeros, v, l, rates, dt)
        cond = math.sqrt(lmax_e / lmin_e) if lmin_e > 0.0 else math.inf
        manip = math.sqrt(det) if det > 0.0 else 0.0
        pos_err = math.sqrt(err[2] * err[2] + err[3] * err[3] + err[4] * err[4])
        return self._finish(l, rates, scale, dt, err, pos_err, cond, manip, lam2, clamped)

    def _step_position(self, l, xd, vd, dt):  # noqa: E741
        """The default task (x, y, z) in tight loops of Python floats (same maths as the general path)."""
        n = self._n
        cfg = self.config
        chi, J = self._fk(self._cg, l, False)
        e0 = xd[0] - chi[0]
        e1 = xd[1] - chi[1]
        if e0 != e0:
            e0 = 0.0
        if e1 != e1:
            e1 = 0.0
        ex, ey, ez = xd[2] - chi[2], xd[3] - chi[3], xd[4] - chi[4]
        K = cfg.gains
        v0, v1, v2 = vd[2] + K[2] * ex, vd[3] + K[3] * ey, vd[4] + K[4] * ez
        J0, J1, J2 = J[2], J[3], J[4]
        # one fused loop: W⁻¹ (configured weights × Chan & Dubey factors), centring motion l̇0,
        # J·l̇0 and A = J W⁻¹ Jᵀ
        cd = cfg.joint_limit_avoidance
        gain = cfg.limit_avoidance_gain
        prev = self._prev_grad if self._prev_grad is not None else self._zeros
        kn = self._kn
        grads = []
        winv = []
        l0 = []
        a = b = c = d = e = f = s0 = s1 = s2 = 0.0
        for li, j0, j1, j2, lo_i, ir, w, h, pg in zip(  # noqa: B905
            l, J0, J1, J2, self._range_lo, self._irange, self._wbinv, self._home, prev
        ):
            if cd:
                x = (li - lo_i) * ir
                x = 1e-6 if x < 1e-6 else (0.999999 if x > 0.999999 else x)
                y = 1.0 - x
                gr = (2.0 * x - 1.0) / (4.0 * x * x * y * y)
                if gr < 0.0:
                    gr = -gr
                grads.append(gr)
                if gr >= pg:  # the factor applies only while |∂H/∂l| grows (toward a limit)
                    w = w / (1.0 + gain * gr)
            winv.append(w)
            q = kn * (h - li)
            l0.append(q)
            s0 += j0 * q
            s1 += j1 * q
            s2 += j2 * q
            wj0 = w * j0
            wj1 = w * j1
            a += wj0 * j0
            b += wj0 * j1
            c += wj0 * j2
            d += wj1 * j1
            e += wj1 * j2
            f += w * j2 * j2
        if cd:
            self._prev_grad = grads
        v0 -= s0
        v1 -= s1
        v2 -= s2
        lmax_e, lmin_e, det = _eig_sym3(a, b, c, d, e, f)
        if lmin_e >= self._eps2:
            lam2 = 0.0
        else:
            lam2 = _damping(lmin_e, cfg.singular_value_threshold, cfg.damping_max)
        y0, y1, y2 = _solve_sym3(a + lam2, b, c, d + lam2, e, f + lam2, v0, v1, v2)
        # rates, peak rate, next lengths and the limit check in one pass (assuming no rate scaling)
        rates = []
        new = []
        peak = 0.0
        clamped = False
        for q, wi, j0, j1, j2, li, lo_i, hi_i in zip(l0, winv, J0, J1, J2, l, self._lo, self._hi):  # noqa: B905
            r = q + wi * (j0 * y0 + j1 * y1 + j2 * y2)
            rates.append(r)
            if r > peak:
                peak = r
            elif -r > peak:
                peak = -r
            x = li + r * dt
            new.append(x)
            if x > hi_i or x < lo_i:
                clamped = True
        rmax = cfg.max_tube_rate_m_s
        scale = 1.0
        scaled = rates
        if peak > rmax:  # scale the whole step, then re-check the limits
            scale = rmax / peak
            scaled = [r * scale for r in rates]
            new = [li + r * dt for li, r in zip(l, scaled)]  # noqa: B905
            clamped = any(x > hi_i or x < lo_i for x, lo_i, hi_i in zip(new, self._lo, self._hi))  # noqa: B905
        pos_err = math.sqrt(ex * ex + ey * ey + ez * ez)
        cond = math.sqrt(lmax_e / lmin_e) if lmin_e > 0.0 else math.inf
        manip = math.sqrt(det) if det > 0.0 else 0.0
        err = [e0, e1, ex, ey, ez]
        if clamped:  # the active set starts again from the unscaled rates
            rates, scale = self._active_set([J0, J1, J2], winv, l0, [v0, v1, v2], l, rates, dt)
            return self._finish(l, rates, scale, dt, err, pos_err, cond, manip, lam2, True)
        arr = np.array(new + scaled + err)
        lam = math.sqrt(lam2)
        code, message = _status(scale, lam, cond)
        flags = self._no_flags
        return IKStep(arr[:n], arr[n : 2 * n], arr[2 * n :], pos_err, cond, manip, lam, flags, flags,
                      scale, code, message)  # fmt: skip

    def _finish(self, l, rates, scale, dt, err, pos_err, cond, manip, lam2, clamped):  # noqa: E741
        """Scale, clip to the limits, pick the status code (most severe condition = highest value)."""
        n = self._n
        cfg = self.config
        lo, hi = self._lo, self._hi
        lam = math.sqrt(lam2)
        new = []
        at_lo = [False] * n
        at_hi = [False] * n
        for i in range(n):
            x = l[i] + rates[i] * scale * dt
            if x >= hi[i]:
                x = hi[i]
                at_hi[i] = True
            elif x <= lo[i]:
                x = lo[i]
                at_lo[i] = True
            new.append(x)
        rates = [(x - li) / dt for x, li in zip(new, l, strict=True)]
        # one code: the most severe condition, severity = IKStatusCode value
        names = [tube_label(i) for i in range(n) if at_lo[i] or at_hi[i]]
        limited = clamped or bool(names)
        if limited and pos_err > cfg.unreachable_error_m:
            code = IKStatusCode.UNREACHABLE
            message = (f"unreachable: {pos_err * 1e3:.2f} mm position error with "
                       f"{', '.join(names) or 'tubes'} on the limit")  # fmt: skip
        elif limited and scale >= 1.0:
            code, message = IKStatusCode.TUBE_LIMIT, f"tube limit: {', '.join(names) or 'clamped'}"
        else:
            code, message = _status(scale, lam, cond)
        arr = np.array(new + rates + err)
        flags = np.array(at_lo + at_hi)
        return IKStep(arr[:n], arr[n : 2 * n], arr[2 * n :], pos_err, cond, manip, lam, flags[:n], flags[n:],
                      scale, code, message)  # fmt: skip

    def _check_slow(self, lengths: Any, x_desired: Any, xdot_desired: Any):
        """Full input check with messages naming the input (NaN tilt allowed for the position task)."""
        n = self._n
        nan_ok = (0, 1) if self._position_task else ()
        l = _as_list(lengths, n, "lengths")  # noqa: E741
        for i, v in enumerate(l):
            if v <= 0.0:
                raise ValueError(f"lengths: {tube_label(i)} must be > 0 m, got {v}")
        xd = _as_list(x_desired, 5, "x_desired", nan_ok)
        return l, xd, _as_list(xdot_desired, 5, "xdot_desired", nan_ok)

    def _active_set(self, Jr, winv, l0, v, l, rates, dt):  # noqa: E741
        """Fix tubes that would leave the limits on their bound and re-solve the task with the others."""
        n = self._n
        lo, hi = self._lo, self._hi
        rmax = self.config.max_tube_rate_m_s
        free = list(range(n))
        rates = list(rates)
        scale = 1.0
        for _ in range(n):
            peak = max(abs(x) for x in rates)
            scale = rmax / peak if peak > rmax else 1.0
            violators = [i for i in free if not lo[i] <= l[i] + scale * rates[i] * dt <= hi[i]]
            if not violators:
                break
            for i in violators:
                bound = hi[i] if l[i] + scale * rates[i] * dt > hi[i] else lo[i]
                rate = (bound - l[i]) / dt
                rates[i] = rmax if rate > rmax else (-rmax if rate < -rmax else rate)
                free.remove(i)
            if not free:
                break
            # v already has J·l0 removed; remove the fixed tubes' (rate − l0) contribution too
            r = list(v)
            for row, Jrow in enumerate(Jr):
                r[row] -= sum(Jrow[i] * (rates[i] - l0[i]) for i in range(n) if i not in free)
            y = self._solve(Jr, winv, free, r)
            for i in free:
                rates[i] = l0[i] + winv[i] * sum(Jrow[i] * yr for Jrow, yr in zip(Jr, y, strict=True))
        peak = max(abs(x) for x in rates)
        scale = rmax / peak if peak > rmax else 1.0
        return rates, scale

    # ------------------------------------------------------------------------------------------------
    def _solve(self, Jr: list[list[float]], winv: list[float], free: list[int], r: list[float]):
        """y = (J_f W⁻¹ J_fᵀ + λ²I)⁻¹ r over the free tubes, λ² from its smallest eigenvalue."""
        cfg = self.config
        if len(Jr) == 3:
            J0, J1, J2 = Jr
            a = b = c = d = e = f = 0.0
            for i in free:
                w = winv[i]
                x0, x1, x2 = J0[i], J1[i], J2[i]
                wx0, wx1 = w * x0, w * x1
                a += wx0 * x0
                b += wx0 * x1
                c += wx0 * x2
                d += wx1 * x1
                e += wx1 * x2
                f += w * x2 * x2
            lmin = _eig_sym3(a, b, c, d, e, f)[1]
            lam2 = _damping(lmin, cfg.singular_value_threshold, cfg.damping_max)
            return _solve_sym3(a + lam2, b, c, d + lam2, e, f + lam2, r[0], r[1], r[2])
        Jf = np.array(Jr)
        Wf = np.array(winv)
        if len(free) != self._n:
            Jf, Wf = Jf[:, free], Wf[free]
        A = (Jf * Wf) @ Jf.T
        lmin = float(np.linalg.eigvalsh(A)[0])
        lam2 = _damping(lmin, cfg.singular_value_threshold, cfg.damping_max)
        return _cholesky_solve(A.tolist(), lam2, r)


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


def _lm_position(cg, target, l, lo, hi, tol, max_iter):  # noqa: E741
    """Projected Levenberg-Marquardt on the tip position in the box [lo, hi], starting from l clipped into it.

    Returns (l, p, err, iters)."""
    l = [min(max(x, a), b) for x, a, b in zip(l, lo, hi, strict=True)]  # noqa: E741
    n = len(l)
    fk = pose_jacobian_function(cg)
    chi, J = fk(cg, l, False)
    e = [target[0] - chi[2], target[1] - chi[3], target[2] - chi[4]]
    err2 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
    mu = 1e-6
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        if err2 < tol * tol:
            break
        J0, J1, J2 = J[2], J[3], J[4]
        free = []
        for i in range(n):
            g = J0[i] * e[0] + J1[i] * e[1] + J2[i] * e[2]
            if (l[i] <= lo[i] and g < 0.0) or (l[i] >= hi[i] and g > 0.0):
                continue
            free.append(i)
        if not free:
            break
        a = b = c = d = ee = f = 0.0
        for i in free:
            x0, x1, x2 = J0[i], J1[i], J2[i]
            a += x0 * x0
            b += x0 * x1
            c += x0 * x2
            d += x1 * x1
            ee += x1 * x2
            f += x2 * x2
        accepted = False
        while mu < 1e3:
            y = _solve_sym3(a + mu, b, c, d + mu, ee, f + mu, e[0], e[1], e[2])
            trial = list(l)
            for i in free:
                x = l[i] + J0[i] * y[0] + J1[i] * y[1] + J2[i] * y[2]
                trial[i] = hi[i] if x > hi[i] else (lo[i] if x < lo[i] else x)
            chi_t, J_t = fk(cg, trial, False)
            e_t = [target[0] - chi_t[2], target[1] - chi_t[3], target[2] - chi_t[4]]
            err2_t = e_t[0] * e_t[0] + e_t[1] * e_t[1] + e_t[2] * e_t[2]
            if err2_t < err2:
                l, chi, J, e, err2 = trial, chi_t, J_t, e_t, err2_t  # noqa: E741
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
    lo = [x + m for x in geometry.tube_length_min_m]
    hi = [x - m for x in geometry.tube_length_max_m]
    if any(h <= low for low, h in zip(lo, hi, strict=True)):
        raise ValueError(f"margin_m = {margin_m} leaves no room inside the tube limits")
    cg = compiled(geometry)
    if initial_lengths is None:
        start = geometry.home_lengths().tolist()
    else:
        start = validate_lengths(
            initial_lengths, geometry, name="initial_lengths", check_limits=False
        ).tolist()
    best = _lm_position(cg, target, start, lo, hi, tol, max_iterations)
    total = best[3]
    if best[2] > tol and restarts:
        for seed in [geometry.home_lengths().tolist(), *_seeds(target, geometry)]:
            res = _lm_position(cg, target, seed, lo, hi, tol, max_iterations)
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


# ----------------------------------------------------------------------------------------------------
# kinematic-only tracking (perfect actuators): `cbha track`, tests, bench
# ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrackingResult:
    """A resolved-rate run with perfect actuators: l(t + dt) = commanded lengths of the step at t."""

    times_s: np.ndarray  # (N,) times of the tip samples (after each step)
    desired: np.ndarray  # (N, 3) desired tip positions at those times
    actual: np.ndarray  # (N, 3) FK of the lengths at those times
    lengths: np.ndarray  # (N + 1, n) lengths, including the initial point-IK solution
    errors_m: np.ndarray  # (N,) |actual − desired|
    codes: dict[str, int]  # status-code name -> number of steps

    @property
    def mean_error_m(self) -> float:
        return float(self.errors_m.mean())

    @property
    def max_error_m(self) -> float:
        return float(self.errors_m.max())

    @property
    def rms_error_m(self) -> float:
        return float(np.sqrt(np.mean(self.errors_m**2)))

    @property
    def tube_min_m(self) -> float:
        return float(self.lengths.min())

    @property
    def tube_max_m(self) -> float:
        return float(self.lengths.max())

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures (SI units)."""
        return {
            "mean_error_m": self.mean_error_m,
            "max_error_m": self.max_error_m,
            "rms_error_m": self.rms_error_m,
            "tube_min_m": self.tube_min_m,
            "tube_max_m": self.tube_max_m,
            "steps": int(self.times_s.size),
            "duration_s": float(self.times_s[-1]) if self.times_s.size else 0.0,
            "codes": dict(self.codes),
        }


def simulate_tracking(
    trajectory: Any,
    geometry: ManipulatorGeometry,
    config: IKConfig | None = None,
    *,
    rate_hz: float | None = None,
    duration_s: float | None = None,
    initial_lengths: Any = None,
) -> TrackingResult:
    """Run ``ResolvedRateIK`` along ``trajectory`` with perfect actuators (the paper's Fig. 6 check).

    Starts from the point IK of the first desired point (inside the IK margin) unless
    ``initial_lengths`` is given. The step at t_k gets x_d(t_k), ẋ_d(t_k); the error is measured at
    t_{k+1} against x_d(t_{k+1}). With task 'pose' and a trajectory without tilt, the initial tilt is
    held (ẋ_d tilt = 0), which is what eq. 7 does with the paper's 5-DOF χ.
    """
    from .kinematics import batch_tip_pose, tip_pose

    cfg = config if config is not None else IKConfig()
    rate = float(rate_hz) if rate_hz is not None else cfg.rate_hz
    if not (rate > 0.0 and math.isfinite(rate)):
        raise ValueError(f"rate_hz must be a finite number > 0, got {rate_hz!r}")
    T = float(duration_s) if duration_s is not None else float(trajectory.duration_s)
    if not (T > 0.0 and math.isfinite(T)):
        raise ValueError(f"duration_s must be a finite number > 0, got {duration_s!r}")
    dt = 1.0 / rate
    steps = max(1, round(T * rate))
    if initial_lengths is None:
        first = trajectory.sample(0.0)
        l = solve_point_ik(first.position, geometry, margin_m=cfg.limit_margin_m).lengths  # noqa: E741
    else:
        l = validate_lengths(initial_lengths, geometry, name="initial_lengths")  # noqa: E741
    ik = ResolvedRateIK(geometry, cfg)
    tilt0 = tip_pose(l, geometry)[:2]
    L = np.empty((steps + 1, geometry.tube_count))
    L[0] = l
    desired = np.empty((steps, 3))
    codes: dict[str, int] = {}
    xd = np.empty(5)
    vd = np.empty(5)
    s = trajectory.sample(0.0)
    for k in range(steps):
        if s.tilt is None:
            xd[:2], vd[:2] = tilt0, 0.0
        else:
            xd[:2], vd[:2] = s.tilt, (s.tilt_rate if s.tilt_rate is not None else 0.0)
        xd[2:], vd[2:] = s.position, s.velocity
        st = ik.step(L[k], xd, vd, dt)
        L[k + 1] = st.lengths
        codes[st.code.name] = codes.get(st.code.name, 0) + 1
        s = trajectory.sample((k + 1) * dt)  # x_d(t_{k+1}): this error's reference, the next step's input
        desired[k] = s.position
    actual = batch_tip_pose(L[1:], geometry)[:, 2:]
    times = (np.arange(steps) + 1) * dt
    return TrackingResult(times, desired, actual, L, np.linalg.norm(actual - desired, axis=1), codes)
