"""The whole closed loop in simulated time, without ROS: trajectory -> IK cycle -> pneumatics -> Cosserat rod.

The same core objects the nodes run (``ik_loop.IKLoop``, ``pneumatics.PneumaticDriver``,
``rod_plant.RodPlant``, ``tracker.TipTracker``), stepped in lockstep on one simulated clock at the nodes'
default rates: pneumatics and rod every 1 ms, string-sensor readings to the IK every 5 ms (200 Hz), the IK
cycle and the setpoints every 10 ms (100 Hz), tracker frames at their rate with their latency. No wall clock
is involved, so the figures do not depend on machine load (``bench/bench_physics.py``, the tests).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.ik import IKConfig, ResolvedRateIK, solve_point_ik
from cbha_kinematics.ik_loop import IKLoop, LoopSettings, parse_setpoint
from cbha_kinematics.pneumatics import PneumaticDriver, PneumaticsConfig, with_limits
from cbha_kinematics.rod_plant import RodPlant, RodPlantConfig
from cbha_kinematics.status import IKStatusCode
from cbha_kinematics.tracker import TipTracker, TrackerConfig
from cbha_kinematics.trajectories import Trajectory

PLANT_STEP_S = 0.001
SENSOR_PERIOD_STEPS = 5
IK_PERIOD_STEPS = 10


@dataclass
class LoopRecord:
    """What happened, sampled every IK cycle (SI): times, desired and true tip, readings, the driver's
    setpoints (``commands``: sensor lengths), codes; frames.

    Times are trajectory time (0 = the trajectory's start, after the hold), tracker frames by their stamp.
    """

    t_s: np.ndarray
    desired: np.ndarray
    true_tip: np.ndarray
    readings: np.ndarray
    codes: list[IKStatusCode]
    commands: np.ndarray
    frame_stamps_s: np.ndarray
    frame_positions: np.ndarray
    rod_wall_s: float = 0.0
    notes: dict[str, float] = field(default_factory=dict)

    def true_error(self, after_s: float = 0.0) -> np.ndarray:
        """|true tip − desired| per IK cycle from ``after_s`` on [m]."""
        keep = self.t_s >= after_s
        return np.linalg.norm(self.true_tip[keep] - self.desired[keep], axis=1)


def run_loop(trajectory: Trajectory, *, controller: ManipulatorGeometry, plant_geometry: ManipulatorGeometry,
             plant: RodPlant | None = None, plant_config: RodPlantConfig | None = None,
             feedback: str = "commanded", tracker: TrackerConfig | None = None,
             pneumatics: PneumaticsConfig | None = None, duration_s: float | None = None,
             dropout_s: tuple[float, float] | None = None, settings: LoopSettings | None = None,
             hold_s: float = 0.0) -> LoopRecord:
    """Run ``trajectory`` from rest at its start point; ``plant`` (reused, recompiles nothing) or a new one.

    ``controller``: the geometry ik sees (e.g. with a calibration overlay); ``plant_geometry``: the rod's.
    ``dropout_s``: a tracker blackout (start, end) [s] on top of the random dropouts. ``hold_s``: rest at the
    start point this long first (as ``cbha run``'s approach lets feedback settle); not recorded.
    ``settings``: the IK cycle's LoopSettings (``feedback`` overrides its feedback).
    """
    n = plant_geometry.tube_count
    lower, upper = plant_geometry.lower, plant_geometry.upper
    config = with_limits(pneumatics or PneumaticsConfig(), n, float(lower[0]), float(upper[0]))
    start_model = solve_point_ik(trajectory.sample(0.0).position, controller).lengths
    start = controller.sensor_lengths(start_model)
    driver = PneumaticDriver(config, start)
    driver.set_mode("track")
    if plant is None:
        plant = RodPlant((plant_config or RodPlantConfig()).with_tube_stiffness(driver.static.stiffness),
                         plant_geometry, driver.bank.length)
    else:
        plant.set_lengths(driver.bank.length)
    plant.settle(max_time_s=1.0, speed_tol_m_s=1e-4)
    tip_tracker = TipTracker(tracker or TrackerConfig())
    loop_settings = replace(settings or LoopSettings(), feedback=feedback)
    loop = IKLoop(controller, ResolvedRateIK(controller, IKConfig()), loop_settings)
    loop.on_measurement(driver.measured, 0.0, 0.0)
    frame_period = 1.0 / tip_tracker.config.rate_hz
    next_frame = frame_period
    total = trajectory.duration_s if duration_s is None else duration_s
    steps = round((total + hold_s) / PLANT_STEP_S)
    keys = ("t", "desired", "tip", "readings", "commands", "codes", "fs", "fp")
    rec: dict[str, list] = {k: [] for k in keys}
    rod_wall = 0.0
    for k in range(steps + 1):
        t = k * PLANT_STEP_S
        t_traj = max(0.0, t - hold_s)
        if k % SENSOR_PERIOD_STEPS == 0:
            loop.on_measurement(driver.measured, t, t)
        if k % IK_PERIOD_STEPS == 0:
            sample = trajectory.sample(t_traj)
            velocity = sample.velocity if t >= hold_s else np.zeros(3)
            loop.on_setpoint(parse_setpoint(sample.position, velocity, False, (0.0, 0.0), (0.0, 0.0), t))
            result = loop.cycle(t)
            if result.command is not None:
                driver.set_setpoint(controller.sensor_lengths(result.command), stamp_s=t)
            tip, _ = plant.tip_pose_base()
            if t < hold_s:
                continue
            rec["t"].append(t_traj)
            rec["desired"].append(sample.position)
            rec["tip"].append(tip)
            rec["readings"].append(driver.measured.copy())
            rec["commands"].append(driver.setpoint.copy())
            rec["codes"].append(result.code)
        while next_frame <= t + 1e-12:
            frame = tip_tracker.measure(next_frame)
            blackout = dropout_s is not None and dropout_s[0] <= next_frame < dropout_s[1]
            if frame is not None and not blackout:
                loop.on_tracked(frame.position, frame.stamp_s, next_frame)
                if frame.stamp_s >= hold_s:
                    rec["fs"].append(frame.stamp_s - hold_s)  # trajectory time, as t_s
                    rec["fp"].append(frame.position)
            next_frame += frame_period
        driver.advance(PLANT_STEP_S)
        started = time.perf_counter()
        plant.advance(PLANT_STEP_S, driver.bank.length)
        rod_wall += time.perf_counter() - started
        position, rotation = plant.tip_pose_base()
        tip_tracker.record(t + PLANT_STEP_S, position, rotation)
    return LoopRecord(np.array(rec["t"]), np.array(rec["desired"]), np.array(rec["tip"]),
                      np.array(rec["readings"]), rec["codes"], np.array(rec["commands"]),
                      np.array(rec["fs"]),
                      np.array(rec["fp"]).reshape(-1, 3), rod_wall)
