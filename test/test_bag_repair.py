"""A bag cut off mid-file is recovered; corrupt or foreign bags give errors naming the problem.

Truth for "what is recoverable": the official mcap library's StreamReader reading the cut file
linearly yields exactly the messages of the chunks that were written completely before it hits the cut.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from cbha_kinematics.bag.errors import BagError
from cbha_kinematics.bag.reader import bag_info, load_run
from cbha_kinematics.bag.repair import repair_bag
from cbha_kinematics.bag.synthetic import synthetic_run, write_bag
from cbha_kinematics.bag.validate import validate_bag
from cbha_kinematics.bag.writer import BagWriter, qos_profile


def _stream_messages(mcap_path: Path) -> list[tuple[int, int, bytes]]:
    """(channel id, log time, data) the mcap StreamReader reads before the file ends or breaks."""
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    out = []
    with open(mcap_path, "rb") as f:
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Message):
                    out.append((rec.channel_id, rec.log_time, bytes(rec.data)))
        except Exception:  # the cut: everything before it has been yielded
            pass
    return out


def _all_messages(bag: Path) -> list[tuple[str, int, bytes]]:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as r:
        return [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]


@pytest.fixture(scope="module")
def small_chunk_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s suite-rate bag in many small chunks (8 KiB), as a long recording would be."""
    path = tmp_path_factory.mktemp("rep") / "run"
    with BagWriter(path, chunk_size_bytes=8192, custom_data={"cbha.run_name": "run"}) as w:
        conns = {}
        for topic, msgtype, t_ns, data in synthetic_run(3.0):
            if topic not in conns:
                conns[topic] = w.add_topic(topic, msgtype, [qos_profile()])
            w.write_connection(conns[topic], t_ns, data)
    return path


def _chunk_ends(mcap: Path) -> list[tuple[int, int]]:
    from mcap.reader import make_reader

    with open(mcap, "rb") as f:
        s = make_reader(f).get_summary()
    return sorted((c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in s.chunk_indexes)


def _cut_copy(src: Path, dst: Path, cut: int) -> Path:
    shutil.copytree(src, dst)
    (dst / "metadata.yaml").unlink()
    mcap = dst / "run.mcap"
    mcap.write_bytes(mcap.read_bytes()[:cut])
    return mcap


@pytest.mark.parametrize("where", ["mid_chunk", "mid_message_index", "after_indexes", "header_only"])
def test_a_bag_cut_off_mid_file_is_recovered_at_least_up_to_the_last_complete_chunk(
    small_chunk_bag: Path, tmp_path: Path, where: str
) -> None:
    chunks = _chunk_ends(small_chunk_bag / "run.mcap")
    assert len(chunks) >= 6
    k = len(chunks) // 2
    start, end = chunks[k]
    cut = {
        "mid_chunk": (start + end) // 2,
        "mid_message_index": end + 20,
        "after_indexes": chunks[k + 1][0],
        "header_only": chunks[0][0] + 5,
    }[where]
    bag = tmp_path / "run"
    mcap = _cut_copy(small_chunk_bag, bag, cut)
    truth = _stream_messages(mcap)

    with pytest.raises(BagError, match=r"metadata.yaml is missing .*cbha bag repair"):
        validate_bag(bag)
    if where == "header_only":
        with pytest.raises(BagError, match="no readable chunk"):
            repair_bag(bag)
        return
    report = repair_bag(bag)
    assert (
        report.backup is not None
        and report.backup.read_bytes() == mcap.with_suffix(".mcap.orig").read_bytes()
    )
    got = _all_messages(bag)
    assert len(got) == report.messages_recovered >= len(truth) > 0
    # Every message of a complete chunk is recovered (a cut chunk may add the part that decompresses) ...
    assert set(d for _, _, d in truth) <= set(d for _, _, d in got)
    # ... and every recovered message is one of the original bag's, with its topic, time and bytes.
    assert set(got) <= set(_all_messages(small_chunk_bag))
    from mcap.reader import make_reader

    with open(mcap, "rb") as f:  # the mcap library's indexed reader: summary, chunk and message indexes
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(got) == sum(1 for _ in reader.iter_messages())
    info = bag_info(bag)
    assert info.message_count == len(got)
    assert info.custom_data == {"cbha.run_name": "run"}  # from the side-car file


def test_a_damaged_chunk_header_field_costs_no_message(small_chunk_bag: Path, tmp_path: Path) -> None:
    """uncompressed_size is not needed to decompress: the CRC-32 proves the records intact."""
    bag = tmp_path / "run"
    shutil.copytree(small_chunk_bag, bag)
    mcap = bag / "run.mcap"
    chunks = _chunk_ends(mcap)
    data = bytearray(mcap.read_bytes())
    start = chunks[2][0]
    data[start + 9 + 16 : start + 9 + 24] = (10**9).to_bytes(8, "little")  # chunk 3's uncompressed_size
    mcap.write_bytes(bytes(data))
    report = repair_bag(bag)
    assert any(f"byte {start}: header says 1000000000 uncompressed bytes" in p for p in report.problems)
    assert report.damaged_chunks == 0
    assert sorted(_all_messages(bag)) == sorted(_all_messages(small_chunk_bag))


def test_repairing_twice_changes_nothing(small_chunk_bag: Path, tmp_path: Path) -> None:
    bag = tmp_path / "run"
    mcap = _cut_copy(small_chunk_bag, bag, int((small_chunk_bag / "run.mcap").stat().st_size * 0.6))
    repair_bag(bag, backup=False)
    first = _all_messages(bag)
    report = repair_bag(bag, backup=False)
    assert report.was_complete and report.problems == []
    assert _all_messages(bag) == first
    assert mcap.is_file()


# --- corrupt and foreign bags: specific errors ------------------------------------------------
def test_random_bytes_are_not_an_mcap(tmp_path: Path) -> None:
    bag = tmp_path / "junk"
    bag.mkdir()
    (bag / "junk.mcap").write_bytes(b"GARBAGE!" * 100)
    with pytest.raises(BagError, match="not an MCAP file"):
        repair_bag(bag)
    (bag / "metadata.yaml").write_text(
        yaml.safe_dump({"rosbag2_bagfile_information": {"relative_file_paths": ["junk.mcap"]}})
    )
    with pytest.raises(BagError, match="not an MCAP file"):
        validate_bag(bag)


def test_directory_without_a_bag(tmp_path: Path) -> None:
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(BagError, match="not a rosbag2 bag directory"):
        bag_info(tmp_path)
    with pytest.raises(BagError, match=r"no \.mcap file .*notes\.txt"):
        repair_bag(tmp_path)
    with pytest.raises(FileNotFoundError, match="bag not found"):
        validate_bag(tmp_path / "nope")


def test_bad_metadata_yaml(small_chunk_bag: Path, tmp_path: Path) -> None:
    bag = tmp_path / "run"
    shutil.copytree(small_chunk_bag, bag)
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(BagError, match=r"metadata\.yaml is not valid YAML"):
        bag_info(bag)
    (bag / "metadata.yaml").write_text("something: else\n")
    with pytest.raises(BagError, match="not rosbag2 metadata"):
        bag_info(bag)
    (bag / "metadata.yaml").write_text(
        yaml.safe_dump({"rosbag2_bagfile_information": {"relative_file_paths": ["other.mcap"]}})
    )
    with pytest.raises(BagError, match=r"lists other\.mcap, which does not exist"):
        bag_info(bag)


def test_truncated_mcap_with_metadata_names_the_repair(small_chunk_bag: Path, tmp_path: Path) -> None:
    bag = tmp_path / "run"
    shutil.copytree(small_chunk_bag, bag)
    mcap = bag / "run.mcap"
    mcap.write_bytes(mcap.read_bytes()[:-100])
    with pytest.raises(BagError, match=r"truncated .*cbha bag repair"):
        load_run(bag)


def _foreign_bag(path: Path, topic: str, msgtype: str) -> None:
    from cbha_kinematics.bag.typestore import jazzy_typestore

    store = jazzy_typestore()
    String = store.types["std_msgs/msg/String"]
    data = bytes(store.serialize_cdr(String(data="hello"), "std_msgs/msg/String"))
    write_bag(path, [(topic, msgtype, 1_000_000_000 + i, data) for i in range(5)])


def test_foreign_bag_without_cbha_topics(tmp_path: Path) -> None:
    _foreign_bag(tmp_path / "chatter", "/chatter", "std_msgs/msg/String")
    with pytest.raises(BagError, match=r"no messages on /cbha/tube_lengths/measured .*'/chatter'"):
        validate_bag(tmp_path / "chatter")


def test_cbha_topic_with_a_foreign_type(tmp_path: Path) -> None:
    _foreign_bag(tmp_path / "wrong", "/cbha/tube_lengths/measured", "std_msgs/msg/String")
    with pytest.raises(BagError, match="has type std_msgs/msg/String, expected cbha_msgs/msg/TubeLengths"):
        validate_bag(tmp_path / "wrong")


def test_cli_reports_the_problem_and_exits_2(tmp_path: Path) -> None:
    bag = tmp_path / "junk"
    bag.mkdir()
    (bag / "junk.mcap").write_bytes(b"\x00" * 64)
    for cmd in (["validate", str(bag)], ["bag", "info", str(bag)], ["bag", "repair", str(bag)]):
        proc = subprocess.run(["cbha", *cmd], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2, (cmd, proc.stdout, proc.stderr)
        assert str(bag) in proc.stderr and (
            "metadata.yaml is missing" in proc.stderr or "not an MCAP" in proc.stderr
        )


@pytest.mark.parametrize("with_crc", [True, False])
def test_flipped_bytes_inside_a_compressed_chunk_are_reported_not_ignored(
    tmp_path: Path, with_crc: bool
) -> None:
    """Our chunks carry a CRC-32: a bit flip is a checksum error. Without one (rosbags' own writer),
    rosbags skips the undecodable chunk silently; validation compares with the index and says so."""
    bag = tmp_path / "run"
    write_bag(bag, synthetic_run(4.0))
    mcap = bag / "run.mcap"
    start, end = _chunk_ends(mcap)[1]
    data = bytearray(mcap.read_bytes())
    crc_at = start + 9 + 24
    assert data[crc_at : crc_at + 4] != b"\0\0\0\0"  # the writer stored a CRC
    if not with_crc:
        data[crc_at : crc_at + 4] = b"\0\0\0\0"  # 0 = "not computed"
    for i in range(start + 200, min(end, start + 600)):
        data[i] ^= 0x5A
    mcap.write_bytes(bytes(data))
    # Without a CRC the garbage either still parses (rosbags then skips the chunk: the counts disagree with
    # the index) or breaks rosbags' record parser on the way (which error depends on the garbage).
    expected = (
        r"read failed, the file is corrupt: ReaderError: Chunk checksum mismatch"
        if with_crc
        else r"(read \d+ of the \d+ messages the index lists .* corrupt .*cbha bag repair)"
        r"|(read failed, the file is corrupt: \w+)"
    )
    with pytest.raises(BagError, match=expected):
        validate_bag(bag)
    report = repair_bag(bag)
    assert any("damaged" in p for p in report.problems)
    if with_crc:
        assert any("CRC-32 mismatch" in p for p in report.problems)
    assert validate_bag(bag).samples > 0


def test_a_chunk_that_does_not_decompress_is_named(tmp_path: Path) -> None:
    bag = tmp_path / "run"
    write_bag(bag, synthetic_run(4.0))
    mcap = bag / "run.mcap"
    start, _ = _chunk_ends(mcap)[1]
    data = bytearray(mcap.read_bytes())
    # Chunk record: opcode+length (9), start/end time, uncompressed size (24), crc (4), "zstd" (8), size (8).
    zstd_at = start + 9 + 24 + 4 + 8 + 8
    assert bytes(data[zstd_at : zstd_at + 4]) == b"\x28\xb5\x2f\xfd"  # the zstd frame magic
    data[zstd_at : zstd_at + 4] = b"JUNK"
    mcap.write_bytes(bytes(data))
    with pytest.raises(BagError, match=r"corrupt"):
        validate_bag(bag)
    report = repair_bag(bag)
    damaged = f"chunk at byte {start} is damaged (zstd data does not decompress"
    assert any(damaged in p for p in report.problems)
    assert validate_bag(bag).samples > 0


def test_bag_check_finds_a_topic_the_index_lists_but_nobody_can_read(
    small_chunk_bag: Path, tmp_path: Path
) -> None:
    """metadata.yaml whose QoS of a topic differs from the MCAP channel's: rosbags cannot match it."""
    from cbha_kinematics.bag.reader import check_bag

    bag = tmp_path / "run"
    shutil.copytree(small_chunk_bag, bag)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    topic = meta["rosbag2_bagfile_information"]["topics_with_message_count"][0]["topic_metadata"]
    topic["offered_qos_profiles"] = topic["offered_qos_profiles"].replace("depth: 10", "depth: 11")
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(BagError, match=rf"{topic['name']}: 0 of \d+ readable; `cbha bag repair"):
        check_bag(bag)
    proc = subprocess.run(
        ["cbha", "bag", "info", str(bag), "--check"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and "0 of" in proc.stderr
    repair_bag(bag, backup=False)
    counts = check_bag(bag)
    assert all(n == r > 0 for n, r in counts.values())


def test_a_sigkill_loses_only_the_chunk_younger_than_max_chunk_age(tmp_path: Path) -> None:
    """The file on disk while recording (what a SIGKILL leaves) holds every message of the chunks closed
    by age: poll() after max_chunk_age_s puts them on disk; what came after the last flush is all that is
    lost."""
    items = list(synthetic_run(0.2))
    bag = tmp_path / "live"
    w = BagWriter(bag, max_chunk_age_s=0.2).open()
    conns = {}
    for topic, msgtype, t_ns, data in items[:100]:
        if topic not in conns:
            conns[topic] = w.add_topic(topic, msgtype, [qos_profile()])
        w.write_connection(conns[topic], t_ns, data)
    time.sleep(0.25)
    w.poll()  # the recorder's idle timer
    for topic, _, t_ns, data in items[100:150]:  # still in the open chunk
        w.write_connection(conns[topic], t_ns, data)
    killed = tmp_path / "killed"
    killed.mkdir()
    shutil.copy(bag / "live.mcap", killed / "killed.mcap")  # the bytes the OS has now
    w.close()
    report = repair_bag(killed)
    got = _all_messages(killed)
    assert report.messages_recovered == len(got) == 100
    assert sorted(d for _, _, d in got) == sorted(d for _, _, _, d in items[:100])
