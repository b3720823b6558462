"""Tip goals of trajectory_node without ROS: goal and path validation, approach / blend / stop motions, and
one goal's execution with its error figures and outcome (FollowTipTrajectory action, trajectory/path).

A goal is a path (a core ``Trajectory``: timed waypoints or a named generator) started from the current
setpoint state (position, velocity, tilt). ``GoalRun`` turns it into setpoints over time:

- approach: when the setpoint is away from the path's start (or still moving, after a preemption), a
  quintic from the current state (p0, v0, a = 0) to the start at rest, of duration
  max(``min_approach_s``, 1.875·d / ``max_approach_speed_m_s``) (1.875·d/T is the peak speed of a
  min-jerk move over d in T). It is not counted in the error figures;
- path: the path's samples, t = now − start of the path;
- settle: the last point at rest until the tip is within the goal tolerance (SUCCESSFUL) or the goal
  time tolerance has passed (GOAL_TOLERANCE_VIOLATED);
- stopping (cancel, a path tolerance violation, a driver fault): a cubic velocity ramp
  v(t) = v0·(1 − 3τ² + 2τ³), τ = t/``stop_time_s``, from the current setpoint state to rest, then the
  outcome.

The error figures are those of ``cbha validate``: |FK(measured tube lengths) − desired(stamp)|, the desired
point sampled at the measurement's header stamp, over the path phase only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from enum import IntEnum
from typing import Any

import numpy as np

from cbha_kinematics import names
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.trajectories import Trajectory, TrajectorySample, WaypointTrajectory, check_reachable

MIN_SEGMENT_S = 0.05  # shortest segment of a path whose stamps are all zero (spaced by speed) [s]


class Outcome(IntEnum):
    """Result codes, = FollowTipTrajectory.Result / TrajectoryOutcome constants (test_interfaces checks)."""

    SUCCESSFUL = 0
    INVALID_GOAL = -1
    PATH_TOLERANCE_VIOLATED = -4
    GOAL_TOLERANCE_VIOLATED = -5
    DRIVER_FAULT = -10
    PREEMPTED = -11
    CANCELED = -12


@dataclass(frozen=True)
class GoalSettings:
    """Node parameters ``goal.*`` of trajectory_node (SI units)."""

    max_approach_speed_m_s: float = 0.02
    min_approach_s: float = 0.5
    approach_threshold_m: float = 0.0005
    goal_tolerance_m: float = 0.002
    goal_time_tolerance_s: float = 1.0
    stop_time_s: float = 0.3
    path_speed_m_s: float = 0.02

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"goal.{f.name} must be a finite number >= 0, got {value}")
        for name in ("max_approach_speed_m_s", "goal_tolerance_m", "path_speed_m_s", "stop_time_s"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"goal.{name} must be > 0, got {getattr(self, name)}")

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> GoalSettings:
        """From the ``goal.*`` parameters without the prefix (unknown keys ignored)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in params.items() if k in names})


# --- validation -----------------------------------------------------------------------------------
def _finite(label: str, values: Sequence[float]) -> None:
    for axis, value in zip(("x", "y", "z") if len(values) == 3 else ("theta_x", "theta_y"), values,
                           strict=True):
        if not math.isfinite(value):
            raise ValueError(f"{label}.{axis} is not finite ({value})")


def waypoint_trajectory(times_s: Sequence[float], positions_m: Sequence[Sequence[float]],
                        tilts_rad: Sequence[Sequence[float] | None] | None = None) -> WaypointTrajectory:
    """Goal waypoints -> a min-jerk WaypointTrajectory timed from the first waypoint.

    ValueError naming the waypoint for: no waypoint, a NaN/Inf value, a negative time, times not strictly
    increasing, tilt given for some waypoints only. One waypoint is a move to it (the approach) and a stop.
    """
    count = len(times_s)
    if count == 0:
        raise ValueError("goal has no waypoints (and no trajectory_name)")
    if len(positions_m) != count:
        raise ValueError(f"{count} times but {len(positions_m)} positions")
    times = [float(t) for t in times_s]
    for i, (t, p) in enumerate(zip(times, positions_m, strict=True)):
        _finite(f"waypoint {i} position", [float(v) for v in p])
        if not math.isfinite(t) or t < 0.0:
            raise ValueError(f"waypoint {i}: time_from_start {t} s must be finite and >= 0")
        if i and t <= times[i - 1]:
            raise ValueError(f"waypoint {i}: time_from_start {t:g} s is not after waypoint {i - 1}'s "
                             f"{times[i - 1]:g} s (times must increase strictly)")
    tilts = None
    if tilts_rad is not None and any(q is not None for q in tilts_rad):
        if any(q is None for q in tilts_rad):
            raise ValueError("has_tilt must be the same for every waypoint")
        for i, q in enumerate(tilts_rad):
            _finite(f"waypoint {i} tilt", [float(v) for v in q])  # type: ignore[union-attr]
        tilts = [list(map(float, q)) for q in tilts_rad]  # type: ignore[arg-type]
    positions = [list(map(float, p)) for p in positions_m]
    if count == 1:  # a move to one point: the approach gets there, the path holds it briefly
        times, positions = [0.0, MIN_SEGMENT_S], positions * 2
        tilts = tilts * 2 if tilts else None
    t0 = times[0]
    return WaypointTrajectory([t - t0 for t in times], positions, tilts)


def path_trajectory(frame_id: str, stamps_s: Sequence[float], positions_m: Sequence[Sequence[float]],
                    speed_m_s: float, pose_frame_ids: Sequence[str] = (),
                    base_frame: str = names.BASE_FRAME) -> WaypointTrajectory:
    """A nav_msgs/Path (poses in the arm's ``base_frame``, names.frame: ``cbha_base`` in the default
    namespace, ``arm1/cbha_base`` in /arm1) -> a WaypointTrajectory.

    The pose stamps are times relative to the first; when they are all zero the waypoints are spaced by
    ``speed_m_s`` (segment time = distance / speed, at least MIN_SEGMENT_S). ValueError for another frame
    (an empty frame_id is taken as the base frame) or a pose in another frame than the path, NaN/Inf, or
    stamps that do not increase.
    """
    if frame_id not in ("", base_frame):
        raise ValueError(f"path frame_id {frame_id!r} is unknown: poses must be in {base_frame!r} "
                         "(no TF lookup here)")
    if len(positions_m) == 0:
        raise ValueError("path has no poses")
    for i, pose_frame in enumerate(pose_frame_ids):
        if pose_frame not in ("", frame_id):
            raise ValueError(f"pose {i} frame_id {pose_frame!r} differs from the path's {frame_id!r}")
    for i, p in enumerate(positions_m):
        _finite(f"pose {i} position", [float(v) for v in p])
    stamps = [float(s) for s in stamps_s]
    if not all(math.isfinite(s) for s in stamps):
        raise ValueError("path pose stamps must be finite")
    relative = [s - stamps[0] for s in stamps]
    if all(r == 0.0 for r in relative):
        points = np.asarray(positions_m, dtype=float)
        gaps = np.linalg.norm(np.diff(points, axis=0), axis=1) / speed_m_s
        relative = np.concatenate([[0.0], np.cumsum(np.maximum(gaps, MIN_SEGMENT_S))]).tolist()
    return waypoint_trajectory(relative, positions_m)


def check_goal_reachable(path: Trajectory, geometry: ManipulatorGeometry, samples: int = 120) -> str:
    """'' when the path is reachable, else why: the first unreachable waypoint and its distance from the
    closest reachable point (waypoint paths), else the first unreachable time (``check_reachable``).

    Waypoints are checked one by one first: a cold point IK per waypoint is fast, the sampled check of a
    path that leaves the workspace is not (each bad sample restarts the IK).
    """
    from cbha_kinematics.ik import solve_point_ik

    if isinstance(path, WaypointTrajectory):
        seed = None
        for i, point in enumerate(path.waypoint_positions):
            res = solve_point_ik(point, geometry, initial_lengths=seed, tolerance_m=1e-9)
            if res.position_error_m > 1e-5:
                xyz = ", ".join(f"{v * 1e3:.1f}" for v in point)
                return (f"waypoint {i} ({xyz}) mm is unreachable: {res.position_error_m * 1e3:.2f} mm from "
                        "the closest reachable point")
            seed = res.lengths
    report = check_reachable(path, geometry, samples=samples)
    return "" if report.reachable else f"path leaves the workspace: {report.message}"


# --- motions ---------------------------------------------------------------------------------------
def _chi(sample: TrajectorySample) -> tuple[np.ndarray, np.ndarray]:
    tilt = sample.tilt if sample.tilt is not None else np.zeros(2)
    rate = sample.tilt_rate if sample.tilt_rate is not None else np.zeros(2)
    return np.concatenate([tilt, sample.position]), np.concatenate([rate, sample.velocity])


@dataclass
class BlendTrajectory(Trajectory):
    """Quintic from (χ0, χ̇0, χ̈ = 0) to (χ1, 0, 0) over ``duration_s``, χ = [θx, θy, x, y, z].

    With h = χ1 − χ0: χ(t) = χ0 + χ̇0·t + c3·t³ + c4·t⁴ + c5·t⁵, c3 = (10h − 6χ̇0T)/T³,
    c4 = (−15h + 8χ̇0T)/T⁴, c5 = (6h − 3χ̇0T)/T⁵ (min-jerk when χ̇0 = 0). After T: χ1 at rest.
    """

    start: np.ndarray
    start_rate: np.ndarray
    end: np.ndarray
    duration: float
    has_tilt: bool = False
    name: str = field(default="blend", init=False)
    params: dict[str, Any] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        T = float(self.duration)
        if not T > 0.0:
            raise ValueError(f"blend duration must be > 0, got {T}")
        self.duration_s = T
        h = self.end - self.start
        v0 = self.start_rate
        self._c = ((10.0 * h - 6.0 * v0 * T) / T**3, (-15.0 * h + 8.0 * v0 * T) / T**4,
                   (6.0 * h - 3.0 * v0 * T) / T**5)

    def sample(self, t_s: float) -> TrajectorySample:
        t = min(max(float(t_s), 0.0), self.duration_s)
        c3, c4, c5 = self._c
        chi = self.start + self.start_rate * t + t**3 * (c3 + t * (c4 + t * c5))
        rate = self.start_rate + t**2 * (3.0 * c3 + t * (4.0 * c4 + t * 5.0 * c5))
        if t >= self.duration_s:
            chi, rate = self.end.copy(), np.zeros_like(rate)
        tilt = (chi[:2], rate[:2]) if self.has_tilt else (None, None)
        return TrajectorySample(chi[2:], rate[2:], *tilt)


def stop_motion(state: TrajectorySample, stop_time_s: float) -> BlendTrajectory:
    """From ``state`` to rest in ``stop_time_s``: v(t) = v0·(1 − 3τ² + 2τ³), stopping v0·T/2 further."""
    chi, rate = _chi(state)
    return BlendTrajectory(chi, rate, chi + rate * stop_time_s / 2.0, stop_time_s, state.tilt is not None)


def approach_motion(state: TrajectorySample, target: TrajectorySample, settings: GoalSettings
                    ) -> BlendTrajectory | None:
    """The approach from ``state`` to ``target`` at rest (None when already there and at rest)."""
    chi0, rate0 = _chi(state)
    chi1, _ = _chi(target)
    if target.tilt is None:
        chi1[:2] = chi0[:2]
    distance = float(np.linalg.norm(chi1[2:] - chi0[2:]))
    if distance < settings.approach_threshold_m and float(np.linalg.norm(rate0)) < 1e-6:
        return None
    duration = max(settings.min_approach_s, 1.875 * distance / settings.max_approach_speed_m_s)
    return BlendTrajectory(chi0, rate0, chi1, duration, target.tilt is not None)


# --- one goal --------------------------------------------------------------------------------------
@dataclass
class GoalFeedback:
    phase: str
    desired: np.ndarray
    actual: np.ndarray | None
    error_m: float
    progress: float
    time_from_start_s: float


@dataclass
class GoalResult:
    outcome: Outcome
    message: str
    mean_error_m: float
    max_error_m: float
    final_error_m: float
    samples: int
    duration_s: float


class GoalRun:
    """One goal from its start (node clock, seconds) to its outcome; feed it tip measurements."""

    def __init__(self, path: Trajectory, state: TrajectorySample, now_s: float, settings: GoalSettings, *,
                 path_tolerance_m: float = 0.0, goal_tolerance_m: float = 0.0,
                 goal_time_tolerance_s: float = 0.0, label: str = "") -> None:
        for name, value in (("path_tolerance_m", path_tolerance_m), ("goal_tolerance_m", goal_tolerance_m),
                            ("goal_time_tolerance_s", goal_time_tolerance_s)):
            if not math.isfinite(value) or value < 0.0:
                raise ValueError(f"{name} must be finite and >= 0 (0 = default / not checked), got {value}")
        self.path = path
        self.label = label or path.name
        self.settings = settings
        self.path_tolerance_m = path_tolerance_m
        self.goal_tolerance_m = goal_tolerance_m or settings.goal_tolerance_m
        self.goal_time_tolerance_s = goal_time_tolerance_s or settings.goal_time_tolerance_s
        self.start_s = now_s
        self.approach = approach_motion(state, path.sample(0.0), settings)
        self.path_start_s = now_s + (self.approach.duration_s if self.approach else 0.0)
        self.path_end_s = self.path_start_s + float(path.duration_s)
        self.final = path.sample(float(path.duration_s))
        self._stop: BlendTrajectory | None = None
        self._stop_start_s = 0.0
        self._pending: tuple[Outcome, str] | None = None
        self.result: GoalResult | None = None
        self._sum = 0.0
        self._count = 0
        self._max = 0.0
        self.final_error_m = math.nan
        self.last_tip: np.ndarray | None = None
        self.last_error_m = math.nan

    # -- state ---------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.result is not None

    @property
    def stopping(self) -> bool:
        return self._stop is not None

    def phase(self, now_s: float) -> str:
        if self.result is not None:
            return "done"
        if self._stop is not None:
            return "stopping"
        if now_s < self.path_start_s:
            return "approach"
        return "path" if now_s <= self.path_end_s else "settle"

    def sample(self, now_s: float) -> TrajectorySample:
        """The setpoint at ``now_s`` (at rest on the last point once the path is over)."""
        if self._stop is not None:
            return self._stop.sample(now_s - self._stop_start_s)
        if now_s < self.path_start_s and self.approach is not None:
            return self.approach.sample(now_s - self.start_s)
        if now_s <= self.path_end_s:
            return self.path.sample(max(0.0, now_s - self.path_start_s))
        zero = np.zeros(2) if self.final.tilt is not None else None
        return TrajectorySample(self.final.position, np.zeros(3), self.final.tilt, zero)

    def progress(self, now_s: float) -> float:
        span = self.path_end_s - self.path_start_s
        if now_s <= self.path_start_s:
            return 0.0
        return 1.0 if span <= 0.0 else min(1.0, (now_s - self.path_start_s) / span)

    # -- inputs --------------------------------------------------------------------------------
    def on_tip(self, stamp_s: float, tip_m: np.ndarray) -> None:
        """FK of a tube-length measurement stamped ``stamp_s``: error figures, path tolerance."""
        self.last_tip = tip_m
        if self.result is not None or self._stop is not None or stamp_s < self.path_start_s:
            return
        if stamp_s <= self.path_end_s:
            desired = self.path.sample(stamp_s - self.path_start_s).position
            error = float(np.linalg.norm(tip_m - desired))
            self._sum += error
            self._count += 1
            self._max = max(self._max, error)
            self.last_error_m = error
            if self.path_tolerance_m > 0.0 and error > self.path_tolerance_m:
                t = stamp_s - self.path_start_s
                self._pending = (Outcome.PATH_TOLERANCE_VIOLATED,
                                 f"tip {error * 1e3:.2f} mm from the path at t = {t:.2f} s (path tolerance "
                                 f"{self.path_tolerance_m * 1e3:.2f} mm)")
        else:
            self.final_error_m = float(np.linalg.norm(tip_m - self.final.position))
            self.last_error_m = self.final_error_m

    def update(self, now_s: float) -> None:
        """Advance: start a stop for a pending violation, end a finished stop, judge the end of the path."""
        if self.result is not None:
            return
        if self._pending is not None and self._stop is None:
            self.stop(now_s, *self._pending)
        if self._stop is not None:
            if now_s - self._stop_start_s >= self._stop.duration_s:
                assert self._pending is not None
                self._finish(now_s, *self._pending)
            return
        if now_s <= self.path_end_s:
            return
        if self.final_error_m <= self.goal_tolerance_m:
            self._finish(now_s, Outcome.SUCCESSFUL, "")
        elif now_s > self.path_end_s + self.goal_time_tolerance_s:
            error = self.final_error_m
            final = "no measurement" if math.isnan(error) else f"{error * 1e3:.2f} mm"
            self._finish(now_s, Outcome.GOAL_TOLERANCE_VIOLATED,
                         f"tip {final} from the last point {self.goal_time_tolerance_s:g} s after the end "
                         f"(goal tolerance {self.goal_tolerance_m * 1e3:.2f} mm)")

    def stop(self, now_s: float, outcome: Outcome, message: str) -> None:
        """Stop smoothly where the setpoint is now; the outcome follows when at rest (update)."""
        if self.result is not None or self._stop is not None:
            return
        self._stop = stop_motion(self.sample(now_s), self.settings.stop_time_s)
        self._stop_start_s = now_s
        self._pending = (outcome, message)

    def end_now(self, now_s: float, outcome: Outcome, message: str) -> GoalResult:
        """End without a stop motion (preempted: the next goal blends from the current setpoint)."""
        if self.result is None:
            self._finish(now_s, outcome, message)
        assert self.result is not None
        return self.result

    def _finish(self, now_s: float, outcome: Outcome, message: str) -> None:
        mean = self._sum / self._count if self._count else math.nan
        self.result = GoalResult(outcome, message, mean, self._max if self._count else math.nan,
                                 self.final_error_m, self._count, now_s - self.start_s)

    def feedback(self, now_s: float) -> GoalFeedback:
        return GoalFeedback(self.phase(now_s), self.sample(now_s).position, self.last_tip, self.last_error_m,
                            self.progress(now_s), max(0.0, now_s - self.path_start_s))
