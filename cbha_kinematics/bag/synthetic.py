"""Synthetic cbha runs at the suite's rates, written as real bags (for the bench and for tests).

Every topic of ``names.TOPIC_TYPES`` gets messages of its real type at its real rate. The arm bends
periodically (lengths of each segment's tubes phase-shifted by 120°); the desired path is the FK of the
lengths ``lag_s`` later plus ``offset_m``, so a known lag and offset can be validated. Pure: no rclpy.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cbha_kinematics import names
from cbha_kinematics.bag.typestore import jazzy_typestore
from cbha_kinematics.bag.writer import BagWriter, qos_profile

# Publishing rates of the suite [Hz] (lead's notes: driver 200 Hz, ik 100 Hz, markers 20 Hz, diag 1 Hz).
SUITE_RATES: dict[str, float] = {
    names.SETPOINT: 100.0,
    names.SETPOINT_END: 0.0,  # once per end of a setpoint stream: none in a steady run
    names.LENGTH_SETPOINT: 100.0,
    names.IK_STATUS: 100.0,
    names.LENGTH_MEASURED: 200.0,
    names.JOINT_STATES: 200.0,
    names.PRESSURES: 200.0,
    names.TIP_POSE: 200.0,
    names.TIP_POSE_STAMPED: 200.0,
    names.BACKBONE_MARKERS: 20.0,
    names.DIAGNOSTICS: 1.0,
    names.TIP_TRACKED: 120.0,
}
START_NS = 1_765_000_000 * 1_000_000_000
TUBES = ("l11", "l12", "l13", "l21", "l22", "l23")


class MessageFactory:
    """Builds typestore message objects for every cbha topic."""

    def __init__(self) -> None:
        self.store = jazzy_typestore()
        self.t = self.store.types

    def time(self, t_ns: int) -> Any:
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        return self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)

    def header(self, t_ns: int, frame: str = names.BASE_FRAME) -> Any:
        return self.t["std_msgs/msg/Header"](stamp=self.time(t_ns), frame_id=frame)

    def point(self, p: Any) -> Any:
        return self.t["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2]))

    def vector(self, v: Any) -> Any:
        return self.t["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def tube_lengths(self, t_ns: int, lengths: Any) -> Any:
        return self.t["cbha_msgs/msg/TubeLengths"](
            header=self.header(t_ns), lengths=np.asarray(lengths, float)
        )

    def setpoint(
        self,
        t_ns: int,
        position: Any,
        velocity: Any = (0, 0, 0),
        traj_time: float = 0.0,
        name: str = "synthetic",
    ) -> Any:
        return self.t["cbha_msgs/msg/TrajectorySetpoint"](
            header=self.header(t_ns),
            position=self.point(position),
            velocity=self.vector(velocity),
            has_tilt=False,
            theta_x=0.0,
            theta_y=0.0,
            theta_x_rate=0.0,
            theta_y_rate=0.0,
            trajectory_name=name,
            trajectory_time=float(traj_time),
        )

    def pressures(self, t_ns: int, p: Any, commanded: Any, supply: float) -> Any:
        return self.t["cbha_msgs/msg/TubePressures"](
            header=self.header(t_ns),
            pressures=np.asarray(p, float),
            commanded_pressures=np.asarray(commanded, float),
            supply_pressure=float(supply),
        )

    def ik_status(self, t_ns: int, code: int, error: float, period: float, compute: float, n: int = 6) -> Any:
        return self.t["cbha_msgs/msg/IKStatus"](
            header=self.header(t_ns),
            code=int(code),
            message="ok" if code == 0 else "synthetic",
            task_error=np.zeros(5),
            position_error=float(error),
            condition_number=3.0,
            manipulability=0.01,
            damping=0.0,
            at_lower_limit=np.zeros(n, dtype=bool),
            at_upper_limit=np.zeros(n, dtype=bool),
            rate_scale=1.0,
            cycle_period=float(period),
            compute_time=float(compute),
        )

    def tip_pose(self, t_ns: int, pose: Any) -> Any:
        return self.t["cbha_msgs/msg/TipPose"](
            header=self.header(t_ns),
            child_frame_id=names.TIP_FRAME,
            theta_x=float(pose[0]),
            theta_y=float(pose[1]),
            position=self.point(pose[2:5]),
            z_axis=self.vector((0, 0, 1)),
        )

    def pose_stamped(self, t_ns: int, position: Any) -> Any:
        q = self.t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
        pose = self.t["geometry_msgs/msg/Pose"](position=self.point(position), orientation=q)
        return self.t["geometry_msgs/msg/PoseStamped"](header=self.header(t_ns), pose=pose)

    def joint_state(self, t_ns: int, lengths: Any) -> Any:
        n = len(lengths)
        return self.t["sensor_msgs/msg/JointState"](
            header=self.header(t_ns),
            name=list(TUBES[:n]),
            position=np.asarray(lengths, float),
            velocity=np.zeros(n),
            effort=np.zeros(n),
        )

    def markers(self, t_ns: int, points: np.ndarray) -> Any:
        T = self.t
        pts = [self.point(p) for p in points]
        marker = T["visualization_msgs/msg/Marker"](
            header=self.header(t_ns),
            ns="backbone",
            id=0,
            type=4,
            action=0,
            pose=T["geometry_msgs/msg/Pose"](
                position=self.point((0, 0, 0)),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
            scale=self.vector((0.01, 0.01, 0.01)),
            color=T["std_msgs/msg/ColorRGBA"](r=1.0, g=0.5, b=0.0, a=1.0),
            lifetime=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0),
            frame_locked=False,
            points=pts,
            colors=[],
            texture_resource="",
            texture=T["sensor_msgs/msg/CompressedImage"](
                header=self.header(t_ns), format="", data=np.zeros(0, dtype=np.uint8)
            ),
            uv_coordinates=[],
            text="",
            mesh_resource="",
            mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, dtype=np.uint8)),
            mesh_use_embedded_materials=False,
        )
        return T["visualization_msgs/msg/MarkerArray"](markers=[marker])

    def diagnostics(self, t_ns: int) -> Any:
        T = self.t
        kv = T["diagnostic_msgs/msg/KeyValue"](key="rate_hz", value="200")
        status = T["diagnostic_msgs/msg/DiagnosticStatus"](
            level=b"\x00"[0], name="driver_node", message="ok", hardware_id="cbha", values=[kv]
        )
        return T["diagnostic_msgs/msg/DiagnosticArray"](header=self.header(t_ns), status=[status])

    def serialize(self, msg: Any) -> bytes:
        return bytes(self.store.serialize_cdr(msg, msg.__msgtype__))


def bending_lengths(
    t_s: np.ndarray, geometry: Any, period_s: float = 12.0, amplitude: float = 0.4
) -> np.ndarray:
    """(N, n) tube lengths bending the arm round a circle (each segment's tubes 120° apart)."""
    lo, hi = geometry.lower, geometry.upper
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * amplitude
    phase = np.array([2 * math.pi * (j % 3) / 3 for j in range(geometry.tube_count)])
    w = 2 * math.pi / period_s
    return mid + half * np.cos(w * np.asarray(t_s)[:, None] - phase[None, :])


def synthetic_run(
    duration_s: float = 60.0,
    *,
    geometry: Any = None,
    rates: Mapping[str, float] | None = None,
    lag_s: float = 0.0,
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    start_ns: int = START_NS,
    tip_delay_s: float = 0.0,
) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, type, log_time_ns, CDR) in log-time order; log time = stamp + 1 ms. ``tip_delay_s``: the
    tracked tip follows the tube lengths that late (a plant's response delay; frames keep their stamps)."""
    from cbha_kinematics.geometry import ManipulatorGeometry
    from cbha_kinematics.kinematics import backbone_points, batch_tip_pose

    g = geometry or ManipulatorGeometry.default()
    f = MessageFactory()
    rates = dict(SUITE_RATES if rates is None else rates)
    events: list[tuple[int, str]] = []
    for topic, hz in rates.items():
        n = int(duration_s * hz)
        events += [(start_ns + round(i * 1e9 / hz), topic) for i in range(n)]
    events.sort()
    by_topic: dict[str, list[int]] = {}
    for t_ns, topic in events:
        by_topic.setdefault(topic, []).append(t_ns)
    poses: dict[str, np.ndarray] = {}
    lengths: dict[str, np.ndarray] = {}
    for topic in (
        names.LENGTH_MEASURED,
        names.LENGTH_SETPOINT,
        names.SETPOINT,
        names.TIP_POSE,
        names.TIP_POSE_STAMPED,
        names.TIP_TRACKED,
        names.JOINT_STATES,
        names.BACKBONE_MARKERS,
    ):
        if topic in by_topic:
            ts = (np.asarray(by_topic[topic]) - start_ns) * 1e-9
            shift = lag_s if topic == names.SETPOINT else -tip_delay_s if topic == names.TIP_TRACKED else 0.0
            lengths[topic] = bending_lengths(ts + shift, g)
            poses[topic] = batch_tip_pose(lengths[topic], g)
    index = dict.fromkeys(rates, 0)
    sp_period = 1.0 / rates.get(names.IK_STATUS, 100.0)
    for t_ns, topic in events:
        i = index[topic]
        index[topic] += 1
        if topic == names.SETPOINT:
            msg = f.setpoint(
                t_ns, poses[topic][i, 2:5] + np.asarray(offset_m), traj_time=(t_ns - start_ns) * 1e-9
            )
        elif topic in (names.LENGTH_MEASURED, names.LENGTH_SETPOINT):
            msg = f.tube_lengths(t_ns, lengths[topic][i])
        elif topic == names.JOINT_STATES:
            msg = f.joint_state(t_ns, lengths[topic][i])
        elif topic == names.TIP_POSE:
            msg = f.tip_pose(t_ns, poses[topic][i])
        elif topic in (names.TIP_POSE_STAMPED, names.TIP_TRACKED):
            msg = f.pose_stamped(t_ns, poses[topic][i, 2:5])
        elif topic == names.BACKBONE_MARKERS:
            pts = backbone_points(lengths[topic][i], g, points_per_segment=16).reshape(-1, 3)
            msg = f.markers(t_ns, pts)
        elif topic == names.PRESSURES:
            p = 1e5 + 5e4 * np.sin(2 * math.pi * ((t_ns - start_ns) * 1e-9) / 12.0 + np.arange(6))
            msg = f.pressures(t_ns, p, p, 2e5)
        elif topic == names.IK_STATUS:
            msg = f.ik_status(t_ns, 0, 1e-3, sp_period, 2e-4)
        elif topic == names.DIAGNOSTICS:
            msg = f.diagnostics(t_ns)
        else:
            raise ValueError(f"synthetic_run: no generator for topic {topic}")
        yield topic, names.TOPIC_TYPES[topic], t_ns + 1_000_000, f.serialize(msg)


def write_bag(
    path: str | Path, items: Any, *, compression: str = "zstd", custom_data: Mapping[str, str] | None = None
) -> dict[str, int]:
    """Write (topic, type, log_time_ns, CDR) items into a new bag; returns counts per topic."""
    with BagWriter(path, compression=compression, custom_data=custom_data) as w:
        conns: dict[str, Any] = {}
        for topic, msgtype, t_ns, data in items:
            conn = conns.get(topic)
            if conn is None:
                conn = conns[topic] = w.add_topic(topic, msgtype, [qos_profile(depth=10)])
            w.write_connection(conn, t_ns, data)
        return dict(w.counts)
