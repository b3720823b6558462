"""The ik_node's control cycle as a pure state machine (no rclpy): inputs, timeouts, hold, feedback choice.

One ``IKLoop.cycle(now_s)`` per timer tick turns the newest setpoint and measurement into a tube-length
command by one resolved-rate step (eq. 7, ``ik.ResolvedRateIK``); everything around that step lives here:

- start / restart: the command ``l_cmd`` is initialised from the first measured lengths (no jump);
- absent setpoint: WAITING_FOR_SETPOINT, hold ``l_cmd`` (= the measured lengths at start);
- setpoint older than ``setpoint_timeout_s`` (by its header stamp) or rejected input: ramp the tube rates
  linearly to zero over ``stop_ramp_s``, then hold; STALE_SETPOINT / INVALID_INPUT; fresh input resumes;
- measurement older than ``feedback_timeout_s`` (by arrival time): hold ``l_cmd``, NO_FEEDBACK;
- more than one driver publishing measurements (``duplicate_driver``, set by the node): hold,
  DUPLICATE_DRIVER;
- setpoint extrapolation: x_d(t) = x_d + ẋ_d·(t − stamp) for |t − stamp| ≤ ``max_extrapolation_s``,
  plus an optional task-space lead ``lead_time_s``, plus (every feedback but ``tracker``, which has its own
  ``tracker_plant_delay_s``) the plant's response delay ``plant_delay_s`` (the tip's delay behind a command,
  fitted by ``cbha calibrate``; 0 = none assumed, the default) less one cycle period: in steady tracking the
  resolved-rate step with its feedforward puts FK(l_cmd) one period ahead of x_d (e = −ẋ_d·dt for any gain),
  so the target leads by max(0, plant_delay_s − 1/rate_hz);
- task-space feedback x of eq. 7 (``feedback``):
  ``commanded``: x = FK(l_cmd), the paper's integration l += l̇·dt (the plant's own inner loop, with its
  lead, makes the measured lengths follow l_cmd); ``measured``: x = FK(l_measured), J at l_measured, l_cmd
  integrated with those rates; ``hybrid``: x = FK(l_cmd) with an outer integral correction c of the target,
  ċ = correction_gain·(x_d(t_meas) − FK(l_meas)) (position only, |c| ≤ correction_limit_m), which removes a
  steady plant offset without closing eq. 7's fast loop around the plant's lag; ``tracker``:
  x = FK(l_cmd) + b, b the model bias seen by an external tip tracker: each frame (stamp = capture time) is
  compared with FK(l_cmd) of that instant less the plant's response delay ``tracker_plant_delay_s`` (a
  short command history: latency-compensated; the target leads by that delay); b low-passes the difference
  (``tracker_filter_tau_s``, bounded by ``tracker_bias_limit_m``); no frame for ``tracker_timeout_s``:
  TRACKER_LOST, b frozen (the model alone, corrected by the last bias), and the next frames move b on from
  there (no jump).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from cbha_kinematics.geometry import ManipulatorGeometry, validate_plausible_lengths
from cbha_kinematics.kinematics import tip_pose
from cbha_kinematics.parameters import defaults
from cbha_kinematics.status import IKStatusCode

# Step codes a lost tracker replaces (more severe conditions keep their own code).
_TRACKER_LOST_OVERRIDES = (IKStatusCode.OK, IKStatusCode.RATE_LIMITED, IKStatusCode.NEAR_SINGULARITY)
FEEDBACK_MODES = ("commanded", "measured", "hybrid", "tracker")
COMMAND_HISTORY_S = 0.5  # FK(l_cmd) kept this long for latency-compensated tracker frames


_LOOP_DEFAULTS = defaults("ik_node")  # schema/ik_node.yaml: the one home of these defaults


@dataclass(frozen=True)
class LoopSettings:
    """Timing and feedback settings of the cycle (node parameters of the same names)."""

    rate_hz: float = defaults("ik_node", "ik")["rate_hz"]
    setpoint_timeout_s: float = _LOOP_DEFAULTS["setpoint_timeout_s"]
    feedback_timeout_s: float = _LOOP_DEFAULTS["feedback_timeout_s"]
    stop_ramp_s: float = _LOOP_DEFAULTS["stop_ramp_s"]
    max_extrapolation_s: float = _LOOP_DEFAULTS["max_extrapolation_s"]
    lead_time_s: float = _LOOP_DEFAULTS["lead_time_s"]
    feedback: str = _LOOP_DEFAULTS["feedback"]
    correction_gain: float = _LOOP_DEFAULTS["correction_gain"]
    correction_limit_m: float = _LOOP_DEFAULTS["correction_limit_m"]
    tracker_timeout_s: float = _LOOP_DEFAULTS["tracker_timeout_s"]
    tracker_filter_tau_s: float = _LOOP_DEFAULTS["tracker_filter_tau_s"]
    tracker_bias_limit_m: float = _LOOP_DEFAULTS["tracker_bias_limit_m"]
    tracker_plant_delay_s: float = _LOOP_DEFAULTS["tracker_plant_delay_s"]
    plant_delay_s: float = _LOOP_DEFAULTS["plant_delay_s"]
    max_dt_factor: float = 5.0

    def validated(self) -> LoopSettings:
        """Self, or ValueError naming the bad field."""
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"{f.name} is not finite ({value})")
        if self.rate_hz <= 0.0:
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        for name in ("setpoint_timeout_s", "feedback_timeout_s", "tracker_timeout_s"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("stop_ramp_s", "max_extrapolation_s", "correction_gain", "correction_limit_m",
                     "tracker_filter_tau_s", "tracker_bias_limit_m", "tracker_plant_delay_s",
                     "plant_delay_s"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.max_dt_factor < 1.0:
            raise ValueError(f"max_dt_factor must be >= 1, got {self.max_dt_factor}")
        if self.feedback not in FEEDBACK_MODES:
            raise ValueError(f"feedback must be one of {FEEDBACK_MODES}, got {self.feedback!r}")
        return self

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> LoopSettings:
        """From node parameters (unknown keys ignored: the node holds other parameters too)."""
        names = {f.name for f in fields(cls)}
        kwargs: dict[str, Any] = {k: (str(v) if k == "feedback" else float(v)) for k, v in params.items()
                                  if k in names}  # fmt: skip
        return cls(**kwargs).validated()

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass
class Setpoint:
    """A validated desired-trajectory sample: χ_d = [θx, θy, x, y, z], its rate, and its stamp [s]."""

    chi: np.ndarray
    chi_rate: np.ndarray
    has_tilt: bool
    stamp_s: float


@dataclass
class CycleResult:
    """What one cycle decided: the command to publish (None: nothing to command yet) and the status."""

    code: IKStatusCode
    message: str
    command: np.ndarray | None
    rates: np.ndarray
    step: Any | None  # ik.IKStep of this cycle (None when holding)
    period_s: float
    setpoint_age_s: float


def parse_setpoint(position: Any, velocity: Any, has_tilt: bool, tilt: Any, tilt_rate: Any,
                   stamp_s: float) -> Setpoint:
    """Message fields -> Setpoint, or ValueError naming the first non-finite field."""
    labelled = [(f"position.{a}", v) for a, v in zip("xyz", position, strict=True)]
    labelled += [(f"velocity.{a}", v) for a, v in zip("xyz", velocity, strict=True)]
    if has_tilt:
        labelled += [("theta_x", tilt[0]), ("theta_y", tilt[1]), ("theta_x_rate", tilt_rate[0]),
                     ("theta_y_rate", tilt_rate[1])]
    labelled.append(("header.stamp", stamp_s))
    for label, value in labelled:
        if not math.isfinite(value):
            raise ValueError(f"setpoint {label} is not finite ({value})")
    t = tuple(tilt) if has_tilt else (0.0, 0.0)
    tr = tuple(tilt_rate) if has_tilt else (0.0, 0.0)
    return Setpoint(np.array([*t, *position], dtype=float), np.array([*tr, *velocity], dtype=float),
                    bool(has_tilt), float(stamp_s))


class IKLoop:
    """The ik_node's cycle: feed it inputs (``on_setpoint`` / ``on_measurement``), call ``cycle``."""

    def __init__(self, geometry: ManipulatorGeometry, ik: Any, settings: LoopSettings) -> None:
        self.geometry = geometry
        self.ik = ik
        self.settings = settings.validated()
        n = geometry.tube_count
        self.command: np.ndarray | None = None
        self.rates = np.zeros(n)
        self.setpoint: Setpoint | None = None
        self.measured: np.ndarray | None = None
        self.measured_stamp_s = 0.0
        self.measured_rx_s = -math.inf
        self.correction = np.zeros(3)
        self.tracker_bias = np.zeros(3)  # tracked tip − FK(l_cmd) at the frame's capture time [m]
        self.tracker_rx_s = -math.inf
        self.tracker_stamp_s = -math.inf
        self.tracker_frames = 0
        self._model_history: deque[tuple[float, np.ndarray]] = deque()
        self.invalid_reason = ""  # newest input was rejected (cleared by the next valid one of that input)
        self.duplicate_driver = ""  # more than one publisher of measured lengths (the node's graph check)
        self._invalid_input = ""  # "setpoint" or "measurement"
        self._last_cycle_s: float | None = None
        self._ramp_start_s: float | None = None
        self._ramp_rates = np.zeros(n)
        self.initialised_from_measurement = False

    # -- configuration -------------------------------------------------------------------------------
    def set_ik(self, ik: Any) -> None:
        """New resolved-rate solver (run-time W/K/damping change): the command continues unchanged."""
        self.ik = ik

    def set_settings(self, settings: LoopSettings) -> None:
        self.settings = settings.validated()

    # -- inputs --------------------------------------------------------------------------------------
    def on_setpoint(self, setpoint: Setpoint) -> None:
        self.setpoint = setpoint
        if self._invalid_input == "setpoint":
            self.invalid_reason, self._invalid_input = "", ""

    def on_measurement(self, lengths: Any, stamp_s: float, received_s: float) -> None:
        """Validated measured lengths: ValueError (validate_plausible_lengths) is the caller's to report."""
        readings = validate_plausible_lengths(lengths, self.geometry, name="measured lengths")
        self.measured = self.geometry.model_lengths(readings)  # + calibrated sensor offsets (if any)
        self.measured_stamp_s = float(stamp_s)
        self.measured_rx_s = float(received_s)
        if self._invalid_input == "measurement":
            self.invalid_reason, self._invalid_input = "", ""
        if self.command is None:
            self.command = np.clip(self.measured, self.geometry.model_lower, self.geometry.model_upper)
            self.initialised_from_measurement = True

    def on_tracked(self, position: Any, stamp_s: float, received_s: float) -> None:
        """A tracker frame (tip position [m] in the task frame, capture stamp [s]): update the model bias.

        ValueError for a non-finite frame (the caller reports it); a frame older than the command history
        or older than the previous frame is ignored.
        """
        p = np.asarray(position, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or not math.isfinite(stamp_s):
            raise ValueError("tracked tip: expected 3 finite coordinates and a finite stamp, got "
                             f"{p.tolist()}, {stamp_s}")
        model = self._model_at(stamp_s - self.settings.tracker_plant_delay_s)
        if model is None or stamp_s <= self.tracker_stamp_s:
            return
        s = self.settings
        frame_dt = min(stamp_s - self.tracker_stamp_s, s.tracker_timeout_s)
        alpha = 1.0 - math.exp(-frame_dt / s.tracker_filter_tau_s) if s.tracker_filter_tau_s > 0 else 1.0
        bias = self.tracker_bias + alpha * ((p - model) - self.tracker_bias)
        norm = float(np.linalg.norm(bias))
        if norm > s.tracker_bias_limit_m:
            bias *= s.tracker_bias_limit_m / norm
        self.tracker_bias = bias
        self.tracker_stamp_s, self.tracker_rx_s = float(stamp_s), float(received_s)
        self.tracker_frames += 1

    def tracker_lost(self, now_s: float) -> bool:
        """Tracker feedback is on and no frame arrived for tracker_timeout_s."""
        s = self.settings
        return s.feedback == "tracker" and now_s - self.tracker_rx_s > s.tracker_timeout_s

    def _model_at(self, t_s: float) -> np.ndarray | None:
        """FK position of the command at time t_s (linear between cycles), None outside the history."""
        h = self._model_history
        if not h or t_s < h[0][0] - self.settings.period_s or t_s > h[-1][0] + self.settings.period_s * (
                self.settings.max_dt_factor):
            return None
        for (t0, x0), (t1, x1) in zip(reversed(list(h)[:-1]), reversed(h), strict=False):
            if t0 <= t_s:
                w = min(1.0, (t_s - t0) / (t1 - t0)) if t1 > t0 else 1.0
                return x0 + w * (x1 - x0)
        return h[-1][1]

    def on_invalid(self, which: str, reason: str) -> None:
        """A rejected input (``which``: 'setpoint' / 'measurement'): decelerate, hold until a valid one."""
        self._invalid_input, self.invalid_reason = which, reason

    # -- the cycle -----------------------------------------------------------------------------------
    def cycle(self, now_s: float) -> CycleResult:
        """One timer tick at time ``now_s`` (same clock as the stamps)."""
        s = self.settings
        period = s.period_s if self._last_cycle_s is None else now_s - self._last_cycle_s
        self._last_cycle_s = now_s
        dt = min(period, s.max_dt_factor * s.period_s) if period > 0.0 else s.period_s
        age = math.inf if self.setpoint is None else now_s - self.setpoint.stamp_s

        if self.command is None:
            return self._result(IKStatusCode.NO_FEEDBACK, "no measured tube lengths received yet: nothing to "
                                "command", period, age)
        if self.duplicate_driver:
            self._stop_now()
            return self._result(IKStatusCode.DUPLICATE_DRIVER,
                                f"{self.duplicate_driver}: holding the last command", period, age)
        if self.invalid_reason:
            return self._decelerate(now_s, dt, IKStatusCode.INVALID_INPUT,
                                    f"{self.invalid_reason}: holding the last valid command", period, age)
        if now_s - self.measured_rx_s > s.feedback_timeout_s:
            self._stop_now()
            return self._result(IKStatusCode.NO_FEEDBACK,
                                f"measured tube lengths {now_s - self.measured_rx_s:.3f} s old (timeout "
                                f"{s.feedback_timeout_s:g} s): holding the last command", period, age)
        if self.setpoint is None:
            return self._result(IKStatusCode.WAITING_FOR_SETPOINT,
                                "no setpoint received yet: holding the measured lengths", period, age)
        if age > s.setpoint_timeout_s:
            return self._decelerate(now_s, dt, IKStatusCode.STALE_SETPOINT,
                                    f"setpoint {age:.3f} s old (timeout {s.setpoint_timeout_s:g} s): "
                                    "decelerating, then holding", period, age)
        return self._track(now_s, dt, period, age)

    def _track(self, now_s: float, dt: float, period: float, age: float) -> CycleResult:
        s = self.settings
        sp = self.setpoint
        assert sp is not None and self.command is not None and self.measured is not None
        self._ramp_start_s = None
        tau = min(max(age, -s.max_extrapolation_s), s.max_extrapolation_s) + s.lead_time_s
        if s.feedback == "tracker":
            tau += s.tracker_plant_delay_s  # the tip follows the command that much later
        else:  # the command of a cycle already aims one period ahead (the step's feedforward): lead the rest
            tau += max(0.0, s.plant_delay_s - s.period_s)
        x_d = sp.chi + sp.chi_rate * tau
        if not sp.has_tilt:
            # No desired tilt: the position task ignores it; the pose task keeps the current tilt.
            pose_task = getattr(getattr(self.ik, "config", None), "task", "position") == "pose"
            x_d[:2] = tip_pose(self.command, self.geometry)[:2] if pose_task else 0.0
        if s.feedback == "hybrid" and s.correction_gain > 0.0:
            lim = s.max_extrapolation_s
            tau_m = min(max(self.measured_stamp_s - sp.stamp_s, -lim), lim)
            error = (sp.chi[2:] + sp.chi_rate[2:] * tau_m) - tip_pose(self.measured, self.geometry)[2:]
            self.correction = self.correction + s.correction_gain * dt * error
            norm = float(np.linalg.norm(self.correction))
            if norm > s.correction_limit_m:
                self.correction *= s.correction_limit_m / norm
            x_d[2:] += self.correction
        if s.feedback == "tracker":
            x_d[2:] -= self.tracker_bias
        if s.feedback == "measured":
            step = self.ik.step(self.measured, x_d, sp.chi_rate, dt)
            rates = np.asarray(step.rates, dtype=float)
            command = np.clip(self.command + rates * dt, self.geometry.model_lower, self.geometry.model_upper)
        else:
            step = self.ik.step(self.command, x_d, sp.chi_rate, dt)
            rates = np.asarray(step.rates, dtype=float)
            command = np.asarray(step.lengths, dtype=float)
        if not np.all(np.isfinite(command)):
            self._stop_now()
            return self._result(IKStatusCode.INVALID_INPUT, "IK step produced a non-finite command: holding",
                                period, age)
        self.command, self.rates = command, rates
        code = IKStatusCode(int(step.code))
        message = step.message or ("tracking" if code == IKStatusCode.OK else code.name.lower())
        if s.feedback == "tracker":
            self._remember_model(now_s)
            if self.tracker_lost(now_s) and code in _TRACKER_LOST_OVERRIDES:
                code = IKStatusCode.TRACKER_LOST
                message = (f"no tracker frame for {now_s - self.tracker_rx_s:.3f} s (timeout "
                           f"{s.tracker_timeout_s:g} s): on the model, last bias "
                           f"{np.round(self.tracker_bias * 1e3, 2).tolist()} mm held")
        return CycleResult(code, message, self.command, self.rates, step, period, age)

    def _remember_model(self, now_s: float) -> None:
        """Append FK(l_cmd) of this cycle's command to the history the tracker frames are compared with."""
        assert self.command is not None
        h = self._model_history
        h.append((now_s, tip_pose(self.command, self.geometry)[2:]))
        while len(h) > 2 and h[0][0] < now_s - COMMAND_HISTORY_S:
            h.popleft()

    def hold_after_error(self, now_s: float, message: str) -> CycleResult:
        """A cycle that raised: stop the rates, keep the command, report INVALID_INPUT."""
        self._last_cycle_s = now_s
        self._stop_now()
        age = math.inf if self.setpoint is None else now_s - self.setpoint.stamp_s
        return CycleResult(IKStatusCode.INVALID_INPUT, message + ": holding", self.command, self.rates, None,
                           self.settings.period_s, age)

    def _decelerate(self, now_s: float, dt: float, code: IKStatusCode, message: str, period: float,
                    age: float) -> CycleResult:
        """Ramp the last tube rates linearly to zero over stop_ramp_s, integrating the command; then hold."""
        assert self.command is not None
        if self._ramp_start_s is None:
            self._ramp_start_s, self._ramp_rates = now_s, self.rates.copy()
        ramp = self.settings.stop_ramp_s
        scale = 0.0 if ramp <= 0.0 else max(0.0, 1.0 - (now_s - self._ramp_start_s) / ramp)
        self.rates = self._ramp_rates * scale
        if scale > 0.0:
            g = self.geometry
            self.command = np.clip(self.command + self.rates * dt, g.model_lower, g.model_upper)
        return self._result(code, message, period, age)

    def _stop_now(self) -> None:
        self.rates = np.zeros_like(self.rates)
        self._ramp_start_s, self._ramp_rates = None, self.rates.copy()

    def _result(self, code: IKStatusCode, message: str, period: float, age: float) -> CycleResult:
        if code != IKStatusCode.STALE_SETPOINT and code != IKStatusCode.INVALID_INPUT:
            self._stop_now()
        return CycleResult(code, message, self.command, self.rates, None, period, age)
