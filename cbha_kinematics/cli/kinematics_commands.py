"""`cbha fk | ik | track | workspace`: argument parsing and printing only; the maths is in the core.

Human-readable output by default (millimetres), ``--json`` for scripts (SI units). Geometry and IK
defaults come from config/cbha.yaml; ``--params-file`` overlays other ROS 2 params files.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

import numpy as np

from cbha_kinematics import config, names
from cbha_kinematics.geometry import ManipulatorGeometry, tube_label
from cbha_kinematics.ik import IKConfig, solve_point_ik
from cbha_kinematics.kinematics import tip_pose, tip_transform
from cbha_kinematics.sim.tracking import simulate_tracking
from cbha_kinematics.trajectories import check_reachable, trajectory_from_parameters
from cbha_kinematics.workspace import plot_workspace, sample_workspace

# names.GAIN_PRESETS plus 'default', this command's name for 'none' (config/cbha.yaml's own gains).
GAIN_PRESETS = {"default": "", **names.GAIN_PRESETS}


def _files(args: argparse.Namespace) -> list[str]:
    files = [str(config.default_config_path())]
    return files + list(args.params_file or [])


def _geometry(args: argparse.Namespace) -> ManipulatorGeometry:
    return ManipulatorGeometry.from_parameters(
        config.subtree(config.load_parameters("ik_node", *_files(args)), "geometry")
    )


def _ik_config(args: argparse.Namespace) -> IKConfig:
    files = _files(args)
    preset = GAIN_PRESETS[getattr(args, "gains", "default") or "default"]
    if preset:
        files.insert(1, str(config.preset_path(preset)))
    cfg = IKConfig.from_parameters(config.subtree(config.load_parameters("ik_node", *files), "ik"))
    task = getattr(args, "task", None)
    if task:
        from dataclasses import replace

        cfg = replace(cfg, task=task)
    return cfg


def _emit(args: argparse.Namespace, data: dict[str, Any], human: str) -> None:
    print(json.dumps(data, indent=2) if args.json else human)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="machine-readable output (SI units)")
    p.add_argument("--params-file", action="append", metavar="YAML",
                   help="extra ROS 2 params file overlaid on config/cbha.yaml (repeatable)")  # fmt: skip


# ------------------------------------------------------------------------------------------------ fk
def _cmd_fk(args: argparse.Namespace) -> int:
    g = _geometry(args)
    scale = 1e-3 if args.mm else 1.0
    lengths = np.array(args.lengths, dtype=float) * scale
    if lengths.size != g.tube_count:
        raise ValueError(
            f"fk: expected {g.tube_count} tube lengths (l11 .. l{g.segment_count}3), got {lengths.size}"
        )
    H = tip_transform(lengths, g, check_limits=not args.no_limits)
    chi = tip_pose(lengths, g)
    data = {
        "lengths_m": lengths.tolist(),
        "position": chi[2:].tolist(),
        "tilt": chi[:2].tolist(),
        "z_axis": H[:3, 2].tolist(),
        "transform": H.tolist(),
    }
    x, y, z = chi[2:] * 1e3
    human = (
        f"tip position  x = {x:9.3f} mm   y = {y:9.3f} mm   z = {z:9.3f} mm\n"
        f"tilt          θx = {math.degrees(chi[0]):7.3f}°   θy = {math.degrees(chi[1]):7.3f}°   "
        f"({chi[0]:.6f}, {chi[1]:.6f} rad)\n"
        f"tip z axis    [{H[0, 2]: .6f}, {H[1, 2]: .6f}, {H[2, 2]: .6f}]\n"
        "transform (m):\n" + "\n".join("  " + "  ".join(f"{v: .6f}" for v in row) for row in H)
    )
    _emit(args, data, human)
    return 0


# ------------------------------------------------------------------------------------------------ ik
def _cmd_ik(args: argparse.Namespace) -> int:
    g = _geometry(args)
    scale = 1e-3 if args.mm else 1.0
    target = np.array([args.x, args.y, args.z], dtype=float) * scale
    margin = _ik_config(args).limit_margin_m if args.margin_m is None else args.margin_m
    res = solve_point_ik(target, g, margin_m=margin, tolerance_m=args.tolerance_m)
    data = {
        "target": target.tolist(),
        "lengths": res.lengths.tolist(),
        "position": res.position.tolist(),
        "position_error": res.position_error_m,
        "converged": bool(res.converged),
        "iterations": res.iterations,
        "active_limits": list(res.active_limits),
        "message": res.message,
    }
    tubes = "  ".join(f"{tube_label(i)} = {v * 1e3:8.3f}" for i, v in enumerate(res.lengths))
    human = (
        f"{res.message}\n"
        f"lengths [mm]  {tubes}\n"
        f"tip [mm]      ({', '.join(f'{v * 1e3:.4f}' for v in res.position)}),"
        f" error {res.position_error_m * 1e3:.3g} mm"
    )
    _emit(args, data, human)
    return 0 if res.converged else 1


# ------------------------------------------------------------------------------------------------ track
def _parse_params(items: list[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--param: expected NAME=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def _cmd_track(args: argparse.Namespace) -> int:
    g = _geometry(args)
    cfg = _ik_config(args)
    traj = trajectory_from_parameters(args.trajectory, _parse_params(args.param))
    reach = check_reachable(traj, g, samples=60, margin_m=cfg.limit_margin_m, tolerance_m=1e-5)
    if not reach.reachable and not args.force:
        raise ValueError(f"track: {reach.message} (use --force to run anyway)")
    res = simulate_tracking(traj, g, cfg, rate_hz=args.rate_hz, duration_s=args.duration_s)
    data = {
        "trajectory": traj.name,
        "trajectory_params": traj.params,
        "gains": args.gains,
        "task": cfg.task,
        "rate_hz": args.rate_hz or cfg.rate_hz,
        **res.summary(),
        "reachable": reach.reachable,
    }
    human = (
        f"{traj.name} ({', '.join(f'{k}={v}' for k, v in traj.params.items())}), gains {args.gains}, "
        f"task {cfg.task}, {data['rate_hz']:g} Hz, kinematic-only (perfect actuators)\n"
        f"tip error     mean {res.mean_error_m * 1e3:.5f} mm   max {res.max_error_m * 1e3:.5f} mm   "
        f"rms {res.rms_error_m * 1e3:.5f} mm\n"
        f"tube range    {res.tube_min_m * 1e3:.3f} .. {res.tube_max_m * 1e3:.3f} mm "
        f"(limits {g.lower.min() * 1e3:.1f} .. {g.upper.max() * 1e3:.1f} mm)\n"
        f"status codes  {', '.join(f'{k} x{v}' for k, v in sorted(res.codes.items()))}"
    )
    _emit(args, data, human)
    return 0


# ------------------------------------------------------------------------------------------------ workspace
def _cmd_workspace(args: argparse.Namespace) -> int:
    g = _geometry(args)
    ws = sample_workspace(g, args.samples, seed=args.seed)
    data = ws.summary()
    traj_pts = None
    if args.trajectory:
        traj = trajectory_from_parameters(args.trajectory, {})
        traj_pts = traj.positions(np.linspace(0.0, traj.duration_s, 200))
    if args.plot:
        data["plot"] = str(plot_workspace(ws, args.plot, trajectory_points=traj_pts))
    mm = {k: [v * 1e3 for v in val] for k, val in data.items() if k.endswith("range_m")}
    human = (
        f"{data['samples']} random configurations inside the tube limits:\n"
        f"  x {mm['x_range_m'][0]:8.2f} .. {mm['x_range_m'][1]:8.2f} mm\n"
        f"  y {mm['y_range_m'][0]:8.2f} .. {mm['y_range_m'][1]:8.2f} mm\n"
        f"  z {mm['z_range_m'][0]:8.2f} .. {mm['z_range_m'][1]:8.2f} mm\n"
        f"  max radial reach {data['max_radial_m'] * 1e3:.2f} mm, "
        f"max tilt {math.degrees(data['max_tilt_rad']):.1f}°"
        + (f"\n  plot: {data['plot']}" if args.plot else "")
    )
    _emit(args, data, human)
    return 0


# ------------------------------------------------------------------------------------------------ register
def register(subparsers: Any) -> None:
    """Add fk, ik, track and workspace to the `cbha` parser."""
    p = subparsers.add_parser(
        "fk",
        help="forward kinematics: tube lengths -> tip pose",
        description="Tube lengths (segment-major l11 l12 l13 l21 l22 l23) -> tip pose.",
    )
    p.add_argument("lengths", nargs="+", type=float, metavar="L", help="tube lengths [m] (or mm with --mm)")
    p.add_argument("--mm", action="store_true", help="lengths in millimetres")
    p.add_argument("--no-limits", action="store_true", help="do not reject lengths outside the tube limits")
    _common(p)
    p.set_defaults(func=_cmd_fk)

    p = subparsers.add_parser("ik", help="point inverse kinematics: tip position -> tube lengths")
    p.add_argument("x", type=float)
    p.add_argument("y", type=float)
    p.add_argument("z", type=float)
    p.add_argument("--mm", action="store_true", help="target in millimetres")
    p.add_argument("--margin-m", type=float, default=None, help="keep tubes this far inside the limits [m]")
    p.add_argument("--tolerance-m", type=float, default=1e-9, help="convergence tolerance [m]")
    _common(p)
    p.set_defaults(func=_cmd_ik)

    p = subparsers.add_parser("track", help="kinematic-only resolved-rate run of a trajectory (paper Fig. 6)")
    p.add_argument("--trajectory", default="circle", help="circle (eq. 10), line, figure_eight, waypoints")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="trajectory parameter (JSON value), e.g. --param period_s=12 "
                        "--param center_m=[0,-0.005,0.18]")  # fmt: skip
    p.add_argument("--gains", choices=sorted(GAIN_PRESETS), default="default",
                   help="default: config/cbha.yaml ik_node; paper: W, K of the paper "
                        "(config/paper_gains.yaml)")  # fmt: skip
    p.add_argument("--task", choices=["position", "pose"], default=None, help="override ik.task")
    p.add_argument("--rate-hz", type=float, default=None, help="IK rate (default ik.rate_hz)")
    p.add_argument(
        "--duration-s", type=float, default=None, help="run length (default one trajectory period)"
    )
    p.add_argument("--force", action="store_true", help="run even if the reachability check fails")
    _common(p)
    p.set_defaults(func=_cmd_track)

    p = subparsers.add_parser("workspace", help="sampled workspace (paper Fig. 5)")
    p.add_argument("--samples", type=int, default=20000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--plot", metavar="PNG", help="write a scatter plot")
    p.add_argument("--trajectory", default=None, help="overlay a trajectory (e.g. circle) on the plot")
    _common(p)
    p.set_defaults(func=_cmd_workspace)
