"""Repair a rosbag2 MCAP bag whose recorder was killed: rebuild indexes, summary and metadata.yaml.

A recorder killed with SIGKILL leaves ``<bag>/<bag>.mcap`` without summary section and footer and no
``metadata.yaml`` (rosbag2 writes it on close). Every chunk that was written completely is still
readable. ``repair_bag`` scans the file record by record (MCAP spec: https://mcap.dev/spec), keeps the
complete chunks byte for byte, regenerates their message indexes, and appends a fresh summary (schemas,
channels, chunk indexes, statistics, the rosbag2 metadata record) and footer; then it writes a
metadata.yaml (version 8, as Jazzy's rosbag2 reads it) from what the file holds. A record cut off
mid-way (the end of the file) is dropped and reported. Pure: no rclpy.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections import defaultdict
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

import yaml

from cbha_kinematics.bag.writer import CUSTOM_DATA_FILE, METADATA_VERSION

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F


class BagError(ValueError):
    """A bag that cannot be read or repaired; the message names the file and the problem."""


# --- little-endian primitives ---------------------------------------------------------------------
def _u16(b: bytes | memoryview, o: int) -> tuple[int, int]:
    return struct.unpack_from("<H", b, o)[0], o + 2


def _u32(b: bytes | memoryview, o: int) -> tuple[int, int]:
    return struct.unpack_from("<I", b, o)[0], o + 4


def _u64(b: bytes | memoryview, o: int) -> tuple[int, int]:
    return struct.unpack_from("<Q", b, o)[0], o + 8


def _str(b: bytes | memoryview, o: int) -> tuple[str, int]:
    n, o = _u32(b, o)
    if o + n > len(b):
        raise ValueError("string runs past the end of its record")
    return bytes(b[o : o + n]).decode(), o + n


def _map(b: bytes | memoryview, o: int) -> tuple[dict[str, str], int]:
    n, o = _u32(b, o)
    end, out = o + n, {}
    while o < end:
        k, o = _str(b, o)
        v, o = _str(b, o)
        out[k] = v
    return out, end


def _p_str(s: str) -> bytes:
    d = s.encode()
    return struct.pack("<I", len(d)) + d


def _p_map(m: dict[str, str]) -> bytes:
    body = b"".join(_p_str(k) + _p_str(v) for k, v in m.items())
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


@dataclass
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes

    def record(self) -> bytes:
        body = struct.pack("<H", self.id) + _p_str(self.name) + _p_str(self.encoding)
        return _record(OP_SCHEMA, body + struct.pack("<I", len(self.data)) + self.data)


@dataclass
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]

    def record(self) -> bytes:
        body = (
            struct.pack("<HH", self.id, self.schema_id) + _p_str(self.topic) + _p_str(self.message_encoding)
        )
        return _record(OP_CHANNEL, body + _p_map(self.metadata))


def _parse_schema(b: bytes | memoryview) -> Schema:
    sid, o = _u16(b, 0)
    name, o = _str(b, o)
    enc, o = _str(b, o)
    n, o = _u32(b, o)
    return Schema(sid, name, enc, bytes(b[o : o + n]))


def _parse_channel(b: bytes | memoryview) -> Channel:
    cid, o = _u16(b, 0)
    sid, o = _u16(b, o)
    topic, o = _str(b, o)
    enc, o = _str(b, o)
    meta, o = _map(b, o)
    return Channel(cid, sid, topic, enc, meta)


def _zstd():  # the zstd module (Python >= 3.14 stdlib, else backports.zstd)
    try:
        from compression import zstd
    except ImportError:
        from backports import zstd
    return zstd


def decompress(compression: str, data: bytes | memoryview, size: int) -> bytes:
    """Decompress an MCAP chunk's records ('', 'zstd' or 'lz4'); ValueError if the data is corrupt."""
    if compression == "":
        return bytes(data)
    try:
        if compression == "zstd":
            return _zstd().decompress(bytes(data))
        if compression == "lz4":
            import lz4.frame

            return lz4.frame.decompress(bytes(data))
    except Exception as exc:  # zstd.ZstdError, lz4's RuntimeError: corrupt compressed data
        raise ValueError(f"{compression} data does not decompress ({exc})") from exc
    raise ValueError(f"unsupported chunk compression {compression!r}")


def decode_errors() -> tuple[type[BaseException], ...]:
    """Exceptions a reader raises on corrupt chunk data (for callers that turn them into BagError).

    Without a chunk CRC, garbage that still decompresses reaches rosbags' record parser, which then fails
    on whatever the garbage says: a length past the end (EOFError, struct.error), a size too large to seek
    (OverflowError) or to allocate (MemoryError), an unknown id (KeyError, IndexError), bad text
    (UnicodeDecodeError, a ValueError).
    """
    return (_zstd().ZstdError, struct.error, EOFError, OverflowError, MemoryError, KeyError, IndexError,
            ValueError)


@dataclass
class ChunkInfo:
    """A complete chunk kept from the damaged file, and what it holds."""

    raw: bytes  # the whole Chunk record (opcode + length + body), copied verbatim
    start_ns: int
    end_ns: int
    compression: str
    compressed_size: int
    uncompressed_size: int
    index: dict[int, list[tuple[int, int]]]  # channel id -> [(log_time, offset in records)]


@dataclass
class ScanResult:
    """What a linear scan of an MCAP file found."""

    header: bytes = b""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkInfo] = field(default_factory=list)
    loose_messages: list[bytes] = field(default_factory=list)  # Message record bodies outside chunks
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    counts: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    start_ns: int = 2**63 - 1
    end_ns: int = 0
    complete: bool = False  # a DataEnd or Footer record was reached
    problems: list[str] = field(default_factory=list)
    scanned_bytes: int = 0

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


def _message_time(body: bytes | memoryview) -> tuple[int, int]:
    cid = struct.unpack_from("<H", body, 0)[0]
    log_time = struct.unpack_from("<Q", body, 6)[0]
    return cid, log_time


def scan_mcap(path: str | Path) -> ScanResult:
    """Read every complete record of an MCAP file, tolerating a cut-off end. BagError if not MCAP."""
    path = Path(path)
    data = path.read_bytes()
    if len(data) < len(MAGIC) or data[: len(MAGIC)] != MAGIC:
        head = data[:8]
        raise BagError(f"{path}: not an MCAP file (starts with {head!r}, expected {MAGIC!r})")
    res = ScanResult()
    view = memoryview(data)
    o = len(MAGIC)
    while o < len(data):
        if o + 9 > len(data):
            res.problems.append(f"record header cut off at byte {o} of {len(data)}")
            break
        op = data[o]
        (length,) = struct.unpack_from("<Q", data, o + 1)
        body_start, body_end = o + 9, o + 9 + length
        if body_end > len(data):
            res.problems.append(
                f"record (opcode 0x{op:02x}) at byte {o} cut off: needs {length} bytes,"
                f" {len(data) - body_start} left"
            )
            break
        body = view[body_start:body_end]
        try:
            if op == OP_HEADER:
                res.header = bytes(body)
            elif op == OP_SCHEMA:
                s = _parse_schema(body)
                res.schemas.setdefault(s.id, s)
            elif op == OP_CHANNEL:
                c = _parse_channel(body)
                res.channels.setdefault(c.id, c)
            elif op == OP_MESSAGE:
                cid, t = _message_time(body)
                res.loose_messages.append(bytes(body))
                res.counts[cid] += 1
                res.start_ns, res.end_ns = min(res.start_ns, t), max(res.end_ns, t)
            elif op == OP_CHUNK:
                _scan_chunk(res, bytes(view[o:body_end]), body)
            elif op == OP_METADATA:
                name, p = _str(body, 0)
                meta, _ = _map(body, p)
                res.metadata.append((name, meta))
            elif op in (OP_DATA_END, OP_FOOTER):
                res.complete = True
                o = body_end
                break
            elif op not in (
                OP_MESSAGE_INDEX,
                OP_ATTACHMENT,
                OP_ATTACHMENT_INDEX,
                OP_CHUNK_INDEX,
                OP_STATISTICS,
                OP_METADATA_INDEX,
                OP_SUMMARY_OFFSET,
            ):
                res.problems.append(f"unknown record opcode 0x{op:02x} at byte {o}: skipped")
        except (ValueError, struct.error, OSError) as exc:
            res.problems.append(f"record (opcode 0x{op:02x}) at byte {o} is corrupt ({exc}): dropped")
        o = body_end
    res.scanned_bytes = o
    if res.message_count == 0:
        res.start_ns = res.end_ns = 0
    return res


def _scan_chunk(res: ScanResult, raw: bytes, body: bytes | memoryview) -> None:
    start, o = _u64(body, 0)
    end, o = _u64(body, o)
    usize, o = _u64(body, o)
    crc, o = _u32(body, o)
    comp, o = _str(body, o)
    csize, o = _u64(body, o)
    if o + csize > len(body):
        raise ValueError("chunk records run past the chunk")
    records = decompress(comp, body[o : o + csize], usize)
    if len(records) != usize:
        raise ValueError(f"chunk decompresses to {len(records)} bytes, header says {usize}")
    if crc and zlib.crc32(records) != crc:
        raise ValueError(f"chunk CRC-32 mismatch (stored {crc:#010x}, data {zlib.crc32(records):#010x})")
    index: dict[int, list[tuple[int, int]]] = defaultdict(list)
    schemas, channels, counts = {}, {}, defaultdict(int)
    p = 0
    while p < len(records):
        if p + 9 > len(records):
            raise ValueError("record header cut off inside chunk")
        op = records[p]
        (n,) = struct.unpack_from("<Q", records, p + 1)
        if p + 9 + n > len(records):
            raise ValueError("record inside chunk runs past the chunk")
        rbody = memoryview(records)[p + 9 : p + 9 + n]
        if op == OP_SCHEMA:
            s = _parse_schema(rbody)
            schemas[s.id] = s
        elif op == OP_CHANNEL:
            c = _parse_channel(rbody)
            channels[c.id] = c
        elif op == OP_MESSAGE:
            cid, t = _message_time(rbody)
            index[cid].append((t, p))
            counts[cid] += 1
        p += 9 + n
    # The chunk is consistent: commit what it holds.
    for s in schemas.values():
        res.schemas.setdefault(s.id, s)
    for c in channels.values():
        res.channels.setdefault(c.id, c)
    for cid, n in counts.items():
        res.counts[cid] += n
    if counts:
        res.start_ns, res.end_ns = min(res.start_ns, start), max(res.end_ns, end)
    res.chunks.append(ChunkInfo(raw, start, end, comp, csize, usize, dict(index)))


# --- writing the repaired file ------------------------------------------------------------------
def _message_index_records(index: dict[int, list[tuple[int, int]]]) -> list[tuple[int, bytes]]:
    out = []
    for cid in sorted(index):
        entries = sorted(index[cid])
        body = struct.pack("<HI", cid, 16 * len(entries)) + b"".join(
            struct.pack("<QQ", t, off) for t, off in entries
        )
        out.append((cid, _record(OP_MESSAGE_INDEX, body)))
    return out


def _loose_chunk(messages: list[bytes]) -> ChunkInfo:
    bio, index = BytesIO(), defaultdict(list)
    start, end = 2**63 - 1, 0
    for body in messages:
        cid, t = _message_time(body)
        index[cid].append((t, bio.tell()))
        bio.write(_record(OP_MESSAGE, body))
        start, end = min(start, t), max(end, t)
    records = bio.getvalue()
    chunk_body = (
        struct.pack("<QQQI", start, end, len(records), 0) + _p_str("") + struct.pack("<Q", len(records))
    )
    raw = _record(OP_CHUNK, chunk_body + records)
    return ChunkInfo(raw, start, end, "", len(records), len(records), dict(index))


def write_mcap(out: BinaryIO, scan: ScanResult, rosbag2_metadata: str) -> None:
    """A complete MCAP from a scan: data section (kept chunks + fresh indexes), summary, footer."""
    out.write(MAGIC)
    header = scan.header or (_p_str("ros2") + _p_str("cbha bag repair"))
    out.write(_record(OP_HEADER, header))
    chunks = list(scan.chunks)
    if scan.loose_messages:
        chunks.append(_loose_chunk(scan.loose_messages))
    chunk_index_records = []
    for chunk in chunks:
        chunk_start = out.tell()
        out.write(chunk.raw)
        chunk_end = out.tell()
        offsets = []
        for cid, rec in _message_index_records(chunk.index):
            offsets.append((cid, out.tell()))
            out.write(rec)
        mi_len = out.tell() - chunk_end
        offs = b"".join(struct.pack("<HQ", cid, off) for cid, off in offsets)
        body = (
            struct.pack("<QQQQ", chunk.start_ns, chunk.end_ns, chunk_start, chunk_end - chunk_start)
            + struct.pack("<I", len(offs))
            + offs
            + struct.pack("<Q", mi_len)
            + _p_str(chunk.compression)
            + struct.pack("<QQ", chunk.compressed_size, chunk.uncompressed_size)
        )
        chunk_index_records.append(_record(OP_CHUNK_INDEX, body))
    metadata_records = [(n, m) for n, m in scan.metadata if n != "rosbag2"]
    metadata_records.append(("rosbag2", {"serialized_metadata": rosbag2_metadata}))
    metadata_index = []
    for name, meta in metadata_records:
        start = out.tell()
        out.write(_record(OP_METADATA, _p_str(name) + _p_map(meta)))
        metadata_index.append(
            _record(OP_METADATA_INDEX, struct.pack("<QQ", start, out.tell() - start) + _p_str(name))
        )
    out.write(_record(OP_DATA_END, struct.pack("<I", 0)))

    summary_start = out.tell()
    groups: list[tuple[int, int, int]] = []

    def group(op: int, records: list[bytes]) -> None:
        if records:
            s = out.tell()
            for r in records:
                out.write(r)
            groups.append((op, s, out.tell() - s))

    group(OP_SCHEMA, [s.record() for _, s in sorted(scan.schemas.items())])
    group(OP_CHANNEL, [c.record() for _, c in sorted(scan.channels.items())])
    group(OP_CHUNK_INDEX, chunk_index_records)
    group(OP_METADATA_INDEX, metadata_index)
    counts = b"".join(struct.pack("<HQ", cid, n) for cid, n in sorted(scan.counts.items()))
    stats = (
        struct.pack(
            "<QHIIII",
            scan.message_count,
            len(scan.schemas),
            len(scan.channels),
            0,
            len(metadata_records),
            len(chunks),
        )
        + struct.pack("<QQ", scan.start_ns, scan.end_ns)
        + struct.pack("<I", len(counts))
        + counts
    )
    group(OP_STATISTICS, [_record(OP_STATISTICS, stats)])
    summary_offset_start = out.tell()
    for op, s, n in groups:
        out.write(_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, s, n)))
    out.write(_record(OP_FOOTER, struct.pack("<QQI", summary_start, summary_offset_start, 0)))
    out.write(MAGIC)


# --- metadata.yaml ------------------------------------------------------------------------------
def _type_hash(channel: Channel, schema: Schema | None) -> str:
    if "topic_type_hash" in channel.metadata:
        return channel.metadata["topic_type_hash"]
    if schema is None:
        return ""
    from cbha_kinematics.bag.typestore import jazzy_typestore

    store = jazzy_typestore()
    if schema.name in store.fielddefs:
        return store.hash_rihs01(schema.name)
    try:  # a foreign type: hash it from the embedded definition
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        tmp = get_typestore(Stores.ROS2_JAZZY)
        tmp.register(get_types_from_msg(schema.data.decode(), schema.name))
        return tmp.hash_rihs01(schema.name)
    except Exception:
        return ""


def rosbag2_metadata(scan: ScanResult, file_name: str, custom_data: dict[str, str] | None) -> dict:
    """The rosbag2_bagfile_information mapping (v8) describing a scanned MCAP file."""
    duration = max(0, scan.end_ns - scan.start_ns)
    topics = []
    for cid, ch in sorted(scan.channels.items()):
        schema = scan.schemas.get(ch.schema_id)
        topics.append(
            {
                "topic_metadata": {
                    "name": ch.topic,
                    "type": schema.name if schema else "",
                    "serialization_format": ch.message_encoding,
                    "offered_qos_profiles": ch.metadata.get("offered_qos_profiles", ""),
                    "type_description_hash": _type_hash(ch, schema),
                },
                "message_count": int(scan.counts.get(cid, 0)),
            }
        )
    # Chunk compression is storage-internal in MCAP: rosbag2 lists compression_format/mode as ''.
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [file_name],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": scan.start_ns},
        "message_count": scan.message_count,
        "topics_with_message_count": topics,
        "compression_format": "",
        "compression_mode": "",
        "files": [
            {
                "path": file_name,
                "starting_time": {"nanoseconds_since_epoch": scan.start_ns},
                "duration": {"nanoseconds": duration},
                "message_count": scan.message_count,
            }
        ],
        "custom_data": custom_data or None,
        "ros_distro": "rosbags",
    }


@dataclass
class RepairReport:
    """What repair_bag found and did."""

    bag: Path
    mcap_file: Path
    was_complete: bool
    had_metadata: bool
    chunks_kept: int
    messages_recovered: int
    bytes_dropped: int
    message_counts: dict[str, int]
    problems: list[str]
    backup: Path | None

    def summary(self) -> str:
        lines = [
            f"repaired {self.bag}: {self.messages_recovered} messages in {self.chunks_kept} chunks recovered"
            f" ({self.bytes_dropped} trailing bytes dropped)",
            f"  file was {'complete' if self.was_complete else 'truncated (no summary/footer)'};"
            f" metadata.yaml {'rewritten' if self.had_metadata else 'rebuilt (was missing)'}",
        ]
        lines += [f"  {t}: {n}" for t, n in self.message_counts.items()]
        lines += [f"  note: {p}" for p in self.problems]
        if self.backup:
            lines.append(f"  original kept as {self.backup}")
        return "\n".join(lines)


def find_mcap(bag: Path) -> Path:
    """The .mcap file of a bag directory (or the file itself)."""
    if bag.is_file():
        return bag
    if not bag.is_dir():
        raise FileNotFoundError(f"bag not found: {bag}")
    files = sorted(bag.glob("*.mcap"))
    if not files:
        others = sorted(p.name for p in bag.iterdir())
        raise BagError(f"{bag}: no .mcap file in the bag directory (found: {', '.join(others) or 'nothing'})")
    if len(files) > 1:
        raise BagError(f"{bag}: {len(files)} .mcap files; repair handles single-file bags only")
    return files[0]


def repair_bag(bag: str | Path, *, backup: bool = True) -> RepairReport:
    """Make a bag whose recorder died readable: complete MCAP (indexes, summary) + metadata.yaml."""
    bag = Path(bag)
    mcap_path = find_mcap(bag)
    bag_dir = mcap_path.parent
    scan = scan_mcap(mcap_path)
    original_size = mcap_path.stat().st_size
    if not scan.channels and not scan.chunks:
        raise BagError(
            f"{mcap_path}: no readable chunk or channel (file has {mcap_path.stat().st_size} bytes)"
        )
    side = bag_dir / CUSTOM_DATA_FILE
    custom = None
    meta_path = bag_dir / "metadata.yaml"
    had_metadata = meta_path.is_file()
    if had_metadata:
        try:
            old = yaml.safe_load(meta_path.read_text()) or {}
            custom = (old.get("rosbag2_bagfile_information") or {}).get("custom_data") or None
        except yaml.YAMLError:
            scan.problems.append("old metadata.yaml was not valid YAML: replaced")
    if custom is None and side.is_file():
        custom = {str(k): str(v) for k, v in (yaml.safe_load(side.read_text()) or {}).items()}
    info = rosbag2_metadata(scan, mcap_path.name, custom)
    tmp = mcap_path.with_name(mcap_path.name + ".repair.tmp")
    with tmp.open("wb") as out:
        write_mcap(out, scan, yaml.safe_dump(info, sort_keys=False).strip())
        out.flush()
        os.fsync(out.fileno())
    backup_path = None
    if backup:
        backup_path = mcap_path.with_name(mcap_path.name + ".orig")
        n = 1
        while backup_path.exists():
            backup_path = mcap_path.with_name(f"{mcap_path.name}.orig{n}")
            n += 1
        os.replace(mcap_path, backup_path)
    os.replace(tmp, mcap_path)
    meta_tmp = meta_path.with_suffix(".yaml.tmp")
    meta_tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
    os.replace(meta_tmp, meta_path)
    counts = {ch.topic: int(scan.counts.get(cid, 0)) for cid, ch in sorted(scan.channels.items())}
    return RepairReport(
        bag=bag_dir,
        mcap_file=mcap_path,
        was_complete=scan.complete,
        had_metadata=had_metadata,
        chunks_kept=len(scan.chunks),
        messages_recovered=scan.message_count,
        bytes_dropped=0 if scan.complete else original_size - scan.scanned_bytes,
        message_counts=counts,
        problems=list(scan.problems),
        backup=backup_path,
    )
