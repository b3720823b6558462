"""A whole suite (`cbha run --hold`) and a client node in the test process, for the command tests.

``Suite`` starts `cbha run --hold --no-recorder` on a domain and waits for its 'ready' line. ``Client`` is one
rclpy node spun in a thread: the FollowTipTrajectory action client, publishers for trajectory/path and the
servo topics, and a record of every measured length set (with its FK tip), commanded length set, IK status,
setpoint and path outcome, each with its arrival time and header stamp. ``Client.now()`` is the newest
measurement's stamp, the driver's clock as this process has seen it: simulated time under ``--sim-time``
(``Client.wait_clock`` waits for simulated seconds then).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cbha_kinematics import names
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import tip_pose
from cbha_kinematics.nodes.common import call_service
from helpers.ros_env import REPO, child_env, close_node

GEOMETRY = ManipulatorGeometry.default()


class Suite:
    """`cbha run --hold --no-recorder [extra]` as a child process; ``stop()`` SIGINTs it."""

    def __init__(self, domain: int, log_dir: Path, *extra: str) -> None:
        self.domain, self.log_dir = domain, log_dir
        cmd = ["cbha", "run", "--hold", "--no-recorder", "--name", "suite", "--domain-id", str(domain),
               "--log-dir", str(log_dir), *extra]
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=child_env(domain), stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, start_new_session=True)
        self.output: list[str] = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            self.output.append(line)
            if line.strip() == "ready":
                threading.Thread(target=self._drain, daemon=True).start()
                return
        self.stop()
        raise AssertionError("suite not ready:\n" + "".join(self.output))

    def _drain(self) -> None:
        for line in self.proc.stdout:
            self.output.append(line)

    def log(self, node: str) -> str:
        """The node's log: its own file, or suite_node.log where it runs composed (cbha run's default)."""
        logs = list(self.log_dir.rglob(f"{node}.log")) or list(self.log_dir.rglob("suite_node.log"))
        return logs[0].read_text(errors="replace") if logs else ""

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()


@dataclass
class Stamped:
    t: float  # arrival (time.monotonic)
    stamp: float
    value: Any


class Client:
    """The test's rclpy node (action client, publishers, recorders), spun in a thread. ``sim_time``: the
    suite runs on simulated time (its streams' deep queues, ``SIM_STREAM_QOS``, for the subscriptions)."""

    def __init__(self, domain: int, sim_time: bool = False) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, TwistStamped
        from nav_msgs.msg import Path as PathMsg

        from cbha_kinematics.nodes.common import (
            DIAGNOSTICS_QOS,
            SIM_STREAM_QOS,
            STREAM_QOS,
            GoalSender,
            make_fast_executor,
        )
        from cbha_msgs.action import FollowTipTrajectory
        from cbha_msgs.msg import IKStatus, TrajectoryOutcome, TrajectorySetpoint, TubeLengths

        self.rclpy, self.domain = rclpy, domain
        self.Action = FollowTipTrajectory
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = n = rclpy.create_node("command_test_client", context=self.context)
        self.lock = threading.Lock()
        self.measured: list[Stamped] = []  # value: FK tip position (3,)
        self.commands: list[Stamped] = []  # value: commanded lengths (6,)
        self.status: list[Stamped] = []  # value: (code, message)
        self.setpoints: list[Stamped] = []  # value: (position (3,), velocity (3,), trajectory_name)
        self.outcomes: list[Any] = []
        self.diagnostics: dict[str, Any] = {}
        self.goals = GoalSender(n, FollowTipTrajectory, names.FOLLOW_TIP_TRAJECTORY,
                                report=lambda line: print(f"Client.send: {line}", file=sys.stderr))
        self.action = self.goals.client
        self.path_pub = n.create_publisher(PathMsg, names.PATH, STREAM_QOS)
        self.twist_pub = n.create_publisher(TwistStamped, names.SERVO_TWIST, STREAM_QOS)
        self.pose_pub = n.create_publisher(PoseStamped, names.SERVO_POSE, STREAM_QOS)
        self._Path, self._Twist, self._Pose = PathMsg, TwistStamped, PoseStamped
        streams = SIM_STREAM_QOS if sim_time else STREAM_QOS
        n.create_subscription(TubeLengths, names.LENGTH_MEASURED, self._on_measured, streams)
        n.create_subscription(TubeLengths, names.LENGTH_SETPOINT, self._on_command, streams)
        n.create_subscription(IKStatus, names.IK_STATUS, self._on_status, streams)
        n.create_subscription(TrajectorySetpoint, names.SETPOINT, self._on_setpoint, streams)
        n.create_subscription(TrajectoryOutcome, names.PATH_OUTCOME, self.outcomes.append, STREAM_QOS)
        n.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self._on_diagnostics, DIAGNOSTICS_QOS)
        self.executor = make_fast_executor(self.context)
        self.executor.add_node(n)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()
        assert self.action.wait_for_server(timeout_sec=30), "no follow_tip_trajectory action server"
        assert self.wait(lambda: len(self.measured) > 10 and len(self.status) > 10, 30)

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # shut down under the spin
            pass

    @staticmethod
    def _stamp(msg: Any) -> float:
        return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    def _on_measured(self, msg: Any) -> None:
        tip = tip_pose(np.asarray(msg.lengths, dtype=float), GEOMETRY)[2:]
        with self.lock:
            self.measured.append(Stamped(time.monotonic(), self._stamp(msg), tip))

    def _on_command(self, msg: Any) -> None:
        with self.lock:
            self.commands.append(Stamped(time.monotonic(), self._stamp(msg), np.asarray(msg.lengths)))

    def _on_status(self, msg: Any) -> None:
        with self.lock:
            self.status.append(Stamped(time.monotonic(), self._stamp(msg), (int(msg.code), msg.message)))

    def _on_setpoint(self, msg: Any) -> None:
        p, v = msg.position, msg.velocity
        with self.lock:
            self.setpoints.append(Stamped(time.monotonic(), self._stamp(msg),
                                          (np.array([p.x, p.y, p.z]), np.array([v.x, v.y, v.z]),
                                           msg.trajectory_name)))

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            self.diagnostics[status.name] = status

    # -- helpers ---------------------------------------------------------------------------------
    def wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.02)
        return predicate()

    def now(self) -> float:
        """The driver's clock as seen here: the newest measurement's stamp [s] (simulated time under
        ``--sim-time``; 0 before the first one). Messages are handled in arrival order, so when a result
        or feedback message has been handled, ``now()`` is at least the clock of the measurements that
        arrived before it."""
        with self.lock:
            return self.measured[-1].stamp if self.measured else 0.0

    def wait_clock(self, seconds: float, timeout_s: float = 300.0) -> None:
        """Wait until a measurement stamped ``seconds`` after ``now()`` has arrived: simulated seconds
        under ``--sim-time``, however long they take on a loaded machine (AssertionError after
        ``timeout_s`` wall: the clock stopped)."""
        start = self.now()
        assert self.wait(lambda: self.now() >= start + seconds, timeout_s), \
            f"the driver's clock did not advance {seconds:g} s from {start:.3f} s in {timeout_s:g} s wall"

    def since(self, series: list[Stamped], t: float) -> list[Stamped]:
        with self.lock:
            return [s for s in series if s.t >= t]

    def fresh(self, series: list[Stamped], timeout_s: float = 5.0) -> list[Stamped]:
        """A copy of ``series`` once a message has arrived after this call (AssertionError if none comes
        within ``timeout_s``): windows then end at the present even when this process was not scheduled for
        a while (this machine's scheduler leaves a waking process off the CPU for ~100 ms when the cores are
        busy, and the reader's queue is then delivered late in one burst)."""
        called = time.monotonic()
        assert self.wait(lambda: bool(series) and series[-1].t >= called, timeout_s), \
            f"no message arrived for {timeout_s:g} s"
        with self.lock:
            return list(series)

    @staticmethod
    def stamped_window(series: list[Stamped], window_s: float) -> list[Stamped]:
        """The messages stamped within ``window_s`` before the newest one (by header stamp, not arrival)."""
        return [s for s in series if s.stamp >= series[-1].stamp - window_s]

    def tip(self, window_s: float = 0.2) -> np.ndarray:
        """Mean FK tip of the measurements stamped within the last ``window_s`` (``fresh``: the window ends
        at a measurement that arrived after this call)."""
        return np.mean([s.value for s in self.stamped_window(self.fresh(self.measured), window_s)], axis=0)

    def tip_speed(self, window_s: float = 0.3, commanded: bool = False) -> float:
        """Tip speed [m/s]: slope of a least-squares line through the FK tips of the measured (or, with
        ``commanded``, the commanded) lengths stamped within ``window_s`` before the newest one. A fit over
        stamps, so bunched arrivals do not read as motion; the measured tip carries the sensors' noise
        (~0.25 mm per sample after FK: a fit over 0.3 s is good to a few tenths of a mm/s), the commanded
        one none. NaN with fewer than 5 samples in the window (``fresh``: it ends at a message that arrived
        after this call)."""
        window = self.stamped_window(self.fresh(self.commands if commanded else self.measured), window_s)
        if len(window) < 5:
            return math.nan
        t = np.array([s.stamp for s in window])
        tips = np.array([tip_pose(s.value, GEOMETRY)[2:] if commanded else s.value for s in window])
        return float(np.linalg.norm(np.polyfit(t - t.mean(), tips, 1)[0]))

    def goal(self, waypoints: Sequence[tuple[float, Sequence[float]]] = (), trajectory_name: str = "",
             **tolerances: float) -> Any:
        g = self.Action.Goal(trajectory_name=trajectory_name, **tolerances)
        from cbha_msgs.msg import TipWaypoint

        for t, p in waypoints:
            w = TipWaypoint()
            w.position.x, w.position.y, w.position.z = (float(v) for v in p)
            w.time_from_start.sec, w.time_from_start.nanosec = int(t // 1), round((t % 1) * 1e9)
            g.waypoints.append(w)
        return g

    def send(self, goal: Any, feedback: list | None = None, timeout_s: float = 10.0) -> Any:
        """Send a goal; the accepted goal handle (AssertionError otherwise). ``common.GoalSender``: an answer
        lost right after discovery (docs/reliability.md) is settled from the server's status, or the goal is
        sent again with the same goal id, never run twice (a goal's check can take a second or two on a
        loaded machine: resent after GOAL_RESEND_AFTER_S)."""
        answer = self.goals.send(goal, self.wait, timeout_s,
                                 feedback_callback=feedback.append if feedback is not None else None)
        assert answer.handle is not None, answer.message
        return answer.handle

    def result(self, handle: Any, timeout_s: float) -> Any:
        future = handle.get_result_async()
        assert self.wait(future.done, timeout_s), f"no result within {timeout_s} s"
        return future.result()

    def publish_path(self, points: Sequence[Sequence[float]], frame_id: str = "cbha_base",
                     stamps: Sequence[float] | None = None) -> None:
        from geometry_msgs.msg import PoseStamped

        msg = self._Path()
        msg.header.frame_id = frame_id
        for i, p in enumerate(points):
            pose = PoseStamped()
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(v) for v in p)
            pose.pose.orientation.w = 1.0
            if stamps is not None:
                whole = int(stamps[i] // 1)
                pose.header.stamp.sec, pose.header.stamp.nanosec = whole, round((stamps[i] - whole) * 1e9)
            msg.poses.append(pose)
        self.path_pub.publish(msg)

    def twist(self, linear: Sequence[float], frame_id: str = "cbha_base") -> None:
        msg = self._Twist()
        msg.header.frame_id = frame_id
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = (float(v) for v in linear)
        self.twist_pub.publish(msg)

    def pose(self, position: Sequence[float], frame_id: str = "cbha_base") -> None:
        msg = self._Pose()
        msg.header.frame_id = frame_id
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in position)
        self.pose_pub.publish(msg)

    def set_parameters(self, node: str, values: dict[str, Any]) -> list[tuple[bool, str]]:
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        client = self.node.create_client(SetParameters, names.in_namespace(f"{node}/set_parameters"))
        try:
            assert client.wait_for_service(timeout_sec=10)
            request = SetParameters.Request(
                parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
            response = call_service(client, request, self.wait, 10.0)  # the same values: idempotent
            assert response is not None, f"no answer from {client.srv_name} within 10 s"
            return [(r.successful, r.reason) for r in response.results]
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        """Out of the DDS graph at once (``helpers.ros_env.close_node``)."""
        close_node(self.rclpy, self.context, self.executor, self.node, self._thread)
