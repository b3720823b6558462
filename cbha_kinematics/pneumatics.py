"""Simulated pneumatic tube bank of the CBHA: the plant the driver node stands in for (pure: no rclpy).

Per tube (all vectorised over the n tubes, segment-major order as everywhere):

    length setpoint ──▶ inner length loop ──p_cmd──▶ transport delay ──▶ proportional regulator
      (clamped)         (feedforward from the        (d, default 5 ms)    (first-order lag tau = 50 ms,
                         inverse static model,                             slew limit, ≤ supply)
                         lead, PI + anti-windup)                                  │ chamber pressure p
                              ▲                                                   ▼
      string sensor ◀── tube length l ◀── mechanical lag (tau_mech = 20 ms) ◀── static model L(p)
      (noise, quantisation, stuck fault)

Where the numbers come from (docs/pneumatics.md has the full table):
- Tube length 90–125 mm, tube volume 1.52–2.046e5 mm³, compressor max 2 bar: the paper's Table 1 and §3.
- Regulator lag 50 ms, delay 5 ms, slew 20 bar/s, tau_mech 20 ms: assumed typical values of a small
  proportional pressure regulator (e.g. Festo VPPM class) driving a ~0.2 l chamber, as the issue asks.

The static model (``StaticTubeModel``) is derived from Table 1: the chamber volume is linear in length
between the table's end points, V(l) = V_min + s·(l − l_min); the cap area on which the pressure acts
is A(l) = V(l)/l (1689 mm² at 90 mm, 1637 mm² at 125 mm); a linear-elastic tube wall balances the
pressure force, p·A(l) = k·(l − l_min), with k chosen so that p_full = 2 bar gives l_max. Hence

    p(l) = k·l·(l − l_min) / V(l)          (inverse model, used by the feedforward)
    k·l² − (k·l_min + p·s)·l − p·(V_min − s·l_min) = 0   →   l(p) = larger root (forward model)

With a constant area (V_min/l_min = V_max/l_max) this reduces to the linear tube
l = l_min + (l_max − l_min)·p/p_full.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from enum import IntEnum
from typing import Any

import numpy as np

from .geometry import finite_array
from .parameters import defaults

# Table 1 of the paper and §3 (compressor), SI units.
TABLE1_LENGTH_MIN_M = 0.090
TABLE1_LENGTH_MAX_M = 0.125
COMPRESSOR_MAX_PA = 2.0e5  # "maximum allowable pressure of 2 bar" (gauge)
SATURATION_MARGIN_PA = 1.0e3
DETECT_EVERY = 10  # substeps between leak / stuck-sensor detector updates


class DriverStatus(IntEnum):
    """Driver status codes (diagnostics key 'code'); a higher value is the more severe condition."""

    OK = 0
    WAITING_FOR_SETPOINT = 1  # no setpoint yet: holding the initial lengths
    STALE_SETPOINT = 2  # newest setpoint older than the timeout: holding it, rate feedforward off
    SETPOINT_CLAMPED = 3  # a setpoint was outside [l_min, l_max]: clamped
    PRESSURE_SATURATED = 4  # a regulator command is at 0 or at the supply pressure
    INVALID_INPUT = 5  # NaN/Inf or wrong-sized setpoint rejected: holding the last valid one
    LEAK_SUSPECTED = 6  # chamber pressure persistently below that of a sealed chamber
    SENSOR_STUCK = 7  # a string sensor reading froze: that tube runs on feedforward only
    SUPPLY_LOSS = 8  # supply pressure below the minimum: chambers vent, tubes go to l_min
    DUPLICATE_COMMANDER = 9  # more than one (or a not allowed) publisher of length setpoints: holding


def _clip(x: np.ndarray | float, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """np.clip without its Python-level overhead (the 1 kHz loop calls this ~10 times per substep)."""
    return np.minimum(np.maximum(x, lo), hi)


def _lag_alpha(dt_s: float, tau_s: float) -> float:
    """Gain of a discrete first-order lag x += α·(target − x) over dt_s: α = 1 − e^(−dt/τ); τ = 0: α = 1."""
    return 1.0 - math.exp(-dt_s / tau_s) if tau_s > 0.0 else 1.0


# --- configuration ---------------------------------------------------------------------------------
# The defaults of the pneumatics.* and fault.* parameters: schema/driver_node.yaml, their one home.
_PNEUMATICS_DEFAULTS = defaults("driver_node", "pneumatics")
_FAULT_DEFAULTS = defaults("driver_node", "fault")


@dataclass(frozen=True)
class PneumaticsConfig:
    """Every number of the plant, inner loop and sensors (the driver_node's pneumatics.* parameters)."""

    tube_count: int = 6
    length_min_m: float = TABLE1_LENGTH_MIN_M
    length_max_m: float = TABLE1_LENGTH_MAX_M
    # Static model (Table 1 volumes at l_min / l_max; full_pressure_pa gives l_max at rest).
    volume_min_m3: float = _PNEUMATICS_DEFAULTS["volume_min_m3"]
    volume_max_m3: float = _PNEUMATICS_DEFAULTS["volume_max_m3"]
    full_pressure_pa: float = _PNEUMATICS_DEFAULTS["full_pressure_pa"]
    # Supply (compressor) and regulator.
    supply_pressure_pa: float = _PNEUMATICS_DEFAULTS["supply_pressure_pa"]
    supply_tau_s: float = _PNEUMATICS_DEFAULTS["supply_tau_s"]
    supply_min_pa: float = _PNEUMATICS_DEFAULTS["supply_min_pa"]
    regulator_tau_s: float = _PNEUMATICS_DEFAULTS["regulator_tau_s"]
    transport_delay_s: float = _PNEUMATICS_DEFAULTS["transport_delay_s"]
    slew_rate_pa_s: float = _PNEUMATICS_DEFAULTS["slew_rate_pa_s"]
    mechanical_tau_s: float = _PNEUMATICS_DEFAULTS["mechanical_tau_s"]
    substep_s: float = _PNEUMATICS_DEFAULTS["substep_s"]
    max_elapsed_s: float = _PNEUMATICS_DEFAULTS["max_elapsed_s"]
    # Inner length loop.
    kp_pa_per_m: float = _PNEUMATICS_DEFAULTS["kp_pa_per_m"]
    ki_pa_per_m_s: float = _PNEUMATICS_DEFAULTS["ki_pa_per_m_s"]
    lead_time_s: float = _PNEUMATICS_DEFAULTS["lead_time_s"]
    rate_filter_tau_s: float = _PNEUMATICS_DEFAULTS["rate_filter_tau_s"]
    velocity_window_s: float = _PNEUMATICS_DEFAULTS["velocity_window_s"]
    max_setpoint_rate_m_s: float = _PNEUMATICS_DEFAULTS["max_setpoint_rate_m_s"]
    max_extrapolation_s: float = _PNEUMATICS_DEFAULTS["max_extrapolation_s"]
    setpoint_timeout_s: float = _PNEUMATICS_DEFAULTS["setpoint_timeout_s"]
    # String sensors.
    noise_std_m: float = _PNEUMATICS_DEFAULTS["noise_std_m"]
    quantization_m: float = _PNEUMATICS_DEFAULTS["quantization_m"]
    seed: int = _PNEUMATICS_DEFAULTS["seed"]
    # Fault detection.
    leak_detect_pa: float = _PNEUMATICS_DEFAULTS["leak_detect_pa"]
    leak_detect_tau_s: float = _PNEUMATICS_DEFAULTS["leak_detect_tau_s"]
    stuck_detect_s: float = _PNEUMATICS_DEFAULTS["stuck_detect_s"]

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any], **overrides: Any) -> PneumaticsConfig:
        """Build from the 'pneumatics.*' keys without the prefix; unknown keys raise ValueError."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(params) - names)
        if unknown:
            raise ValueError(f"unknown pneumatics parameter(s): {', '.join(unknown)}")
        values = {**params, **overrides}
        ints = {name for name, value in vars(cls()).items() if type(value) is int}  # one default instance
        converted: dict[str, Any] = {k: (int(v) if k in ints else float(v)) for k, v in values.items()}
        return cls(**converted).validated()

    def validated(self) -> PneumaticsConfig:
        """Self, or ValueError naming the first inconsistent value."""
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"pneumatics.{f.name}: {value} is not finite")
        positive = ("volume_min_m3", "volume_max_m3", "full_pressure_pa", "regulator_tau_s", "substep_s",
                    "slew_rate_pa_s", "supply_tau_s", "max_elapsed_s", "leak_detect_tau_s", "stuck_detect_s")
        for name in positive:
            if getattr(self, name) <= 0.0:
                raise ValueError(f"pneumatics.{name}: must be > 0, got {getattr(self, name)}")
        non_negative = ("transport_delay_s", "mechanical_tau_s", "kp_pa_per_m", "ki_pa_per_m_s",
                        "rate_filter_tau_s", "velocity_window_s", "max_setpoint_rate_m_s",
                        "max_extrapolation_s", "noise_std_m", "quantization_m", "supply_min_pa",
                        "setpoint_timeout_s", "leak_detect_pa")
        for name in non_negative:
            if getattr(self, name) < 0.0:
                raise ValueError(f"pneumatics.{name}: must be >= 0, got {getattr(self, name)}")
        if self.tube_count < 1:
            raise ValueError(f"pneumatics.tube_count: must be >= 1, got {self.tube_count}")
        if not 0.0 < self.length_min_m < self.length_max_m:
            raise ValueError(
                f"tube length limits: need 0 < min < max, got {self.length_min_m}, {self.length_max_m}")
        if not 0.0 < self.supply_pressure_pa <= COMPRESSOR_MAX_PA:
            raise ValueError(f"pneumatics.supply_pressure_pa: must be in (0, {COMPRESSOR_MAX_PA}] Pa "
                             f"(the compressor's 2 bar), got {self.supply_pressure_pa}")
        if self.substep_s > 0.01:
            raise ValueError(f"pneumatics.substep_s: at most 0.01 s (accuracy), got {self.substep_s}")
        return self

    @property
    def effective_lead_s(self) -> float:
        """Lead time of the inner loop: the sum of the plant's lags unless set explicitly."""
        if self.lead_time_s >= 0.0:
            return self.lead_time_s
        return self.regulator_tau_s + self.mechanical_tau_s + self.transport_delay_s

    @property
    def effective_lead2_s2(self) -> float:
        """Second-order lead [s²] (auto mode only): 1/((1+sτ1)(1+sτ2)e^{-sd}) ≈ 1 + s·T1 + s²·T2, with
        T1 = τ1 + τ2 + d and T2 = τ1·τ2 + d·(τ1 + τ2) + d²/2 (Taylor expansion of the inverse plant)."""
        if self.lead_time_s >= 0.0:
            return 0.0
        t1, t2, d = self.regulator_tau_s, self.mechanical_tau_s, self.transport_delay_s
        return t1 * t2 + d * (t1 + t2) + 0.5 * d * d


@dataclass
class Faults:
    """Injected faults (the driver node's fault.* parameters); tube indices are 0-based, -1 = none."""

    leak_tube: int = _FAULT_DEFAULTS["leak_tube"]
    leak_rate_per_s: float = _FAULT_DEFAULTS["leak_rate_per_s"]
    stuck_sensor_tube: int = _FAULT_DEFAULTS["stuck_sensor_tube"]
    supply_loss: bool = _FAULT_DEFAULTS["supply_loss"]

    def validated(self, tube_count: int) -> Faults:
        for name in ("leak_tube", "stuck_sensor_tube"):
            index = getattr(self, name)
            if not -1 <= index < tube_count:
                raise ValueError(f"fault.{name}: {index} is not -1 (none) or a tube 0..{tube_count - 1}")
        if not (math.isfinite(self.leak_rate_per_s) and 0.0 <= self.leak_rate_per_s <= 100.0):
            raise ValueError(f"fault.leak_rate_per_s: must be in [0, 100] 1/s, got {self.leak_rate_per_s}")
        return self


_NO_FAULTS = Faults()


# --- static model --------------------------------------------------------------------------------
class StaticTubeModel:
    """Rest length of a tube as a function of chamber gauge pressure, and its inverse (module docstring)."""

    def __init__(self, length_min_m: float, length_max_m: float, volume_min_m3: float, volume_max_m3: float,
                 full_pressure_pa: float) -> None:
        if not 0.0 < length_min_m < length_max_m:
            raise ValueError(f"static model: need 0 < l_min < l_max, got {length_min_m}, {length_max_m}")
        if volume_min_m3 <= 0.0 or volume_max_m3 <= 0.0 or full_pressure_pa <= 0.0:
            raise ValueError("static model: volumes and full pressure must be > 0")
        self.l_min = float(length_min_m)
        self.l_max = float(length_max_m)
        self.v_min = float(volume_min_m3)
        self.p_full = float(full_pressure_pa)
        self.slope = (volume_max_m3 - volume_min_m3) / (length_max_m - length_min_m)  # dV/dl [m²]
        self.stiffness = full_pressure_pa * volume_max_m3 / (length_max_m * (length_max_m - length_min_m))

    def volume(self, length_m: np.ndarray | float) -> np.ndarray:
        """Chamber volume [m³], linear between the Table 1 end points."""
        return self.v_min + self.slope * (np.asarray(length_m, dtype=float) - self.l_min)

    def pressure_for_length(self, length_m: np.ndarray | float) -> np.ndarray:
        """Inverse model p(l) = k·l·(l − l_min)/V(l) [Pa]; l is clipped to [l_min, l_max]."""
        length = _clip(np.asarray(length_m, dtype=float), self.l_min, self.l_max)
        return self.stiffness * length * (length - self.l_min) / self.volume(length)

    def rest_length(self, pressure_pa: np.ndarray | float) -> np.ndarray:
        """Forward model l(p) [m]: the larger root of k·l² − (k·l_min + p·s)·l − p·(V_min − s·l_min) = 0."""
        p = np.maximum(np.asarray(pressure_pa, dtype=float), 0.0)
        k = self.stiffness
        b = k * self.l_min + p * self.slope
        c = p * (self.v_min - self.slope * self.l_min)
        return (b + np.sqrt(b * b + 4.0 * k * c)) / (2.0 * k)


# --- plant ---------------------------------------------------------------------------------------
class TubeBank:
    """Supply, regulators (delay, lag, slew), chambers (leak), tubes (static model + mechanical lag)."""

    def __init__(self, config: PneumaticsConfig, static: StaticTubeModel,
                 initial_lengths: np.ndarray) -> None:
        self.config = config
        self.static = static
        lengths = _clip(np.asarray(initial_lengths, dtype=float), config.length_min_m, config.length_max_m)
        self.pressure = static.pressure_for_length(lengths)
        self.length = static.rest_length(self.pressure)
        self.supply = float(config.supply_pressure_pa)
        self.regulator_target = self.pressure.copy()  # what the regulators aim at now (delayed, ≤ supply)
        # The chamber pressures the same regulators would give sealed chambers (no leak): the leak
        # detector's reference, so the regulator's own lag during fast moves is not taken for a leak.
        self.sealed_pressure = self.pressure.copy()
        # Transport delay: per tube, the commands of the last delay_steps substeps, oldest first (float
        # lists: PneumaticDriver's float substeps use them as they are).
        delay_steps = round(config.transport_delay_s / config.substep_s)
        self._delay_lines: list[list[float]] = [[p] * delay_steps for p in self.pressure.tolist()]
        self._alpha = _lag_alpha(config.substep_s, config.regulator_tau_s)
        self._alpha_mech = _lag_alpha(config.substep_s, config.mechanical_tau_s)
        self._alpha_supply = _lag_alpha(config.substep_s, config.supply_tau_s)
        self._max_step_pa = config.slew_rate_pa_s * config.substep_s

    def step(self, commanded_pa: np.ndarray, faults: Faults) -> None:
        """Advance one substep (config.substep_s) with the regulator commands ``commanded_pa``."""
        c = self.config
        supply_goal = 0.0 if faults.supply_loss else c.supply_pressure_pa
        self.supply += self._alpha_supply * (supply_goal - self.supply)
        commands = np.asarray(commanded_pa, dtype=float).tolist()
        for line, command in zip(self._delay_lines, commands, strict=True):
            line.append(command)
        delayed = np.array([line.pop(0) for line in self._delay_lines])  # the command of delay_steps ago
        self.regulator_target = _clip(delayed, 0.0, self.supply)
        change = _clip(self._alpha * (self.regulator_target - self.pressure), -self._max_step_pa,
                         self._max_step_pa)
        self.pressure = self.pressure + change
        sealed_change = _clip(self._alpha * (self.regulator_target - self.sealed_pressure),
                              -self._max_step_pa, self._max_step_pa)
        self.sealed_pressure = _clip(self.sealed_pressure + sealed_change, 0.0, self.supply)
        if faults.leak_tube >= 0:
            self.pressure[faults.leak_tube] *= math.exp(-faults.leak_rate_per_s * c.substep_s)
        # A chamber above the supply flows back through the regulator: never above supply, never below 0.
        self.pressure = _clip(self.pressure, 0.0, self.supply)
        rest = self.static.rest_length(self.pressure)
        self.length = self.length + self._alpha_mech * (rest - self.length)


class StringSensors:
    """String-encoder readings: true length + Gaussian noise, quantised; a stuck sensor freezes."""

    def __init__(self, config: PneumaticsConfig) -> None:
        self.noise_std = config.noise_std_m
        self.quantum = config.quantization_m
        self.rng = np.random.default_rng(config.seed)
        self.reading = np.zeros(config.tube_count)
        self._stuck_tube = -1
        self._block = np.zeros((0, config.tube_count))  # noise drawn 1000 substeps at a time (speed)
        self._rows: list[list[float]] | None = None  # _block as float rows (noise_rows), made on first use
        self._next = 0

    def _noise(self, n: int) -> np.ndarray:
        if self._next >= len(self._block):
            self._block = self.rng.normal(0.0, self.noise_std, (1000, n))
            self._rows = None
            self._next = 0
        self._next += 1
        return self._block[self._next - 1]

    def noise_rows(self, count: int, n: int) -> list[list[float]]:
        """The noise of the next ``count`` readings as float rows: the same draws, in the same order, as
        ``count`` calls of ``read`` take (PneumaticDriver's float substeps)."""
        rows: list[list[float]] = []
        while len(rows) < count:
            if self._next >= len(self._block):
                self._block = self.rng.normal(0.0, self.noise_std, (1000, n))
                self._rows = None
                self._next = 0
            if self._rows is None:
                self._rows = self._block.tolist()
            take = min(count - len(rows), len(self._block) - self._next)
            rows.extend(self._rows[self._next:self._next + take])
            self._next += take
        return rows

    def read(self, true_lengths: np.ndarray, stuck_tube: int) -> np.ndarray:
        raw = true_lengths + self._noise(len(true_lengths)) if self.noise_std > 0 else true_lengths.copy()
        if self.quantum > 0.0:
            raw = np.round(raw / self.quantum) * self.quantum
        if stuck_tube >= 0 and stuck_tube == self._stuck_tube:
            raw[stuck_tube] = self.reading[stuck_tube]
        self._stuck_tube = stuck_tube
        self.reading = raw
        return raw.copy()


# --- inner loop ----------------------------------------------------------------------------------
@dataclass
class SetpointResult:
    """What ``PneumaticDriver.set_setpoint`` did with one setpoint array."""

    applied: np.ndarray
    below: np.ndarray  # per tube: the request was below l_min (clamped up)
    above: np.ndarray  # per tube: the request was above l_max (clamped down)

    @property
    def clamped(self) -> bool:
        return bool(self.below.any() or self.above.any())


@dataclass
class TubeStatus:
    """Per-tube condition flags, for diagnostics."""

    clamped_low: np.ndarray
    clamped_high: np.ndarray
    saturated: np.ndarray
    leak_suspected: np.ndarray
    sensor_stuck: np.ndarray


@dataclass
class DriverSnapshot:
    """Everything the node publishes for one sample (SI units)."""

    time_s: float
    measured_lengths: np.ndarray
    measured_rates: np.ndarray
    true_lengths: np.ndarray
    pressures: np.ndarray
    commanded_pressures: np.ndarray
    supply_pressure: float
    reference_lengths: np.ndarray
    setpoint_age_s: float
    code: DriverStatus
    tubes: TubeStatus = field(repr=False)


class PneumaticDriver:
    """Tube bank + sensors + inner length loop, advanced in fixed substeps by measured elapsed time."""

    def __init__(self, config: PneumaticsConfig, initial_lengths: Sequence[float] | np.ndarray | None = None,
                 faults: Faults | None = None) -> None:
        self.config = config.validated()
        c = self.config
        n = c.tube_count
        if initial_lengths is None:
            initial = np.full(n, 0.5 * (c.length_min_m + c.length_max_m))
        else:
            initial = finite_array(initial_lengths, c.tube_count, "initial lengths")
        self.static = StaticTubeModel(c.length_min_m, c.length_max_m, c.volume_min_m3, c.volume_max_m3,
                                      c.full_pressure_pa)
        self.bank = TubeBank(c, self.static, initial)
        # Reference model: the nominal (fault-free) plant driven by the feedforward alone. The PI acts on
        # its length minus the measured one, so it corrects disturbances (leak, model error) but does not
        # fight the feedforward during fast setpoint changes (no overshoot on steps).
        self.nominal = TubeBank(c, self.static, initial)
        self.sensors = StringSensors(c)
        self.faults = (faults or Faults()).validated(n)
        self.time_s = 0.0
        self.mode = "track"  # "track" (inner loop), "hold" (commands frozen), "vent" (commands 0)
        self.setpoint = _clip(initial, c.length_min_m, c.length_max_m)
        self.setpoint_time_s: float | None = None  # model time of the newest setpoint (None: none yet)
        self._setpoint_stamp_s: float | None = None
        self._interval_s = c.max_extrapolation_s
        self._setpoint_dt = 0.0  # interval between the last two setpoints [s]
        self.rate = np.zeros(n)
        self.accel = np.zeros(n)  # low-passed derivative of the rate estimate [m/s²]
        self.integrator = np.zeros(n)
        self.commanded = self.bank.pressure.copy()
        self.reference = self.setpoint.copy()
        self.clamped_low = np.zeros(n, dtype=bool)
        self.clamped_high = np.zeros(n, dtype=bool)
        self.saturated = np.zeros(n, dtype=bool)
        self.invalid_count = 0
        self._deficit = np.zeros(n)
        self._unchanged_s = np.zeros(n)
        self._pressure_at_change = self.bank.pressure.copy()
        self.sensor_stuck = np.zeros(n, dtype=bool)
        self.measured = self.sensors.read(self.bank.length, self.faults.stuck_sensor_tube)
        # Length rate from a least-squares line through the last velocity_window_s of readings [m/s].
        window = max(2, round(c.velocity_window_s / c.substep_s))
        self._history = np.repeat(self.measured[None, :], window, axis=0)
        self._history_index = 0
        k = np.arange(window) - 0.5 * (window - 1)
        self._slope_weights = k / (np.sum(k * k) * c.substep_s)
        self._alpha_rate = _lag_alpha(c.substep_s, c.rate_filter_tau_s)
        self._alpha_leak = _lag_alpha(DETECT_EVERY * c.substep_s, c.leak_detect_tau_s)
        self._substeps = 0
        self._detect_reading = self.measured.copy()
        self._rate_raw = np.zeros(n)
        self._carry_s = 0.0
        self._lead1, self._lead2 = c.effective_lead_s, c.effective_lead2_s2

    # -- inputs --
    def set_setpoint(self, lengths: Sequence[float] | np.ndarray,
                     stamp_s: float | None = None) -> SetpointResult:
        """Accept a length setpoint [m] arriving now (model time); clamp to the tube range.

        ``stamp_s`` (the message's header stamp, any clock) gives the rate estimate its time base when
        it increases between setpoints; else the arrival times are used. Raises ValueError (and keeps
        the previous setpoint) on a wrong size or NaN/Inf.
        """
        c = self.config
        try:
            requested = finite_array(lengths, c.tube_count, "length setpoint")
        except ValueError:
            self.invalid_count += 1
            raise
        applied = _clip(requested, c.length_min_m, c.length_max_m)
        result = SetpointResult(applied, requested < c.length_min_m, requested > c.length_max_m)
        now = self.time_s
        if self.setpoint_time_s is not None:
            dt = now - self.setpoint_time_s
            previous_stamp = self._setpoint_stamp_s
            if stamp_s is not None and previous_stamp is not None and 1e-4 < stamp_s - previous_stamp < 1.0:
                dt = stamp_s - previous_stamp
            if 1e-4 < dt < c.setpoint_timeout_s:
                self._rate_raw = _clip((applied - self.setpoint) / dt, -c.max_setpoint_rate_m_s,
                                         c.max_setpoint_rate_m_s)
                self._interval_s = min(1.5 * dt, c.max_extrapolation_s)
                self._setpoint_dt = dt
            else:
                self._rate_raw = np.zeros(c.tube_count)
        self.setpoint = applied
        self.setpoint_time_s = now
        self._setpoint_stamp_s = stamp_s
        self.clamped_low = result.below
        self.clamped_high = result.above
        return result

    def set_faults(self, faults: Faults) -> None:
        self.faults = faults.validated(self.config.tube_count)
        if faults.stuck_sensor_tube < 0:
            self.sensor_stuck[:] = False
            self._unchanged_s[:] = 0.0

    def set_mode(self, mode: str) -> None:
        """'track' (inner loop on), 'hold' (keep the last regulator commands) or 'vent' (commands → 0)."""
        if mode not in ("track", "hold", "vent"):
            raise ValueError(f"driver mode: expected track, hold or vent, got {mode!r}")
        if mode == "track" and self.mode != "track":
            # Bumpless: restart from the measured state, the integrator reset.
            self.setpoint = _clip(self.measured, self.config.length_min_m, self.config.length_max_m)
            self.setpoint_time_s = None
            self.rate[:] = 0.0
            self.accel[:] = 0.0
            self._rate_raw[:] = 0.0
            self.integrator[:] = 0.0
            self.nominal = TubeBank(self.config, self.static, self.setpoint)
        self.mode = mode

    # -- status --
    def setpoint_age_s(self) -> float:
        return math.inf if self.setpoint_time_s is None else self.time_s - self.setpoint_time_s

    def stale(self) -> bool:
        return self.setpoint_time_s is not None and self.setpoint_age_s() > self.config.setpoint_timeout_s

    def leak_suspected(self) -> np.ndarray:
        return self._deficit > self.config.leak_detect_pa

    def supply_lost(self) -> bool:
        return self.bank.supply < self.config.supply_min_pa

    def code(self) -> DriverStatus:
        """The most severe current condition (INVALID_INPUT is reported by the caller, per message)."""
        if self.supply_lost():
            return DriverStatus.SUPPLY_LOSS
        if self.sensor_stuck.any():
            return DriverStatus.SENSOR_STUCK
        if self.leak_suspected().any():
            return DriverStatus.LEAK_SUSPECTED
        if self.saturated.any():
            return DriverStatus.PRESSURE_SATURATED
        if self.clamped_low.any() or self.clamped_high.any():
            return DriverStatus.SETPOINT_CLAMPED
        if self.stale():
            return DriverStatus.STALE_SETPOINT
        if self.setpoint_time_s is None:
            return DriverStatus.WAITING_FOR_SETPOINT
        return DriverStatus.OK

    # -- time --
    def advance(self, elapsed_s: float) -> int:
        """Advance the model by ``elapsed_s`` (clamped to [0, max_elapsed_s]) in whole substeps.

        The remainder below one substep carries over to the next call, so the model time follows the
        wall clock exactly on average. Returns the number of substeps taken.
        """
        c = self.config
        if not math.isfinite(elapsed_s):
            elapsed_s = 0.0
        self._carry_s += min(max(elapsed_s, 0.0), c.max_elapsed_s)
        steps = int(self._carry_s / c.substep_s + 1e-9)
        self._carry_s -= steps * c.substep_s
        if steps:
            self._run_substeps(steps)
        return steps

    def _run_substeps(self, steps: int) -> None:
        """``steps`` substeps of the inner loop, the plant and the sensors, in plain floats, tube by tube.

        The equations are those of ``pneumatics_reference.ReferenceDriver._substep`` (numpy over the tubes,
        one substep at a time: the readable spec; test_pneumatics holds the two equal over random runs).
        The tubes are coupled only through scalars: the model time (the setpoint's age), the supply
        pressures and the sensors' noise draws. Those are computed for all ``steps`` substeps first; then
        each tube runs the ``steps`` substeps with its state in local variables, and the arrays are written
        back at the end. The plant and the nominal plant share ``plant_substep``. A substep of six tubes
        with its setpoint handling costs ~23 µs of CPU so, the numpy reference ~115 µs (2026-12-23, load
        0.7: a 10 ms advance per setpoint, best of 7 runs of 2000; mostly the call overhead of ~40
        operations on 6-vectors there). Clipping is written ``lo if x < lo else x``, which is
        np.maximum's rule (NaN stays NaN), so the operations and their order are the reference's.
        """
        c = self.config
        n = c.tube_count
        dt = c.substep_s
        bank, nominal, sensors, faults = self.bank, self.nominal, self.sensors, self.faults
        track, vent = self.mode == "track", self.mode == "vent"
        l_min, l_max = c.length_min_m, c.length_max_m
        static = self.static
        k_stiff, slope, v_min = static.stiffness, static.slope, static.v_min
        k_lmin = k_stiff * static.l_min  # rest_length: b = k·l_min + p·s, c = p·(V_min − s·l_min)
        c_coef = static.v_min - static.slope * static.l_min
        k4, k2 = 4.0 * k_stiff, 2.0 * k_stiff
        alpha_rate = self._alpha_rate
        alpha, alpha_mech, max_step = bank._alpha, bank._alpha_mech, bank._max_step_pa
        kp, ki, full = c.kp_pa_per_m, c.ki_pa_per_m_s, c.full_pressure_pa
        margin = SATURATION_MARGIN_PA
        lead1, lead2 = self._lead1, self._lead2
        if lead2 > 0.0:
            lead2 += lead1 * (c.rate_filter_tau_s + 0.5 * self._setpoint_dt)
        noisy, quantum = sensors.noise_std > 0, sensors.quantum
        leak_factor = math.exp(-faults.leak_rate_per_s * c.substep_s)
        nominal_leak_factor = math.exp(-_NO_FAULTS.leak_rate_per_s * c.substep_s)
        alpha_leak, detect_dt, stuck_after = self._alpha_leak, DETECT_EVERY * c.substep_s, c.stuck_detect_s
        noise_positive = c.noise_std_m > 0.0

        # Per substep: the extrapolation time of the setpoint (None: none, or stale), the supply pressures
        # (plant, and the nominal plant of the reference model), the noise draws, detector turns.
        aheads: list[float | None] = []
        uppers: list[float] = []  # regulator command limit: min(supply setting, plant supply before its step)
        supplies: list[float] = []  # plant supply after its step
        nominal_supplies: list[float] = []
        t = self.time_s
        setpoint_time, timeout, interval = self.setpoint_time_s, c.setpoint_timeout_s, self._interval_s
        supply, nominal_supply = bank.supply, nominal.supply
        alpha_supply = bank._alpha_supply
        goal = 0.0 if faults.supply_loss else c.supply_pressure_pa
        nominal_goal = 0.0 if _NO_FAULTS.supply_loss else c.supply_pressure_pa
        for _ in range(steps):
            age = math.inf if setpoint_time is None else t - setpoint_time
            fresh = setpoint_time is not None and not age > timeout
            aheads.append(min(age, interval) if fresh else None)
            if track:
                uppers.append(min(c.supply_pressure_pa, supply))
                nominal_supply += alpha_supply * (nominal_goal - nominal_supply)
                nominal_supplies.append(nominal_supply)
            supply += alpha_supply * (goal - supply)
            supplies.append(supply)
            t += dt
        noise = sensors.noise_rows(steps, n) if noisy else []
        detect = [(self._substeps + k + 1) % DETECT_EVERY == 0 for k in range(steps)]
        rate, accel, rate_raw = self.rate.tolist(), self.accel.tolist(), self._rate_raw.tolist()
        measured, setpoint = self.measured.tolist(), self.setpoint.tolist()
        reference = self.reference.tolist()
        integrator, commanded = self.integrator.tolist(), np.asarray(self.commanded, dtype=float).tolist()
        saturated, stuck_flags = self.saturated.tolist(), self.sensor_stuck.tolist()
        deficits, unchanged_times = self._deficit.tolist(), self._unchanged_s.tolist()
        pressures_at_change = self._pressure_at_change.tolist()
        detect_readings = self._detect_reading.tolist()
        b_p, b_l, b_s, b_t = (bank.pressure.tolist(), bank.length.tolist(), bank.sealed_pressure.tolist(),
                              bank.regulator_target.tolist())
        b_delay = bank._delay_lines  # updated in place
        if track:
            n_p, n_l, n_s, n_t = (nominal.pressure.tolist(), nominal.length.tolist(),
                                  nominal.sealed_pressure.tolist(), nominal.regulator_target.tolist())
            n_delay = nominal._delay_lines
        readings = sensors.reading.tolist()
        stuck_tube = faults.stuck_sensor_tube
        was_stuck_tube = sensors._stuck_tube
        history: list[list[float]] = []  # per tube, the reading of every substep

        def plant_substep(line: list[float], command: float, supply_now: float, pressure: float,
                          sealed: float, length: float, leak: bool, leak_factor_now: float
                          ) -> tuple[float, float, float, float]:
            """TubeBank.step for one tube and one substep (the plant, and the nominal plant of the reference
            model): transport delay (``line``, updated in place), regulator lag and slew, leak, static model,
            tube lag -> (regulator target, pressure [Pa], sealed pressure [Pa], length [m])."""
            line.append(command)
            delayed = line.pop(0)
            x = 0.0 if delayed < 0.0 else delayed
            target = supply_now if x > supply_now else x
            change = alpha * (target - pressure)
            change = -max_step if change < -max_step else change
            change = max_step if change > max_step else change
            pressure = pressure + change
            change = alpha * (target - sealed)
            change = -max_step if change < -max_step else change
            change = max_step if change > max_step else change
            x = sealed + change
            x = 0.0 if x < 0.0 else x
            sealed = supply_now if x > supply_now else x
            if leak:
                pressure *= leak_factor_now
            pressure = 0.0 if pressure < 0.0 else pressure
            pressure = supply_now if pressure > supply_now else pressure
            p = 0.0 if pressure < 0.0 else pressure
            b = k_lmin + p * slope
            d = b * b + k4 * (p * c_coef)
            length = length + alpha_mech * ((b + (math.sqrt(d) if d >= 0.0 else math.nan)) / k2 - length)
            return target, pressure, sealed, length

        for i in range(n):
            r, a, r_raw, m, sp = rate[i], accel[i], rate_raw[i], measured[i], setpoint[i]
            ref, integ, cmd = reference[i], integrator[i], commanded[i]
            sat, stuck = saturated[i], stuck_flags[i]
            deficit, unchanged_s = deficits[i], unchanged_times[i]
            p_change, det_reading = pressures_at_change[i], detect_readings[i]
            bp, bl, bs, bt, bdl = b_p[i], b_l[i], b_s[i], b_t[i], b_delay[i]
            if track:
                np_, nl, ns, nt, ndl = n_p[i], n_l[i], n_s[i], n_t[i], n_delay[i]
            leaks = faults.leak_tube == i
            nominal_leaks = _NO_FAULTS.leak_tube == i
            frozen_sensor = stuck_tube == i
            reading = readings[i]
            trace: list[float] = []
            for k in range(steps):
                previous = r
                r = r + alpha_rate * (r_raw - r)
                a = a + alpha_rate * ((r - previous) / dt - a)
                if track:
                    # Reference: the setpoint extrapolated along its rate (not when stale or none yet).
                    ahead = aheads[k]
                    if ahead is None:
                        ref, r_used = sp, 0.0
                    else:
                        x = sp + r * ahead
                        x = l_min if x < l_min else x
                        ref = l_max if x > l_max else x
                        r_used = r
                    lead = ref + lead1 * r_used + lead2 * a * (r_used != 0.0)
                    # Feedforward: the inverse static model at the lead target (clipped to the range).
                    x = l_min if lead < l_min else lead
                    x = l_max if x > l_max else x
                    ff = k_stiff * x * (x - l_min) / (v_min + slope * (x - l_min))
                    e = nl - m  # both at the previous substep's end
                    # The nominal plant (TubeBank.step with no faults) driven by the feedforward.
                    nt, np_, ns, nl = plant_substep(ndl, ff, nominal_supplies[k], np_, ns, nl, nominal_leaks,
                                                    nominal_leak_factor)
                    # PI on the reference model's length minus the measured one, anti-windup.
                    if stuck:
                        e = 0.0
                    upper = uppers[k]
                    u = ff + kp * e + integ
                    x = 0.0 if u < 0.0 else u
                    cmd = upper if x > upper else x
                    sat = u > upper + margin or u < -margin
                    winding_up = (u >= upper and e > 0.0) or (u <= 0.0 and e < 0.0)  # conditional integration
                    x = integ + (0.0 if winding_up else ki * e * dt)
                    x = -full if x < -full else x
                    integ = full if x > full else x
                elif vent:
                    cmd, sat = 0.0, False
                else:  # hold: the regulators keep the last commands
                    sat = False
                # The plant (TubeBank.step): delay, regulator lag and slew, leak, static model, tube lag.
                bt, bp, bs, bl = plant_substep(bdl, cmd, supplies[k], bp, bs, bl, leaks, leak_factor)
                # String sensor (StringSensors.read): noise, quantisation, a stuck one repeats itself.
                x = bl + noise[k][i] if noisy else bl
                if quantum > 0.0:
                    x = round(x / quantum) * quantum
                if frozen_sensor and (k > 0 or was_stuck_tube == i):
                    x = reading
                reading = m = x
                trace.append(m)
                if detect[k]:  # ReferenceDriver._detect for this tube
                    deficit = deficit + alpha_leak * ((bs - bp) - deficit)
                    unchanged = m == det_reading
                    det_reading = m
                    moved = abs(bp - p_change) > 1.0e4
                    p_change = p_change if unchanged else bp
                    unchanged_s = unchanged_s + detect_dt if unchanged else 0.0
                    frozen = unchanged_s >= stuck_after
                    stuck = (frozen and (noise_positive or moved)) or (stuck and unchanged)
            rate[i], accel[i], measured[i], reference[i] = r, a, m, ref
            integrator[i], commanded[i], saturated[i], stuck_flags[i] = integ, cmd, sat, stuck
            deficits[i], unchanged_times[i], pressures_at_change[i], detect_readings[i] = (
                deficit, unchanged_s, p_change, det_reading)
            b_p[i], b_l[i], b_s[i], b_t[i] = bp, bl, bs, bt
            if track:
                n_p[i], n_l[i], n_s[i], n_t[i] = np_, nl, ns, nt
            readings[i] = reading
            history.append(trace)

        # Write back (new arrays, as the numpy version assigns new arrays each substep).
        self.rate, self.accel = np.array(rate), np.array(accel)
        self.measured = np.array(measured)
        self.integrator, self.commanded = np.array(integrator), np.array(commanded)
        self.saturated, self.sensor_stuck = np.array(saturated, dtype=bool), np.array(stuck_flags, dtype=bool)
        if track:
            self.reference = np.array(reference)
        self._deficit, self._unchanged_s = np.array(deficits), np.array(unchanged_times)
        self._pressure_at_change = np.array(pressures_at_change)
        self._detect_reading = np.array(detect_readings)

        def write_bank(tubes: TubeBank, p: list[float], length: list[float], sealed: list[float],
                       target: list[float], supply_now: float) -> None:
            tubes.pressure, tubes.length = np.array(p), np.array(length)
            tubes.sealed_pressure, tubes.regulator_target = np.array(sealed), np.array(target)
            tubes.supply = supply_now

        write_bank(bank, b_p, b_l, b_s, b_t, supplies[-1])
        if track:
            write_bank(nominal, n_p, n_l, n_s, n_t, nominal_supplies[-1])
        sensors.reading = np.array(readings)
        sensors._stuck_tube = stuck_tube
        window = len(self._history)
        rows = list(zip(*history, strict=True))
        for k in range(max(0, steps - window), steps):
            self._history[(self._history_index + k) % window] = rows[k]
        self._history_index = (self._history_index + steps) % window
        self._substeps += steps
        self.time_s = t

    def measured_rate(self) -> np.ndarray:
        """Slope of a least-squares line through the last velocity_window_s of readings [m/s] (lags by
        half the window; noise σ·sqrt(12/(N³·Δt²)) ≈ 0.5 mm/s for σ = 0.05 mm, N = 50, Δt = 1 ms)."""
        ordered = np.roll(self._history, -self._history_index, axis=0)  # oldest first
        return self._slope_weights @ ordered

    def snapshot(self) -> DriverSnapshot:
        """The current measurement and state, copied."""
        return DriverSnapshot(
            time_s=self.time_s,
            measured_lengths=self.measured.copy(),
            measured_rates=self.measured_rate(),
            true_lengths=self.bank.length.copy(),
            pressures=self.bank.pressure.copy(),
            commanded_pressures=np.asarray(self.commanded, dtype=float).copy(),
            supply_pressure=float(self.bank.supply),
            reference_lengths=self.reference.copy(),
            setpoint_age_s=self.setpoint_age_s(),
            code=self.code(),
            tubes=TubeStatus(self.clamped_low.copy(), self.clamped_high.copy(), self.saturated.copy(),
                             self.leak_suspected(), self.sensor_stuck.copy()),
        )


def with_limits(config: PneumaticsConfig, tube_count: int, length_min_m: float,
                length_max_m: float) -> PneumaticsConfig:
    """The config with the geometry's tube count and length limits (the geometry is their one home)."""
    return replace(config, tube_count=int(tube_count), length_min_m=float(length_min_m),
                   length_max_m=float(length_max_m)).validated()
