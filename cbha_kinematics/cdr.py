"""Where the fields of a serialised (CDR) cbha_msgs/TubeLengths are, without building a message.

Pure (struct only): the one layout rule behind the fast TubeLengths decoders of the bag reader
(``bag.reader.decode_tube_lengths``) and of the nodes' raw subscriptions
(``nodes.common.decode_tube_lengths``).
"""

from __future__ import annotations

import struct

__all__ = ["tube_lengths_cdr_layout"]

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
