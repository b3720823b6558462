"""Every message type the suite records survives a bag round trip, read back by three independent readers.

Messages are built with rclpy (the generated classes), serialized with rclpy.serialization exactly as a
raw subscription hands them to the recorder, written with cbha's BagWriter, and read back with
(1) rosbags AnyReader, (2) the mcap library + mcap_ros2 decoder (which only has the schemas embedded in
the file, so it proves the definitions of cbha_msgs and their dependencies are embedded), and
(3) rclpy.serialization.deserialize_message. All three must give the original field values.
"""

from __future__ import annotations

import dataclasses
import json
import random
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]


def _scalar(inner: str, rng: random.Random) -> Any:
    if inner in ("double", "float"):
        return rng.uniform(-100, 100) if inner == "double" else rng.randint(-64, 64) / 4
    if inner == "boolean":
        return bool(rng.getrandbits(1))
    if inner == "string":
        return f"s{rng.randint(0, 999)}"
    if inner in ("octet", "uint8", "byte"):
        return rng.randint(1, 250)
    if inner.startswith("uint"):
        return rng.randint(1, 2**15)
    if inner.startswith("int"):
        return rng.randint(-100, 100) or 1
    raise AssertionError(f"no rule for {inner}")


def _populated(msg: Any, rng: random.Random, depth: int = 0) -> Any:
    """Fill every field of a generated rclpy message with a non-default value (recursively)."""
    import importlib

    for name, type_name in msg.get_fields_and_field_types().items():
        seq = type_name.startswith("sequence<")
        inner = type_name[len("sequence<") : -1] if seq else type_name
        inner = inner.split(",")[0]
        if "/" in inner:
            pkg, cls = inner.split("/")
            make = getattr(importlib.import_module(f"{pkg}.msg"), cls)
            value = (
                [_populated(make(), rng, depth + 1) for _ in range(2)]
                if seq and depth < 3
                else ([] if seq else _populated(make(), rng, depth + 1))
            )
        else:
            value = [_scalar(inner, rng) for _ in range(3)] if seq else _scalar(inner, rng)
            if inner in ("octet", "byte") and not seq:
                value = bytes([value])
            if inner in ("octet", "byte", "uint8") and seq:
                value = bytes(value) if inner != "uint8" else value
        if name == "level" and type_name == "octet":  # diagnostic level: keep it valid
            value = b"\x01"
        setattr(msg, name, value)
    return msg


def plain(x: Any) -> Any:
    """Any reader's message object -> nested dict/list of Python values (no __msgtype__, no numpy)."""
    if hasattr(x, "get_fields_and_field_types"):
        return {f: plain(getattr(x, f)) for f in x.get_fields_and_field_types()}
    if hasattr(x, "__dataclass_fields__"):
        return {
            f.name: plain(getattr(x, f.name))
            for f in dataclasses.fields(x)
            if f.name != "__msgtype__" and not f.name.isupper()
        }  # constants: upper case
    if hasattr(x, "__slots__") and not isinstance(x, bytes | str | int | float | bool):
        return {f: plain(getattr(x, f)) for f in x.__slots__ if not f.startswith("_") and not f.isupper()}
    if isinstance(x, bytes | bytearray):  # rclpy: a scalar byte is b"\x01"; rosbags: 1
        return x[0] if len(x) == 1 else list(x)
    if isinstance(x, np.ndarray):
        return [plain(v) for v in x.tolist()]
    if isinstance(x, list | tuple) or type(x).__name__ == "array":
        return [plain(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


@pytest.fixture(scope="module")
def roundtrip_bag(tmp_path_factory: pytest.TempPathFactory):
    from rclpy.serialization import serialize_message

    from cbha_kinematics.bag.writer import BagWriter, qos_profile
    from cbha_kinematics.names import TOPIC_TYPES
    from cbha_kinematics.nodes.recorder_node import message_class

    types = sorted(
        {*TOPIC_TYPES.values(), *(f"cbha_msgs/msg/{p.stem}" for p in (REPO / "cbha_msgs/msg").glob("*.msg"))}
    )
    rng = random.Random(5)
    originals: dict[str, list[Any]] = {}
    path = tmp_path_factory.mktemp("rt") / "bag"
    with BagWriter(path, compression="zstd") as w:
        for k, msgtype in enumerate(types):
            topic = f"/rt/{msgtype.replace('/msg/', '_').replace('/', '_').lower()}"
            conn = w.add_topic(topic, msgtype, [qos_profile(depth=7)])
            originals[topic] = []
            for i in range(3):
                msg = _populated(message_class(msgtype)(), rng)
                originals[topic].append((msgtype, msg))
                w.write_connection(conn, 1_000_000_000 * (k + 1) + i, serialize_message(msg))
    return path, originals


def test_every_cbha_msgs_type_is_in_the_round_trip(roundtrip_bag) -> None:
    _, originals = roundtrip_bag
    recorded = {t for t, _ in (v[0] for v in originals.values())}
    for p in (REPO / "cbha_msgs/msg").glob("*.msg"):
        assert f"cbha_msgs/msg/{p.stem}" in recorded


def test_rosbags_anyreader_reads_back_identical_values(roundtrip_bag) -> None:
    from rosbags.highlevel import AnyReader

    path, originals = roundtrip_bag
    got: dict[str, list[Any]] = {}
    with AnyReader([path]) as reader:  # no default typestore: types come from the bag's definitions
        for conn, _, raw in reader.messages():
            got.setdefault(conn.topic, []).append(plain(reader.deserialize(raw, conn.msgtype)))
    assert set(got) == set(originals)
    for topic, items in originals.items():
        assert got[topic] == [plain(m) for _, m in items], topic


def test_mcap_ros2_decoder_reads_back_identical_values(roundtrip_bag) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, originals = roundtrip_bag
    got: dict[str, list[Any]] = {}
    with open(next(path.glob("*.mcap")), "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])  # chunk CRC-32s
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes, "summary with chunk indexes expected"
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        for schema, channel, _, decoded in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            got.setdefault(channel.topic, []).append(plain(decoded))
    for topic, items in originals.items():
        assert got[topic] == [plain(m) for _, m in items], topic


def test_rclpy_deserialize_reads_back_identical_values(roundtrip_bag) -> None:
    from rclpy.serialization import deserialize_message
    from rosbags.highlevel import AnyReader

    from cbha_kinematics.nodes.recorder_node import message_class

    path, originals = roundtrip_bag
    with AnyReader([path]) as reader:
        got: dict[str, list[Any]] = {}
        for conn, _, raw in reader.messages():
            got.setdefault(conn.topic, []).append(
                plain(deserialize_message(bytes(raw), message_class(conn.msgtype)))
            )
    for topic, items in originals.items():
        assert got[topic] == [plain(m) for _, m in items], topic


def test_embedded_type_hashes_equal_rosidl_generated_hashes(roundtrip_bag) -> None:
    """RIHS01 hashes in the bag = those rosidl wrote to share/cbha_msgs/msg/*.json at build time."""
    import yaml

    path, _ = roundtrip_bag
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    hashes = {
        t["topic_metadata"]["type"]: t["topic_metadata"]["type_description_hash"]
        for t in meta["topics_with_message_count"]
    }
    share = REPO / "install/cbha_msgs/share/cbha_msgs/msg"
    checked = 0
    for js in share.glob("*.json"):
        doc = json.loads(js.read_text())
        want = {h["type_name"]: h["hash_string"] for h in doc["type_hashes"]}
        name = f"cbha_msgs/msg/{js.stem}"
        assert hashes[name] == want[name]
        checked += 1
    assert checked == len(list((REPO / "cbha_msgs/msg").glob("*.msg")))  # every message type
