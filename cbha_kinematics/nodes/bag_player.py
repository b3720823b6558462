"""bag_player: republish a bag's messages on DDS with their original timing (like ``ros2 bag play``).

Used by ``cbha replay BAG [--rate X] [--topics ...] [--delay S] [--clock]``. Messages are published as the
recorded CDR bytes (no decode/encode), at wall time ``start + (log_time - first_log_time) / rate``.
Publisher QoS = the recorded offers' reliability and durability (as rosbag2 adapts its offer to the
recorded offers), keep-last 1000: DDS discovery is asymmetric (a publisher can see a subscription before
that subscription has matched the publisher); a reliable reader that matches late then fetches what it
missed from the writer's history, which must therefore hold a few seconds of messages. Header stamps
are the recorded ones; with
``--clock`` a /clock topic (rosgraph_msgs/Clock) carries the bag time for nodes run with use_sim_time.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from cbha_kinematics.bag.reader import open_bag
from cbha_kinematics.nodes.bag_player_args import add_replay_arguments, replay_options
from cbha_kinematics.nodes.common import stop_on_signals
from cbha_kinematics.nodes.recorder_node import message_class

CLOCK_PERIOD_S = 0.01


def offered_qos(offers: Sequence[Any]) -> QoSProfile:
    """Publisher QoS from the recorded offered profiles (rosbags Qos records)."""
    reliable, transient = True, False
    if offers:
        reliable = all(getattr(o.reliability, "name", "") != "BEST_EFFORT" for o in offers)
        transient = all(getattr(o.durability, "name", "") == "TRANSIENT_LOCAL" for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1000,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE,
    )


@dataclass
class ReplayResult:
    published: dict[str, int]
    duration_s: float


def replay(
    bag: str | Path,
    *,
    rate: float = 1.0,
    topics: Sequence[str] | None = None,
    delay_s: float = 0.5,
    clock: bool = False,
    wait_for_subscribers_s: float = 0.0,
    stop: list[bool] | None = None,
    node_name: str = "bag_player",
) -> ReplayResult:
    """Publish the bag's messages with their timing; returns messages published per topic."""
    if not rate > 0:
        raise ValueError(f"--rate must be > 0, got {rate}")
    stop = stop if stop is not None else [False]
    with open_bag(bag) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        if topics is not None:
            missing = sorted(set(topics) - {c.topic for c in conns})
            if missing:
                have = sorted({c.topic for c in reader.connections})
                raise ValueError(f"topic(s) {missing} not in bag {bag} (it has: {', '.join(have)})")
        node = Node(node_name)
        try:
            pubs: dict[int, Any] = {}
            by_topic: dict[str, Any] = {}
            for c in conns:
                if c.topic not in by_topic:
                    offers = list(getattr(c.ext, "offered_qos_profiles", []) or [])
                    by_topic[c.topic] = node.create_publisher(
                        message_class(c.msgtype), c.topic, offered_qos(offers)
                    )
                pubs[c.id] = by_topic[c.topic]
            clock_pub = None
            if clock:
                from rosgraph_msgs.msg import Clock

                clock_pub = node.create_publisher(Clock, "/clock", 10)
            counts = {t: 0 for t in by_topic}
            if wait_for_subscribers_s > 0:  # every publisher matched by at least one subscription
                deadline = time.monotonic() + wait_for_subscribers_s
                while any(p.get_subscription_count() == 0 for p in by_topic.values()) and not stop[0]:
                    if time.monotonic() > deadline:
                        lonely = sorted(t for t, p in by_topic.items() if p.get_subscription_count() == 0)
                        raise ValueError(
                            f"no subscriber on {', '.join(lonely)} after {wait_for_subscribers_s} s"
                        )
                    time.sleep(0.02)
            time.sleep(max(0.0, delay_s))  # let subscribers discover the publishers
            wall0 = time.monotonic()
            first = None
            next_clock = 0.0
            for conn, t_ns, raw in reader.messages(connections=conns):
                if stop[0]:
                    break
                if first is None:
                    first = t_ns
                due = wall0 + (t_ns - first) * 1e-9 / rate
                while True:
                    now = time.monotonic()
                    if clock_pub is not None and now >= next_clock:
                        _publish_clock(clock_pub, first + int((now - wall0) * rate * 1e9))
                        next_clock = now + CLOCK_PERIOD_S
                    if now >= due or stop[0]:
                        break
                    time.sleep(min(due - now, CLOCK_PERIOD_S))
                pubs[conn.id].publish(bytes(raw))
                counts[conn.topic] += 1
            duration = time.monotonic() - wall0
            # Reliable publishers: wait (bounded) until every subscriber acknowledged the last messages.
            from rclpy.duration import Duration

            for pub in by_topic.values():
                if pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE:
                    pub.wait_for_all_acked(Duration(seconds=2.0))
            return ReplayResult(counts, duration)
        finally:
            node.destroy_node()


def _publish_clock(pub: Any, t_ns: int) -> None:
    from rosgraph_msgs.msg import Clock

    msg = Clock()
    msg.clock.sec, msg.clock.nanosec = divmod(int(t_ns), 1_000_000_000)
    pub.publish(msg)


def main(argv: Sequence[str] | None = None) -> int:
    """``bag_player BAG [--rate X] [--topics T ...] [--delay S] [--clock] [--wait-for-subscribers S]``
    (same as ``cbha replay``)."""
    import argparse

    parser = argparse.ArgumentParser(prog="bag_player", description=__doc__.splitlines()[0])
    add_replay_arguments(parser)
    args = parser.parse_args(list(argv) if argv is not None else sys.argv[1:])
    try:
        return run(args)
    except (ValueError, FileNotFoundError) as exc:  # BagError and bad options: one line, no traceback
        print(f"bag_player: error: {exc}", file=sys.stderr, flush=True)
        return 2


def run(args: Any) -> int:
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    try:
        with stop_on_signals() as stop:
            result = replay(args.bag, stop=stop, **replay_options(args))
    finally:
        rclpy.try_shutdown()
    total = sum(result.published.values())
    print(f"replayed {total} messages in {result.duration_s:.2f} s{' (interrupted)' if stop[0] else ''}")
    for topic, n in result.published.items():
        print(f"  {topic}: {n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
