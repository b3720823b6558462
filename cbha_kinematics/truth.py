"""The true tip error of a run from tracker data (``cbha validate`` adds it when a bag has tracker frames).

Two figures beside validation's FK-of-measured-lengths error (what the paper measures):

- tracker error: |tracked tip − desired| at each tracker frame's stamp, which is its capture time, so the
  comparison is latency-aligned by construction (the desired position is interpolated at that stamp);
- CC model error: |tracked tip − FK(model lengths of the readings interpolated at the stamp)|: how far the
  constant-curvature model's belief is from where the tip really is.

Only frames inside the validated setpoint span count.
"""

from __future__ import annotations

import numpy as np

from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import batch_tip_pose


def _interp(ts: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    order = np.argsort(ts, kind="stable")
    ts, values = ts[order], values[order]
    return np.column_stack([np.interp(t, ts, values[:, k]) for k in range(values.shape[1])])


def _stats(prefix: str, errors: np.ndarray) -> dict[str, float]:
    return {f"{prefix}_mean_error_m": float(errors.mean()), f"{prefix}_max_error_m": float(errors.max()),
            f"{prefix}_rms_error_m": float(np.sqrt(np.mean(errors**2)))}


def tracker_truth(tracker_t: np.ndarray, tracker_xyz: np.ndarray, setpoint_t: np.ndarray,
                  setpoint_xyz: np.ndarray, measured_t: np.ndarray, measured_lengths: np.ndarray,
                  geometry: ManipulatorGeometry) -> dict[str, float]:
    """Tracker error and CC model error (module docstring) [m]; {} when no frame is inside the span."""
    if len(tracker_t) == 0 or len(setpoint_t) == 0 or len(measured_t) == 0:
        return {}
    finite = np.all(np.isfinite(tracker_xyz), axis=1)
    lo = max(float(setpoint_t.min()), float(measured_t.min()))
    hi = min(float(setpoint_t.max()), float(measured_t.max()))
    inside = finite & (tracker_t >= lo) & (tracker_t <= hi)
    if not inside.any():
        return {}
    t, xyz = tracker_t[inside], tracker_xyz[inside]
    desired = _interp(setpoint_t, setpoint_xyz, t)
    lengths = _interp(measured_t, measured_lengths, t)
    model = batch_tip_pose(geometry.model_lengths(lengths), geometry)[:, 2:]
    periods = np.diff(np.sort(t))
    nominal = float(np.median(periods)) if len(periods) else float("nan")
    gaps = int(np.sum(periods > 1.5 * nominal)) if len(periods) else 0
    return {
        "tracker_frames": len(t),
        "tracker_rate_hz": float(1.0 / nominal) if nominal > 0 else float("nan"),
        "tracker_gaps": gaps,
        **_stats("tracker", np.linalg.norm(xyz - desired, axis=1)),
        **_stats("model", np.linalg.norm(xyz - model, axis=1)),
    }


def truth_table_lines(truth: dict[str, float]) -> list[str]:
    """The validation table's lines for the truth figures (mm at this human edge)."""
    if not truth:
        return []
    mm = 1e3
    return [
        f"true tip error (tracker vs desired, {truth['tracker_frames']} frames at "
        f"{truth['tracker_rate_hz']:.1f} Hz, {truth['tracker_gaps']} gaps) (mm): mean "
        f"{truth['tracker_mean_error_m'] * mm:.3f} max {truth['tracker_max_error_m'] * mm:.3f} RMS "
        f"{truth['tracker_rms_error_m'] * mm:.3f}",
        f"CC model error (tracker vs FK of measured lengths) (mm): mean "
        f"{truth['model_mean_error_m'] * mm:.3f} max {truth['model_max_error_m'] * mm:.3f} RMS "
        f"{truth['model_rms_error_m'] * mm:.3f}",
    ]
