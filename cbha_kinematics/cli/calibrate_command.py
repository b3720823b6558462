"""`cbha calibrate BAG [BAG...] -o OVERLAY.yaml [--json] [--held-out BAG ...]`: fit the model to tracker data.

Reads the tracked tip (names.TIP_TRACKED), the measured and the commanded tube lengths of each bag, fits
``calibration.fit`` (geometry and response delay) and writes a params overlay for ik_node (geometry and
``plant_delay_s``), fk_node and trajectory_node (geometry) (load it with ``cbha run --params-file
OVERLAY.yaml`` or ``--ros-args --params-file``). docs/calibration.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from cbha_kinematics import names
from cbha_kinematics.bag.errors import BagError
from cbha_kinematics.bag.reader import load_run
from cbha_kinematics.bag.validate import resolve_geometry
from cbha_kinematics.calibration import CalibrationData, CalibrationError, fit, pair_samples, rms, tip_errors
from cbha_kinematics.geometry import ManipulatorGeometry


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "calibrate",
        help="fit radius, tube length offsets and mount of the model to tracker data in bags",
        description="Fit the model side (per-segment tube-circle radius, tube length offsets, mount pitch "
                    "and offset, the tip's response delay) to the tracked tip vs the measured tube lengths "
                    "of one or more bags (scipy least_squares); write a params overlay for ik_node "
                    "(geometry, plant_delay_s), fk_node, trajectory_node (geometry).",
    )
    p.add_argument("bags", nargs="+", metavar="BAG",
                   help="bag directories with tracker data (e.g. an excitation run)")
    p.add_argument("-o", "--output", required=True, metavar="OVERLAY.yaml", help="params overlay to write")
    p.add_argument("--held-out", nargs="+", default=(), metavar="BAG",
                   help="bags not fitted: report their model error before and after")
    p.add_argument("--params-file", default=None, help="nominal geometry (default: the first bag's own)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (SI units)")
    p.set_defaults(func=cmd_calibrate)


def load_samples(path: str, nominal: ManipulatorGeometry | None, params_file: str | None
                 ) -> tuple[CalibrationData, ManipulatorGeometry]:
    """(paired samples, the bag's geometry) of one bag; CalibrationError naming the bag and the problem."""
    run = load_run(path)
    geometry, _ = resolve_geometry(run, params_file)
    if nominal is not None and (geometry.segment_count, geometry.tube_count) != (
            nominal.segment_count, nominal.tube_count):
        raise CalibrationError(f"{path}: a bag of another geometry ({geometry.segment_count} segments, "
                               f"{geometry.tube_count} tubes; the first bag has {nominal.segment_count}, "
                               f"{nominal.tube_count})")
    if len(run.tracked) == 0:
        raise CalibrationError(f"{path}: no tracker data on {names.TIP_TRACKED} (record a run with "
                               "--set driver_node:driver.plant=cosserat, or with a real tracker)")
    if len(run.measured) == 0 or run.measured.values.shape[1] != geometry.tube_count:
        raise CalibrationError(f"{path}: no measured tube lengths of {geometry.tube_count} tubes on "
                               f"{names.LENGTH_MEASURED}")
    commanded = run.length_setpoint
    has_commands = len(commanded) > 0 and commanded.values.shape[1] == geometry.tube_count
    data = pair_samples(run.measured.stamp_s, run.measured.values, run.tracked.stamp_s, run.tracked.values,
                        source=str(path), command_stamps_s=commanded.stamp_s if has_commands else None,
                        commands=commanded.values if has_commands else None)
    return data, geometry


def _figures(data: CalibrationData, before: ManipulatorGeometry, after: ManipulatorGeometry,
             delay_s: float) -> dict[str, Any]:
    e0, e1 = tip_errors(data, before), tip_errors(data, after, delay_s)
    return {"samples": len(e0), "before_mean_m": float(e0.mean()), "before_max_m": float(e0.max()),
            "before_rms_m": rms(e0), "after_mean_m": float(e1.mean()), "after_max_m": float(e1.max()),
            "after_rms_m": rms(e1)}


def cmd_calibrate(args: argparse.Namespace) -> int:
    try:
        nominal: ManipulatorGeometry | None = None
        parts = []
        for path in args.bags:
            data, geometry = load_samples(path, nominal, args.params_file)
            nominal = nominal or geometry
            parts.append(data)
        assert nominal is not None
        result = fit(CalibrationData.concatenate(parts), nominal)
        held_out = []
        for path in args.held_out:
            data, _ = load_samples(path, nominal, args.params_file)
            held_out.append({"bag": str(path),
                             **_figures(data, nominal, result.geometry, result.response_delay_s)})
    except (CalibrationError, BagError) as exc:
        print(f"cbha calibrate: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.output)
    header = (f"# cbha calibrate {' '.join(args.bags)}: {result.samples} tracker frames, tip RMS "
              f"{result.before_rms_m * 1e3:.3f} -> {result.after_rms_m * 1e3:.3f} mm; tip delay behind a "
              f"command {result.plant_delay_s * 1e3:.1f} ms.\n"
              "# Geometry overlay for ik_node, fk_node and trajectory_node only (never driver_node);\n"
              "# ik_node's plant_delay_s is the delay its target leads by (every feedback but tracker).\n")
    out.write_text(header + yaml.safe_dump(result.overlay(), sort_keys=False))
    report = {"before_rms_m": result.before_rms_m, "after_rms_m": result.after_rms_m,
              "samples": result.samples, "evaluations": result.iterations, "parameters": result.parameters,
              "response_delay_s": result.response_delay_s, "actuation_delay_s": result.actuation_delay_s,
              "plant_delay_s": result.plant_delay_s if result.delay_fitted else None,
              "overlay": str(out), "bags": list(args.bags), "held_out": held_out}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    mm = 1e3
    p = result.parameters
    print(f"calibrated on {result.samples} tracker frames of {len(args.bags)} bag(s): tip RMS "
          f"{result.before_rms_m * mm:.3f} mm -> {result.after_rms_m * mm:.3f} mm")
    print(f"  tube-circle radius [mm]: {[round(r * mm, 3) for r in p['tube_circle_radius_m']]}")
    print(f"  tube length offsets [mm]: {[round(v * mm, 3) for v in p['tube_length_offset_m']]}")
    print(f"  mount pitch {p['mount_pitch_rad']:.5f} rad, offset [mm] "
          f"{[round(v * mm, 3) for v in p['mount_offset_m']]}")
    if result.delay_fitted:
        print(f"  tip delay behind the readings {result.response_delay_s * mm:.1f} ms, readings behind the "
              f"commands {result.actuation_delay_s * mm:.1f} ms: ik_node plant_delay_s "
              f"{result.plant_delay_s:.4f} s")
    else:
        print("  no response delay fitted (the readings do not move): plant_delay_s not in the overlay")
    for h in held_out:
        print(f"  held out {h['bag']}: model error mean {h['before_mean_m'] * mm:.3f} -> "
              f"{h['after_mean_m'] * mm:.3f} mm, max {h['before_max_m'] * mm:.3f} -> "
              f"{h['after_max_m'] * mm:.3f} mm ({h['samples']} frames)")
    print(f"overlay written: {out} (cbha run --params-file {out})")
    return 0
