"""recorder_node and replay over real DDS, as separate OS processes, at the suite's rates.

A publisher process publishes every cbha topic at its real rate (TOPIC_TYPES, SUITE_RATES; reliable
streams, best-effort visualisation topics as the suite's nodes offer them); message i of a topic carries
i in its header stamp (markers: marker id), so gaps, duplicates and reordering are visible.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from helpers.ros_env import child_env, spawn

from cbha_kinematics.bag.errors import BagError
from cbha_kinematics.bag.reader import bag_info, iter_messages
from cbha_kinematics.bag.repair import repair_bag
from cbha_kinematics.names import BACKBONE_MARKERS, DIAGNOSTICS, TIP_POSE_STAMPED, TOPIC_TYPES

pytestmark = pytest.mark.ros

BEST_EFFORT = (BACKBONE_MARKERS, TIP_POSE_STAMPED)

PUBLISHER = textwrap.dedent(
    """
    import json, sys, time
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from cbha_kinematics.names import TOPIC_TYPES
    from cbha_kinematics.nodes.recorder_node import message_class
    from cbha_kinematics.bag.synthetic import SUITE_RATES
    duration, wait_for = float(sys.argv[1]), sys.argv[2].split(",")
    best_effort = {"/cbha/backbone_markers", "/cbha/tip_pose_stamped"}
    rclpy.init()
    node = rclpy.create_node("bag_test_publisher")
    pubs = {}
    for topic, typ in TOPIC_TYPES.items():
        rel = ReliabilityPolicy.BEST_EFFORT if topic in best_effort else ReliabilityPolicy.RELIABLE
        qos = QoSProfile(depth=10, reliability=rel)
        pubs[topic] = (node.create_publisher(message_class(typ), topic, qos), message_class(typ))
    deadline = time.monotonic() + 20
    while any(pubs[t][0].get_subscription_count() == 0 for t in wait_for):
        if time.monotonic() > deadline:
            sys.exit("no recorder subscription")
        time.sleep(0.02)
    time.sleep(1.0)  # the recorder can match a new publisher later than the publisher matches it
    events = sorted((i / SUITE_RATES[t], t, i)
                    for t in TOPIC_TYPES for i in range(int(duration * SUITE_RATES[t])))
    counts = dict.fromkeys(TOPIC_TYPES, 0)
    print("started", flush=True)
    t0 = time.monotonic()
    for due, topic, i in events:
        now = time.monotonic() - t0
        if due > now:
            time.sleep(due - now)
        pub, cls = pubs[topic]
        msg = cls()
        if hasattr(msg, "header"):
            msg.header.stamp.sec = i
        else:
            from visualization_msgs.msg import Marker
            marker = Marker()
            marker.id = i
            msg.markers = [marker]
        pub.publish(msg)
        counts[topic] += 1
    # A second /diagnostics publisher joining late (as nodes do): its messages carry stamps 1000 + i.
    late = node.create_publisher(message_class(TOPIC_TYPES["/diagnostics"]), "/diagnostics", 10)
    while "/diagnostics" in wait_for and late.get_subscription_count() == 0:
        time.sleep(0.02)
    time.sleep(0.5)
    for i in range(3 if "/diagnostics" in wait_for else 0):
        msg = message_class(TOPIC_TYPES["/diagnostics"])()
        msg.header.stamp.sec = 1000 + i
        late.publish(msg)
        counts["/diagnostics"] += 1
    time.sleep(0.3)
    hashes = {t: str(node.get_publishers_info_by_topic(t)[0].topic_type_hash) for t in TOPIC_TYPES}
    print(json.dumps(hashes), flush=True)
    print(json.dumps(counts), flush=True)
    """
)


def _publish(tmp: Path, domain: int, duration_s: float, wait_for: list[str]) -> subprocess.Popen:
    script = tmp / "publisher.py"
    script.write_text(PUBLISHER)
    return subprocess.Popen(
        [sys.executable, str(script), str(duration_s), ",".join(wait_for)],
        env=child_env(domain),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _published(proc: subprocess.Popen, hashes: dict[str, str] | None = None) -> dict[str, int]:
    """Messages published per topic; ``hashes`` receives the type hashes the publishers advertise."""
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    lines = out.strip().splitlines()
    if hashes is not None:
        hashes.update(json.loads(lines[-2]))
    return json.loads(lines[-1])


def _recorder(bag: Path, domain: int, log: Path, *extra: str) -> subprocess.Popen:
    return spawn(["recorder_node", "--ros-args", "-p", f"bag_path:={bag}", *extra], domain, log)


def _sequence(bag: Path, topic: str) -> list[int]:
    out = []
    for _, _, _, msg in iter_messages(bag, [topic]):
        out.append(msg.markers[0].id if topic == BACKBONE_MARKERS else msg.header.stamp.sec)
    return out


def _expected(topic: str, n: int) -> list[int]:
    """Message numbers published on a topic: 0..n-1, for /diagnostics the late publisher's 1000..1002."""
    return [*range(n - 3), 1000, 1001, 1002] if topic == DIAGNOSTICS else list(range(n))


def test_recorder_loses_nothing_at_suite_rates_and_closes_on_sigint(tmp_path: Path, ros_domain: int) -> None:
    bag = tmp_path / "run"
    log = tmp_path / "recorder.log"
    rec = _recorder(bag, ros_domain, log)
    advertised: dict[str, str] = {}
    published = _published(_publish(tmp_path, ros_domain, 2.5, list(TOPIC_TYPES)), advertised)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(20) == 0, log.read_text()
    info = bag_info(bag)
    assert info.counts() == published  # every message published was recorded
    assert sum(published.values()) > 3000
    for topic, n in published.items():
        assert _sequence(bag, topic) == _expected(topic, n), topic  # no gap, duplicate or reordering
    text = log.read_text()
    assert f"recorded {sum(published.values())} messages to {bag}" in text
    for topic, n in published.items():
        assert f"  {topic}: {n}\n" in text
    # The publishers' offered QoS are in the bag: best effort for the visualisation topics.
    import yaml

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    for t in meta["topics_with_message_count"]:
        offers = yaml.safe_load(t["topic_metadata"]["offered_qos_profiles"])
        assert offers, t["topic_metadata"]["name"]
        want = 2 if t["topic_metadata"]["name"] in BEST_EFFORT else 1
        assert [o["reliability"] for o in offers] == [want]
    assert "cbha.geometry" in meta["custom_data"]
    # The embedded definitions are those of the running types: RIHS01 = what rosidl's typesupport advertises.
    recorded_hashes = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
        for t in meta["topics_with_message_count"]
    }
    assert recorded_hashes == advertised


def test_cbha_record_with_topics_stops_on_sigterm(tmp_path: Path, ros_domain: int) -> None:
    bag = tmp_path / "two"
    topics = ["/cbha/setpoint", "/cbha/tube_lengths/measured"]
    log = tmp_path / "record.log"
    rec = spawn(["cbha", "record", str(bag), "--topics", *topics, "--compression", "none"], ros_domain, log)
    published = _published(_publish(tmp_path, ros_domain, 1.5, topics))
    rec.send_signal(signal.SIGTERM)
    assert rec.wait(20) == 0, log.read_text()
    assert bag_info(bag).counts() == {t: published[t] for t in topics}


def test_sigkill_leaves_a_bag_that_repair_makes_complete(tmp_path: Path, ros_domain: int) -> None:
    # Killed while idle for > 2 x max_chunk_age: every message is already in a flushed chunk.
    bag = tmp_path / "killed_idle"
    rec = _recorder(bag, ros_domain, tmp_path / "r1.log", "-p", "geometry.mount_pitch_rad:=0.3")
    published = _published(_publish(tmp_path, ros_domain, 1.5, list(TOPIC_TYPES)))
    time.sleep(1.5)
    rec.send_signal(signal.SIGKILL)
    rec.wait(10)
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(BagError, match="cbha bag repair"):
        bag_info(bag)
    report = repair_bag(bag)
    assert not report.was_complete
    assert bag_info(bag).counts() == {t: n for t, n in published.items() if n}  # (no stream end here)
    # The run's geometry (command line over params file) survives in the side-car file.
    geometry = json.loads(bag_info(bag).custom_data["cbha.geometry"])
    assert geometry["mount_pitch_rad"] == 0.3 and geometry["tube_length_max_m"] == 0.125

    # Killed mid-stream: what was flushed is recovered, as a gap-free prefix of every topic.
    bag = tmp_path / "killed_busy"
    rec = _recorder(bag, ros_domain, tmp_path / "r2.log")
    pub = _publish(tmp_path, ros_domain, 3.0, list(TOPIC_TYPES))
    assert pub.stdout.readline().strip() == "started"
    time.sleep(1.5)
    mcap = bag / "killed_busy.mcap"
    deadline = time.monotonic() + 20  # a starved recorder (load) may not have flushed its first chunk yet
    while mcap.stat().st_size < 1000 and time.monotonic() < deadline:
        time.sleep(0.1)
    rec.send_signal(signal.SIGKILL)
    rec.wait(10)
    published = _published(pub)
    report = repair_bag(bag)
    counts = bag_info(bag).counts()
    assert 0 < sum(counts.values()) < sum(published.values())
    for topic, n in counts.items():
        assert _sequence(bag, topic) == list(range(n)), topic


def test_replay_republishes_every_message_in_order(tmp_path: Path, ros_domain: int) -> None:
    from cbha_kinematics.bag.synthetic import synthetic_run, write_bag

    src = tmp_path / "src"
    items = list(synthetic_run(2.5))
    write_bag(src, items)
    out = tmp_path / "replayed"
    log = tmp_path / "rec.log"
    rec = _recorder(out, ros_domain, log)
    deadline = time.monotonic() + 20
    while "recording 10 topics" not in log.read_text() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(2.0)  # a young DDS participant matches new endpoints slowly (seen here: up to ~0.5 s late)
    # A publisher sees the recorder's subscription before the recorder has matched the publisher (DDS
    # endpoint discovery is asymmetric; on a loaded machine the gap can reach a second or more), so replay
    # waits for subscribers and then lets discovery settle.
    play = subprocess.run(
        ["cbha", "replay", str(src), "--wait-for-subscribers", "20", "--delay", "1.0"],
        env=child_env(ros_domain),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert play.returncode == 0, play.stderr
    assert f"replayed {len(items)} messages" in play.stdout
    time.sleep(0.5)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(20) == 0, log.read_text()
    from rosbags.highlevel import AnyReader

    with AnyReader([out]) as r:
        got: dict[str, list[bytes]] = {}
        for conn, _, raw in r.messages():
            got.setdefault(conn.topic, []).append(bytes(raw))
    want: dict[str, list[bytes]] = {}
    for topic, _, _, data in items:
        want.setdefault(topic, []).append(data)
    # Per topic: the same bytes in the same order, with nothing missing once the topic's subscription had
    # matched (a volatile subscriber that matches late misses only the beginning; on a loaded machine that
    # can be the first second or more), and most of the bag overall.
    assert set(got) <= set(want) and {t for t, v in want.items() if len(v) >= 20} <= set(got)
    for topic, data in got.items():
        tail = want[topic][len(want[topic]) - len(data) :]
        # DDS pads a serialized payload to a multiple of 4 bytes: compare up to the original length.
        assert [d[: len(w)] for d, w in zip(data, tail, strict=True)] == tail, topic
        assert all(len(d) - len(w) in (0, 1, 2, 3) for d, w in zip(data, tail, strict=True)), topic
    assert sum(map(len, got.values())) >= 0.5 * len(items)


def test_what_waits_for_the_first_clock_is_bounded_newest_kept(tmp_path: Path, ros_domain: int,
                                                               monkeypatch: pytest.MonkeyPatch) -> None:
    """use_sim_time and no /clock: the messages held for the first clock stay within MAX_HELD_BYTES, the
    oldest go first and are counted; at the first clock value the held ones are written, stamped with it,
    before the new."""
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.time import Time

    from cbha_kinematics.names import LENGTH_SETPOINT
    from cbha_kinematics.nodes import recorder_node

    monkeypatch.setattr(recorder_node, "MAX_HELD_BYTES", 1000)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    node = recorder_node.RecorderNode(context=context, parameter_overrides=[
        Parameter("use_sim_time", value=True), Parameter("bag_path", value=str(tmp_path / "bag"))])
    written: list[tuple[str, bytes, int]] = []
    monkeypatch.setattr(node, "_on_message", lambda topic, data, t_ns: written.append((topic, data, t_ns)))
    try:
        payloads = [i.to_bytes(2, "little") * 50 for i in range(25)]  # 100 bytes each, 2500 in all
        for i, data in enumerate(payloads):
            node._record([(i, LENGTH_SETPOINT, data)])
        assert node.held_dropped == 15 and written == []
        assert [d for _, _, d in node._held] == payloads[15:]  # the newest 1000 bytes
        node.get_clock().set_ros_time_override(Time(seconds=5))  # the first /clock value
        node._record([(99, LENGTH_SETPOINT, b"after")])
        assert [(d, t) for _, d, t in written] == [(d, 5_000_000_000) for d in [*payloads[15:], b"after"]]
        assert not node._held
    finally:
        node.writer.close()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
