"""driver_node: the simulated pneumatic tubes of the CBHA (a lifecycle node, as hardware drivers are).

Thin glue around cbha_kinematics.pneumatics.PneumaticDriver (every formula lives there):
- subscribes names.LENGTH_SETPOINT (cbha_msgs/TubeLengths, m);
- publishes at driver.sensor_rate_hz: names.LENGTH_MEASURED (cbha_msgs/TubeLengths, string-sensor
  lengths, header.stamp = measurement time), names.JOINT_STATES (sensor_msgs/JointState, joints
  tube_1_1 … tube_2_3: position = measured length [m], velocity = rate of the readings (line fit
  over pneumatics.velocity_window_s) [m/s], effort = chamber gauge pressure [Pa]) and
  names.PRESSURES (cbha_msgs/TubePressures, Pa);
- publishes names.DIAGNOSTICS at driver.diagnostics_rate_hz: a summary status (key 'code' =
  pneumatics.DriverStatus) and one status per tube.

Lifecycle: configure builds the model (all tubes at driver.initial_length_m, 0 = the geometry's home
lengths); activate starts publishing and accepting setpoints; deactivate holds the regulator commands
or vents (driver.deactivate_mode); cleanup/shutdown release. driver.autostart (default true)
configures and activates at start-up, since `cbha run` has no lifecycle manager. The model advances
in 1 ms substeps by the measured (steady-clock) time between timer callbacks, in every state after
configure, so venting and leaks keep acting while inactive.
Faults (fault.*) can be changed at run time; the change is validated and logged.
"""

from __future__ import annotations

import math
import os
import time
from array import array
from dataclasses import fields
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from cbha_kinematics import names
from cbha_kinematics.geometry import finite_array, validate_plausible_lengths
from cbha_kinematics.nodes.common import (
    DIAGNOSTICS_QOS,
    SOURCE_CHECK_PERIOD_S,
    STREAM_QOS,
    ParameterSpec,
    apply_realtime_priority,
    declare_geometry,
    declare_parameters,
    diagnostic_array,
    diagnostic_status,
    publisher_nodes,
    reject_change,
    run_node,
    single_source_problem,
    stamp_to_seconds,
)
from cbha_kinematics.pneumatics import DriverStatus, Faults, PneumaticDriver, PneumaticsConfig, with_limits
from cbha_kinematics.stamps import MAX_FUTURE_STAMP_S, stamp_problem
from cbha_msgs.msg import TubeLengths, TubePressures

NODE_NAME = names.DRIVER_NODE
INVALID_INPUT_HOLD_S = 2.0  # diagnostics report INVALID_INPUT this long after a rejected setpoint

_DEFAULTS = PneumaticsConfig()
# pneumatics.* parameters: name -> (description, minimum, maximum). tube_count and the length limits
# come from geometry.* (their one home).
_PNEUMATICS_DOC: dict[str, tuple[str, float | None, float | None]] = {
    "volume_min_m3": ("chamber volume at the shortest length [m^3] (Table 1: 1.52e5 mm^3)", 1e-7, 1e-2),
    "volume_max_m3": ("chamber volume at the longest length [m^3] (Table 1: 2.046e5 mm^3)", 1e-7, 1e-2),
    "full_pressure_pa": ("gauge pressure whose rest length is the longest length [Pa] (2 bar)", 1e3, 1e6),
    "supply_pressure_pa": ("nominal supply (compressor) gauge pressure [Pa] (at most 2 bar)", 1e3, 2e5),
    "supply_tau_s": ("time constant of the supply rise / decay after supply loss [s]", 1e-3, 100.0),
    "supply_min_pa": ("supply below this is reported as SUPPLY_LOSS [Pa]", 0.0, 2e5),
    "regulator_tau_s": ("proportional regulator first-order lag [s]", 1e-4, 10.0),
    "transport_delay_s": ("transport delay command -> regulator [s] (rounded to substeps)", 0.0, 1.0),
    "slew_rate_pa_s": ("regulator slew limit [Pa/s]", 1.0, 1e9),
    "mechanical_tau_s": ("lag of the length behind its pressure rest length [s] (0: none)", 0.0, 10.0),
    "substep_s": ("physics/inner-loop substep [s]", 1e-5, 0.01),
    "max_elapsed_s": ("most model time advanced per timer callback [s]", 1e-3, 10.0),
    "kp_pa_per_m": ("inner length loop proportional gain [Pa/m]", 0.0, 1e10),
    "ki_pa_per_m_s": ("inner length loop integral gain [Pa/(m s)]", 0.0, 1e11),
    "lead_time_s": ("setpoint-rate lead [s]; < 0: auto = regulator_tau + mechanical_tau + delay", -1.0, 1.0),
    "rate_filter_tau_s": ("low-pass time constant of the setpoint-rate estimate [s]", 0.0, 1.0),
    "velocity_window_s": ("window of the line fit giving JointState.velocity [s]", 0.0, 1.0),
    "max_setpoint_rate_m_s": ("clamp of the setpoint-rate estimate [m/s]", 0.0, 10.0),
    "max_extrapolation_s": ("setpoints are extrapolated along their rate at most this long [s]", 0.0, 1.0),
    "setpoint_timeout_s": ("no setpoint for this long: hold the last one [s]", 0.0, 60.0),
    "noise_std_m": ("string-sensor noise standard deviation [m]", 0.0, 0.01),
    "quantization_m": ("string-sensor quantisation step [m] (0 = none)", 0.0, 0.01),
    "seed": ("seed of the sensor-noise RNG [-]", 0, 2**31 - 1),
    "leak_detect_pa": ("filtered sealed-chamber minus chamber pressure that flags a leak [Pa]", 0.0, 2e5),
    "leak_detect_tau_s": ("filter time constant of the leak detector [s]", 1e-3, 100.0),
    "stuck_detect_s": ("an unchanged sensor reading for this long flags a stuck sensor [s]", 1e-3, 100.0),
}
_FAULT_SPECS = [
    ParameterSpec("fault.leak_tube", -1, "tube index 0..n-1 with a chamber leak, -1 = none", -1, 63),
    ParameterSpec("fault.leak_rate_per_s", 2.0, "leak: fraction of chamber pressure lost per second [1/s]",
                  0.0, 100.0),
    ParameterSpec("fault.stuck_sensor_tube", -1, "tube index whose string sensor freezes, -1 = none", -1, 63),
    ParameterSpec("fault.supply_loss", False, "true: the compressor supply is lost (decays to 0)"),
]
_DRIVER_SPECS = [
    ParameterSpec("driver.autostart", True, "configure and activate at start-up (no lifecycle manager)"),
    ParameterSpec("driver.sensor_rate_hz", 200.0, "publish rate of lengths, joint states, pressures [Hz]",
                  1.0, 1000.0),
    ParameterSpec("driver.diagnostics_rate_hz", 1.0, "diagnostics publish rate [Hz]", 0.1, 10.0),
    ParameterSpec("driver.deactivate_mode", "hold", "on deactivate: 'hold' or 'vent' the pressures"),
    ParameterSpec("driver.realtime_priority", 0, "SCHED_FIFO priority of the executor thread (1..99, needs "
                  "CAP_SYS_NICE; keeps the simulated plant on time when the CPU is contended); 0 = normal",
                  0, 99, True),
    ParameterSpec("driver.initial_length_m", 0.0, "initial length of every tube [m]; 0 = geometry home",
                  0.0, 2.0),
    ParameterSpec("driver.allowed_commanders", [""], "node names allowed to publish length setpoints "
                  "(e.g. ['/ik_node']; [''] = any one); with more than one publisher, or one not listed, the "
                  "driver holds and reports DUPLICATE_COMMANDER", read_only=True),
    ParameterSpec("driver.state_file", "", "file the simulated tubes' lengths are kept in (float64 each, "
                  "rewritten with every published measurement): a restarted driver resumes from it, not the "
                  "initial lengths ('' = none)", read_only=True),
    ParameterSpec("driver.max_future_stamp_s", MAX_FUTURE_STAMP_S, "length setpoints stamped further ahead "
                  "of the node clock than this are rejected (INVALID_INPUT) [s]", 0.0, 3600.0),
    ParameterSpec("driver.max_setpoint_age_s", 1.0, "length setpoints stamped longer ago than this are "
                  "rejected (INVALID_INPUT); arrival gaps: pneumatics.setpoint_timeout_s [s]", 0.001, 1e10),
]


def pneumatics_parameter_specs() -> list[ParameterSpec]:
    """The pneumatics.* parameters, defaults from PneumaticsConfig (= config/cbha.yaml driver_node)."""
    specs = []
    for f in fields(PneumaticsConfig):
        if f.name in _PNEUMATICS_DOC:
            doc, lo, hi = _PNEUMATICS_DOC[f.name]
            specs.append(ParameterSpec(f"pneumatics.{f.name}", getattr(_DEFAULTS, f.name), doc, lo, hi))
    return specs


def joint_names(tube_count: int) -> list[str]:
    """tube_1_1 … tube_<segment>_<j>, segment-major (TubeLengths order)."""
    return [f"tube_{i // 3 + 1}_{i % 3 + 1}" for i in range(tube_count)]


def _doubles(values: np.ndarray) -> array:
    """float64 ndarray -> array('d'), which rclpy assigns to float64[] fields without a per-item check."""
    out = array("d")
    out.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return out


_LEVEL = {
    DriverStatus.OK: DiagnosticStatus.OK,
    DriverStatus.WAITING_FOR_SETPOINT: DiagnosticStatus.OK,
    DriverStatus.STALE_SETPOINT: DiagnosticStatus.WARN,
    DriverStatus.SETPOINT_CLAMPED: DiagnosticStatus.WARN,
    DriverStatus.PRESSURE_SATURATED: DiagnosticStatus.WARN,
    DriverStatus.INVALID_INPUT: DiagnosticStatus.WARN,
    DriverStatus.LEAK_SUSPECTED: DiagnosticStatus.WARN,
    DriverStatus.SENSOR_STUCK: DiagnosticStatus.ERROR,
    DriverStatus.SUPPLY_LOSS: DiagnosticStatus.ERROR,
    DriverStatus.DUPLICATE_COMMANDER: DiagnosticStatus.ERROR,
}


class DriverNode(LifecycleNode):
    """Lifecycle node running the simulated tube bank (module docstring)."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME, namespace=names.DEFAULT_NAMESPACE)
        self.geometry = declare_geometry(self)
        self.params = declare_parameters(self, [*_DRIVER_SPECS, *pneumatics_parameter_specs(), *_FAULT_SPECS])
        self.names = joint_names(self.geometry.tube_count)
        self.driver: PneumaticDriver | None = None
        self.active = False
        self._timers: list[Any] = []
        self._pubs: list[Any] = []
        self._sub = None
        self._last_tick: float | None = None
        self._last_invalid_s = -math.inf
        self._last_invalid_reason = ""
        self._invalid_count = 0
        self._max_future_stamp_s = float(self.params["driver.max_future_stamp_s"])
        self._max_setpoint_age_s = float(self.params["driver.max_setpoint_age_s"])
        self._allowed_commanders = [n for n in self.params["driver.allowed_commanders"] if n]
        self.commander_problem = ""
        self._state_fd: int | None = None
        self._flags: dict[str, Any] = {}
        self.faults = self._faults_from(self.params)
        self.scheduling = apply_realtime_priority(
            self, "driver.realtime_priority", int(self.params["driver.realtime_priority"]), all_threads=False
        )
        self.add_on_set_parameters_callback(self._on_parameters)
        if self.params["driver.autostart"]:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ValueError("driver_node: configure failed (see the log line above); not starting")
            self.trigger_activate()

    # --- lifecycle -------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.driver = self._build_driver()
        except ValueError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.pub_lengths = self.create_lifecycle_publisher(TubeLengths,
                                                           names.relative(names.LENGTH_MEASURED), STREAM_QOS)
        self.pub_joints = self.create_lifecycle_publisher(JointState,
                                                          names.relative(names.JOINT_STATES), STREAM_QOS)
        self.pub_pressures = self.create_lifecycle_publisher(TubePressures,
                                                             names.relative(names.PRESSURES), STREAM_QOS)
        self.pub_diag = self.create_lifecycle_publisher(DiagnosticArray, names.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self._pubs = [self.pub_lengths, self.pub_joints, self.pub_pressures, self.pub_diag]
        self._msgs = (TubeLengths(), JointState(), TubePressures())
        for msg in self._msgs:
            msg.header.frame_id = names.BASE_FRAME
        self._msgs[1].name = self.names
        self._sub = self.create_subscription(TubeLengths,
                                             names.relative(names.LENGTH_SETPOINT), self._on_setpoint,
                                             STREAM_QOS)
        self._last_tick = time.monotonic()
        sensor_hz = self.get_parameter("driver.sensor_rate_hz").value
        diagnostics_hz = self.get_parameter("driver.diagnostics_rate_hz").value
        self._timers = [self.create_timer(1.0 / sensor_hz, self._on_tick),
                        self.create_timer(1.0 / diagnostics_hz, self._on_diagnostics),
                        self.create_timer(SOURCE_CHECK_PERIOD_S, self._check_commanders)]
        c = self.driver.config
        self.get_logger().info(
            f"configured: {c.tube_count} tubes {c.length_min_m * 1e3:.1f}-{c.length_max_m * 1e3:.1f} mm, "
            f"supply {c.supply_pressure_pa / 1e5:.2f} bar, regulator tau {c.regulator_tau_s * 1e3:.0f} ms, "
            f"delay {c.transport_delay_s * 1e3:.1f} ms, lead {c.effective_lead_s * 1e3:.0f} ms, "
            f"sensor {self.get_parameter('driver.sensor_rate_hz').value:.0f} Hz, initial "
            f"{np.round(self.driver.setpoint * 1e3, 2).tolist()} mm")
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        assert self.driver is not None
        self._advance()
        self.driver.set_mode("track")
        self.active = True
        self.get_logger().info(f"active: tracking {names.LENGTH_SETPOINT}, "
                               f"publishing {names.LENGTH_MEASURED}")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        assert self.driver is not None
        self._advance()
        mode = self.get_parameter("driver.deactivate_mode").value
        if mode not in ("hold", "vent"):
            self.get_logger().error(f"driver.deactivate_mode {mode!r} is not 'hold' or 'vent': holding")
            mode = "hold"
        self.driver.set_mode(mode)
        self.active = False
        self.get_logger().info(f"inactive: {'holding the pressures' if mode == 'hold' else 'venting'}")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        self.get_logger().info("cleaned up")
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._release()
        return super().on_shutdown(state)

    def _release(self) -> None:
        self.active = False
        if self._state_fd is not None:
            os.close(self._state_fd)
            self._state_fd = None
        for timer in self._timers:
            self.destroy_timer(timer)
        self._timers = []
        if self._sub is not None:
            self.destroy_subscription(self._sub)
            self._sub = None
        for pub in self._pubs:
            self.destroy_lifecycle_publisher(pub)
        self._pubs = []
        self.driver = None

    # --- building --------------------------------------------------------------------------------
    def _build_driver(self) -> PneumaticDriver:
        g = self.geometry
        lower, upper = np.asarray(g.lower), np.asarray(g.upper)
        if np.ptp(lower) > 0 or np.ptp(upper) > 0:
            raise ValueError("geometry: per-tube length limits differ; the pneumatic model needs one range")
        pneumatics = {k.removeprefix("pneumatics."): self.get_parameter(k).value
                      for k in self.params if k.startswith("pneumatics.")}
        config = with_limits(PneumaticsConfig.from_parameters(pneumatics), g.tube_count, lower[0], upper[0])
        mode = self.get_parameter("driver.deactivate_mode").value
        if mode not in ("hold", "vent"):
            raise ValueError(f"driver.deactivate_mode: expected 'hold' or 'vent', got {mode!r}")
        initial_param = float(self.get_parameter("driver.initial_length_m").value)
        if initial_param > 0.0:
            if not config.length_min_m <= initial_param <= config.length_max_m:
                raise ValueError(f"driver.initial_length_m: {initial_param} m outside the tube range "
                                 f"[{config.length_min_m}, {config.length_max_m}] m")
            initial = np.full(g.tube_count, initial_param)
        else:
            initial = np.asarray(g.home_lengths(), dtype=float)
        resumed = self._resume_lengths()
        return PneumaticDriver(config, initial if resumed is None else resumed, self.faults)

    def _resume_lengths(self) -> np.ndarray | None:
        """The lengths kept in driver.state_file by a previous run of this driver (None: no usable file).

        The simulated tubes do not jump home when the driver process restarts, as real ones would not."""
        path = self.params["driver.state_file"]
        if not path or not os.path.exists(path):
            return None
        try:
            with open(path, "rb") as f:
                raw = np.frombuffer(f.read(), dtype=np.float64)
            lengths = validate_plausible_lengths(raw, self.geometry, name=path)
        except (OSError, ValueError) as exc:
            self.get_logger().warning(f"driver.state_file {path} not used ({exc}): starting from the "
                                      "initial lengths")
            return None
        lengths = np.clip(lengths, self.geometry.lower, self.geometry.upper)
        self.get_logger().info(f"resuming from {path}: {np.round(lengths * 1e3, 3).tolist()} mm")
        return lengths

    def _save_state(self, lengths: np.ndarray) -> None:
        """The tubes' lengths to driver.state_file: one pwrite of tube_count float64 at offset 0 (a few µs;
        a killed process leaves the last complete write)."""
        if self._state_fd is None:
            path = self.params["driver.state_file"]
            if not path:
                return
            try:
                self._state_fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o644)
            except OSError as exc:
                self.get_logger().warning(f"driver.state_file {path}: {exc}", throttle_duration_sec=10.0)
                return
        os.pwrite(self._state_fd, np.ascontiguousarray(lengths, dtype=np.float64).tobytes(), 0)

    @staticmethod
    def _faults_from(values: dict[str, Any]) -> Faults:
        return Faults(leak_tube=int(values["fault.leak_tube"]),
                      leak_rate_per_s=float(values["fault.leak_rate_per_s"]),
                      stuck_sensor_tube=int(values["fault.stuck_sensor_tube"]),
                      supply_loss=bool(values["fault.supply_loss"]))

    def _on_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """fault.* apply at once (validated); other driver parameters take effect at the next configure."""
        values = {k: self.get_parameter(k).value for k in self.params if k.startswith("fault.")}
        for p in parameters:
            if p.name.startswith("fault."):
                values[p.name] = p.value
        try:
            faults = self._faults_from(values).validated(self.geometry.tube_count)
        except (ValueError, TypeError) as exc:
            self.get_logger().warning(f"fault parameter rejected: {exc}")
            return reject_change(str(exc))
        if faults != self.faults:
            self.get_logger().warning(f"faults now: {self._describe_faults(faults)}")
            self.faults = faults
            if self.driver is not None:
                self._advance()
                self.driver.set_faults(faults)
        return SetParametersResult(successful=True)

    def _describe_faults(self, f: Faults) -> str:
        parts = []
        if f.leak_tube >= 0:
            parts.append(f"leak on {self.names[f.leak_tube]} ({f.leak_rate_per_s:g}/s)")
        if f.stuck_sensor_tube >= 0:
            parts.append(f"stuck sensor on {self.names[f.stuck_sensor_tube]}")
        if f.supply_loss:
            parts.append("supply loss")
        return ", ".join(parts) or "none"

    # --- runtime ---------------------------------------------------------------------------------
    def _advance(self) -> None:
        """Advance the model by the steady-clock time since the previous call."""
        now = time.monotonic()
        if self.driver is not None and self._last_tick is not None:
            self.driver.advance(now - self._last_tick)
        self._last_tick = now

    def _on_setpoint(self, msg: TubeLengths) -> None:
        if self.driver is None or not self.active:
            self.get_logger().info("length setpoint ignored: driver not active", throttle_duration_sec=5.0)
            return
        several = self._sub is not None and self._sub.get_publisher_count() > 1
        if (several or self.commander_problem or self._allowed_commanders) and self._check_commanders():
            return  # holding: the setpoints of more than one commander are not used
        self._advance()
        stamp = stamp_to_seconds(msg.header.stamp)
        try:
            problem = stamp_problem(stamp, self.get_clock().now().nanoseconds * 1e-9,
                                    self._max_setpoint_age_s, self._max_future_stamp_s)
            if problem:
                raise ValueError(f"length setpoint {problem}")
            # Beyond the limits + margin: rejected; inside the margin: clamped and reported below.
            lengths = finite_array(msg.lengths, self.geometry.tube_count, "length setpoint")
            validate_plausible_lengths(lengths, self.geometry, name="length setpoint")
            result = self.driver.set_setpoint(lengths, stamp_s=stamp)
        except ValueError as exc:
            self._invalid_count += 1
            self._last_invalid_s = self.driver.time_s
            self._last_invalid_reason = str(exc)
            self.get_logger().error(f"invalid length setpoint rejected (INVALID_INPUT), holding the last "
                                    f"valid one: {exc}", throttle_duration_sec=1.0)
            return
        if result.clamped:
            c = self.driver.config
            outside = np.flatnonzero(result.below | result.above)
            bad = [f"{self.names[i]}={msg.lengths[i]:.4f}" for i in outside]
            self.get_logger().warning(f"length setpoint outside [{c.length_min_m}, {c.length_max_m}] m "
                                      f"clamped (SETPOINT_CLAMPED): {', '.join(bad)}",
                                      throttle_duration_sec=1.0)

    def _on_tick(self) -> None:
        if self.driver is None:
            return
        self._advance()
        self._log_transitions()
        if not self.active:
            return
        d = self.driver
        # Message objects are reused and float64[] fields set from array('d') (rclpy's fast path).
        lengths, joints, pressures = self._msgs
        stamp = self.get_clock().now().to_msg()
        lengths.header.stamp = joints.header.stamp = pressures.header.stamp = stamp
        lengths.lengths = joints.position = _doubles(d.measured)
        joints.velocity = _doubles(d.measured_rate())
        joints.effort = pressures.pressures = _doubles(d.bank.pressure)
        pressures.commanded_pressures = _doubles(d.commanded)
        pressures.supply_pressure = float(d.bank.supply)
        self.pub_lengths.publish(lengths)
        self.pub_joints.publish(joints)
        self.pub_pressures.publish(pressures)
        self._save_state(d.bank.length)

    def _log_transitions(self) -> None:
        """One log line when a condition starts or ends (not one per tick); text built only then."""
        d = self.driver
        assert d is not None
        leak = d.leak_suspected()
        states = {"supply": d.supply_lost(), "stale": d.stale()}
        for i in range(len(self.names)):
            states[f"leak{i}"] = bool(leak[i])
            states[f"stuck{i}"] = bool(d.sensor_stuck[i])
        if states == self._flags:
            return
        log = self.get_logger()
        for key, now_on in states.items():
            was_on = self._flags.get(key, False)
            if now_on == was_on:
                continue
            on_text, off_text = self._condition_texts(key)
            # (rclpy ties a severity to each call site: one call per severity.)
            if now_on and (key == "supply" or key.startswith("stuck")):
                log.error(on_text)
            elif now_on:
                log.warning(on_text)
            else:
                log.info(off_text)
        self._flags = states

    def _condition_texts(self, key: str) -> tuple[str, str]:
        """(onset, end) log lines of a condition key of _log_transitions."""
        d = self.driver
        assert d is not None
        if key == "supply":
            minimum = d.config.supply_min_pa / 1e5
            return (f"SUPPLY_LOSS: supply {d.bank.supply / 1e5:.2f} bar below {minimum:.2f} bar: chambers "
                    "venting, tubes going to the shortest length", "supply pressure restored")
        if key == "stale":
            return (f"STALE_SETPOINT: no length setpoint for {d.config.setpoint_timeout_s} s, holding the "
                    "last one", "length setpoints resumed")
        name = self.names[int(key[5:]) if key.startswith("stuck") else int(key[4:])]
        if key.startswith("leak"):
            return (f"LEAK_SUSPECTED on {name}: chamber pressure persistently below that of a sealed chamber",
                    f"{name}: leak no longer detected")
        return (f"SENSOR_STUCK on {name}: reading frozen, tube on feedforward only",
                f"{name}: sensor reading moving again")

    def _check_commanders(self) -> str:
        """The DUPLICATE_COMMANDER reason ('' = one commander) from the graph; a change is logged and
        reported on /diagnostics at once."""
        publishers = publisher_nodes(self, names.LENGTH_SETPOINT)
        problem = single_source_problem(publishers, names.LENGTH_SETPOINT, self._allowed_commanders)
        if problem != self.commander_problem:
            self.commander_problem = problem
            if problem:
                self.get_logger().error(f"DUPLICATE_COMMANDER: {problem}: holding the last setpoint")
            else:
                self.get_logger().info(f"one commander again ({', '.join(publishers) or 'none'}): tracking")
            self._on_diagnostics()
        return problem

    def current_code(self) -> DriverStatus:
        assert self.driver is not None
        code = self.driver.code()
        if self.commander_problem:
            return DriverStatus.DUPLICATE_COMMANDER
        if self.driver.time_s - self._last_invalid_s < INVALID_INPUT_HOLD_S:
            code = max(code, DriverStatus.INVALID_INPUT)
        return DriverStatus(code)

    def _on_diagnostics(self) -> None:
        if self.driver is None or not self.active:
            return
        snap = self.driver.snapshot()
        code = self.current_code()
        age = snap.setpoint_age_s
        message = f"{code.name}: {self.commander_problem}" if self.commander_problem else code.name
        statuses = [diagnostic_status(f"{NODE_NAME}: pneumatics", _LEVEL[code], message, {
            "code": int(code),
            "code_name": code.name,
            "mode": self.driver.mode,
            "scheduling": self.scheduling,
            "supply_pressure_pa": f"{snap.supply_pressure:.1f}",
            "setpoint_age_s": "none" if math.isinf(age) else f"{age:.3f}",
            "invalid_setpoints": self._invalid_count,
            "last_invalid_reason": self._last_invalid_reason,
            "faults_injected": self._describe_faults(self.faults),
            "commanders": ", ".join(publisher_nodes(self, names.LENGTH_SETPOINT)),
            "commander_problem": self.commander_problem,
        })]
        t = snap.tubes
        for i, name in enumerate(self.names):
            candidates = (("clamped_low", t.clamped_low[i]), ("clamped_high", t.clamped_high[i]),
                          ("saturated", t.saturated[i]), ("leak_suspected", t.leak_suspected[i]),
                          ("sensor_stuck", t.sensor_stuck[i]))
            flags = [label for label, on in candidates if on]
            level = DiagnosticStatus.ERROR if t.sensor_stuck[i] else (DiagnosticStatus.WARN if flags
                                                                       else DiagnosticStatus.OK)
            statuses.append(diagnostic_status(f"{NODE_NAME}: {name}", level, ", ".join(flags) or "ok", {
                "length_m": f"{snap.measured_lengths[i]:.6f}",
                "reference_m": f"{snap.reference_lengths[i]:.6f}",
                "pressure_pa": f"{snap.pressures[i]:.1f}",
                "commanded_pa": f"{snap.commanded_pressures[i]:.1f}",
                **dict.fromkeys(flags, "true"),
            }))
        self.pub_diag.publish(diagnostic_array(self, statuses))


def main(args: list[str] | None = None) -> int:
    return run_node(DriverNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
