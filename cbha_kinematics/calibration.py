"""Calibration of the model side from tracker data: what ``cbha calibrate`` fits (docs/calibration.md).

Data: pairs (string-sensor tube lengths l_k, tracked tip p_k), the lengths interpolated at each tracker
frame's capture stamp t_k, with their rate l̇_k (a central difference over ±``RATE_HALF_WINDOW_S``). Model:
p̂ = FK(l(t_k − τ) + δ; r_1..r_n, pitch, offset), i.e. the constant-curvature FK of ``kinematics`` with

- ``tube_circle_radius_m`` per segment (r),
- ``tube_length_offset_m`` per tube (δ: string-sensor zero offsets),
- ``mount_pitch_rad`` and ``mount_offset_m`` (the base pose in the tracker's frame). These two are also the
  gravity/compliance correction: under its weight the arm droops in the plane of gravity, to first order a
  rotation about the base's y axis and a shift (the mount's gravity plane is x-z), which they absorb.
- the response delay τ (``response_delay_s``): the rod's tip follows its tube lengths late (its damping
  against its first bending mode, ≈ damping/ω1²), which a static model cannot describe and which, unfitted,
  biases the geometry by the lag times the velocity. Pairing is to first order l(t − τ) ≈ l(t) − τ·l̇(t)
  (the second-order term, τ²·l̈/2, is below 1 µm on the excitation trajectory).

Where the data hold the commanded lengths too, ``fit_actuation_delay`` fits the delay of the readings behind
the commands (the pneumatics' residual lag under the driver's lead); the overlay's ``plant_delay_s`` for
ik_node is the sum, the delay of the tip behind a command, by which the IK leads its target open loop.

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
RATE_HALF_WINDOW_S = 0.05  # l̇ at a frame: (l(t + h) − l(t − h)) / 2h (averages the sensor noise, whose
# share of the rate would bias τ toward 0: 0.05 mm over ±20 ms cost 3 % of a 20 ms delay, over ±50 ms 0.5 %)
MAX_DELAY_S = 0.25  # bound of a fitted delay (ik_node's plant_delay_s allows up to 0.5 s)
MIN_DELAY_MOTION_M = 0.002  # the readings must move this much (tube length range) for a delay to be fitted
LENGTH_OFFSET_PRIOR_M = 0.003  # σ of the prior on the tube length offsets
OFFSET_PRIOR_M = 0.01  # σ of the prior on the base shift
PITCH_PRIOR_RAD = 0.2
PRIOR_RESIDUAL_M = 1e-3  # a parameter one prior σ away weighs like one 1 mm tip residual


class CalibrationError(ValueError):
    """Calibration input that cannot be used (no tracker data, another geometry, too few samples)."""


@dataclass
class CalibrationData:
    """Tube-length readings (N, tube_count) [m] and tracked tip positions (N, 3) [m] at the same stamps;
    optionally the readings' rates there (N, tube_count) [m/s] (for the response delay) and the commanded
    lengths' delay pairs (``ActuationData``)."""

    lengths: np.ndarray
    tip: np.ndarray
    sources: list[str] = field(default_factory=list)
    rates: np.ndarray | None = None
    actuation: list[ActuationData] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.lengths = np.asarray(self.lengths, dtype=float)
        self.tip = np.asarray(self.tip, dtype=float)
        if self.lengths.ndim != 2 or self.tip.shape != (len(self.lengths), 3):
            raise CalibrationError(f"calibration data: lengths {self.lengths.shape} and tip {self.tip.shape} "
                                   "do not pair up as (N, tubes) and (N, 3)")
        if not (np.all(np.isfinite(self.lengths)) and np.all(np.isfinite(self.tip))):
            raise CalibrationError("calibration data: non-finite lengths or tip positions")
        if self.rates is not None:
            self.rates = np.asarray(self.rates, dtype=float)
            if self.rates.shape != self.lengths.shape:
                raise CalibrationError(f"calibration data: rates {self.rates.shape} do not pair up with the "
                                       f"lengths {self.lengths.shape}")
            if not np.all(np.isfinite(self.rates)):
                raise CalibrationError("calibration data: non-finite length rates")

    def delayed_lengths(self, delay_s: float) -> np.ndarray:
        """The readings ``delay_s`` before each frame, l(t − τ) ≈ l(t) − τ·l̇(t) (no rates: l(t))."""
        if self.rates is None or delay_s == 0.0:
            return self.lengths
        return self.lengths - delay_s * self.rates

    @classmethod
    def concatenate(cls, parts: Sequence[CalibrationData]) -> CalibrationData:
        widths = {p.lengths.shape[1] for p in parts}
        if len(widths) > 1:
            raise CalibrationError(f"calibration bags have different tube counts: {sorted(widths)}")
        rates = (np.concatenate([cast(np.ndarray, p.rates) for p in parts])
                 if all(p.rates is not None for p in parts) else None)
        return cls(np.concatenate([p.lengths for p in parts]), np.concatenate([p.tip for p in parts]),
                   [s for p in parts for s in p.sources], rates, [a for p in parts for a in p.actuation])


@dataclass
class ActuationData:
    """Commanded (M, tubes) and measured (M, tubes) lengths at the command stamps, with the measured lengths'
    rates there: what ``fit_actuation_delay`` fits the readings' delay behind the commands to."""

    commanded: np.ndarray
    measured: np.ndarray
    rates: np.ndarray


def _interp_columns(t: np.ndarray, ts: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, ts, values[:, j]) for j in range(values.shape[1])]).reshape(
        len(t), values.shape[1])


def _rates_at(t: np.ndarray, ts: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Central differences of the readings over ±RATE_HALF_WINDOW_S at t (one-sided at the ends)."""
    lo = np.maximum(t - RATE_HALF_WINDOW_S, ts[0])
    hi = np.minimum(t + RATE_HALF_WINDOW_S, ts[-1])
    span = np.maximum(hi - lo, 1e-9)[:, None]
    return (_interp_columns(hi, ts, values) - _interp_columns(lo, ts, values)) / span


def _sorted_series(stamps_s: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(stamps_s, kind="stable")
    return np.asarray(stamps_s, dtype=float)[order], np.asarray(values, dtype=float)[order]


def pair_samples(length_stamps_s: np.ndarray, lengths: np.ndarray, tracker_stamps_s: np.ndarray,
                 tracker_positions: np.ndarray, source: str = "", *,
                 command_stamps_s: np.ndarray | None = None,
                 commands: np.ndarray | None = None) -> CalibrationData:
    """Tracker frames with the readings interpolated at their stamps and the readings' rates there (frames
    outside the readings dropped); with ``commands`` (commanded lengths at ``command_stamps_s``) also the
    pairs the actuation delay is fitted to."""
    ts, values = _sorted_series(length_stamps_s, lengths)
    keep = (tracker_stamps_s >= ts[0]) & (tracker_stamps_s <= ts[-1]) if len(ts) else np.zeros(0, bool)
    t = tracker_stamps_s[keep]
    width = values.shape[1] if values.ndim == 2 else 0
    if len(t) == 0:
        return CalibrationData(np.zeros((0, width)), np.zeros((0, 3)), [source] if source else [])
    actuation = []
    if commands is not None and command_stamps_s is not None and len(command_stamps_s):
        tc, cmd = _sorted_series(command_stamps_s, commands)
        inside = (tc >= ts[0]) & (tc <= ts[-1])
        if np.count_nonzero(inside) and cmd.shape[1] == width:
            tc, cmd = tc[inside], cmd[inside]
            actuation.append(ActuationData(cmd, _interp_columns(tc, ts, values), _rates_at(tc, ts, values)))
    return CalibrationData(_interp_columns(t, ts, values), tracker_positions[keep],
                           [source] if source else [], _rates_at(t, ts, values), actuation)


@dataclass(frozen=True)
class FitResult:
    """The fitted geometry and delays, the overlay parameters and the residual figures [m]."""

    geometry: ManipulatorGeometry
    before_rms_m: float
    after_rms_m: float
    samples: int
    iterations: int
    parameters: dict[str, Any]
    response_delay_s: float = 0.0  # the tip behind the readings (fitted with the geometry)
    actuation_delay_s: float = 0.0  # the readings behind the commands (0 without commanded lengths)
    delay_fitted: bool = False

    @property
    def plant_delay_s(self) -> float:
        """The tip's delay behind a command: ik_node's ``plant_delay_s`` in the overlay."""
        return self.response_delay_s + self.actuation_delay_s

    def overlay(self) -> dict[str, Any]:
        """ROS params YAML mapping: the fitted geometry.* for ik_node, fk_node and trajectory_node (sections
        ``/**/<node>``: the nodes in any namespace, as config/cbha.yaml names them), and for ik_node the
        fitted ``plant_delay_s`` when a delay was fitted; separate copies, so the YAML has no anchors."""
        out: dict[str, Any] = {}
        for node in OVERLAY_NODES:
            params: dict[str, Any] = {"geometry": copy.deepcopy(self.parameters)}
            if node == "ik_node" and self.delay_fitted:
                params["plant_delay_s"] = round(float(self.plant_delay_s), 6)
            out[f"/**/{node}"] = {"ros__parameters": params}
        return out


def tip_errors(data: CalibrationData, geometry: ManipulatorGeometry, delay_s: float = 0.0) -> np.ndarray:
    """|tracked tip − FK(model lengths of the readings ``delay_s`` earlier)| per sample [m] (N,)."""
    model = batch_tip_pose(geometry.model_lengths(data.delayed_lengths(delay_s)), geometry)[:, 2:]
    return np.linalg.norm(model - data.tip, axis=1)


def rms(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(errors)))) if len(errors) else float("nan")


def _unpack(x: np.ndarray, nominal: ManipulatorGeometry) -> ManipulatorGeometry:
    n, m = nominal.segment_count, nominal.tube_count
    return nominal.replace(tube_circle_radius_m=tuple(x[:n]), tube_length_offset_m=tuple(x[n:n + m]),
                           mount_pitch_rad=float(x[n + m]), mount_offset_m=tuple(x[n + m + 1:n + m + 4]))


def fit_actuation_delay(data: CalibrationData) -> float:
    """Least-squares delay δ [s] of the measured lengths behind the commands, l_meas(t) = l_cmd(t − δ):
    l_cmd(t) − l_meas(t) ≈ δ·l̇_meas(t) + a constant per tube, over every tube and command; 0 without
    commanded lengths. Clipped to [0, MAX_DELAY_S]."""
    if not data.actuation:
        return 0.0
    num = den = 0.0
    for part in data.actuation:
        diff = part.commanded - part.measured
        rate = part.rates
        diff = diff - diff.mean(axis=0)
        rate_c = rate - rate.mean(axis=0)
        num += float(np.sum(rate_c * diff))
        den += float(np.sum(rate_c * rate_c))
    if den <= 0.0:
        return 0.0
    return float(np.clip(num / den, 0.0, MAX_DELAY_S))


def fit(data: CalibrationData, nominal: ManipulatorGeometry, *, min_samples: int = 50,
        fit_delay: bool | None = None) -> FitResult:
    """Least-squares fit of radii, length offsets, mount pitch and offset and (``fit_delay``; default: when
    the data have rates and the readings move at least MIN_DELAY_MOTION_M) the response delay (module
    docstring)."""
    n, m = nominal.segment_count, nominal.tube_count
    if data.lengths.shape[1] != m:
        raise CalibrationError(f"calibration data has {data.lengths.shape[1]} tube lengths per sample, the "
                               f"geometry {m} ({n} segments): a bag of another geometry")
    if len(data.lengths) < min_samples:
        raise CalibrationError(f"calibration needs at least {min_samples} tracker frames with tube lengths, "
                               f"got {len(data.lengths)}")
    moving = data.rates is not None and float(np.ptp(data.lengths, axis=0).max()) >= MIN_DELAY_MOTION_M
    if fit_delay is None:
        fit_delay = moving and bool(np.any(cast(np.ndarray, data.rates) != 0.0))
    elif fit_delay and data.rates is None:
        raise CalibrationError("calibration data have no length rates: the response delay cannot be fitted "
                               "(pair the samples with pair_samples)")
    d = 1 if fit_delay else 0
    x0 = np.concatenate([nominal.tube_circle_radius_m, nominal.tube_length_offset_m,
                         [nominal.mount_pitch_rad], nominal.mount_offset_m, [0.0] * d])
    prior_scale = np.concatenate([np.full(m, LENGTH_OFFSET_PRIOR_M), [PITCH_PRIOR_RAD],
                                  np.full(3, OFFSET_PRIOR_M)])
    fixed = n + m + 4  # the geometry's parameters; then the delay (no prior)

    def residuals(x: np.ndarray) -> np.ndarray:
        g = _unpack(x, nominal)
        lengths = data.delayed_lengths(float(x[fixed])) if d else data.lengths
        model = batch_tip_pose(g.model_lengths(lengths), g)[:, 2:]
        prior = (x[n:fixed] - x0[n:fixed]) / prior_scale * PRIOR_RESIDUAL_M
        return np.concatenate([(model - data.tip).ravel(), prior])

    lower = np.concatenate([np.asarray(nominal.tube_circle_radius_m) * 0.5, np.full(m, -0.05), [-np.pi],
                            np.full(3, -1.0), [0.0] * d])
    upper = np.concatenate([np.asarray(nominal.tube_circle_radius_m) * 2.0, np.full(m, 0.05), [np.pi],
                            np.full(3, 1.0), [MAX_DELAY_S] * d])
    scale = np.concatenate([np.full(n, 1e-3), np.full(m, 1e-3), [1e-2], np.full(3, 1e-3), [1e-2] * d])
    solution = least_squares(residuals, x0, bounds=(lower, upper), x_scale=scale, loss="soft_l1",
                             f_scale=1e-3, xtol=1e-12, ftol=1e-12, max_nfev=200)
    fitted = _unpack(solution.x, nominal)
    delay = float(solution.x[fixed]) if d else 0.0
    return FitResult(
        geometry=fitted,
        before_rms_m=rms(tip_errors(data, nominal)),
        after_rms_m=rms(tip_errors(data, fitted, delay)),
        samples=len(data.lengths),
        iterations=int(solution.nfev),
        parameters=overlay_parameters(fitted),
        response_delay_s=delay,
        actuation_delay_s=fit_actuation_delay(data) if d else 0.0,
        delay_fitted=bool(d),
    )


def overlay_parameters(geometry: ManipulatorGeometry) -> dict[str, Any]:
    """The geometry.* values a calibration sets (plain floats/lists: YAML- and ROS-parameter-ready)."""
    return {
        "tube_circle_radius_m": [float(r) for r in cast(Floats, geometry.tube_circle_radius_m)],
        "tube_length_offset_m": [float(v) for v in cast(Floats, geometry.tube_length_offset_m)],
        "mount_pitch_rad": float(geometry.mount_pitch_rad),
        "mount_offset_m": [float(v) for v in geometry.mount_offset_m],
    }
