"""fk_node publishes its three outputs per input as serialised CDR (fk_node.PoseTemplates): the bytes must
be exactly what rclpy's publish of the messages fk_node built before (TipPose, PoseStamped, /tf's
TFMessage, fields set one by one) sends, and decode (rclpy.serialization.deserialize_message) to exactly
those messages, for every frame name padding and for poses across the workspace.

The truth is built here the way fk_node built its messages before the change (``old_messages``), from the
core's float FK (kinematics.chain_frames, tilt_of_z_axis) and common.quaternion_of_rows; the node test
runs fk_node's real callback in-process (its publishers replaced by recorders of what is published) and
checks the composed /tf chain against the tip pose and the core's tip_transform.
"""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, TransformStamped
from helpers.frames import compose_transforms
from helpers.ros_env import REPO
from rclpy.serialization import deserialize_message, serialize_message
from tf2_msgs.msg import TFMessage

from cbha_kinematics import names
from cbha_kinematics.config import load_parameters, subtree
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import chain_frames, tilt_of_z_axis, tip_pose, tip_transform
from cbha_kinematics.nodes.common import quaternion_of_rows, tube_lengths_fields
from cbha_kinematics.nodes.fk_node import LengthsDecoder, PoseMessages, PoseTemplates
from cbha_msgs.msg import TipPose, TubeLengths

FRAMES = ["cbha_base", "a", "ab", "abc", "abcd", "arm1/cbha_base", "ünïcode", "x" * 37]
MOUNT_PITCH = 0.837758


def tf_frames(ns: str = "/cbha", segments: int = 2) -> list[tuple[str, str]]:
    chain = [names.BASE_FRAME] + [names.segment_frame(k, segments) for k in range(1, segments + 1)]
    return [(names.frame(p, ns), names.frame(c, ns)) for p, c in itertools.pairwise(chain)]


def old_messages(lengths, geometry, sec, nanosec, frame, tip_child, frames):
    """TipPose, PoseStamped and TFMessage as fk_node set them field by field before PoseTemplates."""
    segments, R, position = chain_frames(lengths, geometry)
    axis = (R[2], R[5], R[8])
    tip = TipPose(child_frame_id=tip_child)
    tip.header.stamp.sec, tip.header.stamp.nanosec = sec, nanosec
    tip.header.frame_id = frame
    tip.theta_x, tip.theta_y = tilt_of_z_axis(*axis)
    tip.position.x, tip.position.y, tip.position.z = position
    tip.z_axis.x, tip.z_axis.y, tip.z_axis.z = axis
    stamped = PoseStamped()
    stamped.header = tip.header
    stamped.pose.position.x, stamped.pose.position.y, stamped.pose.position.z = position
    o = stamped.pose.orientation
    o.x, o.y, o.z, o.w = quaternion_of_rows(*R)
    tf = TFMessage(transforms=[TransformStamped(child_frame_id=c) for _, c in frames])
    for msg_k, (parent, _), (R_k, p_k) in zip(tf.transforms, frames, segments, strict=True):
        msg_k.header.frame_id = parent
        msg_k.header.stamp = tip.header.stamp
        t, q = msg_k.transform.translation, msg_k.transform.rotation
        t.x, t.y, t.z = p_k
        q.x, q.y, q.z, q.w = quaternion_of_rows(*R_k)
    return tip, stamped, tf


def new_outputs(outputs, lengths, geometry, sec, nanosec):
    """What fk_node.on_lengths publishes through ``outputs`` (PoseTemplates or PoseMessages)."""
    segments, R, position = chain_frames(lengths, geometry)
    axis = (R[2], R[5], R[8])
    return (outputs.tip(sec, nanosec, tilt_of_z_axis(*axis), position, axis),
            outputs.stamped(sec, nanosec, position, quaternion_of_rows(*R)),
            outputs.tf(sec, nanosec, [(p_k, quaternion_of_rows(*R_k)) for R_k, p_k in segments]))


def same_but_padding(raw: bytes, truth: bytes, padding: list[int]) -> bool:
    """``raw`` is ``truth`` (rclpy's serialisation) byte for byte but at ``padding`` (rclpy leaves CDR
    padding uninitialised: two serialisations of one message can differ there; PoseTemplates zero it)."""
    pad = set(padding)
    keep = [i for i in range(len(truth)) if i not in pad]
    return len(raw) == len(truth) and bytes(raw[i] for i in keep) == bytes(truth[i] for i in keep)


def test_the_templates_padding_is_zero():
    """The bytes are compared with rclpy's outside the CDR padding because rclpy's serialiser leaves the
    padding uninitialised (this module's first version compared two rclpy serialisations of equal messages
    byte for byte and failed once in five module runs); the templates' padding is zero: their bytes are
    deterministic."""
    geometry = ManipulatorGeometry.default()
    templates = PoseTemplates("cbha_base", "cbha_tip", tf_frames())
    assert all(templates.padding), "frame names of 10 and 9 bytes with their NULs: every message has padding"
    outputs = new_outputs(templates, geometry.home_lengths(), geometry, 5, 6)
    for raw, padding in zip(outputs, templates.padding, strict=True):
        assert all(raw[i] == 0 for i in padding)
    assert deserialize_message(outputs[0], TipPose).header.stamp.nanosec == 6


def test_a_frame_rclpy_would_serialise_otherwise_is_refused():
    """A frame name with a NUL: rclpy's C string stops there, these bytes would not: the construction check
    refuses the templates (fk_node then publishes the messages)."""
    with pytest.raises(ValueError, match="serialised pose templates"):
        PoseTemplates("a\x00b", "cbha_tip", tf_frames())


def poses(geometry: ManipulatorGeometry, rng: random.Random, count: int) -> list[list[float]]:
    """The straight pose, each tube at a limit with the others at home, and random lengths in the limits."""
    home = list(geometry.home_lengths())
    result = [home]
    for i in range(geometry.tube_count):
        for limit in (geometry.lower[i], geometry.upper[i]):
            result.append([*home[:i], float(limit), *home[i + 1:]])
    result += [[rng.uniform(lo, hi) for lo, hi in zip(geometry.lower, geometry.upper, strict=True)]
               for _ in range(count)]
    return result


@pytest.mark.parametrize("frame", FRAMES)
@pytest.mark.parametrize("mounted", [False, True], ids=["default_geometry", "robotino_mount"])
def test_templates_are_the_serialised_old_messages(frame, mounted):
    geometry = ManipulatorGeometry.default()
    if mounted:
        geometry = ManipulatorGeometry.from_parameters({"mount_pitch_rad": MOUNT_PITCH,
                                                        "torsion_free": False})
    rng = random.Random(len(frame) * 7 + mounted)
    frames = tf_frames()
    tip_child = names.frame(names.TIP_FRAME, "/cbha")
    templates = PoseTemplates(frame, tip_child, frames)
    messages = PoseMessages(frame, tip_child, frames)
    for lengths in poses(geometry, rng, 20):
        sec, nanosec = rng.choice([0, 1, 1_798_000_000, 2**31 - 1, -5]), rng.randint(0, 999_999_999)
        truth = old_messages(lengths, geometry, sec, nanosec, frame, tip_child, frames)
        got = new_outputs(templates, lengths, geometry, sec, nanosec)
        for raw, msg, padding in zip(got, truth, templates.padding, strict=True):
            assert isinstance(raw, bytes)
            assert deserialize_message(raw, type(msg)) == msg, (type(msg).__name__, lengths)
            assert same_but_padding(raw, serialize_message(msg), padding), (type(msg).__name__, lengths)
        # the messages path (the fallback) sets the same fields
        fallback = new_outputs(messages, lengths, geometry, sec, nanosec)
        for msg, expected, padding in zip(fallback, truth, templates.padding, strict=True):
            assert msg == expected
            assert same_but_padding(serialize_message(msg), serialize_message(expected), padding)


@pytest.mark.parametrize("segments", [0, 1, 2, 3])
def test_templates_follow_the_tf_chain_length(segments):
    """A chain of 0-3 transforms (publish_tf false: none): each transform's stamp and doubles found."""
    frames = tf_frames(segments=segments)
    templates = PoseTemplates("cbha_base", "cbha_tip", frames)
    transforms = [((0.1 * k, -0.2, 0.3 + k), (0.0, math.sin(0.1 * k), 0.0, math.cos(0.1 * k)))
                  for k in range(segments)]
    raw = templates.tf(17, 42, transforms)
    msg = deserialize_message(raw, TFMessage)
    assert [(t.header.frame_id, t.child_frame_id) for t in msg.transforms] == frames
    for t, (p, q) in zip(msg.transforms, transforms, strict=True):
        assert (t.header.stamp.sec, t.header.stamp.nanosec) == (17, 42)
        tr, rot = t.transform.translation, t.transform.rotation
        assert (tr.x, tr.y, tr.z) == p and (rot.x, rot.y, rot.z, rot.w) == q


class _Recorder:
    """Stands in for a publisher: keeps what fk_node publishes."""

    def __init__(self) -> None:
        self.published: list[bytes] = []

    def publish(self, msg) -> None:
        self.published.append(msg)


@pytest.fixture
def fk_node_in_process(ros_domain, tmp_path):
    import rclpy

    from cbha_kinematics.cli.process_group import write_overrides_file
    from cbha_kinematics.nodes.fk_node import FkNode

    # realtime_priority 0: config/cbha.yaml gives fk_node SCHED_FIFO 40, which in this process would make
    # pytest and every process the later tests start (busy loops too) real-time (conftest's guard). In a
    # file section of fk_node's own: a plain -p loses against the node's section of config/cbha.yaml.
    normal = write_overrides_file(tmp_path / "fk_normal.yaml", "fk_node", {"realtime_priority": 0})
    context_args = ["--ros-args", "--params-file", str(REPO / "config/cbha.yaml"), "--params-file",
                    str(normal), "-p", "max_stamp_age_s:=1e10", "-p",
                    f"geometry.mount_pitch_rad:={MOUNT_PITCH}"]
    rclpy.init(args=context_args, domain_id=ros_domain)
    node = FkNode()
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


@pytest.mark.ros
def test_fk_nodes_callback_publishes_the_old_messages_bytes(fk_node_in_process):
    """fk_node's measured-lengths callback itself (raw TubeLengths in): bytes on each of its three
    publishers, equal to the serialised old messages of the input's lengths, stamp and frame; the world ->
    base -> segments chain composes to the published tip pose (<= 1e-9 m) and to the core's tip_transform."""
    node = fk_node_in_process
    params = subtree(load_parameters("fk_node", REPO / "config/cbha.yaml"), "geometry")
    geometry = ManipulatorGeometry.from_parameters({**params, "mount_pitch_rad": MOUNT_PITCH})
    assert np.array_equal(node.geometry.base_transform, geometry.base_transform)
    pubs = {name: _Recorder() for name in ("pose_pub", "pose_stamped_pub", "tf_pub")}
    for name, recorder in pubs.items():
        setattr(node, name, recorder)
    frames = tf_frames(node.get_namespace())
    tip_child = names.frame(names.TIP_FRAME, node.get_namespace())
    rng = random.Random(11)
    inputs = poses(geometry, rng, 30)
    sent = []
    for i, lengths in enumerate(inputs):
        msg = TubeLengths(lengths=lengths)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 3000 + i, 7 * i
        msg.header.frame_id = ["cbha/cbha_base", "other_frame", "ü"][i % 3]  # frames come from the input
        node.on_lengths(serialize_message(msg))
        sent.append(msg)
    assert node.published == len(inputs) and sum(node.rejected.values()) == 0
    mount = geometry.base_transform
    for k, (msg, tip_raw, stamped_raw, tf_raw) in enumerate(zip(
            sent, pubs["pose_pub"].published, pubs["pose_stamped_pub"].published, pubs["tf_pub"].published,
            strict=True)):
        stamp, frame = msg.header.stamp, msg.header.frame_id
        truth = old_messages(list(msg.lengths), geometry, stamp.sec, stamp.nanosec, frame, tip_child, frames)
        padding = node._outputs[frame].padding
        for raw, expected, pad in zip((tip_raw, stamped_raw, tf_raw), truth, padding, strict=True):
            assert isinstance(raw, bytes) and deserialize_message(raw, type(expected)) == expected
            assert same_but_padding(raw, serialize_message(expected), pad), (k, type(expected).__name__)
        tip = deserialize_message(tip_raw, TipPose)
        chain = mount @ compose_transforms(deserialize_message(tf_raw, TFMessage).transforms)
        position = np.array([tip.position.x, tip.position.y, tip.position.z])
        assert np.max(np.abs(chain[:3, 3] - position)) <= 1e-9, k
        lengths = list(msg.lengths)
        np.testing.assert_allclose(position, tip_transform(lengths, geometry)[:3, 3], rtol=0, atol=1e-12)
        np.testing.assert_allclose([tip.theta_x, tip.theta_y, *position], tip_pose(lengths, geometry),
                                   rtol=0, atol=1e-12)


def _tube_lengths(frame: str, lengths: list[float], sec: int = 1_798_000_000, nanosec: int = 5) -> bytes:
    msg = TubeLengths(lengths=lengths)
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.header.frame_id = frame
    return serialize_message(msg)


def test_the_inputs_struct_decodes_as_tube_lengths_fields(monkeypatch):
    """fk_node's LengthsDecoder (one struct call for the layout of the input before) returns what
    common.tube_lengths_fields returns, for each input of a stream that changes its frame name (every
    padding, same size but other bytes, multi-byte UTF-8), its tube count (0, 1, 6, 7; a longer frame with
    fewer tubes of the same total size), its stamps, or carries bytes after the lengths; an empty frame
    name goes to rclpy's decoder, as before."""
    rng = random.Random(3)
    raws = []
    for frame in ["cbha/cbha_base", "cbha/cbha_basf", "a", "ab", "abc", "abcd", "ünïcode", ""]:
        for count in (6, 6, 0, 1, 7, 6):
            raws.append(_tube_lengths(frame, [rng.uniform(0.08, 0.13) for _ in range(count)],
                                      rng.randint(-5, 2**31 - 1), rng.randint(0, 999_999_999)))
    same_size = [_tube_lengths("a" * 4, [0.1] * 6), _tube_lengths("a" * 12, [0.1] * 5)]
    assert len(same_size[0]) == len(same_size[1])
    raws += same_size * 2
    raws.append(raws[0] + b"\0" * 8)  # bytes after the lengths
    raws.append(raws[0])
    import cbha_kinematics.nodes.fk_node as fk_node

    general = []  # the inputs the decoder left to tube_lengths_fields
    monkeypatch.setattr(fk_node, "tube_lengths_fields",
                        lambda raw: general.append(raw) or tube_lengths_fields(raw))
    decode = LengthsDecoder()
    for i, raw in enumerate(raws):
        expected = tube_lengths_fields(raw)
        got = decode(raw)
        assert got == expected, i
        assert type(got[3]) is tuple and all(type(v) is float for v in got[3])
    fast = len(raws) - len(general)
    assert fast >= 8, f"the struct read only {fast} of {len(raws)} inputs"
    assert raws[0] + b"\0" * 8 in general
