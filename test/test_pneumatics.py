"""Specification of the simulated pneumatic tube bank (cbha_kinematics/pneumatics.py), pure: no ROS.

Truths used: the Table 1 numbers worked by hand, the analytic step response of a delayed first-order
lag, the slew limit, properties (pressure within [0, supply], lengths within the tube range), and the
first-order phase of the regulator + tube lags.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cbha_kinematics.config import load_parameters, subtree
from cbha_kinematics.pneumatics import (
    DriverStatus,
    Faults,
    PneumaticDriver,
    PneumaticsConfig,
    StaticTubeModel,
    TubeBank,
)
from cbha_kinematics.sim.pneumatics_demo import sinusoid_tracking

L_MIN, L_MAX = 0.090, 0.125
QUIET = replace(PneumaticsConfig(), noise_std_m=0.0, quantization_m=0.0)


def table1_model() -> StaticTubeModel:
    return StaticTubeModel(L_MIN, L_MAX, 1.52e-4, 2.046e-4, 2.0e5)


def run(driver: PneumaticDriver, seconds: float) -> None:
    for _ in range(round(seconds / driver.config.substep_s)):
        driver.advance(driver.config.substep_s)


# --- static model --------------------------------------------------------------------------------
def test_static_model_spans_the_table1_range_over_0_to_2_bar():
    model = table1_model()
    assert model.rest_length(0.0) == pytest.approx(L_MIN, abs=1e-12)
    assert model.rest_length(2.0e5) == pytest.approx(L_MAX, abs=1e-12)
    assert model.pressure_for_length(L_MIN) == pytest.approx(0.0, abs=1e-9)
    assert model.pressure_for_length(L_MAX) == pytest.approx(2.0e5, rel=1e-12)


def test_static_model_mid_range_point_worked_by_hand():
    # Hand calculation from Table 1: A(125 mm) = 2.046e5/125 = 1636.8 mm²; V(107.5 mm) = 1.52e5 + 0.526e5/2
    # = 1.783e5 mm³, A = 1658.60 mm²; p = 1 bar · 1636.8/1658.60 = 0.98685 bar.
    assert table1_model().pressure_for_length(0.1075) == pytest.approx(98685.0, abs=5.0)


def test_static_model_with_constant_area_is_the_linear_tube():
    area = 1.66e-3
    model = StaticTubeModel(L_MIN, L_MAX, area * L_MIN, area * L_MAX, 2.0e5)
    p = np.linspace(0.0, 2.0e5, 9)
    np.testing.assert_allclose(model.rest_length(p), L_MIN + (L_MAX - L_MIN) * p / 2.0e5, atol=1e-12)


def test_static_model_inverse_round_trips_and_is_monotonic():
    model = table1_model()
    lengths = np.linspace(L_MIN, L_MAX, 201)
    pressures = model.pressure_for_length(lengths)
    assert np.all(np.diff(pressures) > 0.0)
    np.testing.assert_allclose(model.rest_length(pressures), lengths, atol=1e-12)


# --- regulator, chamber, tube ----------------------------------------------------------------------
def bank_config(**changes) -> PneumaticsConfig:
    return replace(QUIET, **{"slew_rate_pa_s": 1e12, "mechanical_tau_s": 0.0, **changes})


def test_regulator_step_is_a_delayed_first_order_lag():
    c = bank_config(regulator_tau_s=0.05, transport_delay_s=0.005)
    bank = TubeBank(c, table1_model(), np.full(6, L_MIN))
    target = np.full(6, 1.5e5)
    times, pressures = [], []
    for k in range(1, 301):
        bank.step(target, Faults())
        times.append(k * c.substep_s)
        pressures.append(bank.pressure[0])
    t = np.asarray(times)
    expected = np.where(t > 0.005, 1.5e5 * (1.0 - np.exp(-(t - 0.005) / 0.05)), 0.0)
    np.testing.assert_allclose(pressures, expected, atol=1e-6)


def test_regulator_slew_limit_bounds_the_pressure_rate():
    c = bank_config(transport_delay_s=0.0, slew_rate_pa_s=1.0e6)
    bank = TubeBank(c, table1_model(), np.full(6, L_MIN))
    history = [bank.pressure[0]]
    for _ in range(200):
        bank.step(np.full(6, 2.0e5), Faults())
        history.append(bank.pressure[0])
    steps = np.diff(history)
    assert np.max(steps) <= 1.0e6 * c.substep_s + 1e-9
    # Far from the target the lag would be faster than the slew: a straight ramp at 1e6 Pa/s.
    assert history[20] == pytest.approx(2.0e4, rel=1e-9)


def test_tube_length_follows_its_rest_length_with_the_mechanical_lag():
    c = bank_config(transport_delay_s=0.0, regulator_tau_s=1e-4, mechanical_tau_s=0.02)
    model = table1_model()
    bank = TubeBank(c, model, np.full(6, L_MIN))
    for _ in range(40):
        bank.step(np.full(6, 2.0e5), Faults())
    # The regulator reaches 2 bar within the first 1 ms substep, so after 40 ms the length is the
    # exact discrete first-order lag l_max - 35 mm · e^{-40/20}.
    expected = L_MAX - (L_MAX - L_MIN) * math.exp(-0.040 / 0.02)
    assert bank.length[0] == pytest.approx(expected, abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(commands=st.lists(st.lists(st.floats(-1e6, 1e6), min_size=6, max_size=6), min_size=1, max_size=30),
       loss=st.lists(st.booleans(), min_size=1, max_size=30), leak=st.integers(-1, 5))
def test_pressure_never_exceeds_supply_nor_the_tube_range(commands, loss, leak):
    c = replace(QUIET, slew_rate_pa_s=1e9)
    bank = TubeBank(c, table1_model(), np.full(6, 0.1075))
    for i, command in enumerate(commands):
        faults = Faults(leak_tube=leak, supply_loss=loss[i % len(loss)])
        for _ in range(10):
            bank.step(np.asarray(command), faults)
            assert np.all(bank.pressure >= 0.0)
            assert np.all(bank.pressure <= bank.supply + 1e-9)
            assert bank.supply <= 2.0e5 + 1e-9
            assert np.all((bank.length >= L_MIN - 1e-12) & (bank.length <= L_MAX + 1e-12))


# --- inner length loop -----------------------------------------------------------------------------
def test_step_setpoint_settles_without_steady_state_error():
    driver = PneumaticDriver(QUIET, np.full(6, 0.1))
    driver.set_setpoint(np.full(6, 0.115))
    run(driver, 1.0)
    np.testing.assert_allclose(driver.bank.length, 0.115, atol=1e-6)
    np.testing.assert_allclose(driver.integrator, 0.0, atol=1.0)  # the feedforward did it all


def test_sinusoid_tracking_with_lead_is_tight_and_without_it_lags_by_the_plant_lags():
    tracked = sinusoid_tracking(QUIET, duration_s=8.0)
    assert tracked.rms_error_m < 0.01e-3
    assert abs(tracked.phase_lag_rad) < math.radians(0.05)
    assert tracked.gain == pytest.approx(1.0, abs=0.005)
    open_loop = sinusoid_tracking(replace(QUIET, lead_time_s=0.0, kp_pa_per_m=0.0, ki_pa_per_m_s=0.0),
                                  duration_s=8.0)
    # Feedforward alone: phase = atan(ω·τ_reg) + atan(ω·τ_mech) + ω·d (+ half the 10 ms setpoint hold
    # is cancelled by the driver's extrapolation), i.e. ≈ the 75 ms sum of lags at ω = 0.52 rad/s.
    omega = 0.52
    expected = math.atan(omega * 0.05) + math.atan(omega * 0.02) + omega * 0.005
    assert open_loop.phase_lag_rad == pytest.approx(expected, rel=0.03)


def test_default_sensor_noise_keeps_tracking_within_a_tenth_of_a_millimetre():
    result = sinusoid_tracking(PneumaticsConfig(), duration_s=8.0, use_true_length=True)
    assert result.rms_error_m < 0.02e-3
    assert result.max_error_m < 0.1e-3


def test_setpoints_outside_the_range_are_clamped_and_reported():
    driver = PneumaticDriver(QUIET)
    result = driver.set_setpoint([0.08, 0.1, 0.13, 0.1, 0.1, 0.2])
    assert result.clamped
    assert result.below.tolist() == [True, False, False, False, False, False]
    assert result.above.tolist() == [False, False, True, False, False, True]
    np.testing.assert_allclose(result.applied, [L_MIN, 0.1, L_MAX, 0.1, 0.1, L_MAX])
    assert driver.code() == DriverStatus.SETPOINT_CLAMPED
    run(driver, 1.0)
    assert np.all(driver.bank.length <= L_MAX + 1e-9)
    assert np.all(driver.bank.pressure <= 2.0e5)
    assert driver.bank.length[2] == pytest.approx(L_MAX, abs=0.05e-3)


@pytest.mark.parametrize(("values", "message"), [
    ([0.1] * 5, "expected 6 values, got 5"),
    ([0.1] * 7, "expected 6 values, got 7"),
    ([0.1, 0.1, float("nan"), 0.1, 0.1, 0.1], "non-finite value at index 2"),
    ([0.1, 0.1, 0.1, 0.1, 0.1, float("inf")], "non-finite value at index 5"),
])
def test_invalid_setpoints_raise_and_keep_the_last_valid_one(values, message):
    driver = PneumaticDriver(QUIET)
    driver.set_setpoint(np.full(6, 0.1))
    with pytest.raises(ValueError, match=message):
        driver.set_setpoint(values)
    np.testing.assert_allclose(driver.setpoint, 0.1)
    assert driver.invalid_count == 1


def test_stale_setpoint_holds_the_last_value_instead_of_extrapolating():
    driver = PneumaticDriver(QUIET, np.full(6, 0.1))
    for k in range(50):  # a ramp at 10 mm/s, setpoints every 10 ms
        driver.set_setpoint(np.full(6, 0.1 + 0.01 * k * 0.01), stamp_s=k * 0.01)
        run(driver, 0.01)
    last = driver.setpoint.copy()
    run(driver, 1.5)
    assert driver.code() == DriverStatus.STALE_SETPOINT
    np.testing.assert_allclose(driver.bank.length, last, atol=5e-6)


# --- faults --------------------------------------------------------------------------------------
def test_supply_loss_vents_to_the_shortest_length_and_recovers_without_windup_overshoot():
    driver = PneumaticDriver(QUIET, np.full(6, 0.11))
    driver.set_setpoint(np.full(6, 0.11))
    driver.set_faults(Faults(supply_loss=True))
    run(driver, 3.0)
    assert driver.code() == DriverStatus.SUPPLY_LOSS
    np.testing.assert_allclose(driver.bank.length, L_MIN, atol=0.2e-3)
    assert np.all(driver.bank.pressure <= driver.bank.supply)
    assert np.all(np.abs(driver.integrator) <= 2.0e5)
    driver.set_faults(Faults())
    peak = 0.0
    for _ in range(3000):
        driver.advance(0.001)
        peak = max(peak, float(np.max(driver.bank.length)))
    np.testing.assert_allclose(driver.bank.length, 0.11, atol=0.01e-3)
    assert peak < 0.11 + 1.0e-3  # anti-windup: the integrator did not wind up during the loss


def test_leak_is_detected_on_its_tube_and_the_integral_action_holds_the_length():
    driver = PneumaticDriver(QUIET, np.full(6, 0.11))
    driver.set_setpoint(np.full(6, 0.11))
    driver.set_faults(Faults(leak_tube=4, leak_rate_per_s=2.0))
    run(driver, 3.0)
    assert driver.leak_suspected().tolist() == [False, False, False, False, True, False]
    assert driver.code() == DriverStatus.LEAK_SUSPECTED
    assert driver.bank.length[4] == pytest.approx(0.11, abs=0.01e-3)
    no_integral = PneumaticDriver(replace(QUIET, ki_pa_per_m_s=0.0), np.full(6, 0.11),
                                  Faults(leak_tube=4, leak_rate_per_s=2.0))
    no_integral.set_setpoint(np.full(6, 0.11))
    run(no_integral, 3.0)
    assert abs(no_integral.bank.length[4] - 0.11) > 0.2e-3  # the truth the PI is correcting


def test_no_false_leak_suspected_during_large_rate_limited_moves():
    """Issue 11 finding 6: full-range moves at rates the IK allows (here 20-100 mm/s, the IK limit is
    100 mm/s) with no fault injected never flag a leak; the chamber pressure lagging a fast-moving
    regulator target is the regulator's own lag, not a leak. The same detector still finds a real leak
    during the same motion (on its tube only)."""
    def sweep(driver: PneumaticDriver, rate_m_s: float, seconds: float) -> bool:
        low, high = L_MIN + 0.5e-3, L_MAX - 0.5e-3
        lengths, target, flagged = np.full(6, low), np.array([high, low] * 3), False
        for k in range(round(seconds / 0.01)):
            if np.allclose(lengths, target):
                target = np.where(target > 0.1, low, high)
            lengths = lengths + np.clip(target - lengths, -rate_m_s * 0.01, rate_m_s * 0.01)
            driver.set_setpoint(lengths, stamp_s=k * 0.01)
            driver.advance(0.01)
            flagged |= bool(driver.leak_suspected().any())
        return flagged

    for rate in (0.02, 0.05, 0.1):
        driver = PneumaticDriver(PneumaticsConfig(), np.full(6, L_MIN + 0.5e-3))
        assert not sweep(driver, rate, 8.0), f"LEAK_SUSPECTED without a leak at {rate * 1e3:.0f} mm/s"
    leaking = PneumaticDriver(PneumaticsConfig(), np.full(6, L_MIN + 0.5e-3), Faults(leak_tube=1))
    sweep(leaking, 0.02, 4.0)
    assert leaking.leak_suspected().tolist() == [False, True, False, False, False, False]


def test_stuck_sensor_is_detected_and_the_tube_stays_bounded_on_feedforward():
    driver = PneumaticDriver(PneumaticsConfig(), np.full(6, 0.1))
    driver.set_setpoint(np.full(6, 0.1))
    driver.set_faults(Faults(stuck_sensor_tube=1))
    run(driver, 0.2)
    frozen = driver.measured[1]
    driver.set_setpoint(np.full(6, 0.118))
    run(driver, 1.0)
    assert driver.sensor_stuck.tolist() == [False, True, False, False, False, False]
    assert driver.code() == DriverStatus.SENSOR_STUCK
    assert driver.measured[1] == frozen
    assert driver.bank.length[1] == pytest.approx(0.118, abs=0.1e-3)


def test_vent_mode_empties_the_chambers_and_hold_mode_keeps_the_pressures():
    vented = PneumaticDriver(QUIET, np.full(6, 0.11))
    vented.set_mode("vent")
    run(vented, 1.0)
    np.testing.assert_allclose(vented.bank.pressure, 0.0, atol=1.0)
    np.testing.assert_allclose(vented.bank.length, L_MIN, atol=1e-6)
    held = PneumaticDriver(QUIET, np.full(6, 0.11))
    before = held.bank.pressure.copy()
    held.set_mode("hold")
    run(held, 1.0)
    np.testing.assert_allclose(held.bank.pressure, before, rtol=1e-9)
    with pytest.raises(ValueError, match="driver mode"):
        held.set_mode("float")


# --- sensors and time ------------------------------------------------------------------------------
def test_sensor_noise_has_the_configured_spread_quantum_and_seed():
    config = replace(PneumaticsConfig(), noise_std_m=5e-5, quantization_m=1e-5, seed=7)
    a, b = PneumaticDriver(config), PneumaticDriver(config)
    other = PneumaticDriver(replace(config, seed=8))
    errors, readings, same, differs = [], [], True, False
    for _ in range(3000):
        for driver in (a, b, other):
            driver.advance(0.001)
        errors.append(a.measured - a.bank.length)
        readings.append(a.measured.copy())
        same &= bool(np.array_equal(a.measured, b.measured))
        differs |= not np.array_equal(a.measured, other.measured)
    assert np.std(np.asarray(errors)) == pytest.approx(5e-5, rel=0.05)
    quanta = np.asarray(readings) / 1e-5
    np.testing.assert_allclose(quanta, np.round(quanta), atol=1e-6)
    assert same and differs


def test_measured_rate_recovers_a_ramp_speed_through_the_sensor_noise():
    driver = PneumaticDriver(PneumaticsConfig(), np.full(6, 0.1))
    for k in range(150):  # 10 mm/s ramp, setpoints at 100 Hz
        driver.set_setpoint(np.full(6, 0.1 + 0.01 * k * 0.01), stamp_s=k * 0.01)
        run(driver, 0.01)
    # Line-fit noise: 0.05 mm · sqrt(12 / (50³ · 1 ms²)) = 0.49 mm/s per tube; 6 sigma = 3 mm/s.
    np.testing.assert_allclose(driver.measured_rate(), 0.01, atol=3e-3)
    assert abs(float(np.mean(driver.measured_rate())) - 0.01) < 1.5e-3


def test_advance_clamps_long_gaps_and_carries_partial_substeps():
    driver = PneumaticDriver(QUIET)
    assert driver.advance(5.0) == round(QUIET.max_elapsed_s / QUIET.substep_s)
    assert driver.advance(0.0006) == 0
    assert driver.advance(0.0006) == 1
    assert driver.advance(float("nan")) == 0
    assert driver.advance(-1.0) == 0


# --- the float fast path against the numpy reference ---------------------------------------------
_STATE = ("time_s", "measured", "rate", "accel", "integrator", "commanded", "reference", "saturated",
          "sensor_stuck", "_deficit", "_unchanged_s", "_pressure_at_change", "_detect_reading", "_history",
          "_history_index", "_substeps")
_BANK_STATE = ("pressure", "length", "sealed_pressure", "regulator_target", "supply")


def _assert_same_state(fast: PneumaticDriver, reference: PneumaticDriver) -> None:
    """Every state variable of the driver and both plants equal (to 1e-12 relative; today bit-identical:
    the same IEEE operations in the same order), and the same outputs (code, measured rate)."""
    pairs = [(name, getattr(fast, name), getattr(reference, name)) for name in _STATE]
    for bank in ("bank", "nominal"):
        a, b = getattr(fast, bank), getattr(reference, bank)
        pairs += [(f"{bank}.{name}", getattr(a, name), getattr(b, name)) for name in _BANK_STATE]
    for name, x, y in pairs:
        np.testing.assert_allclose(np.asarray(x, dtype=float), np.asarray(y, dtype=float), rtol=1e-12,
                                   atol=1e-15, err_msg=name)
    np.testing.assert_allclose(fast.measured_rate(), reference.measured_rate(), rtol=1e-12, atol=1e-15)
    assert fast.code() == reference.code()


@pytest.mark.parametrize("seed", range(8))
def test_float_substeps_equal_the_numpy_reference(seed):
    """PneumaticDriver's substeps in plain floats (the fast path) follow pneumatics_reference.ReferenceDriver
    (numpy, one substep at a time) over random runs: setpoints inside and outside the range, every mode,
    faults switched on and off (leak, stuck sensor, supply loss), elapsed times from 0 to beyond
    max_elapsed_s; with and without sensor noise, with and without transport delay and auto lead."""
    from cbha_kinematics.pneumatics_reference import ReferenceDriver

    rng = np.random.default_rng(seed)
    config = PneumaticsConfig()
    if seed % 3 == 1:
        config = replace(config, noise_std_m=0.0, stuck_detect_s=0.05)
    if seed % 4 == 2:
        config = replace(config, lead_time_s=0.03, transport_delay_s=0.0)
    if seed == 7:
        config = replace(config, quantization_m=0.0, kp_pa_per_m=4e7)  # saturating loop
    initial = rng.uniform(L_MIN, L_MAX, 6)
    fast, reference = PneumaticDriver(config, initial), ReferenceDriver(config, initial)
    codes = set()
    for _ in range(400):
        u = rng.random()
        if u < 0.3:
            setpoint = np.clip(0.1075 + 0.02 * rng.standard_normal(6), 0.08, 0.135)
            stamp = float(rng.uniform(0.0, 100.0))
            fast.set_setpoint(setpoint, stamp)
            reference.set_setpoint(setpoint, stamp)
        elif u < 0.32:
            mode = ("track", "hold", "vent")[int(rng.integers(3))]
            fast.set_mode(mode)
            reference.set_mode(mode)
        elif u < 0.34:
            faults = Faults(leak_tube=int(rng.integers(-1, 6)), leak_rate_per_s=float(rng.uniform(0.0, 5.0)),
                            stuck_sensor_tube=int(rng.integers(-1, 6)), supply_loss=bool(rng.random() < 0.3))
            fast.set_faults(faults)
            reference.set_faults(faults)
        elapsed = 0.005
        if rng.random() < 0.2:
            elapsed = float(rng.choice([0.0, 0.0004, 0.0051, 0.013, 0.3]))
        assert fast.advance(elapsed) == reference.advance(elapsed)
        _assert_same_state(fast, reference)
        codes.add(fast.code())
    assert len(codes) >= 3  # the run went through several conditions, not one steady state


def test_config_rejects_inconsistent_values_by_name():
    with pytest.raises(ValueError, match="regulator_tau_s"):
        PneumaticsConfig(regulator_tau_s=-0.05).validated()
    with pytest.raises(ValueError, match="supply_pressure_pa"):
        PneumaticsConfig(supply_pressure_pa=3.0e5).validated()
    with pytest.raises(ValueError, match="unknown pneumatics parameter"):
        PneumaticsConfig.from_parameters({"regulator_lag": 0.05})
    with pytest.raises(ValueError, match=r"fault\.leak_tube"):
        Faults(leak_tube=6).validated(6)


def test_yaml_defaults_equal_the_documented_dataclass_defaults():
    params = load_parameters("driver_node")
    assert PneumaticsConfig.from_parameters(subtree(params, "pneumatics")) == PneumaticsConfig()
    faults = subtree(params, "fault")
    assert Faults(**faults) == Faults()
