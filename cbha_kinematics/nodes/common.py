"""Shared by every node: QoS profiles (chosen on purpose), parameter declaration, message conversions.

The nodes are thin: parameters -> core objects, topics <-> core calls. Anything here is ROS glue only;
no formula lives in this module.
"""

from __future__ import annotations

import math
import os
import signal
import struct
import sys
import time
from array import array
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any, NoReturn

import numpy as np
import rclpy
import rclpy.executors
import rclpy.logging
import rclpy.signals
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rcl_interfaces.srv import SetParameters
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from cbha_kinematics import names
from cbha_kinematics.cdr import tube_lengths_cdr_layout
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.lockstep import ClockFilter, ClockTimer, seconds_to_ns
from cbha_kinematics.parameters import ParameterSpec, node_schema, shared_schema

# --- QoS ---------------------------------------------------------------------------------------
# Command and measurement streams: reliable (a lost length setpoint is a missed control cycle; loopback
# and wired links make reliable cheap), volatile (a late joiner must not act on old commands), and a
# short keep-last queue so a slow subscriber sees fresh data instead of a backlog.
STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
# The same under simulated time, for publishers: a deep writer history. A reliable keep-last writer drops
# samples a slow reader has not acknowledged once its history is full; a lockstep run can outpace a reader
# that is not in the lockstep (the recorder) for a while, and the bag must still hold every message.
SIM_STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
# TF as tf2 broadcasters publish it: /tf reliable keep last 100; /tf_static reliable, transient local.
TF_QOS = QoSProfile(depth=100)
TF_STATIC_QOS = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Visualisation (markers, PoseStamped for RViz/Foxglove): best effort, newest only matters.
VISUALIZATION_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)


def recorder_qos(reliable: bool = True, latched: bool = False) -> QoSProfile:
    """Recorder subscriptions: a deep keep-last queue, so bursts are buffered, not dropped; reliable, or
    best effort when a publisher offers only that (recorder_node re-subscribes, as rosbag2 adapts);
    ``latched``: transient local, for topics whose publishers all offer it (/tf_static)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1000,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


RECORDER_QOS = recorder_qos()
# Diagnostics: the ROS convention (reliable, keep last 10).
DIAGNOSTICS_QOS = QoSProfile(depth=10)
# /clock from the clock master: reliable keep-last 10 (matches rclpy's best-effort depth-1 TimeSource
# subscription and reliable ones alike).
CLOCK_QOS = QoSProfile(depth=10)


# --- parameters --------------------------------------------------------------------------------
# The parameters themselves are declared in the schema (cbha_kinematics/schema/<node>.yaml,
# cbha_kinematics/parameters.py); this section turns it into rclpy declarations and change callbacks.
def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The rclpy ParameterDescriptor of a schema entry: description, read-only, integer or float range."""
    result = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
    if spec.minimum is not None and spec.maximum is not None:
        if spec.type_name == "int":
            result.integer_range = [
                IntegerRange(from_value=int(spec.minimum), to_value=int(spec.maximum), step=0)
            ]
        elif spec.type_name == "double":
            result.floating_point_range = [
                FloatingPointRange(from_value=float(spec.minimum), to_value=float(spec.maximum), step=0.0)
            ]
    return result


def node_parameters(node_name: str) -> list[ParameterSpec]:
    """The parameters ``node_name`` declares itself (schema/<node_name>.yaml, without the shared geometry)."""
    return list(node_schema(node_name).values())


def declare_parameters(node: Node, specs: Iterable[ParameterSpec]) -> dict[str, Any]:
    """Declare every spec (values from --params-file / -p override defaults); return name -> value.

    Every value is checked against its spec here too (rclpy checks ranges of scalars only); a bad value
    (also one rclpy refuses: wrong type, scalar out of its declared range) raises ValueError naming the
    parameter, before the node does anything (run_node: one [FATAL] line, exit code 2).
    """
    values: dict[str, Any] = {}
    for spec in specs:
        try:
            param = node.declare_parameter(spec.name, spec.default, descriptor(spec))
        except ParameterException as exc:
            raise ValueError(f"invalid parameter: {exc}") from None
        value = _plain(param.value)
        problem = spec.check(value)
        if problem:
            raise ValueError(f"parameter {problem}")
        values[spec.name] = value
    return values


def _plain(value: Any) -> Any:
    """rclpy hands arrays over as array.array or lists: a list, so checks and comparisons see one kind."""
    return list(value) if isinstance(value, array | list | tuple) else value


def geometry_parameter_specs(defaults: ManipulatorGeometry | None = None) -> list[ParameterSpec]:
    """The shared geometry.* parameters (schema/shared.yaml, config/cbha.yaml '/**'), declared by every node.

    ``defaults``: another geometry's values as the defaults (the recorder: the geometry of its params file).
    """
    specs = list(shared_schema().values())
    if defaults is None:
        return specs
    g = defaults
    values = {"segment_count": int(g.segment_count),
              "tube_circle_radius_m": [float(r) for r in g.tube_circle_radius_m],
              "tube_length_min_m": float(np.min(g.tube_length_min_m)),
              "tube_length_max_m": float(np.max(g.tube_length_max_m)),
              "mount_pitch_rad": float(g.mount_pitch_rad), "torsion_free": bool(g.torsion_free),
              "mount_offset_m": [float(v) for v in g.mount_offset_m],
              "tube_length_offset_m": [float(v) for v in g.tube_length_offset_m]}
    return [replace(s, default=values[s.name.removeprefix("geometry.")]) for s in specs]


def declare_geometry(node: Node) -> ManipulatorGeometry:
    """Declare the geometry.* parameters and build the ManipulatorGeometry they describe."""
    values = declare_parameters(node, geometry_parameter_specs())
    return ManipulatorGeometry.from_parameters({k.removeprefix("geometry."): v for k, v in values.items()})


def reject_change(problem: str) -> SetParametersResult:
    return SetParametersResult(successful=False, reason=problem)


def accept_parameter_changes(
    node: Node, specs: Iterable[ParameterSpec],
    apply: Callable[[list[Parameter]], SetParametersResult] | None = None,
) -> None:
    """Run-time parameter changes, validated when set and as a whole set (issue 11 §4).

    Every value of a change to one of ``specs`` is checked against its spec (type, range of scalars and of
    every array element, allowed strings; read-only ones are refused); then ``apply(changes)`` gets the
    complete list of those changes (the node's own whole-set check, e.g. building the new config, and the
    change itself). Parameters not in ``specs`` (rclpy's own, e.g. use_sim_time) are left to rclpy.
    The node's ``set_parameters`` service applies a request's parameters atomically (rclpy's applies them
    one by one): one bad value in a request refuses all of them, each result naming the reason.
    """
    by_name = {s.name: s for s in specs}

    def on_set(parameters: list[Parameter]) -> SetParametersResult:
        changes = [p for p in parameters if p.name in by_name]
        for p in changes:
            spec = by_name[p.name]
            problem = (f"{p.name} is read-only (set at start)" if spec.read_only
                       else spec.check(_plain(p.value)))
            if problem:
                return reject_change(problem)
        if apply is not None and changes:
            return apply(changes)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    _make_set_parameters_atomic(node)


def _make_set_parameters_atomic(node: Node) -> None:
    """Point the node's ~/set_parameters service at set_parameters_atomically: one result for the set."""

    def set_parameters(request: Any, response: Any) -> Any:  # SetParameters.Request -> .Response
        parameters = [Parameter.from_parameter_msg(p) for p in request.parameters]
        try:
            result = node.set_parameters_atomically(parameters)
        except ParameterException as exc:  # e.g. ParameterNotDeclaredException
            result = reject_change(str(exc))
        if not result.successful:
            node.get_logger().warning(f"parameter change refused (none of {[p.name for p in parameters]} "
                                      f"applied): {result.reason}")
        response.results = [result] * len(parameters)
        return response

    suffix = "/set_parameters"
    for service in node.services:
        if service.srv_name.endswith(suffix) and service.srv_type is SetParameters:
            service.callback = set_parameters
            return
    raise RuntimeError(f"{node.get_name()}: no {suffix} service (start_parameter_services=False?)")


class RateMonitor:
    """The achieved rate of a timer against the rate asked for: one warning per setting when it falls short.

    ``tick(now_s)`` once per callback; over each ``window_s`` the achieved rate (callbacks - 1) / elapsed is
    compared with ``tolerance`` x the nominal rate (an overloaded CPU or a rate above what one cycle's
    compute allows, e.g. ik.rate_hz 2000 Hz giving about 700 Hz).
    """

    def __init__(self, parameter: str, nominal_hz: float, window_s: float = 2.0,
                 tolerance: float = 0.9) -> None:
        self.parameter, self.window_s, self.tolerance = parameter, window_s, tolerance
        self.achieved_hz = math.nan
        self.reset(nominal_hz)

    def reset(self, nominal_hz: float) -> None:
        """A new nominal rate: measure afresh (and warn again if it is not reached)."""
        self.nominal_hz = nominal_hz
        self._first_s: float | None = None
        self._ticks = 0
        self._warned = False

    def tick(self, now_s: float) -> str | None:
        """Count a callback; the warning text when a window ends below the tolerance (once per setting)."""
        if self._first_s is None:
            self._first_s, self._ticks = now_s, 1
            return None
        self._ticks += 1
        elapsed = now_s - self._first_s
        if elapsed < self.window_s:
            return None
        self.achieved_hz = (self._ticks - 1) / elapsed
        self._first_s, self._ticks = now_s, 1
        if self._warned or self.achieved_hz >= self.tolerance * self.nominal_hz:
            return None
        self._warned = True
        return (f"{self.parameter} {self.nominal_hz:g} Hz is not reached: achieved {self.achieved_hz:.0f} Hz "
                f"over the last {elapsed:.1f} s (the cycle or the CPU is too slow for this rate)")


# --- log throttling ----------------------------------------------------------------------------
class KindThrottle:
    """Log throttling per kind of problem, not per call site.

    rclpy's ``throttle_duration_sec`` throttles a call site: where one site logs several kinds of problem
    (a bad stamp, a bad value), the first of a new kind within the period after another kind is swallowed,
    and the user never learns that the problem changed. ``allow(kind)`` is True for the first line of
    ``kind`` and for one after at least ``period_s`` (steady clock) since the last logged line of that same
    kind; only repeats of one kind are suppressed. The caller logs without ``throttle_duration_sec`` (one
    call site per severity: rclpy refuses a severity change at one call site).
    """

    def __init__(self, period_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.period_s = float(period_s)
        self._clock = clock
        self._last_s: dict[Any, float] = {}

    def allow(self, kind: Any) -> bool:
        """Whether a line of ``kind`` (any hashable) is logged now; a True counts as logged."""
        now = self._clock()
        last = self._last_s.get(kind)
        if last is not None and now - last < self.period_s:
            return False
        self._last_s[kind] = now
        return True


def stamp_problem_kind(stamp_s: float, now_s: float) -> str:
    """'future_stamp' or 'old_stamp' (a zero stamp included): the throttle kind of a ``stamp_problem``."""
    return "future_stamp" if stamp_s > now_s else "old_stamp"


def lengths_problem_kind(values: Any, count: int) -> str:
    """The throttle kind of rejected tube lengths: 'wrong_size', 'non_finite' or 'invalid' (<= 0 m or
    outside the plausible range); the same names as fk_node's rejection counters."""
    if len(values) != count:
        return "wrong_size"
    if not all(math.isfinite(v) for v in values):
        return "non_finite"
    return "invalid"


# --- diagnostics -------------------------------------------------------------------------------
def diagnostic_status(name: str, level: Any, message: str, values: Mapping[str, Any]) -> DiagnosticStatus:
    """One /diagnostics status of the arm; every value as its ``str()`` (hardware_id: diagnostic_array)."""
    return DiagnosticStatus(level=level, name=name, message=message, hardware_id="cbha",
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def diagnostic_array(node: Node, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    """The statuses as a DiagnosticArray stamped with the node's clock now; hardware_id = the arm's
    namespace (``names.hardware_id``: 'cbha' for /cbha), so the arms sharing the global /diagnostics
    topic stay apart."""
    array = DiagnosticArray(status=list(statuses))
    hardware = names.hardware_id(node.get_namespace())
    for status in array.status:
        status.hardware_id = hardware
    array.header.stamp = node.get_clock().now().to_msg()
    return array


# --- one commander -------------------------------------------------------------------------------
SOURCE_CHECK_PERIOD_S = 0.25  # graph check period for duplicate publishers (reported within 1 s)


def publisher_nodes(node: Node, topic: str) -> list[str]:
    """Fully qualified names of the nodes publishing ``topic`` (one entry per publisher), sorted."""
    return sorted(f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                  for i in node.get_publishers_info_by_topic(topic))


def single_source_problem(publishers: list[str], topic: str, allowed: Iterable[str] = ()) -> str:
    """'' when ``topic`` has at most one publisher (and it is allowed, if ``allowed`` lists any node), else
    the reason naming the publishers' nodes. Node names compare fully qualified ('ik_node' = '/ik_node')."""
    allow = {n if n.startswith("/") else "/" + n for n in allowed}
    if len(publishers) > 1:
        return f"{len(publishers)} publishers on {topic}: {', '.join(publishers)}"
    if allow and publishers and publishers[0] not in allow:
        listed = ", ".join(sorted(allow))
        return f"{publishers[0]} publishes on {topic} and is not in the allow-list ({listed})"
    return ""


# --- time ------------------------------------------------------------------------------------
def stamp_to_seconds(stamp: TimeMsg) -> float:
    """builtin_interfaces/Time -> seconds (float)."""
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_to_nanoseconds(stamp: TimeMsg) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec




def decode_tube_lengths(raw: bytes) -> tuple[int, int, str, tuple[float, ...]] | None:
    """(stamp.sec, stamp.nanosec, header.frame_id, lengths) of a serialised cbha_msgs/TubeLengths as a raw
    subscription delivers it (little-endian CDR, Fast DDS's encoding), without building rclpy's message
    object (~55 µs per message under load, docs/performance.md). None for any other encoding, a truncated
    buffer or a frame_id that is not a CDR string of UTF-8: then ``rclpy.serialization.deserialize_message``
    decodes it. Where the fields are: ``cdr.tube_lengths_cdr_layout`` (the bag reader's too).
    """
    layout = tube_lengths_cdr_layout(raw)
    if layout is None:
        return None
    sec, nanosec, frame_end, count, o = layout
    if frame_end == 16:  # a CDR string's length counts its NUL: 0 is not a string
        return None
    try:
        frame_id = raw[16:frame_end - 1].decode()
    except UnicodeDecodeError:
        return None
    return sec, nanosec, frame_id, struct.unpack_from(f"<{count}d", raw, o)


@dataclass(slots=True)
class RawStamp:
    """builtin_interfaces/Time's fields (what ``stamp_to_seconds`` and ``stamp_to_nanoseconds`` read)."""

    sec: int
    nanosec: int


@dataclass(slots=True)
class RawHeader:
    stamp: RawStamp
    frame_id: str


@dataclass(slots=True)
class RawTubeLengths:
    """The fields of a cbha_msgs/TubeLengths taken by a raw subscription (``tube_lengths_from_raw``)."""

    header: RawHeader
    lengths: tuple[float, ...]


def tube_lengths_fields(raw: bytes) -> tuple[int, int, str, tuple[float, ...]]:
    """A raw subscription's TubeLengths as (stamp sec, stamp nanosec, frame_id, lengths):
    ``decode_tube_lengths``, or rclpy's decoder for any other encoding."""
    decoded = decode_tube_lengths(raw)
    if decoded is None:
        from cbha_msgs.msg import TubeLengths

        msg = deserialize_message(raw, TubeLengths)
        header = msg.header
        decoded = (header.stamp.sec, header.stamp.nanosec, header.frame_id, tuple(msg.lengths))
    return decoded


def tube_lengths_from_raw(raw: bytes) -> RawTubeLengths:
    """A raw subscription's TubeLengths as the fields a callback reads (header.stamp.sec/.nanosec,
    header.frame_id, lengths), from ``tube_lengths_fields``."""
    sec, nanosec, frame_id, lengths = tube_lengths_fields(raw)
    return RawTubeLengths(RawHeader(RawStamp(sec, nanosec), frame_id), lengths)


# --- simulated time (docs/simtime.md) ----------------------------------------------------------
MAX_CLOCK_JUMP_S = 1.0  # a /clock step forward larger than this (or any step back) is rejected ...
CLOCK_REBASE_AFTER = 3  # ... unless this many values in a row continue the new time: re-based


def sim_time_enabled(node: Node) -> bool:
    """The node runs on /clock (the standard ``use_sim_time`` parameter)."""
    return bool(node.get_parameter("use_sim_time").value)


def stream_qos(node: Node) -> QoSProfile:
    """QoS of a command/measurement stream: STREAM_QOS, or SIM_STREAM_QOS under use_sim_time (a node
    outside the lockstep, such as fk_node, must not drop an input it falls behind on)."""
    return SIM_STREAM_QOS if sim_time_enabled(node) else STREAM_QOS


def topic_publishers(node: Node, topic: str) -> str:
    """'node_a, node_b' publishing ``topic`` now, or 'none' (for stall and stray-clock log lines)."""
    names = sorted({f"{i.node_namespace.rstrip('/')}/{i.node_name}".lstrip("/")
                    if i.node_name != "_NODE_NAME_UNKNOWN_" else "(a node not yet fully discovered)"
                    for i in node.get_publishers_info_by_topic(topic)})
    return ", ".join(names) or "none"


def clock_subscription(node: Node) -> Any:
    """The subscription of the node's TimeSource to /clock (use_sim_time), or None with a warning.

    rclpy has no public hook to filter /clock values; its subscription's ``callback`` is replaced instead.
    """
    subscription = getattr(getattr(node, "_time_source", None), "_clock_sub", None)
    if subscription is None:
        node.get_logger().warning("use_sim_time: no /clock subscription found to guard; /clock values "
                                  "are applied unfiltered")
    return subscription


def create_cycle_timer(node: Node, period_s: float, callback: Callable[[], None]) -> Any:
    """The timer of a periodic cycle: an rclpy timer on the node clock, or under use_sim_time a
    ``ClockTimer`` fed by ``guard_clock`` (which the node must have called first)."""
    listeners = getattr(node, "_cbha_clock_listeners", None)
    if listeners is None:
        return node.create_timer(period_s, callback)
    timer = ClockTimer(period_s, callback, node.get_clock().now().nanoseconds)
    listeners.append(timer.on_clock)
    return timer


def destroy_cycle_timer(node: Node, timer: Any) -> None:
    """Stop and remove a timer made by ``create_cycle_timer``."""
    timer.cancel()
    if isinstance(timer, ClockTimer):
        node._cbha_clock_listeners.remove(timer.on_clock)  # type: ignore[attr-defined]
    else:
        node.destroy_timer(timer)


def guard_clock(node: Node, on_rejected: Callable[[int], None] | None = None) -> ClockFilter | None:
    """With use_sim_time: pass every /clock value through ``lockstep.ClockFilter`` before the node's clock
    takes it (rclpy's TimeSource applies any value: a stray publisher could move time back or far ahead).

    A rejected value is logged (throttled per kind: a re-base, a step back, a jump ahead; naming the /clock
    publishers) and handed to ``on_rejected``;
    the node's time, timers and stamps keep following the accepted clock. An accepted value, once the node
    clock has it, drives the node's ``ClockTimer``s (``create_cycle_timer``). Returns the filter (None in
    wall-clock mode).
    """
    if not sim_time_enabled(node):
        return None
    subscription = clock_subscription(node)
    if subscription is None:
        return None
    apply = subscription.callback
    clock_filter = ClockFilter(seconds_to_ns(MAX_CLOCK_JUMP_S), CLOCK_REBASE_AFTER)
    logger = node.get_logger()
    throttle = KindThrottle(1.0)  # a re-base right after the rejections that led to it is logged too

    listeners: list[Callable[[int], None]] = []
    node._cbha_clock_listeners = listeners  # type: ignore[attr-defined]  # create_cycle_timer's ClockTimers

    def on_clock(msg: Any) -> None:
        t_ns = stamp_to_nanoseconds(msg.clock)
        accepted, why = clock_filter.offer(t_ns)
        if accepted:
            apply(msg)
            for listener in listeners:
                listener(t_ns)
        if why and throttle.allow((accepted, "backwards" in why)):
            logger.warning(f"{why} (/clock publishers: {topic_publishers(node, '/clock')})")
        if not accepted and on_rejected is not None:
            on_rejected(t_ns)

    subscription.callback = on_clock
    return clock_filter


# --- process entry -----------------------------------------------------------------------------
def run_node(make_node: Callable[[], Node], args: list[str] | None = None) -> NoReturn:
    """Standard main(): init, spin until Ctrl-C/SIGTERM, close, destroy, shut down; exits the process.

    SIGTERM is a clean shutdown as SIGINT, so `cbha run`, launch and systemd can stop nodes without losing
    what they were writing. A node whose parameters are invalid logs why and exits with code 2. Every node
    spins rclpy's C++ events executor (make_fast_executor): the SingleThreadedExecutor rebuilt its wait set
    in Python on every wake-up, most of each node's CPU (docs/performance.md); under use_sim_time too, where
    the lockstep's cycles run on ``ClockTimer``s (docs/simtime.md "Speed"). It is driven by spin_once with a
    short timeout, so the stop flag is seen within 0.2 s.

    Once the node is closed and destroyed and rclpy is shut down, the process ends with os._exit: the
    interpreter's own teardown of leftover rclpy/Fast DDS objects segfaulted now and then (exit -11 on
    SIGINT in about 1 of 5 closed-loop runs, driver_node with SCHED_FIFO threads), and there is nothing
    left for it to do; stdout/stderr are flushed first.
    """
    run_nodes([("", make_node)], args)


def run_nodes(make_nodes: Sequence[tuple[str, Callable[[], Node]]], args: list[str] | None = None
              ) -> NoReturn:
    """``run_node`` for several nodes in one process, on one events executor (rclpy's composition, as
    ros2/examples' ``composed.py``): made in order, closed and destroyed in reverse order. Between nodes of
    one process Fast DDS delivers in-process (no shared-memory transport, no wake-up of another process):
    what `cbha run --composed` uses to cut the suite's CPU (docs/performance.md "Composition").

    Every node still has its own name, parameters, topics and services; the process's ``--ros-args``
    (params files with one section per node, ``__ns``) apply to each. ``make_nodes``: (name, factory)
    pairs, made in that order. A node whose parameters are invalid stops the whole process with code 2;
    with several nodes the fatal line starts with its name.
    """
    nodes: list[Node] = []
    code = 0
    # SIGINT/SIGTERM only set a flag: the spin loop ends between callbacks. (rclpy's own handler shuts the
    # context down under a running callback and raises KeyboardInterrupt inside it; the events executor
    # printed that as "[FATAL] Exception in 'timers' callback" + traceback, 1 in ~10 SIGINTs of fk_node.)
    with stop_on_signals() as stop:
        rclpy.init(args=args if args is not None else sys.argv,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        try:
            executor = make_fast_executor()
            for name, make_node in make_nodes:
                try:
                    node = make_node()
                except ValueError as exc:
                    raise ValueError(f"{name}: {exc}" if len(make_nodes) > 1 else str(exc)) from exc
                nodes.append(node)
                executor.add_node(node)
            while not stop[0] and rclpy.ok():
                executor.spin_once(timeout_sec=0.2)
        except ValueError as exc:
            logger = nodes[0].get_logger() if len(nodes) == 1 and len(make_nodes) == 1 \
                else rclpy.logging.get_logger("cbha")
            logger.fatal(str(exc))
            code = 2
        finally:
            for node in reversed(nodes):
                close = getattr(node, "close", None)
                if callable(close):
                    close()
                node.destroy_node()
            safe_shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


@contextmanager
def stop_on_signals() -> Iterator[list[bool]]:
    """SIGINT and SIGTERM set ``stop[0] = True`` instead of interrupting, for a loop that must finish its
    work first (recorder_node drains and closes its bag, bag_player stops between messages); the previous
    handlers are back on exit. Pair with ``rclpy.init(signal_handler_options=SignalHandlerOptions.NO)``.
    """
    from cbha_kinematics.nodes import EARLY_STOP

    stop = [EARLY_STOP[0]]

    def on_signal(_signum: int, _frame: Any) -> None:
        stop[0] = True

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


SERVICE_RESEND_AFTER_S = 2.0  # an unanswered idempotent service request is sent again after this


def call_service(client: Any, request: Any, wait: Callable[[Callable[[], bool], float], Any],
                 timeout_s: float, resend_after_s: float = SERVICE_RESEND_AFTER_S) -> Any | None:
    """The response to an idempotent ``request`` (a get, or a set of the same values), or None when none
    came within ``timeout_s``; unanswered, the request is sent again every ``resend_after_s``.

    ``wait(predicate, seconds)`` waits (spinning the client's node if the caller spins by hand) until
    ``predicate()`` or the time is up. Why resend: ``wait_for_service`` sees the server's endpoints, but the
    server's response writer may not yet have matched this client's response reader; the middleware then
    does not deliver that response, and the call is never answered. Under load on CI, a lifecycle
    ``get_state`` right after start-up went unanswered for 10 s. Not for requests that must not be served
    twice (a transition, a start): their callers check the outcome before sending again.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        future = client.call_async(request)
        wait(future.done, max(0.0, min(deadline, time.monotonic() + resend_after_s) - time.monotonic()))
        if future.done():
            return future.result()
        client.remove_pending_request(future)  # a late answer to it is dropped, not matched to the next
        if time.monotonic() >= deadline:
            return None


GOAL_STATUS_NAMES = {0: "UNKNOWN", 1: "ACCEPTED", 2: "EXECUTING", 3: "CANCELING", 4: "SUCCEEDED",
                     5: "CANCELED", 6: "ABORTED"}  # action_msgs/GoalStatus
GOAL_ANSWER_GRACE_S = 0.5  # listed in the status before its answer came: wait this long for the answer
GOAL_RESEND_AFTER_S = 3.0  # a goal unanswered and not in the server's status is resent (same id) after this


@dataclass
class GoalAnswer:
    """How a goal sent by ``GoalSender.send`` ended up: ``handle`` (a ClientGoalHandle) when it was accepted.

    ``state``: 'accepted' (the server's answer said so), 'answer_lost' (no answer came, but the server's
    status lists the goal: it was accepted and runs), 'rejected' or 'unanswered' (no answer within the
    timeout and not listed); ``attempts``: requests sent, all with the same goal id; ``message``: one line
    for the user (empty when accepted at the first attempt)."""

    handle: Any | None
    state: str
    attempts: int
    message: str = ""


class GoalSender:
    """An action client whose goals survive a lost acceptance answer, for goals that must not run twice.

    Fast DDS can drop a response right after discovery (``call_service``; docs/reliability.md): for a goal,
    the server may have accepted it and be executing it while the client never hears so. A goal is not
    idempotent, so it is not simply sent again under a new id (that would be a second goal, preempting the
    first). Instead every attempt carries the same goal id, and the server's status topic
    (``<action>/_action/status``, action_msgs/GoalStatusArray: every goal it tracks, by id, until its result
    expires) tells whether one was accepted:
    - answered: accepted or rejected, as the server said;
    - unanswered but listed in the status: accepted, its answer lost; the handle is made from the status, and
      the goal's result and cancel work as for any accepted goal;
    - unanswered for ``resend_after_s`` and not listed: sent again with the same id. A server never runs a
      duplicate id (rclpy 7.1 ``ActionServer``: a request whose id it tracks is rejected without calling the
      goal callback; one arriving while the first is still in its goal callback is checked too, and then
      rcl refuses to accept it, "goal ID already exists", so it is rejected); so a rejection of a resent goal
      is read from the status again: listed -> an earlier attempt was accepted.
    The status subscription lives as long as this sender, so it has matched the server's status writer (and
    received its newest status: transient local) by the time a goal needs it.
    """

    def __init__(self, node: Node, action_type: Any, action_name: str,
                 report: Callable[[str], Any] | None = None) -> None:
        from action_msgs.msg import GoalStatusArray
        from rclpy.action import ActionClient
        from rclpy.qos import qos_profile_action_status_default

        self.action_type = action_type
        self.client = ActionClient(node, action_type, action_name)
        self.server = node.resolve_topic_name(action_name)
        self.report = report if report is not None else node.get_logger().warning
        self._listed: dict[bytes, Any] = {}  # goal id -> GoalStatus in the server's newest status message
        self._attempts: dict[bytes, list[Any]] = {}  # goal id -> goal request futures, while being settled
        node.create_subscription(GoalStatusArray, f"{action_name}/_action/status", self._on_status,
                                 qos_profile_action_status_default)

    def _on_status(self, msg: Any) -> None:
        self._listed = {bytes(s.goal_info.goal_id.uuid): s for s in msg.status_list}  # one assignment

    def listed(self, goal_id: Any) -> Any | None:
        """The goal's GoalStatus in the server's newest status message (None: not listed)."""
        return self._listed.get(bytes(goal_id.uuid))

    @staticmethod
    def new_goal_id() -> Any:
        import uuid

        from unique_identifier_msgs.msg import UUID

        return UUID(uuid=list(uuid.uuid4().bytes))

    def send(self, goal: Any, wait: Callable[[Callable[[], bool], float], Any], timeout_s: float,
             feedback_callback: Callable[[Any], Any] | None = None, goal_id: Any = None,
             resend_after_s: float | None = None) -> GoalAnswer:
        """Send ``goal`` (id ``goal_id``, a new one by default) and settle whether the server accepted it.

        ``wait(predicate, seconds)`` as for ``call_service``. Waits at most ``timeout_s`` for an answer or
        the status listing the goal, resending every ``resend_after_s`` (default GOAL_RESEND_AFTER_S) while
        neither came; after a rejection of a resent goal, up to ``resend_after_s`` more for the status.
        Interrupted (KeyboardInterrupt from ``wait``), ``find`` settles it later without sending again."""
        resend_after_s = GOAL_RESEND_AFTER_S if resend_after_s is None else resend_after_s
        goal_id = self.new_goal_id() if goal_id is None else goal_id
        key = bytes(goal_id.uuid)
        attempts = self._attempts.setdefault(key, [])
        short = key.hex()[:8]
        deadline = time.monotonic() + timeout_s
        while True:
            attempts.append(self.client.send_goal_async(goal, feedback_callback=feedback_callback,
                                                        goal_uuid=goal_id))
            wait(lambda: any(f.done() for f in attempts) or self.listed(goal_id) is not None,
                 max(0.0, min(deadline, time.monotonic() + resend_after_s) - time.monotonic()))
            if self.listed(goal_id) is not None and not any(f.done() for f in attempts):
                # nothing orders the status (a topic) and the answer (a service response): a moment for an
                # answer that came with the status, so it is not reported as lost (not seen in 55 answered
                # sends, 2026-12-24)
                wait(lambda: any(f.done() for f in attempts), GOAL_ANSWER_GRACE_S)
            answered = [f for f in attempts if f.done()]
            if answered and not self._accepted(goal_id, attempts) and len(attempts) > 1:
                # a duplicate of an accepted attempt is rejected: the server's status says whether it was
                wait(lambda: self._accepted(goal_id, attempts), resend_after_s)
            if not answered and not self._accepted(goal_id, attempts) and time.monotonic() < deadline:
                self.report(f"goal {short}: no answer from {self.server} for {resend_after_s:g} s and not in "
                            f"its status: sent again with the same goal id (attempt {len(attempts) + 1}; a "
                            "duplicate of an accepted goal is rejected, never run twice)")
                continue
            self._attempts.pop(key, None)
            answer = self._answer(goal_id, attempts)
            if answer is not None:
                if answer.message:
                    self.report(answer.message)
                return answer
            if answered:
                return GoalAnswer(answered[0].result(), "rejected", len(attempts),
                                  f"goal rejected by {self.server}" + (
                                      f" (attempt {len(attempts)}; the goal id is not in its status: no "
                                      "attempt was accepted)" if len(attempts) > 1 else ""))
            return GoalAnswer(None, "unanswered", len(attempts),
                              f"no answer to the goal from {self.server} within {timeout_s:g} s "
                              f"({len(attempts)} attempt{'s' if len(attempts) > 1 else ''}, goal id "
                              f"{short}), and the goal is not in its status: not accepted")

    def find(self, goal_id: Any, wait: Callable[[Callable[[], bool], float], Any],
             timeout_s: float) -> Any | None:
        """The handle of goal ``goal_id`` if the server accepted it (an answer, or its status) within
        ``timeout_s``; None otherwise. Sends nothing: for a ``send`` cut short, e.g. by Ctrl-C, whose goal
        must be canceled if it runs."""
        attempts = self._attempts.pop(bytes(goal_id.uuid), [])
        wait(lambda: self._accepted(goal_id, attempts), timeout_s)
        answer = self._answer(goal_id, attempts)
        if answer is not None and answer.message:
            self.report(answer.message)
        return None if answer is None else answer.handle

    def _accepted(self, goal_id: Any, attempts: list[Any]) -> bool:
        """An attempt's answer says accepted, or the server lists the goal (cheap: a wait's predicate)."""
        return self.listed(goal_id) is not None or any(
            f.done() and f.result() is not None and f.result().accepted for f in attempts)

    def _answer(self, goal_id: Any, attempts: list[Any]) -> GoalAnswer | None:
        """The accepted goal's answer: from an attempt's answer, else from the status (its answer lost);
        None if neither says it was accepted."""
        short = bytes(goal_id.uuid).hex()[:8]
        for i, future in enumerate(attempts):
            if future.done() and future.result() is not None and future.result().accepted:
                late = f"goal {short} accepted by {self.server} (attempt {i + 1} of {len(attempts)})"
                return GoalAnswer(future.result(), "accepted", len(attempts),
                                  "" if len(attempts) == 1 else late)
        status = self.listed(goal_id)
        if status is None:
            return None
        state = GOAL_STATUS_NAMES.get(int(status.status), str(status.status))
        ended = state in ("SUCCEEDED", "CANCELED", "ABORTED")
        return GoalAnswer(self._handle_of_listed(goal_id, status), "answer_lost", len(attempts),
                          f"goal {short}: its answer from {self.server} was lost, but the server lists it as "
                          f"{state}: accepted and {'ended' if ended else 'running'}; following it")

    def _handle_of_listed(self, goal_id: Any, status: Any) -> Any:
        """A ClientGoalHandle for an accepted goal whose answer was lost (its id and acceptance stamp from
        the status). The one use of rclpy internals here (rclpy 7.1, rclpy/action/client.py): handles are
        only made by ``ActionClient.execute`` from an answer, with ``ClientGoalHandle(action_client, goal_id,
        goal_response)``; ``get_result_async`` and ``cancel_goal_async`` need only the client and the id.
        Not registered in the client's ``_goal_handles`` (which the status updates): a late answer to an
        attempt would then raise "Two goals were accepted with the same ID" in its executor; so this handle's
        ``status`` stays UNKNOWN (read ``listed(goal_id)`` or the result instead). The unanswered attempts'
        futures stay with the client: a late answer completes one that nobody reads."""
        from rclpy.action.client import ClientGoalHandle

        response = self.action_type.Impl.SendGoalService.Response(accepted=True, stamp=status.goal_info.stamp)
        return ClientGoalHandle(self.client, goal_id, response)


def make_fast_executor(context: Any = None) -> rclpy.executors.Executor:
    """rclpy's C++ EventsExecutor (rclpy.experimental, in Jazzy's rclpy 7.1.x) when available, else
    a SingleThreadedExecutor. The events executor dispatches callbacks from C++ (no per-wake-up wait set
    rebuilt in Python): it cuts the per-callback overhead (CPU and fk_node latency)."""
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:  # pragma: no cover - older rclpy
        return rclpy.executors.SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def rotation_to_quaternion(rotation: Any) -> tuple[float, float, float, float]:
    """3x3 rotation matrix -> unit quaternion (x, y, z, w) with w >= 0, geometry_msgs order.

    Shepperd's method (the largest of w, x, y, z is recovered first, so it is stable for every rotation);
    plain floats: ~10x faster than scipy's Rotation for one matrix, for per-message conversions.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(rotation, dtype=float)[:3, :3].tolist()
    return quaternion_of_rows(m00, m01, m02, m10, m11, m12, m20, m21, m22)


def quaternion_of_rows(m00: float, m01: float, m02: float, m10: float, m11: float, m12: float, m20: float,
                       m21: float, m22: float) -> tuple[float, float, float, float]:
    """``rotation_to_quaternion`` of the rotation matrix given row by row in Python floats (x, y, z, w)."""
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        w, x, y, z = 0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        w, x, y, z = (m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        w, x, y, z = (m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        w, x, y, z = (m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        norm = -norm
    return x / norm, y / norm, z / norm, w / norm


def set_realtime_priority(priority: int, *, all_threads: bool = True) -> str:
    """SCHED_FIFO ``priority`` (1..99) for the calling thread (``all_threads=False``: the executor's thread
    when called from a node's constructor) or for every thread of this process that exists now (the
    executor's and the DDS receive threads); threads created later inherit the caller's policy.
    0: leave scheduling alone.

    Returns what happened, for a log line; a refusal (no CAP_SYS_NICE / rtprio limit) is reported, not
    raised, so the node runs on with normal scheduling.
    """
    if priority <= 0:
        return "normal scheduling"
    tids = [0]
    if all_threads:
        try:
            tids = [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            tids = [0]
    try:
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        return f"normal scheduling (SCHED_FIFO {priority} refused: {exc})"
    where = f"{len(tids)} threads" if all_threads else "the executor thread"
    return f"SCHED_FIFO priority {priority} on {where}"


def apply_realtime_priority(node: Node, parameter: str, priority: int, *, all_threads: bool = True) -> str:
    """set_realtime_priority with the node's log line: info when granted, a warning naming the
    parameter when refused. Returns the description (for /diagnostics)."""
    scheduling = set_realtime_priority(priority, all_threads=all_threads)
    if "refused" in scheduling:
        node.get_logger().warning(f"{parameter} {priority}: {scheduling}")
    elif priority > 0:
        node.get_logger().info(scheduling)
    return scheduling


def safe_shutdown(context: Any = None) -> None:
    """rclpy.try_shutdown that tolerates the race with rclpy's own SIGINT handler.

    try_shutdown checks ``ok()`` and then shuts down; a signal arriving in between has already shut the
    context down and the second shutdown raises RCLError ("rcl_shutdown already called"): harmless.
    """
    try:
        rclpy.try_shutdown(context=context)
    except RuntimeError:
        if rclpy.ok(context=context):
            raise
