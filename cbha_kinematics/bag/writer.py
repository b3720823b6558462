"""Writing rosbag2 bags (metadata v8, MCAP storage) that Jazzy's ``ros2 bag`` and Foxglove read.

``BagWriter`` wraps rosbags' Writer with what a recorder needs:

* one connection per (topic, type), added lazily, with message definitions (incl. cbha_msgs) from the
  Jazzy typestore and the publishers' offered QoS profiles, stored as rosbag2 v8 does (YAML string);
* chunked storage (zstd chunk compression or none, never per message);
* bounded loss on SIGKILL: a chunk is closed when it holds ``chunk_size_bytes`` or is older than
  ``max_chunk_age_s``, and the file is flushed to the OS after every chunk. A killed recorder loses at
  most the open chunk; ``cbha bag repair`` rebuilds summary, indexes and metadata.yaml;
* custom_data (e.g. the run's geometry parameters) in metadata.yaml, and as a side-car file written at
  open (``cbha_custom_data.yaml``) so a repaired bag still has it.

Pure: no rclpy. The rclpy side (raw subscriptions) is ``cbha_kinematics.nodes.recorder_node``.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType

import yaml
from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime as RbQosTime
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

from cbha_kinematics.bag.typestore import message_definition

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # MCAP Message record: opcode, length, channel, sequence, 2 times
METADATA_VERSION = 8  # Jazzy's rosbag2 reads v8 (offered_qos_profiles as a YAML string); v9 is post-Jazzy.
CUSTOM_DATA_FILE = "cbha_custom_data.yaml"
DEFAULT_CHUNK_SIZE_BYTES = 256 * 1024
DEFAULT_MAX_CHUNK_AGE_S = 0.5

# RMW_DURATION_INFINITE (2**63-1 ns) as rclpy reports an unset duration of a discovered publisher.
INFINITE_SEC = 9223372036
INFINITE_NSEC = 854775807


def qos_profile(
    *,
    reliable: bool = True,
    depth: int = 10,
    keep_all: bool = False,
    transient_local: bool = False,
    deadline_ns: int | None = None,
    lifespan_ns: int | None = None,
    liveliness_lease_ns: int | None = None,
    liveliness_manual_by_topic: bool = False,
    avoid_ros_namespace_conventions: bool = False,
) -> Qos:
    """A rosbags Qos record (None duration = infinite, as rmw reports an unset duration)."""

    def dur(ns: int | None) -> RbQosTime:
        if ns is None:
            return RbQosTime(INFINITE_SEC, INFINITE_NSEC)
        return RbQosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    return Qos(
        QosHistory.KEEP_ALL if keep_all else QosHistory.KEEP_LAST,
        depth,
        QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
        dur(deadline_ns),
        dur(lifespan_ns),
        QosLiveliness.MANUAL_BY_TOPIC if liveliness_manual_by_topic else QosLiveliness.AUTOMATIC,
        dur(liveliness_lease_ns),
        avoid_ros_namespace_conventions,
    )


def _add_type_hash_to_channels(storage: object) -> None:
    """Make rosbags' MCAP writer put 'topic_type_hash' (RIHS01) next to 'offered_qos_profiles' in each
    channel's metadata, as Jazzy's rosbag2 MCAP plugin writes it (readers ignore keys they do not know)."""
    from io import BytesIO

    from rosbags.rosbag2 import storage_mcap as sm

    def add_connection(connection: Connection, offered_qos_profiles: str) -> None:
        meta = BytesIO()
        sm.write_string(meta, "offered_qos_profiles")
        sm.write_string(meta, offered_qos_profiles)
        sm.write_string(meta, "topic_type_hash")
        sm.write_string(meta, connection.digest)
        channel = sm.Channel(
            connection.id,
            connection.msgtype,
            connection.topic,
            connection.ext.serialization_format,
            meta.getvalue(),
        )
        storage.channels.append(channel)
        storage.channel_stats[connection.id] = 0
        sm.write_channel(storage.chunk.bio, channel, storage.schemas)

    storage.add_connection = add_connection


def _add_chunk_crcs(storage: object) -> None:
    """Make rosbags' MCAP writer fill each chunk's uncompressed_crc (CRC-32 of its records; rosbags
    writes 0 = "not computed"), so readers (rosbags, mcap, Foxglove) detect bit flips in the payload."""
    from zlib import crc32

    close_chunk = storage.close_chunk

    def close_chunk_with_crc() -> None:
        crc = crc32(storage.chunk.bio.getbuffer())
        start = storage.bio.tell()
        close_chunk()
        end = storage.bio.tell()
        storage.bio.seek(start + 9 + 24)  # opcode, length; message start/end time, uncompressed size
        storage.bio.write(struct.pack("<I", crc))
        storage.bio.seek(end)

    storage.close_chunk = close_chunk_with_crc


def _rosbags_version() -> str:
    from importlib.metadata import version

    return version("rosbags")


class BagWriter:
    """A rosbag2 MCAP bag being written; use as a context manager or call open()/close().

    ``write(topic, msgtype, t_ns, cdr_bytes)`` takes serialized CDR as received by a raw subscription.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        compression: str = "zstd",
        chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES,
        max_chunk_age_s: float = DEFAULT_MAX_CHUNK_AGE_S,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"bag {self.path} exists already; choose another run name")
        if compression not in ("zstd", "none"):
            raise ValueError(f"compression must be 'zstd' (per chunk) or 'none', got {compression!r}")
        if chunk_size_bytes < 1024:
            raise ValueError(f"chunk_size_bytes must be >= 1024, got {chunk_size_bytes}")
        if not max_chunk_age_s > 0:
            raise ValueError(f"max_chunk_age_s must be > 0, got {max_chunk_age_s}")
        self.compression = compression
        self.chunk_size_bytes = int(chunk_size_bytes)
        self.max_chunk_age_s = float(max_chunk_age_s)
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._writer: Writer | None = None
        self._connections: dict[tuple[str, str], Connection] = {}
        self.counts: dict[str, int] = {}
        self._chunk_opened = time.monotonic()
        self._chunk_deadline = self._chunk_opened + self.max_chunk_age_s

    # -- lifecycle ------------------------------------------------------------------------------
    def open(self) -> BagWriter:
        writer = Writer(self.path, version=METADATA_VERSION, storage_plugin=StoragePlugin.MCAP)
        if self.compression == "zstd":
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in self.custom_data.items():
            writer.set_custom_data(key, value)
        writer.open()
        self._writer = writer
        storage = writer.storage
        missing = [
            a
            for a in ("chunk", "chunks", "channels", "schemas", "channel_stats", "bio", "close_chunk")
            if not hasattr(storage, a)
        ]
        if missing:  # BagWriter drives rosbags' McapWriter internals (written against rosbags 0.11.9)
            writer.abort()
            raise RuntimeError(
                f"rosbags {_rosbags_version()} McapWriter lacks {missing}: pin rosbags==0.11.9"
            )
        _add_type_hash_to_channels(storage)
        _add_chunk_crcs(storage)
        if self.custom_data:
            (self.path / CUSTOM_DATA_FILE).write_text(yaml.safe_dump(self.custom_data, sort_keys=True))
        self._storage.bio.flush()
        self._chunk_opened = time.monotonic()
        self._chunk_deadline = self._chunk_opened + self.max_chunk_age_s
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._writer is not None

    @property
    def _storage(self):  # rosbags' McapWriter (internal: chunk buffer and file handle)
        assert self._writer is not None and self._writer.storage is not None, "bag is not open"
        return self._writer.storage

    def close(self) -> dict[str, int]:
        """Finish the file (summary, indexes) and write metadata.yaml; returns messages per topic."""
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()
        return dict(self.counts)

    # -- connections and messages --------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = ()) -> Connection:
        """Register (topic, type) with the publishers' offered QoS (idempotent per topic and type)."""
        if self._writer is None:
            raise RuntimeError(f"bag {self.path} is not open")
        key = (topic, msgtype)
        conn = self._connections.get(key)
        if conn is None:
            msgdef, rihs01 = message_definition(msgtype)
            conn = self._writer.add_connection(
                topic, msgtype, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=list(offered_qos)
            )
            self._connections[key] = conn
            self.counts.setdefault(topic, 0)
        return conn

    def write(self, topic: str, msgtype: str, t_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized (CDR) message with log time ``t_ns`` (ns since epoch)."""
        conn = self._connections.get((topic, msgtype)) or self.add_topic(topic, msgtype)
        self.write_connection(conn, t_ns, data)

    def write_connection(self, conn: Connection, t_ns: int, data: bytes | memoryview) -> None:
        """Fast path for callers holding the Connection from add_topic().

        Appends the MCAP Message record to rosbags' open chunk directly (what McapWriter.write does,
        without its per-field BytesIO), keeping rosbags' bookkeeping (times, counts, chunk index) exact.
        """
        writer = self._writer
        if writer is None:
            raise RuntimeError(f"bag {self.path} is not open")
        storage = writer.storage
        chunk = storage.chunk
        bio = chunk.bio
        cid = conn.id
        chunk.msgs[cid].append((t_ns, bio.tell()))
        bio.write(_MESSAGE_HEAD.pack(0x05, 22 + len(data), cid, 0, t_ns, t_ns))
        bio.write(data)
        if t_ns < chunk.message_start_time:
            chunk.message_start_time = t_ns
            if t_ns < storage.message_start_time:
                storage.message_start_time = t_ns
                writer.min_timestamp = t_ns
        if t_ns > chunk.message_end_time:
            chunk.message_end_time = t_ns
            if t_ns > storage.message_end_time:
                storage.message_end_time = t_ns
                writer.max_timestamp = t_ns
        storage.channel_stats[cid] += 1
        writer.counts[cid] += 1
        self.counts[conn.topic] += 1
        if bio.tell() >= self.chunk_size_bytes or time.monotonic() >= self._chunk_deadline:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk (if it holds anything) and hand the file's bytes to the OS."""
        storage = self._storage
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()
        self._chunk_opened = time.monotonic()
        self._chunk_deadline = self._chunk_opened + self.max_chunk_age_s

    def poll(self) -> None:
        """Call periodically when idle: closes a chunk older than max_chunk_age_s."""
        if self._writer is not None and time.monotonic() - self._chunk_opened >= self.max_chunk_age_s:
            self.flush()
