"""metadata.yaml of a rosbag2 bag, version 8 (what Jazzy's rosbag2 reads), from what an MCAP file holds.

One home for the layout: the writer (on close) and repair (from a scan) both call ``bagfile_information``
and ``write_metadata_yaml``. Pure: no rclpy.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

__all__ = [
    "CUSTOM_DATA_FILE",
    "METADATA_VERSION",
    "TopicRecord",
    "bagfile_information",
    "serialized",
    "write_metadata_yaml",
]

METADATA_VERSION = 8  # Jazzy's rosbag2 reads v8 (offered_qos_profiles as a YAML string); v9 is post-Jazzy.
CUSTOM_DATA_FILE = "cbha_custom_data.yaml"  # side-car written at open: custom_data survives a SIGKILL


@dataclass(frozen=True)
class TopicRecord:
    """One topic as metadata.yaml lists it."""

    name: str
    msgtype: str
    serialization_format: str
    offered_qos_profiles: str  # the v8 YAML string, exactly as in the MCAP channel's metadata
    type_description_hash: str  # RIHS01
    message_count: int


def bagfile_information(
    file_name: str,
    topics: Sequence[TopicRecord],
    start_ns: int,
    end_ns: int,
    custom_data: Mapping[str, str] | None,
) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (v8) of a single-file MCAP bag.

    ``end_ns`` is the last message's log time; duration = end - start as rosbag2 writes it. Chunk
    compression is storage-internal in MCAP: rosbag2 lists compression_format/mode as ''.
    """
    count = sum(t.message_count for t in topics)
    if count == 0:
        start_ns = end_ns = 0
    duration = max(0, end_ns - start_ns)
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "relative_file_paths": [file_name],
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start_ns},
        "message_count": count,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msgtype,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": t.offered_qos_profiles,
                    "type_description_hash": t.type_description_hash,
                },
                "message_count": int(t.message_count),
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "files": [
            {
                "path": file_name,
                "starting_time": {"nanoseconds_since_epoch": start_ns},
                "duration": {"nanoseconds": duration},
                "message_count": count,
            }
        ],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": "rosbags",
    }


def serialized(info: Mapping[str, Any]) -> str:
    """The mapping as YAML text (the MCAP 'rosbag2' metadata record's serialized_metadata)."""
    return yaml.safe_dump(dict(info), sort_keys=False).strip()


def write_metadata_yaml(bag_dir: Path, info: Mapping[str, Any]) -> Path:
    """Write ``bag_dir/metadata.yaml`` atomically (temporary file + rename)."""
    path = bag_dir / "metadata.yaml"
    tmp = path.with_suffix(".yaml.tmp")
    tmp.write_text(yaml.safe_dump({"rosbag2_bagfile_information": dict(info)}, sort_keys=False))
    os.replace(tmp, path)
    return path
