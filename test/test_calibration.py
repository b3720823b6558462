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
from cbha_kinematics.ik import IKConfig, ResolvedRateIK, solve_point_ik
from cbha_kinematics.ik_loop import IKLoop, LoopSettings, parse_setpoint
from cbha_kinematics.kinematics import batch_tip_pose, tip_pose
from cbha_kinematics.trajectories import make_trajectory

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


def delayed_run(truth: ManipulatorGeometry, delay_s: float, duration_s: float = 40.0, seed: int = 3,
                actuation_delay_s: float = 0.0,
                periods: tuple[float, ...] = (7.0, 9.1, 11.3, 5.3, 8.2, 13.7)) -> CalibrationData:
    """A moving arm as time series: readings at 200 Hz (smooth sinusoids over the tube range, periods
    ``periods``, 0.05 mm noise), commands leading them by ``actuation_delay_s``, and tracker frames at 120 Hz
    whose tips are the true geometry's FK of the readings exactly ``delay_s`` earlier (interpolated from a
    1 kHz copy of the noiseless readings: the truth is the shift itself, not the fit's first-order model)."""
    rng = np.random.default_rng(seed)
    mid, amp = 0.5 * (NOMINAL.lower + NOMINAL.upper), 0.45 * (NOMINAL.upper - NOMINAL.lower)
    phase = rng.uniform(0, 2 * np.pi, 6)

    def lengths(t):
        t = np.asarray(t)[:, None]
        return mid + amp * np.sin(2 * np.pi * t / np.array(periods) + phase)

    t_read = np.arange(0.0, duration_s, 0.005)
    readings = lengths(t_read) + rng.normal(0, 5e-5, (len(t_read), 6))
    t_frames = np.arange(0.5, duration_s - 0.5, 1 / 120)
    tips = batch_tip_pose(truth.model_lengths(lengths(t_frames - delay_s)), truth)[:, 2:]
    tips = tips + rng.normal(0, 1e-4, tips.shape)
    commands = lengths(t_read + actuation_delay_s)
    return pair_samples(t_read, readings, t_frames, tips, command_stamps_s=t_read, commands=commands)


def test_a_known_response_delay_is_fitted_back_with_the_geometry() -> None:
    truth = NOMINAL.replace(tube_circle_radius_m=(0.0309 * 1.05, 0.0300), mount_pitch_rad=0.02)
    data = delayed_run(truth, delay_s=0.020, actuation_delay_s=0.006)
    result = fit(data, NOMINAL)
    assert result.delay_fitted
    assert result.response_delay_s == pytest.approx(0.020, abs=5e-4)  # tolerance 0.5 ms
    assert result.actuation_delay_s == pytest.approx(0.006, abs=5e-4)
    assert result.plant_delay_s == pytest.approx(0.026, abs=1e-3)
    np.testing.assert_allclose(result.geometry.tube_circle_radius_m, truth.tube_circle_radius_m, rtol=0.005)
    assert result.geometry.mount_pitch_rad == pytest.approx(0.02, abs=3e-3)
    # a static fit of the same data absorbs the lag into the geometry: worse on held-out motion
    static = fit(data, NOMINAL, fit_delay=False)
    assert not static.delay_fitted and static.response_delay_s == 0.0
    held_out = delayed_run(truth, delay_s=0.020, seed=11, duration_s=20.0,
                           periods=(3.1, 4.3, 5.9, 3.7, 2.9, 6.1))  # faster motion than the fitted run
    compensated = np.mean(tip_errors(held_out, result.geometry, result.response_delay_s))
    assert compensated < np.mean(tip_errors(held_out, static.geometry)) / 3
    assert compensated < np.mean(tip_errors(held_out, NOMINAL)) / 5
    assert compensated < 0.4e-3  # the noise floor
    ik = result.overlay()["/**/ik_node"]["ros__parameters"]
    assert ik["plant_delay_s"] == pytest.approx(result.plant_delay_s, abs=1e-6)
    for node in ("fk_node", "trajectory_node"):  # the delay is the IK's lead only
        assert set(result.overlay()[f"/**/{node}"]["ros__parameters"]) == {"geometry"}


def test_no_delay_is_fitted_back_as_zero_and_static_data_fit_none() -> None:
    result = fit(delayed_run(NOMINAL, delay_s=0.0, duration_s=20.0), NOMINAL)
    assert result.delay_fitted and result.response_delay_s == pytest.approx(0.0, abs=5e-4)
    static = fit(synthetic(NOMINAL), NOMINAL)  # no rates (no time series): no delay, none in the overlay
    assert not static.delay_fitted
    assert "plant_delay_s" not in static.overlay()["/**/ik_node"]["ros__parameters"]


def test_rates_are_central_differences_and_actuation_pairs_come_from_the_commands() -> None:
    t = np.arange(0.0, 2.0, 0.005)
    lengths = np.column_stack([0.1 + 0.01 * t] * 6)
    data = pair_samples(t, lengths, np.array([0.5, 1.0]), np.zeros((2, 3)), command_stamps_s=t,
                        commands=lengths + 0.001)
    np.testing.assert_allclose(data.rates, 0.01, rtol=1e-9)
    np.testing.assert_allclose(data.delayed_lengths(0.1)[:, 0], [0.1 + 0.004, 0.1 + 0.009], atol=1e-12)
    assert len(data.actuation) == 1 and data.actuation[0].commanded.shape == (len(t), 6)


def test_bad_delay_input_is_a_clear_error() -> None:
    with pytest.raises(CalibrationError, match="no length rates"):
        fit(synthetic(NOMINAL), NOMINAL, fit_delay=True)
    with pytest.raises(CalibrationError, match="rates"):
        CalibrationData(np.full((3, 6), 0.1), np.zeros((3, 3)), rates=np.zeros((3, 5)))
    with pytest.raises(CalibrationError, match="non-finite length rates"):
        CalibrationData(np.full((3, 6), 0.1), np.zeros((3, 3)), rates=np.full((3, 6), np.inf))


def open_loop_circle_error(truth: ManipulatorGeometry, delay_s: float, controller: ManipulatorGeometry,
                           plant_delay_s: float, seconds: float = 6.0) -> np.ndarray:
    """The IK cycle (feedback commanded, 100 Hz) on the paper's circle against a plant whose readings are the
    commands and whose tip is the true geometry's FK of the readings ``delay_s`` earlier: true error [m]."""
    circle = make_trajectory("circle")
    loop = IKLoop(controller, ResolvedRateIK(controller, IKConfig()),
                  LoopSettings(rate_hz=100.0, plant_delay_s=plant_delay_s))
    readings = controller.sensor_lengths(solve_point_ik(circle.sample(0.0).position, controller).lengths)
    history = [(-1.0, readings)]
    errors = []
    for k in range(round(seconds * 100) + 1):
        t = k * 0.01
        loop.on_measurement(readings, t, t)
        sample = circle.sample(t)
        loop.on_setpoint(parse_setpoint(sample.position, sample.velocity, False, (0, 0), (0, 0), t))
        result = loop.cycle(t)
        readings = controller.sensor_lengths(result.command)
        history.append((t, readings))
        stamps = np.array([h[0] for h in history])
        past = np.array([np.interp(t - delay_s, stamps, np.array([h[1][j] for h in history]))
                         for j in range(6)])
        if t >= 1.0:  # after the start transient
            errors.append(np.linalg.norm(tip_pose(truth.model_lengths(past), truth)[2:] - sample.position))
    return np.array(errors)


def test_the_delay_compensated_overlay_brings_the_held_out_circle_below_a_fifth() -> None:
    truth = NOMINAL.replace(tube_circle_radius_m=(0.0309 * 1.05, 0.0309 * 0.97),
                            tube_length_offset_m=(0.001, 0.0, -0.001, 0.0005, 0.0, 0.0))
    result = fit(delayed_run(truth, delay_s=0.025), NOMINAL)
    uncalibrated = open_loop_circle_error(truth, 0.025, NOMINAL, 0.0)
    calibrated = open_loop_circle_error(truth, 0.025, result.geometry, result.plant_delay_s)
    geometry_only = open_loop_circle_error(truth, 0.025, result.geometry, 0.0)
    assert calibrated.mean() < uncalibrated.mean() / 5
    assert calibrated.mean() < geometry_only.mean() / 3  # the lead removes what the lag leaves
    assert calibrated.max() < 0.5e-3
