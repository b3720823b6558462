"""recorder_node: raw (CDR) subscriptions to every cbha topic, written to a rosbag2 MCAP bag (v8).

Command line (also what ``cbha record`` runs in-process)::

    recorder_node --ros-args -p bag_path:=bags/run1 [-p topics:="['/cbha/setpoint']"]
        [-p params_file:=config/cbha.yaml] [-p compression:=zstd] [-p chunk_size_bytes:=262144]
        [-p max_chunk_age_s:=0.5] [--params-file FILE ...] [-p geometry.mount_pitch_rad:=...]

Subscriptions are created at start with a reliable, keep-last-1000 profile (``RECORDER_QOS``); when a
publisher on a topic offers best effort (the visualisation topics), the subscription is re-created
best effort, as rosbag2 adapts its request to the offers. The publishers' offered QoS profiles are
recorded in the bag. Log time = receive time (system clock, the DDS reception timestamp), as ``ros2 bag
record`` does.

CPU: no executor callback per message. The recording subscriptions are hidden from the executor
(``RecorderNode.subscriptions``); a timer takes everything queued in them every ``DRAIN_PERIOD_S`` and
writes it in receive order. One wake-up per 50 ms instead of one per message (~1,300 messages/s in a
`cbha run`), well inside the keep-last-1000 queues (5 s at 200 Hz).

SIGINT / SIGTERM: stops subscribing, drains what DDS already delivered, closes the bag (summary,
metadata.yaml) and logs the count of messages per topic. SIGKILL: everything up to the last flushed
chunk (at most ``max_chunk_age_s`` old) is on disk; ``cbha bag repair BAG`` makes it a complete bag.
"""

from __future__ import annotations

import importlib
import json
import sys
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import rclpy
import rclpy.executors
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from tf2_msgs.msg import TFMessage

from cbha_kinematics import config, names
from cbha_kinematics.bag.writer import BagWriter
from cbha_kinematics.cdr import tf_child_frame_ids
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.names import RECORDED_TYPES
from cbha_kinematics.nodes.common import (
    accept_parameter_changes,
    clock_subscription,
    declare_parameters,
    geometry_parameter_specs,
    guard_clock,
    node_parameters,
    recorder_qos,
    sim_time_enabled,
    stop_on_signals,
    topic_publishers,
)

NODE_NAME = names.RECORDER_NODE
DISCOVERY_PERIOD_S = 0.1
DRAIN_PERIOD_S = 0.05
# Under use_sim_time, what arrives before the first /clock is held (``_record``), up to this many payload
# bytes: with nothing publishing /clock the hold would otherwise grow without bound. ~5 minutes of the
# suite's streams (bags/reference: 211 kB/s of payload); beyond it the oldest go, counted and logged.
MAX_HELD_BYTES = 64 * 2**20

PARAMETERS = node_parameters(NODE_NAME)  # schema/recorder_node.yaml (all read at start)


def message_class(msgtype: str) -> Any:
    """'pkg/msg/Name' -> the generated Python class."""
    try:
        pkg, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ValueError, ImportError, AttributeError) as exc:
        raise ValueError(f"cannot import message type {msgtype!r}: {exc}") from exc


def _rb_time(duration: Any) -> QosTime:
    ns = int(duration.nanoseconds)
    return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)


def to_rosbags_qos(profile: QoSProfile) -> Qos:
    """rclpy QoSProfile (as discovered for a publisher) -> rosbags Qos (what rosbag2 stores)."""

    def enum(cls: Any, value: Any, default: Any) -> Any:
        try:
            return cls(int(value))
        except ValueError:
            return default

    return Qos(
        enum(QosHistory, profile.history, QosHistory.UNKNOWN),
        int(profile.depth),
        enum(QosReliability, profile.reliability, QosReliability.UNKNOWN),
        enum(QosDurability, profile.durability, QosDurability.UNKNOWN),
        _rb_time(profile.deadline),
        _rb_time(profile.lifespan),
        enum(QosLiveliness, profile.liveliness, QosLiveliness.UNKNOWN),
        _rb_time(profile.liveliness_lease_duration),
        bool(profile.avoid_ros_namespace_conventions),
    )


def run_custom_data(node: Node, params_file: str, run_name: str) -> dict[str, str]:
    """custom_data stored in the bag: the run's geometry (JSON), the params file text, the run name.

    The geometry is resolved as every node resolves it: the ``geometry.*`` parameters from the command
    line (``--params-file``, ``-p``) win; the ones not given come from ``params_file`` (default
    config/cbha.yaml). The recorder declares them too, so ``cbha run``'s parameter files reach it.
    """
    path = Path(params_file) if params_file else config.default_config_path()
    from_file = config.subtree(config.load_parameters(NODE_NAME, path), "geometry")
    declared = declare_parameters(
        node, geometry_parameter_specs(ManipulatorGeometry.from_parameters(from_file))
    )
    geometry = {**from_file, **{k.removeprefix("geometry."): v for k, v in declared.items()}}
    ManipulatorGeometry.from_parameters(geometry)  # ValueError naming a bad value, before recording
    return {
        "cbha.run_name": run_name,
        "cbha.params_file": str(path),
        "cbha.geometry": json.dumps(geometry, sort_keys=True),
        "cbha.parameters_yaml": path.read_text(),
    }


class RecorderNode(Node):
    """Raw subscriptions -> BagWriter. One thread: callbacks and timers never run concurrently."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **{"namespace": names.DEFAULT_NAMESPACE, **kwargs})
        p = declare_parameters(self, PARAMETERS)  # a wrong type: ValueError naming it (exit 2)
        accept_parameter_changes(self, PARAMETERS)
        bag_path = str(p["bag_path"])
        topics = list(p["topics"])
        compression = str(p["compression"])
        chunk_size = int(p["chunk_size_bytes"])
        max_age = float(p["max_chunk_age_s"])
        params_file = str(p["params_file"])
        if not bag_path:
            bag_path = f"bags/run_{time.strftime('%Y%m%d_%H%M%S')}"
        namespace = self.get_namespace()
        suite = [self.suite_name(t) for t in topics]
        unknown = [t for t, name in zip(topics, suite, strict=True) if name not in RECORDED_TYPES]
        if unknown:
            raise ValueError(f"parameter topics: unknown topic(s) {unknown}; known: {sorted(RECORDED_TYPES)}")
        # This arm's topics: the suite's names in the recorder's namespace (bags of two arms never mix).
        full = {names.in_namespace(name, namespace): name for name in suite}
        topics = list(full)
        self.bag_path = Path(bag_path)
        self.writer = BagWriter(
            self.bag_path,
            compression=compression,
            chunk_size_bytes=chunk_size,
            max_chunk_age_s=max_age,
            custom_data={**run_custom_data(self, params_file, self.bag_path.name),
                         "cbha.namespace": namespace},
        ).open()
        self._types = {t: RECORDED_TYPES[full[t]] for t in topics}
        self._hardware_id = names.hardware_id(namespace)
        self._frame_prefix = names.frame_prefix(namespace)
        self._subs: dict[str, Any] = {}
        self._reliable: dict[str, bool] = {}
        self._latched: dict[str, bool] = {}
        self._offers: dict[str, dict[bytes, Qos]] = {t: {} for t in topics}
        self._conns: dict[str, Any] = {}
        self._held: deque[tuple[int, str, bytes]] = deque()  # taken before the first /clock (sim time)
        self._held_bytes = 0
        self.held_dropped = 0  # held messages dropped beyond MAX_HELD_BYTES (no /clock came)
        self._last_payload: dict[str, bytes] = {}  # the newest message taken per topic
        self._redelivered: dict[str, bytes] = {}  # skipped once: a latched re-subscription repeats it
        self.last_message_time = time.monotonic()
        for topic in topics:
            self._subscribe(topic, reliable=True)
        self.sim_time = sim_time_enabled(self)
        guard_clock(self)
        # Under use_sim_time drain takes the TimeSource's /clock too, before the recorded messages (the node
        # clock then holds the newest /clock, as after the executor had run its callback): the
        # SingleThreadedExecutor woke for every /clock value (200 per simulated second) to run it. Hidden
        # from the executor with its QoS event handlers (``waitables``): rmw_fastrtps notifies those with
        # every message, so a hidden subscription whose handlers stayed kept the wait returning at once
        # (docs/performance.md "Fifth round").
        self._clock_sub = clock_subscription(self) if self.sim_time else None
        # Discovery, draining and chunk flushing run on the steady clock: a held /clock must not stop them.
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = self.create_timer(DISCOVERY_PERIOD_S, self._on_timer, clock=steady)
        self._drain_timer = self.create_timer(DRAIN_PERIOD_S, self.drain, clock=steady)
        self.get_logger().info(f"recording {len(topics)} topics to {self.bag_path}")

    @property
    def subscriptions(self) -> Iterator[Subscription]:
        """The subscriptions an executor serves: all but the recording ones and (use_sim_time) the
        TimeSource's /clock, which ``drain`` takes."""
        hidden = set(getattr(self, "_subs", {}).values())
        hidden.add(getattr(self, "_clock_sub", None))
        return (s for s in super().subscriptions if s not in hidden)

    @property
    def waitables(self) -> Iterator[Any]:
        """The waitables an executor serves: all but the QoS event handlers of the /clock subscription that
        ``drain`` takes (the recording subscriptions have none)."""
        clock = getattr(self, "_clock_sub", None)
        handlers = set(clock.event_handlers) if clock is not None else set()
        return (w for w in super().waitables if w not in handlers)

    def suite_name(self, topic: str) -> str:
        """A ``topics`` entry as the suite's default-namespace name: '/cbha/setpoint', 'setpoint' and
        (in namespace /arm1) '/arm1/setpoint' all name the setpoint topic."""
        own = self.get_namespace().rstrip("/") + "/"
        if topic.startswith(own):
            topic = topic[len(own):]
        return names.in_namespace(topic)

    def _subscribe(self, topic: str, reliable: bool, latched: bool = False) -> None:
        # The new settings first: the drain below may write the topic's first message, whose
        # _update_offers would otherwise subscribe again from inside this call. That nested subscription was
        # then dropped from _subs without being destroyed, so the executor served it, and a latched
        # /tf_static was delivered by both and recorded twice (once in 6 runs of recorder + driver + fk_node).
        self._reliable[topic] = reliable
        self._latched[topic] = latched
        old = self._subs.get(topic)
        if old is not None:
            self.drain()  # what the old subscription holds is taken before it goes
            del self._subs[topic]
            self.destroy_subscription(old)
            if latched and topic in self._last_payload:
                # a transient-local subscription delivers the publisher's kept message again
                self._redelivered[topic] = self._last_payload[topic]
        cls = message_class(self._types[topic])
        # The callback is what an executor would call; none sees these subscriptions (drain takes them).
        # No QoS event handlers either (rclpy's defaults only log incompatible QoS or types; the offers are
        # polled in _update_offers): in rmw_fastrtps an event handler waits on its subscription's listener,
        # which every arriving message notifies, so the executor woke ~500 times a second and rebuilt its
        # Python wait set each time, ~0.28 CPU-s/s at 1,000 messages/s (docs/performance.md).
        self._subs[topic] = self.create_subscription(
            cls, topic, lambda data, t=topic: self._record([(time.time_ns(), t, data)]),
            recorder_qos(reliable, latched), raw=True,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False),
        )

    def drain(self, final: bool = False) -> int:
        """Take every message queued in the recording subscriptions and write them in receive order; the
        count taken.

        Log time is the middleware's reception timestamp (system clock), else the time of the take; under
        use_sim_time the node clock at the take (simulated time, as rosbag2 records with /clock). Under
        use_sim_time, what arrives before the first /clock is held and written with that first clock value
        (log time 0 would depend on what arrived before the clock, so two identical runs would give
        different bags); ``final``: the recording ends, the held messages are written as they are.
        """
        clock = self._clock_sub
        if clock is not None:  # the newest /clock first, through the node's guarded TimeSource callback
            while (taken := clock.handle.take_message(clock.msg_type, clock.raw)) is not None:
                clock.callback(taken[0])
        batch = []
        for topic, sub in self._subs.items():
            while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                data, info = taken
                batch.append((info.get("received_timestamp") or time.time_ns(), topic, data))
        batch.sort(key=lambda item: item[0])
        return self._record(batch, final)

    def _record(self, batch: list[tuple[int, str, bytes]], final: bool = False) -> int:
        """Write taken messages (receive time [ns], topic, payload) by drain's rules; the count taken. Also
        what a subscription callback hands over, should an executor ever call one: the same rules."""
        sim_now = self.get_clock().now().nanoseconds if self.sim_time else 0  # 0 before the first /clock
        kept = []
        for item in batch:
            _, topic, data = item
            if self._redelivered.get(topic) == data:
                del self._redelivered[topic]  # the same message again, from the re-subscription
                continue
            self._last_payload[topic] = data
            kept.append(item)
        if self.sim_time and sim_now == 0 and not final:
            self._hold(kept)
            return len(batch)
        if self._held:
            kept = [*self._held, *kept]
            self._held.clear()
            self._held_bytes = 0
        for t_ns, topic, data in kept:
            self._on_message(topic, data, sim_now if self.sim_time else t_ns)
        return len(batch)

    def _hold(self, items: list[tuple[int, str, bytes]]) -> None:
        """Keep messages taken before the first /clock, at most MAX_HELD_BYTES of payload: the oldest go
        first (counted in ``held_dropped``, an error line every 5 s naming who publishes /clock)."""
        self._held.extend(items)
        self._held_bytes += sum(len(data) for _, _, data in items)
        dropped = 0
        while self._held_bytes > MAX_HELD_BYTES and self._held:
            self._held_bytes -= len(self._held.popleft()[2])
            dropped += 1
        if dropped:
            self.held_dropped += dropped
            self.get_logger().error(
                f"use_sim_time but no /clock yet (publishers: {topic_publishers(self, '/clock')}): held "
                f"{MAX_HELD_BYTES / 2**20:g} MB of messages, the oldest dropped ({self.held_dropped} so far)",
                throttle_duration_sec=5.0)

    def _update_offers(self, topic: str) -> None:
        infos = self.get_publishers_info_by_topic(topic)
        offers = self._offers[topic]
        for info in infos:
            gid = bytes(info.endpoint_gid)
            if gid not in offers and topic not in self._conns:
                # Offers are fixed when the topic's connection is written (first message), as rosbag2
                # does: metadata.yaml and the MCAP channel must list the same profiles (readers match
                # connections on them), so a publisher appearing later is not added.
                offers[gid] = to_rosbags_qos(info.qos_profile)
        best_effort = any(i.qos_profile.reliability != ReliabilityPolicy.RELIABLE for i in infos)
        # Every publisher transient local (/tf_static) and nothing recorded yet: subscribe so too, which
        # delivers what they published before the match (as rosbag2 adapts durability).
        latched = bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                      for i in infos)
        if latched and not self._latched[topic] and topic not in self._conns and not best_effort:
            self._subscribe(topic, reliable=self._reliable[topic], latched=True)
        if best_effort and self._reliable[topic]:
            self.get_logger().info(f"{topic}: a publisher offers best effort; subscribing best effort")
            self._subscribe(topic, reliable=False)

    def _on_timer(self) -> None:
        for topic in self._types:
            self._update_offers(topic)
        self.writer.poll()

    def _on_message(self, topic: str, data: bytes, t_ns: int) -> None:
        if topic == names.DIAGNOSTICS and not self._own_diagnostics(data):
            return
        if topic in (names.TF, names.TF_STATIC) and not self._own_transforms(data):
            return
        conn = self._conns.get(topic)
        if conn is None:
            self._update_offers(topic)
            conn = self.writer.add_topic(topic, self._types[topic], list(self._offers[topic].values()))
            self._conns[topic] = conn
            self._check_type_hash(topic, conn.digest)
        self.writer.write_connection(conn, t_ns, data)
        self.last_message_time = time.monotonic()

    def _own_diagnostics(self, data: bytes) -> bool:
        """/diagnostics is global: keep an array only if a status is this arm's (hardware_id of its
        namespace), so the bag of /arm1 holds nothing of /arm2; undecodable data is kept."""
        try:
            array = deserialize_message(data, DiagnosticArray)
        except Exception:  # record what cannot be judged
            return True
        return not array.status or any(s.hardware_id == self._hardware_id for s in array.status)

    def _own_transforms(self, data: bytes) -> bool:
        """/tf and /tf_static are global: keep a TFMessage only if a child frame is this arm's (its
        namespace's frame prefix, names.frame_prefix, and no deeper one); undecodable data is kept.

        The child frames are read from the CDR bytes (``cdr.tf_child_frame_ids``, ~4 µs; any other encoding
        goes to rclpy's decoder): rclpy's message of every 200 Hz /tf cost ~76 µs (docs/performance.md)."""
        children = tf_child_frame_ids(data)
        if children is None:
            try:
                msg = deserialize_message(data, TFMessage)
            except Exception:  # record what cannot be judged
                return True
            children = [t.child_frame_id for t in msg.transforms]
        prefix = self._frame_prefix
        return not children or any(
            c.startswith(prefix) and "/" not in c[len(prefix):] for c in children)

    def _check_type_hash(self, topic: str, recorded: str) -> None:
        """Warn when a publisher's advertised RIHS01 differs from the definition embedded in the bag
        (e.g. cbha_msgs changed in the source tree but the workspace was not rebuilt)."""
        for info in self.get_publishers_info_by_topic(topic):
            advertised = str(info.topic_type_hash)
            if advertised.startswith("RIHS01_") and advertised != recorded:
                self.get_logger().warning(
                    f"{topic}: publisher {info.node_name} advertises type hash {advertised}, the bag embeds "
                    f"the definition with {recorded}: rebuild the workspace (colcon build) so they agree"
                )

    def finish(self) -> dict[str, int]:
        """Close the bag; topics subscribed but silent are listed with 0 messages."""
        for topic in self._types:
            if topic not in self._conns:
                self.writer.add_topic(topic, self._types[topic], list(self._offers[topic].values()))
        counts = self.writer.close()
        return {t: counts.get(t, 0) for t in self._types}


def spin_until_stopped(
    node: RecorderNode, stop: list[bool], drain_s: float = 0.3, max_drain_s: float = 3.0
) -> None:
    """Spin until stop[0]; then keep draining delivered messages until quiet for drain_s.

    A SingleThreadedExecutor, not the events executor of the other nodes: the recorder destroys and
    re-creates subscriptions inside its timer (best-effort offers), and rclpy 7.1's events executor
    segfaulted when a subscription's QoS event handler went while an event for it was pending (the
    incompatible-QoS event that triggers the re-subscription). With the recording subscriptions hidden
    (drain takes them), its wait set wakes only for the two timers, so the Python wait set costs little.
    """
    executor = rclpy.executors.SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    try:
        while not stop[0] and node.context.ok():
            executor.spin_once(timeout_sec=0.05)
        t_end = time.monotonic() + max_drain_s
        while time.monotonic() < t_end and node.context.ok():
            executor.spin_once(timeout_sec=0.02)
            node.drain(final=True)
            if time.monotonic() - node.last_message_time > drain_s:
                break
    finally:
        executor.remove_node(node)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``recorder_node``; exits 0 after a clean close on SIGINT/SIGTERM."""
    rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    with stop_on_signals() as stop:
        node = None
        try:
            node = RecorderNode()
            spin_until_stopped(node, stop)
            counts = node.finish()
            total = sum(counts.values())
            lines = "\n".join(f"  {t}: {n}" for t, n in counts.items())
            node.get_logger().info(f"bag {node.bag_path} closed: {total} messages\n{lines}")
            print(f"recorded {total} messages to {node.bag_path}", flush=True)
            for topic, n in counts.items():
                print(f"  {topic}: {n}", flush=True)
            return 0
        except (ValueError, FileExistsError, FileNotFoundError) as exc:
            print(f"recorder_node: error: {exc}", file=sys.stderr, flush=True)
            return 2
        finally:
            if node is not None:
                if node.writer.is_open:
                    node.writer.close()
                node.destroy_node()
            rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
