"""Test rig for the ik_node / closed-loop tests: one rclpy node in the test process, spun in a thread.

It can stand in for the driver (``plant='echo'``: the measured lengths are the newest commanded lengths,
a perfect actuator; or ``plant=<array>``: fixed lengths; or raw ``measured_override`` values, e.g. NaN or
the wrong size), publish setpoints from a function of time, and records every IKStatus, commanded
TubeLengths and measured TubeLengths it sees, with arrival times.

``Rig(sim_time=True)`` takes part in the simulated-time lockstep (docs/simtime.md) as trajectory_node does:
the node runs with ``use_sim_time`` on the /clock of a driver_node that owns it, its setpoint cycle is a
``lockstep.ClockTimer`` fed by /clock (``common.create_cycle_timer``), every setpoint is stamped with the
simulated time of its tick and the setpoint function gets that time, so ik_node matches each setpoint to
its tick by stamp. ``sim_parameters`` gives the node processes' matching ``-p`` arguments.
"""

from __future__ import annotations

import math
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cbha_kinematics.names import in_namespace
from cbha_kinematics.nodes.common import call_service
from helpers.ros_env import REPO, close_node, spawn, stop, wait_until

NODE_EXES = ("driver_node", "fk_node", "ik_node")


def sim_parameters(exe: str, realtime_factor: float = 0.0) -> list[str]:
    """``-p exe:name:=value`` arguments (for ``NodeProcess``) that put a node on simulated time in lockstep
    with ``Rig(sim_time=True)``: ``config.sim_time_parameters`` from config/cbha.yaml (the lockstep periods
    from the nodes' rates; driver_node the /clock master, never paused, at most ``realtime_factor`` simulated
    seconds per wall second, 0 = as fast as the nodes keep up)."""
    from cbha_kinematics import config

    values = config.sim_time_parameters(exe, [REPO / "config/cbha.yaml"], realtime_factor=realtime_factor)
    out: list[str] = []
    for name, value in values.items():
        out += ["-p", f"{exe}:{name}:={str(value).lower() if isinstance(value, bool) else value}"]
    return out

SetpointFn = Callable[[float], tuple[Sequence[float], Sequence[float]] | None]


@dataclass
class Sample:
    t: float  # arrival time (time.monotonic)
    stamp: float
    values: np.ndarray
    code: int = -1
    message: str = ""


def node_command(exe: str, *extra: str, gains: str | None = None, overrides_dir: Path | None = None
                 ) -> list[str]:
    """Installed executable with config/cbha.yaml (+ config/<gains>.yaml) and extra ros args.

    ``-p NODE:NAME:=VALUE`` items of ``extra`` go into a params file written to ``overrides_dir`` (section
    /**/NODE): rclpy matches a node-specific ``-p`` only for a node in the root namespace, and the suite's
    nodes live in /cbha.
    """
    import yaml

    from cbha_kinematics.cli.process_group import find_executable, write_overrides_file

    files = ["--params-file", str(REPO / "config/cbha.yaml")]
    if gains:
        files += ["--params-file", str(REPO / f"config/{gains}.yaml")]
    rest: list[str] = []
    overrides: dict[str, dict[str, Any]] = {}
    items = list(extra)
    while items:
        item = items.pop(0)
        target, sep, assignment = items[0].partition(":") if item == "-p" and items else ("", "", "")
        if sep and ":=" in assignment and "/" not in target and overrides_dir is not None:
            name, _, value = items.pop(0).partition(":")[2].partition(":=")
            overrides.setdefault(target, {})[name] = yaml.safe_load(value)
        else:
            rest.append(item)
    for node, values in overrides.items():
        path = overrides_dir / f"{exe}_{node}_{len(list(overrides_dir.iterdir()))}.overrides.yaml"
        files += ["--params-file", str(write_overrides_file(path, node, values))]
    return [find_executable(exe), "--ros-args", *files, *rest]


class NodeProcess:
    """A node executable as a child process with its log; stop() in a finalizer."""

    def __init__(self, exe: str, domain: int, log_dir: Path, *extra: str, gains: str | None = None,
                 tag: str = "") -> None:
        self.exe = exe
        self.log_path = log_dir / f"{exe}{tag}.log"
        command = node_command(exe, *extra, gains=gains, overrides_dir=log_dir)
        self.proc: subprocess.Popen = spawn(command, domain, self.log_path)

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 10.0) -> int:
        return stop(self.proc, timeout_s)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


class Rig:
    """Fake driver + setpoint source + recorder in the test process (domain from the constructor).

    ``fake_driver=False``: no measured-lengths publisher (a real driver_node runs; two publishers would be
    a DUPLICATE_DRIVER to ik_node)."""

    def __init__(self, domain: int, measured_rate_hz: float = 200.0, setpoint_rate_hz: float = 100.0,
                 fake_driver: bool = True, sim_time: bool = False) -> None:
        import rclpy
        from rclpy.parameter import Parameter

        self.domain, self.sim_time = domain, sim_time
        if sim_time and fake_driver:
            raise ValueError("Rig(sim_time=True) needs a real driver_node: it owns /clock")

        from cbha_kinematics import names
        from cbha_kinematics.nodes.common import (
            SIM_STREAM_QOS,
            STREAM_QOS,
            create_cycle_timer,
            guard_clock,
            make_fast_executor,
        )
        from cbha_msgs.msg import IKStatus, TrajectorySetpoint, TubeLengths

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        overrides = [Parameter("use_sim_time", value=True)] if sim_time else []
        self.node = rclpy.create_node("ik_test_rig", context=self.context, parameter_overrides=overrides)
        # sim time: deep reliable queues, as the nodes use (a lockstep burst must not be dropped)
        qos = SIM_STREAM_QOS if sim_time else STREAM_QOS
        self.lock = threading.Lock()
        self.status: list[Sample] = []
        self.commands: list[Sample] = []
        self.measured: list[Sample] = []
        self.plant: str | np.ndarray | None = None
        self.measured_override: list[float] | None = None
        self.setpoint_fn: SetpointFn | None = None
        self.setpoint_stamp_offset_s = 0.0
        self.measured_stamp_offset_s = 0.0
        self.setpoint_nan = False
        self.setpoint_stamps_ns: list[int] = []  # header stamp of every setpoint published
        self._TubeLengths, self._Setpoint = TubeLengths, TrajectorySetpoint
        n = self.node
        self.measured_pub = (n.create_publisher(TubeLengths, names.LENGTH_MEASURED, qos) if fake_driver
                             else None)
        self.setpoint_pub = n.create_publisher(TrajectorySetpoint, names.SETPOINT, qos)
        n.create_subscription(IKStatus, names.IK_STATUS, self._on_status, qos)
        n.create_subscription(TubeLengths, names.LENGTH_SETPOINT, self._on_command, qos)
        n.create_subscription(TubeLengths, names.LENGTH_MEASURED, self._on_measured, qos)
        from diagnostic_msgs.msg import DiagnosticArray

        from cbha_kinematics.nodes.common import DIAGNOSTICS_QOS

        self.diagnostics: dict[str, Any] = {}  # status name -> newest DiagnosticStatus
        n.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self._on_diagnostics, DIAGNOSTICS_QOS)
        if fake_driver:
            n.create_timer(1.0 / measured_rate_hz, self._publish_measured)
        if sim_time:
            guard_clock(n)  # the ClockTimer below fires from the /clock callback, after the clock took it
            create_cycle_timer(n, 1.0 / setpoint_rate_hz, self._publish_setpoint)
        else:
            n.create_timer(1.0 / setpoint_rate_hz, self._publish_setpoint)
        # the C++ events executor: about a tenth of the CPU of the Python executors (fewer stalls of the
        # nodes under test on 2 cores)
        self.executor = make_fast_executor(self.context)
        self.executor.add_node(n)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    # --- ROS callbacks --------------------------------------------------------------------------
    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # context shut down under us
            pass

    @staticmethod
    def _stamp(msg: Any) -> float:
        return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    def _on_status(self, msg: Any) -> None:
        with self.lock:
            self.status.append(Sample(time.monotonic(), self._stamp(msg), np.array(msg.task_error),
                                      int(msg.code), msg.message))

    def _on_diagnostics(self, msg: Any) -> None:
        with self.lock:
            for status in msg.status:
                self.diagnostics[status.name] = status

    def _on_command(self, msg: Any) -> None:
        with self.lock:
            self.commands.append(Sample(time.monotonic(), self._stamp(msg), np.array(msg.lengths)))

    def _on_measured(self, msg: Any) -> None:
        with self.lock:
            self.measured.append(Sample(time.monotonic(), self._stamp(msg), np.array(msg.lengths)))

    def _now_msg_stamp(self, msg: Any, offset_s: float = 0.0) -> None:
        ns = time.time_ns() + int(offset_s * 1e9)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)

    def _publish_measured(self) -> None:
        msg = self._TubeLengths()
        if self.measured_override is not None:
            msg.lengths = [float(v) for v in self.measured_override]
        elif isinstance(self.plant, str) and self.plant == "echo":
            with self.lock:
                last = self.commands[-1].values if self.commands else None
            if last is None:
                return
            msg.lengths = last.tolist()
        elif isinstance(self.plant, np.ndarray):
            msg.lengths = self.plant.tolist()
        else:
            return
        self._now_msg_stamp(msg, self.measured_stamp_offset_s)
        self.measured_pub.publish(msg)

    def _publish_setpoint(self) -> None:
        fn = self.setpoint_fn
        if fn is None:
            return
        now_ns = self.node.get_clock().now().nanoseconds if self.sim_time else 0
        out = fn(now_ns * 1e-9 if self.sim_time else time.monotonic())
        if out is None:
            return
        position, velocity = out
        msg = self._Setpoint()
        if self.sim_time:  # the tick's own simulated time: ik_node matches it by stamp
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now_ns, 1_000_000_000)
        else:
            self._now_msg_stamp(msg, self.setpoint_stamp_offset_s)
        msg.position.x, msg.position.y, msg.position.z = (float(v) for v in position)
        msg.velocity.x, msg.velocity.y, msg.velocity.z = (float(v) for v in velocity)
        if self.setpoint_nan:
            msg.position.y = math.nan
        msg.trajectory_name = "test"
        self.setpoint_pub.publish(msg)
        with self.lock:
            self.setpoint_stamps_ns.append(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    # --- queries ----------------------------------------------------------------------------------
    def now(self) -> float:
        """The rig's time [s]: with ``sim_time`` the simulated time (its node clock, from /clock), else
        ``time.monotonic()`` (the time base of ``setpoint_fn`` either way)."""
        return self.node.get_clock().now().nanoseconds * 1e-9 if self.sim_time else time.monotonic()

    def newest_measured_stamp(self) -> float:
        with self.lock:
            return self.measured[-1].stamp if self.measured else 0.0

    def sleep_sim(self, seconds: float, timeout_s: float = 600.0) -> None:
        """Wait until a measurement stamped ``seconds`` after the newest one seen now has arrived: simulated
        seconds with ``sim_time`` (however long they take on the wall clock; AssertionError after
        ``timeout_s`` wall), wall seconds of the driver's stamps otherwise."""
        start = self.newest_measured_stamp()
        if not wait_until(lambda: self.newest_measured_stamp() >= start + seconds, timeout_s):
            raise AssertionError(f"simulated time did not advance {seconds:g} s from {start:.3f} s in "
                                 f"{timeout_s:g} s wall (newest measurement "
                                 f"{self.newest_measured_stamp():.3f} s)")

    def measured_stamped_since(self, stamp: float) -> list[Sample]:
        with self.lock:
            return [s for s in self.measured if s.stamp >= stamp]

    def commands_stamped_since(self, stamp: float) -> list[Sample]:
        with self.lock:
            return [s for s in self.commands if s.stamp >= stamp]

    def statuses_since(self, t: float) -> list[Sample]:
        with self.lock:
            return [s for s in self.status if s.t >= t]

    def commands_since(self, t: float) -> list[Sample]:
        with self.lock:
            return [s for s in self.commands if s.t >= t]

    def last_status(self) -> Sample | None:
        with self.lock:
            return self.status[-1] if self.status else None

    def last_command(self) -> np.ndarray | None:
        with self.lock:
            return self.commands[-1].values.copy() if self.commands else None

    def wait_status(self, predicate: Callable[[Sample], bool], timeout_s: float, since: float | None = None
                    ) -> Sample | None:
        """The first status (after ``since``) satisfying ``predicate``, waiting up to ``timeout_s``."""
        since = time.monotonic() if since is None else since
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for s in self.statuses_since(since):
                if predicate(s):
                    return s
            time.sleep(0.02)
        return None

    def static_setpoint(self, position: Sequence[float]) -> None:
        pos = [float(v) for v in position]
        self.setpoint_fn = lambda _t: (pos, (0.0, 0.0, 0.0))

    def _call(self, srv_type: Any, name: str, request: Any, timeout_s: float = 10.0) -> Any:
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                raise AssertionError(f"service {name} not available after {timeout_s} s")
            response = call_service(client, request, wait_until, timeout_s)  # idempotent: get / set params
            if response is None:
                raise AssertionError(f"no answer from {name} within {timeout_s} s")
            return response
        finally:
            self.node.destroy_client(client)

    def get_parameters(self, node: str, names: Sequence[str]) -> dict[str, Any]:
        """name -> value of a remote node's parameters (GetParameters service)."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        request = GetParameters.Request(names=list(names))
        result = self._call(GetParameters, in_namespace(f"{node}/get_parameters"), request)
        return {n: parameter_value_to_python(v) for n, v in zip(names, result.values, strict=True)}

    def set_parameters(self, node: str, values: dict[str, Any]) -> list[tuple[bool, str]]:
        """SetParameters on a remote node: (successful, reason) per parameter."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        params = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        request = SetParameters.Request(parameters=params)
        result = self._call(SetParameters, in_namespace(f"{node}/set_parameters"), request)
        return [(r.successful, r.reason) for r in result.results]

    def close(self) -> None:
        """Leave the DDS graph now: without destroying the node and the executor its participant stayed
        in the graph of this process after the context shut down (a later test reusing the domain id saw
        a second measured-lengths publisher: DUPLICATE_DRIVER)."""
        close_node(self._rclpy, self.context, self.executor, self.node, self._thread)
