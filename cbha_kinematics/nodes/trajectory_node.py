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
"""

from __future__ import annotations

import math
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from std_srvs.srv import Trigger

from cbha_kinematics import names
from cbha_kinematics.config import subtree
from cbha_kinematics.lockstep import NO_CLOCK_YET
from cbha_kinematics.nodes.common import (
    DIAGNOSTICS_QOS,
    accept_parameter_changes,
    declare_geometry,
    declare_parameters,
    diagnostic_array,
    diagnostic_status,
    guard_clock,
    node_parameters,
    reject_change,
    run_node,
    sim_time_enabled,
    stream_qos,
)
from cbha_kinematics.trajectories import (
    TRAJECTORIES,
    Trajectory,
    TrajectorySample,
    check_reachable,
    trajectory_from_parameters,
)
from cbha_msgs.msg import TrajectorySetpoint

NODE_NAME = names.TRAJECTORY_NODE

NAMES = tuple(TRAJECTORIES)  # the core's trajectories ('hold' included)

# Parameters: schema/trajectory_node.yaml and trajectory.<name>.<key> from the core's trajectories.
PARAMETERS = node_parameters(NODE_NAME)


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
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, DIAGNOSTICS_QOS)
        self.create_service(Trigger, names.relative(names.TRAJECTORY_START), self._on_start)
        self.create_service(Trigger, names.relative(names.TRAJECTORY_STOP), self._on_stop)
        self.create_service(Trigger, names.relative(names.TRAJECTORY_SELECT), self._on_select)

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

        # The tick timer runs only while a trajectory runs (no idle wake-ups).
        self.tick_timer = self.create_timer(1.0 / float(self.values["rate_hz"]), self._on_tick)
        self.tick_timer.cancel()
        self.sim_time = sim_time_enabled(self)
        guard_clock(self)
        self.create_timer(float(self.values["diagnostics_period_s"]), self.publish_diagnostics)
        if self.values["autostart"]:
            ok, message = self.start()
            if ok:
                self.get_logger().info(f"autostart: {message}")
            else:
                self.get_logger().error(f"autostart refused: {message}")
        self.get_logger().info(
            f"trajectory_node: {self.values['trajectory.name']} at {self.values['rate_hz']:g} Hz on "
            f"{names.SETPOINT}; services {names.TRAJECTORY_START}, {names.TRAJECTORY_STOP}, "
            f"{names.TRAJECTORY_SELECT}"
        )

    # --- parameters -------------------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """A change (each value already checked): a known trajectory.name, then stored for the next start."""
        for p in params:
            if p.name == "trajectory.name" and p.value not in NAMES:
                return reject_change(f"trajectory.name: unknown trajectory {p.value!r} "
                                     f"(known: {', '.join(NAMES)})")
        self.values.update({p.name: p.value for p in params})
        return SetParametersResult(successful=True)

    def selection(self) -> tuple[str, dict[str, Any]]:
        """(name, parameters) of the trajectory the current parameters describe."""
        name = str(self.values["trajectory.name"])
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
        if not self.running or self.trajectory is None or self.t0 is None:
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
                return
        try:
            sample = trajectory.sample(t)
        except ValueError as exc:
            self.get_logger().error(f"{trajectory.name}: cannot sample t = {t}: {exc}; stopped")
            self.running = False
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


def main(args: list[str] | None = None) -> int:
    return run_node(TrajectoryNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
