"""trajectory_node: desired tip setpoints (TrajectorySetpoint) from the core's trajectory generators.

Thin node: ``trajectories.trajectory_from_parameters`` builds the trajectory from the ``trajectory.<name>.*``
parameters, ``trajectories.check_reachable`` vets it before every start, ``Trajectory.sample`` gives the
setpoints. Default: the paper's circle (eq. 10, 12 s).

Timing (node time: wall clock, or /clock with ``use_sim_time``; under simulated time the first setpoint
is published at the start itself): at each tick (``rate_hz``) with node time ``now``, the setpoint is the
trajectory sampled at ``t = now + lead_s - t0`` (t0 = start time) and ``header.stamp = now + lead_s``,
i.e. the time at which the tip should be at ``position``. After the end (``duration_s``): ``loop``
restarts from t = 0 (the sample time wraps); else ``hold_at_end`` keeps publishing the final point with
zero velocity (so the IK holds there instead of seeing stale setpoints); else publishing stops.

Services (std_srvs/Trigger):
- ``/cbha/trajectory/start``: build the trajectory from the *current* parameters, check reachability,
  start at t = 0 (restarts when running). Refused (success=false) with the core's reason when the
  parameters are invalid or a sample is unreachable (which time, how far from the closest reachable point).
- ``/cbha/trajectory/stop``: stop publishing (the IK then sees stale setpoints and holds).
- ``/cbha/trajectory/select``: select without starting: set ``trajectory.name`` (and its parameters) with
  ``ros2 param set``, then call select: it stops a running trajectory, builds and checks the new one and
  reports its duration and reachability; a later start starts it. A refused select keeps nothing running.

Goals (docs/commands.md; the motion logic is the core's ``goals.GoalRun``):
- action ``follow_tip_trajectory`` (cbha_msgs/action/FollowTipTrajectory): waypoints or a named trajectory;
  checked (``goals.waypoint_trajectory``, ``goals.check_goal_reachable`` in a worker thread, so a running
  goal keeps its setpoints) before it moves; invalid goals are accepted and aborted at once with
  INVALID_GOAL and the reason (a rejection could not say why) and do not disturb a running goal;
- topic ``trajectory/path`` (nav_msgs/Path in cbha_base): executed like a goal, outcome on
  ``trajectory/outcome`` (cbha_msgs/TrajectoryOutcome).
One source at a time: a new goal or path preempts the running one (PREEMPTED) and a service-started
trajectory; the start service preempts a goal; the stop service stops it (CANCELED). A driver fault
(driver_node's /diagnostics summary at ERROR: supply loss, stuck sensor) stops and aborts a goal with
DRIVER_FAULT. After a goal the node stops publishing: ik_node holds the last point.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Path
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.action.server import ServerGoalHandle
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile
from rclpy.subscription import Subscription
from rclpy.task import Future
from rclpy.time import Time
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from cbha_kinematics import names
from cbha_kinematics.config import subtree
from cbha_kinematics.goals import (
    GoalResult,
    GoalRun,
    GoalSettings,
    Outcome,
    check_goal_reachable,
    path_trajectory,
    waypoint_trajectory,
)
from cbha_kinematics.kinematics import tip_pose
from cbha_kinematics.lockstep import NO_CLOCK_YET
from cbha_kinematics.nodes.common import (
    DIAGNOSTICS_QOS,
    accept_parameter_changes,
    create_cycle_timer,
    declare_geometry,
    declare_parameters,
    diagnostic_array,
    diagnostic_status,
    guard_clock,
    node_parameters,
    reject_change,
    run_node,
    sim_time_enabled,
    stamp_to_seconds,
    stream_qos,
    tube_lengths_from_raw,
)
from cbha_kinematics.trajectories import (
    TRAJECTORIES,
    Trajectory,
    TrajectorySample,
    check_reachable,
    trajectory_from_parameters,
)
from cbha_msgs.action import FollowTipTrajectory
from cbha_msgs.msg import IKStatus, TrajectoryOutcome, TrajectorySetpoint, TubeLengths

NODE_NAME = names.TRAJECTORY_NODE

NAMES = tuple(TRAJECTORIES)  # the core's trajectories ('hold' included)
_ERROR = DiagnosticStatus.ERROR
DIAGNOSTIC_ERROR = _ERROR[0] if isinstance(_ERROR, bytes) else int(_ERROR)

# Parameters: schema/trajectory_node.yaml and trajectory.<name>.<key> from the core's trajectories.
PARAMETERS = node_parameters(NODE_NAME)


@dataclass
class ActiveGoal:
    """The running goal: its core run; for an action goal, its handle."""

    run: GoalRun
    kind: str  # 'action' | 'path'
    handle: ServerGoalHandle | None = None
    next_feedback_s: float = -math.inf


@dataclass
class PreparedGoal:
    """A goal request after its checks: the path to run, or why not (error)."""

    path: Trajectory | None
    error: str



class TrajectoryNode(Node):
    """Publishes TrajectorySetpoint at rate_hz while running; start/stop/select services; diagnostics."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME, namespace=names.DEFAULT_NAMESPACE)
        self.geometry = declare_geometry(self)
        self.values = declare_parameters(self, PARAMETERS)
        accept_parameter_changes(self, PARAMETERS, self._on_set_parameters)

        qos = stream_qos(self)  # deep queues under sim time
        self.setpoint_pub = self.create_publisher(TrajectorySetpoint,
                                                  names.relative(names.SETPOINT), qos)
        self.setpoint_end_pub = self.create_publisher(Header, names.relative(names.SETPOINT_END), qos)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.create_service(Trigger, names.relative(names.TRAJECTORY_START), self._on_start)
        self.create_service(Trigger, names.relative(names.TRAJECTORY_STOP), self._on_stop)
        self.create_service(Trigger, names.relative(names.TRAJECTORY_SELECT), self._on_select)
        self.goal_settings = GoalSettings.from_parameters(subtree(self.values, "goal"))
        self.goal: ActiveGoal | None = None
        # The newest checked goal request and its check, for the accept callback: rclpy calls that right after
        # the goal callback returns (no await between), so one slot; a request rejected after its check (a
        # duplicate goal id, refused by rcl) leaves it to be overwritten by the next, not piled up.
        self._prepared: tuple[Any, PreparedGoal] | None = None
        self._action_results: dict[bytes, GoalResult] = {}  # finished action goals, until execute sends them
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="goal_check")
        self.measured_lengths: tuple[float, list[float]] | None = None  # (stamp, lengths)
        self.commanded_lengths: list[float] | None = None  # ik_node's newest command
        self.ik_code = -1
        self.driver_fault = ""
        self.hardware_id = names.hardware_id(self.get_namespace())
        self.outcome_pub = self.create_publisher(TrajectoryOutcome, names.relative(names.PATH_OUTCOME),
                                                 qos)
        self.create_subscription(Path, names.relative(names.PATH), self._on_path, qos)
        # Taken, not dispatched: the measured lengths (200 Hz), ik_node's commands and IK status (100 Hz
        # each) are read only by a goal's ticks and at a goal's start (the newest), so ``_take_inputs``
        # runs their callbacks there for everything queued, in arrival order per topic; the executor does
        # not wake for the 400 messages/s (``subscriptions``; docs/performance.md). The measurements keep
        # the stream's queue (every one between two goal ticks reaches the goal); of the commands and the
        # status only the newest is read, so their queue is one deep. Raw lengths: decoded here
        # (common.tube_lengths_from_raw), no rclpy message built.
        newest = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=qos.reliability,
                            durability=qos.durability)
        self._taken_subscriptions = (
            self.create_subscription(TubeLengths, names.relative(names.LENGTH_MEASURED), self._on_measured,
                                     qos, raw=True),
            self.create_subscription(TubeLengths, names.relative(names.LENGTH_SETPOINT), self._on_command,
                                     newest, raw=True),
            self.create_subscription(IKStatus, names.relative(names.IK_STATUS), self._on_ik_status, newest),
        )
        self.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self._on_diagnostics, DIAGNOSTICS_QOS)
        self.action_server = ActionServer(
            self, FollowTipTrajectory, names.relative(names.FOLLOW_TIP_TRAJECTORY),
            execute_callback=self._send_result, goal_callback=self._on_goal_request,
            handle_accepted_callback=self._on_goal_accepted,
            cancel_callback=lambda _handle: CancelResponse.ACCEPT)

        self.trajectory: Trajectory | None = None
        self._checked_key: tuple | None = None  # parameters of self.trajectory, when it passed the check
        self.running = False
        self.finished = False
        self.t0: Time | None = None
        self.t = 0.0
        self.published = 0
        self.last_message = "idle"
        self.last_refused = False
        self._msg = TrajectorySetpoint()
        self._last_sample: TrajectorySample | None = None
        self._stream_stamp: Any = None  # header stamp of the running stream's newest setpoint (None: none)

        self.sim_time = sim_time_enabled(self)
        guard_clock(self)
        # The tick timer runs only while a trajectory runs (no idle wake-ups).
        self.tick_timer = create_cycle_timer(self, 1.0 / float(self.values["rate_hz"]), self._on_tick)
        self.tick_timer.cancel()
        self.create_timer(float(self.values["diagnostics_period_s"]), self.publish_diagnostics)
        if self.values["autostart"]:
            ok, message = self.start()
            if ok:
                self.get_logger().info(f"autostart: {message}")
            else:
                self.get_logger().error(f"autostart refused: {message}")
        self.get_logger().info(
            f"trajectory_node: {self.values['trajectory.name']} at {self.values['rate_hz']:g} Hz on "
            f"{self.resolve_topic_name(names.relative(names.SETPOINT))}; services trajectory/start, stop, "
            f"select; action {self.resolve_topic_name(names.relative(names.FOLLOW_TIP_TRAJECTORY))}; "
            f"paths on {self.resolve_topic_name(names.relative(names.PATH))}"
        )

    @property
    def subscriptions(self) -> Iterator[Subscription]:
        """The subscriptions the executor serves: all but those ``_take_inputs`` takes."""
        taken = getattr(self, "_taken_subscriptions", ())
        return (s for s in super().subscriptions if s not in taken)

    def _take_inputs(self) -> None:
        """Run the input callbacks (``_on_measured``, ``_on_command``, ``_on_ik_status``) for every message
        queued in their subscriptions, oldest first: before a goal tick and before a goal starts."""
        for sub in self._taken_subscriptions:
            while (taken := sub.handle.take_message(sub.msg_type, sub.raw)) is not None:
                sub.callback(taken[0])

    # --- parameters -------------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """A change (each value already checked): a known trajectory.name, then stored for the next start."""
        for p in params:
            if p.name == "trajectory.name" and p.value not in NAMES:
                return reject_change(f"trajectory.name: unknown trajectory {p.value!r} "
                                     f"(known: {', '.join(NAMES)})")
        try:
            changed = {**self.values, **{p.name: p.value for p in params}}
            goal_settings = GoalSettings.from_parameters(subtree(changed, "goal"))
        except ValueError as exc:
            return reject_change(str(exc))
        self.values.update({p.name: p.value for p in params})
        self.goal_settings = goal_settings
        return SetParametersResult(successful=True)

    def selection(self, name: str | None = None) -> tuple[str, dict[str, Any]]:
        """(name, parameters) of the trajectory the current parameters describe (or of ``name``)."""
        name = str(self.values["trajectory.name"]) if name is None else name
        params = subtree(self.values, f"trajectory.{name}")
        if name == "waypoints" and params.get("file"):
            params.pop("waypoints", None)  # a file wins over the inline list
        return name, params

    # --- building and checking --------------------------------------------------------------------
    def prepare(self) -> tuple[bool, str]:
        """Build the selected trajectory and check its reachability (cached per parameter set)."""
        name, params = self.selection()
        key = (name, tuple(sorted((k, repr(v)) for k, v in params.items())),
               int(self.values["reachability_samples"]))
        if key == self._checked_key and self.trajectory is not None:
            traj = self.trajectory
            return True, f"{traj.name}: {traj.duration_s:g} s, reachable (checked before)"
        try:
            trajectory = trajectory_from_parameters(name, params)
            samples = int(self.values["reachability_samples"])
            report = check_reachable(trajectory, self.geometry, samples=samples)
        except (ValueError, FileNotFoundError, OSError) as exc:
            return False, f"trajectory {name!r} with parameters {params}: {exc}"
        if not report.reachable:
            return False, f"refused, leaves the workspace: {report.message}"
        self.trajectory, self._checked_key = trajectory, key
        return True, f"{trajectory.name}: {trajectory.duration_s:g} s; {report.message}"

    def start(self) -> tuple[bool, str]:
        """Prepare and start at t = 0 (refused under use_sim_time before the first /clock)."""
        if self.sim_time and self.get_clock().now().nanoseconds == 0:
            ok, message = False, f"{NO_CLOCK_YET} (use_sim_time): cannot start at simulated time 0"
        else:
            ok, message = self.prepare()
        self.last_refused = not ok
        if not ok:
            self.running = False
            self.last_message = message
            return False, message
        self._end_goal(Outcome.PREEMPTED, "preempted by trajectory/start")
        self.t0 = self.get_clock().now()
        self.t = 0.0
        self.running, self.finished = True, False
        self.tick_timer.reset()
        if self.sim_time:
            # Lockstep: the first setpoint (t = 0) goes out at once, stamped with the start time, so the IK's
            # next cycle knows a setpoint stream is running and waits for its due messages (docs/simtime.md).
            self._on_tick()
        self.last_message = f"started {message}"
        return True, self.last_message

    def _on_start(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success, response.message = self.start()
        self._log_result(response.success, f"{names.TRAJECTORY_START}: {response.message}")
        return response

    def _on_stop(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        was = self.running
        self.running = False
        response.success = True
        response.message = f"stopped at t = {self.t:.3f} s" if was else "was not running"
        if self.goal is not None:
            self.goal.run.stop(self._now_s(), Outcome.CANCELED, "stopped by trajectory/stop")
            response.message = f"stopping goal {self.goal.run.label}"
        self.last_message = response.message
        self.get_logger().info(f"{names.TRAJECTORY_STOP}: {response.message}")
        return response

    def _on_select(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self.running = False
        response.success, message = self.prepare()
        self.last_refused = not response.success
        response.message = (f"selected {message}; call {names.TRAJECTORY_START}" if response.success
                            else message)
        self.last_message = response.message
        self._log_result(response.success, f"{names.TRAJECTORY_SELECT}: {response.message}")
        return response

    def _log_result(self, ok: bool, text: str) -> None:
        # One call site per severity: rclpy refuses a severity change at one call site.
        if ok:
            self.get_logger().info(text)
        else:
            self.get_logger().error(text)

    # --- publishing -------------------------------------------------------------------------------
    def _on_tick(self) -> None:
        if self.goal is not None:
            self._goal_tick()
            return
        if not self.running or self.trajectory is None or self.t0 is None:
            self.end_stream()
            self.tick_timer.cancel()  # stopped, finished or refused: no more idle ticks until a start
            return
        trajectory = self.trajectory
        lead_ns = round(float(self.values["lead_s"]) * 1e9)
        stamp = Time(nanoseconds=self.get_clock().now().nanoseconds + lead_ns,
                     clock_type=self.get_clock().clock_type)
        t = (stamp - self.t0).nanoseconds * 1e-9
        duration = float(trajectory.duration_s)
        at_rest = False
        if t > duration:
            if self.values["loop"] and duration > 0.0:
                t = math.fmod(t, duration)
            elif self.values["hold_at_end"]:
                t, at_rest = duration, True
            else:
                self.running, self.finished = False, True
                self.last_message = f"finished at t = {duration:g} s"
                self.get_logger().info(f"{trajectory.name}: {self.last_message}")
                self.end_stream()
                return
        try:
            sample = trajectory.sample(t)
        except ValueError as exc:
            self.get_logger().error(f"{trajectory.name}: cannot sample t = {t}: {exc}; stopped")
            self.running = False
            self.end_stream()
            return
        self.t = t
        self.publish(sample, stamp, t, trajectory.name, at_rest)

    def publish(self, sample: TrajectorySample, stamp: Time, t: float, name: str, at_rest: bool) -> None:
        """One TrajectorySetpoint from a core sample (velocities zero when holding at the end)."""
        msg = self._msg
        msg.header.stamp = stamp.to_msg()
        msg.header.frame_id = str(self.values["frame_id"])
        msg.position.x, msg.position.y, msg.position.z = (float(v) for v in sample.position)
        velocity = (0.0, 0.0, 0.0) if at_rest else (float(v) for v in sample.velocity)
        msg.velocity.x, msg.velocity.y, msg.velocity.z = velocity
        msg.has_tilt = sample.tilt is not None
        if sample.tilt is not None:
            msg.theta_x, msg.theta_y = (float(v) for v in sample.tilt)
            rate = (0.0, 0.0) if at_rest or sample.tilt_rate is None else sample.tilt_rate
            msg.theta_x_rate, msg.theta_y_rate = (float(v) for v in rate)
        else:
            msg.theta_x = msg.theta_y = msg.theta_x_rate = msg.theta_y_rate = 0.0
        msg.trajectory_name = name
        msg.trajectory_time = float(t)
        self.setpoint_pub.publish(msg)
        self.published += 1
        self._last_sample = sample
        self._stream_stamp = msg.header.stamp

    def end_stream(self) -> None:
        """The setpoint stream stops (a trajectory finished or stopped, a goal ended without a successor):
        a Header stamped as its last setpoint on SETPOINT_END, once, so that under simulated time ik_node
        does not wait for a setpoint that will not come (docs/simtime.md "The end of a setpoint stream").
        Not sent when a goal or trajectory preempts another: the stream goes on."""
        if self._stream_stamp is None:
            return
        end = Header(stamp=self._stream_stamp, frame_id=str(self.values["frame_id"]))
        self._stream_stamp = None
        self.setpoint_end_pub.publish(end)

    # --- goals: action and path -----------------------------------------------------------------
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _in_worker(self, fn: Any, *args: Any) -> Future:
        """``fn(*args)`` in the worker thread, as an rclpy Future a callback coroutine can await."""
        future = Future(executor=self.executor)

        def work() -> None:
            try:
                result = fn(*args)
            except Exception as exc:  # handed to the awaiting coroutine
                future.set_exception(exc)
            else:
                future.set_result(result)

        self._worker.submit(work)
        return future

    async def _prepare(self, build: Any) -> PreparedGoal:
        """Build a goal's path (ValueError -> invalid) and check its reachability off the executor thread."""
        try:
            path = build()
        except (ValueError, FileNotFoundError, OSError) as exc:
            return PreparedGoal(None, f"invalid goal: {exc}")
        samples = int(self.values["reachability_samples"])
        why = await self._in_worker(check_goal_reachable, path, self.geometry, samples)
        return PreparedGoal(None, f"unreachable goal: {why}") if why else PreparedGoal(path, "")

    def _goal_path(self, goal: Any) -> Trajectory:
        """The path of a FollowTipTrajectory goal: a named trajectory (current parameters) or waypoints."""
        if goal.trajectory_name:
            if goal.waypoints:
                raise ValueError("give trajectory_name or waypoints, not both")
            if goal.trajectory_name not in NAMES:
                raise ValueError(f"unknown trajectory_name {goal.trajectory_name!r} "
                                 f"(known: {', '.join(NAMES)})")
            return trajectory_from_parameters(*self.selection(goal.trajectory_name))
        w = goal.waypoints
        return waypoint_trajectory([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in w],
                                   [(p.position.x, p.position.y, p.position.z) for p in w],
                                   [(p.theta_x, p.theta_y) if p.has_tilt else None for p in w])

    async def _on_goal_request(self, goal: Any) -> GoalResponse:
        """Check the goal before it is accepted; an invalid one is accepted to be aborted with the reason."""
        prepared = await self._prepare(lambda: self._goal_path(goal))
        self._prepared = (goal, prepared)
        return GoalResponse.ACCEPT

    def _on_goal_accepted(self, handle: ServerGoalHandle) -> None:
        """Start an accepted goal at once (the tick timer runs it), or end it with INVALID_GOAL.

        The goal is not executed by a callback that awaits its end: rclpy's EventsExecutor (Jazzy, rclpy
        7.1) re-runs a pending coroutine in a loop, so one awaiting a whole goal kept a core busy and
        starved this node's setpoint timer (docs/commands.md, "Execution"). The execute callback runs once
        the goal has its result (``_finish_action``) and only sends it.
        """
        goal = handle.request
        prepared = PreparedGoal(None, "goal was not checked")
        if self._prepared is not None and self._prepared[0] is goal:
            prepared, self._prepared = self._prepared[1], None
        if prepared.path is not None:
            try:
                self._begin(prepared.path, "action", goal.trajectory_name or "goal", handle,
                            goal.path_tolerance_m, goal.goal_tolerance_m, goal.goal_time_tolerance_s)
                return
            except ValueError as exc:
                prepared = PreparedGoal(None, f"invalid goal: {exc}")
        self._finish_action(handle, self._refused(prepared.error))

    def _finish_action(self, handle: ServerGoalHandle, result: GoalResult) -> None:
        """Hand an action goal's result to its execute callback (run by the executor right after)."""
        self._action_results[bytes(handle.goal_id.uuid)] = result
        handle.execute()

    def _send_result(self, handle: ServerGoalHandle) -> Any:
        """The execute callback: the goal's terminal state and Result from its finished run."""
        result = self._action_results.pop(bytes(handle.goal_id.uuid))  # only _finish_action executes
        if result.outcome == Outcome.SUCCESSFUL:
            handle.succeed()
        elif result.outcome == Outcome.CANCELED and handle.is_cancel_requested:
            handle.canceled()
        else:
            handle.abort()
        return _result_fields(FollowTipTrajectory.Result(), result)

    def _refused(self, error: str) -> GoalResult:
        self._log_result(False, error)
        self.last_message, self.last_refused = error, True
        return GoalResult(Outcome.INVALID_GOAL, error, math.nan, math.nan, math.nan, 0, 0.0)

    def _on_path(self, msg: Path) -> None:
        self.executor.create_task(self._run_path, msg)

    async def _run_path(self, msg: Path) -> None:
        """trajectory/path: checked like a goal, then executed; the outcome on trajectory/outcome."""
        def build() -> Trajectory:
            poses = msg.poses
            return path_trajectory(msg.header.frame_id, [stamp_to_seconds(p.header.stamp) for p in poses],
                                   [(p.pose.position.x, p.pose.position.y, p.pose.position.z) for p in poses],
                                   self.goal_settings.path_speed_m_s, [p.header.frame_id for p in poses],
                                   names.frame(names.BASE_FRAME, self.get_namespace()))

        prepared = await self._prepare(build)
        if prepared.path is not None:
            try:
                self._begin(prepared.path, "path", "path")
                return
            except ValueError as exc:
                prepared = PreparedGoal(None, f"invalid path: {exc}")
        self._publish_outcome(self._refused(prepared.error.replace("goal", "path")))

    def _current_state(self, now_s: float) -> TrajectorySample:
        """Where the setpoint is now (a new goal starts there): the running goal's or trajectory's newest
        setpoint, else FK of ik_node's newest command (what it holds), else of the measured lengths."""
        if self.goal is not None:
            return self.goal.run.sample(now_s)
        if self.running and self._last_sample is not None:
            return self._last_sample
        self._take_inputs()
        lengths = self.commanded_lengths
        if lengths is None and self.measured_lengths is not None:
            lengths = self.measured_lengths[1]
        if lengths is None or len(lengths) != self.geometry.tube_count:
            raise ValueError("no tube lengths seen yet on tube_lengths/setpoint or /measured: the tip's "
                             "position is unknown (are ik_node and driver_node up?)")
        chi = tip_pose(np.asarray(lengths, dtype=float), self.geometry)
        return TrajectorySample(chi[2:], np.zeros(3), chi[:2], np.zeros(2))

    def _begin(self, path: Trajectory, kind: str, label: str, handle: ServerGoalHandle | None = None,
               path_tolerance_m: float = 0.0, goal_tolerance_m: float = 0.0,
               goal_time_tolerance_s: float = 0.0) -> ActiveGoal:
        """Start a checked goal from the current setpoint state, preempting whatever runs."""
        now = self._now_s()
        run = GoalRun(path, self._current_state(now), now, self.goal_settings,
                      path_tolerance_m=path_tolerance_m, goal_tolerance_m=goal_tolerance_m,
                      goal_time_tolerance_s=goal_time_tolerance_s, label=label)
        self._end_goal(Outcome.PREEMPTED, f"preempted by a new {kind} ({label})")
        self.running = False  # a service-started trajectory too
        active = ActiveGoal(run, kind, handle)
        self.goal = active
        self.last_message, self.last_refused = f"{kind} {label}: running", False
        self.get_logger().info(f"{kind} {label}: {path.duration_s:g} s path, approach "
                               f"{run.path_start_s - now:.2f} s")
        self.tick_timer.reset()
        self._goal_tick()  # the first setpoint now, not a tick later
        return active

    def _end_goal(self, outcome: Outcome, message: str) -> None:
        if self.goal is not None:
            self.goal.run.end_now(self._now_s(), outcome, message)
            self._complete()

    def _complete(self) -> None:
        """The running goal has its result: log it, hand it to its execute coroutine / the outcome topic."""
        active, self.goal = self.goal, None
        assert active is not None and active.run.result is not None
        r = active.run.result
        text = (f"{active.kind} {active.run.label}: {r.outcome.name}{': ' + r.message if r.message else ''} "
                f"(tip error mean {r.mean_error_m * 1e3:.3f} mm, max {r.max_error_m * 1e3:.3f} mm over "
                f"{r.samples} measurements, {r.duration_s:.2f} s)")
        ok = r.outcome == Outcome.SUCCESSFUL
        self._log_result(ok, text)
        self.last_message, self.last_refused = text, not ok
        if active.handle is not None:
            self._finish_action(active.handle, r)
        if active.kind == "path":
            self._publish_outcome(r)

    def _publish_outcome(self, result: GoalResult) -> None:
        msg = _result_fields(TrajectoryOutcome(), result)
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = str(self.values["frame_id"])
        self.outcome_pub.publish(msg)

    def _goal_tick(self) -> None:
        """One setpoint of the running goal (and its feedback); cancel, driver faults and the end."""
        self._take_inputs()  # the measurements since the last tick reach the goal (on_tip), oldest first
        active = self.goal
        assert active is not None
        run = active.run
        now = self._now_s()
        if active.handle is not None and active.handle.is_cancel_requested:
            run.stop(now, Outcome.CANCELED, "canceled")
        if self.driver_fault:
            run.stop(now, Outcome.DRIVER_FAULT, f"driver fault: {self.driver_fault}")
        run.update(now)
        if run.done:
            self._complete()
            self.end_stream()
            return
        stamp_s = now + float(self.values["lead_s"])
        phase = run.phase(now)
        name = run.label if phase in ("path", "settle") else f"{run.label}:{phase}"
        stamp = Time(nanoseconds=round(stamp_s * 1e9), clock_type=self.get_clock().clock_type)
        self.publish(run.sample(stamp_s), stamp, stamp_s - run.path_start_s, name, False)
        if active.handle is not None and now >= active.next_feedback_s:
            active.next_feedback_s = now + float(self.values["feedback_period_s"])
            active.handle.publish_feedback(self._feedback(run, now))

    def _feedback(self, run: GoalRun, now_s: float) -> Any:
        f = run.feedback(now_s)
        fb = FollowTipTrajectory.Feedback()
        fb.header.stamp = self.get_clock().now().to_msg()
        fb.header.frame_id = str(self.values["frame_id"])
        fb.phase = f.phase
        fb.desired.x, fb.desired.y, fb.desired.z = (float(v) for v in f.desired)
        if f.actual is not None:
            fb.actual.x, fb.actual.y, fb.actual.z = (float(v) for v in f.actual)
        fb.error_m = float(f.error_m)
        fb.progress = float(f.progress)
        fb.time_from_start_s = float(f.time_from_start_s)
        fb.ik_status = max(-128, min(127, self.ik_code))
        return fb

    # --- inputs of the goals ----------------------------------------------------------------------
    def _on_measured(self, raw: bytes) -> None:
        msg = tube_lengths_from_raw(raw)
        stamp = stamp_to_seconds(msg.header.stamp)
        self.measured_lengths = (stamp, msg.lengths)
        if self.goal is None or len(msg.lengths) != self.geometry.tube_count:
            return
        lengths = np.asarray(msg.lengths, dtype=float)
        if np.all(np.isfinite(lengths)):
            self.goal.run.on_tip(stamp, tip_pose(lengths, self.geometry)[2:])

    def _on_command(self, raw: bytes) -> None:
        self.commanded_lengths = list(tube_lengths_from_raw(raw).lengths)

    def _on_ik_status(self, msg: IKStatus) -> None:
        self.ik_code = int(msg.code)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        """This arm's driver summary: at ERROR (supply loss, stuck sensor) goals abort with DRIVER_FAULT."""
        for status in msg.status:
            if status.hardware_id == self.hardware_id and status.name == "driver_node: pneumatics":
                level = status.level[0] if isinstance(status.level, bytes) else int(status.level)
                self.driver_fault = status.message if level >= DIAGNOSTIC_ERROR else ""

    def close(self) -> None:
        self._worker.shutdown(wait=False, cancel_futures=True)

    def publish_diagnostics(self) -> None:
        """Trajectory state on /diagnostics: name, t, running, duration, published count, last message."""
        name, _ = self.selection()
        traj = self.trajectory
        values = {
            "trajectory": traj.name if traj is not None else name,
            "selected": name,
            "running": self.running,
            "finished": self.finished,
            "t": f"{self.t:.3f}",
            "duration_s": f"{traj.duration_s:g}" if traj is not None else "",
            "loop": self.values["loop"],
            "hold_at_end": self.values["hold_at_end"],
            "published": self.published,
        }
        level = DiagnosticStatus.WARN if self.last_refused else DiagnosticStatus.OK
        status = diagnostic_status(f"{NODE_NAME}: trajectory", level, self.last_message, values)
        self.diag_pub.publish(diagnostic_array(self, [status]))


def _result_fields(msg: Any, result: GoalResult) -> Any:
    """FollowTipTrajectory.Result / TrajectoryOutcome fields from the core's GoalResult."""
    msg.error_code = int(result.outcome)
    msg.error_string = result.message
    msg.mean_error_m = float(result.mean_error_m)
    msg.max_error_m = float(result.max_error_m)
    msg.final_error_m = float(result.final_error_m)
    msg.samples = int(result.samples)
    msg.duration_s = float(result.duration_s)
    return msg


# What suite_node composes (names.COMPOSABLE_NODES: the module of that name, this attribute).
NODE_CLASS = TrajectoryNode


def main(args: list[str] | None = None) -> int:
    return run_node(NODE_CLASS, args)


if __name__ == "__main__":
    raise SystemExit(main())
