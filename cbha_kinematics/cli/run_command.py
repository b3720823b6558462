"""`cbha run`: the simulated closed loop: the recorder and one process of the control nodes (suite_node).

Phases (one progress line each): start recorder_node, then driver_node, fk_node, ik_node and
trajectory_node, all with ``--ros-args --params-file config/cbha.yaml [preset files]``; wait until each is
up, observed over DDS from this process (recorder: subscribed to the setpoints; driver: first measured
lengths; fk: first tip pose; ik: first status; trajectory: its start service); call
``/cbha/trajectory/start``; wait for the trajectory's duration plus a settle time; stop the nodes with
SIGINT (the recorder last, so nothing is lost), escalating to SIGTERM / SIGKILL after timeouts; with
``--validate`` validate the bag (``bag.validate.validate_bag``) and print its table.

Process model: the four control nodes share one process, suite_node (rclpy's composition: the same node
classes on one executor, delivering to each other in-process; docs/performance.md "Composition"); the
recorder is always its own process. Their log lines are then in ``suite_node.log`` (each names its node),
and ``--respawn`` restarts the whole process. ``--separate``: every node its own process, as the launch file
starts them.

``--sim-time`` (docs/simtime.md): every node gets ``use_sim_time: true``; driver_node is the clock master
and publishes /clock in lockstep, held at its start (1 s) until every node is up, and owes ik_node's
command of that first tick (``sim.await_commands``). Each phase is started while the clock holds and then
run to a simulated time (``sim.pause_at_s``); it ends once the held tick's command, IK status and pose have
arrived, so the phases begin and end at the same simulated instants in every run: same seed and
parameters -> the same commands, message for message.
``--realtime-factor X`` caps the clock at X simulated seconds per wall second (default 0: as fast as the
nodes keep up).

Logs: each child's stdout+stderr go to ``log/run/<run-name>/<node>.log`` (``--log-dir``); the bag goes to
``bags/<run-name>/``. A node that exits after all are up does not end the run: the others run on (exit
code 1 at the end), or with ``--respawn`` it is started again (log ``<node>.<n>.log``; the simulated driver
resumes from its last lengths, ``driver.state_file`` in the log dir). Exit code 0 only if every node came up,
all stopped cleanly and the validation passed its thresholds; 130 after Ctrl-C (the nodes are stopped the
same way).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from cbha_kinematics import config, names
from cbha_kinematics.cli.process_group import (
    INTERRUPT,
    ChildProcess,
    StopResult,
    child_environment,
    find_executable,
    ros_args,
    stop_in_stages,
    write_overrides_file,
)
from cbha_kinematics.lockstep import NO_CLOCK_YET, held_tick_missing

SUITE_PROCESS = names.SUITE_PROCESS  # the one process of the composed nodes (nodes/suite_node.py)
SIM_WARMUP_S = 0.1  # --sim-time: simulated time run before the approach (measurements, tip pose, IK up)

class RunError(RuntimeError):
    """A phase of the run failed (message names the node and the reason)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run", help="run the simulated closed loop (the control nodes in one process), record and validate",
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--name", help="run name (bag bags/<name>/, logs log/run/<name>/); default: a timestamp")
    p.add_argument("--bags-dir", default="bags", help="directory of the bags (default: bags)")
    p.add_argument("--log-dir", default=os.path.join("log", "run"),
                   help="directory of the per-run node logs (default: log/run)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID for every node (default: $ROS_DOMAIN_ID, else 0)")
    p.add_argument("--namespace", default=names.DEFAULT_NAMESPACE, metavar="NS",
                   help="ROS namespace of the arm: every topic, service and action under it (default /cbha); "
                        "two runs with /arm1 and /arm2 share a ROS_DOMAIN_ID without cross-talk")
    p.add_argument("--hold", action="store_true",
                   help="start the suite, run no trajectory, print 'ready' once every node is up, stay up "
                        "until SIGINT/SIGTERM (then stop cleanly, exit 0); with --sim-time the clock then "
                        "runs on")
    p.add_argument("--only", default="", metavar="NODE,...",
                   help=f"start only these nodes (of {', '.join(names.NODES)}); the others are expected "
                        "elsewhere on the network: the up-checks wait for them over DDS")
    p.add_argument("--skip", default="", metavar="NODE,...",
                   help="start every node but these (expected elsewhere on the network, as with --only)")
    p.add_argument("--params-file", action="append", default=[], metavar="FILE",
                   help="extra params file after config/cbha.yaml and the preset (repeatable; later wins)")
    p.add_argument("--gains", default="none", metavar="PRESET",
                   help="gain preset: 'paper' (config/paper_gains.yaml), any config/<PRESET>.yaml, or 'none' "
                        "(default: none, i.e. config/cbha.yaml's gains)")
    p.add_argument("--set", action="append", default=[], metavar="NODE:NAME=VALUE",
                   help="parameter override for one node, e.g. ik_node:rate_hz=500 (repeatable)")
    p.add_argument("--duration", type=float, default=None,
                   help="trajectory duration [s] to wait for (default: from the params files, else 12)")
    p.add_argument("--settle", type=float, default=1.0, help="time after the trajectory before stopping [s]")
    p.add_argument("--approach", type=float, default=3.0,
                   help="min-jerk approach from the current tip to the trajectory's start point before it "
                        "starts (a 'waypoints' run of trajectory_node) [s]; 0 = start at once")
    p.add_argument("--startup-timeout", type=float, default=30.0, help="time for all nodes to come up [s]")
    p.add_argument("--stop-timeout", type=float, default=10.0, help="SIGINT -> SIGTERM escalation time [s]")
    p.add_argument("--respawn", action="store_true",
                   help="restart a node that exits during the run (as the launch file's respawn); without it "
                        "the other nodes run on and the exit code is 1")
    p.add_argument("--respawn-delay", type=float, default=0.5, help="wait before a respawn [s]")
    p.add_argument("--realtime-priority", type=int, default=0, metavar="PRIO",
                   help="SCHED_FIFO priority for every node process, like chrt -f (default 0 = normal "
                        "scheduling; ik_node's cycle thread uses its realtime_priority parameter anyway)")
    p.add_argument("--separate", action="store_true",
                   help="every node its own process, as the launch file starts them (default: driver_node, "
                        "fk_node, ik_node and trajectory_node share one process, suite_node: in-process "
                        "delivery, 25-35 % less CPU; docs/performance.md \"Composition\"; the recorder "
                        "is always its own process)")
    p.add_argument("--no-recorder", action="store_true", help="do not record (and so not validate)")
    p.add_argument("--validate", action="store_true", help="validate the recorded bag and print its table")
    p.add_argument("--validate-all", action="store_true",
                   help="validate over every setpoint, approach included (default: the trajectory's only)")
    p.add_argument("--plots", action="store_true", help="with --validate: PNG plots in bags/<name>/plots")
    p.add_argument("--max-mean-error-mm", type=float, default=None, help="validation fails above this mean")
    p.add_argument("--max-max-error-mm", type=float, default=None, help="validation fails above this maximum")
    p.add_argument("--json", metavar="FILE", help="write the run summary (and validation) as JSON")
    p.add_argument("--sim-time", action="store_true",
                   help="simulated time in lockstep: driver_node publishes /clock, every node uses it "
                        "(deterministic; a slow machine slows the run down instead of changing it)")
    p.add_argument("--realtime-factor", type=float, default=0.0, metavar="X",
                   help="with --sim-time: at most X simulated seconds per wall second (1 = paced to the "
                        "wall clock; default 0 = as fast as possible)")
    p.add_argument("--view", action="store_true",
                   help="also start `cbha view` (the live Foxglove view, docs/view.md) with the suite, in "
                        "its namespace (and on simulated time with --sim-time); log <log dir>/view.log")
    p.add_argument("--view-port", type=int, default=8765, metavar="PORT",
                   help="with --view: its WebSocket port on 127.0.0.1 (default 8765)")
    p.set_defaults(func=run)


# --- configuration ------------------------------------------------------------------------------
def params_files(args: argparse.Namespace) -> list[Path]:
    """config/cbha.yaml, the gain preset, then --params-file files (FileNotFoundError if one is missing)."""
    files = [config.default_config_path()]
    preset = names.GAIN_PRESETS.get(args.gains, args.gains)
    if preset:
        files.append(config.preset_path(preset))
    for extra in args.params_file:
        path = Path(extra)
        if not path.is_file():
            raise FileNotFoundError(f"--params-file {extra}: no such file")
        files.append(path)
    return files


def parse_overrides(items: list[str]) -> dict[str, dict[str, object]]:
    """['ik_node:ik.rate_hz=500.0'] -> {'ik_node': {'ik.rate_hz': 500.0}} (ValueError naming a bad item).

    VALUE is read as YAML, as ROS reads ``-p name:=value``: ``[0.01, 0.0, 0.2]`` is a list, ``true`` a bool,
    so the same value serves the child's command line and this process's own use (trajectory duration).
    """
    out: dict[str, dict[str, object]] = {}
    for item in items:
        node, sep, rest = item.partition(":")
        name, eq, text = rest.partition("=")
        if not sep or not eq or not name or node not in names.NODES:
            raise ValueError(f"--set {item!r}: expected NODE:NAME=VALUE with NODE one of "
                             f"{', '.join(names.NODES)}")
        try:
            value = yaml.safe_load(text) if text.strip() else text
        except yaml.YAMLError as exc:
            raise ValueError(f"--set {item!r}: VALUE is not valid YAML ({exc})") from None
        out.setdefault(node, {})[name] = value
    return out


def selected_nodes(only: str, skip: str, no_recorder: bool = False) -> tuple[str, ...]:
    """The nodes this `cbha run` starts (start order) from --only / --skip lists 'a,b'; ValueError names a
    node that is not one of the suite's, or an empty selection."""
    def listed(text: str, option: str) -> list[str]:
        items = [t.strip() for t in text.split(",") if t.strip()]
        unknown = [t for t in items if t not in names.NODES]
        if unknown:
            raise ValueError(f"{option} {text!r}: unknown node(s) {', '.join(unknown)} "
                             f"(nodes: {', '.join(names.NODES)})")
        return items

    chosen = listed(only, "--only") or list(names.NODES)
    skipped = set(listed(skip, "--skip"))
    if no_recorder:
        skipped.add(names.RECORDER_NODE)
    selected = tuple(n for n in names.NODES if n in chosen and n not in skipped)
    if not selected:
        raise ValueError(f"--only {only!r} / --skip {skip!r}: no node left to start")
    return selected


def run_name(args: argparse.Namespace) -> str:
    name = args.name or time.strftime("%Y%m%d_%H%M%S")
    if not name or "/" in name or name.startswith("."):
        raise ValueError(f"--name {name!r}: must be a plain directory name")
    return name


# --- observing the nodes over DDS ---------------------------------------------------------------
@dataclass
class Observed:
    """What this process has seen on the graph (counts and the newest values)."""

    measured: int = 0
    tip_pose: int = 0
    ik_status: int = 0
    setpoints: int = 0
    last_ik_code: int = -1
    last_ik_message: str = ""
    trajectory_time: float = -1.0
    trajectory_name: str = ""
    first_setpoint_monotonic: float | None = None
    last_setpoint_monotonic: float | None = None
    # Starts seen on the stream: a first setpoint, or one whose trajectory_time went back (not reset by
    # reset_trajectory_progress; a held end repeats its time, a running trajectory's time grows).
    starts_seen: int = 0
    stream_trajectory_time: float | None = None
    setpoints_xyz: list[tuple[float, float, float, float, float, float, float]] = field(default_factory=list)
    tip_xyz: list[tuple[float, float, float, float]] = field(default_factory=list)
    ik_codes: dict[int, int] = field(default_factory=dict)


class Observer:
    """An rclpy node in the orchestrator: subscriptions for the up-checks and a live error estimate.

    It runs on the wall clock; ``clock_ns`` is the newest /clock value seen (--sim-time).
    """

    def __init__(self, domain_id: int, namespace: str = names.DEFAULT_NAMESPACE, sim_time: bool = False
                 ) -> None:
        os.environ["ROS_DOMAIN_ID"] = str(domain_id)
        self.namespace = namespace
        import rclpy
        from rclpy.signals import SignalHandlerOptions
        from std_srvs.srv import Trigger

        from cbha_kinematics.nodes.common import SIM_STREAM_QOS, STREAM_QOS, make_fast_executor
        from cbha_msgs.msg import IKStatus, TipPose, TrajectorySetpoint, TubeLengths

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("cbha_run", namespace=namespace, context=self.context)
        # rclpy's C++ events executor, as the nodes: the observer takes ~900 messages per simulated second
        # under --sim-time, and the SingleThreadedExecutor made it the busiest process of the run.
        self.executor = make_fast_executor(self.context)
        self.executor.add_node(self.node)
        self.seen = Observed()
        self.tip_position: tuple[float, float, float] | None = None
        self.recording_errors = False
        self.clock_ns = 0
        # Newest header stamps of the tick's chain (--sim-time: a held tick is complete once each stream
        # that runs has delivered its message of that tick).
        self.tip_stamp_ns = 0
        self.command_stamp_ns = 0
        self.status_stamp_ns = 0
        n = self.node
        rel = names.relative  # this node lives in the arm's namespace
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        qos = SIM_STREAM_QOS if sim_time else STREAM_QOS  # sim time: a lockstep burst must not be dropped
        self._stream_subscriptions = [
            n.create_subscription(Clock, "/clock", self._on_clock,
                                  QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)),
            n.create_subscription(TipPose, rel(names.TIP_POSE), self._on_tip, qos),
            n.create_subscription(IKStatus, rel(names.IK_STATUS), self._on_status, qos),
            n.create_subscription(TrajectorySetpoint, rel(names.SETPOINT), self._on_setpoint, qos),
        ]
        self._measured_subscription: Any = None
        if sim_time:  # ik_node's commands: only the held-tick check of a simulated-time phase reads them
            self._stream_subscriptions.append(
                n.create_subscription(TubeLengths, rel(names.LENGTH_SETPOINT), self._on_command, qos))
        else:  # the measurements: only the wall-clock up-check of driver_node counts them (sim time: /clock)
            self._measured_subscription = n.create_subscription(
                TubeLengths, rel(names.LENGTH_MEASURED), self._on_measured, qos)
            self._stream_subscriptions.append(self._measured_subscription)
        self.start_client = n.create_client(Trigger, rel(names.TRAJECTORY_START))
        self._trigger = Trigger

    def stop_counting_measurements(self) -> None:
        """Drop the measured-lengths subscription once driver_node is up: nothing else reads it, and it was
        the fifth reader of the 200 Hz stream for the whole run (docs/performance.md)."""
        subscription, self._measured_subscription = self._measured_subscription, None
        if subscription is not None and subscription in self._stream_subscriptions:
            self._stream_subscriptions.remove(subscription)
            self.node.destroy_subscription(subscription)

    def stop_watching_streams(self) -> None:
        """Drop the subscriptions to the suite's streams (``--hold`` once 'ready': nothing reads them then,
        and taking ~600 messages/s in Python cost this process 0.22 CPU-s/s)."""
        for subscription in self._stream_subscriptions:
            self.node.destroy_subscription(subscription)
        self._stream_subscriptions.clear()

    @staticmethod
    def _stamp(msg: Any) -> float:
        return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    @staticmethod
    def _stamp_ns(msg: Any) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def _on_clock(self, msg: Any) -> None:
        self.clock_ns = max(self.clock_ns, msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def _on_measured(self, msg: Any) -> None:
        self.seen.measured += 1

    def _on_tip(self, msg: Any) -> None:
        self.seen.tip_pose += 1
        self.tip_stamp_ns = self._stamp_ns(msg)
        self.tip_position = (msg.position.x, msg.position.y, msg.position.z)
        if self.recording_errors:
            p = msg.position
            self.seen.tip_xyz.append((self._stamp(msg), p.x, p.y, p.z))

    def held_tick_missing(self, held_ns: int) -> list[str]:
        """Topics of the tick's chain (ik_node's command and status, fk_node's pose) that have run but not
        yet delivered their message of the held tick ``held_ns``."""
        return held_tick_missing({names.LENGTH_SETPOINT: self.command_stamp_ns,
                                  names.IK_STATUS: self.status_stamp_ns,
                                  names.TIP_POSE: self.tip_stamp_ns}, held_ns)

    def _on_command(self, msg: Any) -> None:
        self.command_stamp_ns = max(self.command_stamp_ns, self._stamp_ns(msg))

    def _on_status(self, msg: Any) -> None:
        self.status_stamp_ns = max(self.status_stamp_ns, self._stamp_ns(msg))
        self.seen.ik_status += 1
        self.seen.last_ik_code, self.seen.last_ik_message = int(msg.code), msg.message
        if self.recording_errors:
            self.seen.ik_codes[int(msg.code)] = self.seen.ik_codes.get(int(msg.code), 0) + 1

    def _on_setpoint(self, msg: Any) -> None:
        s = self.seen
        s.setpoints += 1
        now = time.monotonic()
        if s.first_setpoint_monotonic is None:
            s.first_setpoint_monotonic = now
        s.last_setpoint_monotonic = now
        s.trajectory_time, s.trajectory_name = float(msg.trajectory_time), msg.trajectory_name
        if s.stream_trajectory_time is None or s.trajectory_time < s.stream_trajectory_time:
            s.starts_seen += 1
        s.stream_trajectory_time = s.trajectory_time
        if self.recording_errors:
            p, v = msg.position, msg.velocity
            s.setpoints_xyz.append((self._stamp(msg), p.x, p.y, p.z, v.x, v.y, v.z))

    def _spin_once(self, timeout_s: float) -> None:
        """One executor pass with Ctrl-C / SIGTERM deferred to its end (`DeferredInterrupt`)."""
        with INTERRUPT.deferred():
            self.executor.spin_once(timeout_sec=timeout_s)

    def spin_for(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            self._spin_once(min(remaining, 0.05))

    def _spin_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Spin until ``predicate()`` or ``timeout_s`` passes; whether it holds."""
        deadline = time.monotonic() + timeout_s
        while not predicate() and time.monotonic() < deadline:
            self._spin_once(min(0.05, max(0.0, deadline - time.monotonic())))
        return predicate()

    def node_has(self, node: str, subscribed: tuple[str, ...] = (), published: tuple[str, ...] = ()) -> bool:
        """``node`` is in the graph with these subscriptions and publishers (up-checks that need no data)."""
        graph = self.node
        try:
            subs = {name for name, _ in graph.get_subscriber_names_and_types_by_node(node, self.namespace)}
            pubs = {name for name, _ in graph.get_publisher_names_and_types_by_node(node, self.namespace)}
        except Exception:  # node not (yet) in the graph
            return False
        wanted_subs = {names.in_namespace(t, self.namespace) for t in subscribed}
        return wanted_subs <= subs and {names.in_namespace(t, self.namespace) for t in published} <= pubs

    def recorder_subscribed(self) -> bool:
        """The recorder has created its subscriptions (its setpoint subscription is visible in the graph)."""
        try:
            subs = self.node.get_subscriber_names_and_types_by_node(names.RECORDER_NODE, self.namespace)
        except Exception:  # node not (yet) in the graph
            return False
        subscribed = {name for name, _ in subs}
        wanted = {names.in_namespace(t, self.namespace) for t in (names.SETPOINT, names.LENGTH_MEASURED)}
        return wanted <= subscribed

    def set_parameters(self, node: str, values: dict[str, Any], timeout_s: float = 5.0) -> str:
        """SetParameters on a node; '' when all were accepted, else the reasons."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        from cbha_kinematics.nodes.common import call_service

        service = f"{self.namespace.rstrip('/')}/{node}/set_parameters"
        client = self.node.create_client(SetParameters, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                return f"{service} not available"
            request = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                        for k, v in values.items()])
            response = call_service(client, request, self._spin_until, timeout_s)  # the same values again
            if response is None:
                return f"no answer from {service} within {timeout_s:g} s"
            return "; ".join(r.reason or "refused" for r in response.results if not r.successful)
        finally:
            self.node.destroy_client(client)

    def reset_trajectory_progress(self) -> None:
        s = self.seen
        s.first_setpoint_monotonic = s.last_setpoint_monotonic = None
        s.trajectory_time, s.trajectory_name = -1.0, ""

    def call_start(self, timeout_s: float = 15.0) -> tuple[bool, str]:
        """/cbha/trajectory/start. A start is not sent twice blindly (it would restart the trajectory):
        when an attempt goes unanswered for SERVICE_RESEND_AFTER_S, a start seen on the setpoint stream
        since the call shows it was served and its answer lost (see ``common.call_service``); otherwise
        it is sent again."""
        from cbha_kinematics.nodes.common import SERVICE_RESEND_AFTER_S

        deadline = time.monotonic() + timeout_s
        starts_before = self.seen.starts_seen
        while True:
            future = self.start_client.call_async(self._trigger.Request())
            answered = self._spin_until(future.done, min(SERVICE_RESEND_AFTER_S, deadline - time.monotonic()))
            if answered:
                result = future.result()
                return bool(result.success), str(result.message)
            self.start_client.remove_pending_request(future)
            if self.seen.starts_seen > starts_before:
                return True, f"started {self.seen.trajectory_name!r} (seen on the setpoints; answer lost)"
            if time.monotonic() >= deadline:
                return False, f"no answer from {names.TRAJECTORY_START} within {timeout_s:g} s"

    def live_error_mm(self) -> tuple[float, float, int]:
        """Mean / max |desired(t) - tip(t)| [mm] over the tip poses seen during the trajectory."""
        return live_tracking_error_mm(self.seen.setpoints_xyz, self.seen.tip_xyz)

    def close(self) -> None:
        try:
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.context)


def live_tracking_error_mm(setpoints: list[tuple[float, ...]], tips: list[tuple[float, ...]]
                           ) -> tuple[float, float, int]:
    """|x_d(t) - x(t)| with x_d interpolated between setpoints by stamp (a live cross-check of validate)."""
    if len(setpoints) < 2 or not tips:
        return math.nan, math.nan, 0
    import numpy as np

    sp = np.array(sorted(setpoints))
    tp = np.array(tips)
    inside = (tp[:, 0] >= sp[0, 0]) & (tp[:, 0] <= sp[-1, 0])
    if not inside.any():
        return math.nan, math.nan, 0
    t = tp[inside, 0]
    desired = np.column_stack([np.interp(t, sp[:, 0], sp[:, k]) for k in (1, 2, 3)])
    err = np.linalg.norm(desired - tp[inside, 1:4], axis=1) * 1e3
    return float(err.mean()), float(err.max()), int(err.size)


# --- the run ------------------------------------------------------------------------------------
class Run:
    """One `cbha run`: children, observer, phases."""

    def __init__(self, args: argparse.Namespace, say: Callable[[str], None] = print) -> None:
        self.args = args
        self.say = say
        self.name = run_name(args)
        self.files = params_files(args)
        self.overrides = parse_overrides(args.set)
        env_domain = os.environ.get("ROS_DOMAIN_ID", "")
        self.domain_id = args.domain_id if args.domain_id is not None else int(env_domain or 0)
        if not 0 <= self.domain_id <= 232:
            raise ValueError(f"--domain-id {self.domain_id}: must be in 0..232")
        self.namespace = names.normalize_namespace(args.namespace)
        self.local_nodes = selected_nodes(args.only, args.skip, args.no_recorder)
        # Without --separate, the local control nodes (two or more) run in one process, suite_node; the
        # recorder never does (a crash of the control process cannot take the bag with it).
        composable = tuple(n for n in names.COMPOSABLE_NODES if n in self.local_nodes)
        self.composed_nodes: tuple[str, ...] = composable if len(composable) > 1 and not args.separate else ()
        # Nodes to wait for over DDS: every node of the suite (the recorder unless --no-recorder).
        self.expected_nodes = tuple(n for n in names.NODES
                                    if n != names.RECORDER_NODE or not args.no_recorder)
        self.bag_path = Path(args.bags_dir) / self.name
        self.log_dir = Path(args.log_dir) / self.name
        if self.bag_path.exists() and not args.no_recorder:
            raise ValueError(f"bag {self.bag_path} exists already: choose another --name")
        self.children: dict[str, ChildProcess] = {}
        self.up = False  # every node came up: from then on a node exiting does not end the run
        self.died_at: dict[str, float] = {}  # node -> when it was seen dead (not yet respawned)
        self.trajectory_name = "circle"
        self.holding = False  # --hold reached 'ready': a signal is then the normal end (exit 0)
        self._realtime_warned = False
        self.observer: Observer | None = None
        self.stop_results: list[StopResult] = []
        self.summary: dict[str, Any] = {"run": self.name, "domain_id": self.domain_id,
                                        "namespace": self.namespace, "nodes": list(self.local_nodes),
                                        "bag": str(self.bag_path), "logs": str(self.log_dir),
                                        "params_files": [str(f) for f in self.files]}

    # children ---------------------------------------------------------------------------------
    def _child(self, name: str) -> ChildProcess:
        """The child process of node ``name``, or with ``name`` = suite_node the composed process of
        ``self.composed_nodes``."""
        if name == SUITE_PROCESS:
            # each node's overrides file has a section for that node only
            own = [f for n in self.composed_nodes for f in self._overrides_files(n)]
            argv = [find_executable(SUITE_PROCESS), "--nodes", ",".join(self.composed_nodes),
                    *ros_args([*self.files, *own], self.namespace)]
        else:
            argv = [find_executable(name), *ros_args([*self.files, *self._overrides_files(name)],
                                                     self.namespace)]
        return ChildProcess(name, argv, self.log_dir / f"{name}.log", child_environment(self.domain_id))

    def _overrides_files(self, name: str) -> list[Path]:
        """Node ``name``'s overrides file, written (one section, for that node), or none without overrides;
        it goes after the run's params files."""
        overrides: dict[str, object] = dict(self.overrides.get(name, {}))
        if name == "recorder_node":
            overrides.setdefault("bag_path", str(self.bag_path))
            overrides.setdefault("topics", list(names.RECORDED_TYPES))  # the suite's topics and TF
            overrides.setdefault("params_file", str(self.files[0]))
        if name == "trajectory_node":
            overrides.setdefault("autostart", False)
        if name == "driver_node":
            overrides.setdefault("driver.autostart", True)
            # The simulated tubes keep their lengths across a driver restart (docs/reliability.md).
            overrides.setdefault("driver.state_file", str(self.log_dir / "driver_state.json"))
        if self.args.sim_time:
            overrides.update(self.sim_overrides(name))
        if not overrides:
            return []
        return [write_overrides_file(self.log_dir / f"{name}.overrides.yaml", name, overrides)]

    def process_of(self, node: str) -> str:
        """The child (process) name that runs ``node``: suite_node for a composed node, else the node."""
        return SUITE_PROCESS if node in self.composed_nodes else node

    def child_of(self, node: str) -> ChildProcess:
        return self.children[self.process_of(node)]

    def sim_overrides(self, name: str) -> dict[str, object]:
        """--sim-time: ``config.sim_time_parameters`` with the clock held at its start (the phases resume
        it) and ik_node's first command owed from the start (ik_node is always expected: here or
        elsewhere)."""
        return config.sim_time_parameters(name, self.files, self.overrides,
                                          float(self.args.realtime_factor), pause_at_s=0.0,
                                          await_commands=names.IK_NODE in self.expected_nodes)

    def start(self, nodes: tuple[str, ...], log_name: str | None = None) -> None:
        """Start those of ``nodes`` that run here (--only / --skip), the composed ones as one suite_node
        process (unless --separate); ``nodes`` may name suite_node itself (a respawn); ``log_name``: another
        log file name."""
        processes = [self.process_of(n) for n in nodes if n == SUITE_PROCESS or n in self.local_nodes]
        for name in dict.fromkeys(processes):
            child = self._child(name)
            if log_name:
                child.log_path = child.log_path.with_name(log_name)
            self.children[name] = child
            child.start()
            self.summary.setdefault("pids", {})[name] = child.pid
            self.summary.setdefault("processes", {})[name] = list(
                self.composed_nodes if name == SUITE_PROCESS else (name,))
            problem = child.set_realtime(self.args.realtime_priority)
            if problem and not self._realtime_warned:
                self._realtime_warned = True
                self.say(f"      note: SCHED_FIFO {self.args.realtime_priority} refused ({problem}): "
                         "nodes run with normal scheduling")

    def start_view(self) -> None:
        """--view: `cbha view` as one more child (stopped with the producers; not supervised: a view that
        exits is named at the stop, the run goes on)."""
        a = self.args
        argv = [find_executable("cbha"), "view", "--port", str(a.view_port),
                *ros_args(self.files, self.namespace)]
        if a.sim_time:
            argv += ["-p", "use_sim_time:=true"]
        child = ChildProcess("view", argv, self.log_dir / "view.log", child_environment(self.domain_id))
        child.start()
        self.children["view"] = child
        self.summary.setdefault("pids", {})["view"] = child.pid
        self.say(f"      view: open ws://127.0.0.1:{a.view_port} in Foxglove "
                 "(layout config/cbha.foxglove.json)")

    def check_alive(self) -> None:
        """A node that exits on its own: before every node is up the run fails; later the others run on,
        and with --respawn the node is started again after --respawn-delay (log <node>.<n>.log)."""
        now = time.monotonic()
        for name, child in list(self.children.items()):
            if not child.died_unexpectedly():
                continue
            text = f"{name} exited with code {child.returncode} (log {child.log_path})"
            if name == "view":  # not part of the loop: named once, the run goes on
                if name not in self.died_at:
                    self.died_at[name] = now
                    self.say(f"      {text}; the suite runs on:\n{indent(child.tail())}")
                continue
            if not self.up:
                raise RunError(f"{text}:\n{indent(child.tail())}")
            if name not in self.died_at:
                self.died_at[name] = now
                self.summary.setdefault("died", []).append({"node": name, "returncode": child.returncode})
                self.say(f"      {text}; " + ("respawning it" if self.args.respawn else
                                                "the other nodes run on (--respawn restarts it)"))
            if self.args.respawn and now - self.died_at[name] >= self.args.respawn_delay:
                count = self.summary.setdefault("respawns", {}).get(name, 0) + 1
                self.summary["respawns"][name] = count
                del self.died_at[name]
                self.start((name,), log_name=f"{name}.{count}.log")
                self.say(f"      respawned {name} (pid {self.children[name].pid})")

    def wait_up(self, checks: dict[str, Callable[[], bool]], timeout_s: float) -> float:
        """Spin until every check holds; RunError naming the nodes that did not come up."""
        assert self.observer is not None
        start = time.monotonic()
        while True:
            self.check_alive()
            missing = [name for name, ok in checks.items() if name in self.expected_nodes and not ok()]
            if not missing:
                return time.monotonic() - start
            if time.monotonic() - start > timeout_s:
                details = "\n".join(
                    f"--- {m} (log {self.child_of(m).log_path}):\n{indent(self.child_of(m).tail())}"
                    if self.process_of(m) in self.children else
                    f"--- {m}: not started here (--only/--skip), not seen on DDS in namespace "
                    f"{self.namespace}, domain {self.domain_id}" for m in missing)
                raise RunError(f"not up after {timeout_s:g} s: {', '.join(missing)}\n{details}")
            self.observer.spin_for(0.1)

    # phases -----------------------------------------------------------------------------------
    def execute(self) -> int:
        a = self.args
        self.say(f"cbha run {self.name}: ROS_DOMAIN_ID={self.domain_id}, namespace {self.namespace}, params "
                 f"{' + '.join(str(f) for f in self.files)}")
        elsewhere = [n for n in self.expected_nodes if n not in self.local_nodes]
        if elsewhere:
            self.say(f"  expected elsewhere on the network: {', '.join(elsewhere)}")
        self.say(f"  logs: {self.log_dir}/<node>.log" + ("" if a.no_recorder else f", bag: {self.bag_path}/"))
        self.observer = Observer(self.domain_id, self.namespace, a.sim_time)
        obs = self.observer
        if not a.no_recorder:
            self.start(("recorder_node",))
            took = self.wait_up({"recorder_node": obs.recorder_subscribed}, a.startup_timeout)
            where = "" if "recorder_node" in self.local_nodes else ", elsewhere"
            self.say(f"[1/5] recorder_node up ({took:.1f} s{where})")
        else:
            self.say("[1/5] recorder skipped (--no-recorder)")
        self.start(("driver_node", "fk_node", "ik_node", "trajectory_node"))
        if a.view:
            self.start_view()
        checks = {
            "driver_node": lambda: obs.seen.measured > 0,
            "fk_node": lambda: obs.seen.tip_pose > 0,
            "ik_node": lambda: obs.seen.ik_status > 0,
            "trajectory_node": obs.start_client.service_is_ready,
        }
        if a.sim_time:  # the clock holds until the run starts: no measurement, no IK cycle yet
            checks.update({
                "driver_node": lambda: obs.clock_ns > 0,
                "fk_node": lambda: obs.node_has("fk_node", (names.LENGTH_MEASURED,), (names.TIP_POSE,)),
                "ik_node": lambda: obs.node_has("ik_node", (names.SETPOINT, names.LENGTH_MEASURED),
                                                (names.LENGTH_SETPOINT,)),
            })
        took = self.wait_up(checks, a.startup_timeout)
        obs.stop_counting_measurements()
        obs.spin_for(0.5)  # let every late subscription match before the trajectory starts
        self.up = True
        self.say(f"[2/5] driver_node, fk_node, ik_node, trajectory_node up ({took:.1f} s); ik status: "
                 f"{obs.seen.last_ik_message or obs.seen.last_ik_code}")
        if a.hold:
            return self.hold()

        name, trajectory = self.configured_trajectory()
        if a.sim_time:
            self.run_clock(SIM_WARMUP_S, 0.0, quiet=True)  # first measurements and tip pose, IK started
        if a.approach > 0.0:
            self.approach(trajectory, a.approach)
        obs.recording_errors = True
        obs.reset_trajectory_progress()
        ok, message = self.call_start()
        if not ok:
            raise RunError(f"trajectory_node refused {names.TRAJECTORY_START}: {message}")
        self.say(f"      {message}")
        if a.sim_time:
            length = a.duration if a.duration is not None else (
                float(trajectory.duration_s) if trajectory is not None else 12.0)
            wall = self.run_clock(length + a.settle, length)
            self.say(f"[3/5] trajectory {name} done ({length:g} s + {a.settle:g} s settle simulated in "
                     f"{wall:.1f} s wall: real-time factor {(length + a.settle) / wall:.2f})")
            self.summary["sim_time"] = {"realtime_factor": (length + a.settle) / wall, "wall_s": wall,
                                        "end_s": obs.clock_ns * 1e-9}
        else:
            started = time.monotonic()
            duration = self.wait_trajectory(started, name, trajectory)
            self.say(f"[3/5] trajectory {name} done ({duration:.1f} s + {a.settle:g} s settle)")
            obs.spin_for(a.settle)
        obs.recording_errors = False
        mean_mm, max_mm, count = obs.live_error_mm()
        self.summary["live_error_mm"] = {"mean": mean_mm, "max": max_mm, "samples": count}
        self.summary["ik_status_counts"] = {_code_name(k): v for k, v in sorted(obs.seen.ik_codes.items())}
        self.say(f"      live tip error (fk_node pose vs setpoint): mean {mean_mm:.3f} mm, "
                 f"max {max_mm:.3f} mm over {count} poses")
        self.say(f"      ik status counts: {self.summary['ik_status_counts']}")
        self.check_alive()
        return 0

    def hold(self) -> int:
        """--hold: print 'ready', then keep every node up until SIGINT/SIGTERM (KeyboardInterrupt). With
        --sim-time and driver_node started here, the clock (held at its start so far) is released first:
        simulated time runs on (capped by --realtime-factor), so goals, paths and servo commands move."""
        assert self.observer is not None
        if self.args.sim_time and "driver_node" in self.local_nodes:
            problem = self.observer.set_parameters("driver_node", {"sim.pause_at_s": -1.0})
            if problem:
                raise RunError(f"driver_node refused sim.pause_at_s: {problem}")
        self.observer.stop_watching_streams()
        self.say("ready")
        sys.stdout.flush()
        self.holding = True
        while True:
            self.observer.spin_for(0.2)
            self.check_alive()

    def approach(self, trajectory: Any, seconds: float) -> None:
        """Min-jerk from the current tip to the trajectory's start ('waypoints' run of trajectory_node)."""
        assert self.observer is not None
        obs = self.observer
        if trajectory is None or obs.tip_position is None:
            self.say("      approach skipped (trajectory or tip pose unknown)")
            return
        start = [float(v) for v in trajectory.sample(0.0).position]
        tip = [float(v) for v in obs.tip_position]
        flat = [0.0, *tip, float(seconds), *start]
        problem = obs.set_parameters("trajectory_node", {"trajectory.name": "waypoints",
                                                         "trajectory.waypoints.file": "",
                                                         "trajectory.waypoints.waypoints": flat})
        if problem:
            raise RunError(f"trajectory_node refused the approach parameters: {problem}")
        obs.reset_trajectory_progress()
        ok, message = self.call_start()
        if not ok:
            raise RunError(f"trajectory_node refused the approach: {message}")
        distance = sum((a - b) ** 2 for a, b in zip(start, tip, strict=True)) ** 0.5
        self.say(f"      approach: {distance * 1e3:.1f} mm in {seconds:g} s to the start point "
                 f"({', '.join(f'{v * 1e3:.1f}' for v in start)}) mm")
        if self.args.sim_time:
            self.run_clock(seconds + 0.5, seconds, quiet=True)
        else:
            self.wait_trajectory(time.monotonic(), "waypoints", None, seconds, quiet=True)
            obs.spin_for(0.5)
        problem = obs.set_parameters("trajectory_node", {"trajectory.name": self.trajectory_name})
        if problem:
            raise RunError(f"trajectory_node refused trajectory.name {self.trajectory_name!r}: {problem}")

    def call_start(self) -> tuple[bool, str]:
        """/cbha/trajectory/start; under --sim-time retried while trajectory_node has no /clock yet."""
        assert self.observer is not None
        deadline = time.monotonic() + self.args.startup_timeout
        while True:
            ok, message = self.observer.call_start()
            if ok or NO_CLOCK_YET not in message or time.monotonic() > deadline:
                return ok, message
            self.observer.spin_for(0.2)

    def run_clock(self, seconds: float, duration: float, quiet: bool = False) -> float:
        """--sim-time: let the held clock run ``seconds`` of simulated time (rounded up to 10 ms), until it
        holds again; returns the wall time taken. RunError when the clock stops moving for longer than
        --startup-timeout (a stall the driver's log and /diagnostics name)."""
        assert self.observer is not None
        obs, a = self.observer, self.args
        ns = 1_000_000_000
        grid = 10_000_000  # 10 ms: every node's period divides it, so phases start on every node's tick
        start_ns = obs.clock_ns
        target_ns = start_ns + -(-round(seconds * ns) // grid) * grid
        problem = obs.set_parameters("driver_node", {"sim.pause_at_s": target_ns / ns})
        if problem:
            raise RunError(f"driver_node refused sim.pause_at_s: {problem}")
        wall0 = last_move = last_print = time.monotonic()
        last_ns = obs.clock_ns
        while obs.clock_ns < target_ns:
            obs.spin_for(0.05)
            self.check_alive()
            now = time.monotonic()
            if obs.clock_ns != last_ns:
                last_ns, last_move = obs.clock_ns, now
            elif now - last_move > a.startup_timeout:
                raise RunError(f"simulated time stopped at {last_ns / ns:.3f} s for {now - last_move:.0f} s "
                               f"(a stalled node: see {self.child_of('driver_node').log_path})")
            if now - last_print >= 3.0 and not quiet:
                last_print = now
                mean_mm, max_mm, _ = obs.live_error_mm()
                self.say(f"      t = {obs.seen.trajectory_time:5.1f} / {duration:.1f} s (sim "
                         f"{last_ns / ns:.2f} s, wall {now - wall0:.1f} s), live tip error mean "
                         f"{mean_mm:.2f} mm, max {max_mm:.2f} mm, ik: {_code_name(obs.seen.last_ik_code)}")
        # The held tick is complete once its chain has delivered: ik_node's command and status of the tick
        # (the master does not wait for them while it holds) and fk_node's pose (outside the lockstep).
        # Only then the next phase starts or the nodes are stopped, so every run records the same messages.
        deadline = time.monotonic() + a.startup_timeout
        while obs.held_tick_missing(target_ns) and time.monotonic() < deadline:
            obs.spin_for(0.05)
            self.check_alive()
        missing = obs.held_tick_missing(target_ns)
        if missing:
            self.say(f"      warning: no {', '.join(missing)} stamped {target_ns / ns:.3f} s (the held tick) "
                     f"within {a.startup_timeout:g} s: this run's bag may differ from another's at that tick")
        obs.spin_for(0.2)  # the held tick's last messages reach the recorder
        return time.monotonic() - wall0

    def wait_trajectory(self, started: float, name: str, trajectory: Any, duration: float | None = None,
                        quiet: bool = False) -> float:
        """Until the trajectory's duration has passed (setpoints' trajectory_time) or setpoints stop."""
        assert self.observer is not None
        obs, a = self.observer, self.args
        if duration is None:
            duration = a.duration if a.duration is not None else (
                float(trajectory.duration_s) if trajectory is not None else 12.0)
        hard_deadline = started + duration + 30.0
        last_print = started
        while True:
            obs.spin_for(0.05)
            self.check_alive()
            now = time.monotonic()
            seen = obs.seen
            if seen.first_setpoint_monotonic is not None and seen.trajectory_name == name:
                if seen.trajectory_time >= duration - 1e-3:
                    return now - started
                if seen.last_setpoint_monotonic is not None and now - seen.last_setpoint_monotonic > 3.0:
                    if seen.trajectory_time < duration - 0.05:  # not the last tick of a finished run
                        # Said, not hidden: the bag and the figures then cover a part of the trajectory.
                        self.say(f"      warning: no setpoint seen for 3 s at t = {seen.trajectory_time:.2f} "
                                 f"of {duration:g} s ({name}); taken as ended")
                        self.summary.setdefault("setpoints_stopped_at_s", []).append(seen.trajectory_time)
                    return now - started
            elif now - started > 5.0:
                raise RunError("trajectory_node accepted the start but published no setpoint within 5 s")
            if now > hard_deadline:
                raise RunError(f"trajectory did not finish within {duration + 30.0:.0f} s "
                               f"(trajectory_time {seen.trajectory_time:.2f} s)")
            if now - last_print >= 3.0 and not quiet:
                last_print = now
                mean_mm, max_mm, _ = obs.live_error_mm()
                self.say(f"      t = {seen.trajectory_time:5.1f} / {duration:.1f} s, live tip error mean "
                         f"{mean_mm:.2f} mm, max {max_mm:.2f} mm, ik: {_code_name(seen.last_ik_code)}")

    def configured_trajectory(self) -> tuple[str, Any]:
        """(name, Trajectory) the trajectory_node is configured to run, from the params files + --set.

        The Trajectory is None when it cannot be built here (the node then reports why at start).
        """
        from cbha_kinematics.trajectories import trajectory_from_parameters

        params = config.load_parameters("trajectory_node", *self.files)
        params.update(self.overrides.get("trajectory_node", {}))
        name = str(params.get("trajectory.name", "circle"))
        self.trajectory_name = name
        sub = config.subtree(params, f"trajectory.{name}")
        if name == "waypoints" and sub.get("file"):
            sub.pop("waypoints", None)
        try:
            return name, trajectory_from_parameters(name, sub)
        except (ValueError, FileNotFoundError, OSError) as exc:
            self.say(f"      cannot build trajectory {name!r} here ({exc}): no approach, "
                     "duration from --duration")
            return name, None

    def stop(self) -> bool:
        """SIGINT every node (recorder last); True when all stopped cleanly."""
        order = ("trajectory_node", "ik_node", "driver_node", "fk_node", SUITE_PROCESS, "view")
        producers = [self.children[n] for n in order if n in self.children]
        recorder = [[self.children["recorder_node"]]] if "recorder_node" in self.children else []
        stages = [producers, *recorder]
        timeouts = {"sigint_timeout_s": self.args.stop_timeout}
        self.stop_results = stop_in_stages(stages, **timeouts)
        clean = True
        parts = []
        for r in self.stop_results:
            parts.append(f"{r.name} {'ok' if r.clean else f'exit {r.returncode} after {r.signal}'}")
            clean &= r.clean
        self.say(f"[4/5] stopped: {', '.join(parts)}")
        for r in self.stop_results:
            if not r.clean:
                child = self.children[r.name]
                self.say(f"--- {r.name} did not stop cleanly (log {child.log_path}):\n{indent(child.tail())}")
        self.summary["stop"] = {r.name: {"returncode": r.returncode, "signal": r.signal, "clean": r.clean}
                                for r in self.stop_results}
        return clean

    def validate(self) -> bool:
        from cbha_kinematics.bag.plots import write_plots
        from cbha_kinematics.bag.validate import validate_bag

        a = self.args
        plots = self.bag_path / "plots" if a.plots else None
        try:
            only = None if a.validate_all else self.trajectory_name
            report = validate_bag(self.bag_path, trajectory=only)
            if plots is not None:
                write_plots(report, plots)
        except Exception as exc:  # a bad bag or a validator bug: report it, do not hide the run's result
            self.say(f"[5/5] validation of {self.bag_path} FAILED: {type(exc).__name__}: {exc}")
            self.summary["validation_error"] = f"{type(exc).__name__}: {exc}"
            return False
        scope = "every setpoint (approach included)" if a.validate_all else \
            f"the {self.trajectory_name} setpoints (the approach excluded; --validate-all to include it)"
        self.say(f"[5/5] validation of {self.bag_path} over {scope}:")
        self.say(report.table())
        self.summary["validation"] = report.to_json_dict()
        failures = []
        if a.max_mean_error_mm is not None and report.mean_error_m * 1e3 > a.max_mean_error_mm:
            failures.append(f"mean error {report.mean_error_m * 1e3:.3f} mm > {a.max_mean_error_mm:g} mm")
        if a.max_max_error_mm is not None and report.max_error_m * 1e3 > a.max_max_error_mm:
            failures.append(f"max error {report.max_error_m * 1e3:.3f} mm > {a.max_max_error_mm:g} mm")
        if failures:
            self.say("validation FAILED: " + "; ".join(failures))
        return not failures


def _code_name(code: int) -> str:
    from cbha_kinematics.status import IKStatusCode

    try:
        return IKStatusCode(code).name
    except ValueError:
        return str(code)


def indent(text: str, prefix: str = "    | ") -> str:
    return "\n".join(prefix + line for line in text.splitlines()) or prefix + "(empty log)"


def run(args: argparse.Namespace) -> int:
    """Entry of `cbha run` (see the module docstring)."""
    session = Run(args)
    previous = signal.signal(signal.SIGTERM, INTERRUPT.handler)
    signal.signal(signal.SIGINT, INTERRUPT.handler)
    code = 0
    interrupted = False
    try:
        try:
            code = session.execute()
        except KeyboardInterrupt:
            interrupted = True
            session.say("interrupted: stopping every node (recorder last)")
        except RunError as exc:
            session.say(f"cbha run: error: {exc}")
            code = 1
        finally:
            signal.signal(signal.SIGINT, lambda *_: session.say("stopping, please wait ..."))
            try:
                if not session.stop():
                    code = code or 1
            finally:
                if session.observer is not None:
                    session.observer.close()
                signal.signal(signal.SIGINT, signal.default_int_handler)
        if interrupted:
            code = code or (0 if session.holding else 130)
        elif code == 0 and args.validate and not args.no_recorder and not session.validate():
            code = 1
    finally:
        signal.signal(signal.SIGTERM, previous)
        if args.json:
            session.summary["exit_code"] = code
            Path(args.json).write_text(json.dumps(session.summary, indent=2, default=str))
    session.say(f"cbha run {session.name}: exit {code}")
    sys.stdout.flush()
    return code
