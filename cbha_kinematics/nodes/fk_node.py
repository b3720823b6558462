"""fk_node: measured tube lengths -> tip pose (TipPose + PoseStamped) and backbone markers.

Thin node: every formula is in the core (``geometry.validate_plausible_lengths``, ``stamps.stamp_problem``,
``kinematics.tip_transform``, ``kinematics.tilt_from_z_axis`` (chi = tip_pose from that one frame),
``kinematics.backbone_points``, ``kinematics.tube_points``). The pose is published for every valid input
(plausible lengths, stamp within ``max_stamp_age_s`` / ``max_future_stamp_s`` of the node clock), with
the input's header stamp, so latency is measurable end to end; markers are published from a timer at
``marker_rate_hz`` (newest valid input only), so visualisation never loads the hot path.

The per-input outputs are published as serialised CDR written from templates (``PoseTemplates``): the
bytes of the same messages, without building rclpy messages per input (docs/performance.md, sixth round).

QoS: TipPose, PoseStamped and the markers are all published RELIABLE (``common.STREAM_QOS``). A reliable
publisher matches both reliable subscribers (the recorder, RViz's default) and best-effort ones
(Foxglove, ``VISUALIZATION_QOS``); a best-effort publisher would be invisible to the recorder.
"""

from __future__ import annotations

import itertools
import math
import operator
import struct
import time
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Point, PoseStamped, TransformStamped
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import ColorRGBA, Header
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from cbha_kinematics import names
from cbha_kinematics.cdr import CdrTemplate, tube_lengths_cdr_layout
from cbha_kinematics.geometry import finite_array, plausible_limits, validate_plausible_lengths
from cbha_kinematics.kinematics import backbone_and_tube_points, chain_frames, tilt_of_z_axis
from cbha_kinematics.nodes.common import (
    DIAGNOSTICS_QOS,
    SOURCE_CHECK_PERIOD_S,
    TF_QOS,
    TF_STATIC_QOS,
    accept_parameter_changes,
    apply_realtime_priority,
    declare_geometry,
    declare_parameters,
    diagnostic_array,
    diagnostic_status,
    guard_clock,
    node_parameters,
    publisher_nodes,
    quaternion_of_rows,
    rotation_to_quaternion,
    run_node,
    single_source_problem,
    stream_qos,
    tube_lengths_fields,
)
from cbha_kinematics.stamps import stamp_problem
from cbha_msgs.msg import TipPose, TubeLengths

NODE_NAME = names.FK_NODE

PARAMETERS = node_parameters(NODE_NAME)  # schema/fk_node.yaml (all read at start)

# Marker look (RViz/Foxglove): line widths and sphere diameter [m], colours RGBA.
BACKBONE_WIDTH_M = 0.004
TUBE_WIDTH_M = 0.002
PLATE_DIAMETER_M = 0.02
SEGMENT_COLORS = (ColorRGBA(r=0.1, g=0.5, b=1.0, a=1.0), ColorRGBA(r=1.0, g=0.5, b=0.1, a=1.0))
TUBE_COLORS = (ColorRGBA(r=0.55, g=0.75, b=1.0, a=0.8), ColorRGBA(r=1.0, g=0.75, b=0.55, a=0.8))  # segment
PLATE_COLOR = ColorRGBA(r=0.2, g=0.8, b=0.2, a=1.0)

# build_markers: a marker's stamp (sec, nanosec) in CDR, and the sentinels that find its fields in the bytes.
_STAMP = struct.Struct("<iI")
_SENTINEL_SEC, _SENTINEL_NSEC = 0x5EC0_0000, 0x3B9A_0000


def _sentinel_point(index: int) -> tuple[float, float, float]:
    return -1.0e300 - index, 7.0e299 + index, -3.3e299 - index


# The per-input outputs as serialised CDR (PoseTemplates): a stamp, and the doubles of TipPose (theta_x,
# theta_y, position, z_axis) and of a Pose / Transform (position or translation, then the quaternion).
_TIP_DOUBLES = struct.Struct("<8d")
_POSE_DOUBLES = struct.Struct("<7d")


class PoseMessages:
    """fk_node's three outputs of one input as rclpy messages (reused: publish serialises at once):
    TipPose and PoseStamped with header frame ``frame``, the TipPose's child frame ``tip_child``, and /tf's
    TFMessage of the transforms ``tf_frames`` (parent, child), all stamped with the input's stamp.

    The reference for ``PoseTemplates`` (and its fallback): the fields as fk_node has always set them."""

    def __init__(self, frame: str, tip_child: str, tf_frames: Sequence[tuple[str, str]]) -> None:
        self._tip = TipPose(child_frame_id=tip_child)
        self._tip.header.frame_id = frame
        self._pose = PoseStamped()
        self._pose.header.frame_id = frame
        transforms = [TransformStamped(header=Header(frame_id=parent), child_frame_id=child)
                      for parent, child in tf_frames]
        self._tf = TFMessage(transforms=transforms)

    def tip(self, sec: int, nanosec: int, tilt: Sequence[float], position: Sequence[float],
            axis: Sequence[float]) -> TipPose:
        tip = self._tip
        tip.header.stamp.sec, tip.header.stamp.nanosec = sec, nanosec
        tip.theta_x, tip.theta_y = tilt
        tip.position.x, tip.position.y, tip.position.z = position
        tip.z_axis.x, tip.z_axis.y, tip.z_axis.z = axis
        return tip

    def stamped(self, sec: int, nanosec: int, position: Sequence[float],
                quaternion: Sequence[float]) -> PoseStamped:
        stamped = self._pose
        stamped.header.stamp.sec, stamped.header.stamp.nanosec = sec, nanosec
        stamped.pose.position.x, stamped.pose.position.y, stamped.pose.position.z = position
        o = stamped.pose.orientation
        o.x, o.y, o.z, o.w = quaternion
        return stamped

    def tf(self, sec: int, nanosec: int,
           transforms: Sequence[tuple[Sequence[float], Sequence[float]]]) -> TFMessage:
        """``transforms``: (translation, quaternion x, y, z, w) per transform, in the order of tf_frames."""
        for msg_k, (p_k, q_k) in zip(self._tf.transforms, transforms, strict=True):
            msg_k.header.stamp.sec, msg_k.header.stamp.nanosec = sec, nanosec
            t, q = msg_k.transform.translation, msg_k.transform.rotation
            t.x, t.y, t.z = p_k
            q.x, q.y, q.z, q.w = q_k
        return self._tf


class PoseTemplates:
    """``PoseMessages``' three outputs as serialised CDR bytes (Publisher.publish takes bytes): each message
    is written once (``cdr.CdrTemplate``: its frame names, zeroed numbers) and each input writes its
    stamp(s) and doubles into those bytes (docs/performance.md, sixth round). Every field of the three
    messages is a frame name, a stamp or one of those doubles.

    The bytes are rclpy's serialisation of the messages in every byte but the CDR padding (zero here;
    rclpy leaves it uninitialised, so two serialisations of one message can differ there) and decode to
    the same messages: checked at construction for a probe pose (distinct values everywhere; ValueError
    otherwise, and fk_node then publishes the messages) and in test_fk_bytes for poses and frame names.
    """

    def __init__(self, frame: str, tip_child: str, tf_frames: Sequence[tuple[str, str]]) -> None:
        # TipPose: header (stamp, frame_id), child_frame_id, theta_x, theta_y, position, z_axis
        tip = CdrTemplate()
        tip_stamp = tip.stamp()
        tip.string(frame)
        tip.string(tip_child)
        self._tip, self._tip_at = tip.data, (tip_stamp, tip.doubles(8))
        stamped = CdrTemplate()  # PoseStamped: header, pose (position, orientation)
        stamped_stamp = stamped.stamp()
        stamped.string(frame)
        self._stamped, self._stamped_at = stamped.data, (stamped_stamp, stamped.doubles(7))
        tf = CdrTemplate()  # TFMessage: sequence of TransformStamped (header, child_frame_id, transform)
        tf.uint32(len(tf_frames))
        self._tf_at = []
        for parent, child in tf_frames:
            at = tf.stamp()
            tf.string(parent)
            tf.string(child)
            self._tf_at.append((at, tf.doubles(7)))
        self._tf = tf.data
        self.padding = (tip.padding, stamped.padding, tf.padding)
        self._check(PoseMessages(frame, tip_child, tf_frames), len(tf_frames))

    def _check(self, messages: PoseMessages, n: int) -> None:
        """The bytes of a probe pose (distinct values everywhere) must decode to the messages."""
        values = [0.1 + 0.01 * i for i in range(8 + 7 * (n + 1))]
        tip = (values[:2], values[2:5], values[5:8])
        pose = (values[8:11], values[11:15])
        tf = [(values[15 + 7 * k:18 + 7 * k], values[18 + 7 * k:22 + 7 * k]) for k in range(n)]
        sec, nanosec = 1_234_567, 890_123_456
        checks = ((self.tip(sec, nanosec, *tip), messages.tip(sec, nanosec, *tip)),
                  (self.stamped(sec, nanosec, *pose), messages.stamped(sec, nanosec, *pose)),
                  (self.tf(sec, nanosec, tf), messages.tf(sec, nanosec, tf)))
        try:
            same = all(deserialize_message(raw, type(msg)) == msg for raw, msg in checks)
        except Exception as exc:  # rclpy's decoder refusing the bytes is the same verdict
            raise ValueError(f"fk_node: serialised pose templates refused by rclpy's decoder: {exc}") from exc
        if not same:
            raise ValueError("fk_node: serialised pose templates decode to other messages than rclpy's")

    def tip(self, sec: int, nanosec: int, tilt: Sequence[float], position: Sequence[float],
            axis: Sequence[float]) -> bytes:
        data = self._tip
        stamp_at, doubles_at = self._tip_at
        _STAMP.pack_into(data, stamp_at, sec, nanosec)
        _TIP_DOUBLES.pack_into(data, doubles_at, *tilt, *position, *axis)
        return bytes(data)

    def stamped(self, sec: int, nanosec: int, position: Sequence[float],
                quaternion: Sequence[float]) -> bytes:
        data = self._stamped
        stamp_at, doubles_at = self._stamped_at
        _STAMP.pack_into(data, stamp_at, sec, nanosec)
        _POSE_DOUBLES.pack_into(data, doubles_at, *position, *quaternion)
        return bytes(data)

    def tf(self, sec: int, nanosec: int,
           transforms: Sequence[tuple[Sequence[float], Sequence[float]]]) -> bytes:
        data = self._tf
        for (stamp_at, doubles_at), (p_k, q_k) in zip(self._tf_at, transforms, strict=True):
            _STAMP.pack_into(data, stamp_at, sec, nanosec)
            _POSE_DOUBLES.pack_into(data, doubles_at, *p_k, *q_k)
        return bytes(data)


class LengthsDecoder:
    """``common.tube_lengths_fields`` of a raw TubeLengths, in one ``struct`` call for the layout of the input
    before it: an input of the same size, frame name (its length prefix and bytes) and tube count as the one
    that made the struct has its fields at the same offsets (``cdr.tube_lengths_cdr_layout``), which are
    then read at once; any other input goes through ``tube_lengths_fields`` and makes the struct anew.
    """

    def __init__(self) -> None:
        self._struct: struct.Struct | None = None
        self._frame_bytes = b""  # header.frame_id's uint32 length and bytes (with the NUL)
        self._frame = ""
        self._count = 0

    def __call__(self, raw: bytes) -> tuple[int, int, str, tuple[float, ...]]:
        fast = self._struct
        if fast is not None and len(raw) == fast.size:
            fields = fast.unpack(raw)  # encapsulation, sec, nanosec, frame (length + bytes), count, lengths
            if fields[0] == b"\x00\x01" and fields[3] == self._frame_bytes and fields[4] == self._count:
                return fields[1], fields[2], self._frame, fields[5:]
        decoded = tube_lengths_fields(raw)
        self._learn(raw, decoded)
        return decoded

    def _learn(self, raw: bytes, decoded: tuple[int, int, str, tuple[float, ...]]) -> None:
        """The struct for ``raw``'s layout, if ``tube_lengths_fields`` decoded it with the plain CDR reader
        (not rclpy's) and nothing follows the lengths; else none."""
        self._struct = None
        layout = tube_lengths_cdr_layout(raw)
        if layout is None:
            return
        _, _, frame_end, count, first = layout
        if not count or frame_end == 16:
            return
        try:
            if raw[16:frame_end - 1].decode() != decoded[2]:
                return
        except UnicodeDecodeError:
            return
        count_at = 4 + ((frame_end - 4 + 3) & ~3)  # as tube_lengths_cdr_layout aligns it
        fmt = f"<2s2xiI{frame_end - 12}s{count_at - frame_end}xI{first - count_at - 4}x{count}d"
        if struct.calcsize(fmt) != len(raw):
            return
        self._struct = struct.Struct(fmt)
        self._frame_bytes, self._frame, self._count = bytes(raw[12:frame_end]), decoded[2], count


# Reasons an input is rejected (diagnostics counter keys).
REJECT_REASONS = ("wrong_size", "non_finite", "invalid", "old_stamp", "future_stamp", "fk_error")


def _color(index: int, colors: tuple[ColorRGBA, ...] = SEGMENT_COLORS) -> ColorRGBA:
    return colors[index % len(colors)]


class FkNode(Node):
    """Measured TubeLengths -> TipPose, PoseStamped (every input) and MarkerArray (at marker_rate_hz)."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME, namespace=names.DEFAULT_NAMESPACE)
        self.geometry = declare_geometry(self)
        p = declare_parameters(self, PARAMETERS)
        accept_parameter_changes(self, PARAMETERS)  # all read-only: refused with the reason
        self.points_per_segment = int(p["backbone_points_per_segment"])
        self.throttle_s = float(p["log_throttle_s"])
        self.tube_count = int(self.geometry.tube_count)
        self.frame_id = str(p["frame_id"])
        self.max_stamp_age_s = float(p["max_stamp_age_s"])
        self.max_future_stamp_s = float(p["max_future_stamp_s"])
        # (lower, upper) per tube of the plausibility rule, for the check of a good input in plain floats;
        # any input outside them takes the validating path that names the reason.
        lower, upper = plausible_limits(self.geometry)
        positive = lower.min() > 0
        self._lower = tuple(lower.tolist()) if positive else ()
        self._upper = tuple(upper.tolist()) if positive else ()
        self._decode = LengthsDecoder()
        self._offsets = self.geometry.tube_length_offset_m if self.geometry.has_length_offsets else None

        qos = stream_qos(self)  # deep queues under sim time
        self.pose_pub = self.create_publisher(TipPose, names.relative(names.TIP_POSE), qos)
        self.pose_stamped_pub = self.create_publisher(PoseStamped,
                                                      names.relative(names.TIP_POSE_STAMPED), qos)
        self.marker_pub = self.create_publisher(MarkerArray,
                                                names.relative(names.BACKBONE_MARKERS), qos)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, DIAGNOSTICS_QOS)
        # Raw: the CDR bytes are decoded here (common.tube_lengths_fields) instead of into rclpy's message.
        self.create_subscription(TubeLengths,
                                 names.relative(names.LENGTH_MEASURED), self.on_lengths, qos, raw=True)

        ns = self.get_namespace()
        self.base_frame = names.frame(names.BASE_FRAME, ns)
        self.tf_pub = None
        if p["publish_tf"]:
            self.tf_pub = self.create_publisher(TFMessage, names.TF, TF_QOS)
            self.tf_static_pub = self.create_publisher(TFMessage, names.TF_STATIC, TF_STATIC_QOS)
            self.tf_static_pub.publish(TFMessage(transforms=[self._transform_msg(
                self.geometry.base_transform, names.WORLD_FRAME, self.base_frame)]))
        n = self.geometry.segment_count
        chain = [names.BASE_FRAME] + [names.segment_frame(k, n) for k in range(1, n + 1)]
        self._tf_frames = [(names.frame(parent, ns), names.frame(child, ns))
                           for parent, child in itertools.pairwise(chain)] if self.tf_pub is not None else []
        self._tip_child = names.frame(names.TIP_FRAME, ns)
        # The outputs of one input per header frame name: serialised templates (PoseTemplates), or reused
        # messages if the templates were refused; the newest few frames are kept.
        self._outputs: dict[str, PoseTemplates | PoseMessages] = {}
        self._outputs_for(self.frame_id or self.base_frame)

        self.received = 0
        self.published = 0
        self.rejected = dict.fromkeys(REJECT_REASONS, 0)
        self.last_error = ""
        self._rejected_at_last_diag = 0
        self.compute_time_max_s = 0.0
        self._compute_time_sum_s = 0.0
        # The newest valid input for the markers: (lengths, stamp.sec, stamp.nanosec, header.frame_id).
        self._latest: tuple[Sequence[float], int, int, str] | None = None
        self._latest_drawn = True
        # build_markers' serialised MarkerArray, the (points, stamp) byte offsets per marker, its frame name.
        self._marker_bytes: bytearray | None = None
        self._marker_offsets: list[tuple[int, int]] = []
        self._marker_frame = ""

        guard_clock(self)
        rate = float(p["marker_rate_hz"])
        if rate > 0.0:
            self.create_timer(1.0 / rate, self.publish_markers)
        self.create_timer(float(p["diagnostics_period_s"]), self.publish_diagnostics)
        self.duplicate_driver = ""
        self.create_timer(SOURCE_CHECK_PERIOD_S, self.check_drivers)
        self.scheduling = apply_realtime_priority(self, "realtime_priority", int(p["realtime_priority"]))
        self.get_logger().info(
            f"fk_node ({self.scheduling}): {names.LENGTH_MEASURED} ({self.tube_count} tubes) -> "
            f"{names.TIP_POSE}, {names.TIP_POSE_STAMPED}; markers on {names.BACKBONE_MARKERS} "
            f"at {rate:g} Hz"
        )

    # --- hot path ---------------------------------------------------------------------------------
    def on_lengths(self, raw: bytes) -> None:
        """One measurement (serialised) -> one TipPose, one PoseStamped and the segments' /tf, all with its
        header stamp (or a rejection). The per-input path is in Python floats (docs/performance.md)."""
        start = time.perf_counter()
        self.received += 1
        sec, nanosec, frame_in, values = self._decode(raw)  # = common.tube_lengths_fields
        lengths = self._checked(values, sec + nanosec * 1e-9)  # stamp_to_seconds
        if lengths is None:
            return
        model = lengths
        if self._offsets is not None:  # geometry.model_lengths: reading + offset
            model = [v + o for v, o in zip(lengths, self._offsets, strict=True)]
        try:
            # Eqs. 2-3 (= kinematics.segment_transforms, tip_transform), chi of eq. 4 from the tip's z axis.
            segments, R, position = chain_frames(model, self.geometry)
            axis = (R[2], R[5], R[8])
            tilt = tilt_of_z_axis(*axis)
            if not all(map(math.isfinite, (*R, *position, *tilt))):
                raise FloatingPointError("forward kinematics returned a non-finite pose")
        except (ValueError, ArithmeticError) as exc:
            text = self._reject("fk_error", f"FK failed for lengths {np.round(lengths, 6).tolist()}: {exc}")
            self.get_logger().error(text, throttle_duration_sec=self.throttle_s)
            return
        frame = self.frame_id or frame_in or self.base_frame
        outputs = self._outputs.get(frame) or self._outputs_for(frame)
        # first: the 5-DOF pose is the latency-critical output
        self.pose_pub.publish(outputs.tip(sec, nanosec, tilt, position, axis))
        try:
            quaternion = quaternion_of_rows(*R)  # x, y, z, w
        except ArithmeticError as exc:
            text = self._reject("fk_error", f"tip rotation is not a rotation matrix: {exc}")
            self.get_logger().error(text, throttle_duration_sec=self.throttle_s)
            return
        self.pose_stamped_pub.publish(outputs.stamped(sec, nanosec, position, quaternion))
        if self.tf_pub is not None:
            transforms = [(p_k, quaternion_of_rows(*R_k)) for R_k, p_k in segments]
            self.tf_pub.publish(outputs.tf(sec, nanosec, transforms))

        self.published += 1
        self._latest = (lengths, sec, nanosec, frame_in)
        self._latest_drawn = False
        elapsed = time.perf_counter() - start
        self._compute_time_sum_s += elapsed
        self.compute_time_max_s = max(self.compute_time_max_s, elapsed)

    def _outputs_for(self, frame: str) -> PoseTemplates | PoseMessages:
        """The outputs for header frame ``frame`` (made on its first input; at most 8 frames kept)."""
        if len(self._outputs) >= 8:
            self._outputs.clear()
        try:
            outputs: PoseTemplates | PoseMessages = PoseTemplates(frame, self._tip_child, self._tf_frames)
        except ValueError as exc:
            self.get_logger().warning(f"{exc}: publishing the pose messages instead (frame {frame!r})")
            outputs = PoseMessages(frame, self._tip_child, self._tf_frames)
        self._outputs[frame] = outputs
        return outputs

    @staticmethod
    def _set_transform(msg: TransformStamped, H: np.ndarray) -> None:
        """geometry_msgs/TransformStamped.transform from a (4, 4) homogeneous transform [m]."""
        t, q = msg.transform.translation, msg.transform.rotation
        t.x, t.y, t.z = H[:3, 3].tolist()
        q.x, q.y, q.z, q.w = rotation_to_quaternion(H)

    def _transform_msg(self, H: np.ndarray, parent: str, child: str) -> TransformStamped:
        msg = TransformStamped(child_frame_id=child)
        msg.header.frame_id = parent
        msg.header.stamp = self.get_clock().now().to_msg()
        self._set_transform(msg, H)
        return msg

    def _checked(self, values: Sequence[float], stamp_s: float) -> Sequence[float] | None:
        """The lengths, or None after counting and logging (throttled) why they are rejected.

        A plausible input is recognised in plain floats (the per-input CPU, docs/performance.md); any other
        goes through the core's checks, which name the reason. Each reason logs from its own call site, so
        rclpy throttles each reason on its own.
        """
        lower, upper = self._lower, self._upper
        lengths: Sequence[float]
        if len(values) == len(lower) and all(map(operator.le, lower, values)) and all(
                map(operator.le, values, upper)):
            lengths = values  # count, finite, > 0, in range: as the path below
        else:
            checked = self._validated(values)
            if checked is None:
                return None
            lengths = checked.tolist()
        now_s = self.get_clock().now().nanoseconds * 1e-9
        problem = stamp_problem(stamp_s, now_s, self.max_stamp_age_s, self.max_future_stamp_s)
        if problem and stamp_s > now_s:
            self.get_logger().warning(self._reject("future_stamp", problem),
                                      throttle_duration_sec=self.throttle_s)
            return None
        if problem:
            self.get_logger().warning(self._reject("old_stamp", problem),
                                      throttle_duration_sec=self.throttle_s)
            return None
        return lengths

    def _validated(self, values: Sequence[float]) -> np.ndarray | None:
        """The lengths by the core's checks (count, finite, plausible), or None after counting and logging
        (throttled) why they are rejected."""
        log = self.get_logger()
        if len(values) != self.tube_count:
            detail = f"expected {self.tube_count} tube lengths, got {len(values)}"
            text = self._reject("wrong_size", detail)
            log.warning(text, throttle_duration_sec=self.throttle_s)
            return None
        try:
            lengths = finite_array(values, self.tube_count, "measured tube lengths")
        except ValueError as exc:
            log.warning(self._reject("non_finite", str(exc)), throttle_duration_sec=self.throttle_s)
            return None
        try:
            # Limits plus the plausibility margin (noise, overshoot); beyond it the reading is not believed.
            lengths = validate_plausible_lengths(lengths, self.geometry, name="measured tube lengths")
        except ValueError as exc:
            log.warning(self._reject("invalid", str(exc)), throttle_duration_sec=self.throttle_s)
            return None
        return lengths

    def _reject(self, reason: str, detail: str) -> str:
        """Count a rejected input; return the log line."""
        self.rejected[reason] += 1
        self.last_error = f"rejected {names.LENGTH_MEASURED} ({reason}): {detail}; no pose published"
        return self.last_error

    # --- visualisation ----------------------------------------------------------------------------
    def publish_markers(self) -> None:
        """Backbone arcs and tube lines (a LINE_STRIP each) and end plates (SPHERE_LIST), newest input."""
        if self._latest is None or self._latest_drawn:
            return
        lengths, sec, nanosec, frame_in = self._latest
        self._latest_drawn = True
        try:
            markers = self.build_markers(lengths, TimeMsg(sec=sec, nanosec=nanosec), frame_in)
        except (ValueError, FloatingPointError, ArithmeticError, np.linalg.LinAlgError) as exc:
            self.get_logger().error(f"backbone markers failed: {exc}", throttle_duration_sec=self.throttle_s)
            return
        self.marker_pub.publish(markers)

    def build_markers(self, lengths: Sequence[float], stamp: TimeMsg, frame_id: str) -> bytes:
        """The MarkerArray for RViz/Foxglove, serialised, from the core's backbone and tube points (metres,
        frame of the pose).

        ns ``backbone``: LINE_STRIP per segment (id = segment); ns ``tubes``: LINE_STRIP per tube (id = tube
        index 3k + j, colour of segment k); ns ``end_plates``: SPHERE_LIST of the segment end plates.
        The array is serialised once per frame name (``_marker_template``) and each tick writes the points
        and stamps into those bytes (publish takes serialised bytes): converting 150 Point objects in
        rclpy's publish was half of a marker tick's CPU, setting them the other half (docs/performance.md).
        """
        backbone, tubes = backbone_and_tube_points(lengths, self.geometry, self.points_per_segment)
        frame = self.frame_id or frame_id or self.base_frame
        if self._marker_bytes is None or self._marker_frame != frame:
            self._marker_template(frame, backbone.shape[0], tubes.shape[0], backbone.shape[1])
        assert self._marker_bytes is not None
        data = self._marker_bytes
        curves = [*backbone, *tubes, backbone[:, -1, :]]
        for (points_at, stamp_at), curve in zip(self._marker_offsets, curves, strict=True):
            raw = np.ascontiguousarray(curve, dtype="<f8").tobytes()
            data[points_at:points_at + len(raw)] = raw
            _STAMP.pack_into(data, stamp_at, stamp.sec, stamp.nanosec)
        return bytes(data)

    def _marker_template(self, frame: str, segments: int, tubes: int, points: int) -> None:
        """Serialise the markers once (styles, frame, zeroed points) and find where each marker's points
        and stamp are in the bytes: each is given a distinct sentinel value first, then zeroed."""
        array = self._new_markers(segments, tubes, points)
        for i, m in enumerate(array.markers):
            m.header.frame_id = frame
            m.header.stamp.sec, m.header.stamp.nanosec = _SENTINEL_SEC + i, _SENTINEL_NSEC + i
            m.points[0].x, m.points[0].y, m.points[0].z = _sentinel_point(i)
        data = bytearray(serialize_message(array))
        offsets = []
        for i in range(len(array.markers)):
            points_at = data.find(struct.pack("<3d", *_sentinel_point(i)))
            stamp_at = data.find(_STAMP.pack(_SENTINEL_SEC + i, _SENTINEL_NSEC + i))
            if points_at < 0 or stamp_at < 0:
                raise ValueError("backbone markers: serialised MarkerArray layout not recognised")
            data[points_at:points_at + 24] = bytes(24)
            offsets.append((points_at, stamp_at))
        self._marker_bytes, self._marker_offsets, self._marker_frame = data, offsets, frame

    @staticmethod
    def _new_markers(segments: int, tubes: int, points: int) -> MarkerArray:
        """The markers of build_markers with their styles and zeroed points (segments and tubes of
        ``points`` points, one end-plate sphere per segment)."""

        def marker(ns: str, marker_id: int, kind: int, width: float, color: ColorRGBA, count: int) -> Marker:
            m = Marker(ns=ns, id=marker_id, type=kind, action=Marker.ADD)
            m.pose.orientation.w = 1.0
            m.scale.x = width
            m.scale.y = width
            m.scale.z = width
            m.color = color
            m.points = [Point() for _ in range(count)]
            return m

        array = MarkerArray()
        for i in range(segments):
            color = _color(i)
            array.markers.append(marker("backbone", i, Marker.LINE_STRIP, BACKBONE_WIDTH_M, color, points))
        for t in range(tubes):
            color = _color(t // 3, TUBE_COLORS)
            array.markers.append(marker("tubes", t, Marker.LINE_STRIP, TUBE_WIDTH_M, color, points))
        array.markers.append(
            marker("end_plates", 0, Marker.SPHERE_LIST, PLATE_DIAMETER_M, PLATE_COLOR, segments))
        return array

    # --- diagnostics ------------------------------------------------------------------------------
    def check_drivers(self) -> None:
        """More than one publisher of measured lengths: logged and reported (ERROR) on /diagnostics at once;
        the poses go on (each is right for its input) but interleave two arms."""
        problem = single_source_problem(publisher_nodes(self, names.LENGTH_MEASURED), names.LENGTH_MEASURED)
        if problem != self.duplicate_driver:
            self.duplicate_driver = problem
            if problem:
                self.get_logger().error(f"DUPLICATE_DRIVER: {problem}: the poses interleave two sources")
            else:
                self.get_logger().info("one driver again")
            self.publish_diagnostics()

    def publish_diagnostics(self) -> None:
        """Counters (received, published, rejected per reason) and compute time on /diagnostics."""
        rejected = sum(self.rejected.values())
        new_rejections = rejected - self._rejected_at_last_diag
        self._rejected_at_last_diag = rejected
        if self.received == 0:
            level, message = DiagnosticStatus.WARN, f"no input on {names.LENGTH_MEASURED}"
        elif new_rejections:
            level = DiagnosticStatus.WARN
            message = f"{new_rejections} inputs rejected since the last status: {self.last_error}"
        else:
            level, message = DiagnosticStatus.OK, "ok"
        if self.duplicate_driver:
            level, message = DiagnosticStatus.ERROR, f"DUPLICATE_DRIVER: {self.duplicate_driver}"
        mean = self._compute_time_sum_s / self.published if self.published else 0.0
        values = {
            "received": self.received,
            "published": self.published,
            "rejected": rejected,
            **{f"rejected_{k}": v for k, v in self.rejected.items()},
            "compute_time_mean_s": f"{mean:.6f}",
            "compute_time_max_s": f"{self.compute_time_max_s:.6f}",
        }
        status = diagnostic_status(f"{NODE_NAME}: forward kinematics", level, message, values)
        self.diag_pub.publish(diagnostic_array(self, [status]))


# What suite_node composes (names.COMPOSABLE_NODES: the module of that name, this attribute).
NODE_CLASS = FkNode


def main(args: list[str] | None = None) -> int:
    return run_node(NODE_CLASS, args)


if __name__ == "__main__":
    raise SystemExit(main())
