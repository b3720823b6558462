"""`cbha view`: scene building (pure) and the Foxglove WebSocket server seen by a protocol client.

The client is written from the Foxglove WebSocket protocol spec (websockets package): connect with the
subprotocol foxglove.sdk.v1, read the ``advertise`` op, ``subscribe`` to the scene channel and decode the
binary message-data frames (opcode 0x01, uint32 subscription id, uint64 timestamp, payload) while the test
publishes measured lengths over real DDS to the `cbha view` process. The protobuf payload is parsed from
the wire format (SceneUpdate.entities = 2; SceneEntity.frame_id = 2, id = 3, lines = 11).
"""

from __future__ import annotations

import json
import socket
import struct
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
from helpers.ros_env import spawn, stop
from websockets.sync.client import connect

from cbha_kinematics import names
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import backbone_points, tube_points
from cbha_kinematics.nodes.common import STREAM_QOS
from cbha_kinematics.view_scene import UNKNOWN_PRESSURE_COLOR, pressure_color, scene_entities
from cbha_msgs.msg import TubeLengths


def test_pressure_color_scale() -> None:
    assert pressure_color(0.0, 2e5) == (0.0, 0.2, 1.0, 1.0)
    assert pressure_color(2e5, 2e5) == (1.0, 0.2, 0.0, 1.0)
    assert pressure_color(1e5, 2e5)[0] == pytest.approx(0.5)
    assert pressure_color(5e5, 2e5)[0] == 1.0 and pressure_color(-1.0, 2e5)[0] == 0.0  # clipped
    assert pressure_color(float("nan"), 2e5) == UNKNOWN_PRESSURE_COLOR
    assert pressure_color(1e5, 0.0) == UNKNOWN_PRESSURE_COLOR


LENGTHS = [0.100, 0.105, 0.110, 0.112, 0.108, 0.104]  # [m], within the default 0.090..0.125


def test_scene_entities_follow_the_kinematics() -> None:
    g = ManipulatorGeometry()
    backbone, tubes = backbone_points(LENGTHS, g), tube_points(LENGTHS, g)
    pressures = [0.0, 5e4, 1e5, 1.5e5, 2e5, 2.5e5]
    path = [(0.0, 0.0, 0.2), (0.01, 0.0, 0.2), (0.02, 0.0, 0.2)]
    entities = {e["id"]: e for e in scene_entities(backbone, tubes, pressures, 2e5, path, path[:1])}
    assert set(entities) == {"backbone", "tubes", "desired_path"}  # a 1-point trail is no line yet
    assert all(e["frame_id"] == names.WORLD_FRAME for e in entities.values())
    (line,) = entities["backbone"]["lines"]
    assert line["points"][-1] == pytest.approx(tuple(backbone[-1, -1]))  # ends at the kinematic tip
    assert len(line["points"]) == backbone.shape[0] * backbone.shape[1]
    tube_lines = entities["tubes"]["lines"]
    assert len(tube_lines) == g.tube_count
    for i, t in enumerate(tube_lines):
        assert np.allclose(t["points"], tubes[i])
        assert t["color"] == pressure_color(pressures[i], 2e5)
    assert tube_lines[0]["color"] != tube_lines[4]["color"]
    assert entities["desired_path"]["lines"][0]["points"] == path
    unknown = scene_entities(backbone, tubes, None, float("nan"))
    assert all(t["color"] == UNKNOWN_PRESSURE_COLOR for t in unknown[1]["lines"])
    with pytest.raises(ValueError, match="3 pressures for 6 tubes"):
        scene_entities(backbone, tubes, [0.0] * 3, 2e5)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _fields(buf: bytes) -> list[tuple[int, bytes | int]]:
    """Protobuf wire format: (field number, bytes for length-delimited / int for varint and fixed)."""
    out, i = [], 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = int.from_bytes(buf[i:i + 8], "little"), i + 8
        elif wire == 5:
            value, i = int.from_bytes(buf[i:i + 4], "little"), i + 4
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i:i + n], i + n
        else:
            raise AssertionError(f"unexpected wire type {wire}")
        out.append((number, value))
    return out


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def scene_rate_hz(port: int, alive: Any, log: Path, count: int = 20) -> float:
    """Connect as a Foxglove client (retrying until the server listens), subscribe to the scene channel,
    check the first SceneUpdate's entities and return the rate of ``count`` scene messages [Hz]."""
    ws = None
    deadline = time.monotonic() + 60.0
    while ws is None:
        try:
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=2)
        except OSError:
            assert alive(), log.read_text()
            assert time.monotonic() < deadline, "cbha view never listened"
            time.sleep(0.2)
    with ws:
        assert ws.subprotocol == "foxglove.sdk.v1"
        channels: dict[str, dict] = {}
        while "/cbha/scene" not in channels:
            msg = ws.recv(timeout=10)
            if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                channels |= {c["topic"]: c for c in json.loads(msg)["channels"]}
        scene = channels["/cbha/scene"]
        assert scene["schemaName"] == "foxglove.SceneUpdate" and scene["encoding"] == "protobuf"
        assert {"/cbha/view/tip_error", "/cbha/view/pressures"} <= set(channels)
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": scene["id"]}]}))
        arrivals: list[float] = []
        deadline = time.monotonic() + 30.0
        while len(arrivals) < count and time.monotonic() < deadline:
            msg = ws.recv(timeout=10)
            if not isinstance(msg, bytes):
                continue
            opcode, sub_id, _stamp_ns = struct.unpack_from("<BIQ", msg)
            assert (opcode, sub_id) == (0x01, 7)
            entities = [dict((n, v) for n, v in _fields(e) if n in (2, 3))
                        | {"lines": sum(1 for n, _ in _fields(e) if n == 11)}
                        for n, e in _fields(msg[13:]) if n == 2]
            by_id = {e[3].decode(): e for e in entities}
            if not arrivals:  # the first frame may come before the lengths; check its content once
                assert {"backbone", "tubes"} <= set(by_id), by_id
                assert by_id["tubes"]["lines"] == 6 and by_id["backbone"][2] == names.WORLD_FRAME.encode()
            arrivals.append(time.monotonic())
        assert len(arrivals) == count, f"{len(arrivals)} scene messages in 30 s"
        return (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])


def test_view_serves_scene_to_a_foxglove_client(ros_domain: int, tmp_path) -> None:
    port = _free_port()
    proc = spawn([sys.executable, "-m", "cbha_kinematics.cli.main", "view", "--port", str(port)],
                 ros_domain, tmp_path / "view.log")
    stop_publishing = threading.Event()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    node = rclpy.create_node("view_test_probe", context=context)
    pub = node.create_publisher(TubeLengths, names.LENGTH_MEASURED, STREAM_QOS)

    def publish() -> None:
        while not stop_publishing.wait(0.02):  # 50 Hz, as the driver
            pub.publish(TubeLengths(lengths=LENGTHS))

    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    try:
        rate_hz = scene_rate_hz(port, lambda: proc.poll() is None, tmp_path / "view.log")
        print(f"scene messages at {rate_hz:.1f} Hz")
        assert rate_hz >= 5.0
    finally:
        stop_publishing.set()
        publisher.join()
        node.destroy_node()
        rclpy.shutdown(context=context)
        assert stop(proc) == 0, (tmp_path / "view.log").read_text()


def test_cbha_run_view_serves_a_live_sim_time_run_and_then_its_replay(ros_domain: int, tmp_path) -> None:
    """`cbha run --sim-time --view`: the view comes up with the suite and serves scenes while the run goes
    on; then `cbha view` + `cbha replay --clock` of the run's bag serve the same scenes from the bag."""
    port = _free_port()
    run = spawn([sys.executable, "-m", "cbha_kinematics.cli.main", "run", "--sim-time", "--view",
                 "--view-port", str(port), "--name", "viewrun", "--bags-dir", str(tmp_path / "bags"),
                 "--log-dir", str(tmp_path / "logs"), "--realtime-factor", "1", "--approach", "1",
                 "--duration", "6", "--settle", "0.5"], ros_domain, tmp_path / "run.log")
    try:
        live_hz = scene_rate_hz(port, lambda: run.poll() is None, tmp_path / "run.log")
        assert run.wait(timeout=300) == 0, (tmp_path / "run.log").read_text()
    finally:
        stop(run)
    out = (tmp_path / "run.log").read_text()
    assert "view: open ws://127.0.0.1:" in out and "view ok" in out, out  # stopped cleanly with the suite
    port = _free_port()
    view = spawn([sys.executable, "-m", "cbha_kinematics.cli.main", "view", "--port", str(port)],
                 ros_domain, tmp_path / "view.log")
    replay = spawn([sys.executable, "-m", "cbha_kinematics.cli.main", "replay", "--clock", "--delay", "3",
                    "--wait-for-subscribers", "0", str(tmp_path / "bags" / "viewrun")],
                   ros_domain, tmp_path / "replay.log")
    try:
        replay_hz = scene_rate_hz(port, lambda: view.poll() is None, tmp_path / "view.log")
    finally:
        stop(replay)
        assert stop(view) == 0, (tmp_path / "view.log").read_text()
    print(f"scene messages: live {live_hz:.1f} Hz, replay {replay_hz:.1f} Hz")
    assert live_hz >= 5.0 and replay_hz >= 5.0
