"""Offline validation of a recorded run (no ROS): FK of the measured tube lengths vs the desired path.

Method (the paper's Sect. 3 check, Table 2 / Figs. 6-8):

* actual tip position = ``batch_tip_pose`` (the kinematics core, eq. 4) of every
  ``/cbha/tube_lengths/measured`` sample, at its header stamp (measurement time);
* desired position = ``/cbha/setpoint`` (header stamp = when the tip should be there), linearly
  interpolated at the measurement stamps; only measurements inside the setpoints' stamp range count;
* error = |desired(t) - actual(t)| at the *same* stamp: no lag compensation flatters the numbers.
  The lag that would minimise the RMS error, and the RMS after removing it, are reported separately
  (``tracking_lag_s``, ``rms_error_lag_compensated_m``) as a diagnostic only.

``validate_bag(path) -> ValidationReport``; ``report.to_json_dict()`` for scripts, ``report.table()``
for people (mm at this edge only). Pure: no rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cbha_kinematics import config, names
from cbha_kinematics.bag.errors import BagContentError
from cbha_kinematics.bag.reader import RunData, Series, geometry_parameters, load_run
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import batch_tip_pose
from cbha_kinematics.status import IKStatusCode
from cbha_kinematics.truth import tracker_truth, truth_table_lines

# The paper's Table 2 (average tip position error, mm).
PAPER_TABLE2 = (
    ("Braganza et al. [13]", "OctArm-V", "Feed-forward neural network", 30.0),
    ("Li et al. [14]", "Pneumatic actuator muscle", "Adaptive Kalman filter", 2.31),
    ("Present method (paper)", "Two-stage elephant trunk", "Resolved rate algorithm", 3.51),
)
LIMIT_TOLERANCE_M = 1e-4  # a tube within 0.1 mm of a limit counts as "at the limit"
MAX_LAG_S = 1.0


@dataclass
class AxisStats:
    mean_abs_m: float
    max_abs_m: float
    rms_m: float
    bias_m: float  # mean of desired - actual


@dataclass
class RateStats:
    """Rate of one stream from its header stamps."""

    count: int
    rate_hz: float
    period_mean_s: float
    period_std_s: float
    period_max_s: float


@dataclass
class ValidationReport:
    """Numbers of one validated run (SI)."""

    bag: str
    duration_s: float
    message_counts: dict[str, int]
    geometry_source: str
    samples: int
    interval_s: tuple[float, float]  # validated span of measurement stamps, s after the first message
    mean_error_m: float
    max_error_m: float
    rms_error_m: float
    median_error_m: float
    p95_error_m: float
    per_axis: dict[str, AxisStats]
    tracking_lag_s: float
    rms_error_lag_compensated_m: float
    tube_min_m: list[float]
    tube_max_m: list[float]
    tube_range_use: list[float]
    limit_hits_measured: dict[str, list[int]]
    limit_hits_commanded: dict[str, list[int]]
    peak_pressure_pa: list[float]
    peak_supply_pressure_pa: float
    ik_status_counts: dict[str, int]
    rates: dict[str, RateStats]
    ik_cycle: dict[str, float]
    invalid_measurements: int = 0
    trajectory: str = ""  # the trajectory_name validated ("" = every setpoint)
    trajectories: dict[str, int] = field(default_factory=dict)  # setpoints per trajectory_name in the bag
    truth: dict[str, float] = field(default_factory=dict)  # tracker figures (truth.tracker_truth), {} = none
    # Per-sample arrays for plots (not in JSON).
    series: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def to_json_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (SI units; keys named with their unit)."""

        def clean(x: Any) -> Any:
            if isinstance(x, float):
                return x if math.isfinite(x) else None
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            if isinstance(x, list | tuple):
                return [clean(v) for v in x]
            if isinstance(x, AxisStats | RateStats):
                return clean(dict(x.__dict__))
            return x

        out = {k: v for k, v in self.__dict__.items() if k not in ("series", "truth")}
        out.update(self.truth)
        out["paper_table2_mm"] = {name: err for name, _, _, err in PAPER_TABLE2}
        return clean(out)

    def table(self) -> str:
        """The paper's Table 2 with this run's row, then the run's statistics (mm at this edge)."""
        mm = 1e3
        rows = [
            *PAPER_TABLE2,
            (
                "This run (cbha)",
                "CBHA, 2 segments, simulated",
                "Resolved rate (eq. 7)",
                self.mean_error_m * mm,
            ),
        ]
        w = (24, 30, 30)
        lines = [
            "Table 2: error comparison of different methods (mean tip position error)",
            f"{'Authors':<{w[0]}} {'Manipulator':<{w[1]}} {'Method':<{w[2]}} {'Error (mm)':>10}",
            "-" * (sum(w) + 13),
        ]
        lines += [f"{a:<{w[0]}} {b:<{w[1]}} {c:<{w[2]}} {e:>10.2f}" for a, b, c, e in rows]
        lines += [
            "",
            f"bag {self.bag}: {self.duration_s:.2f} s, {self.samples} aligned samples over "
            f"[{self.interval_s[0]:.2f}, {self.interval_s[1]:.2f}] s; geometry from {self.geometry_source}",
            "setpoints validated: "
            + (f"trajectory {self.trajectory!r}" if self.trajectory else "all")
            + " (in the bag: "
            + ", ".join(f"{k or '<unnamed>'} {v}" for k, v in self.trajectories.items())
            + ")",
            f"tip error (mm):  mean {self.mean_error_m * mm:.3f}  max {self.max_error_m * mm:.3f}  "
            f"RMS {self.rms_error_m * mm:.3f}  median {self.median_error_m * mm:.3f}  "
            f"p95 {self.p95_error_m * mm:.3f}",
        ]
        lines += truth_table_lines(self.truth)
        for axis, s in self.per_axis.items():
            lines.append(
                f"  {axis}: mean|e| {s.mean_abs_m * mm:.3f}  max|e| {s.max_abs_m * mm:.3f}  "
                f"RMS {s.rms_m * mm:.3f}  bias {s.bias_m * mm:+.3f}"
            )
        lines.append(
            f"  (diagnostic) lag {self.tracking_lag_s * 1e3:.0f} ms would give RMS "
            f"{self.rms_error_lag_compensated_m * mm:.3f} mm; the numbers above are lag-free"
        )
        lines.append("tube  min (mm)  max (mm)  range use  at/below min  at/above max  cmd@min  cmd@max")
        for i in range(len(self.tube_min_m)):
            label = f"l{i // 3 + 1}{i % 3 + 1}"
            lines.append(
                f"{label:<5} {self.tube_min_m[i] * mm:8.2f}  {self.tube_max_m[i] * mm:8.2f}  "
                f"{self.tube_range_use[i] * 100:8.1f}%  {self.limit_hits_measured['lower'][i]:12d}  "
                f"{self.limit_hits_measured['upper'][i]:12d}  {self.limit_hits_commanded['lower'][i]:7d}  "
                f"{self.limit_hits_commanded['upper'][i]:7d}"
            )
        if self.peak_pressure_pa:
            peaks = "  ".join(f"{p / 1e5:.3f}" for p in self.peak_pressure_pa)
            lines.append(
                f"peak chamber pressure (bar): {peaks}; peak supply {self.peak_supply_pressure_pa / 1e5:.3f}"
            )
        if self.ik_status_counts:
            lines.append("IK status: " + ", ".join(f"{k} {v}" for k, v in self.ik_status_counts.items()))
        for topic, r in self.rates.items():
            lines.append(
                f"rate {topic}: {r.rate_hz:.1f} Hz ({r.count} msgs), period mean "
                f"{r.period_mean_s * 1e3:.2f} ms, std {r.period_std_s * 1e3:.2f} ms, "
                f"max {r.period_max_s * 1e3:.2f} ms"
            )
        if self.ik_cycle:
            c = self.ik_cycle
            lines.append(
                f"IK cycle: period mean {c['period_mean_s'] * 1e3:.2f} ms, p99 "
                f"{c['period_p99_s'] * 1e3:.2f} ms; compute mean {c['compute_mean_s'] * 1e3:.3f} ms, "
                f"p99 {c['compute_p99_s'] * 1e3:.3f} ms, max {c['compute_max_s'] * 1e3:.3f} ms"
            )
        if self.invalid_measurements:
            lines.append(f"invalid (non-finite) measurements skipped: {self.invalid_measurements}")
        return "\n".join(lines)


def resolve_geometry(run: RunData, params_file: str | None) -> tuple[ManipulatorGeometry, str]:
    """--params-file wins; else the geometry the recorder stored in the bag; else config/cbha.yaml."""
    if params_file:
        params = config.subtree(config.load_parameters("validate", params_file), "geometry")
        return ManipulatorGeometry.from_parameters(params), str(params_file)
    stored = geometry_parameters(run)
    if stored is not None:
        try:
            return ManipulatorGeometry.from_parameters(stored), "bag custom_data (cbha.geometry)"
        except ValueError as exc:
            raise BagContentError(run.path, f"stored geometry is invalid: {exc}") from exc
    return ManipulatorGeometry.default(), f"{config.default_config_path()} (bag stores none)"


def _rate(series: Series) -> RateStats | None:
    if len(series) < 2:
        return None
    t = np.sort(series.stamp_s)
    dt = np.diff(t)
    span = t[-1] - t[0]
    return RateStats(
        len(series),
        (len(series) - 1) / span if span > 0 else math.inf,
        float(dt.mean()),
        float(dt.std()),
        float(dt.max()),
    )


def _sorted_setpoints(setpoint: Series) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(setpoint.stamp_s, kind="stable")
    ts, pos = setpoint.stamp_s[order], setpoint.values[order]
    keep = np.concatenate([[True], np.diff(ts) > 0])
    return ts[keep], pos[keep]


def _interp(ts: np.ndarray, pos: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.column_stack([np.interp(t, ts, pos[:, k]) for k in range(pos.shape[1])])


def _desired_at(setpoint: Series, t: np.ndarray) -> np.ndarray:
    """Desired position at stamps t: linear interpolation of the setpoints by their stamps."""
    return _interp(*_sorted_setpoints(setpoint), t)


def _best_lag(setpoint: Series, t: np.ndarray, actual: np.ndarray) -> tuple[float, float]:
    """Lag τ in [0, MAX_LAG_S] minimising RMS |desired(t - τ) - actual(t)| (diagnostic; 1 ms resolution)."""
    ts, pos = _sorted_setpoints(setpoint)
    lo, hi = ts[0], ts[-1]

    def rms(lag: float) -> float:
        m = (t - lag >= lo) & (t - lag <= hi)
        if m.sum() < max(10, 0.5 * len(t)):
            return math.inf
        e = _interp(ts, pos, t[m] - lag) - actual[m]
        return float(np.sqrt(np.mean(np.einsum("ij,ij->i", e, e))))

    coarse = min(np.arange(0.0, MAX_LAG_S + 1e-9, 0.02), key=rms)
    fine = np.arange(max(0.0, coarse - 0.02), coarse + 0.02 + 1e-9, 0.001)
    lag = float(min(fine, key=rms))
    return lag, rms(lag)


def _limit_hits(values: np.ndarray, g: ManipulatorGeometry) -> dict[str, list[int]]:
    n = g.tube_count
    if values.size == 0:
        return {"lower": [0] * n, "upper": [0] * n}
    return {
        "lower": [int(v) for v in (values <= g.lower + LIMIT_TOLERANCE_M).sum(axis=0)],
        "upper": [int(v) for v in (values >= g.upper - LIMIT_TOLERANCE_M).sum(axis=0)],
    }


def _mean(values: np.ndarray) -> float:
    """Mean with an exactly rounded sum (math.fsum): the same values give the same last bit whatever the
    array's memory layout (numpy's SIMD pairwise sum may not: two bit-identical sim-time bags once
    validated to mean errors one ulp apart)."""
    return math.fsum(values.tolist()) / len(values)


def validate_run(
    run: RunData, geometry: ManipulatorGeometry, geometry_source: str = "given", trajectory: str | None = None
) -> ValidationReport:
    """The report for decoded run data (see module doc).

    ``trajectory``: validate only over the setpoints with this trajectory_name (e.g. 'circle', leaving
    out an approach move); None = every setpoint.
    """
    meas, sp = run.measured, run.setpoint
    names_in_bag: dict[str, int] = {}
    for name in run.setpoint_names:
        names_in_bag[name] = names_in_bag.get(name, 0) + 1
    if trajectory:
        if len(run.setpoint_names) != len(sp) or trajectory not in names_in_bag:
            raise BagContentError(
                run.path,
                f"no setpoints of trajectory {trajectory!r} "
                f"(trajectories in the bag: {names_in_bag or 'none'})",
            )
        keep = np.array([n == trajectory for n in run.setpoint_names])
        sp = Series(sp.stamp_s[keep], sp.log_s[keep], sp.values[keep])
    if len(meas) == 0:
        raise BagContentError(
            run.path, f"no messages on {names.LENGTH_MEASURED} (topics: {sorted(run.message_counts)})"
        )
    if len(sp) == 0:
        raise BagContentError(
            run.path, f"no messages on {names.SETPOINT} (topics: {sorted(run.message_counts)})"
        )
    if meas.values.shape[1] != geometry.tube_count:
        raise BagContentError(
            run.path,
            f"{names.LENGTH_MEASURED} has {meas.values.shape[1]} lengths per message, "
            f"the geometry has {geometry.tube_count} tubes",
        )
    finite = np.isfinite(meas.values).all(axis=1) & (meas.values > 0).all(axis=1)
    invalid = int((~finite).sum())
    lo, hi = sp.stamp_s.min(), sp.stamp_s.max()
    inside = finite & (meas.stamp_s >= lo) & (meas.stamp_s <= hi)
    if inside.sum() == 0:
        raise BagContentError(
            run.path,
            f"measurement stamps [{meas.stamp_s.min():.3f}, {meas.stamp_s.max():.3f}] s "
            f"do not overlap the setpoint stamps [{lo:.3f}, {hi:.3f}] s",
        )
    t = meas.stamp_s[inside]
    order = np.argsort(t, kind="stable")
    t = t[order]
    L = meas.values[inside][order]
    pose = batch_tip_pose(geometry.model_lengths(L), geometry)
    actual = pose[:, 2:5]
    desired = _desired_at(sp, t)
    diff = desired - actual
    err = np.linalg.norm(diff, axis=1)
    per_axis = {
        axis: AxisStats(
            _mean(np.abs(diff[:, k])),
            float(np.abs(diff[:, k]).max()),
            math.sqrt(_mean(diff[:, k] ** 2)),
            _mean(diff[:, k]),
        )
        for k, axis in enumerate("xyz")
    }
    lag, lag_rms = _best_lag(sp, t, actual)

    all_L = meas.values[finite]
    span = geometry.upper - geometry.lower
    tmin, tmax = all_L.min(axis=0), all_L.max(axis=0)
    codes: dict[str, int] = {}
    ik_cycle: dict[str, float] = {}
    if len(run.ik_status):
        for code, n in zip(
            *np.unique(run.ik_status.values[:, 0].astype(int), return_counts=True), strict=True
        ):
            try:
                name = IKStatusCode(int(code)).name
            except ValueError:
                name = f"UNKNOWN_{int(code)}"
            codes[name] = int(n)
        per = run.ik_status.values[:, 2]
        per = per[np.isfinite(per) & (per > 0)]
        comp = run.ik_status.values[:, 3]
        comp = comp[np.isfinite(comp)]
        if per.size:
            ik_cycle.update(
                period_mean_s=float(per.mean()),
                period_p99_s=float(np.percentile(per, 99)),
                period_max_s=float(per.max()),
                rate_hz=float(1.0 / per.mean()),
            )
        if comp.size:
            ik_cycle.update(
                compute_mean_s=float(comp.mean()),
                compute_p99_s=float(np.percentile(comp, 99)),
                compute_max_s=float(comp.max()),
            )
        if "period_mean_s" not in ik_cycle or "compute_mean_s" not in ik_cycle:
            ik_cycle = {}
    rates = {}
    for topic, series in (
        (names.LENGTH_MEASURED, meas),
        (names.SETPOINT, sp),
        (names.LENGTH_SETPOINT, run.length_setpoint),
        (names.IK_STATUS, run.ik_status),
        (names.PRESSURES, run.pressures),
    ):
        r = _rate(series)
        if r is not None:
            rates[topic] = r
    t0 = float(t[0])
    return ValidationReport(
        bag=str(run.path),
        duration_s=run.duration_s,
        message_counts=dict(run.message_counts),
        geometry_source=geometry_source,
        samples=len(t),
        interval_s=(float(t[0]), float(t[-1])),
        mean_error_m=_mean(err),
        max_error_m=float(err.max()),
        rms_error_m=math.sqrt(_mean(err * err)),
        median_error_m=float(np.median(err)),
        p95_error_m=float(np.percentile(err, 95)),
        per_axis=per_axis,
        tracking_lag_s=lag,
        rms_error_lag_compensated_m=lag_rms,
        tube_min_m=[float(v) for v in tmin],
        tube_max_m=[float(v) for v in tmax],
        tube_range_use=[float(v) for v in (tmax - tmin) / span],
        limit_hits_measured=_limit_hits(all_L, geometry),
        limit_hits_commanded=_limit_hits(run.length_setpoint.values, geometry),
        peak_pressure_pa=[float(v) for v in run.pressures.values.max(axis=0)] if len(run.pressures) else [],
        peak_supply_pressure_pa=float(run.supply_pressure.values.max()) if len(run.pressures) else 0.0,
        ik_status_counts=codes,
        rates=rates,
        ik_cycle=ik_cycle,
        invalid_measurements=invalid,
        trajectory=trajectory or "",
        trajectories=names_in_bag,
        truth=tracker_truth(run.tracked.stamp_s, run.tracked.values, sp.stamp_s, sp.values,
                            meas.stamp_s[finite], meas.values[finite], geometry),
        series={
            "t": t - t0,
            "desired": desired,
            "actual": actual,
            "error": err,
            "diff": diff,
            "lengths_t": meas.stamp_s[finite] - t0,
            "lengths": all_L,
            "setpoint_lengths_t": run.length_setpoint.stamp_s - t0,
            "setpoint_lengths": run.length_setpoint.values,
            "pressures_t": run.pressures.stamp_s - t0,
            "pressures": run.pressures.values,
            "supply": run.supply_pressure.values[:, 0] if len(run.pressures) else np.zeros(0),
            "lower": geometry.lower,
            "upper": geometry.upper,
        },
    )


def validate_bag(
    path: str | Path,
    *,
    params_file: str | None = None,
    progress: bool = False,
    trajectory: str | None = None,
) -> ValidationReport:
    """Load a bag and validate it; BagError on bad bags (``plots.write_plots(report, dir)`` draws it).

    ``trajectory``: only the setpoints with this trajectory_name (see validate_run).
    """
    run = load_run(path, progress=progress)
    geometry, source = resolve_geometry(run, params_file)
    return validate_run(run, geometry, source, trajectory=trajectory)
