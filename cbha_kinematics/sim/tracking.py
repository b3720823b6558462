"""Kinematic-only tracking (perfect actuators): ``cbha track``, the tests and the bench (paper Fig. 6 check).

The resolved-rate IK (``ik.ResolvedRateIK``) along a trajectory with l(t + dt) = the commanded lengths of
the step at t, the tip error measured by FK. Not part of the controller: a simulation built on the core.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..geometry import ManipulatorGeometry, validate_lengths
from ..ik import IKConfig, ResolvedRateIK, solve_point_ik
from ..kinematics import batch_tip_pose, tip_pose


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
