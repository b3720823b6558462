"""Kinematics core: speed (µs per IK step, batch FK poses/s) and accuracy figures, printed not asserted.

(a) µs per IK step (FK + Jacobian + solve), our ``ResolvedRateIK.step`` vs the paper transcription
    (``paper_reference.ik_step``: eqs. 1-4, central-difference Jacobian, eq. 7 with explicit inverses);
(b) batch FK throughput (poses/s) of ``batch_tip_pose`` vs a per-sample Python loop of ``tip_pose``;
(c) accuracy: FK vs backbone-ODE integration, Jacobian vs central differences, the paper circle.

    python bench/bench_kinematics.py [--quick]
Targets (issues 3, 12): ≤ 20 µs per IK step, 5-DOF step ≥ 9x the transcription, ≥ 1e6 poses/s,
FK ≤ 1e-9 m, J ≤ 1e-6 relative, circle mean ≤ 0.01 mm / max ≤ 0.05 mm with default gains.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cbha_kinematics import kinematics as kin
from cbha_kinematics import paper_reference as paper
from cbha_kinematics.geometry import TUBE_ANGLES_RAD, ManipulatorGeometry
from cbha_kinematics.ik import IKConfig, ResolvedRateIK
from cbha_kinematics.sim.tracking import simulate_tracking
from cbha_kinematics.trajectories import make_trajectory

CLOCK = time.process_time  # CPU time of this process: robust when teammates load the 2 cores


def best_time(fn, n: int, repeats: int = 5) -> float:
    """Mean seconds per call over the best of ``4·repeats`` short batches (n/4 calls each), by CLOCK
    (process CPU time unless --wall): short batches catch the quiet moments of a shared machine."""
    best = math.inf
    per = max(n // 4, 1)
    for _ in range(4 * repeats):
        t0 = CLOCK()
        for _ in range(per):
            fn()
        best = min(best, (CLOCK() - t0) / per)
    return best


def bench_ik_step(g: ManipulatorGeometry, n: int) -> None:
    rng = np.random.default_rng(1)
    configs = rng.uniform(0.095, 0.12, (64, 6))
    # tracking-like setpoints (0.17 mm ahead, moving), as the ik_node sees them along a trajectory
    ahead = np.array([0, 0, 1e-4, -1e-4, 1e-4])
    targets = np.array([kin.tip_pose(c, g) + ahead for c in configs])
    zeros = np.array([0.0, 0.0, 0.02, 0.03, 0.0])
    print("(a) IK step = validate + FK + Jacobian + weights + solve + limits + rate limit + IKStep")
    rows = []
    for label, cfg in (
        ("ours, task position (default)", IKConfig.default()),
        ("ours, task pose (5-DOF)", IKConfig(task="pose")),
    ):
        ik = ResolvedRateIK(g, cfg)
        i = [0]

        def one(ik=ik, i=i):
            k = i[0] = (i[0] + 1) & 63
            ik.step(configs[k], targets[k], zeros, 0.005)

        rows.append((label, best_time(one, n)))
    lst = configs[0].tolist()
    rows.append(("ours, FK + analytic J only", best_time(lambda: kin.pose_jacobian(lst, g), n)))
    W = np.diag([1, 1, 1, 0.5, 1, 1.0])
    K = np.diag([0.005, 0.005, 10, 10, 0.05])
    r = g.tube_circle_radius_m[0]
    j = [0]

    def paper_step():
        k = j[0] = (j[0] + 1) & 63
        paper.ik_step(configs[k], targets[k], zeros, 0.005, r, W, K)

    rows.append(
        ("paper transcription (eqs. 1-4, numerical J, eq. 7)", best_time(paper_step, max(n // 20, 200)))
    )
    ref = rows[-1][1]
    for label, t in rows:
        print(f"    {label:52s} {t * 1e6:9.2f} µs/step   {ref / t:7.1f}x faster than the transcription")
    print(
        f"    target ≤ 20 µs/step: {'MET' if rows[0][1] <= 20e-6 else 'NOT MET'} ({rows[0][1] * 1e6:.1f} µs)"
    )
    pose_ratio = ref / rows[1][1]
    verdict = "MET" if pose_ratio >= 9.0 else "NOT MET"
    print(f"    target 5-DOF step ≥ 9x the transcription (same run): {verdict} ({pose_ratio:.1f}x; "
          f"position task {ref / rows[0][1]:.1f}x)")  # fmt: skip


def bench_batch(g: ManipulatorGeometry, n_batch: int, n_loop: int) -> None:
    rng = np.random.default_rng(2)
    L = rng.uniform(0.09, 0.125, (n_batch, 6))
    kin.batch_tip_pose(L[:1000], g)
    t_batch = best_time(lambda: kin.batch_tip_pose(L, g), 1, repeats=3) / n_batch
    small = L[:n_loop]
    t_loop = best_time(lambda: [kin.tip_pose(x, g) for x in small], 1, repeats=3) / n_loop
    r = g.tube_circle_radius_m[0]
    t_paper = best_time(lambda: [paper.pose(x, r) for x in small[: n_loop // 4]], 1, repeats=3) / (
        n_loop // 4
    )
    print(f"(b) batch FK, N = {n_batch} (chunks of 32768)")
    print(f"    batch_tip_pose          {1 / t_batch:14,.0f} poses/s")
    print(
        f"    loop of tip_pose        {1 / t_loop:14,.0f} poses/s   batch is {t_loop / t_batch:6.1f}x faster"
    )
    print(
        f"    loop of paper eqs. 1-4  {1 / t_paper:14,.0f} poses/s   "
        f"batch is {t_paper / t_batch:6.1f}x faster"
    )
    print(f"    target ≥ 1,000,000 poses/s: {'MET' if 1 / t_batch >= 1e6 else 'NOT MET'}")


def _ode_tip(lengths, g):
    """Backbone ODE truth (the same as test/test_kinematics.py): RK4 with many steps per segment."""
    from scipy.integrate import solve_ivp

    R, p = np.eye(3), np.zeros(3)
    for k, r in enumerate(g.tube_circle_radius_m):
        M = np.array([[1.0, r * math.sin(f), -r * math.cos(f)] for f in TUBE_ANGLES_RAD])
        s, a, b = np.linalg.solve(M, lengths[3 * k : 3 * k + 3])
        W = np.array([[0, 0, b / s], [0, 0, -a / s], [-b / s, a / s, 0]])

        def rhs(_t, y, W=W):
            Rm = y[3:].reshape(3, 3)
            return np.concatenate([Rm[:, 2], (Rm @ W).ravel()])

        y = solve_ivp(rhs, (0, s), np.concatenate([p, R.ravel()]), method="DOP853", rtol=1e-13, atol=1e-15).y[
            :, -1
        ]
        p, R = y[:3], y[3:].reshape(3, 3)
    return p


def bench_accuracy(g: ManipulatorGeometry, n: int) -> None:
    rng = np.random.default_rng(3)
    configs = list(rng.uniform(0.09, 0.125, (n, 6)))
    home = g.home_lengths()
    near = [kin.lengths_from_arc([[e * 0.6, e * 0.8, 0.105], [-e, 2 * e, 0.11]], g) for e in (1e-9, 1e-12)]
    special = [home, *near]
    fk_err = max(np.abs(kin.tip_pose(c, g)[2:] - _ode_tip(c, g)).max() for c in configs + special)
    fk_special = max(np.abs(kin.tip_pose(c, g)[2:] - _ode_tip(c, g)).max() for c in special)

    def rel(c):
        _, J = kin.pose_and_jacobian(c, g)
        Jn = np.empty_like(J)
        for i in range(6):
            d = np.zeros(6)
            d[i] = 1e-6
            Jn[:, i] = (kin.tip_pose(c + d, g) - kin.tip_pose(c - d, g)) / 2e-6
        return np.abs(J - Jn).max() / np.abs(Jn).max()

    j_err = max(rel(c) for c in configs + special)
    j_special = max(rel(c) for c in special)
    print(f"(c) accuracy over {n} random configurations + straight pose + 1e-9 / 1e-12 rad from it")
    print(f"    FK vs backbone ODE (DOP853)     max {fk_err:.2e} m (straight/near {fk_special:.2e} m)"
          f"   target ≤ 1e-9 m: {'MET' if fk_err <= 1e-9 else 'NOT MET'}")  # fmt: skip
    print(f"    J vs central differences        max {j_err:.2e} relative (straight/near {j_special:.2e})"
          f"   target ≤ 1e-6: {'MET' if j_err <= 1e-6 else 'NOT MET'}")  # fmt: skip
    paper_straight = paper.pose(home, g.tube_circle_radius_m[0])
    print(f"    paper eqs. 1-4 at the straight pose: χ = {np.array2string(paper_straight, precision=3)}"
          " (0/0 or rounding noise where ours is exact)")  # fmt: skip
    diffs = [
        np.linalg.norm(paper.pose(c, g.tube_circle_radius_m[0])[2:] - kin.tip_pose(c, g)[2:]) for c in configs
    ]
    print(f"    printed eq. 2 (no Rz(−β)) vs torsion-free tip: mean {np.mean(diffs) * 1e3:.1f} mm,"
          f" max {np.max(diffs) * 1e3:.1f} mm")  # fmt: skip


def bench_tracking(g: ManipulatorGeometry) -> None:
    circle = make_trajectory("circle")
    print("(d) kinematic-only tracking of the paper circle (eq. 10: R 90 mm, centre (0, −5, 180) mm, 12 s)")
    paper_cfg = IKConfig.preset("paper_gains")
    runs = [("default gains (config/cbha.yaml)", IKConfig.default(), None)]
    runs += [(f"paper W, K, position task, {hz} Hz", paper_cfg, hz) for hz in (200, 100, 10)]
    pose_cfg = IKConfig(task="pose", joint_weights=paper_cfg.joint_weights, gains=paper_cfg.gains,
                        joint_limit_avoidance=False, nullspace_gain=0.0)  # fmt: skip
    runs.append(("paper W, K, 5-DOF eq. 7 (tilt held)", pose_cfg, None))
    for label, cfg, hz in runs:
        res = simulate_tracking(circle, g, cfg, rate_hz=hz)
        print(f"    {label:40s} mean {res.mean_error_m * 1e3:9.5f} mm  max {res.max_error_m * 1e3:9.5f} mm"
              f"  rms {res.rms_error_m * 1e3:9.5f} mm  tubes {res.tube_min_m * 1e3:6.2f}.."
              f"{res.tube_max_m * 1e3:6.2f} mm")  # fmt: skip
    print("    paper (Table 2): 3.51 mm average error")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--wall", action="store_true", help="time with perf_counter (wall) instead of CPU time")
    args = ap.parse_args()
    global CLOCK
    if args.wall:
        CLOCK = time.perf_counter
    print(
        f"timing clock: {'wall (perf_counter)' if args.wall else 'process CPU time (process_time)'}, "
        "best of 20 short batches"
    )
    g = ManipulatorGeometry.default()
    print(f"geometry: r = {g.tube_circle_radius_m[0] * 1e3:.1f} mm, tubes {g.lower[0] * 1e3:.0f}-"
          f"{g.upper[0] * 1e3:.0f} mm, torsion_free={g.torsion_free}; "
          f"Python {sys.version.split()[0]}")  # fmt: skip
    bench_ik_step(g, 2000 if args.quick else 20000)
    bench_batch(g, 200_000 if args.quick else 1_000_000, 5000 if args.quick else 20000)
    bench_accuracy(g, 20 if args.quick else 100)
    bench_tracking(g)
    return 0


if __name__ == "__main__":
    sys.exit(main())
