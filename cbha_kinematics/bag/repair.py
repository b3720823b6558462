"""Repair a damaged rosbag2 MCAP bag: keep every intact record, write a complete bag and metadata.yaml.

A recorder killed with SIGKILL leaves ``<bag>/<bag>.mcap`` without summary and footer and no
``metadata.yaml``; a disk or copy error flips bits anywhere. ``repair_bag`` reads the file linearly with
the mcap library's ``StreamReader`` (it needs no summary), record by record. Where a record does not
parse, it resynchronises on the next plausible record header (an opcode whose length, fields and, for
messages, channel id and log time fit). A damaged chunk is decompressed as far as its zstd data allows
and its records are walked the same way, so one flipped bit costs the records it hits, not the chunk.
What survives is written with the mcap library's ``Writer`` (zstd chunks with CRCs, message and chunk
indexes, statistics, summary, the rosbag2 metadata record), then metadata.yaml (v8) from what it holds.

Without a checksum per record a message inside a damaged chunk can only be judged by its frame (length,
channel, log time, the next record's header); its payload bytes are kept as they decompressed. Pure: no
rclpy.
"""

from __future__ import annotations

import os
import re
import struct
import zlib
from collections import defaultdict
from collections.abc import Iterator
from contextlib import suppress
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

import yaml
import zstandard
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from cbha_kinematics.bag.errors import BagCorruptError, BagError, BagNotFoundError, NotABagError
from cbha_kinematics.bag.metadata import (
    CUSTOM_DATA_FILE,
    TopicRecord,
    bagfile_information,
    serialized,
    write_metadata_yaml,
)
from cbha_kinematics.bag.reader import MCAP_MAGIC, read_metadata
from cbha_kinematics.bag.typestore import jazzy_typestore

__all__ = ["RepairReport", "Salvage", "find_mcap", "repair_bag", "scan_mcap"]

OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_METADATA, OP_DATA_END = 0x03, 0x04, 0x05, 0x06, 0x0C, 0x0F
OP_FOOTER = 0x02
RECORD_HEAD = 9  # opcode (1) + length (8)
MESSAGE_HEAD = 22  # channel id (2), sequence (4), log time (8), publish time (8)
CHUNK_FIXED = 8 + 8 + 8 + 4  # start, end, uncompressed size, uncompressed crc (then compression, size)
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
REPAIR_CHUNK_SIZE = 256 * 1024
_TOP_LEVEL_OPS = re.compile(rb"[\x02\x03\x04\x05\x06\x0c\x0f]")


@dataclass
class Salvage:
    """What a linear scan of an MCAP file recovered."""

    profile: str = "ros2"
    library: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)  # in file order
    # Schemas and channels from damaged chunks or the summary (no CRC): used where no intact chunk holds
    # them, if they pass the checks of _definitions.
    suspect_schemas: dict[int, Schema] = field(default_factory=dict)
    suspect_channels: dict[int, Channel] = field(default_factory=dict)
    unverified_messages: int = 0  # kept from chunks whose CRC-32 fails (framing checked, payload not)
    metadata: list[Metadata] = field(default_factory=list)
    complete: bool = False  # a DataEnd or Footer record was reached
    chunks: int = 0
    damaged_chunks: int = 0
    skipped_bytes: int = 0  # bytes of records that did not parse (top level and inside chunks)
    problems: list[str] = field(default_factory=list)


class _DamagedRecordError(Exception):
    """A record that does not parse or does not fit its frame."""


def _records(data: bytes, pos: int) -> Iterator[tuple[McapRecord, int, int]]:
    """(record, start, end) of the records from ``pos`` on, read by the mcap library; chunks unopened.

    Each record is checked against its own frame (its fields end where its length says), else
    _DamagedRecordError.
    """
    bio = BytesIO(data)
    bio.seek(pos)
    stream = StreamReader(bio, skip_magic=True, emit_chunks=True, record_size_limit=len(data))
    records = stream.records
    while pos < len(data):
        if pos + RECORD_HEAD > len(data):
            raise _DamagedRecordError(f"record header cut off ({len(data) - pos} of 9 bytes)")
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        end = pos + RECORD_HEAD + length
        if end > len(data):
            raise _DamagedRecordError(f"record needs {length} bytes, {len(data) - pos - RECORD_HEAD} left")
        try:
            record = next(records)
        except StopIteration:
            return
        except Exception as exc:  # the library parsing garbage: any error means damaged
            raise _DamagedRecordError(f"{type(exc).__name__}: {exc}") from exc
        if bio.tell() != end:
            raise _DamagedRecordError(f"fields end at byte {bio.tell()}, the record at {end}")
        yield record, pos, end
        if isinstance(record, Footer):
            return
        pos = end


def _plausible_head(data: bytes, p: int, ops: bytes) -> bool:
    """A record of one of ``ops`` could start at ``p`` (its length fits the data)."""
    if p == len(data):
        return True
    if p + RECORD_HEAD > len(data) or data[p] not in ops:
        return False
    return p + RECORD_HEAD + struct.unpack_from("<Q", data, p + 1)[0] <= len(data)


def _plausible_message(
    body: bytes | memoryview, channels: dict[int, Channel], window: tuple[int, int]
) -> bool:
    if len(body) < MESSAGE_HEAD:
        return False
    cid, _, log_time = struct.unpack_from("<HIQ", body, 0)
    return cid in channels and window[0] <= log_time <= window[1]


def _plausible_top_level(data: bytes, p: int, channels: dict[int, Channel]) -> bool:
    """Could a top-level record start at ``p``? Cheap checks of its header and fixed fields."""
    n = len(data)
    if p + RECORD_HEAD > n:
        return False
    op = data[p]
    (length,) = struct.unpack_from("<Q", data, p + 1)
    body = p + RECORD_HEAD
    if body + length > n:
        return False
    if op == OP_CHUNK:
        if length < CHUNK_FIXED + 4 + 8:
            return False
        start, end = struct.unpack_from("<QQ", data, body)
        (clen,) = struct.unpack_from("<I", data, body + CHUNK_FIXED)
        if start > end or clen not in (0, 3, 4) or body + CHUNK_FIXED + 4 + clen + 8 > n:
            return False
        (csize,) = struct.unpack_from("<Q", data, body + CHUNK_FIXED + 4 + clen)
        return CHUNK_FIXED + 4 + clen + 8 + csize == length
    if op == OP_MESSAGE:
        return length >= MESSAGE_HEAD and struct.unpack_from("<H", data, body)[0] in channels
    if op == OP_DATA_END:
        return length == 4
    if op == OP_FOOTER:
        return length == 20 and body + 20 + len(MCAP_MAGIC) == n
    return op in (OP_SCHEMA, OP_CHANNEL, OP_METADATA) and length >= 4


def _resync_top_level(data: bytes, start: int, channels: dict[int, Channel]) -> int:
    """Offset of the next plausible top-level record at or after ``start`` (len(data) if none)."""
    for m in _TOP_LEVEL_OPS.finditer(data, start):
        if _plausible_top_level(data, m.start(), channels):
            return m.start()
    return len(data)


def _decompress(compression: str, payload: bytes) -> tuple[bytes, str | None]:
    """As much of a chunk's records as decompresses, and what stopped it (None: all of it)."""
    if compression == "" and not payload.startswith(ZSTD_MAGIC):
        return payload, None
    if compression == "zstd" or payload.startswith(ZSTD_MAGIC):
        out = bytearray()
        reader = zstandard.ZstdDecompressor().stream_reader(BytesIO(payload))
        try:
            while part := reader.read(1 << 16):
                out += part
        except zstandard.ZstdError as exc:
            return bytes(out), f"zstd data does not decompress after {len(out)} bytes ({exc})"
        return bytes(out), None
    if compression == "lz4":
        import lz4.frame

        try:
            return lz4.frame.decompress(payload), None
        except Exception as exc:  # lz4 raises RuntimeError on corrupt frames
            return b"", f"lz4 data does not decompress ({exc})"
    return b"", f"unsupported chunk compression {compression!r}"


def _chunk_parts(data: bytes, pos: int) -> tuple[int, int, int, int, str, bytes]:
    """(start, end, uncompressed size, crc, compression, payload) of a chunk at ``pos`` (maybe cut off)."""
    body = pos + RECORD_HEAD
    if body + CHUNK_FIXED + 4 > len(data):
        raise _DamagedRecordError("chunk header cut off")
    start, end, usize, crc, clen = struct.unpack_from("<QQQII", data, body)
    if clen > 4:
        raise _DamagedRecordError(f"compression name of {clen} bytes")
    o = body + CHUNK_FIXED + 4
    compression = data[o : o + clen].decode("ascii", errors="replace")
    o += clen
    if o + 8 > len(data):
        raise _DamagedRecordError("chunk header cut off")
    (csize,) = struct.unpack_from("<Q", data, o)
    return start, end, usize, crc, compression, data[o + 8 : min(o + 8 + csize, len(data))]


def _salvage_chunk(
    s: Salvage, start: int, end: int, usize: int, crc: int, compression: str, payload: bytes, at: int
) -> None:
    """Add the intact records of one chunk (at byte ``at``) to ``s``."""
    s.chunks += 1
    records, stopped = _decompress(compression, payload)
    intact = stopped is None and crc != 0 and zlib.crc32(records) == crc
    problem = stopped
    if problem is None and crc != 0 and not intact:
        problem = f"chunk CRC-32 mismatch (stored {crc:#010x}, data {zlib.crc32(records):#010x})"
    if intact and len(records) != usize:
        s.problems.append(
            f"chunk at byte {at}: header says {usize} uncompressed bytes, it holds {len(records)}"
            " (CRC-32 matches: all records kept)"
        )
    window = (start, end) if start <= end else (0, 2**64 - 1)
    channels = {**s.suspect_channels, **s.channels}
    found: list[McapRecord] = []
    p, skipped = 0, 0
    ops = bytes((OP_SCHEMA, OP_CHANNEL, OP_MESSAGE))
    while p < len(records):
        try:
            for rec, r_start, r_end in _records(records, p):
                if not intact:  # judge each record by its frame: known channel, time window, next header
                    if not _plausible_head(records, r_end, ops):
                        raise _DamagedRecordError("the next record header does not fit")
                    if isinstance(rec, Message) and not _plausible_message(
                        memoryview(records)[r_start + RECORD_HEAD : r_end], channels, window
                    ):
                        raise _DamagedRecordError("message outside the chunk's channels or time window")
                if isinstance(rec, Channel):
                    channels.setdefault(rec.id, rec)
                found.append(rec)
                p = r_end
        except _DamagedRecordError as exc:
            problem = problem or str(exc)
            q = records.find(b"\x05", p + 1)  # resynchronise on the next plausible Message header
            while q != -1 and not (
                _plausible_head(records, q, ops)
                and _plausible_message(memoryview(records)[q + RECORD_HEAD :], channels, window)
            ):
                q = records.find(b"\x05", q + 1)
            q = len(records) if q == -1 else q
            skipped += q - p
            p = q
    garbled = 0
    if problem is not None:  # no CRC vouches for these payloads: keep only those that decode as their type
        known = {**s.suspect_schemas, **s.schemas, **{r.id: r for r in found if isinstance(r, Schema)}}
        kept = [r for r in found if not isinstance(r, Message) or _decodes(r, channels, known)]
        garbled, found = len(found) - len(kept), kept
    schemas, chans = (s.schemas, s.channels) if problem is None else (s.suspect_schemas, s.suspect_channels)
    for rec in found:
        if isinstance(rec, Schema):
            schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            chans.setdefault(rec.id, rec)
        elif isinstance(rec, Message):
            s.messages.append(rec)
    s.skipped_bytes += skipped
    if problem is not None:
        s.damaged_chunks += 1
        n = sum(isinstance(r, Message) for r in found)
        s.unverified_messages += n
        s.problems.append(
            f"chunk at byte {at} is damaged ({problem}): kept the {n} messages whose records are whole"
            f" and decode (payloads not verifiable), dropped {garbled} whose payload does not decode,"
            f" skipped {skipped} bytes of records"
        )


def _decodes(msg: Message, channels: dict[int, Channel], schemas: dict[int, Schema]) -> bool:
    """Whether a message of a damaged chunk deserializes as its channel's type (CDR, Jazzy + cbha_msgs).

    A record whose frame survived can still carry garbled payload bytes; most garbage fails to decode
    (`cbha validate` would then fail on the repaired bag). A type this store does not know is kept.
    """
    channel = channels.get(msg.channel_id)
    schema = schemas.get(channel.schema_id) if channel is not None else None
    store = jazzy_typestore()
    if channel is None or schema is None or channel.message_encoding != "cdr":
        return True
    if schema.name not in store.types:
        return True
    try:
        store.deserialize_cdr(msg.data, schema.name)
    except Exception:  # garbage: any parser error means the payload is not intact
        return False
    return True


def _summary_definitions(data: bytes, s: Salvage) -> None:
    """Schemas and channels from the summary section, when the footer and summary still read: a damaged
    chunk's messages can then be judged by their channel even if the chunk that defined it is lost."""
    from mcap.reader import make_reader

    try:
        summary = make_reader(BytesIO(data)).get_summary()
    except Exception:  # no footer (a killed recorder) or a damaged summary: the scan finds them
        return
    if summary is None:
        return
    for sid, schema in summary.schemas.items():  # no CRC on them: checked like a damaged chunk's
        s.suspect_schemas.setdefault(sid, schema)
    for cid, channel in summary.channels.items():
        s.suspect_channels.setdefault(cid, channel)


def scan_mcap(path: Path, data: bytes) -> Salvage:
    """Every intact record of an MCAP file's data section (``data`` = the file's bytes)."""
    if not data.startswith(MCAP_MAGIC):
        raise NotABagError(path, f"not an MCAP file (starts with {data[:8]!r}, expected {MCAP_MAGIC!r})")
    s = Salvage()
    _summary_definitions(data, s)
    pos = len(MCAP_MAGIC)
    while pos < len(data):
        try:
            for rec, r_start, r_end in _records(data, pos):
                pos = r_end
                if s.complete:  # the summary: its copies of schemas and channels back up damaged chunks
                    if isinstance(rec, Schema):
                        s.suspect_schemas.setdefault(rec.id, rec)
                    elif isinstance(rec, Channel):
                        s.suspect_channels.setdefault(rec.id, rec)
                elif isinstance(rec, Header):
                    s.profile, s.library = rec.profile, rec.library
                elif isinstance(rec, Schema):
                    s.schemas.setdefault(rec.id, rec)
                elif isinstance(rec, Channel):
                    s.channels.setdefault(rec.id, rec)
                elif isinstance(rec, Message):
                    s.messages.append(rec)
                elif isinstance(rec, Chunk):
                    _salvage_chunk(
                        s,
                        rec.message_start_time,
                        rec.message_end_time,
                        rec.uncompressed_size,
                        rec.uncompressed_crc,
                        rec.compression,
                        rec.data,
                        r_start,
                    )
                elif isinstance(rec, Metadata):
                    s.metadata.append(rec)
                elif isinstance(rec, (DataEnd, Footer)):
                    s.complete = True
            break
        except _DamagedRecordError as exc:
            if s.complete:
                break  # a damaged summary: the data section is what counts
            cut = pos + RECORD_HEAD > len(data) or (
                pos + RECORD_HEAD + struct.unpack_from("<Q", data, pos + 1)[0] > len(data)
            )
            if data[pos] == OP_CHUNK and pos + RECORD_HEAD <= len(data):
                with suppress(_DamagedRecordError):  # too little of the chunk's header is left
                    _salvage_chunk(s, *_chunk_parts(data, pos), pos)
            nxt = _resync_top_level(data, pos + 1, {**s.suspect_channels, **s.channels})
            s.skipped_bytes += nxt - pos
            what = "cut off by the end of the file" if cut and nxt == len(data) else "damaged"
            s.problems.append(
                f"record (opcode 0x{data[pos]:02x}) at byte {pos} is {what} ({exc}); "
                + ("the file ends there" if nxt == len(data) else f"next plausible record at byte {nxt}")
            )
            pos = nxt
    return s


_TYPE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*/(msg/)?[A-Za-z][A-Za-z0-9_]*$")
_TOPIC_NAME = re.compile(r"^/?[A-Za-z_~{][A-Za-z0-9_/{}~]*$")


def _checked_schema(schema: Schema) -> Schema | None:
    """A schema from a damaged chunk if its name and definition parse (a known type's definition is
    regenerated from the typestore); None otherwise."""
    if not _TYPE_NAME.match(schema.name):
        return None
    from rosbags.typesys import get_types_from_msg

    try:
        get_types_from_msg(schema.data.decode(), schema.name)
        return schema
    except Exception:  # a garbled definition
        pass
    from cbha_kinematics.bag.typestore import message_definition

    try:
        text, _ = message_definition(schema.name)
    except ValueError:  # not a type we know
        return None
    return Schema(id=schema.id, name=schema.name, encoding="ros2msg", data=text.encode())


def _definitions(s: Salvage) -> None:
    """Adopt the schemas and channels that only damaged chunks held, if they check out."""
    for sid, schema in sorted(s.suspect_schemas.items()):
        if sid not in s.schemas and (checked := _checked_schema(schema)) is not None:
            s.schemas[sid] = checked
        elif sid not in s.schemas:
            s.problems.append(f"schema {sid} ({schema.name[:60]!r}) was damaged: dropped")
    for cid, ch in sorted(s.suspect_channels.items()):
        if cid in s.channels:
            continue
        if _TOPIC_NAME.match(ch.topic) and ch.schema_id in s.schemas:
            s.channels[cid] = ch
        else:
            s.problems.append(f"channel {cid} ({ch.topic[:60]!r}) was damaged: dropped with its messages")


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
    except Exception:  # an unparsable definition: rosbag2 accepts an empty hash
        return ""


def _topics(s: Salvage, counts: dict[int, int]) -> list[TopicRecord]:
    out = []
    for cid, ch in sorted(s.channels.items()):
        schema = s.schemas.get(ch.schema_id)
        out.append(
            TopicRecord(
                ch.topic,
                schema.name if schema else "",
                ch.message_encoding,
                ch.metadata.get("offered_qos_profiles", ""),
                _type_hash(ch, schema),
                counts.get(cid, 0),
            )
        )
    return out


def _write(out: BinaryIO, s: Salvage, file_name: str, custom: dict[str, str] | None) -> dict:
    """Write the salvaged records as a complete MCAP; returns its metadata.yaml mapping."""
    messages = [m for m in s.messages if m.channel_id in s.channels]
    counts: dict[int, int] = defaultdict(int)
    for m in messages:
        counts[m.channel_id] += 1
    times = [m.log_time for m in messages]
    info = bagfile_information(
        file_name, _topics(s, counts), min(times, default=0), max(times, default=0), custom
    )
    w = Writer(out, chunk_size=REPAIR_CHUNK_SIZE, compression=CompressionType.ZSTD)
    w.start(s.profile or "ros2", s.library or "cbha bag repair")
    schema_ids = {
        sid: w.register_schema(sc.name, sc.encoding, sc.data) for sid, sc in sorted(s.schemas.items()) if sid
    }
    channel_ids = {
        cid: w.register_channel(ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0), ch.metadata)
        for cid, ch in sorted(s.channels.items())
    }
    for m in messages:
        w.add_message(channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
    for md in s.metadata:
        if md.name != "rosbag2":
            w.add_metadata(md.name, md.metadata)
    w.add_metadata("rosbag2", {"serialized_metadata": serialized(info)})
    w.finish()
    return info


@dataclass
class RepairReport:
    """What repair_bag found and did."""

    bag: Path
    mcap_file: Path
    was_complete: bool
    had_metadata: bool
    chunks_read: int
    damaged_chunks: int
    messages_recovered: int
    unverified_messages: int  # from damaged chunks: whole records, payload bytes not verifiable
    bytes_skipped: int
    message_counts: dict[str, int]
    problems: list[str]
    backup: Path | None

    def summary(self) -> str:
        lines = [
            f"repaired {self.bag}: {self.messages_recovered} messages recovered from {self.chunks_read}"
            f" chunks"
            f" ({self.damaged_chunks} damaged; {self.bytes_skipped} bytes unreadable)",
            f"  {self.unverified_messages} of them from damaged chunks (records whole, payloads unchecked);"
            f" file was {'complete' if self.was_complete else 'truncated (no summary/footer)'};"
            f" metadata.yaml {'rewritten' if self.had_metadata else 'rebuilt (was missing)'}",
        ]
        lines += [f"  {t}: {n}" for t, n in self.message_counts.items()]
        lines += [f"  note: {p}" for p in self.problems]
        if self.backup:
            lines.append(f"  original kept as {self.backup}")
        return "\n".join(lines)


def find_mcap(bag: Path) -> Path:
    """The .mcap file of a bag directory (or the file itself)."""
    if not bag.exists():
        raise BagNotFoundError(bag)
    if not bag.is_dir():
        return bag
    files = sorted(bag.glob("*.mcap"))
    if not files:
        others = sorted(p.name for p in bag.iterdir())
        raise NotABagError(
            bag, f"no .mcap file in the bag directory (found: {', '.join(others) or 'nothing'})"
        )
    if len(files) > 1:
        raise NotABagError(bag, f"{len(files)} .mcap files; repair handles single-file bags only")
    if not files[0].is_file():
        raise NotABagError(files[0], "is not a file (a bag's .mcap must be a regular file)")
    return files[0]


def _old_custom_data(bag_dir: Path, problems: list[str]) -> dict[str, str] | None:
    """custom_data from the old metadata.yaml, else from the side-car file written at open."""
    if (bag_dir / "metadata.yaml").exists():
        try:
            custom = read_metadata(bag_dir).get("custom_data")
            if custom:
                return {str(k): str(v) for k, v in custom.items()}
        except BagError as exc:
            problems.append(f"old metadata.yaml unusable ({exc.problem}): replaced")
    side = bag_dir / CUSTOM_DATA_FILE
    if side.is_file():
        try:
            custom = yaml.safe_load(side.read_bytes().decode("utf-8"))
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            problems.append(f"{CUSTOM_DATA_FILE} unusable ({type(exc).__name__}): ignored")
            return None
        if isinstance(custom, dict):
            return {str(k): str(v) for k, v in custom.items()}
    return None


def repair_bag(bag: str | Path, *, backup: bool = True) -> RepairReport:
    """Make a damaged bag readable: its intact records in a complete MCAP (with indexes) + metadata.yaml."""
    bag = Path(bag)
    mcap_path = find_mcap(bag)
    bag_dir = mcap_path.parent
    try:
        data = mcap_path.read_bytes()
    except OSError as exc:
        raise NotABagError(mcap_path, f"cannot be read ({exc.strerror or exc})") from exc
    s = scan_mcap(mcap_path, data)
    _definitions(s)
    if not s.channels:
        raise BagCorruptError(mcap_path, f"no readable chunk or channel (file has {len(data)} bytes)")
    had_metadata = (bag_dir / "metadata.yaml").exists()
    custom = _old_custom_data(bag_dir, s.problems)
    tmp = mcap_path.with_name(mcap_path.name + ".repair.tmp")
    try:
        with tmp.open("wb") as out:
            info = _write(out, s, mcap_path.name, custom)
            out.flush()
            os.fsync(out.fileno())
    except OSError as exc:
        raise BagError(bag_dir, f"cannot write the repaired file {tmp.name} ({exc.strerror or exc})") from exc
    backup_path = None
    if backup:
        backup_path = mcap_path.with_name(mcap_path.name + ".orig")
        n = 1
        while backup_path.exists():
            backup_path = mcap_path.with_name(f"{mcap_path.name}.orig{n}")
            n += 1
        os.replace(mcap_path, backup_path)
    os.replace(tmp, mcap_path)
    if (bag_dir / "metadata.yaml").is_dir():
        raise NotABagError(bag_dir / "metadata.yaml", "is a directory; remove it and repair again")
    write_metadata_yaml(bag_dir, info)
    topics = info["topics_with_message_count"]
    return RepairReport(
        bag=bag_dir,
        mcap_file=mcap_path,
        was_complete=s.complete,
        had_metadata=had_metadata,
        chunks_read=s.chunks,
        damaged_chunks=s.damaged_chunks,
        messages_recovered=int(info["message_count"]),
        unverified_messages=s.unverified_messages,
        bytes_skipped=s.skipped_bytes,
        message_counts={t["topic_metadata"]["name"]: t["message_count"] for t in topics},
        problems=list(s.problems),
        backup=backup_path,
    )
