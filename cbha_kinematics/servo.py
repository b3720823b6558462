"""Servo streaming for ik_node without ROS (tele-operation, visual servoing), in the spirit of MoveIt Servo.

Two command streams, one active source at a time (the newest command wins):

- twist: tip linear velocity [m/s] in cbha_base and tilt rates (θ̇x, θ̇y) [rad/s] (the 5-DOF pose task uses
  them); a speed above ``max_speed_m_s`` (``max_tilt_rate_rad_s``) is scaled down to it, direction kept;
- pose: a target tip position (and tilt) approached at v = min(``max_speed_m_s``, ``pose_gain``·d) along
  the straight line, d = distance of the servo target from it.

Each IK cycle ``Servo.step`` integrates the servo target χ_s = [θx, θy, x, y, z] by the commanded velocity
and hands it, with that velocity, to the IK loop as its setpoint. A command older than
``command_timeout_s`` (receipt time on the node clock, so simulated time works too), or a zero twist,
ramps the velocity linearly to zero over ``stop_ramp_s`` (DECELERATING), then holds (HALTED). A pose target
within ``pose_tolerance_m`` of FK(commanded lengths) is POSE_ACHIEVED. The target never runs more than
``max_lead_m`` ahead of FK(commanded lengths): pushing against a tube limit or the workspace edge does not
wind it up (the IK reports TUBE_LIMIT / UNREACHABLE meanwhile).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from cbha_kinematics import names
from cbha_kinematics.status import IKStatusCode


@dataclass(frozen=True)
class ServoSettings:
    """ik_node parameters ``servo.*`` (SI units)."""

    command_timeout_s: float = 0.1
    stop_ramp_s: float = 0.1
    max_speed_m_s: float = 0.05
    max_tilt_rate_rad_s: float = 0.5
    pose_gain: float = 4.0
    pose_tolerance_m: float = 0.0005
    max_lead_m: float = 0.005

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"servo.{f.name} must be a finite number >= 0, got {value}")
        for name in ("command_timeout_s", "max_speed_m_s", "pose_gain", "max_lead_m", "pose_tolerance_m"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"servo.{name} must be > 0, got {getattr(self, name)}")

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> ServoSettings:
        """From the ``servo.*`` parameters without the prefix (unknown keys ignored)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in params.items() if k in names})


def _checked(label: str, values: Sequence[float], axes: str) -> np.ndarray:
    arr = np.array([float(v) for v in values])
    for axis, value in zip(axes.split(","), arr, strict=True):
        if not math.isfinite(value):
            raise ValueError(f"{label}.{axis} is not finite ({value})")
    return arr


def _check_frame(frame_id: str, base_frame: str) -> None:
    if frame_id not in ("", base_frame):
        raise ValueError(f"frame_id {frame_id!r} is unknown: servo commands are in {base_frame!r}")


def tilt_from_quaternion(x: float, y: float, z: float, w: float) -> np.ndarray | None:
    """Tilt vector (θx, θy) [rad] of the tip z axis of orientation (x, y, z, w) (the TipPose convention:
    φ·(a_x, a_y)/|(a_x, a_y)|, φ the angle of a from the base z axis); None for the all-zero quaternion
    (orientation not given). ValueError for NaN/Inf."""
    q = _checked("orientation", (x, y, z, w), "x,y,z,w")
    norm = float(np.linalg.norm(q))
    if norm == 0.0:
        return None
    x, y, z, w = q / norm
    a = np.array([2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)])
    lateral = math.hypot(a[0], a[1])
    if lateral < 1e-15:
        return np.zeros(2)
    return math.atan2(lateral, a[2]) * a[:2] / lateral


@dataclass
class ServoStep:
    """The setpoint of one cycle and the servo's own status (None: the IK's code stands)."""

    chi: np.ndarray  # [θx, θy, x, y, z]
    chi_rate: np.ndarray
    code: IKStatusCode | None
    message: str


class Servo:
    """The servo state: feed commands (``on_twist`` / ``on_pose``), call ``step`` every IK cycle."""

    def __init__(self, settings: ServoSettings, base_frame: str = names.BASE_FRAME) -> None:
        """``base_frame``: the arm's base frame (names.frame: prefixed outside the default namespace); the
        commands' frame_id must be it or empty."""
        self.settings = settings
        self.base_frame = base_frame
        self.target: np.ndarray | None = None  # χ_s, None = inactive
        self.rate = np.zeros(5)
        self._kind = ""
        self._velocity = np.zeros(5)  # commanded twist
        self._goal: np.ndarray | None = None  # pose target χ (tilt may be None -> kept)
        self._goal_has_tilt = False
        self._rx_s = -math.inf
        self._ramp_start_s: float | None = None
        self._ramp_rate = np.zeros(5)

    @property
    def active(self) -> bool:
        """A command has arrived since the last reset (the servo then sets the setpoint every cycle)."""
        return self._kind != ""

    def reset(self) -> None:
        """Drop the servo state (another command source took over)."""
        self.target, self.rate, self._kind, self._goal, self._ramp_start_s = None, np.zeros(5), "", None, None

    def on_twist(self, linear: Sequence[float], angular_xy: Sequence[float], frame_id: str, rx_s: float
                 ) -> str:
        """A twist received at ``rx_s``: '' or a warning (scaled to the limit); ValueError: refused."""
        _check_frame(frame_id, self.base_frame)
        v = _checked("twist.linear", linear, "x,y,z")
        w = _checked("twist.angular", angular_xy, "x,y")
        warning = ""
        s = self.settings
        speed = float(np.linalg.norm(v))
        if speed > s.max_speed_m_s:
            v *= s.max_speed_m_s / speed
            warning = (f"twist speed {speed * 1e3:.1f} mm/s above servo.max_speed_m_s "
                       f"{s.max_speed_m_s * 1e3:.1f} mm/s: scaled down")
        rate = float(np.linalg.norm(w))
        if rate > s.max_tilt_rate_rad_s:
            w *= s.max_tilt_rate_rad_s / rate
            warning = warning or (f"tilt rate {rate:.3f} rad/s above servo.max_tilt_rate_rad_s "
                                  f"{s.max_tilt_rate_rad_s:.3f}: scaled down")
        self._kind, self._velocity, self._goal, self._rx_s = "twist", np.concatenate([w, v]), None, rx_s
        return warning

    def on_pose(self, position: Sequence[float], tilt: Sequence[float] | None, frame_id: str, rx_s: float
                ) -> str:
        """A pose target received at ``rx_s`` (tilt None: keep the current tilt). ValueError: refused."""
        _check_frame(frame_id, self.base_frame)
        p = _checked("pose.position", position, "x,y,z")
        q = np.zeros(2) if tilt is None else _checked("pose.tilt", tilt, "theta_x,theta_y")
        self._kind, self._goal, self._goal_has_tilt = "pose", np.concatenate([q, p]), tilt is not None
        self._rx_s = rx_s
        return ""

    def step(self, now_s: float, dt_s: float, commanded_chi: np.ndarray) -> ServoStep:
        """The servo setpoint for this cycle; ``commanded_chi`` = FK(commanded lengths) [θx, θy, x, y, z]."""
        s = self.settings
        if self.target is None:
            self.target = np.array(commanded_chi, dtype=float)
        fresh = now_s - self._rx_s <= s.command_timeout_s
        wanted, code, message = np.zeros(5), None, "servo: tracking the command"
        if fresh and self._kind == "twist":
            wanted = self._velocity
        elif fresh and self._kind == "pose" and self._goal is not None:
            goal = self._goal.copy()
            if not self._goal_has_tilt:
                goal[:2] = self.target[:2]
            offset = goal - self.target
            distance = float(np.linalg.norm(offset[2:]))
            if distance > 1e-12:
                speed = min(s.max_speed_m_s, s.pose_gain * distance)
                wanted[2:] = offset[2:] / distance * min(speed, distance / max(dt_s, 1e-9))
            wanted[:2] = np.clip(offset[:2] / max(dt_s, 1e-9), -s.max_tilt_rate_rad_s, s.max_tilt_rate_rad_s)
            if float(np.linalg.norm(goal[2:] - commanded_chi[2:])) <= s.pose_tolerance_m:
                code, message = IKStatusCode.POSE_ACHIEVED, "servo: pose target reached"
        if np.any(wanted != 0.0) or code is not None:
            self._ramp_start_s = None
            self.rate = wanted
        else:
            if self._ramp_start_s is None:
                self._ramp_start_s, self._ramp_rate = now_s, self.rate.copy()
            ramp = s.stop_ramp_s
            scale = 0.0 if ramp <= 0.0 else max(0.0, 1.0 - (now_s - self._ramp_start_s) / ramp)
            self.rate = self._ramp_rate * scale
            why = "stale command" if not fresh else "zero command"
            if np.any(self.rate != 0.0):
                code, message = IKStatusCode.DECELERATING, f"servo: {why}, decelerating"
            else:
                code, message = IKStatusCode.HALTED, f"servo: {why}, halted"
        self.target = self.target + self.rate * dt_s
        lead = self.target[2:] - commanded_chi[2:]
        norm = float(np.linalg.norm(lead))
        if norm > s.max_lead_m:  # pushing against a limit: do not wind up
            self.target[2:] = commanded_chi[2:] + lead * (s.max_lead_m / norm)
        return ServoStep(self.target.copy(), self.rate.copy(), code, message)
