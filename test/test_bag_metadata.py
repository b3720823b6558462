"""metadata.yaml and the MCAP file are in the format Jazzy's rosbag2 reads (metadata version 8).

The field list and types below are transcribed from rosbag2 (Jazzy) rosbag2_storage/yaml.hpp
(``convert<BagMetadata>::decode``: fields required from version 3/5/6/7/8) and qos.cpp
(``convert<Rosbag2QoS>::decode``: for version <= 8 the policies are read with ``as<int>()``).
The MCAP side follows the MCAP ros2 profile: header profile 'ros2', schema encoding 'ros2msg',
channel encoding 'cdr', channel metadata 'offered_qos_profiles' (and, as Jazzy's plugin writes,
'topic_type_hash').
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
import yaml

from cbha_kinematics.bag.repair import repair_bag
from cbha_kinematics.bag.synthetic import synthetic_run, write_bag
from cbha_kinematics.bag.writer import BagWriter, qos_profile

RIHS01 = re.compile(r"^RIHS01_[0-9a-f]{64}$")
TIME_KEYS = {"sec", "nsec"}
QOS_INT_KEYS = ("history", "depth", "reliability", "durability", "liveliness")


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_jazzy_v8(bag: Path) -> dict[str, Any]:
    """Assert metadata.yaml decodes as Jazzy's rosbag2 decodes a v8 file; return the info mapping."""
    doc = yaml.safe_load((bag / "metadata.yaml").read_text())
    info = doc["rosbag2_bagfile_information"]
    assert info["version"] == 8
    assert info["storage_identifier"] == "mcap"
    assert _is_int(info["duration"]["nanoseconds"]) and info["duration"]["nanoseconds"] >= 0
    assert _is_int(info["starting_time"]["nanoseconds_since_epoch"])
    assert _is_int(info["message_count"])
    assert isinstance(info["relative_file_paths"], list)
    for rel in info["relative_file_paths"]:
        assert (bag / rel).is_file(), rel
    assert isinstance(info["compression_format"], str) and isinstance(info["compression_mode"], str)
    assert info["compression_mode"] == ""  # chunk compression is storage-internal in MCAP; never per message
    total = 0
    for f in info["files"]:  # v >= 5
        assert isinstance(f["path"], str) and (bag / f["path"]).is_file()
        assert _is_int(f["starting_time"]["nanoseconds_since_epoch"])
        assert _is_int(f["duration"]["nanoseconds"])
        total += f["message_count"]
    assert total == info["message_count"]
    custom = info["custom_data"]  # v >= 6: a string->string map (null decodes as an empty map)
    assert custom is None or all(isinstance(k, str) and isinstance(v, str) for k, v in custom.items())
    assert isinstance(info["ros_distro"], str)  # v >= 8
    topic_sum = 0
    for t in info["topics_with_message_count"]:
        md = t["topic_metadata"]
        assert isinstance(md["name"], str) and md["name"].startswith("/")
        assert re.match(r"^[a-z_0-9]+/msg/[A-Za-z0-9]+$", md["type"]), md["type"]
        assert md["serialization_format"] == "cdr"
        assert isinstance(md["offered_qos_profiles"], str)  # v4..v8: a YAML *string*
        assert RIHS01.match(md["type_description_hash"]), md["type_description_hash"]  # v >= 7
        assert _is_int(t["message_count"])
        topic_sum += t["message_count"]
        qos_list = yaml.safe_load(md["offered_qos_profiles"]) or []
        assert isinstance(qos_list, list)
        for q in qos_list:
            for key in QOS_INT_KEYS:
                assert _is_int(q[key]), (md["name"], key, q[key])
            for key in ("deadline", "lifespan", "liveliness_lease_duration"):
                assert set(q[key]) == TIME_KEYS and all(_is_int(v) for v in q[key].values())
            assert isinstance(q["avoid_ros_namespace_conventions"], bool)
    assert topic_sum == info["message_count"]
    return info


@pytest.fixture(scope="module")
def suite_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[tuple[str, str, int, bytes]]]:
    items = list(synthetic_run(2.0))
    path = tmp_path_factory.mktemp("meta") / "run"
    write_bag(path, items, custom_data={"cbha.run_name": "run", "cbha.geometry": "{}"})
    return path, items


def test_metadata_yaml_has_every_field_jazzy_reads_for_v8(suite_bag) -> None:
    path, items = suite_bag
    info = check_jazzy_v8(path)
    assert info["message_count"] == len(items)
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    want: dict[str, int] = {}
    for topic, *_ in items:
        want[topic] = want.get(topic, 0) + 1
    assert counts == want
    times = [t for _, _, t, _ in items]
    assert info["starting_time"]["nanoseconds_since_epoch"] == min(times)
    assert info["duration"]["nanoseconds"] == max(times) - min(times)
    assert info["custom_data"] == {"cbha.run_name": "run", "cbha.geometry": "{}"}


def test_offered_qos_is_stored_as_rosbag2_v8_integers(tmp_path: Path) -> None:
    offers = [qos_profile(reliable=False, depth=5, transient_local=True), qos_profile(depth=1000)]
    with BagWriter(tmp_path / "q") as w:
        w.add_topic("/cbha/tube_lengths/measured", "cbha_msgs/msg/TubeLengths", offers)
    info = check_jazzy_v8(tmp_path / "q")
    q = yaml.safe_load(info["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"])
    # rmw enums: history KEEP_LAST=1; reliability RELIABLE=1, BEST_EFFORT=2; durability TRANSIENT_LOCAL=1,
    # VOLATILE=2; liveliness AUTOMATIC=1; unset durations = RMW_DURATION_INFINITE (2**63-1 ns).
    assert [(p["history"], p["depth"], p["reliability"], p["durability"], p["liveliness"]) for p in q] == [
        (1, 5, 2, 1, 1),
        (1, 1000, 1, 2, 1),
    ]
    assert q[0]["deadline"] == {"sec": (2**63 - 1) // 10**9, "nsec": (2**63 - 1) % 10**9}


def test_mcap_follows_the_ros2_profile_and_embeds_dependencies(suite_bag) -> None:
    from mcap.reader import make_reader

    path, _ = suite_bag
    info = check_jazzy_v8(path)
    qos_by_topic = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
        for t in info["topics_with_message_count"]
    }
    hash_by_topic = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
        for t in info["topics_with_message_count"]
    }
    with open(path / info["relative_file_paths"][0], "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.message_count == info["message_count"]
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "cdr"
            assert schema.encoding == "ros2msg"
            assert channel.metadata["offered_qos_profiles"] == qos_by_topic[channel.topic]
            assert channel.metadata["topic_type_hash"] == hash_by_topic[channel.topic]  # as Jazzy writes
            if schema.name.startswith("cbha_msgs/"):
                assert b"MSG: std_msgs/Header" in schema.data  # dependencies embedded
        assert all(ci.compression in ("zstd", "") for ci in summary.chunk_indexes)
        assert summary.chunk_indexes and all(ci.message_index_offsets for ci in summary.chunk_indexes)


def test_a_repaired_bag_is_also_valid_jazzy_v8(suite_bag, tmp_path: Path) -> None:
    import shutil

    src, items = suite_bag
    bag = tmp_path / "run"
    shutil.copytree(src, bag)
    (bag / "metadata.yaml").unlink()
    mcap = bag / "run.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.7)])
    (bag / "cbha_custom_data.yaml").write_text(yaml.safe_dump({"cbha.run_name": "run"}))
    report = repair_bag(bag, backup=False)
    info = check_jazzy_v8(bag)
    assert 0 < info["message_count"] == report.messages_recovered < len(items)
    assert info["custom_data"] == {"cbha.run_name": "run"}
    assert not list(bag.glob("*.orig"))
