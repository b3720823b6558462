"""view_node (`cbha view`): a Foxglove WebSocket server (foxglove-sdk) fed from the suite's topics.

Reads (best effort, depth 1, ``VISUALIZATION_QOS``) the measured tube lengths, tube pressures, setpoint and IK
status, taking the newest of each at its tick. At ``RATE_HZ`` of the wall clock (so it costs little next to
the suite, and under simulated time a display rate whatever the clock does) it publishes the scene
(``view_scene.scene_entities`` on ``kinematics.backbone_points`` / ``tube_points``) as
foxglove.SceneUpdate on ``/cbha/scene`` and the numbers as JSON channels: ``/cbha/view/tip_error``
(IKStatus.position_error [m] and code) and ``/cbha/view/pressures`` [Pa]. docs/view.md."""

from __future__ import annotations

from collections import deque
from typing import Any

import foxglove
import numpy as np
from foxglove import messages as fm
from foxglove.channels import SceneUpdateChannel
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from cbha_kinematics import names
from cbha_kinematics.geometry import validate_plausible_lengths
from cbha_kinematics.kinematics import backbone_points, tube_points
from cbha_kinematics.nodes.common import VISUALIZATION_QOS, declare_geometry
from cbha_kinematics.view_scene import scene_entities
from cbha_msgs.msg import IKStatus, TrajectorySetpoint, TubeLengths, TubePressures

NODE_NAME = "cbha_view"
RATE_HZ = 20.0
TRAIL_POINTS = 200  # desired path and tip trail: the newest points kept
SCENE_TOPIC = "/cbha/scene"
TIP_ERROR_TOPIC = "/cbha/view/tip_error"
PRESSURES_TOPIC = "/cbha/view/pressures"


def _entity(d: dict[str, Any], stamp: fm.Timestamp) -> fm.SceneEntity:
    def color(c: tuple[float, ...]) -> fm.Color:
        return fm.Color(r=c[0], g=c[1], b=c[2], a=c[3])
    lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, thickness=line["thickness"],
                              color=color(line["color"]),
                              points=[fm.Point3(x=x, y=y, z=z) for x, y, z in line["points"]])
             for line in d["lines"]]
    return fm.SceneEntity(timestamp=stamp, frame_id=d["frame_id"], id=d["id"], lines=lines)


class ViewNode(Node):
    """Suite topics -> Foxglove WebSocket server on ``host:port``."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765) -> None:
        super().__init__(NODE_NAME, namespace=names.DEFAULT_NAMESPACE)
        self.geometry = declare_geometry(self)
        self._lengths: np.ndarray | None = None
        self._pressures: TubePressures | None = None
        self._desired: deque[tuple[float, float, float]] = deque(maxlen=TRAIL_POINTS)
        self._trail: deque[tuple[float, float, float]] = deque(maxlen=TRAIL_POINTS)
        self._server = foxglove.start_server(host=host, port=port, name="cbha")
        self._scene = SceneUpdateChannel(SCENE_TOPIC)
        self._tip_error = foxglove.Channel(TIP_ERROR_TOPIC)
        self._pressure_channel = foxglove.Channel(PRESSURES_TOPIC)
        # The inputs are taken at the tick, not delivered to callbacks: they live on a node no executor
        # spins (same context, so the same DDS participant), each a depth-1 best-effort reader, so Python
        # wakes at 20 Hz instead of for each of the ~600 input messages per second (docs/view.md).
        self._input_node = Node(f"{NODE_NAME}_inputs", namespace=self.get_namespace(), context=self.context,
                                use_global_arguments=False, start_parameter_services=False)
        rel = names.relative
        self._input_subs = {
            key: self._input_node.create_subscription(cls, rel(topic), lambda _msg: None, VISUALIZATION_QOS)
            for key, cls, topic in (("lengths", TubeLengths, names.LENGTH_MEASURED),
                                    ("pressures", TubePressures, names.PRESSURES),
                                    ("setpoint", TrajectorySetpoint, names.SETPOINT),
                                    ("status", IKStatus, names.IK_STATUS))}
        # Wall clock (steady): a display rate for people, also under use_sim_time (a held or fast /clock)
        self.create_timer(1.0 / RATE_HZ, self._publish, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f"Foxglove WebSocket server on ws://{host}:{self._server.port}")

    def _take(self, key: str) -> Any:
        """The newest message of input ``key`` that arrived since the last tick, else None."""
        sub = self._input_subs[key]
        newest = None
        while (taken := sub.handle.take_message(sub.msg_type, False)) is not None:
            newest = taken[0]
        return newest

    def _publish(self) -> None:
        """Every tick: the newest message of each input since the last tick (older ones were overwritten)."""
        warn = self.get_logger().warn
        if (msg := self._take("lengths")) is not None:
            try:
                self._lengths = validate_plausible_lengths(msg.lengths, self.geometry, name="measured")
            except ValueError as exc:
                warn(f"view: ignoring measured lengths: {exc}", throttle_duration_sec=5.0)
        if (msg := self._take("pressures")) is not None:
            if len(msg.pressures) == self.geometry.tube_count:
                self._pressures = msg
                self._pressure_channel.log({"pressures_pa": list(msg.pressures),
                                            "supply_pa": msg.supply_pressure})
            else:
                warn(f"view: ignoring {len(msg.pressures)} pressures (expected {self.geometry.tube_count})",
                     throttle_duration_sec=5.0)
        if (msg := self._take("setpoint")) is not None:
            p = msg.position
            if np.isfinite([p.x, p.y, p.z]).all():
                self._desired.append((p.x, p.y, p.z))
        if (msg := self._take("status")) is not None:
            self._tip_error.log({"position_error_m": msg.position_error, "code": int(msg.code)})
        if self._lengths is not None:
            self._publish_scene(self._lengths)

    def _publish_scene(self, lengths: np.ndarray) -> None:
        backbone = backbone_points(lengths, self.geometry)
        tip = backbone[-1, -1]
        self._trail.append((float(tip[0]), float(tip[1]), float(tip[2])))
        pressures = self._pressures
        entities = scene_entities(backbone, tube_points(lengths, self.geometry),
                                  list(pressures.pressures) if pressures else None,
                                  pressures.supply_pressure if pressures else float("nan"),
                                  list(self._desired), list(self._trail))
        sec, nsec = self.get_clock().now().seconds_nanoseconds()
        stamp = fm.Timestamp(sec=sec, nsec=nsec)
        self._scene.log(fm.SceneUpdate(entities=[_entity(e, stamp) for e in entities]))

    def close(self) -> None:
        self._server.stop()
        self._input_node.destroy_node()
