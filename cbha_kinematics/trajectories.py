"""Desired tip trajectories (paper eq. 10 and more) with analytic velocities, and a reachability check.

All positions are in the frame of ``kinematics.tip_pose`` (the arm base frame with the default mount,
as in the paper), SI units. Every trajectory is built from a name and a flat parameter dict
(``make_trajectory('circle', period_s=12.0, radius_m=0.09)``), which is how the trajectory_node exposes
them as ROS parameters; waypoints can also come from a YAML or CSV file (``load_waypoints``).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .geometry import ManipulatorGeometry
from .ik import solve_point_ik  # at import: scipy's LAPACK loads in 1-3 s, not in the first start


@dataclass(frozen=True)
class TrajectorySample:
    """Desired tip state at one time: position (3,) [m], velocity (3,) [m/s], optional tilt [rad], rate."""

    position: np.ndarray
    velocity: np.ndarray
    tilt: np.ndarray | None = None
    tilt_rate: np.ndarray | None = None


def _vec(value: Any, size: int, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {size} numbers, got {value!r}") from None
    if arr.size != size:
        raise ValueError(f"{name}: expected {size} numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: values must be finite, got {arr.tolist()}")
    return arr


def _number(value: Any, name: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {value!r}") from None


def _positive(value: Any, name: str) -> float:
    x = _number(value, name)
    if not math.isfinite(x) or x <= 0.0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return x


def _finite(value: Any, name: str) -> float:
    x = _number(value, name)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x


class Trajectory:
    """Base class: ``sample(t_s)`` -> TrajectorySample; ``duration_s`` is the length of one run."""

    name: str = ""
    duration_s: float = 0.0
    params: dict[str, Any]

    def sample(self, t_s: float) -> TrajectorySample:  # pragma: no cover - abstract
        raise NotImplementedError

    def times(self, rate_hz: float) -> np.ndarray:
        """Sample times 0, 1/rate, ..., duration_s (inclusive when it falls on the grid)."""
        rate = _positive(rate_hz, "rate_hz")
        count = math.floor(self.duration_s * rate + 1e-9) + 1
        return np.arange(count) / rate

    def positions(self, times_s: Sequence[float] | np.ndarray) -> np.ndarray:
        """(N, 3) positions at the given times."""
        return np.array([self.sample(t).position for t in times_s])


@dataclass
class CircleTrajectory(Trajectory):
    """Eq. 10: x = cx + R·cos(ωt + φ0), y = cy + R·sin(ωt + φ0), z = cz; ω = 2π/period.

    Paper defaults: R = 90 mm, centre (0, −5, 180) mm, period 12 s (the printed ω = 0.52 rad/s is
    2π/12 = 0.5236 rounded).
    """

    period_s: float = 12.0
    radius_m: float = 0.090
    center_m: tuple[float, float, float] = (0.0, -0.005, 0.180)
    phase_rad: float = 0.0
    duration: float | None = None
    name: str = field(default="circle", init=False)
    params: dict[str, Any] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        self.period_s = _positive(self.period_s, "period_s")
        self.radius_m = _positive(self.radius_m, "radius_m")
        self.center_m = tuple(_vec(self.center_m, 3, "center_m").tolist())
        self.phase_rad = _finite(self.phase_rad, "phase_rad")
        self.duration_s = self.period_s if self.duration is None else _positive(self.duration, "duration_s")
        self.params = {"period_s": self.period_s, "radius_m": self.radius_m, "center_m": list(self.center_m),
                       "phase_rad": self.phase_rad, "duration_s": self.duration_s}  # fmt: skip

    def sample(self, t_s: float) -> TrajectorySample:
        w = 2.0 * math.pi / self.period_s
        a = w * _finite(t_s, "t_s") + self.phase_rad
        c, s = math.cos(a), math.sin(a)
        cx, cy, cz = self.center_m
        R = self.radius_m
        position = np.array([cx + R * c, cy + R * s, cz])
        return TrajectorySample(position, np.array([-R * w * s, R * w * c, 0.0]))


def min_jerk(tau: float) -> tuple[float, float]:
    """Minimum-jerk timing law s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ on τ ∈ [0, 1] (clamped) and ds/dτ."""
    if tau <= 0.0:
        return 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0
    t2 = tau * tau
    return t2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau)), 30.0 * t2 * (1.0 + tau * (-2.0 + tau))


@dataclass
class WaypointTrajectory(Trajectory):
    """Timed waypoints joined by minimum-jerk segments (zero velocity and acceleration at each waypoint).

    ``times_s`` strictly increasing from the first waypoint's time; before the first time the first
    waypoint is held, after the last the last. Optional ``tilts_rad`` (N, 2) are interpolated the same way.
    """

    times_s: ArrayLike = (0.0, 1.0)  # (N,)
    positions_m: ArrayLike = ((0.0, 0.0, 0.215), (0.0, 0.0, 0.215))  # (N, 3)
    tilts_rad: ArrayLike | None = None  # (N, 2)
    name: str = field(default="waypoints", init=False)
    params: dict[str, Any] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.times_s, dtype=float).reshape(-1)
        try:
            p = np.asarray(self.positions_m, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("positions_m: expected N rows of [x, y, z]") from None
        if t.size < 2:
            raise ValueError(f"waypoints: need at least 2 waypoints, got {t.size}")
        if p.shape != (t.size, 3):
            raise ValueError(f"positions_m: expected shape ({t.size}, 3), got {p.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ValueError("waypoints: times and positions must be finite")
        if np.any(np.diff(t) <= 0.0):
            i = int(np.argmax(np.diff(t) <= 0.0))
            raise ValueError(
                f"times_s must be strictly increasing: t[{i}] = {t[i]} >= t[{i + 1}] = {t[i + 1]}"
            )
        self._t, self._p = t, p
        self._tilt = None
        if self.tilts_rad is not None:
            q = np.asarray(self.tilts_rad, dtype=float)
            if q.shape != (t.size, 2) or not np.all(np.isfinite(q)):
                raise ValueError(f"tilts_rad: expected finite shape ({t.size}, 2), got {q.shape}")
            self._tilt = q
        self.duration_s = float(t[-1])
        self.params = {"waypoints": np.column_stack([t, p]).ravel().tolist()}

    @property
    def waypoint_positions(self) -> np.ndarray:
        """(N, 3) waypoint positions [m]."""
        return self._p

    def sample(self, t_s: float) -> TrajectorySample:
        t = _finite(t_s, "t_s")
        T = self._t
        i = int(np.searchsorted(T, t, side="right")) - 1
        i = min(max(i, 0), T.size - 2)
        dt = T[i + 1] - T[i]
        s, ds = min_jerk((t - T[i]) / dt)
        dp = self._p[i + 1] - self._p[i]
        tilt = tilt_rate = None
        if self._tilt is not None:
            dq = self._tilt[i + 1] - self._tilt[i]
            tilt, tilt_rate = self._tilt[i] + s * dq, dq * ds / dt
        return TrajectorySample(self._p[i] + s * dp, dp * ds / dt, tilt, tilt_rate)


def _line(start_m: Any = (0.06, -0.005, 0.20), end_m: Any = (-0.06, -0.005, 0.20), duration_s: float = 6.0,
          back_and_forth: bool = True) -> WaypointTrajectory:  # fmt: skip
    start, end = _vec(start_m, 3, "start_m"), _vec(end_m, 3, "end_m")
    T = _positive(duration_s, "duration_s")
    if back_and_forth:
        traj = WaypointTrajectory((0.0, T / 2, T), (start, end, start))
    else:
        traj = WaypointTrajectory((0.0, T), (start, end))
    traj.name = "line"
    traj.params = {"start_m": start.tolist(), "end_m": end.tolist(), "duration_s": T,
                   "back_and_forth": bool(back_and_forth)}  # fmt: skip
    return traj


@dataclass
class FigureEightTrajectory(Trajectory):
    """Lemniscate of Gerono in the xy plane: x = cx + a·sin(ωt), y = cy + (a/2)·sin(2ωt), z = cz."""

    period_s: float = 12.0
    amplitude_m: float = 0.06
    center_m: tuple[float, float, float] = (0.0, -0.005, 0.200)  # z = 180 mm is unreachable near the axis
    duration: float | None = None
    name: str = field(default="figure_eight", init=False)
    params: dict[str, Any] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        self.period_s = _positive(self.period_s, "period_s")
        self.amplitude_m = _positive(self.amplitude_m, "amplitude_m")
        self.center_m = tuple(_vec(self.center_m, 3, "center_m").tolist())
        self.duration_s = self.period_s if self.duration is None else _positive(self.duration, "duration_s")
        self.params = {"period_s": self.period_s, "amplitude_m": self.amplitude_m,
                       "center_m": list(self.center_m), "duration_s": self.duration_s}  # fmt: skip

    def sample(self, t_s: float) -> TrajectorySample:
        w = 2.0 * math.pi / self.period_s
        a = w * _finite(t_s, "t_s")
        cx, cy, cz = self.center_m
        A = self.amplitude_m
        return TrajectorySample(
            np.array([cx + A * math.sin(a), cy + 0.5 * A * math.sin(2.0 * a), cz]),
            np.array([A * w * math.cos(a), A * w * math.cos(2.0 * a), 0.0]),
        )


@dataclass
class HoldTrajectory(Trajectory):
    """Hold one point: position(t) = position_m, velocity(t) = 0 for every t (duration_s is the run length).

    Default: the straight arm at mid-length tubes, (0, 0, 2·107.5 mm), reachable by construction.
    """

    position_m: tuple[float, float, float] = (0.0, 0.0, 0.215)
    duration_s: float = 1.0
    name: str = field(default="hold", init=False)
    params: dict[str, Any] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        self.position_m = tuple(_vec(self.position_m, 3, "position_m").tolist())
        self.duration_s = _positive(self.duration_s, "duration_s")
        self.params = {"position_m": list(self.position_m), "duration_s": self.duration_s}

    def sample(self, t_s: float) -> TrajectorySample:
        _finite(t_s, "t_s")
        return TrajectorySample(np.array(self.position_m), np.zeros(3))


@dataclass
class ExcitationTrajectory(Trajectory):
    """Calibration excitation: a space-filling Lissajous path through the workspace (~60 s).

    Cylindrical about the axis through ``center_m``: azimuth φ = 2π·t/azimuth_period_s, radius
    ρ = ρ_mid + ρ_amp·sin(2π·t/radius_period_s), height z = z_c − slope·(ρ − ρ_mid) + z_amp·sin(2π·t/
    height_period_s) (the workspace's top surface falls with the radius: the tip sits lower when bent out);
    the three periods (10, 23, 17 s) are incommensurate, so within 60 s the tip sweeps six turns over radii
    ρ_mid ± ρ_amp and heights z_mid ± z_amp: every bending direction at several bend angles and lengths,
    which is what a fit of radius, length offsets and mount needs. Not the paper's circle (held out).
    """

    azimuth_period_s: float = 10.0
    radius_period_s: float = 23.0
    height_period_s: float = 17.0
    radius_mid_m: float = 0.06
    radius_amplitude_m: float = 0.033
    height_amplitude_m: float = 0.010
    height_slope: float = 0.3
    center_m: tuple[float, float, float] = (0.0, -0.005, 0.195)
    duration_s: float = 60.0
    name: str = field(default="excitation", init=False)
    params: dict[str, Any] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        for key in ("azimuth_period_s", "radius_period_s", "height_period_s", "radius_mid_m", "duration_s"):
            setattr(self, key, _positive(getattr(self, key), key))
        for key in ("radius_amplitude_m", "height_amplitude_m", "height_slope"):
            setattr(self, key, _finite(getattr(self, key), key))
        if abs(self.radius_amplitude_m) >= self.radius_mid_m:
            raise ValueError(f"radius_amplitude_m ({self.radius_amplitude_m}) must be below radius_mid_m "
                             f"({self.radius_mid_m})")
        self.center_m = tuple(_vec(self.center_m, 3, "center_m").tolist())
        self.params = {"azimuth_period_s": self.azimuth_period_s, "radius_period_s": self.radius_period_s,
                       "height_period_s": self.height_period_s, "radius_mid_m": self.radius_mid_m,
                       "radius_amplitude_m": self.radius_amplitude_m,
                       "height_amplitude_m": self.height_amplitude_m, "height_slope": self.height_slope,
                       "center_m": list(self.center_m),
                       "duration_s": self.duration_s}  # fmt: skip

    def sample(self, t_s: float) -> TrajectorySample:
        t = _finite(t_s, "t_s")
        wa, wr, wz = (2.0 * math.pi / p for p in (self.azimuth_period_s, self.radius_period_s,
                                                   self.height_period_s))
        rho = self.radius_mid_m + self.radius_amplitude_m * math.sin(wr * t)
        rho_rate = self.radius_amplitude_m * wr * math.cos(wr * t)
        c, s = math.cos(wa * t), math.sin(wa * t)
        cx, cy, cz = self.center_m
        z = cz - self.height_slope * (rho - self.radius_mid_m) + self.height_amplitude_m * math.sin(wz * t)
        position = np.array([cx + rho * c, cy + rho * s, z])
        velocity = np.array([rho_rate * c - rho * wa * s, rho_rate * s + rho * wa * c,
                             -self.height_slope * rho_rate + self.height_amplitude_m * wz * math.cos(wz * t)])
        return TrajectorySample(position, velocity)


def _waypoints(waypoints: Any = None, file: str | None = None, tilts_rad: Any = None) -> WaypointTrajectory:
    if file:
        if waypoints:
            raise ValueError("waypoints: give either 'waypoints' or 'file', not both")
        return load_waypoints(file)
    if waypoints is None:
        raise ValueError("waypoints: need 'waypoints' (flat [t, x, y, z, ...] or rows) or 'file'")
    arr = np.asarray(waypoints, dtype=float)
    if arr.ndim == 1:
        if arr.size % 4:
            raise ValueError(f"waypoints: flat list must hold [t, x, y, z] groups, got {arr.size} numbers")
        arr = arr.reshape(-1, 4)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"waypoints: expected rows [t, x, y, z], got shape {arr.shape}")
    return WaypointTrajectory(arr[:, 0], arr[:, 1:], tilts_rad)


TRAJECTORIES: dict[str, Callable[..., Trajectory]] = {
    "circle": lambda **kw: CircleTrajectory(**_rename(kw, {"duration_s": "duration"})),
    "line": _line,
    "figure_eight": lambda **kw: FigureEightTrajectory(**_rename(kw, {"duration_s": "duration"})),
    "waypoints": _waypoints,
    "hold": HoldTrajectory,
    "excitation": ExcitationTrajectory,
}
_ALIASES = {"figure8": "figure_eight", "figure-eight": "figure_eight", "eight": "figure_eight"}


def _rename(kw: dict[str, Any], names: Mapping[str, str]) -> dict[str, Any]:
    return {names.get(k, k): v for k, v in kw.items()}


def make_trajectory(name: str, **params: Any) -> Trajectory:
    """Trajectory by name ('circle', 'line', 'figure_eight', 'waypoints', 'hold',
    'excitation') and keyword parameters."""
    key = _ALIASES.get(name, name)
    if key not in TRAJECTORIES:
        raise ValueError(f"trajectory: unknown name {name!r} (known: {', '.join(TRAJECTORIES)})")
    try:
        return TRAJECTORIES[key](**params)
    except TypeError as exc:
        raise ValueError(f"trajectory {key!r}: bad parameters {sorted(params)} ({exc})") from None


def trajectory_from_parameters(name: str, params: Mapping[str, Any] | None = None) -> Trajectory:
    """Same as ``make_trajectory`` from a mapping (e.g. ROS parameters); empty values are dropped."""
    clean = {k: v for k, v in (params or {}).items() if v is not None and v != "" and v != []}
    return make_trajectory(name, **clean)


def load_waypoints(path: str | Path) -> WaypointTrajectory:
    """Waypoints from YAML (``waypoints: [[t, x, y, z], ...]`` or ``[{t, position: [x, y, z]}, ...]``)
    or CSV (header ``t_s,x_m,y_m,z_m``), SI units."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"waypoints file not found: {p}")
    rows: list[list[float]] = []
    if p.suffix.lower() == ".csv":
        with p.open(newline="") as fh:
            reader = csv.DictReader(fh)
            need = ["t_s", "x_m", "y_m", "z_m"]
            if reader.fieldnames is None or any(c not in reader.fieldnames for c in need):
                raise ValueError(f"{p}: CSV header must contain {','.join(need)}, got {reader.fieldnames}")
            for n, rec in enumerate(reader, start=2):
                try:
                    rows.append([float(rec[c]) for c in need])
                except (TypeError, ValueError):
                    raise ValueError(f"{p}:{n}: not a number in {rec}") from None
    else:
        import yaml

        doc = yaml.safe_load(p.read_text())
        items = doc.get("waypoints") if isinstance(doc, Mapping) else doc
        if not isinstance(items, list):
            raise ValueError(f"{p}: expected a 'waypoints' list")
        for i, item in enumerate(items):
            if isinstance(item, Mapping):
                if "t" not in item or "position" not in item:
                    raise ValueError(f"{p}: waypoint {i} needs 't' and 'position'")
                rows.append([float(item["t"]), *_vec(item["position"], 3, f"waypoint {i} position")])
            else:
                rows.append(_vec(item, 4, f"waypoint {i} [t, x, y, z]").tolist())
    if len(rows) < 2:
        raise ValueError(f"{p}: need at least 2 waypoints, got {len(rows)}")
    arr = np.asarray(rows)
    traj = WaypointTrajectory(arr[:, 0], arr[:, 1:])
    traj.params = {"file": str(p)}
    return traj


# ----------------------------------------------------------------------------------------------------
# reachability
# ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReachabilityReport:
    """Result of ``check_reachable``: point IK along the sampled trajectory, warm-started."""

    reachable: bool
    max_error_m: float
    worst_time_s: float
    unreachable_times_s: tuple[float, ...]
    tube_min_m: float
    tube_max_m: float
    samples: int
    lengths: np.ndarray
    message: str


def check_reachable(
    trajectory: Trajectory,
    geometry: ManipulatorGeometry,
    *,
    samples: int = 120,
    tolerance_m: float = 1e-5,
    margin_m: float = 0.0,
) -> ReachabilityReport:
    """Is every sampled point of ``trajectory`` reachable with tubes inside limits (± margin)?

    Runs the point IK at ``samples`` evenly spaced times (warm start from the previous solution, cold
    restarts when that fails; solved to 1e-9 m); a point counts as unreachable when its closest
    reachable point is farther than ``tolerance_m``.
    """
    if not isinstance(samples, (int, np.integer)) or samples < 2:
        raise ValueError(f"samples must be an integer >= 2, got {samples!r}")
    times = np.linspace(0.0, trajectory.duration_s, int(samples))
    seed = None
    errors = np.empty(times.size)
    sols = np.empty((times.size, geometry.tube_count))
    for i, t in enumerate(times):
        target = trajectory.sample(float(t)).position
        res = solve_point_ik(
            target, geometry, initial_lengths=seed, margin_m=margin_m, tolerance_m=min(tolerance_m, 1e-9)
        )
        errors[i] = res.position_error_m
        sols[i] = res.lengths
        seed = res.lengths
    bad = errors > tolerance_m
    worst = int(np.argmax(errors))
    unreachable = tuple(float(t) for t in times[bad])
    ok = not bad.any()
    if ok:
        msg = (
            f"{trajectory.name}: reachable at all {times.size} samples (max IK error "
            f"{errors.max() * 1e3:.2g} mm, tubes {sols.min() * 1e3:.2f}-{sols.max() * 1e3:.2f} mm)"
        )
    else:
        msg = (
            f"{trajectory.name}: UNREACHABLE at {bad.sum()} of {times.size} samples (first t = "
            f"{unreachable[0]:.3f} s); worst t = {times[worst]:.3f} s, {errors[worst] * 1e3:.3f} mm "
            "from the closest reachable point"
        )
    return ReachabilityReport(ok, float(errors.max()), float(times[worst]), unreachable, float(sols.min()),
                              float(sols.max()), int(times.size), sols, msg)  # fmt: skip
