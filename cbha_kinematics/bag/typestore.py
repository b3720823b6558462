"""A rosbags typestore for ROS 2 Jazzy with the cbha_msgs types registered from their .msg files.

The .msg files are found in the source tree (``cbha_msgs/msg``) or, on an installed workspace, in
``share/cbha_msgs/msg`` through the ament index. Pure: no rclpy.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

MSG_PACKAGE = "cbha_msgs"


def msg_dir() -> Path:
    """Directory holding cbha_msgs' .msg files (CBHA_MSGS_DIR overrides)."""
    env = os.environ.get("CBHA_MSGS_DIR")
    if env:
        path = Path(env)
        if not path.is_dir():
            raise FileNotFoundError(f"CBHA_MSGS_DIR={env} is not a directory")
        return path
    source = Path(__file__).resolve().parents[2] / MSG_PACKAGE / "msg"
    if any(source.glob("*.msg")):
        return source
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory(MSG_PACKAGE)) / "msg"
    except Exception as exc:
        raise FileNotFoundError(
            f"cannot find the {MSG_PACKAGE} .msg files: not in {source} and {MSG_PACKAGE} is not installed"
        ) from exc
    if not any(share.glob("*.msg")):
        raise FileNotFoundError(f"no .msg files in {share}")
    return share


def cbha_type_definitions(directory: Path | None = None) -> dict[str, str]:
    """ROS type name -> .msg text for every cbha_msgs message (e.g. 'cbha_msgs/msg/TubeLengths')."""
    directory = directory or msg_dir()
    return {f"{MSG_PACKAGE}/msg/{path.stem}": path.read_text() for path in sorted(directory.glob("*.msg"))}


@lru_cache(maxsize=1)
def jazzy_typestore() -> Typestore:
    """ROS 2 Jazzy typestore (std/geometry/sensor/visualization/diagnostic msgs) + cbha_msgs."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for name, text in cbha_type_definitions().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def message_definition(msgtype: str) -> tuple[str, str]:
    """(ros2msg definition text with dependencies, RIHS01 hash) of a type, as embedded in MCAP."""
    store = jazzy_typestore()
    if msgtype not in store.fielddefs:
        raise ValueError(f"unknown message type {msgtype!r}: not in the Jazzy typestore nor in {MSG_PACKAGE}")
    text, _ = store.generate_msgdef(msgtype, ros_version=2)
    return text, store.hash_rihs01(msgtype)
