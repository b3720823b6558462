"""Bag tools never print a traceback: every damaged or wrong input is a BagError naming the file.

The reproduced findings first (an .mcap cut to 8 bytes, 20 bit flips near the end, an .mcap that is a
directory, a non-UTF-8 metadata.yaml, one flipped bit costing a whole chunk), then a seeded fuzz run of
> 1000 corruptions (truncations, bit flips, zeroed and random blocks, bad metadata.yaml, wrong file kinds)
against every entry point of the bag tools: info, check, validate, repair, replay's reader and trim.
Truth: the only exception allowed is BagError, and its message names the bag or a file inside it.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml

from cbha_kinematics import names
from cbha_kinematics.bag.errors import BagError
from cbha_kinematics.bag.reader import bag_info, check_bag, open_bag
from cbha_kinematics.bag.repair import repair_bag
from cbha_kinematics.bag.synthetic import synthetic_run
from cbha_kinematics.bag.trim import trim_bag
from cbha_kinematics.bag.validate import validate_bag
from cbha_kinematics.bag.writer import BagWriter, qos_profile

# Two topics (what validation needs): rosbags parses every topic's QoS YAML on open, the fuzz's main cost.
SMALL_RATES = {names.LENGTH_MEASURED: 100.0, names.SETPOINT: 50.0}
CORRUPTIONS = 1040
READERS = ("info", "check", "validate", "replay_reader", "trim")  # one of them per corruption, in turn


def _write_bag(path: Path, duration_s: float, chunk_size: int, rates: dict[str, float] | None = None) -> None:
    """A bag whose chunks close by size only (no wall-clock age): the same bytes on every run."""
    custom = {"cbha.run_name": path.name}
    with BagWriter(path, chunk_size_bytes=chunk_size, max_chunk_age_s=1e9, custom_data=custom) as w:
        conns = {}
        for topic, msgtype, t_ns, data in synthetic_run(duration_s, rates=rates):
            if topic not in conns:
                conns[topic] = w.add_topic(topic, msgtype, [qos_profile()])
            w.write_connection(conns[topic], t_ns, data)


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """75 messages in ~10 chunks: small enough for a thousand corruptions, big enough to have structure."""
    path = tmp_path_factory.mktemp("fuzz") / "run"
    _write_bag(path, 0.5, 1024, SMALL_RATES)
    return path


def _replay_reader(bag: Path) -> int:
    """What bag_player does before publishing: open, list connections, read every message."""
    with open_bag(bag) as reader:
        return sum(1 for _ in reader.messages(connections=list(reader.connections)))


def _entry_points(out_dir: Path) -> dict[str, Callable[[Path], object]]:
    return {
        "info": bag_info,
        "check": check_bag,
        "validate": validate_bag,
        "replay_reader": _replay_reader,
        "trim": lambda bag: trim_bag(bag, out_dir / f"trim_{bag.parent.name}_{bag.name}", start_s=0.1),
        "repair": repair_bag,  # last: it rewrites the bag
    }


def _expect_bag_error_or_success(
    bag: Path, out_dir: Path, label: str, only: tuple[str, ...] | None = None
) -> dict[str, str]:
    """Run the entry points (all, or ``only``): name -> 'ok' or the BagError text. Anything else fails."""
    results = {}
    for name, call in _entry_points(out_dir).items():
        if only is not None and name not in only:
            continue
        try:
            call(bag)
            results[name] = "ok"
        except BagError as exc:
            text = str(exc)
            assert str(bag) in text or str(bag.parent) in text, (label, name, text)
            assert "\n" not in text and len(text) < 2000, (label, name, text)
            results[name] = text
        except Exception as exc:
            pytest.fail(f"{label}: {name} raised {type(exc).__name__}: {exc}")
    return results


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["cbha", *args], capture_output=True, text=True, timeout=60)


def _assert_cli_names_the_problem(bag: Path, *commands: tuple[str, ...]) -> None:
    for cmd in commands:
        proc = _cli(*cmd, str(bag))
        assert proc.returncode == 2, (cmd, proc.stdout, proc.stderr)
        assert "Traceback" not in proc.stderr and str(bag) in proc.stderr, (cmd, proc.stderr)


COMMANDS = (("bag", "info"), ("bag", "info", "--check"), ("validate",), ("bag", "repair"))


# --- the reproduced findings ------------------------------------------------------------------------
def test_an_mcap_cut_to_8_bytes_is_a_bag_error_not_a_type_error(small_bag: Path, tmp_path: Path) -> None:
    bag = _copy(small_bag, tmp_path / "run")
    mcap = bag / "run.mcap"
    mcap.write_bytes(mcap.read_bytes()[:8])
    results = _expect_bag_error_or_success(bag, tmp_path, "cut to 8 bytes")
    assert "truncated" in results["info"] and "no readable chunk" in results["repair"]
    _assert_cli_names_the_problem(bag, ("bag", "info"), ("validate",))
    proc = subprocess.run(["bag_player", str(bag)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.startswith(f"bag_player: error: {bag / 'run.mcap'}: MCAP file is truncated")


def test_twenty_bit_flips_near_the_end_are_a_bag_error_not_a_memory_error(
    small_bag: Path, tmp_path: Path
) -> None:
    rng = np.random.default_rng(20)
    errors = 0
    for trial in range(10):
        bag = _copy(small_bag, tmp_path / f"run{trial}")
        mcap = bag / "run.mcap"
        data = bytearray(mcap.read_bytes())
        for i in rng.integers(len(data) - 400, len(data), 20):
            data[i] ^= 1 << int(rng.integers(8))
        mcap.write_bytes(bytes(data))
        if trial == 0:
            _assert_cli_names_the_problem(_copy(bag, tmp_path / "cli"), ("validate",), ("bag", "info"))
        results = _expect_bag_error_or_success(bag, tmp_path, f"20 flips near the end, trial {trial}")
        errors += results["info"] != "ok"
        assert results["repair"] == "ok"  # the data section is intact: repair rebuilds the summary
    assert errors >= 5


def test_an_mcap_that_is_a_directory_is_named(small_bag: Path, tmp_path: Path) -> None:
    bag = _copy(small_bag, tmp_path / "run")
    (bag / "run.mcap").unlink()
    (bag / "run.mcap").mkdir()
    results = _expect_bag_error_or_success(bag, tmp_path, ".mcap is a directory")
    assert all(r != "ok" for r in results.values())
    assert "run.mcap: is not a file" in results["repair"] and "is not a file" in results["info"]
    _assert_cli_names_the_problem(bag, *COMMANDS)


def test_a_non_utf8_metadata_yaml_names_the_file(small_bag: Path, tmp_path: Path) -> None:
    bag = _copy(small_bag, tmp_path / "run")
    meta = bag / "metadata.yaml"
    meta.write_bytes(meta.read_bytes().replace(b"rosbags", b"ros\xff\xfebags"))
    results = _expect_bag_error_or_success(bag, tmp_path, "non-UTF-8 metadata.yaml")
    assert f"{bag}: metadata.yaml is not UTF-8 text" in results["info"]
    assert results["repair"] == "ok"  # repair rebuilds metadata.yaml from the MCAP file
    assert bag_info(bag).message_count > 0
    meta.write_bytes(b"\xff\xfe\x00garbage")
    _assert_cli_names_the_problem(bag, ("bag", "info"), ("validate",))


def test_repair_keeps_the_intact_records_of_a_bit_flipped_chunk(tmp_path: Path) -> None:
    """Ten single-bit flips in a 4 s suite-rate bag: every chunk no flip touched is kept whole, a damaged
    chunk gives what still decodes. The old repair lost 56 % of the messages to 10 flips (a chunk per flip).
    Truth: the original bag's messages (topic, log time, bytes), chunk by chunk."""
    src = tmp_path / "src"
    _write_bag(src, 4.0, 256 * 1024)
    original = _messages(src)
    spans, per_chunk = _chunks(src / "src.mcap")
    rng = np.random.default_rng(10)
    fractions, old_fractions = [], []
    for trial in range(5):
        bag = _copy(src, tmp_path / f"flip{trial}")
        mcap = bag / "src.mcap"
        data = bytearray(mcap.read_bytes())
        hit: set[int] = set()
        for i in rng.integers(spans[0][0], spans[-1][1], 10):
            data[i] ^= 1 << int(rng.integers(8))
            hit |= {k for k, (a, b) in enumerate(spans) if a <= i < b}
        mcap.write_bytes(bytes(data))
        report = repair_bag(bag)
        got = _messages(bag)
        assert len(got) == report.messages_recovered
        untouched = set().union(*(m for k, m in enumerate(per_chunk) if k not in hit))
        assert untouched <= got, trial  # every chunk no flip touched: whole, byte for byte
        # A flip inside a payload of a chunk that still decompresses stays (no checksum per record): a few
        # messages of that chunk come back altered; they are counted as unverified.
        altered = len(got - original)
        assert altered <= 0.03 * len(original) and report.unverified_messages >= altered, trial
        fractions.append(len(got & original) / len(original))
        old_fractions.append(len(untouched) / len(original))  # what dropping every damaged chunk keeps
    print(
        f"intact fraction recovered after 10 flips: {np.round(fractions, 3)}; chunk-dropping repair:"
        f" {np.round(old_fractions, 3)}"
    )
    assert np.mean(fractions) > np.mean(old_fractions) + 0.2 and np.mean(fractions) > 0.6


def _chunks(mcap: Path) -> tuple[list[tuple[int, int]], list[set[tuple[str, int, bytes]]]]:
    """(start, end) byte span and messages (topic, log time, bytes) of every chunk, in file order."""
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    with open(mcap, "rb") as f:
        summary = make_reader(f).get_summary()
        f.seek(0)
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    topics = {cid: ch.topic for cid, ch in summary.channels.items()}
    spans = sorted(
        (c.chunk_start_offset, c.chunk_start_offset + c.chunk_length) for c in summary.chunk_indexes
    )
    messages = [
        {
            (topics[m.channel_id], m.log_time, bytes(m.data))
            for m in breakup_chunk(c)
            if isinstance(m, Message)
        }
        for c in chunks
    ]
    return spans, messages


def _messages(bag: Path) -> set[tuple[str, int, bytes]]:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as r:
        return {(c.topic, t, bytes(raw)) for c, t, raw in r.messages()}


# --- the fuzz run -----------------------------------------------------------------------------------
def _corrupt(rng: np.random.Generator, k: int, data: bytes, meta: bytes) -> tuple[str, bytes, bytes | None]:
    """One corruption of (mcap bytes, metadata.yaml bytes): (label, new mcap, new metadata or None=gone)."""
    d = bytearray(data)
    n = len(d)
    kind = k % 8
    if kind == 0:  # truncation, the short ones included
        cut = int([0, 1, 8, 9, 16, 40, n - 1, n - 8][k // 8 % 8]) if k % 3 == 0 else int(rng.integers(0, n))
        return f"truncated to {cut}", bytes(d[:cut]), meta
    if kind == 1:  # a few bit flips anywhere
        for i in rng.integers(0, n, int(rng.integers(1, 11))):
            d[i] ^= 1 << int(rng.integers(8))
        return "bit flips", bytes(d), meta
    if kind == 2:  # 20 bit flips near the end (summary, footer)
        for i in rng.integers(max(0, n - 600), n, 20):
            d[i] ^= 1 << int(rng.integers(8))
        return "20 flips near the end", bytes(d), meta
    if kind == 3:  # a zeroed block
        a = int(rng.integers(0, n))
        end = min(n, a + int(rng.integers(1, 2048)))
        d[a:end] = bytes(end - a)
        return f"zeroed block at {a}", bytes(d), meta
    if kind == 4:  # random bytes over a block, and a cut (a killed recorder on a bad disk)
        a = int(rng.integers(0, n))
        block = rng.integers(0, 256, int(rng.integers(1, 512)), dtype=np.uint8).tobytes()
        d[a : a + len(block)] = block
        return f"random block at {a}", bytes(d[: int(rng.integers(a, n + 1))]), None
    if kind == 5:  # bad metadata.yaml text
        bad = [
            b"\xff\xfe\x00\x01",
            b"rosbag2_bagfile_information: [unclosed\n",
            b"- a list\n",
            b"rosbag2_bagfile_information: 5\n",
            b"rosbag2_bagfile_information:\n  relative_file_paths: 7\n",
            b"rosbag2_bagfile_information:\n  relative_file_paths: [run.mcap]\n  custom_data: [1]\n",
            b"",
            meta.replace(b"version: 8", b"version: abc"),
            meta.replace(b"message_count:", b"message_count: [x]\n  old_count:", 1),
            meta.replace(b"topics_with_message_count:", b"topics_with_message_count: 3\n  x:", 1),
            meta.replace(b"offered_qos_profiles", b"offered_qos_profilez"),
            meta.replace(b"nanoseconds", b"nanosecondz", 1),
            meta[: int(rng.integers(0, len(meta)))],
        ]
        return "bad metadata.yaml", data, bad[k // 8 % len(bad)]
    if kind == 6:  # metadata.yaml with random flips
        m = bytearray(meta)
        for i in rng.integers(0, len(m), int(rng.integers(1, 6))):
            m[i] ^= 1 << int(rng.integers(8))
        return "metadata.yaml bit flips", data, bytes(m)
    # kind 7: both damaged, or the mcap missing from metadata's point of view
    for i in rng.integers(0, n, 3):
        d[i] = int(rng.integers(0, 256))
    return "bytes replaced", bytes(d), meta if k % 16 else None


def test_fuzz_every_bag_tool_raises_only_bag_errors(small_bag: Path, tmp_path: Path) -> None:
    """1040 seeded corruptions; each goes to repair and to one of the readers in turn (each reader sees
    208): a reader opens the bag through rosbags, which parses every topic's QoS YAML (~30-100 ms here)."""
    rng = np.random.default_rng(11)
    data = (small_bag / "run.mcap").read_bytes()
    meta = (small_bag / "metadata.yaml").read_bytes()
    outcomes: dict[str, int] = {}
    for k in range(CORRUPTIONS):
        label, new_data, new_meta = _corrupt(rng, k, data, meta)
        bag = tmp_path / f"c{k}"
        bag.mkdir()
        (bag / "run.mcap").write_bytes(new_data)
        if new_meta is not None:
            (bag / "metadata.yaml").write_bytes(new_meta)
        only = (READERS[k % len(READERS)], "repair")
        results = _expect_bag_error_or_success(bag, tmp_path, f"corruption {k} ({label})", only)
        for name, r in results.items():
            key = f"{name}:{'ok' if r == 'ok' else 'error'}"
            outcomes[key] = outcomes.get(key, 0) + 1
        shutil.rmtree(bag)
    # Both outcomes occur for the readers (the fuzz hits harmless bytes too), and repair recovers most.
    assert outcomes.get("info:error", 0) > 50 and outcomes.get("info:ok", 0) > 20, outcomes
    assert outcomes.get("repair:ok", 0) > CORRUPTIONS // 2, outcomes


@pytest.mark.parametrize(
    "make",
    ["text_file", "empty_mcap", "mcap_file_given", "bag_is_file", "missing", "metadata_is_dir", "no_mcap"],
)
def test_wrong_kinds_of_files_are_named(small_bag: Path, tmp_path: Path, make: str) -> None:
    bag = tmp_path / "run"
    if make == "text_file":
        bag.mkdir()
        (bag / "run.mcap").write_text("hello, I am not a bag\n" * 10)
        (bag / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": {}}))
    elif make == "empty_mcap":
        bag.mkdir()
        (bag / "run.mcap").write_bytes(b"")
    elif make == "mcap_file_given":
        _copy(small_bag, bag)
        data = (bag / "run.mcap").read_bytes()
        (bag / "run.mcap").write_bytes(data[: len(data) // 2])
        bag = bag / "run.mcap"
    elif make == "bag_is_file":
        bag.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    elif make == "missing":
        pass
    elif make == "metadata_is_dir":
        _copy(small_bag, bag)
        (bag / "metadata.yaml").unlink()
        (bag / "metadata.yaml").mkdir()
    elif make == "no_mcap":
        bag.mkdir()
        (bag / "notes.txt").write_text("x")
    results = _expect_bag_error_or_success(bag, tmp_path, make)
    assert results["info"] != "ok"
