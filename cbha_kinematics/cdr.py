"""Where the fields of serialised (CDR) messages are, without building a message.

Pure (struct only): the one layout rule behind the fast TubeLengths decoders of the bag reader
(``bag.reader.decode_tube_lengths``) and of the nodes' raw subscriptions
(``nodes.common.decode_tube_lengths``); the child frames of a tf2_msgs/TFMessage (``tf_child_frame_ids``,
recorder_node's filter of the global /tf); ``CdrTemplate``, the writer of fk_node's serialised outputs.
"""

from __future__ import annotations

import struct

__all__ = ["CdrTemplate", "tf_child_frame_ids", "tube_lengths_cdr_layout"]

_HEAD = struct.Struct("<iII")  # header.stamp.sec, .nanosec, frame_id length (with its NUL)
_U32 = struct.Struct("<I")


def tube_lengths_cdr_layout(raw: bytes | memoryview) -> tuple[int, int, int, int, int] | None:
    """Where the fields of a little-endian CDR cbha_msgs/TubeLengths are: (stamp.sec, stamp.nanosec, end of
    header.frame_id's bytes (with its NUL), length count, offset of the first length), or None for
    anything but plain little-endian CDR or a truncated buffer.

    Layout (XCDR1, alignment counted from the end of the 4-byte encapsulation header): int32 sec, uint32
    nanosec, string (uint32 length with the NUL, bytes), padding to 4, uint32 count, padding to 8, doubles.
    """
    if len(raw) < 20 or raw[0] != 0 or raw[1] != 1:
        return None
    sec, nsec, slen = _HEAD.unpack_from(raw, 4)
    frame_end = 16 + slen  # past frame_id (its bytes include the NUL)
    o = 4 + ((frame_end - 4 + 3) & ~3)  # CDR aligns relative to the end of the 4-byte encapsulation header
    if o + 4 > len(raw):
        return None
    (n,) = _U32.unpack_from(raw, o)
    o += 4
    if n:
        o = 4 + ((o - 4 + 7) & ~7)
    if o + 8 * n > len(raw):
        return None
    return sec, nsec, frame_end, n, o


def _cdr_string_end(raw: bytes | memoryview, o: int) -> tuple[int, int] | None:
    """(start, end) of the bytes of the CDR string whose uint32 length (with its NUL) is at ``o`` (4-aligned
    already), end past the NUL; None if truncated, empty (0 is not a CDR string) or not NUL-terminated."""
    if o + 4 > len(raw):
        return None
    (n,) = _U32.unpack_from(raw, o)
    start, end = o + 4, o + 4 + n
    if n == 0 or end > len(raw) or raw[end - 1] != 0:
        return None
    return start, end


def tf_child_frame_ids(raw: bytes | memoryview) -> list[str] | None:
    """The child_frame_id of every transform of a little-endian CDR tf2_msgs/TFMessage, in order, or None
    for anything but plain little-endian CDR, a truncated buffer or a name that is not a CDR string of
    UTF-8 without NULs (then rclpy's decoder is the judge).

    Layout (XCDR1, alignment from the end of the encapsulation header): uint32 count; per
    geometry_msgs/TransformStamped: int32 sec, uint32 nanosec, string frame_id, padding to 4, string
    child_frame_id, padding to 8, 3 + 4 doubles (translation, rotation).
    """
    if len(raw) < 8 or raw[0] != 0 or raw[1] != 1:
        return None
    (count,) = _U32.unpack_from(raw, 4)
    o = 8
    children = []
    for _ in range(count):
        o = 4 + ((o - 4 + 3) & ~3)
        frame = _cdr_string_end(raw, o + 8)  # after the stamp
        if frame is None:
            return None
        o = 4 + ((frame[1] - 4 + 3) & ~3)
        child = _cdr_string_end(raw, o)
        if child is None:
            return None
        name = bytes(raw[child[0]:child[1] - 1])
        if b"\0" in name:
            return None
        try:
            children.append(name.decode())
        except UnicodeDecodeError:
            return None
        o = 4 + ((child[1] - 4 + 7) & ~7) + 56  # the transform: 7 doubles
        if o > len(raw):
            return None
    return children


class CdrTemplate:
    """A little-endian XCDR1 message written field by field, for messages whose strings are fixed and whose
    numbers change: ``stamp`` and ``doubles`` reserve zeroed fields and return their offsets, which the
    user fills with ``struct.pack_into`` on ``data`` (fk_node.PoseTemplates). Padding is zeroed (rclpy's
    serialiser leaves it uninitialised); alignment counts from the end of the 4-byte encapsulation
    header, as in ``tube_lengths_cdr_layout``.
    """

    def __init__(self) -> None:
        self.data = bytearray(b"\x00\x01\x00\x00")  # CDR_LE, no options
        self.padding: list[int] = []  # offsets of the padding bytes (for comparisons that skip them)

    def _align(self, size: int) -> None:
        pad = -(len(self.data) - 4) % size
        self.padding.extend(range(len(self.data), len(self.data) + pad))
        self.data += bytes(pad)

    def uint32(self, value: int) -> None:
        self._align(4)
        self.data += _U32.pack(value)

    def string(self, text: str) -> None:
        raw = text.encode() + b"\0"
        self.uint32(len(raw))
        self.data += raw

    def stamp(self) -> int:
        """builtin_interfaces/Time (int32 sec, uint32 nanosec), zeroed: its offset."""
        self._align(4)
        at = len(self.data)
        self.data += bytes(8)
        return at

    def doubles(self, count: int) -> int:
        """``count`` consecutive float64 fields, zeroed: the offset of the first."""
        self._align(8)
        at = len(self.data)
        self.data += bytes(8 * count)
        return at
