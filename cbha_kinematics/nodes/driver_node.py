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

Simulated time (docs/simtime.md): with ``use_sim_time: true`` and ``sim.publish_clock: true`` this node
is the clock master: it publishes ``/clock`` and advances simulated time one sensor tick at a time, in
lockstep (``lockstep.LockstepClock``): the plant steps by exactly one tick (``_step_plant``), then the
tick's measurements and ``/clock`` are published, and the next tick waits until the length setpoint due
for this tick (matched by header stamp, period ``sim.command_period_s``) has arrived. A wait longer than
``sim.stall_timeout_s`` (wall) is a stall: an ERROR log line and diagnostic naming the late topic and
its publishers; time holds until it arrives (or a new publisher replaces a dead one). With
``sim.await_commands`` (``cbha run --sim-time``) the command of the first tick is owed from the start:
the first tick's measurements go out once a command publisher subscribed to them is in the graph, and the
clock leaves its start only with the command stamped at it.
With ``use_sim_time: true`` and ``sim.publish_clock: false`` it follows an external /clock instead.
Faults (fault.*) can be changed at run time; the change is validated and logged.

driver.plant: ``lumped`` (default) = the tip is where the tube lengths put it (no tip output of its own);
``cosserat`` = the tube lengths also actuate a Cosserat-rod model of the arm under gravity
(cbha_kinematics.rod_plant, plant.*), stepped by the same elapsed time, and a simulated tracker
(cbha_kinematics.tracker, tracker.*) publishes its true tip on names.TIP_TRACKED (geometry_msgs/PoseStamped,
frame cbha_base, stamp = capture time). A diverging rod is logged once (ERROR), the tubes hold their
pressures and the tracker stops.
"""

from __future__ import annotations

import math
import os
import time
from array import array
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from cbha_kinematics import names
from cbha_kinematics.geometry import finite_array, validate_plausible_lengths
from cbha_kinematics.lockstep import NS_PER_S, LockstepClock, StampedStream, seconds_to_ns
from cbha_kinematics.nodes.common import (
    CLOCK_QOS,
    DIAGNOSTICS_QOS,
    SOURCE_CHECK_PERIOD_S,
    KindThrottle,
    accept_parameter_changes,
    apply_realtime_priority,
    clock_subscription,
    declare_geometry,
    declare_parameters,
    diagnostic_array,
    diagnostic_status,
    guard_clock,
    lengths_problem_kind,
    node_parameters,
    publisher_nodes,
    reject_change,
    run_node,
    sim_time_enabled,
    single_source_problem,
    stamp_problem_kind,
    stamp_to_nanoseconds,
    stamp_to_seconds,
    stream_qos,
    topic_publishers,
    tube_lengths_from_raw,
)
from cbha_kinematics.pneumatics import DriverStatus, Faults, PneumaticDriver, PneumaticsConfig, with_limits
from cbha_kinematics.rod_plant import RodDivergedError, RodPlant, RodPlantConfig
from cbha_kinematics.stamps import stamp_problem
from cbha_kinematics.tracker import TipTracker, TrackerConfig
from cbha_msgs.msg import TipPose, TubeLengths, TubePressures

NODE_NAME = names.DRIVER_NODE
INVALID_INPUT_HOLD_S = 2.0  # diagnostics report INVALID_INPUT this long after a rejected setpoint
REJECT_LOG_THROTTLE_S = 1.0  # repeats of one kind of rejected setpoint are logged at most this often

# Simulated time (docs/simtime.md; the sim.* parameters act only with use_sim_time: true).
CLOCK_TOPIC = "/clock"
SIM_START_S = 1.0  # simulated time starts here, not at 0: a zero stamp means "unset" in ROS
CLOCK_REPUBLISH_S = 0.1  # while paused or waiting, /clock is republished this often (wall; late joiners)
MAX_TICKS_PER_PUMP = 20  # ticks taken in one callback before other callbacks get their turn


PLANTS = ("lumped", "cosserat")
# Parameters: schema/driver_node.yaml (plant.* / tracker.* defaults: RodPlantConfig / TrackerConfig).
# fault.* apply at once; driver.* and pneumatics.* at the next configure (validated when set, as a whole set).
PARAMETERS = node_parameters(NODE_NAME)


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
        self.params = declare_parameters(self, PARAMETERS)
        self.names = joint_names(self.geometry.tube_count)
        self.driver: PneumaticDriver | None = None
        self.plant: RodPlant | None = None
        self.tracker: TipTracker | None = None
        self.plant_failure = ""
        self._plant_wall_s = 0.0
        self.active = False
        self._io_timers: list[Any] = []
        self._pubs: list[Any] = []
        self._sub = None
        self._tip_sub = None  # clock master: fk_node's poses, for the bounded follower lag
        self._last_tick: float | None = None
        self._last_invalid_s = -math.inf
        self._last_invalid_reason = ""
        self._invalid_count = 0
        self._reject_throttle = KindThrottle(REJECT_LOG_THROTTLE_S)
        self._max_future_stamp_s = float(self.params["driver.max_future_stamp_s"])
        self._max_setpoint_age_s = float(self.params["driver.max_setpoint_age_s"])
        self._allowed_commanders = [n for n in self.params["driver.allowed_commanders"] if n]
        self.commander_problem = ""
        self._state_fd: int | None = None
        self._flags: dict[str, Any] = {}
        self.faults = self._faults_from(self.params)
        self.sim_master = sim_time_enabled(self) and bool(self.params["sim.publish_clock"])
        self.lockstep: LockstepClock | None = None
        self._sensors_due = False  # master: the current tick's measurements are not out yet
        self._commander_was_ready = False  # master, sim.await_commands: the first tick's commander seen
        self._published_clock: list[int] = []  # the newest /clock values sent (their echoes are not strays)
        self._input_publishers: dict[str, set[bytes]] = {}  # lockstep input topic -> publisher gids
        self._wall_start = time.monotonic()
        if self.sim_master:
            self._steady = Clock(clock_type=ClockType.STEADY_TIME)
            self.clock_pub = self.create_publisher(ClockMsg, CLOCK_TOPIC, CLOCK_QOS)
            # "Pump now" is a one-shot steady timer (the events executor has no guard conditions).
            self._kick = self.create_timer(1e-6, self._on_kick, clock=self._steady)
            self._kick.cancel()
            self._pace = self.create_timer(1.0, self._on_pace, clock=self._steady)
            self._pace.cancel()
            subscription = clock_subscription(self)
            if subscription is not None:
                subscription.callback = self._on_clock_echo
        else:
            guard_clock(self)
        self.scheduling = apply_realtime_priority(
            self, "driver.realtime_priority", int(self.params["driver.realtime_priority"]), all_threads=False
        )
        accept_parameter_changes(self, PARAMETERS, self._on_parameters)
        if self.params["driver.autostart"]:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                raise ValueError("driver_node: configure failed (see the log line above); not starting")
            self.trigger_activate()

    # --- lifecycle -------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.driver = self._build_driver()
            self._build_plant()
        except ValueError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        qos = stream_qos(self)  # deep queues under sim time
        self.pub_lengths = self.create_lifecycle_publisher(TubeLengths,
                                                           names.relative(names.LENGTH_MEASURED), qos)
        self.pub_joints = self.create_lifecycle_publisher(JointState,
                                                          names.relative(names.JOINT_STATES), qos)
        self.pub_pressures = self.create_lifecycle_publisher(TubePressures,
                                                             names.relative(names.PRESSURES), qos)
        self.pub_diag = self.create_lifecycle_publisher(DiagnosticArray, names.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self._pubs = [self.pub_lengths, self.pub_joints, self.pub_pressures, self.pub_diag]
        self._msgs = (TubeLengths(), JointState(), TubePressures())
        for msg in self._msgs:
            msg.header.frame_id = names.frame(names.BASE_FRAME, self.get_namespace())
        self._msgs[1].name = self.names
        self._sub = self.create_subscription(TubeLengths,  # raw: decoded by common.tube_lengths_from_raw
                                             names.relative(names.LENGTH_SETPOINT), self._on_setpoint,
                                             qos, raw=True)
        self._last_tick = self._now_s()
        sensor_hz = self.get_parameter("driver.sensor_rate_hz").value
        diagnostics_hz = self.get_parameter("driver.diagnostics_rate_hz").value
        if self.sim_master:
            self._tip_sub = self.create_subscription(TipPose, names.relative(names.TIP_POSE),
                                                     self._on_tip_pose, qos)
            self.lockstep = self._build_lockstep(1.0 / sensor_hz)
            self._commander_was_ready = False
            # The master's own timers run on the steady clock: simulated time moves only through it.
            steady = self._steady
            self._io_timers = [self.create_timer(CLOCK_REPUBLISH_S, self._on_watch, clock=steady),
                               self.create_timer(1.0 / diagnostics_hz, self._on_diagnostics, clock=steady),
                               self.create_timer(SOURCE_CHECK_PERIOD_S, self._check_commanders,
                                                 clock=steady)]
            self._publish_clock(self.lockstep.now_ns)
        else:
            self._io_timers = [self.create_timer(1.0 / sensor_hz, self._on_tick),
                            self.create_timer(1.0 / diagnostics_hz, self._on_diagnostics),
                            self.create_timer(SOURCE_CHECK_PERIOD_S, self._check_commanders)]
        if self.tracker is not None:
            self.pub_tracked = self.create_lifecycle_publisher(PoseStamped, names.relative(names.TIP_TRACKED),
                                                               qos)
            self._pubs.append(self.pub_tracked)
            self._tracked_msg = PoseStamped()
            self._tracked_msg.header.frame_id = names.frame(names.BASE_FRAME, self.get_namespace())
            self._next_frame_s = -math.inf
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
        result = super().on_activate(state)
        if self.lockstep is not None:
            self._sensors_due = True  # the current tick's measurements go out when the clock first runs
            self._kick.reset()
        return result

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        assert self.driver is not None
        self._advance()
        mode = self.get_parameter("driver.deactivate_mode").value  # 'hold' or 'vent' (checked when set)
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
        for timer in self._io_timers:
            self.destroy_timer(timer)
        self._io_timers = []
        for sub in (self._sub, self._tip_sub):
            if sub is not None:
                self.destroy_subscription(sub)
        self._sub = self._tip_sub = None
        for pub in self._pubs:
            self.destroy_lifecycle_publisher(pub)
        self._pubs = []
        self.driver = None
        self.plant = None
        self.tracker = None

    # --- building --------------------------------------------------------------------------------
    def _build_driver(self) -> PneumaticDriver:
        config, initial = self._plant_setup({k: self.get_parameter(k).value for k in self.params})
        resumed = self._resume_lengths()
        return PneumaticDriver(config, initial if resumed is None else resumed, self.faults)

    def _plant_setup(self, values: dict[str, Any]) -> tuple[PneumaticsConfig, np.ndarray]:
        """The plant's config and initial lengths from these parameter values (ValueError naming one)."""
        g = self.geometry
        lower, upper = np.asarray(g.lower), np.asarray(g.upper)
        if np.ptp(lower) > 0 or np.ptp(upper) > 0:
            raise ValueError("geometry: per-tube length limits differ; the pneumatic model needs one range")
        pneumatics = {k.removeprefix("pneumatics."): v for k, v in values.items()
                      if k.startswith("pneumatics.")}
        config = with_limits(PneumaticsConfig.from_parameters(pneumatics), g.tube_count, lower[0], upper[0])
        initial_param = float(values["driver.initial_length_m"])
        if initial_param > 0.0:
            if not config.length_min_m <= initial_param <= config.length_max_m:
                raise ValueError(f"driver.initial_length_m: {initial_param} m outside the tube range "
                                 f"[{config.length_min_m}, {config.length_max_m}] m")
            return config, np.full(g.tube_count, initial_param)
        return config, np.asarray(g.home_lengths(), dtype=float)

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

    def _build_plant(self) -> None:
        """driver.plant cosserat: the rod at the initial tube lengths, settled, and the tracker."""
        kind = self.get_parameter("driver.plant").value
        if kind not in PLANTS:
            raise ValueError(f"driver.plant: expected one of {PLANTS}, got {kind!r}")
        self.plant = self.tracker = None
        self.plant_failure = ""
        if kind == "lumped":
            return
        assert self.driver is not None
        plant_params = {k.removeprefix("plant."): self.get_parameter(k).value
                        for k in self.params if k.startswith("plant.")}
        config = RodPlantConfig.from_parameters(plant_params)
        config = config.with_tube_stiffness(self.driver.static.stiffness)
        started = time.monotonic()
        plant = RodPlant(config, self.geometry, self.driver.bank.length)
        try:
            plant.settle(max_time_s=1.0, speed_tol_m_s=1e-4)
        except RodDivergedError as exc:
            raise ValueError(f"plant: {exc}") from None
        self.plant = plant
        tracker_params = {k.removeprefix("tracker."): self.get_parameter(k).value
                          for k in self.params if k.startswith("tracker.")}
        tracker = TrackerConfig.from_parameters(tracker_params)
        self.tracker = TipTracker(tracker) if tracker.enabled else None
        self._plant_wall_s = 0.0
        position, _ = plant.tip_pose_base()
        self.get_logger().info(
            f"plant: Cosserat rod, {plant.rod.n_elems} elements, dt {config.time_step_s:g} s (stable below "
            f"~{plant.stable_time_step_s():.1e} s), gravity {config.gravity_m_s2:g} m/s^2, mount pitch "
            f"{config.mount_pitch_rad:.4f} rad, first mode {plant.first_mode_rad_s / (2 * math.pi):.1f} Hz; "
            f"settled tip {np.round(position * 1e3, 2).tolist()} mm (base frame) in "
            f"{time.monotonic() - started:.1f} s; tracker "
            + (f"{tracker.rate_hz:g} Hz on {names.TIP_TRACKED}" if self.tracker else "off"))

    @staticmethod
    def _faults_from(values: dict[str, Any]) -> Faults:
        return Faults(leak_tube=int(values["fault.leak_tube"]),
                      leak_rate_per_s=float(values["fault.leak_rate_per_s"]),
                      stuck_sensor_tube=int(values["fault.stuck_sensor_tube"]),
                      supply_loss=bool(values["fault.supply_loss"]))

    def _build_lockstep(self, tick_s: float) -> LockstepClock:
        pause_at = float(self.get_parameter("sim.pause_at_s").value)
        assert self._sub is not None and self._tip_sub is not None
        commands = StampedStream(self._sub.topic_name,  # resolved in the node's namespace
                                 seconds_to_ns(self.get_parameter("sim.command_period_s").value))
        # fk_node's poses (one per measurement): optional, awaited only when they lag by more than the slack
        poses = StampedStream(self._tip_sub.topic_name, seconds_to_ns(tick_s), required=False,
                              slack_ns=seconds_to_ns(self.get_parameter("sim.follower_slack_s").value))
        clock = LockstepClock(seconds_to_ns(tick_s), [commands, poses],
                              realtime_factor=float(self.get_parameter("sim.realtime_factor").value),
                              stall_timeout_s=float(self.get_parameter("sim.stall_timeout_s").value),
                              start_ns=seconds_to_ns(SIM_START_S),
                              pause_at_ns=seconds_to_ns(pause_at) if pause_at >= 0.0 else None,
                              await_required=bool(self.get_parameter("sim.await_commands").value))
        first = (f"the command stamped {SIM_START_S:g} s owed from the start" if clock.await_required else
                 "at most real time until the first command")
        self.get_logger().info(
            f"clock master: /clock in lockstep, tick {tick_s * 1e3:g} ms, waiting for "
            f"{names.LENGTH_SETPOINT} every {commands.period_ns * 1e-6:g} ms ({first}), realtime factor "
            f"{clock.realtime_factor:g} (0 = as fast as possible), pause at {pause_at:g} s")
        return clock

    def _on_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """A change (each value already checked) is validated as a whole set first: the faults and the plant
        they describe; then fault.*, sim.realtime_factor and sim.pause_at_s apply at once, driver.* and
        pneumatics.* at the next configure."""
        values = {k: self.get_parameter(k).value for k in self.params}
        values.update({p.name: p.value for p in parameters})
        try:
            faults = self._faults_from(values).validated(self.geometry.tube_count)
            if any(not p.name.startswith("fault.") for p in parameters):
                self._plant_setup(values)
        except (ValueError, TypeError) as exc:
            self.get_logger().warning(f"parameter change rejected: {exc}")
            return reject_change(str(exc))
        if self.lockstep is not None:
            self._apply_sim_parameters(parameters)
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

    def _apply_sim_parameters(self, parameters: list[Parameter]) -> None:
        """sim.pause_at_s / sim.realtime_factor at run time (ranges checked by their descriptors)."""
        assert self.lockstep is not None
        for p in parameters:
            if p.name == "sim.pause_at_s":
                value = float(p.value)
                was_paused = self.lockstep.paused()
                self.lockstep.set_pause_at(seconds_to_ns(value) if value >= 0.0 else None)
                if was_paused and not self.lockstep.paused():
                    self._resume()
                now_s = self.lockstep.now_ns * 1e-9
                self.get_logger().info(f"clock: pause at {value:g} s (now {now_s:.3f} s)")
            elif p.name == "sim.realtime_factor":
                self.lockstep.set_realtime_factor(float(p.value))
        self._kick.reset()

    def _resume(self) -> None:
        """The held clock runs again: a known command publisher owes the command of the held tick (the
        resume instant is the same in every run, so the lockstep is exact from there on), unless it joined
        after the held tick's measurements went out (a restarted ik_node: ``StampedStream.resume``). Until
        2026-12-23 that one was owed the command too, which it could not send without the next tick's
        measurements: the clock stalled for good."""
        assert self.lockstep is not None
        self._update_input_publishers()
        commands = self.lockstep.inputs[0]
        if self._input_publishers.get(commands.topic):
            commands.resume(self.lockstep.now_ns, inputs_sent=not self._sensors_due)

    # --- simulated time (clock master) -----------------------------------------------------------
    def _pump(self) -> None:
        """Take every tick the lockstep allows now (bounded, then re-triggered so other callbacks run)."""
        clock = self.lockstep
        if clock is None or self.driver is None:
            return
        if self._sensors_due and not clock.paused() and self._commander_ready():
            self._publish_tick(clock.now_ns)
        for _ in range(MAX_TICKS_PER_PUMP):
            action, wait_s = clock.poll(time.monotonic())
            if action == "pace":
                self._pace_timer(wait_s)
                return
            if action != "tick":
                return
            now_ns, ended = clock.advance(time.monotonic())
            self._step_plant(clock.tick_ns / NS_PER_S)
            self._publish_tick(now_ns)
            if ended is not None:
                self.get_logger().info(f"lockstep resumed at t = {ended.now_ns * 1e-9:.3f} s: {ended.topic} "
                                       f"arrived after {ended.waited_s:.1f} s wall")
        self._kick.reset()

    def _pace_timer(self, wait_s: float) -> None:
        """One steady-clock wake-up after ``wait_s`` (realtime factor pacing)."""
        self._pace.cancel()
        self._pace.timer_period_ns = max(seconds_to_ns(wait_s), 100_000)
        self._pace.reset()

    def _on_kick(self) -> None:
        self._kick.cancel()
        self._pump()

    def _on_pace(self) -> None:
        self._pace.cancel()
        self._pump()

    def _step_plant(self, elapsed_s: float) -> None:
        """The plant interface of the lockstep: advance the simulated hardware by one tick [s]."""
        assert self.driver is not None
        self.driver.advance(elapsed_s)
        if self.plant is not None:
            self._advance_plant(elapsed_s)

    def _publish_tick(self, now_ns: int) -> None:
        """The tick's measurements (stamped ``now_ns``), then /clock = ``now_ns``; the node clock follows."""
        self.get_clock().set_ros_time_override(Time(nanoseconds=now_ns, clock_type=ClockType.ROS_TIME))
        self._log_transitions()
        if self.active:
            self._publish_sensors()
            self._sensors_due = False
        self._publish_clock(now_ns)

    def _publish_clock(self, now_ns: int) -> None:
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = divmod(now_ns, NS_PER_S)
        self.clock_pub.publish(msg)
        self._published_clock = [*self._published_clock[-7:], now_ns]

    def _on_clock_echo(self, msg: ClockMsg) -> None:
        """/clock as received by the master: its own values come back; anything else is a stray publisher,
        logged and answered with the master's time at once (followers reject the stray value anyway)."""
        t_ns = stamp_to_nanoseconds(msg.clock)
        if t_ns in self._published_clock or self.lockstep is None:
            return
        self.get_logger().warning(
            f"stray /clock value {t_ns * 1e-9:.6f} s while the simulated time is "
            f"{self.lockstep.now_ns * 1e-9:.6f} s (/clock publishers: "
            f"{topic_publishers(self, CLOCK_TOPIC)}); republishing the master clock",
            throttle_duration_sec=1.0)
        self._publish_clock(self.lockstep.now_ns)

    def _update_input_publishers(self) -> None:
        """A new publisher of a lockstep input (a restarted ik_node or fk_node): once the current tick's
        measurements are out, its stream starts again with its first message (until commands come, the
        clock runs at most at real time: the IK needs measurements to begin); before they are out (the
        first tick, held back until the commander is known) an owed command stays owed
        (``StampedStream.new_publisher``)."""
        clock = self.lockstep
        assert clock is not None
        for stream in clock.inputs:
            gids = {bytes(i.endpoint_gid) for i in self.get_publishers_info_by_topic(stream.topic)}
            if gids - self._input_publishers.get(stream.topic, set()):
                publishers = topic_publishers(self, stream.topic)
                if stream.new_publisher(inputs_sent=not self._sensors_due) or stream.due_ns is None:
                    self.get_logger().info(
                        f"{stream.topic} published by {publishers}: from its first message on, each tick "
                        "waits for its message due at or before it"
                        + ("" if not stream.slack_ns else f" minus {stream.slack_ns * 1e-9:g} s"))
                else:
                    self.get_logger().info(
                        f"{stream.topic} published by {publishers}: its message stamped "
                        f"{stream.due_ns * 1e-9:.3f} s is owed, then one every "
                        f"{stream.period_ns * 1e-6:g} ms")
            self._input_publishers[stream.topic] = gids

    def _commander_ready(self) -> bool:
        """May the first tick's measurements go out? Always, unless sim.await_commands: then only once a
        length-setpoint publisher is in the graph and its node subscribes to the measurements (it cannot
        miss them: the clock would wait for a command that never comes). Latched: once true it stays true
        (two graph queries per tick cost ~1 ms of a 5 ms tick; a later commander is handled by
        ``_update_input_publishers``)."""
        clock = self.lockstep
        if clock is None or not clock.await_required or self._commander_was_ready:
            return True
        commanders = {(i.node_namespace, i.node_name)
                      for i in self.get_publishers_info_by_topic(clock.inputs[0].topic)}
        readers = {(i.node_namespace, i.node_name)
                   for i in self.get_subscriptions_info_by_topic(self.pub_lengths.topic_name)}
        self._commander_was_ready = bool(commanders) and commanders <= readers
        return self._commander_was_ready

    def _on_watch(self) -> None:
        """Steady-clock watchdog: stall report, a replaced command publisher, /clock republish when idle."""
        clock = self.lockstep
        if clock is None:
            return
        self._update_input_publishers()
        stall = clock.check_stall(time.monotonic())
        if stall is not None:
            text = stall.describe(topic_publishers(self, stall.topic))
            # one call site per severity: rclpy raises ValueError ("Logger severity cannot be changed
            # between calls") when one call site logs at another severity; until 2026-12-23 an optional
            # stream's stall warning after a required stall's error killed driver_node here
            if stall.required:
                self.get_logger().error(text)
            else:
                self.get_logger().warning(text)
            self._on_diagnostics()
        action, _ = clock.poll(time.monotonic())
        if action in ("paused", "input"):
            self._publish_clock(clock.now_ns)
        self._pump()

    # --- runtime ---------------------------------------------------------------------------------
    def _now_s(self) -> float:
        """Node time [s]: steady clock in wall-clock mode, simulated time with use_sim_time."""
        if self.lockstep is not None:
            return self.lockstep.now_ns / NS_PER_S
        if sim_time_enabled(self):
            return self.get_clock().now().nanoseconds / NS_PER_S
        return time.monotonic()

    def _advance(self) -> None:
        """Advance the model by the node time since the previous call (the clock master steps it per tick)."""
        if self.lockstep is not None:
            return
        now = self._now_s()
        if self.driver is not None and self._last_tick is not None and now > self._last_tick:
            self.driver.advance(now - self._last_tick)
            if self.plant is not None:
                self._advance_plant(min(now - self._last_tick, self.driver.config.max_elapsed_s))
        self._last_tick = now

    def _advance_plant(self, elapsed_s: float) -> None:
        """Step the rod with the tubes' true lengths; record its tip for the tracker; divergence -> hold."""
        assert self.plant is not None and self.driver is not None
        started = time.monotonic()
        try:
            self.plant.advance(elapsed_s, self.driver.bank.length)
        except RodDivergedError as exc:
            self.plant_failure = str(exc)
            self.plant = self.tracker = None
            self.driver.set_mode("hold")
            self.get_logger().error(f"PLANT_DIVERGED: {exc}; tubes holding their pressures, tracker stopped")
            return
        self._plant_wall_s += time.monotonic() - started
        if self.tracker is not None:
            position, rotation = self.plant.tip_pose_base()
            self.tracker.record(self._stamp_clock_s(), position, rotation)

    def _stamp_clock_s(self) -> float:
        """Time of the node's stamps [s]: the lockstep's new tick, else the node clock."""
        if self.lockstep is not None:
            return self.lockstep.now_ns / NS_PER_S
        return self.get_clock().now().nanoseconds / NS_PER_S

    def _publish_tracked(self) -> None:
        """The tracker frames due by now (grid 1/tracker.rate_hz), each the true tip one latency before its
        publication time, stamped with that capture time; dropped frames are not published."""
        if self.tracker is None:
            return
        now = self._stamp_clock_s()
        period = 1.0 / self.tracker.config.rate_hz
        if not math.isfinite(self._next_frame_s) or self._next_frame_s < now - 1.0:
            self._next_frame_s = math.floor(now / period) * period
        while self._next_frame_s <= now:
            frame = self.tracker.measure(self._next_frame_s)
            self._next_frame_s += period
            if frame is None:
                continue
            msg = self._tracked_msg
            msg.header.stamp = Time(nanoseconds=round(frame.stamp_s * NS_PER_S)).to_msg()
            p, q = msg.pose.position, msg.pose.orientation
            p.x, p.y, p.z = (float(v) for v in frame.position)
            q.x, q.y, q.z, q.w = (float(v) for v in frame.quaternion)
            self.pub_tracked.publish(msg)

    def _on_setpoint(self, raw: bytes) -> None:
        msg = tube_lengths_from_raw(raw)
        if self.driver is None or not self.active:
            self.get_logger().info("length setpoint ignored: driver not active", throttle_duration_sec=5.0)
            return
        several = self._sub is not None and self._sub.get_publisher_count() > 1
        if (several or self.commander_problem or self._allowed_commanders) and self._check_commanders():
            return  # holding: the setpoints of more than one commander are not used
        self._advance()
        stamp = stamp_to_seconds(msg.header.stamp)
        if self.lockstep is not None:
            self._count_command(stamp_to_nanoseconds(msg.header.stamp))
        now = self.get_clock().now().nanoseconds * 1e-9
        problem = stamp_problem(stamp, now, self._max_setpoint_age_s, self._max_future_stamp_s)
        if problem:
            self._reject_setpoint(stamp_problem_kind(stamp, now), f"length setpoint {problem}")
            return
        try:
            # Beyond the limits + margin: rejected; inside the margin: clamped and reported below.
            lengths = finite_array(msg.lengths, self.geometry.tube_count, "length setpoint")
            validate_plausible_lengths(lengths, self.geometry, name="length setpoint")
            result = self.driver.set_setpoint(lengths, stamp_s=stamp)
        except ValueError as exc:
            self._reject_setpoint(lengths_problem_kind(msg.lengths, self.geometry.tube_count), str(exc))
            return
        if result.clamped:
            c = self.driver.config
            outside = np.flatnonzero(result.below | result.above)
            bad = [f"{self.names[i]}={msg.lengths[i]:.4f}" for i in outside]
            self.get_logger().warning(f"length setpoint outside [{c.length_min_m}, {c.length_max_m}] m "
                                      f"clamped (SETPOINT_CLAMPED): {', '.join(bad)}",
                                      throttle_duration_sec=1.0)

    def _reject_setpoint(self, kind: str, reason: str) -> None:
        """Count and report a rejected length setpoint (INVALID_INPUT); the log line is throttled per
        ``kind`` (common.KindThrottle): the first of each kind at once, repeats of it at most once per
        REJECT_LOG_THROTTLE_S."""
        assert self.driver is not None
        self._invalid_count += 1
        self._last_invalid_s = self.driver.time_s
        self._last_invalid_reason = reason
        if self._reject_throttle.allow(kind):
            self.get_logger().error(f"invalid length setpoint rejected (INVALID_INPUT), holding the last "
                                    f"valid one: {reason}")

    def _on_tip_pose(self, msg: TipPose) -> None:
        """Lockstep (clock master): fk_node's pose for a tick; the clock may be waiting for it."""
        clock = self.lockstep
        if clock is not None:
            poses = clock.inputs[1]
            waiting = clock.missing() is poses
            poses.accept(stamp_to_nanoseconds(msg.header.stamp), clock.now_ns)
            if waiting:
                self._kick.reset()

    def _count_command(self, stamp_ns: int) -> None:
        """Lockstep: the setpoint counts for its tick (matched by stamp), then the clock may move on."""
        assert self.lockstep is not None
        problem = self.lockstep.inputs[0].accept(stamp_ns, self.lockstep.now_ns)
        if problem and "ahead" in problem:
            self.get_logger().warning(problem, throttle_duration_sec=1.0)
        self._kick.reset()

    def _on_tick(self) -> None:
        if self.driver is None:
            return
        self._advance()
        self._log_transitions()
        if self.active:
            self._publish_sensors()

    def _publish_sensors(self) -> None:
        """Measured lengths, joint states and pressures of the model now, stamped with the node clock."""
        d = self.driver
        assert d is not None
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
        self._publish_tracked()
        self._save_state(d.bank.length)

    def _log_transitions(self) -> None:
        """One log line when a condition starts or ends (not one per tick); text built only then. A change
        is also reported on /diagnostics at once: the periodic report runs on the wall clock, and under
        simulated time faster than real time a goal could end before trajectory_node heard of a fault."""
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
        self._on_diagnostics()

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
        if self.lockstep is not None:
            statuses.append(self._lockstep_status())
        statuses.append(self._plant_status())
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


    def _lockstep_status(self) -> DiagnosticStatus:
        """'driver_node: lockstep': ERROR naming the late topic and its publishers while stalled."""
        clock = self.lockstep
        assert clock is not None
        wall = time.monotonic() - self._wall_start
        values = {"sim_time_s": f"{clock.now_ns * 1e-9:.3f}", "ticks": clock.ticks,
                  "realtime_factor_setting": clock.realtime_factor,
                  "realtime_factor_mean": f"{clock.now_ns * 1e-9 / wall:.3f}" if wall > 0 else "",
                  "paused": clock.paused()}
        stall = clock.stall
        if stall is not None:
            publishers = topic_publishers(self, stall.topic)
            values.update(waiting_for=stall.topic, late=publishers, due_s=f"{stall.due_ns * 1e-9:.3f}")
            return diagnostic_status(f"{NODE_NAME}: lockstep", DiagnosticStatus.ERROR,
                                     stall.describe(publishers), values)
        message = "paused" if clock.paused() else "running"
        return diagnostic_status(f"{NODE_NAME}: lockstep", DiagnosticStatus.OK, message, values)

    def _plant_status(self) -> DiagnosticStatus:
        """`driver_node: plant`: which plant, the rod's simulated time and cost, the tracker's counts."""
        kind = self.get_parameter("driver.plant").value
        if self.plant_failure:
            return diagnostic_status(f"{NODE_NAME}: plant", DiagnosticStatus.ERROR, "PLANT_DIVERGED",
                                     {"plant": kind, "reason": self.plant_failure})
        values: dict[str, Any] = {"plant": kind}
        if self.plant is not None:
            sim = self.plant.time_s
            values.update(rod_time_s=f"{sim:.3f}", rod_wall_s=f"{self._plant_wall_s:.3f}",
                          real_time_factor=f"{sim / self._plant_wall_s:.2f}" if self._plant_wall_s else "n/a")
        if self.tracker is not None:
            values.update(tracker_frames=self.tracker.frames, tracker_dropped=self.tracker.dropped)
        return diagnostic_status(f"{NODE_NAME}: plant", DiagnosticStatus.OK, kind, values)


# What suite_node composes (names.COMPOSABLE_NODES: the module of that name, this attribute).
NODE_CLASS = DriverNode


def main(args: list[str] | None = None) -> int:
    return run_node(NODE_CLASS, args)


if __name__ == "__main__":
    raise SystemExit(main())
