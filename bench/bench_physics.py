"""Cosserat-rod plant, tracker feedback and calibration figures (issue 10), printed not asserted.

(a) real-time factor of the rod at the default discretisation (20 elements, dt 0.2 ms, gravity, actuated);
    a second start in a fresh process (numba cache in NUMBA_CACHE_DIR: nothing to compile);
(b) gravity off: rod tip vs CC FK over 200 random configurations (target <= 0.5 mm);
(c) gravity on, 48 deg mount: sag of the straight arm vs the cantilever formula;
(d) the paper's circle against the rod with gravity, in lockstep simulated time (sim.plant_loop):
    open loop (feedback commanded) = the CC-only true tip error; feedback tracker (target mean <= 1 mm,
    max <= 3 mm);
(e) calibration: a 60 s excitation run (open loop) -> calibration.fit (geometry and response delay) -> the
    held-out circle open loop with the overlay (fitted geometry, the IK leading by the fitted plant_delay_s)
    vs without (target: <= 1/5 of the uncalibrated true error); also the fitted geometry without the lead.

    python bench/bench_physics.py [--quick]      (--quick: 6 s circle, 30 s excitation, 50 configurations)
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cbha_kinematics.calibration import fit, pair_samples
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.ik_loop import LoopSettings
from cbha_kinematics.kinematics import tip_transform
from cbha_kinematics.pneumatics import PneumaticDriver, PneumaticsConfig
from cbha_kinematics.rod_plant import RodPlant, RodPlantConfig, rod_section
from cbha_kinematics.sim.plant_loop import run_loop
from cbha_kinematics.trajectories import make_trajectory

MM = 1e3
SECOND_START = """
import time; t = time.perf_counter()
import numpy as np
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.ik_loop import LoopSettings
from cbha_kinematics.rod_plant import RodPlant, RodPlantConfig
g = ManipulatorGeometry.default()
p = RodPlant(RodPlantConfig(tube_stiffness_n_per_m=9353.0), g, g.home_lengths()); p.advance(0.01)
print(f"{time.perf_counter() - t:.2f}")
"""


def stats(errors: np.ndarray) -> str:
    return f"mean {errors.mean() * MM:.3f} mm, max {errors.max() * MM:.3f} mm, RMS " \
           f"{math.sqrt(float(np.mean(errors**2))) * MM:.3f} mm"


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    circle_s, excitation_s, configs = (6.0, 30.0, 50) if args.quick else (12.0, 60.0, 200)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs; NUMBA_CACHE_DIR="
          f"{os.environ.get('NUMBA_CACHE_DIR', '(unset: next to the sources)')}")
    g = ManipulatorGeometry.default()
    k = PneumaticDriver(PneumaticsConfig()).static.stiffness
    config = RodPlantConfig().with_tube_stiffness(k)

    # (a) speed
    started = time.perf_counter()
    plant = RodPlant(config, g, g.home_lengths())
    build_s = time.perf_counter() - started
    rng = np.random.default_rng(0)
    target = rng.uniform(g.lower, g.upper)
    started, cpu = time.perf_counter(), time.process_time()
    for i in range(200):  # 2 s simulated, actuation moving to a new shape
        plant.advance(0.01, g.home_lengths() + (target - g.home_lengths()) * (i + 1) / 200)
    wall, cpu = time.perf_counter() - started, time.process_time() - cpu
    print(f"(a) rod {plant.rod.n_elems} elements, dt {config.time_step_s:g} s: real-time factor "
          f"{2.0 / wall:.2f} by wall time, {2.0 / cpu:.2f} by CPU time (2 s simulated in {wall:.2f} s wall, "
          f"{cpu:.2f} s CPU; target >= 0.5; the wall figure drops with the machine's load); build "
          f"{build_s:.2f} s; "
          f"first mode {plant.first_mode_rad_s / (2 * math.pi):.1f} Hz, damping {plant.damping_per_s:.1f}/s")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    second = subprocess.run([sys.executable, "-c", SECOND_START], capture_output=True, text=True, check=False)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    child_cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    print("    second start in a fresh process (import, build, first steps): "
          f"{second.stdout.strip()} s wall, "
          f"{child_cpu:.2f} s CPU (numba compiling PyElastica takes ~15 s CPU)"
          + (f"; stderr: {second.stderr[-200:]}" if second.returncode else ""))

    # (b) weightless agreement
    weightless = RodPlant(RodPlantConfig(gravity_m_s2=0.0, damping_ratio=1.0).with_tube_stiffness(k), g,
                          g.home_lengths())
    errors = []
    for _ in range(configs):
        lengths = rng.uniform(g.lower, g.upper)
        weightless.set_lengths(lengths)
        weightless.settle(max_time_s=1.0, speed_tol_m_s=1e-3)
        errors.append(np.linalg.norm(weightless.tip_pose_base()[0] - tip_transform(lengths, g)[:3, 3]))
    print(f"(b) gravity off, {configs} random configurations: rod tip vs CC FK {stats(np.array(errors))} "
          "(target <= 0.5 mm)")

    # (c) sag
    plant.set_lengths(g.home_lengths())
    plant.settle(max_time_s=2.0, speed_tol_m_s=1e-5)
    tip = plant.tip_pose_base()[0]
    sec = rod_section(config, g.tube_circle_radius_m[0], plant.reference_length_m)
    q = config.segment_mass_kg / plant.reference_length_m * config.gravity_m_s2
    length = plant.reference_length_m * 2
    cantilever = q * length**4 / (8 * sec.bending_stiffness_n_m2) * math.sin(config.mount_pitch_rad)
    print(f"(c) gravity on, mount {math.degrees(config.mount_pitch_rad):.0f} deg, straight arm: tip sags "
          f"{tip[0] * MM:+.3f} mm along base x (the mount's gravity direction), "
          f"{(length - tip[2]) * MM:.3f} mm shorter; Euler-Bernoulli cantilever q L^4/(8 EI) sin(pitch) = "
          f"{cantilever * MM:.3f} mm")

    # (d) the circle
    circle = make_trajectory("circle", duration_s=circle_s)
    rows = {}
    for feedback in ("commanded", "tracker"):
        started = time.perf_counter()
        rec = run_loop(circle, controller=g, plant_geometry=g, plant=plant, feedback=feedback, hold_s=1.5)
        rows[feedback] = rec.true_error()
        print(f"(d) circle {circle_s:g} s, rod with gravity, feedback {feedback}: true tip error "
              f"{stats(rows[feedback])} ({time.perf_counter() - started:.0f} s wall, rod real-time factor "
              f"{(circle_s + 1.5) / rec.rod_wall_s:.2f})")
    print("    targets: tracker feedback mean <= 1.0 mm, max <= 3 mm")

    # (e) calibration
    excitation = make_trajectory("excitation", duration_s=excitation_s)
    rec = run_loop(excitation, controller=g, plant_geometry=g, plant=plant, feedback="commanded", hold_s=1.0)
    result = fit(pair_samples(rec.t_s, rec.readings, rec.frame_stamps_s, rec.frame_positions,
                              command_stamps_s=rec.t_s, commands=rec.commands), g)
    p = result.parameters
    print(f"(e) calibration on {result.samples} tracker frames of a {excitation_s:g} s excitation run: tip "
          f"RMS {result.before_rms_m * MM:.3f} -> {result.after_rms_m * MM:.3f} mm; radius "
          f"{[round(r * MM, 3) for r in p['tube_circle_radius_m']]} mm, offsets "
          f"{[round(v * MM, 2) for v in p['tube_length_offset_m']]} mm, pitch "
          f"{p['mount_pitch_rad']:.4f} rad, shift {[round(v * MM, 2) for v in p['mount_offset_m']]} mm; "
          f"delay of the tip behind the readings {result.response_delay_s * MM:.1f} ms, of the readings "
          f"behind the commands {result.actuation_delay_s * MM:.1f} ms: plant_delay_s "
          f"{result.plant_delay_s * MM:.1f} ms")
    lead = LoopSettings(plant_delay_s=result.plant_delay_s)
    calibrated = run_loop(circle, controller=result.geometry, plant_geometry=g, plant=plant,
                          feedback="commanded", hold_s=1.5, settings=lead).true_error()
    ratio = calibrated.mean() / rows["commanded"].mean()
    print(f"    held-out circle, open loop: uncalibrated {stats(rows['commanded'])}; with the overlay "
          f"{stats(calibrated)}: {ratio:.3f} of the uncalibrated mean (target <= 0.2)")
    no_lead = run_loop(circle, controller=result.geometry, plant_geometry=g, plant=plant,
                       feedback="commanded", hold_s=1.5).true_error()
    print(f"    the same geometry without the lead (plant_delay_s 0): {stats(no_lead)}: "
          f"{no_lead.mean() / rows['commanded'].mean():.3f} of the uncalibrated mean")
    return 0


if __name__ == "__main__":
    sys.exit(main())
