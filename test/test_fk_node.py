"""fk_node over real Fast DDS (fk_node is a separate OS process, the installed executable).

Truth is the core: every TipPose / PoseStamped published must equal kinematics.tip_pose / tip_transform of
the tube lengths that were sent, carry that input's header stamp, and the markers must be the core's
backbone_points and tube_points. Bad input (wrong size, NaN/Inf, non-positive) must publish nothing, be
counted per reason in /diagnostics and logged, and never stop the node.
"""

from __future__ import annotations

import random
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from helpers.frames import compose_transforms
from helpers.ros_env import REPO, spawn, stop, wait_until
from scipy.spatial.transform import Rotation
from visualization_msgs.msg import Marker, MarkerArray

from cbha_kinematics import names
from cbha_kinematics.cli.process_group import find_executable
from cbha_kinematics.config import load_parameters, subtree
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import backbone_points, tip_pose, tip_transform, tube_points
from cbha_kinematics.nodes.common import DIAGNOSTICS_QOS, RECORDER_QOS, STREAM_QOS, VISUALIZATION_QOS
from cbha_msgs.msg import TipPose, TubeLengths

PARAMS_FILE = REPO / "config/cbha.yaml"
MOUNT_PITCH = 0.837758  # the Robotino-XT's 48 deg mount


def configured_geometry(**overrides: object) -> ManipulatorGeometry:
    """The geometry fk_node builds from the params file (+ -p overrides): the independent truth's input."""
    params = subtree(load_parameters("fk_node", PARAMS_FILE), "geometry")
    params.update(overrides)
    return ManipulatorGeometry.from_parameters(params)


class Probe:
    """Test-side ROS node in its own context: publishes TubeLengths, collects every fk_node output."""

    def __init__(self, domain: int) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("fk_test_probe", context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.poses: list[TipPose] = []
        self.stamped: list[PoseStamped] = []
        self.markers: list[MarkerArray] = []
        self.diagnostics: dict[str, str] = {}
        n = self.node
        n.create_subscription(TipPose, names.TIP_POSE, self.poses.append, STREAM_QOS)
        n.create_subscription(PoseStamped, names.TIP_POSE_STAMPED, self.stamped.append, RECORDER_QOS)
        # Best effort on purpose: fk_node's reliable publisher must serve RViz/Foxglove-style readers too.
        n.create_subscription(MarkerArray, names.BACKBONE_MARKERS, self.markers.append, VISUALIZATION_QOS)
        n.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self._on_diag, DIAGNOSTICS_QOS)
        self.pub = n.create_publisher(TubeLengths, names.LENGTH_MEASURED, STREAM_QOS)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith("fk_node"):
                self.diagnostics = {kv.key: kv.value for kv in status.values} | {"_message": status.message}

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.01)

    def wait(self, predicate, timeout_s: float = 15.0) -> bool:
        return wait_until(predicate, timeout_s, self.spin)

    def send(self, lengths: list[float], sec: int, nanosec: int = 0) -> None:
        msg = TubeLengths(lengths=[float(v) for v in lengths])
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        msg.header.frame_id = names.BASE_FRAME
        self.pub.publish(msg)
        self.executor.spin_once(timeout_sec=0.0)

    def confirm(self, sec: int, nanosec: int = 0) -> None:
        """Wait for the pose of input (sec, nanosec): sending in bursts below the queue depth (10) and
        confirming each burst keeps every input (reliable keep-last queues drop when a reader lags)."""
        assert self.wait(lambda: any(_stamp_key(m) == (sec, nanosec) for m in self.poses)), (
            f"no pose for input {(sec, nanosec)}")

    def connected(self) -> bool:
        n = self.node
        return (self.pub.get_subscription_count() > 0 and n.count_publishers(names.TIP_POSE) > 0
                and n.count_publishers(names.TIP_POSE_STAMPED) > 0)

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def fk_run(tmp_path, ros_domains):
    """Start fk_node (params file + extra -p args) on its own DDS domain; returns (probe, process, log)."""
    started: list[tuple[Probe, object]] = []

    def run(*extra: str, synthetic_stamps: bool = True):
        """``synthetic_stamps``: the inputs carry small stamps as keys (sec = input number), so the age
        bound is lifted (test_out_of_bounds_stamps_... tests the bound itself)."""
        domain = ros_domains()
        log = tmp_path / f"fk_node_{domain}.log"
        cmd = [find_executable("fk_node"), "--ros-args", "--params-file", str(PARAMS_FILE)]
        if synthetic_stamps:
            extra = ("max_stamp_age_s:=1e10", *extra)
        for arg in extra:
            cmd += ["-p", arg]
        proc = spawn(cmd, domain, log)
        probe = Probe(domain)
        started.append((probe, proc))
        assert probe.wait(probe.connected, 30.0), f"fk_node never matched:\n{log.read_text()}"
        return probe, proc, log

    yield run
    for probe, proc in started:
        probe.close()
        stop(proc)


def _stamp_key(msg) -> tuple[int, int]:
    return msg.header.stamp.sec, msg.header.stamp.nanosec


def random_lengths(rng: random.Random, geometry: ManipulatorGeometry, count: int) -> list[list[float]]:
    return [[rng.uniform(lo, hi) for lo, hi in zip(geometry.lower, geometry.upper, strict=True)]
            for _ in range(count)]


@pytest.mark.ros
@pytest.mark.parametrize(
    "overrides",
    [{}, {"mount_pitch_rad": MOUNT_PITCH, "torsion_free": False}],
    ids=["default_geometry", "robotino_mount_printed_eq2"],
)
def test_every_input_gives_the_core_pose_with_its_stamp(fk_run, overrides):
    extra = [f"geometry.{k}:={str(v).lower() if isinstance(v, bool) else v}" for k, v in overrides.items()]
    probe, proc, log = fk_run(*extra)
    geometry = configured_geometry(**overrides)
    seed = random.randrange(1 << 30)
    inputs = random_lengths(random.Random(seed), geometry, 40)
    sent = {(1000 + i, 7 * i): lengths for i, lengths in enumerate(inputs)}
    for i, ((sec, nsec), lengths) in enumerate(sent.items()):
        probe.send(lengths, sec, nsec)
        if i % 5 == 4:
            probe.confirm(sec, nsec)
    assert probe.wait(lambda: len(probe.poses) >= len(sent) and len(probe.stamped) >= len(sent)), (
        f"seed {seed}: got {len(probe.poses)} TipPose, {len(probe.stamped)} PoseStamped of {len(sent)}"
        f"\n{log.read_text()}")

    poses = {_stamp_key(m): m for m in probe.poses}
    stamped = {_stamp_key(m): m for m in probe.stamped}
    assert set(poses) == set(sent) and set(stamped) == set(sent), "stamps not copied from the inputs"
    for key, lengths in sent.items():
        chi = tip_pose(lengths, geometry)
        H = tip_transform(lengths, geometry)
        p = poses[key]
        got = [p.theta_x, p.theta_y, p.position.x, p.position.y, p.position.z]
        np.testing.assert_allclose(got, chi, rtol=0, atol=1e-12, err_msg=f"seed {seed}, input {key}")
        np.testing.assert_allclose([p.z_axis.x, p.z_axis.y, p.z_axis.z], H[:3, 2], rtol=0, atol=1e-12)
        assert p.header.frame_id == names.BASE_FRAME and p.child_frame_id == names.TIP_FRAME
        s = stamped[key]
        np.testing.assert_allclose([s.pose.position.x, s.pose.position.y, s.pose.position.z], H[:3, 3],
                                   rtol=0, atol=1e-12)
        q = s.pose.orientation
        np.testing.assert_allclose(Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix(), H[:3, :3],
                                   rtol=0, atol=1e-9, err_msg=f"orientation, seed {seed}, input {key}")
        assert s.header.frame_id == names.BASE_FRAME
    if overrides:  # the mounted pose must differ from the unmounted one: the parameters reached the node
        key, lengths = next(iter(sent.items()))
        assert not np.allclose(tip_pose(lengths, configured_geometry()), tip_pose(lengths, geometry))
    assert proc.poll() is None


@pytest.mark.ros
def test_bad_inputs_publish_nothing_are_counted_and_logged_and_the_node_survives(fk_run):
    probe, proc, log = fk_run()
    geometry = configured_geometry()
    good = list(geometry.home_lengths())
    bad = {
        (10, 0): ("wrong_size", good[:5]),
        (11, 0): ("wrong_size", [*good, 0.1]),
        (12, 0): ("non_finite", [*good[:2], float("nan"), *good[3:]]),
        (13, 0): ("non_finite", [*good[:5], float("inf")]),
        (14, 0): ("invalid", [-0.1, *good[1:]]),
    }
    for (sec, nsec), (_, lengths) in bad.items():
        probe.send(lengths, sec, nsec)
    probe.send(good, 30, 0)  # a valid sentinel after each burst of bad ones
    probe.confirm(30, 0)
    flood = 60  # NaN inputs in bursts of 5: counted one by one, logged only a few times (throttled)
    for i in range(flood):
        probe.send([float("nan")] * geometry.tube_count, 20, i)
        if i % 5 == 4:
            probe.send(good, 31, i)
            probe.confirm(31, i)
    sentinels = {(30, 0)} | {(31, i) for i in range(4, flood, 5)}

    expected = {"wrong_size": 2, "non_finite": 2 + flood, "invalid": 1}

    def counted() -> bool:
        d = probe.diagnostics
        counts_match = all(d.get(f"rejected_{k}") == str(n) for k, n in expected.items())
        return d.get("published") == str(len(sentinels)) and counts_match

    assert probe.wait(counted, 10.0), f"diagnostics {probe.diagnostics}, expected rejections {expected}"
    assert probe.diagnostics["rejected"] == str(sum(expected.values()))
    assert probe.diagnostics["received"] == str(len(bad) + flood + len(sentinels))

    assert sorted(_stamp_key(m) for m in probe.poses) == sorted(sentinels), "a pose for a bad input"
    assert probe.wait(lambda: len(probe.stamped) >= len(sentinels))
    assert sorted(_stamp_key(m) for m in probe.stamped) == sorted(sentinels)
    assert proc.poll() is None, "fk_node died on bad input"
    text = log.read_text()
    assert "expected 6 tube lengths, got 5" in text
    assert "non-finite value at index 2 (nan)" in text
    assert "must be > 0 m" in text
    nan_lines = [line for line in text.splitlines() if "(non_finite)" in line]
    assert 1 <= len(nan_lines) < flood // 4, f"{len(nan_lines)} non-finite log lines for {flood + 2} inputs"


@pytest.mark.ros
def test_markers_are_the_core_backbone_and_tubes_and_are_decimated(fk_run):
    probe, proc, log = fk_run("marker_rate_hz:=5.0")
    geometry = configured_geometry()
    rng = random.Random(4)
    inputs = random_lengths(rng, geometry, 100)
    for i, lengths in enumerate(inputs):
        probe.send(lengths, 100 + i)
        if i % 5 == 4:
            probe.confirm(100 + i)
    last_key = (100 + len(inputs) - 1, 0)
    newest_drawn = lambda: any(_stamp_key(m.markers[0]) == last_key for m in probe.markers if m.markers)  # noqa: E731
    assert probe.wait(newest_drawn), (
        f"no MarkerArray for the newest input (got {len(probe.markers)})\n{log.read_text()}")
    assert len(probe.poses) == len(inputs)
    assert 1 <= len(probe.markers) < len(inputs) / 2, "markers are not decimated from the input"

    for array in probe.markers:  # every MarkerArray shows the backbone of the input it is stamped with
        sec = array.markers[0].header.stamp.sec
        expected = backbone_points(inputs[sec - 100], geometry, 16)
        strips = [m for m in array.markers if m.ns == "backbone"]
        assert [m.type for m in strips] == [Marker.LINE_STRIP] * geometry.segment_count
        for strip, arc in zip(strips, expected, strict=True):
            np.testing.assert_allclose([[p.x, p.y, p.z] for p in strip.points], arc, rtol=0, atol=1e-12)
        # one LINE_STRIP per tube (id 3k + j), equal to the core's tube_points; one colour per segment
        tube_strips = sorted((m for m in array.markers if m.ns == "tubes"), key=lambda m: m.id)
        assert [(m.id, m.type) for m in tube_strips] == [(t, Marker.LINE_STRIP) for t in range(6)]
        for strip, curve in zip(tube_strips, tube_points(inputs[sec - 100], geometry, 16), strict=True):
            np.testing.assert_allclose([[p.x, p.y, p.z] for p in strip.points], curve, rtol=0, atol=1e-12)
        colors = [(m.color.r, m.color.g, m.color.b, m.color.a) for m in tube_strips]
        assert len(set(colors[:3])) == 1 and len(set(colors[3:])) == 1 and colors[0] != colors[3]
        (plates,) = [m for m in array.markers if m.ns == "end_plates"]
        assert plates.type == Marker.SPHERE_LIST
        np.testing.assert_allclose([[p.x, p.y, p.z] for p in plates.points], expected[:, -1, :], atol=1e-12)
        assert all(m.header.frame_id == names.BASE_FRAME for m in array.markers)
    assert proc.poll() is None


@pytest.mark.ros
def test_sigint_of_a_busy_fk_node_never_prints_a_timers_callback_traceback(tmp_path, ros_domain):
    """Issue 11 finding 6: about 1 in 10 SIGINTs of fk_node printed "[FATAL] Exception in 'timers'
    callback" + a traceback (rclpy's handler raised KeyboardInterrupt inside a callback of the events
    executor). Made likely here: heavy markers at 1 kHz and a fast input stream keep the node inside its
    callbacks; normal scheduling (the defaults; the config's SCHED_FIFO made it rarer). Before the fix the
    first stop already failed. Every stop must be exit 0 with a clean log."""
    probe = Probe(ros_domain)
    lengths = list(configured_geometry().home_lengths())

    def streamed(count: int) -> None:
        for i in range(count):  # 200 Hz
            probe.send(lengths, probe.node.get_clock().now().to_msg().sec, i)
            time.sleep(0.005)

    try:
        for attempt in range(5):
            log = tmp_path / f"fk_node_{attempt}.log"
            cmd = [find_executable("fk_node"), "--ros-args", "-p", "marker_rate_hz:=1000.0", "-p",
                   "backbone_points_per_segment:=512", "-p", "diagnostics_period_s:=0.05"]
            proc = spawn(cmd, ros_domain, log)
            assert wait_until(lambda log=log: log.exists() and "fk_node (" in log.read_text(), 30.0), log
            poses = len(probe.poses)
            assert probe.wait(lambda n=poses: streamed(2) or len(probe.poses) > n, 30.0), log.read_text()
            streamed(60 + 15 * attempt)  # 0.3-0.9 s of input, then SIGINT mid-stream
            code = stop(proc, timeout_s=10)
            text = log.read_text()
            assert code == 0 and "Exception in" not in text and "Traceback" not in text, (
                f"stop {attempt}: exit {code}\n{text}")
    finally:
        probe.close()


@pytest.mark.ros
def test_out_of_bounds_stamps_and_implausible_lengths_publish_no_pose_and_say_why(fk_run):
    """Issue 11 findings 1 and 2: fk_node published poses for a stamp of sec=1, for one 1e6 s in the
    future and for measured lengths of 1.0 m and 0.001 m without a word. Each must be rejected, counted
    and logged with its reason; in-bounds inputs (also a reading 2 mm beyond a limit: noise, overshoot)
    still give their poses."""
    probe, proc, log = fk_run(synthetic_stamps=False)
    geometry = configured_geometry()
    good = list(geometry.home_lengths())
    now = probe.node.get_clock().now().nanoseconds
    sec = lambda offset_s: divmod(now + int(offset_s * 1e9), 1_000_000_000)  # noqa: E731
    bad = [(good, *divmod(1_000_000_000, 1_000_000_000)),  # sec=1: 56 years old
           (good, *sec(1e6)),  # 1e6 s ahead
           (good, *sec(-5.0)),  # older than max_stamp_age_s (1 s)
           ([1.0, *good[1:]], *sec(0.0)),
           ([*good[:3], 0.001, *good[4:]], *sec(0.0))]
    for lengths, s, ns in bad:
        probe.send(lengths, s, ns)
    near_limit = [geometry.upper[0] + 0.002, *good[1:]]
    probe.send(near_limit, *sec(0.01))
    probe.confirm(*sec(0.01))
    expected = {"old_stamp": 2, "future_stamp": 1, "invalid": 2}
    assert probe.wait(lambda: all(probe.diagnostics.get(f"rejected_{k}") == str(n)
                                  for k, n in expected.items()), 10.0), probe.diagnostics
    assert [_stamp_key(m) for m in probe.poses] == [sec(0.01)]
    text = log.read_text()
    assert "s ahead of this node's clock (limit 0.1 s): clock skew or a bad stamp" in text
    assert "s old (limit 1 s)" in text
    assert "l11 = 1000.000 mm is outside the plausible range [85.000, 130.000] mm" in text
    # (the 0.001 m input is counted above; its line falls in the same call site's 1 s log throttle)
    assert proc.poll() is None


@pytest.mark.ros
def test_second_driver_is_reported_on_diagnostics_within_1_s(fk_run):
    """Issue 11 finding 3: fk_node reports a second publisher of measured lengths, naming both nodes."""
    probe, _, log = fk_run()
    second = rclpy.create_node("second_driver", context=probe.context)
    t = time.monotonic()
    pub = second.create_publisher(TubeLengths, names.LENGTH_MEASURED, 10)
    try:
        expected = ("DUPLICATE_DRIVER: 2 publishers on /cbha/tube_lengths/measured: /fk_test_probe, "
                    "/second_driver")
        assert probe.wait(lambda: probe.diagnostics.get("_message") == expected, 3.0), probe.diagnostics
        assert time.monotonic() - t < 1.0
    finally:
        second.destroy_publisher(pub)
        second.destroy_node()
    assert probe.wait(lambda: "DUPLICATE" not in probe.diagnostics.get("_message", ""), 5.0)
    assert "one driver again" in log.read_text()


@pytest.mark.ros
def test_tf_chain_world_base_segments_tip_composes_to_the_published_tip_pose(fk_run):
    """/tf_static world -> cbha_base (the Robotino mount pitch), /tf cbha_base -> cbha_segment_1 ->
    cbha_tip stamped with each input's stamp: the composed chain is the TipPose to <= 1e-9 m."""
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from tf2_msgs.msg import TFMessage

    probe, proc, log = fk_run(f"geometry.mount_pitch_rad:={MOUNT_PITCH}")
    tf: list[TFMessage] = []
    static: list[TFMessage] = []
    probe.node.create_subscription(TFMessage, names.TF, tf.append, QoSProfile(depth=100))
    probe.node.create_subscription(TFMessage, names.TF_STATIC, static.append,
                                   QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    assert probe.wait(lambda: static, 15.0), f"no /tf_static (transient local)\n{log.read_text()}"
    (mount,) = static[0].transforms
    assert (mount.header.frame_id, mount.child_frame_id) == (names.WORLD_FRAME, names.BASE_FRAME)
    geometry = configured_geometry(mount_pitch_rad=MOUNT_PITCH)
    np.testing.assert_allclose(compose_transforms([mount]), geometry.base_transform, rtol=0, atol=1e-12)
    inputs = random_lengths(random.Random(5), geometry, 20)
    for i, lengths in enumerate(inputs):
        probe.send(lengths, 2000 + i)
        if i % 5 == 4:
            probe.confirm(2000 + i)
    assert probe.wait(lambda: len(tf) >= len(inputs) and len(probe.poses) >= len(inputs)), log.read_text()
    poses = {_stamp_key(m): m for m in probe.poses}
    for msg in tf:
        frames = [(t.header.frame_id, t.child_frame_id) for t in msg.transforms]
        assert frames == [(names.BASE_FRAME, "cbha_segment_1"), ("cbha_segment_1", names.TIP_FRAME)]
        key = _stamp_key(msg.transforms[0])
        assert all(_stamp_key(t) == key for t in msg.transforms)
        pose = poses[key]
        tip = compose_transforms([mount, *msg.transforms])
        position = [pose.position.x, pose.position.y, pose.position.z]
        assert np.max(np.abs(tip[:3, 3] - position)) <= 1e-9, (key, tip[:3, 3], position)
        np.testing.assert_allclose(tip[:3, 2], [pose.z_axis.x, pose.z_axis.y, pose.z_axis.z], atol=1e-9)
    assert proc.poll() is None


def test_built_tfmessage_has_jazzys_type_hash():
    """tf2_msgs/TFMessage built here from its interface definition (or the installed one of a real Jazzy)
    has the Jazzy type hash, computed independently by rosbags' Jazzy type store."""
    import json

    from ament_index_python.packages import get_package_share_directory
    from rosbags.typesys import Stores, get_typestore

    description = Path(get_package_share_directory("tf2_msgs")) / "msg" / "TFMessage.json"
    hashes = {h["type_name"]: h["hash_string"] for h in json.loads(description.read_text())["type_hashes"]}
    jazzy = get_typestore(Stores.ROS2_JAZZY).hash_rihs01("tf2_msgs/msg/TFMessage")
    assert hashes["tf2_msgs/msg/TFMessage"] == jazzy
    assert jazzy == "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"


@pytest.mark.parametrize("frame_id", ["", "a", "cbha_base", "abcdefg", "ünïcode_frame"])
@pytest.mark.parametrize("count", [0, 1, 6, 7])
def test_raw_tube_lengths_decode_as_rclpy_deserialises_them(frame_id, count):
    """fk_node's raw subscription decodes TubeLengths itself (common.decode_tube_lengths): the fields equal
    those of rclpy's own serialisation round trip, for every padding of the frame name and the array; any
    truncated buffer or other encoding is refused (fk_node then uses rclpy's decoder)."""
    from rclpy.serialization import deserialize_message, serialize_message

    from cbha_kinematics.nodes.common import decode_tube_lengths, tube_lengths_from_raw

    rng = random.Random(count * 31 + len(frame_id))
    msg = TubeLengths(lengths=[rng.uniform(-1.0, 1.0) for _ in range(count)])
    msg.header.stamp.sec, msg.header.stamp.nanosec = -5 if count == 1 else 1_798_000_000, 999_999_999
    msg.header.frame_id = frame_id
    raw = serialize_message(msg)
    truth = deserialize_message(raw, TubeLengths)
    assert decode_tube_lengths(raw) == (truth.header.stamp.sec, truth.header.stamp.nanosec,
                                        truth.header.frame_id, tuple(truth.lengths))
    view = tube_lengths_from_raw(raw)  # what ik_node's and trajectory_node's raw subscriptions read
    stamp = truth.header.stamp
    assert (view.header.stamp.sec, view.header.stamp.nanosec) == (stamp.sec, stamp.nanosec)
    assert view.header.frame_id == truth.header.frame_id and view.lengths == tuple(truth.lengths)
    for cut in range(len(raw) - 1, 0, -1):
        if count and cut <= len(raw) - 8 * count:  # the doubles are cut off
            assert decode_tube_lengths(raw[:cut]) is None
    assert decode_tube_lengths(b"\x00\x00" + raw[2:]) is None  # big-endian CDR: not this decoder's
