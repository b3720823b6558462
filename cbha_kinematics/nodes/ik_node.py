"""ik_node: the resolved-rate loop (paper eq. 7) on a timer: setpoints + measured lengths -> length setpoints.

Thin node: the IK step is ``ik.ResolvedRateIK`` (W, K, damping, limits, task: the ``ik.*`` parameters,
``ik.IKConfig``); the cycle around it (start from the measured lengths, hold, stale/absent setpoint ramp,
feedback timeout, extrapolation, feedback choice) is ``ik_loop.IKLoop``. This module only converts
messages <-> arrays, declares the parameters and publishes.

Topics: subscribes ``/cbha/setpoint`` (TrajectorySetpoint) and ``/cbha/tube_lengths/measured``
(TubeLengths); publishes ``/cbha/tube_lengths/setpoint`` (TubeLengths) and ``/cbha/ik/status`` (IKStatus)
every cycle, ``/diagnostics`` every ``diagnostics_period_s``. The cycle rate is ``ik.rate_hz``.
Servo streaming (``servo.Servo``, docs/commands.md): ``servo/twist`` (TwistStamped) and ``servo/pose``
(PoseStamped) become the setpoint of each cycle while no trajectory setpoints arrive; the servo's
DECELERATING / HALTED / POSE_ACHIEVED replace OK on the IK status. Fresh setpoints (a goal, a trajectory)
preempt the servo; servo commands while setpoints are fresh are refused, counted and warned about.
Run-time changes (``ros2 param set`` / SetParameters): every ``ik.*`` parameter (W = ``ik.joint_weights``,
K = ``ik.gains``, damping, limits, task, rate) and the loop parameters, validated by building the new
IKConfig / LoopSettings first: an invalid set is rejected with the reason, the running loop is untouched.

Simulated time (``use_sim_time: true``, docs/simtime.md): the cycle due at simulated time t runs only once
the inputs due at or before t have arrived (matched by header stamp: the setpoint stream every
``lockstep.setpoint_period_s``, the measured lengths every ``lockstep.measurement_period_s``), so its
result does not depend on message timing. An input missing for ``lockstep.input_timeout_s`` (wall) is
logged; the setpoint stream is then treated as ended (a stopped trajectory) and the cycle runs without
it; the measurements come with the clock itself, so the cycle keeps waiting for them.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Header

from cbha_kinematics import names
from cbha_kinematics.config import subtree
from cbha_kinematics.ik import IKConfig, ResolvedRateIK
from cbha_kinematics.ik_loop import IKLoop, LoopSettings, Setpoint, parse_setpoint
from cbha_kinematics.kinematics import tip_pose
from cbha_kinematics.lockstep import StampedStream, seconds_to_ns
from cbha_kinematics.nodes.common import (
    DIAGNOSTICS_QOS,
    SOURCE_CHECK_PERIOD_S,
    KindThrottle,
    RateMonitor,
    accept_parameter_changes,
    apply_realtime_priority,
    create_cycle_timer,
    declare_geometry,
    declare_parameters,
    destroy_cycle_timer,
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
from cbha_kinematics.servo import Servo, ServoSettings, tilt_from_quaternion
from cbha_kinematics.stamps import stamp_problem
from cbha_kinematics.status import IKStatusCode
from cbha_msgs.msg import IKStatus, TrajectorySetpoint, TubeLengths

NODE_NAME = names.IK_NODE

# Parameters: schema/ik_node.yaml. Changeable at run time: every ik.* (ik.IKConfig) and the cycle's
# (ik_loop.LoopSettings; the rate is ik.rate_hz); the others are read-only.
PARAMETERS = node_parameters(NODE_NAME)
_SERVO_CODES = (IKStatusCode.OK, IKStatusCode.RATE_LIMITED)  # the servo's own code replaces these
_LEVEL = {IKStatusCode.OK: DiagnosticStatus.OK, IKStatusCode.WAITING_FOR_SETPOINT: DiagnosticStatus.OK,
          IKStatusCode.RATE_LIMITED: DiagnosticStatus.OK}


class IkNode(Node):
    """Resolved-rate IK on a timer: TrajectorySetpoint + measured TubeLengths -> TubeLengths + IKStatus."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME, namespace=names.DEFAULT_NAMESPACE)
        self.geometry = declare_geometry(self)
        n = self.geometry.tube_count
        self.params = declare_parameters(self, PARAMETERS)
        self.servo = Servo(ServoSettings.from_parameters(subtree(self.params, "servo")),
                           names.frame(names.BASE_FRAME, self.get_namespace()))
        self.servo_counts = {"twist": 0, "pose": 0, "refused": 0, "rejected": 0, "scaled": 0}
        self._setpoint_rx_s = -math.inf
        self.throttle_s = float(self.params["log_throttle_s"])
        self.log_throttle = KindThrottle(self.throttle_s)  # per kind of line, not per call site
        self.max_future_stamp_s = float(self.params["max_future_stamp_s"])
        self.max_measurement_age_s = float(self.params["max_measurement_age_s"])
        ik_config = self._ik_config(self.params)
        settings = self._settings(self.params, ik_config)
        self.loop = IKLoop(self.geometry, ResolvedRateIK(self.geometry, ik_config), settings)
        self.ik_config = ik_config

        qos = stream_qos(self)  # deep queues under sim time
        self.cmd_pub = self.create_publisher(TubeLengths, names.relative(names.LENGTH_SETPOINT), qos)
        self.status_pub = self.create_publisher(IKStatus, names.relative(names.IK_STATUS), qos)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.setpoint_sub = self.create_subscription(TrajectorySetpoint,
                                                     names.relative(names.SETPOINT), self.on_setpoint, qos)
        self.measured_sub = self.create_subscription(TubeLengths, names.relative(names.LENGTH_MEASURED),
                                                     self.on_measured, qos, raw=True)  # 200 Hz: decoded here
        self.create_subscription(Header, names.relative(names.SETPOINT_END), self.on_setpoint_end, qos)
        self.create_subscription(PoseStamped, names.relative(names.TIP_TRACKED), self.on_tracked, qos)
        self.create_subscription(TwistStamped, names.relative(names.SERVO_TWIST), self.on_twist, qos)
        self.create_subscription(PoseStamped, names.relative(names.SERVO_POSE), self.on_pose, qos)
        accept_parameter_changes(self, PARAMETERS, self.on_parameters)

        # Reused messages: publish() serialises immediately, so one instance each is enough.
        self._cmd = TubeLengths()
        self._cmd.header.frame_id = names.frame(names.BASE_FRAME, self.get_namespace())
        self._status = IKStatus()
        self._no_flags = [False] * n

        self.following_warn_m = float(self.params["following_error_warn_m"])
        self.following_error_m = 0.0
        self.following_warnings = 0
        self.cycles = 0
        self.code_counts: dict[int, int] = {}
        self.rejected = {"setpoint": 0, "measurement": 0}
        self.last_code: IKStatusCode | None = None
        self.last_message = ""
        self.period_max_s = 0.0
        self.compute_max_s = 0.0
        self._compute_sum_s = 0.0
        self.realtime = apply_realtime_priority(
            self, "realtime_priority", int(self.params["realtime_priority"]), all_threads=False
        )
        # Lockstep (use_sim_time): the inputs a cycle waits for, the cycle waiting for them.
        self.lockstep_inputs: dict[str, StampedStream] = {}
        self._pending_ns: int | None = None
        self._last_cycle_ns = -1
        self._pending_since = 0.0
        if sim_time_enabled(self):
            guard_clock(self)
            self.lockstep_inputs = {
                names.SETPOINT: StampedStream(self.setpoint_sub.topic_name, seconds_to_ns(
                    self.params["lockstep.setpoint_period_s"]), required=False),
                names.LENGTH_MEASURED: StampedStream(self.measured_sub.topic_name, seconds_to_ns(
                    self.params["lockstep.measurement_period_s"]), required=True, wait_for_first=True),
            }
            self.create_timer(0.05, self._check_pending, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.timer = create_cycle_timer(self, settings.period_s, self.on_timer)
        self.rate_monitor = RateMonitor("ik.rate_hz", settings.rate_hz)
        self.create_timer(float(self.params["diagnostics_period_s"]), self.publish_diagnostics)
        self.create_timer(SOURCE_CHECK_PERIOD_S, self.check_drivers)
        self.get_logger().info(
            f"ik_node: {names.SETPOINT} + {names.LENGTH_MEASURED} -> {names.LENGTH_SETPOINT}, "
            f"{names.IK_STATUS} at {ik_config.rate_hz:g} Hz; task {ik_config.task}, "
            f"W {list(ik_config.joint_weights)}, K {list(ik_config.gains)}, feedback {settings.feedback}, "
            f"lead {settings.lead_time_s:g} s, plant delay {settings.plant_delay_s:g} s"
        )

    # --- parameters -------------------------------------------------------------------------------
    @staticmethod
    def _ik_config(values: dict[str, Any]) -> IKConfig:
        return IKConfig.from_parameters(subtree(values, "ik"))

    @staticmethod
    def _settings(values: dict[str, Any], ik_config: IKConfig) -> LoopSettings:
        loop = {k: v for k, v in values.items() if "." not in k}
        loop["rate_hz"] = ik_config.rate_hz
        return LoopSettings.from_parameters(loop)

    def on_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Apply a run-time change (each value already checked) once the whole set builds a valid IKConfig /
        LoopSettings; else reject it with the reason, the running loop untouched."""
        values = {**self.params, **{p.name: p.value for p in parameters}}
        try:
            ik_config = self._ik_config(values)
            settings = self._settings(values, ik_config)
            ik = ResolvedRateIK(self.geometry, ik_config)
            servo_settings = ServoSettings.from_parameters(subtree(values, "servo"))
        except (ValueError, TypeError) as exc:
            self.get_logger().warning(f"parameter change rejected: {exc}")
            return reject_change(str(exc))
        old_rate = self.loop.settings.rate_hz
        self.loop.set_ik(ik)
        self.loop.set_settings(settings)
        self.servo.settings = servo_settings
        self.ik_config = ik_config
        self.params = values
        if settings.rate_hz != old_rate:
            destroy_cycle_timer(self, self.timer)
            self.timer = create_cycle_timer(self, settings.period_s, self.on_timer)
            self.rate_monitor.reset(settings.rate_hz)
        self.get_logger().info("parameters changed: " + ", ".join(f"{p.name}={p.value}" for p in parameters))
        return SetParametersResult(successful=True)

    # --- inputs -----------------------------------------------------------------------------------
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def on_setpoint(self, msg: TrajectorySetpoint) -> None:
        p, v = msg.position, msg.velocity
        stamp, now = stamp_to_seconds(msg.header.stamp), self._now_s()
        # Too old is judged every cycle (STALE_SETPOINT); too far ahead would never grow old.
        problem = stamp_problem(stamp, now, math.inf, self.max_future_stamp_s)
        if problem:
            self._reject("setpoint", stamp_problem_kind(stamp, now),
                         f"rejected {names.SETPOINT}: setpoint {problem}")
            return
        try:
            sp = parse_setpoint((p.x, p.y, p.z), (v.x, v.y, v.z), msg.has_tilt, (msg.theta_x, msg.theta_y),
                                (msg.theta_x_rate, msg.theta_y_rate), stamp)
        except ValueError as exc:
            self._reject("setpoint", "non_finite", f"rejected {names.SETPOINT}: {exc}")
            return
        self._setpoint_rx_s = self._now_s()
        if self.servo.active:
            self.servo.reset()
            if self.log_throttle.allow("servo_preempted"):
                self.get_logger().info("servo streaming preempted by setpoints (a goal or trajectory)")
        self.loop.on_setpoint(sp)
        self._arrived(names.SETPOINT, msg.header.stamp)

    # --- servo streaming --------------------------------------------------------------------------
    def _servo_allowed(self, which: str, now_s: float) -> bool:
        """One source at a time: refused (counted, warned) while trajectory setpoints are fresh."""
        if now_s - self._setpoint_rx_s <= self.loop.settings.setpoint_timeout_s:
            self.servo_counts["refused"] += 1
            if self.log_throttle.allow(("servo_refused", which)):
                self.get_logger().warning(f"servo/{which} refused: a trajectory or goal is running "
                                          f"(setpoints arriving; {self.servo_counts['refused']} refused so "
                                          "far); cancel it first")
            return False
        return True

    def _servo_input(self, which: str, apply: Any) -> None:
        now = self._now_s()
        if not self._servo_allowed(which, now):
            return
        try:
            warning = apply(now)
        except ValueError as exc:
            self.servo_counts["rejected"] += 1
            if self.log_throttle.allow(("servo_rejected", which)):
                self.get_logger().warning(f"rejected servo/{which}: {exc}")
            return
        self.servo_counts[which] += 1
        if warning:
            self.servo_counts["scaled"] += 1
            if self.log_throttle.allow(("servo_scaled", which)):
                self.get_logger().warning(f"servo/{which}: {warning}")

    def on_twist(self, msg: TwistStamped) -> None:
        t = msg.twist
        self._servo_input("twist", lambda now: self.servo.on_twist(
            (t.linear.x, t.linear.y, t.linear.z), (t.angular.x, t.angular.y), msg.header.frame_id, now))

    def on_pose(self, msg: PoseStamped) -> None:
        p, q = msg.pose.position, msg.pose.orientation

        def apply(now: float) -> str:
            tilt = tilt_from_quaternion(q.x, q.y, q.z, q.w)
            return self.servo.on_pose((p.x, p.y, p.z), tilt, msg.header.frame_id, now)

        self._servo_input("pose", apply)

    def check_drivers(self) -> None:
        """More than one publisher of measured lengths (a second driver): the loop holds, DUPLICATE_DRIVER."""
        measured = self.resolve_topic_name(names.relative(names.LENGTH_MEASURED))
        problem = single_source_problem(publisher_nodes(self, measured), measured)
        if problem != self.loop.duplicate_driver:
            self.loop.duplicate_driver = problem
            if problem:
                self.get_logger().error(f"DUPLICATE_DRIVER: {problem}: holding the last command")
            else:
                self.get_logger().info("one driver again: tracking")

    def on_measured(self, raw: bytes) -> None:
        msg = tube_lengths_from_raw(raw)  # the fields, without building rclpy's message (~55 us less)
        if self.measured_sub.get_publisher_count() > 1 and not self.loop.duplicate_driver:
            self.check_drivers()
        now, stamp = self._now_s(), stamp_to_seconds(msg.header.stamp)
        problem = stamp_problem(stamp, now, self.max_measurement_age_s, self.max_future_stamp_s)
        if problem:
            self._reject("measurement", stamp_problem_kind(stamp, now),
                         f"rejected {names.LENGTH_MEASURED}: measured lengths {problem}")
            return
        try:
            self.loop.on_measurement(msg.lengths, stamp, now)
        except ValueError as exc:
            self._reject("measurement", lengths_problem_kind(msg.lengths, self.geometry.tube_count),
                         f"rejected {names.LENGTH_MEASURED}: {exc}")
            return
        cmd = self.loop.command
        if cmd is not None and self.loop.measured is not None:
            deviation = float(np.max(np.abs(self.loop.measured - cmd)))
            self.following_error_m = deviation
            if deviation > self.following_warn_m:
                self.following_warnings += 1
                if self.log_throttle.allow("not_following"):
                    self.get_logger().warning(
                        f"driver not following: a measured tube length is {deviation * 1e3:.1f} mm from the "
                        "command (supply loss or a driver fault?)")
        if self.loop.initialised_from_measurement:
            self.loop.initialised_from_measurement = False
            cmd = self.loop.command
            assert cmd is not None
            self.get_logger().info("command initialised from the measured lengths [mm]: "
                                   f"{np.round(cmd * 1e3, 3).tolist()}")
        self._arrived(names.LENGTH_MEASURED, msg.header.stamp)

    # --- lockstep (use_sim_time) ------------------------------------------------------------------
    def on_setpoint_end(self, msg: Header) -> None:
        """trajectory_node's setpoint stream ended with its setpoint stamped ``msg.header``: under simulated
        time no later setpoint is waited for (a cycle waiting for one runs now). On the wall clock nothing
        changes: the setpoint timeout and the hold work as for a publisher that stops silently."""
        stream = self.lockstep_inputs.get(names.SETPOINT)
        if stream is None:
            return
        stream.end_after(stamp_to_nanoseconds(msg.stamp))
        self._run_pending_if_complete()

    def _arrived(self, topic: str, stamp: Any) -> None:
        """An input arrived: count it for its stream, run a cycle that was waiting for it."""
        stream = self.lockstep_inputs.get(topic)
        if stream is None:
            return
        stream.accept(stamp_to_nanoseconds(stamp))
        self._run_pending_if_complete()

    def _run_pending_if_complete(self) -> None:
        """Run the waiting cycle once none of its inputs is missing any more."""
        if self._pending_ns is not None and not self._missing(self._pending_ns):
            self._run_pending()

    def _missing(self, t_ns: int) -> list[StampedStream]:
        return [s for s in self.lockstep_inputs.values() if s.missing_at(t_ns)]

    def _run_pending(self) -> None:
        t_ns, self._pending_ns = self._pending_ns, None
        assert t_ns is not None
        self.cycle(t_ns)

    def _check_pending(self) -> None:
        """Steady-clock check: an input missing longer than lockstep.input_timeout_s is treated as ended."""
        if self._pending_ns is None:
            return
        waited = time.monotonic() - self._pending_since
        if waited < float(self.params["lockstep.input_timeout_s"]):
            return
        self._pending_since = time.monotonic()  # the next report after another timeout
        missing = self._missing(self._pending_ns)
        for stream in missing:
            due = "any time" if stream.due_ns is None else f"{stream.due_ns * 1e-9:.3f} s"
            action = "treating it as ended" if not stream.required else "waiting (the clock master sends it)"
            self.get_logger().warning(
                f"lockstep: no {stream.topic} stamped {due} for {waited:.1f} s wall "
                f"(publishers: {topic_publishers(self, stream.topic)}): {action}")
            stream.ended = not stream.required
        if not any(stream.required for stream in missing):
            self._run_pending()

    def on_tracked(self, msg: PoseStamped) -> None:
        """A tracker frame (task frame; stamp = capture time): the loop's model bias (feedback tracker)."""
        if self.loop.settings.feedback != "tracker":
            return
        p = msg.pose.position
        try:
            self.loop.on_tracked((p.x, p.y, p.z), stamp_to_seconds(msg.header.stamp), self._now_s())
        except ValueError as exc:
            if self.log_throttle.allow("tracked_rejected"):
                self.get_logger().warning(f"rejected {names.TIP_TRACKED}: {exc}")

    def _reject(self, which: str, kind: str, text: str) -> None:
        """Count a rejected input ('setpoint' / 'measurement'), tell the loop and log ``text``, throttled per
        (input, ``kind``): the first line of a new kind (a stamp after a value problem) comes at once."""
        self.rejected[which] += 1
        self.loop.on_invalid(which, text)
        if self.log_throttle.allow((which, kind)):
            self.get_logger().warning(text)

    # --- the cycle (hot path) ---------------------------------------------------------------------
    def on_timer(self) -> None:
        now_ns = self.get_clock().now().nanoseconds
        if self.lockstep_inputs:
            # A timer made overdue by a clock step fires at the step's time: the cycle belongs to the last
            # tick of the rate's grid (multiples of the period from t = 0), so its stamp is the same in
            # every run and the clock master's expectation (previous stamp + period) holds.
            now_ns -= now_ns % self.timer.timer_period_ns
            if now_ns <= self._last_cycle_ns:
                return
            if self._pending_ns is not None:  # the clock moved on without our command: do not lose the cycle
                self._run_pending()
            if self._missing(now_ns):
                self._pending_ns, self._pending_since = now_ns, time.monotonic()
                return
        self.cycle(now_ns)

    def cycle(self, now_ns: int) -> None:
        """One IK cycle at node time ``now_ns``: command + status published, stamped ``now_ns``."""
        start = time.perf_counter()
        self._last_cycle_ns = now_ns
        rate_warning = self.rate_monitor.tick(now_ns * 1e-9)
        if rate_warning:
            self.get_logger().warning(rate_warning)
        servo = None
        if self.servo.active and self.loop.command is not None:
            servo = self.servo.step(now_ns * 1e-9, self.loop.settings.period_s,
                                    tip_pose(self.loop.command, self.geometry))
            self.loop.on_setpoint(Setpoint(servo.chi, servo.chi_rate, True, now_ns * 1e-9))
        try:
            r = self.loop.cycle(now_ns * 1e-9)
        except (ValueError, ArithmeticError) as exc:  # never let a cycle kill the node: hold
            if self.log_throttle.allow("cycle_failed"):
                self.get_logger().error(f"IK cycle failed, holding the last command: {exc}")
            r = self.loop.hold_after_error(now_ns * 1e-9, f"IK cycle failed: {exc}")
        if servo is not None and servo.code is not None and r.code in _SERVO_CODES:
            r.code, r.message = servo.code, servo.message
        sec, nsec = divmod(now_ns, 1_000_000_000)
        if r.command is not None:
            cmd = self._cmd
            cmd.header.stamp.sec, cmd.header.stamp.nanosec = sec, nsec
            cmd.lengths = self.geometry.sensor_lengths(r.command).tolist()
            self.cmd_pub.publish(cmd)
        st = self._status
        st.header.stamp.sec, st.header.stamp.nanosec = sec, nsec
        st.code = int(r.code)
        st.message = r.message
        step = r.step
        if step is not None:
            st.task_error = step.task_error.tolist()
            st.position_error = float(step.position_error_m)
            st.condition_number = float(step.condition_number)
            st.manipulability = float(step.manipulability)
            st.damping = float(step.damping)
            st.at_lower_limit = step.at_lower.tolist()
            st.at_upper_limit = step.at_upper.tolist()
            st.rate_scale = float(step.rate_scale)
        elif self.last_code is None or r.code != self.last_code:
            # Holding: no step this cycle; keep the last step's numbers, flags from the held command.
            if r.command is not None:
                st.at_lower_limit = (r.command <= self.geometry.model_lower).tolist()
                st.at_upper_limit = (r.command >= self.geometry.model_upper).tolist()
            else:
                st.at_lower_limit = st.at_upper_limit = self._no_flags
            st.rate_scale = 1.0
        st.cycle_period = float(r.period_s)
        compute = time.perf_counter() - start
        st.compute_time = compute
        self.status_pub.publish(st)

        self.cycles += 1
        code = int(r.code)
        self.code_counts[code] = self.code_counts.get(code, 0) + 1
        self._compute_sum_s += compute
        if compute > self.compute_max_s:
            self.compute_max_s = compute
        if self.cycles > 1 and r.period_s > self.period_max_s:
            self.period_max_s = r.period_s
        if r.code != self.last_code:
            self._on_transition(r.code, r.message)

    def _on_transition(self, code: IKStatusCode, message: str) -> None:
        """One log line per status change (throttled per code: a status flapping between codes logs each
        code at most once per log_throttle_s; a change to a code not logged lately is logged at once)."""
        previous = self.last_code
        self.last_code, self.last_message = code, message
        if previous is None and code == IKStatusCode.NO_FEEDBACK:
            return
        if not self.log_throttle.allow(("status", code)):
            return
        text = f"status {code.name}: {message}"
        # One call site per severity: rclpy refuses a severity change at one call site.
        if code in _LEVEL:
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)

    # --- diagnostics ------------------------------------------------------------------------------
    def publish_diagnostics(self) -> None:
        code = self.last_code if self.last_code is not None else IKStatusCode.NO_FEEDBACK
        level = _LEVEL.get(code, DiagnosticStatus.WARN)
        if self.following_error_m > self.following_warn_m:
            level = max(level, DiagnosticStatus.WARN)
        if code in (IKStatusCode.INVALID_INPUT, IKStatusCode.DUPLICATE_DRIVER):
            level = DiagnosticStatus.ERROR
        mean_compute = self._compute_sum_s / self.cycles if self.cycles else 0.0
        values = {
            "code": code.name,
            "cycles": self.cycles,
            "rate_hz": self.loop.settings.rate_hz,
            "rate_achieved_hz": f"{self.rate_monitor.achieved_hz:.1f}",
            "period_max_s": f"{self.period_max_s:.6f}",
            "compute_mean_s": f"{mean_compute:.6f}",
            "compute_max_s": f"{self.compute_max_s:.6f}",
            "rejected_setpoints": self.rejected["setpoint"],
            "rejected_measurements": self.rejected["measurement"],
            "feedback": self.loop.settings.feedback,
            "following_error_m": f"{self.following_error_m:.6f}",
            "following_warnings": self.following_warnings,
            "task": self.ik_config.task,
            "servo_active": self.servo.active,
            **{f"servo_{k}": v for k, v in self.servo_counts.items()},
            **{f"count_{IKStatusCode(k).name}": v for k, v in sorted(self.code_counts.items())},
        }
        status = diagnostic_status(f"{NODE_NAME}: resolved-rate IK", level, self.last_message or code.name,
                                   values)
        self.diag_pub.publish(diagnostic_array(self, [status]))
        self.period_max_s = 0.0


# What suite_node composes (names.COMPOSABLE_NODES: the module of that name, this attribute).
NODE_CLASS = IkNode


def main(args: list[str] | None = None) -> int:
    return run_node(NODE_CLASS, args)


if __name__ == "__main__":
    import sys

    sys.exit(main())
