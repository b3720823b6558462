"""The pneumatic driver's substep written plainly in numpy over the tubes: the fast path's spec.

``pneumatics.PneumaticDriver._run_substeps`` runs the inner loop, the plant and the sensors in plain floats,
tube by tube over all substeps of one ``advance`` (the 1 kHz model was most of driver_node's Python: ~50 µs of
numpy call overhead per substep, docs/performance.md). ``ReferenceDriver`` is the same driver with the
substeps one at a time, as vectors: the inner loop below, ``TubeBank.step`` for the two plants and
``StringSensors.read`` for the sensors. test/test_pneumatics.py holds the two equal over random runs
(setpoints, modes, faults, elapsed times). It is not used at run time.

Per substep (module docstring of pneumatics.py for the model):

    rate  += α_r (rate_raw − rate),  accel += α_r ((rate − rate_prev)/Δt − accel)
    ref    = clip(l_sp + rate·min(age, T_x), l_min, l_max)     (l_sp, rate 0 when stale or no setpoint)
    p_ff   = p(clip(ref + T1·rate + T2·accel·[rate ≠ 0]))      inverse static model at the lead target
    e      = l_nominal − l_measured,  nominal plant ← p_ff
    p_cmd  = clip(p_ff + kp·e + I, 0, min(p_supply_set, p_supply)),  I += ki·e·Δt unless winding up
    plant ← p_cmd;  l_measured = sensor(l);  every DETECT_EVERY substeps: leak / stuck-sensor detectors
"""

from __future__ import annotations

import numpy as np

from .pneumatics import _NO_FAULTS, DETECT_EVERY, SATURATION_MARGIN_PA, PneumaticDriver, _clip


class ReferenceDriver(PneumaticDriver):
    """PneumaticDriver with its substeps in numpy, one at a time (the spec of the float fast path)."""

    def _run_substeps(self, steps: int) -> None:
        for _ in range(steps):
            self._substep()

    def _reference(self) -> tuple[np.ndarray, np.ndarray]:
        """Reference length now (setpoint extrapolated along its rate) and the rate used for the lead."""
        c = self.config
        if self.setpoint_time_s is None or self.stale():
            return self.setpoint.copy(), np.zeros(c.tube_count)
        ahead = min(self.setpoint_age_s(), self._interval_s)
        reference = _clip(self.setpoint + self.rate * ahead, c.length_min_m, c.length_max_m)
        return reference, self.rate.copy()

    def _substep(self) -> None:
        c = self.config
        dt = c.substep_s
        previous_rate = self.rate.copy()
        self.rate += self._alpha_rate * (self._rate_raw - self.rate)
        self.accel += self._alpha_rate * ((self.rate - previous_rate) / dt - self.accel)
        measured = self.measured
        if self.mode == "track":
            reference, rate = self._reference()
            self.reference = reference
            # The rate estimate lags the true rate by its filter plus half a setpoint interval (finite
            # difference of held samples): add that lag x T1 to the acceleration term.
            lead1, lead2 = self._lead1, self._lead2
            if lead2 > 0.0:
                lead2 += lead1 * (c.rate_filter_tau_s + 0.5 * self._setpoint_dt)
            lead = reference + lead1 * rate + lead2 * self.accel * (rate != 0.0)
            feedforward = self.static.pressure_for_length(lead)  # clips the lead target to [l_min, l_max]
            error = self.nominal.length - measured  # both at the previous substep's end
            self.nominal.step(feedforward, _NO_FAULTS)
            # A stuck sensor's tube runs on feedforward alone (its feedback would wind the loop up).
            error = np.where(self.sensor_stuck, 0.0, error)
            upper = min(c.supply_pressure_pa, self.bank.supply)
            unsaturated = feedforward + c.kp_pa_per_m * error + self.integrator
            command = _clip(unsaturated, 0.0, upper)
            high = unsaturated >= upper
            low = unsaturated <= 0.0
            # Reported saturation: the loop asks for > 1 kPa beyond a bound (holding l_max = 2 bar is not).
            margin = SATURATION_MARGIN_PA
            self.saturated = (unsaturated > upper + margin) | (unsaturated < -margin)
            # Anti-windup (conditional integration): no integration that pushes further into a limit.
            integrate = ~((high & (error > 0.0)) | (low & (error < 0.0)))
            increment = np.where(integrate, c.ki_pa_per_m_s * error * dt, 0.0)
            self.integrator = _clip(self.integrator + increment, -c.full_pressure_pa, c.full_pressure_pa)
            self.commanded = command
        elif self.mode == "vent":
            self.commanded = np.zeros(c.tube_count)
            self.saturated[:] = False
        else:  # hold: the regulators keep the last commands
            self.saturated[:] = False
        self.bank.step(self.commanded, self.faults)
        self.time_s += dt
        self.measured = self.sensors.read(self.bank.length, self.faults.stuck_sensor_tube)
        self._history[self._history_index] = self.measured
        self._history_index = (self._history_index + 1) % len(self._history)
        self._substeps += 1
        if self._substeps % DETECT_EVERY == 0:
            self._detect()

    def _detect(self) -> None:
        """Leak and stuck-sensor detection, every DETECT_EVERY substeps (their time scales are ~0.5 s)."""
        c = self.config
        deficit = self.bank.sealed_pressure - self.bank.pressure
        self._deficit += self._alpha_leak * (deficit - self._deficit)
        unchanged = self.measured == self._detect_reading
        self._detect_reading = self.measured
        moved = np.abs(self.bank.pressure - self._pressure_at_change) > 1.0e4
        self._pressure_at_change = np.where(unchanged, self._pressure_at_change, self.bank.pressure)
        self._unchanged_s = np.where(unchanged, self._unchanged_s + DETECT_EVERY * c.substep_s, 0.0)
        frozen = self._unchanged_s >= c.stuck_detect_s
        self.sensor_stuck = frozen & ((c.noise_std_m > 0.0) | moved) | (self.sensor_stuck & unchanged)

