"""A direct, deliberately naive transcription of the paper's eqs. 1-4 and 7, with a numerical Jacobian.

Kept for the benchmark (``bench/bench_kinematics.py``) and to document the printed equations; the product
code is ``kinematics.py`` / ``ik.py``. Everything here is exactly as printed, including its flaws:

* eq. 2 divides by κ: at the straight pose (κ = 0) it raises ZeroDivisionError, and the κ radicand
  of eq. 1, l1² + l2² + l3² − l1l2 − l2l3 − l3l1, rounds to ±1e-17 for equal lengths (κ ≈ 1e-7 instead
  of 0, or a math domain error);
* eq. 2 as printed is Rz(β)·Ry(κs) (no Rz(−β)): the segment's end plate is twisted by β about its axis,
  so for two segments the tip differs from the torsion-free model (``torsion_free=True`` inserts Rz(−β));
* eq. 4 as printed reads θx = atan2(−H(2,3), H(2,3)) (a typo: the same entry twice); we use
  θx = atan2(−H(2,3), H(3,3)), θy = atan2(−H(1,3), H(3,3)) (1-based indices as printed);
* the Jacobian (eqs. 5-6) is taken by central differences of eqs. 1-4 (the paper gives the chain-rule
  structure, not the entries);
* eq. 7: l̇ = W⁻¹Jᵀ(JW⁻¹Jᵀ)⁻¹(ẋ_d + K(x_d − x)) with an explicit matrix inverse, no damping, no limits.
"""

from __future__ import annotations

import math

import numpy as np


def eq1(l1: float, l2: float, l3: float, r: float) -> tuple[float, float, float]:
    """Eq. 1 as printed: (s, β, κ) of one segment."""
    s = (l1 + l2 + l3) / 3.0
    beta = math.atan2(math.sqrt(3.0) * (l3 - l2), l2 + l3 - 2.0 * l1)
    kappa = 2.0 * math.sqrt(l1**2 + l2**2 + l3**2 - l1 * l2 - l2 * l3 - l3 * l1) / ((l1 + l2 + l3) * r)
    return s, beta, kappa


def eq2(s: float, beta: float, kappa: float, torsion_free: bool = False) -> np.ndarray:
    """Eq. 2 as printed (4x4); ``torsion_free`` right-multiplies by Rz(−β)."""
    cb, sb = math.cos(beta), math.sin(beta)
    ck, sk = math.cos(kappa * s), math.sin(kappa * s)
    H = np.array(
        [
            [ck * cb, -sb, sk * cb, cb * (1.0 - ck) / kappa],
            [ck * sb, cb, sk * sb, sb * (1.0 - ck) / kappa],
            [-sk, 0.0, ck, sk / kappa],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )
    if torsion_free:
        Rz = np.eye(4)
        Rz[:2, :2] = [[cb, sb], [-sb, cb]]
        H = H @ Rz
    return H


def eq3(
    lengths: np.ndarray, r: float, base: np.ndarray | None = None, torsion_free: bool = False
) -> np.ndarray:
    """Eq. 3: H_2h^w = H_1b^w · Π H_sh^sb (the inter-segment transforms are identities)."""
    H = np.eye(4) if base is None else np.array(base, dtype=float)
    for k in range(len(lengths) // 3):
        H = H @ eq2(
            *eq1(lengths[3 * k], lengths[3 * k + 1], lengths[3 * k + 2], r), torsion_free=torsion_free
        )
    return H


def eq4(H: np.ndarray) -> np.ndarray:
    """Eq. 4: χ = [θx, θy, x, y, z] (θz = 0 omitted), printed angle definitions (typo corrected)."""
    return np.array(
        [
            math.atan2(-H[1, 2], H[2, 2]),
            math.atan2(-H[0, 2], H[2, 2]),
            H[0, 3],
            H[1, 3],
            H[2, 3],
        ]
    )


def pose(lengths: np.ndarray, r: float, torsion_free: bool = False) -> np.ndarray:
    """Eqs. 1-4: tube lengths -> χ."""
    return eq4(eq3(lengths, r, torsion_free=torsion_free))


def numerical_jacobian(
    lengths: np.ndarray, r: float, h: float = 1e-7, torsion_free: bool = False
) -> np.ndarray:
    """dχ/dl by central differences of eqs. 1-4 (5 x 3n)."""
    lengths = np.asarray(lengths, dtype=float)
    J = np.empty((5, lengths.size))
    for i in range(lengths.size):
        d = np.zeros(lengths.size)
        d[i] = h
        J[:, i] = (pose(lengths + d, r, torsion_free) - pose(lengths - d, r, torsion_free)) / (2.0 * h)
    return J


def ik_step(
    lengths: np.ndarray,
    x_desired: np.ndarray,
    xdot_desired: np.ndarray,
    dt: float,
    r: float,
    W: np.ndarray,
    K: np.ndarray,
    torsion_free: bool = False,
) -> np.ndarray:
    """One eq. 7 step with Euler integration: FK, numerical J, explicit inverse. Returns l(t + dt)."""
    x = pose(lengths, r, torsion_free)
    J = numerical_jacobian(lengths, r, torsion_free=torsion_free)
    Winv = np.linalg.inv(W)
    ldot = Winv @ J.T @ np.linalg.inv(J @ Winv @ J.T) @ (xdot_desired + K @ (x_desired - x))
    return lengths + ldot * dt
