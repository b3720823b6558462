"""The stale-twist stop and the circle in lockstep simulated time, without ROS: where the stop time goes.

The core objects the nodes run (``servo.Servo``, ``ik_loop.IKLoop``, ``pneumatics.PneumaticDriver``), stepped
on one simulated clock at the nodes' default rates: pneumatics every 1 ms, readings to the IK every 5 ms, the
IK cycle and its commands every 10 ms, twists every 20 ms (as bench_commands.py sends them). No wall clock,
no DDS, no machine load: the figures are the controller's and the plant's alone.

- stop: 20 mm/s twists for 1 s, then none; times from the last twist until the stale command is detected
  (DECELERATING), the ramp ends (HALTED), FK(commanded lengths) and FK(true lengths) stay below 1 mm/s over
  50 ms windows (bench_commands.py's definition, noise-free sensors as its stop part);
- circle: the trajectory_node circle through the same IK and pneumatics (default sensor noise): mean and max
  |FK(measured) - desired|, and the rms second difference of the tube commands (a period-2 chatter of the
  commands shows there; FK(commanded) does not see it when it lies in the null space).

    python bench/bench_servo_stop.py [--rate-filter-tau 0.02] [--stop-ramp 0.1] [--limit-direction-test]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.ik import IKConfig, ResolvedRateIK, solve_point_ik
from cbha_kinematics.ik_loop import IKLoop, LoopSettings, Setpoint, parse_setpoint
from cbha_kinematics.kinematics import tip_pose
from cbha_kinematics.pneumatics import PneumaticDriver, PneumaticsConfig, with_limits
from cbha_kinematics.servo import Servo, ServoSettings
from cbha_kinematics.status import IKStatusCode
from cbha_kinematics.trajectories import make_trajectory

STEP_S = 0.001


def stopped_after(stamps: np.ndarray, pos: np.ndarray, since: float, window: float = 0.05,
                  speed_limit: float = 0.001) -> float:
    """End of the last ``window`` moved at >= ``speed_limit`` after ``since`` (bench_commands.py's rule)."""
    keep = stamps >= since - 0.2
    stamps, pos = stamps[keep], pos[keep]
    moving_until = since
    for i in range(len(stamps)):
        j = np.searchsorted(stamps, stamps[i] + window)
        if j >= len(stamps):
            break
        if np.linalg.norm(pos[j] - pos[i]) / (stamps[j] - stamps[i]) >= speed_limit:
            moving_until = stamps[j]
    return moving_until


def setup(pneumatics: PneumaticsConfig, ik: IKConfig, start: np.ndarray):
    g = ManipulatorGeometry.default()
    config = with_limits(pneumatics, g.tube_count, float(g.lower[0]), float(g.upper[0]))
    driver = PneumaticDriver(config, g.sensor_lengths(solve_point_ik(start, g).lengths))
    driver.set_mode("track")
    loop = IKLoop(g, ResolvedRateIK(g, ik), LoopSettings())
    loop.on_measurement(driver.measured, 0.0, 0.0)
    return g, driver, loop


def stop(pneumatics: PneumaticsConfig, ik: IKConfig, servo_settings: ServoSettings,
         velocity=(0.0, 0.02, 0.0)) -> dict[str, float]:
    g, driver, loop = setup(pneumatics, ik, np.array([0.0, 0.0, 0.205]))
    servo = Servo(servo_settings)
    hold_s, jog_s = 0.5, 1.0
    last = 0.0
    tips, commands, codes = [], [], []
    for k in range(round((hold_s + jog_s + 1.5) / STEP_S)):
        t = k * STEP_S
        if k % 5 == 0:
            loop.on_measurement(driver.measured, t, t)
            tips.append((t, tip_pose(g.model_lengths(driver.bank.length), g)[2:]))
        if hold_s <= t < hold_s + jog_s and k % 20 == 0:
            servo.on_twist(velocity, (0.0, 0.0), "", t)
            last = t
        if k % 10 == 0:
            if t < hold_s:
                loop.on_setpoint(Setpoint(np.array([0.0, 0.0, 0.0, 0.0, 0.205]), np.zeros(5), False, t))
            else:
                step = servo.step(t, loop.settings.period_s, tip_pose(loop.command, g))
                loop.on_setpoint(Setpoint(step.chi, step.chi_rate, True, t))
                codes.append((t, step.code))
            result = loop.cycle(t)
            if result.command is not None:
                driver.set_setpoint(g.sensor_lengths(result.command), stamp_s=t)
                commands.append((t, tip_pose(result.command, g)[2:]))
        driver.advance(STEP_S)
    after = [(t, c) for t, c in codes if t > last]
    arrays = [(np.array([t for t, _ in x]), np.array([p for _, p in x])) for x in (commands, tips)]
    return {
        "timeout detected": next(t for t, c in after if c == IKStatusCode.DECELERATING) - last,
        "ramp end": next(t for t, c in after if c == IKStatusCode.HALTED) - last,
        "command below 1 mm/s": stopped_after(*arrays[0], last) - last,
        "tip below 1 mm/s": stopped_after(*arrays[1], last) - last,
    }


def circle(pneumatics: PneumaticsConfig, ik: IKConfig) -> dict[str, float]:
    trajectory = make_trajectory("circle")
    g, driver, loop = setup(pneumatics, ik, trajectory.sample(0.0).position)
    errors, commands = [], []
    for k in range(round(trajectory.duration_s / STEP_S)):
        t = k * STEP_S
        if k % 5 == 0:
            loop.on_measurement(driver.measured, t, t)
            if t >= 1.0:  # past the start transient
                desired = trajectory.sample(t).position
                errors.append(np.linalg.norm(tip_pose(g.model_lengths(driver.measured), g)[2:] - desired))
        if k % 10 == 0:
            s = trajectory.sample(t)
            loop.on_setpoint(parse_setpoint(s.position, s.velocity, False, (0, 0), (0, 0), t))
            result = loop.cycle(t)
            if result.command is not None:
                driver.set_setpoint(g.sensor_lengths(result.command), stamp_s=t)
                commands.append(result.command)
        driver.advance(STEP_S)
    c = np.array(commands)
    second = c[2:] - 2.0 * c[1:-1] + c[:-2]
    e = np.array(errors)
    return {"mean": float(e.mean()), "max": float(e.max()), "command 2nd difference rms": float(
        np.sqrt(np.mean(second**2)))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rate-filter-tau", type=float, default=None, help="pneumatics.rate_filter_tau_s [s]")
    ap.add_argument("--stop-ramp", type=float, default=None, help="servo.stop_ramp_s [s]")
    ap.add_argument("--limit-direction-test", action="store_true",
                    help="ik.limit_direction_test true (Chan & Dubey's test: the tube commands chatter)")
    a = ap.parse_args()
    over = {} if a.rate_filter_tau is None else {"rate_filter_tau_s": a.rate_filter_tau}
    ik = IKConfig(limit_direction_test=a.limit_direction_test)
    quiet = PneumaticsConfig(noise_std_m=0.0, quantization_m=0.0, **over)
    servo = ServoSettings(**({} if a.stop_ramp is None else {"stop_ramp_s": a.stop_ramp}))
    print(f"rate_filter_tau_s {quiet.rate_filter_tau_s:g} s, stop_ramp_s {servo.stop_ramp_s:g} s, "
          f"limit_direction_test {ik.limit_direction_test}")
    for name, velocity in (("+y", (0.0, 0.02, 0.0)), ("+x", (0.02, 0.0, 0.0)), ("+z", (0.0, 0.0, 0.02))):
        split = stop(quiet, ik, servo, velocity)
        print(f"stop after a stale 20 mm/s {name} twist: "
              + ", ".join(f"{k} {v:.3f} s" for k, v in split.items()))
    c = circle(PneumaticsConfig(**over), ik)
    chatter = c["command 2nd difference rms"] * 1e3
    print(f"circle (IK + pneumatics, sensor noise): tip error mean {c['mean'] * 1e3:.3f} mm, max "
          f"{c['max'] * 1e3:.3f} mm; tube command 2nd difference rms {chatter:.4f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
