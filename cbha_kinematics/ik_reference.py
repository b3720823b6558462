"""One resolved-rate step (``ik.ResolvedRateIK.step``) written plainly in numpy: the fast path's spec.

Same stages in the same order, as matrices instead of unrolled floats; test/test_ik.py holds the fast path
equal to it over many random states, both tasks, with damping, rate limiting and the active set. It is not
used at run time (it is ~10x slower).

    e   = x_d − χ,   v = ẋ_d + K e                        task velocity (task rows of χ only)
    W⁻¹ = diag(1/(w (1 + g |∂H/∂x|)))                     Chan & Dubey (direction test: while |∂H/∂x| grows)
    l̇0  = k_ns (l_home − l),   r = v − J l̇0                centring motion (position task)
    A   = J W⁻¹ Jᵀ,   λ² = (1 − λ_min(A)/ε²) λ_max²        damping, when λ_min(A) < ε²
    l̇   = l̇0 + W⁻¹ Jᵀ (A + λ² I)⁻¹ r                       damped weighted least norm (eq. 7)
    s   = min(1, l̇_max / max |l̇|)                          rate scaling
    active set: tubes leaving [lo, hi] are fixed on their bound, the others re-solve the rest of r
    l_cmd = clip(l + s l̇ dt, lo, hi), status = the most severe condition
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .geometry import ManipulatorGeometry, tube_label
from .ik import IKConfig, IKStep, step_status
from .kinematics import pose_and_jacobian


def _damped_rates(J: np.ndarray, winv: np.ndarray, l0: np.ndarray, r: np.ndarray, cfg: IKConfig
                  ) -> tuple[np.ndarray, float, np.ndarray]:
    """l̇ = l̇0 + W⁻¹Jᵀ(JW⁻¹Jᵀ + λ²I)⁻¹r; returns (l̇, λ², eigenvalues of JW⁻¹Jᵀ ascending)."""
    A = J @ np.diag(winv) @ J.T
    ev = np.linalg.eigvalsh(A)
    eps2 = cfg.singular_value_threshold**2
    lam2 = 0.0
    if ev[0] < eps2:
        lam2 = (1.0 - max(ev[0], 0.0) / eps2) * cfg.damping_max**2
        if lam2 == 0.0 and ev[0] <= 1e-300:
            lam2 = 1e-18
    M = A + lam2 * np.eye(len(r))
    y = np.linalg.solve(M, r) if np.linalg.det(M) != 0.0 else np.zeros(len(r))
    return l0 + winv * (J.T @ y), lam2, ev


def reference_step(
    geometry: ManipulatorGeometry, config: IKConfig, lengths: Any, x_desired: Any, xdot_desired: Any,
    dt: float, previous_gradient: np.ndarray | None = None,
) -> tuple[IKStep, np.ndarray | None]:
    """One step from valid inputs; returns (IKStep, |∂H/∂x| to pass as ``previous_gradient`` next time)."""
    cfg = config
    n = geometry.tube_count
    l = np.asarray(lengths, dtype=float)  # noqa: E741
    chi, J_full = pose_and_jacobian(l, geometry)
    first = 2 if cfg.task == "position" else 0
    J = J_full[first:]
    # task velocity
    err = np.asarray(x_desired, dtype=float) - chi
    err[:2] = np.where(np.isnan(err[:2]), 0.0, err[:2])
    v = np.asarray(xdot_desired, dtype=float)[first:] + np.asarray(cfg.gains)[first:] * err[first:]
    # limit weights
    lower, upper = geometry.model_lower, geometry.model_upper  # the readings' limits as model lengths
    winv = 1.0 / np.asarray(cfg.weights_for(n))
    gradient = previous_gradient
    if cfg.joint_limit_avoidance:
        x = np.clip((l - lower) / (upper - lower), 1e-6, 0.999999)
        gradient = np.abs((2.0 * x - 1.0) / (4.0 * x**2 * (1.0 - x) ** 2))
        grows = np.ones(n, bool)
        if cfg.limit_direction_test and previous_gradient is not None:
            grows = gradient >= previous_gradient
        winv = np.where(grows, winv / (1.0 + cfg.limit_avoidance_gain * gradient), winv)
    # centring motion and what is left of the task velocity
    kn = cfg.nullspace_gain if cfg.task == "position" else 0.0
    l0 = kn * (geometry.model_lengths(geometry.home_lengths()) - l)
    r = v - J @ l0
    # damping + damped solve
    rates, lam2, ev = _damped_rates(J, winv, l0, r, cfg)
    # rate scaling
    rmax = cfg.max_tube_rate_m_s
    lo, hi = lower + cfg.limit_margin_m, upper - cfg.limit_margin_m

    def scale_of(rt: np.ndarray) -> float:
        peak = np.abs(rt).max()
        return rmax / peak if peak > rmax else 1.0

    scale = scale_of(rates)
    clamped = bool(np.any((l + scale * rates * dt < lo) | (l + scale * rates * dt > hi)))
    # active set
    if clamped:
        free = np.ones(n, bool)
        for _ in range(n):
            new = l + scale_of(rates) * rates * dt
            violators = free & ((new < lo) | (new > hi))
            if not violators.any():
                break
            bound = np.where(new > hi, hi, lo)
            rates = np.where(violators, np.clip((bound - l) / dt, -rmax, rmax), rates)
            free &= ~violators
            if not free.any():
                break
            fixed = ~free
            r_free = r - J[:, fixed] @ (rates[fixed] - l0[fixed])
            solved, _, _ = _damped_rates(J[:, free], winv[free], l0[free], r_free, cfg)
            rates = rates.copy()
            rates[free] = solved
        scale = scale_of(rates)
    # command and status
    new = l + scale * rates * dt
    out_rates = scale * rates
    at_lo = np.zeros(n, bool)
    at_hi = np.zeros(n, bool)
    if clamped:
        new = np.clip(new, lo, hi)
        out_rates = (new - l) / dt
        at_lo, at_hi = new <= lo, new >= hi
    position_error = float(np.linalg.norm(err[2:]))
    cond = math.sqrt(ev[-1] / ev[0]) if ev[0] > 0.0 else math.inf
    manip = math.sqrt(float(np.prod(ev))) if np.prod(ev) > 0.0 else 0.0
    names = [tube_label(i) for i in range(n) if at_lo[i] or at_hi[i]]
    lam = math.sqrt(lam2)
    code, message = step_status(scale, lam, cond, clamped, names, position_error, cfg.unreachable_error_m)
    step = IKStep(new, out_rates, err, position_error, cond, manip, lam, at_lo, at_hi, scale, code, message)
    return step, gradient
