"""cdr.tf_child_frame_ids: the child frames of a serialised TFMessage, as rclpy's decoder reads them."""

from __future__ import annotations

import random

import pytest
from geometry_msgs.msg import TransformStamped
from rclpy.serialization import deserialize_message, serialize_message
from tf2_msgs.msg import TFMessage

from cbha_kinematics.cdr import tf_child_frame_ids

NAMES = ["a", "ab", "abc", "abcd", "cbha/cbha_segment_1", "arm1/cbha_tip", "ünïcode", "x" * 37]


def _transform(rng: random.Random) -> TransformStamped:
    t = TransformStamped(child_frame_id=rng.choice(NAMES))
    t.header.frame_id = rng.choice([*NAMES, ""])
    t.header.stamp.sec, t.header.stamp.nanosec = rng.randint(-5, 2_000_000_000), rng.randint(0, 999_999_999)
    t.transform.translation.x, t.transform.translation.y = rng.uniform(-1, 1), rng.uniform(-1, 1)
    t.transform.rotation.w = rng.uniform(-1, 1)
    return t


@pytest.mark.parametrize("count", [0, 1, 2, 3, 5])
@pytest.mark.parametrize("seed", range(6))
def test_tf_child_frames_are_rclpys(count, seed):
    """Every padding of frame and child names (lengths 1-37, multi-byte UTF-8, empty frame_id) and 0-5
    transforms: the names equal those of rclpy's round trip; every truncation and big-endian CDR are
    refused (None: recorder_node then asks rclpy's decoder)."""
    rng = random.Random(seed * 100 + count)
    msg = TFMessage(transforms=[_transform(rng) for _ in range(count)])
    raw = serialize_message(msg)
    truth = [t.child_frame_id for t in deserialize_message(raw, TFMessage).transforms]
    assert tf_child_frame_ids(raw) == truth
    assert tf_child_frame_ids(memoryview(raw)) == truth
    for cut in range(len(raw)):
        assert tf_child_frame_ids(raw[:cut]) is None, cut
    assert tf_child_frame_ids(b"\x00\x00" + raw[2:]) is None  # big-endian: not this reader's


def test_a_child_frame_with_a_nul_or_bad_utf8_is_left_to_rclpy():
    raw = bytearray(serialize_message(TFMessage(transforms=[TransformStamped(child_frame_id="abcd")])))
    at = raw.find(b"abcd")
    assert tf_child_frame_ids(bytes(raw)) == ["abcd"]
    raw[at + 1] = 0
    assert tf_child_frame_ids(bytes(raw)) is None
    raw[at + 1] = 0xFF
    assert tf_child_frame_ids(bytes(raw)) is None
