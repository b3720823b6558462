"""Writing rosbag2 bags (metadata v8, MCAP storage) that Jazzy's ``ros2 bag`` and Foxglove read.

``BagWriter`` writes the MCAP file with ``bag/mcap_file.ChunkedMcapWriter`` (the mcap library's public
record classes; the same bytes as the mcap ``Writer``, but its memory does not grow with the number of
chunks) and takes message definitions and RIHS01 hashes from the rosbags typestore (incl. cbha_msgs); it
adds what a recorder needs:

* one channel per (topic, type), added lazily, with the publishers' offered QoS profiles (YAML string,
  as rosbag2 v8 stores them) and ``topic_type_hash`` in the channel metadata, as Jazzy's rosbag2 writes;
* chunked storage with CRC-32s (zstd chunk compression or none, never per message);
* bounded loss on SIGKILL: a chunk is closed when it holds ``chunk_size_bytes`` or is older than
  ``max_chunk_age_s``, and the file is flushed to the OS after every chunk. A killed recorder loses at
  most the open chunk; ``cbha bag repair`` rebuilds summary, indexes and metadata.yaml. The summary's
  chunk indexes wait in an anonymous temporary file in the bag directory, so a long recording's memory
  stays flat (the mcap ``Writer`` held ~1 kB per chunk: +3.5 MB in 30 minutes of 0.5 s chunks);
* metadata.yaml (v8, ``bag/metadata.py``) and the MCAP 'rosbag2' metadata record on close; custom_data
  (e.g. the run's geometry parameters) in both, and as a side-car file written at open
  (``cbha_custom_data.yaml``) so a repaired bag still has it.

Only public APIs of mcap and rosbags are used, so an update of either cannot break recording silently.
Pure: no rclpy. The rclpy side (raw subscriptions) is ``cbha_kinematics.nodes.recorder_node``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import version
from io import BufferedWriter
from pathlib import Path
from types import TracebackType

import yaml
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime as RbQosTime

from cbha_kinematics.bag.mcap_file import ChunkedMcapWriter
from cbha_kinematics.bag.metadata import (
    CUSTOM_DATA_FILE,
    METADATA_VERSION,
    TopicRecord,
    bagfile_information,
    serialized,
    write_metadata_yaml,
)
from cbha_kinematics.bag.typestore import message_definition

__all__ = [
    "CUSTOM_DATA_FILE",
    "DEFAULT_CHUNK_SIZE_BYTES",
    "DEFAULT_MAX_CHUNK_AGE_S",
    "METADATA_VERSION",
    "BagTopic",
    "BagWriter",
    "qos_profile",
    "qos_yaml_v8",
]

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


def qos_yaml_v8(profiles: Sequence[Qos]) -> str:
    """Offered QoS profiles as rosbag2 v8 stores them: a YAML list string with the rmw enums as integers
    (history KEEP_LAST=1, reliability RELIABLE=1/BEST_EFFORT=2, durability TRANSIENT_LOCAL=1/VOLATILE=2,
    liveliness AUTOMATIC=1), durations as {sec, nsec}; '' for none (rosbag2_storage/qos.cpp)."""

    def dur(t: RbQosTime) -> dict[str, int]:
        return {"sec": int(t.sec), "nsec": int(t.nsec)}

    if not profiles:
        return ""
    return yaml.safe_dump(
        [
            {
                "history": int(q.history.value),
                "depth": int(q.depth),
                "reliability": int(q.reliability.value),
                "durability": int(q.durability.value),
                "deadline": dur(q.deadline),
                "lifespan": dur(q.lifespan),
                "liveliness": int(q.liveliness.value),
                "liveliness_lease_duration": dur(q.liveliness_lease_duration),
                "avoid_ros_namespace_conventions": bool(q.avoid_ros_namespace_conventions),
            }
            for q in profiles
        ],
        sort_keys=False,
        default_flow_style=False,
    ).strip()


@dataclass(frozen=True)
class BagTopic:
    """A (topic, type) channel of an open bag, as add_topic returns it."""

    id: int  # MCAP channel id
    topic: str
    msgtype: str
    digest: str  # RIHS01 type hash of the embedded definition
    offered_qos_profiles: str  # v8 YAML string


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
        self.mcap_path = self.path / f"{self.path.name}.mcap"
        self._file: BufferedWriter | None = None
        self._mcap: ChunkedMcapWriter | None = None
        self._schemas: dict[str, int] = {}  # msgtype -> schema id
        self._topics: dict[tuple[str, str], BagTopic] = {}
        self.counts: dict[str, int] = {}
        self._channel_counts: dict[int, int] = {}
        self._start_ns = 2**63 - 1
        self._end_ns = 0
        self._chunk_deadline = time.monotonic() + self.max_chunk_age_s

    # -- lifecycle ------------------------------------------------------------------------------
    def open(self) -> BagWriter:
        self.path.mkdir(parents=True)
        self._file = self.mcap_path.open("xb")
        self._mcap = ChunkedMcapWriter(
            self._file,
            chunk_size=self.chunk_size_bytes,
            compression="zstd" if self.compression == "zstd" else "",
            index_dir=self.path,
        )
        self._mcap.start(profile="ros2", library=f"cbha BagWriter (mcap {version('mcap')})")
        if self.custom_data:
            (self.path / CUSTOM_DATA_FILE).write_text(yaml.safe_dump(self.custom_data, sort_keys=True))
        self._file.flush()
        self._chunk_deadline = time.monotonic() + self.max_chunk_age_s
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._mcap is not None

    def close(self) -> dict[str, int]:
        """Finish the file (summary, indexes, rosbag2 metadata record) and write metadata.yaml; returns
        messages per topic."""
        if self._mcap is not None:
            writer, self._mcap = self._mcap, None
            topics = [
                TopicRecord(
                    t.topic, t.msgtype, "cdr", t.offered_qos_profiles, t.digest, self._channel_counts[t.id]
                )
                for t in self._topics.values()
            ]
            info = bagfile_information(
                self.mcap_path.name, topics, self._start_ns, self._end_ns, self.custom_data or None
            )
            writer.add_metadata("rosbag2", {"serialized_metadata": serialized(info)})
            writer.finish()
            assert self._file is not None
            self._file.close()
            write_metadata_yaml(self.path, info)
        return dict(self.counts)

    # -- channels and messages -----------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, offered_qos: Sequence[Qos] = ()) -> BagTopic:
        """Register (topic, type) with the publishers' offered QoS (idempotent per topic and type)."""
        if self._mcap is None:
            raise RuntimeError(f"bag {self.path} is not open")
        key = (topic, msgtype)
        found = self._topics.get(key)
        if found is not None:
            return found
        msgdef, rihs01 = message_definition(msgtype)
        schema_id = self._schemas.get(msgtype)
        if schema_id is None:
            encoding = "ros2idl" if msgdef.startswith("=" * 80 + "\nIDL: ") else "ros2msg"
            schema_id = self._schemas[msgtype] = self._mcap.register_schema(
                msgtype, encoding, msgdef.encode()
            )
        qos = qos_yaml_v8(list(offered_qos))
        channel_id = self._mcap.register_channel(
            topic, "cdr", schema_id, {"offered_qos_profiles": qos, "topic_type_hash": rihs01}
        )
        found = self._topics[key] = BagTopic(channel_id, topic, msgtype, rihs01, qos)
        self._channel_counts[channel_id] = 0
        self.counts.setdefault(topic, 0)
        return found

    def write(self, topic: str, msgtype: str, t_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized (CDR) message with log time ``t_ns`` (ns since epoch)."""
        conn = self._topics.get((topic, msgtype)) or self.add_topic(topic, msgtype)
        self.write_connection(conn, t_ns, data)

    def write_connection(self, conn: BagTopic, t_ns: int, data: bytes | memoryview) -> None:
        """Fast path for callers holding the BagTopic from add_topic() (publish time = log time)."""
        writer = self._mcap
        if writer is None:
            raise RuntimeError(f"bag {self.path} is not open")
        writer.add_message(conn.id, t_ns, data, t_ns)  # copied once, into the open chunk
        self._channel_counts[conn.id] += 1
        self.counts[conn.topic] += 1
        if t_ns < self._start_ns:
            self._start_ns = t_ns
        if t_ns > self._end_ns:
            self._end_ns = t_ns
        if time.monotonic() >= self._chunk_deadline:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk (if it holds anything) and hand the file's bytes to the OS."""
        if self._mcap is None:
            raise RuntimeError(f"bag {self.path} is not open")
        self._mcap.flush()
        self._chunk_deadline = time.monotonic() + self.max_chunk_age_s

    def poll(self) -> None:
        """Call periodically when idle: closes a chunk older than max_chunk_age_s."""
        if self._mcap is not None and time.monotonic() >= self._chunk_deadline:
            self.flush()
