"""The MCAP file under BagWriter (bag/mcap_file.ChunkedMcapWriter): the mcap library's bytes, flat memory.

Two truths independent of our code:
- the file is byte for byte what the mcap library's own ``Writer`` (the reference implementation, with the
  options BagWriter used before) writes for the same calls: chunks closed by size and by flush(), schemas
  and channels registered between messages, metadata, zstd and no compression, memoryview payloads;
- the Python heap a writer holds (tracemalloc) does not grow with the number of chunks written, where the
  mcap ``Writer`` measured the same way grows by ~1 kB per chunk (its ChunkIndex objects): the recorder
  closes a chunk every 0.5 s, so that was +3.5 MB in a 30-minute soak. Measured per chunk, not over wall
  time: the bound holds however fast the machine is.
"""

from __future__ import annotations

import io
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from cbha_kinematics.bag.mcap_file import ChunkedMcapWriter
from cbha_kinematics.bag.reader import bag_info, check_bag
from cbha_kinematics.bag.writer import BagWriter, qos_profile

T0 = 1_765_000_000 * 1_000_000_000


def scripted_calls(w: Any) -> None:
    """A recording's calls in a mixed order: schemas/channels between messages, size- and flush-closed
    chunks, a channel whose first message comes chunks later, out-of-order log times, metadata."""
    w.start(profile="ros2", library="test")
    s1 = w.register_schema("pkg/msg/A", "ros2msg", b"float64 x\n")
    c1 = w.register_channel("/a", "cdr", s1, {"offered_qos_profiles": "", "topic_type_hash": "RIHS01_aa"})
    c2 = w.register_channel("/b", "cdr", s1, {})
    for i in range(400):
        payload = bytes([i % 251]) * (20 + i % 97)
        w.add_message(c1 if i % 3 else c2, T0 + i * 1_000_000 - (5_000_000 if i % 17 == 0 else 0),
                      memoryview(payload) if i % 2 else payload, T0 + i, sequence=i % 5)
        if i == 150:
            w.flush()
        if i == 200:
            s2 = w.register_schema("pkg/msg/B", "ros2idl", b"module x {};")
            c3 = w.register_channel("/c", "cdr", s2, {"k": "v"})
        if i > 200 and i % 7 == 0:
            w.add_message(c3, T0 + i * 1_000_000 + 1, b"\x00\x01\x00\x00", T0)
    w.flush()
    w.flush()  # nothing open: no empty chunk
    w.register_channel("/silent", "cdr", s1, {})  # no message follows: it stays in the summary only
    w.add_metadata("rosbag2", {"serialized_metadata": "version: 8\n"})
    w.finish()


@pytest.mark.parametrize("compression", ["zstd", "none"])
@pytest.mark.parametrize("chunk_size", [1024, 4096, 1 << 20])
def test_the_file_is_byte_for_byte_what_the_mcap_library_writes(tmp_path, compression, chunk_size):
    ours, theirs = io.BytesIO(), io.BytesIO()
    scripted_calls(ChunkedMcapWriter(ours, chunk_size=chunk_size, index_dir=tmp_path,
                                     compression="zstd" if compression == "zstd" else ""))
    kind = CompressionType.ZSTD if compression == "zstd" else CompressionType.NONE
    scripted_calls(Writer(theirs, chunk_size=chunk_size, enable_crcs=True, compression=kind))
    assert len(ours.getvalue()) > 10_000
    assert ours.getvalue() == theirs.getvalue()
    summary = make_reader(io.BytesIO(ours.getvalue())).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.chunk_count == len(summary.chunk_indexes) > (2 if chunk_size < 1 << 20 else 1)


def test_an_empty_recording_is_what_the_mcap_library_writes(tmp_path):
    ours, theirs = io.BytesIO(), io.BytesIO()
    for w in (ChunkedMcapWriter(ours, chunk_size=1024, index_dir=tmp_path), Writer(theirs, chunk_size=1024)):
        w.start(profile="ros2", library="test")
        w.register_channel("/a", "cdr", w.register_schema("pkg/msg/A", "ros2msg", b""), {})
        w.add_metadata("rosbag2", {"serialized_metadata": ""})
        w.finish()
    assert ours.getvalue() == theirs.getvalue()


def test_the_chunk_index_file_leaves_nothing_in_the_bag_directory(tmp_path):
    bag = tmp_path / "run"
    w = BagWriter(bag, chunk_size_bytes=1024).open()
    t = w.add_topic("/cbha/tube_lengths/measured", "cbha_msgs/msg/TubeLengths", [qos_profile()])
    files_open = sorted(p.name for p in bag.iterdir())
    for i in range(200):
        w.write_connection(t, T0 + i * 5_000_000, b"\x00\x01\x00\x00" + bytes(52))
    assert sorted(p.name for p in bag.iterdir()) == files_open  # the temporary file has no name
    w.close()
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run.mcap"]


def heap_per_chunk(write_chunk: Callable[[], None], warmup: int, chunks: int) -> float:
    """Python heap [B] a writer gains per chunk between chunk ``warmup`` and chunk ``warmup + chunks``."""
    for _ in range(warmup):
        write_chunk()
    before = tracemalloc.get_traced_memory()[0]
    for _ in range(chunks):
        write_chunk()
    return (tracemalloc.get_traced_memory()[0] - before) / chunks


def suite_like_chunks(add: Callable[[int, int, bytes], None], flush: Callable[[], None],
                      channels: list[int]) -> Callable[[], None]:
    """Each call writes one chunk: two messages on each of the suite's channels, then flush() (the
    recorder's 0.5 s chunk close). What an index costs per chunk depends on the channels in it."""
    clock = [T0]
    payload = bytes(96)

    def write_chunk() -> None:
        for _ in range(2):
            for c in channels:
                clock[0] += 500_000
                add(c, clock[0], payload)
        flush()

    return write_chunk


def test_a_recording_holds_no_memory_per_chunk_where_the_mcap_writer_grows(tmp_path: Path):
    """12 channels, 500 chunks after 100 of warm-up: the mcap Writer gains > 500 B per chunk (its
    ChunkIndex objects; so the measurement sees such growth), BagWriter < 16 B (nothing per chunk)."""
    topics = [f"/cbha/t{i}" for i in range(12)]
    tracemalloc.start()
    try:
        sink = (tmp_path / "mcap_writer.mcap").open("wb")
        reference = Writer(sink, chunk_size=256 * 1024, enable_crcs=True)
        reference.start(profile="ros2", library="test")
        schema = reference.register_schema("cbha_msgs/msg/TubeLengths", "ros2msg", b"")
        ids = [reference.register_channel(t, "cdr", schema, {}) for t in topics]
        grows = heap_per_chunk(suite_like_chunks(
            lambda c, t, d: reference.add_message(c, t, d, t), reference.flush, ids), 100, 500)
        reference.finish()
        sink.close()

        w = BagWriter(tmp_path / "bag", max_chunk_age_s=1e9).open()  # chunks closed by flush() here
        conns = {t: w.add_topic(t, "cbha_msgs/msg/TubeLengths", [qos_profile()]) for t in topics}
        by_id = {c.id: c for c in conns.values()}
        flat = heap_per_chunk(suite_like_chunks(
            lambda c, t, d: w.write_connection(by_id[c], t, d), w.flush, list(by_id)), 100, 500)
        w.close()
    finally:
        tracemalloc.stop()
    assert grows > 500, f"mcap Writer: {grows:.0f} B per chunk (the measurement must see its growth)"
    assert flat < 16, f"BagWriter holds {flat:.0f} B more per chunk written"
    # and the bag is whole: 600 chunks, every message indexed and readable
    assert bag_info(tmp_path / "bag").message_count == 600 * 24
    assert check_bag(tmp_path / "bag") == {t: (1200, 1200) for t in topics}
