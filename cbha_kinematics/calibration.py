"""Calibration of the model side from tracker data: what ``cbha calibrate`` fits (docs/calibration.md).

Data: pairs (string-sensor tube lengths l_k, tracked tip p_k), the lengths interpolated at each tracker
frame's capture stamp. Model: p̂(l; θ) = FK(l + δ; r_1..r_n, pitch, offset), i.e. the constant-curvature FK of
``kinematics`` with

- ``tube_circle_radius_m`` per segment (r),
- ``tube_length_offset_m`` per tube (δ: string-sensor zero offsets),
- ``mount_pitch_rad`` and ``mount_offset_m`` (the base pose in the tracker's frame). These two are also the
  gravity/compliance correction: under its weight the arm droops in the plane of gravity, to first order a
  rotation about the base's y axis and a shift (the mount's gravity plane is x-z), which they absorb.

Fit: ``scipy.optimize.least_squares`` (trust region, soft-L1 loss against tracker outliers) on the tip
position residuals, plus a weak prior pulling the offsets to 0 (σ = 3 mm for tube lengths, 10 mm for the
base) so the fit stays well-posed where a segment-length offset and a base shift look alike. The result is
a params overlay for ik_node, fk_node and trajectory_node (never driver_node: the plant is the truth).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from scipy.optimize import least_squares

from cbha_kinematics.geometry import Floats, ManipulatorGeometry
from cbha_kinematics.kinematics import batch_tip_pose

OVERLAY_NODES = ("ik_node", "fk_node", "trajectory_node")
LENGTH_OFFSET_PRIOR_M = 0.003  # σ of the prior on the tube length offsets
OFFSET_PRIOR_M = 0.01  # σ of the prior on the base shift
PITCH_PRIOR_RAD = 0.2
PRIOR_RESIDUAL_M = 1e-3  # a parameter one prior σ away weighs like one 1 mm tip residual


class CalibrationError(ValueError):
    """Calibration input that cannot be used (no tracker data, another geometry, too few samples)."""


@dataclass
class CalibrationData:
    """Tube-length readings (N, tube_count) [m] and tracked tip positions (N, 3) [m] at the same stamps."""

    lengths: np.ndarray
    tip: np.ndarray
    sources: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.lengths = np.asarray(self.lengths, dtype=float)
        self.tip = np.asarray(self.tip, dtype=float)
        if self.lengths.ndim != 2 or self.tip.shape != (len(self.lengths), 3):
            raise CalibrationError(f"calibration data: lengths {self.lengths.shape} and tip {self.tip.shape} "
                                   "do not pair up as (N, tubes) and (N, 3)")
        if not (np.all(np.isfinite(self.lengths)) and np.all(np.isfinite(self.tip))):
            raise CalibrationError("calibration data: non-finite lengths or tip positions")

    @classmethod
    def concatenate(cls, parts: Sequence[CalibrationData]) -> CalibrationData:
        widths = {p.lengths.shape[1] for p in parts}
        if len(widths) > 1:
            raise CalibrationError(f"calibration bags have different tube counts: {sorted(widths)}")
        return cls(np.concatenate([p.lengths for p in parts]), np.concatenate([p.tip for p in parts]),
                   [s for p in parts for s in p.sources])


def pair_samples(length_stamps_s: np.ndarray, lengths: np.ndarray, tracker_stamps_s: np.ndarray,
                 tracker_positions: np.ndarray, source: str = "") -> CalibrationData:
    """Tracker frames with the readings interpolated at their stamps (frames outside the readings dropped)."""
    order = np.argsort(length_stamps_s, kind="stable")
    ts, values = length_stamps_s[order], lengths[order]
    keep = (tracker_stamps_s >= ts[0]) & (tracker_stamps_s <= ts[-1]) if len(ts) else np.zeros(0, bool)
    t = tracker_stamps_s[keep]
    paired = np.column_stack([np.interp(t, ts, values[:, j]) for j in range(values.shape[1])])
    return CalibrationData(paired.reshape(len(t), values.shape[1]), tracker_positions[keep],
                           [source] if source else [])


@dataclass(frozen=True)
class FitResult:
    """The fitted geometry, its overlay parameters and the residual figures [m]."""

    geometry: ManipulatorGeometry
    before_rms_m: float
    after_rms_m: float
    samples: int
    iterations: int
    parameters: dict[str, Any]

    def overlay(self) -> dict[str, Any]:
        """ROS params YAML mapping: the fitted geometry.* for ik_node, fk_node and trajectory_node (sections
        ``/**/<node>``: the nodes in any namespace, as config/cbha.yaml names them); separate copies, so the
        YAML has no anchors."""
        return {f"/**/{node}": {"ros__parameters": {"geometry": copy.deepcopy(self.parameters)}}
                for node in OVERLAY_NODES}


def tip_errors(data: CalibrationData, geometry: ManipulatorGeometry) -> np.ndarray:
    """|tracked tip − FK(model lengths of the readings)| per sample [m] (N,)."""
    model = batch_tip_pose(geometry.model_lengths(data.lengths), geometry)[:, 2:]
    return np.linalg.norm(model - data.tip, axis=1)


def rms(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(errors)))) if len(errors) else float("nan")


def _unpack(x: np.ndarray, nominal: ManipulatorGeometry) -> ManipulatorGeometry:
    n, m = nominal.segment_count, nominal.tube_count
    return nominal.replace(tube_circle_radius_m=tuple(x[:n]), tube_length_offset_m=tuple(x[n:n + m]),
                           mount_pitch_rad=float(x[n + m]), mount_offset_m=tuple(x[n + m + 1:n + m + 4]))


def fit(data: CalibrationData, nominal: ManipulatorGeometry, *, min_samples: int = 50) -> FitResult:
    """Least-squares fit of radii, length offsets, mount pitch and offset (module docstring)."""
    n, m = nominal.segment_count, nominal.tube_count
    if data.lengths.shape[1] != m:
        raise CalibrationError(f"calibration data has {data.lengths.shape[1]} tube lengths per sample, the "
                               f"geometry {m} ({n} segments): a bag of another geometry")
    if len(data.lengths) < min_samples:
        raise CalibrationError(f"calibration needs at least {min_samples} tracker frames with tube lengths, "
                               f"got {len(data.lengths)}")
    x0 = np.concatenate([nominal.tube_circle_radius_m, nominal.tube_length_offset_m,
                         [nominal.mount_pitch_rad], nominal.mount_offset_m])
    prior_scale = np.concatenate([np.full(m, LENGTH_OFFSET_PRIOR_M), [PITCH_PRIOR_RAD],
                                  np.full(3, OFFSET_PRIOR_M)])

    def residuals(x: np.ndarray) -> np.ndarray:
        g = _unpack(x, nominal)
        model = batch_tip_pose(g.model_lengths(data.lengths), g)[:, 2:]
        prior = (x[n:] - x0[n:]) / prior_scale * PRIOR_RESIDUAL_M
        return np.concatenate([(model - data.tip).ravel(), prior])

    lower = np.concatenate([np.asarray(nominal.tube_circle_radius_m) * 0.5, np.full(m, -0.05), [-np.pi],
                            np.full(3, -1.0)])
    upper = np.concatenate([np.asarray(nominal.tube_circle_radius_m) * 2.0, np.full(m, 0.05), [np.pi],
                            np.full(3, 1.0)])
    scale = np.concatenate([np.full(n, 1e-3), np.full(m, 1e-3), [1e-2], np.full(3, 1e-3)])
    solution = least_squares(residuals, x0, bounds=(lower, upper), x_scale=scale, loss="soft_l1",
                             f_scale=1e-3, xtol=1e-12, ftol=1e-12, max_nfev=200)
    fitted = _unpack(solution.x, nominal)
    return FitResult(
        geometry=fitted,
        before_rms_m=rms(tip_errors(data, nominal)),
        after_rms_m=rms(tip_errors(data, fitted)),
        samples=len(data.lengths),
        iterations=int(solution.nfev),
        parameters=overlay_parameters(fitted),
    )


def overlay_parameters(geometry: ManipulatorGeometry) -> dict[str, Any]:
    """The geometry.* values a calibration sets (plain floats/lists: YAML- and ROS-parameter-ready)."""
    return {
        "tube_circle_radius_m": [float(r) for r in cast(Floats, geometry.tube_circle_radius_m)],
        "tube_length_offset_m": [float(v) for v in cast(Floats, geometry.tube_length_offset_m)],
        "mount_pitch_rad": float(geometry.mount_pitch_rad),
        "mount_offset_m": [float(v) for v in geometry.mount_offset_m],
    }
