"""A chunked MCAP file writer whose memory does not grow with the number of chunks.

The mcap library's ``Writer`` (1.6.0) keeps one ``ChunkIndex`` object per closed chunk for the summary it
writes at the end (a dataclass, a dict of message-index offsets per channel, their ints): measured with
tracemalloc ~1.0 kB per chunk with the suite's 10 channels, ~1.4 kB with 12 (``bench/bench_bag_memory.py``,
test/test_bag_writer_memory.py). The recorder closes a chunk every ``max_chunk_age_s`` (0.5 s, the loss
bound on SIGKILL), so a 30-minute recording held ~3.5 MB more at its end than after its first minute
(RSS), and an 8-hour one would hold ~60 MB.

``ChunkedMcapWriter`` writes the same file: the same records in the same order, byte for byte what the
mcap ``Writer`` writes for the same calls (``Writer(chunk_size, compression, enable_crcs=True)``, all
indexes, schemas and channels repeated in the summary, statistics, summary offsets; held equal by
test/test_bag_writer_memory.py). It builds every record but the messages with the mcap library's public
record classes (``mcap.records``, ``mcap.data_stream.RecordBuilder``), and differs only in where the
chunk indexes wait for the summary: each is serialized when its chunk closes (~80 B + 10 B per channel)
into an anonymous temporary file beside the bag (``O_TMPFILE``: nothing is left behind by a SIGKILL) and
copied into the summary by ``finish()``. What it holds in memory is the open chunk, the schemas, channels
and per-channel counts: bounded by the chunk size and the number of channels, not by the recording's
length.

Messages are packed with one ``struct`` call (the MCAP Message record: opcode, length, channel id,
sequence, log time, publish time, data), which is also ~2x cheaper per message than building an
``mcap.records.Message`` and writing it field by field.
"""

from __future__ import annotations

import struct
import tempfile
import zlib
from pathlib import Path
from typing import IO, Any

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = ["MCAP_MAGIC", "ChunkedMcapWriter"]

MCAP_MAGIC = b"\x89MCAP0\r\n"  # MCAP spec: the 8 bytes at the start and at the end of a file
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log, publish time
_MESSAGE_FIELDS = 2 + 4 + 8 + 8
_OP_MESSAGE = int(Opcode.MESSAGE)
_COPY_BLOCK = 1 << 20


class ChunkedMcapWriter:
    """MCAP writer with chunking, all indexes, CRCs and a summary; memory independent of the chunk count.

    Calls as the mcap ``Writer``'s: ``start``, ``register_schema``, ``register_channel``, ``add_message``,
    ``add_metadata``, ``flush`` (close the open chunk and hand the bytes to the OS), ``finish``.
    ``index_dir``: the directory of the temporary file holding the chunk indexes until ``finish``.
    """

    def __init__(
        self,
        stream: IO[bytes],
        *,
        chunk_size: int = 1024 * 1024,
        compression: str = "zstd",
        index_dir: str | Path | None = None,
    ) -> None:
        if compression not in ("zstd", ""):
            raise ValueError(f"compression must be 'zstd' or '' (none), got {compression!r}")
        self._stream = stream
        self._pos = 0  # bytes written to the stream
        self._chunk_size = int(chunk_size)
        self._compression = compression
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata_indexes: list[MetadataIndex] = []  # one per add_metadata (the rosbag2 record)
        # the open chunk: its records, and per channel (in first-message order) (log time, offset) pairs
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_start = 0
        self._chunk_end = 0
        self._message_index: dict[int, list[tuple[int, int]]] = {}
        # statistics
        self._message_count = 0
        self._message_start = 0
        self._message_end = 0
        self._channel_counts: dict[int, int] = {}
        self._chunk_count = 0
        # serialized ChunkIndex records, in chunk order, until finish() copies them into the summary
        # (closed by finish() or close_index(); a writer dropped without either closes it when collected)
        self._indexes: IO[bytes] = tempfile.TemporaryFile(dir=index_dir)  # noqa: SIM115
        self._indexes_length = 0

    # -- records ---------------------------------------------------------------------------------
    def _write(self, data: bytes | bytearray | memoryview) -> None:
        self._stream.write(data)
        self._pos += len(data)

    def _write_record(self, record: Any) -> int:
        """Write one mcap.records record to the stream; its length."""
        builder = RecordBuilder()
        record.write(builder)
        data = builder.end()
        self._write(data)
        return len(data)

    @staticmethod
    def _serialized(record: Any) -> bytes:
        builder = RecordBuilder()
        record.write(builder)
        return builder.end()

    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MCAP_MAGIC)
        self._write_record(Header(profile, library))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A new schema (written into the open chunk, and into the summary); its id (1, 2, ...)."""
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._chunk += self._serialized(schema)
        self._maybe_close_chunk()
        return schema.id

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None
    ) -> int:
        """A new channel (written into the open chunk, and into the summary); its id (1, 2, ...)."""
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata or {}))
        self._channels.append(channel)
        self._chunk += self._serialized(channel)
        self._maybe_close_chunk()
        return channel.id

    def add_message(
        self, channel_id: int, log_time: int, data: bytes | memoryview, publish_time: int, sequence: int = 0
    ) -> None:
        """Append a message to the open chunk; the chunk closes once it holds more than chunk_size bytes."""
        if self._message_count == 0 or log_time < self._message_start:
            self._message_start = log_time
        if log_time > self._message_end:
            self._message_end = log_time
        self._message_count += 1
        self._channel_counts[channel_id] = self._channel_counts.get(channel_id, 0) + 1
        if self._chunk_messages == 0 or log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        self._chunk_messages += 1
        chunk = self._chunk
        index = self._message_index.get(channel_id)
        if index is None:
            index = self._message_index[channel_id] = []
        index.append((log_time, len(chunk)))
        chunk += _MESSAGE_HEAD.pack(
            _OP_MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time, publish_time
        )
        chunk += data
        if len(chunk) > self._chunk_size:
            self._close_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A Metadata record in the data section (not into the open chunk), indexed in the summary."""
        offset = self._pos
        length = self._write_record(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def flush(self) -> None:
        """Close the open chunk (if it holds a message) and flush the stream to the OS."""
        self._close_chunk()
        self._stream.flush()

    def _maybe_close_chunk(self) -> None:
        if len(self._chunk) > self._chunk_size:
            self._close_chunk()

    def _close_chunk(self) -> None:
        """Chunk record, then its message indexes; the chunk's index goes to the temporary file."""
        if self._chunk_messages == 0:
            return  # schemas and channels alone wait for the next message, as in the mcap Writer
        self._chunk_count += 1
        raw = bytes(self._chunk)
        compressed = zstandard.compress(raw) if self._compression == "zstd" else raw
        chunk_offset = self._pos
        chunk_length = self._write_record(Chunk(
            compression=self._compression, data=compressed, message_start_time=self._chunk_start,
            message_end_time=self._chunk_end, uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw)))
        index_start = self._pos
        offsets: dict[int, int] = {}
        builder = RecordBuilder()
        for channel_id, records in self._message_index.items():
            offsets[channel_id] = index_start + builder.count
            MessageIndex(channel_id=channel_id, records=records).write(builder)
        message_indexes = builder.end()
        self._write(message_indexes)
        entry = self._serialized(ChunkIndex(
            message_start_time=self._chunk_start, message_end_time=self._chunk_end,
            chunk_start_offset=chunk_offset, chunk_length=chunk_length, message_index_offsets=offsets,
            message_index_length=len(message_indexes), compression=self._compression,
            compressed_size=len(compressed), uncompressed_size=len(raw)))
        self._indexes.write(entry)
        self._indexes_length += len(entry)
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0
        self._message_index = {}

    def finish(self) -> None:
        """Close the open chunk, write DataEnd, the summary (schemas, channels, statistics, chunk and
        metadata indexes, summary offsets) and the footer. Does not close the stream."""
        self._close_chunk()
        self._write_record(DataEnd(0))
        summary_start = self._pos
        head = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, start: int, length: int) -> None:
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=length))

        start = head.count
        for schema in self._schemas:
            schema.write(head)
        group(Opcode.SCHEMA, start, head.count - start)
        start = head.count
        for channel in self._channels:
            channel.write(head)
        group(Opcode.CHANNEL, start, head.count - start)
        start = head.count
        Statistics(
            attachment_count=0, channel_count=len(self._channels),
            channel_message_counts=self._channel_counts, chunk_count=self._chunk_count,
            message_count=self._message_count, message_end_time=self._message_end,
            message_start_time=self._message_start, metadata_count=len(self._metadata_indexes),
            schema_count=len(self._schemas),
        ).write(head)
        group(Opcode.STATISTICS, start, head.count - start)
        head_data = head.end()
        group(Opcode.CHUNK_INDEX, len(head_data), self._indexes_length)
        tail = RecordBuilder()
        after_indexes = len(head_data) + self._indexes_length
        group(Opcode.ATTACHMENT_INDEX, after_indexes, 0)
        for index in self._metadata_indexes:
            index.write(tail)
        group(Opcode.METADATA_INDEX, after_indexes, tail.count)
        summary_offset_start = summary_start + after_indexes + tail.count
        for offset in offsets:
            offset.write(tail)
        tail_data = tail.end()

        crc = zlib.crc32(head_data)
        self._write(head_data)
        self._indexes.seek(0)
        while block := self._indexes.read(_COPY_BLOCK):
            crc = zlib.crc32(block, crc)
            self._write(block)
        self._indexes.close()
        crc = zlib.crc32(tail_data, crc)
        self._write(tail_data)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start),
                         crc)
        self._write_record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                  summary_crc=crc))
        self._write(MCAP_MAGIC)
        self._stream.flush()

    def close_index(self) -> None:
        """Drop the temporary index file without writing a summary (a writer abandoned after an error)."""
        self._indexes.close()
