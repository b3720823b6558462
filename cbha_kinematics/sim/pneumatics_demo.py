"""Setpoint -> measured-length tracking of the simulated tube bank (``pneumatics.PneumaticDriver``) for a
sinusoid: the table of docs/pneumatics.md (``python -m cbha_kinematics.sim.pneumatics_demo``) and its test."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..pneumatics import PneumaticDriver, PneumaticsConfig


@dataclass(frozen=True)
class SinusoidTracking:
    """Setpoint → measured-length tracking of a sinusoid (fit at the excitation frequency)."""

    label: str
    rms_error_m: float
    max_error_m: float
    gain: float
    phase_lag_rad: float
    delay_s: float


def sinusoid_tracking(config: PneumaticsConfig, *, amplitude_m: float = 0.015, omega_rad_s: float = 0.52,
                      duration_s: float = 24.0, setpoint_rate_hz: float = 100.0, settle_s: float = 2.0,
                      label: str = "", use_true_length: bool = False,
                      setpoint_noise_m: float = 0.0) -> SinusoidTracking:
    """Drive every tube with l_sp = mid + a·sin(ωt) sampled at ``setpoint_rate_hz`` and fit the response.

    The error is measured (string-sensor) length minus the continuous-time setpoint at the same instant,
    so the zero-order hold of the setpoint stream counts as lag. ``setpoint_noise_m`` adds white noise to
    each setpoint (an IK whose command carries measurement noise). Gain and phase come from a least-squares
    fit of a·sin + b·cos at ω (phase lag > 0: measured behind setpoint).
    """
    c = config
    mid = 0.5 * (c.length_min_m + c.length_max_m)
    driver = PneumaticDriver(c, np.full(c.tube_count, mid))
    rng = np.random.default_rng(1)
    period_steps = max(1, round(1.0 / (setpoint_rate_hz * c.substep_s)))
    total = round(duration_s / c.substep_s)
    times, desired, measured = [], [], []
    for k in range(total):
        t = k * c.substep_s
        if k % period_steps == 0:
            value = mid + amplitude_m * math.sin(omega_rad_s * t)
            noise = rng.normal(0.0, setpoint_noise_m, c.tube_count) if setpoint_noise_m > 0 else 0.0
            driver.set_setpoint(np.full(c.tube_count, value) + noise, stamp_s=t)
        driver.advance(c.substep_s)
        t_after = driver.time_s
        if t_after >= settle_s:
            times.append(t_after)
            desired.append(mid + amplitude_m * math.sin(omega_rad_s * t_after))
            measured.append((driver.bank.length if use_true_length else driver.measured)[0])
    t_arr = np.asarray(times)
    d_arr = np.asarray(desired)
    m_arr = np.asarray(measured)
    basis = np.column_stack([np.sin(omega_rad_s * t_arr), np.cos(omega_rad_s * t_arr), np.ones_like(t_arr)])
    (a, b, _), *_ = np.linalg.lstsq(basis, m_arr, rcond=None)
    gain = math.hypot(a, b) / amplitude_m
    phase_lag = -math.atan2(b, a)
    error = m_arr - d_arr
    return SinusoidTracking(label, float(np.sqrt(np.mean(error**2))), float(np.max(np.abs(error))), gain,
                          phase_lag, phase_lag / omega_rad_s)


def main() -> None:
    """Print the tracking table of docs/pneumatics.md: ``python -m cbha_kinematics.sim.pneumatics_demo``."""
    base = PneumaticsConfig()
    quiet = replace(base, noise_std_m=0.0, quantization_m=0.0)
    cases = [
        ("default (lead auto, PI, noise 0.05 mm)", base, False),
        ("default, true length (no sensor noise)", base, True),
        ("no noise/quantisation", quiet, False),
        ("first-order lead only (lead_time_s=0.075)", replace(quiet, lead_time_s=0.075), False),
        ("no lead (lead_time_s=0): the plant's lag shows", replace(quiet, lead_time_s=0.0), False),
    ]
    print("Setpoint → measured tube length, 0.52 rad/s sinusoid ±15 mm about 107.5 mm, setpoints at 100 Hz")
    header = ("case", "rms [mm]", "max [mm]", "gain", "lag [deg]", "delay [ms]")
    print(f"{header[0]:44s} " + " ".join(f"{h:>10s}" for h in header[1:]))
    for label, config, true_length in cases:
        r = sinusoid_tracking(config, label=label, use_true_length=true_length)
        print(f"{label:44s} {r.rms_error_m * 1e3:10.4f} {r.max_error_m * 1e3:10.4f} {r.gain:10.4f} "
              f"{math.degrees(r.phase_lag_rad):10.4f} {r.delay_s * 1e3:10.3f}")


if __name__ == "__main__":
    main()
