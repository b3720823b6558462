"""cbha calibrate's fit: known perturbations of synthetic data are recovered; bad input is a clear error."""

from __future__ import annotations

import numpy as np
import pytest

from cbha_kinematics.calibration import (
    CalibrationData,
    CalibrationError,
    fit,
    pair_samples,
    tip_errors,
)
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import batch_tip_pose

NOMINAL = ManipulatorGeometry()


def synthetic(truth: ManipulatorGeometry, count: int = 600, seed: int = 0) -> CalibrationData:
    """Readings over the tube range with 0.05 mm sensor noise; tips from the true geometry + 0.1 mm noise."""
    rng = np.random.default_rng(seed)
    readings = rng.uniform(NOMINAL.lower + 0.001, NOMINAL.upper - 0.001, (count, 6))
    tips = batch_tip_pose(truth.model_lengths(readings), truth)[:, 2:]
    return CalibrationData(readings + rng.normal(0, 5e-5, readings.shape),
                           tips + rng.normal(0, 1e-4, tips.shape))


def test_radius_plus_5_percent_is_recovered_within_half_a_percent() -> None:
    truth = NOMINAL.replace(tube_circle_radius_m=(0.0309 * 1.05, 0.0309 * 1.05))
    result = fit(synthetic(truth), NOMINAL)
    np.testing.assert_allclose(result.geometry.tube_circle_radius_m, truth.tube_circle_radius_m, rtol=0.005)
    assert result.before_rms_m > 5 * result.after_rms_m
    assert result.after_rms_m < 0.5e-3  # the noise floor (≈ 0.3 mm from 0.05 mm on six lengths)


def test_offsets_and_mount_are_recovered() -> None:
    offsets = (0.002, -0.001, 0.0, -0.0015, 0.001, 0.0005)
    truth = NOMINAL.replace(tube_circle_radius_m=(0.0300, 0.0320), tube_length_offset_m=offsets,
                            mount_pitch_rad=0.03, mount_offset_m=(0.002, 0.0, -0.003))
    result = fit(synthetic(truth, seed=1), NOMINAL)
    g = result.geometry
    np.testing.assert_allclose(g.tube_circle_radius_m, truth.tube_circle_radius_m, rtol=0.01)
    np.testing.assert_allclose(g.tube_length_offset_m, offsets, atol=3e-4)
    assert g.mount_pitch_rad == pytest.approx(0.03, abs=3e-3)
    np.testing.assert_allclose(g.mount_offset_m, truth.mount_offset_m, atol=5e-4)
    held_out = synthetic(truth, count=200, seed=9)
    assert np.mean(tip_errors(held_out, g)) < np.mean(tip_errors(held_out, NOMINAL)) / 5
    overlay = result.overlay()
    assert set(overlay) == {"/**/ik_node", "/**/fk_node", "/**/trajectory_node"}
    assert overlay["/**/ik_node"]["ros__parameters"]["geometry"]["tube_length_offset_m"] == pytest.approx(
        list(g.tube_length_offset_m))


def test_pairing_interpolates_readings_at_tracker_stamps() -> None:
    t = np.arange(0.0, 1.0, 0.005)
    lengths = np.column_stack([0.1 + 0.01 * t] * 6)
    frames = np.array([-0.1, 0.2525, 0.5, 2.0])
    data = pair_samples(t, lengths, frames, np.zeros((4, 3)))
    assert len(data.lengths) == 2  # frames outside the readings are dropped
    np.testing.assert_allclose(data.lengths[:, 0], [0.1 + 0.002525, 0.105], atol=1e-15)


def test_bad_input_is_a_clear_error() -> None:
    with pytest.raises(CalibrationError, match="another geometry"):
        fit(CalibrationData(np.full((100, 9), 0.1), np.zeros((100, 3))), NOMINAL)
    with pytest.raises(CalibrationError, match="at least 50 tracker frames"):
        fit(CalibrationData(np.full((10, 6), 0.1), np.zeros((10, 3))), NOMINAL)
    with pytest.raises(CalibrationError, match="non-finite"):
        CalibrationData(np.full((3, 6), np.nan), np.zeros((3, 3)))
