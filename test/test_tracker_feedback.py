"""ik_loop feedback 'tracker': a plant the model gets wrong, a latent tracker, dropouts (pure, no ROS).

The plant: true tip = FK(l_cmd 30 ms ago) + a configuration-dependent error (a sag growing with the bend,
like gravity on the pitched arm), seen by a tracker at 120 Hz with 8 ms latency and 0.1 mm noise.
"""

from __future__ import annotations

import numpy as np
import pytest

from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.ik import IKConfig, ResolvedRateIK
from cbha_kinematics.ik_loop import IKLoop, LoopSettings, parse_setpoint
from cbha_kinematics.kinematics import tip_pose
from cbha_kinematics.status import IKStatusCode as C
from cbha_kinematics.trajectories import make_trajectory

G = ManipulatorGeometry()
RATE = 100.0


def model_error(x: np.ndarray) -> np.ndarray:
    """The 'physics' the CC model lacks: 3 mm droop along +x growing with the radial reach, 1 mm down."""
    reach = np.hypot(x[0], x[1])
    return np.array([0.002 + 0.01 * reach, 0.0, -0.001 - 0.005 * reach])


def run(feedback: str, dropout: tuple[float, float] | None = None, seconds: float = 12.0):
    loop = IKLoop(G, ResolvedRateIK(G, IKConfig()), LoopSettings(rate_hz=RATE, feedback=feedback))
    circle = make_trajectory("circle")
    rng = np.random.default_rng(0)
    history: list[tuple[float, np.ndarray]] = []
    start = circle.sample(0.0).position
    from cbha_kinematics.ik import solve_point_ik

    lengths = solve_point_ik(start, G).lengths
    loop.on_measurement(lengths, 0.0, 0.0)
    errors, codes, commands = [], [], []
    next_frame = 0.0
    for k in range(int(seconds * RATE)):
        t = k / RATE
        sample = circle.sample(t)
        loop.on_setpoint(parse_setpoint(sample.position, sample.velocity, False, (0, 0), (0, 0), t))
        r = loop.cycle(t)
        history.append((t, r.command.copy()))
        loop.on_measurement(r.command, t, t)
        delayed = next((c for tc, c in reversed(history) if tc <= t - 0.03), history[0][1])
        x = tip_pose(delayed, G)[2:]
        truth = x + model_error(x)
        while next_frame <= t:  # tracker frames captured at next_frame, delivered 8 ms later
            in_dropout = dropout is not None and dropout[0] <= next_frame < dropout[1]
            if not in_dropout and next_frame >= 0.008:
                loop.on_tracked(truth + rng.normal(0, 1e-4, 3), next_frame - 0.008, t)
            next_frame += 1 / 120.0
        if t > 3.0:
            errors.append(np.linalg.norm(truth - sample.position))
        codes.append(r.code)
        commands.append(r.command.copy())
    return np.array(errors), codes, np.array(commands)


def test_tracker_feedback_removes_the_model_error() -> None:
    open_loop, _, _ = run("commanded")
    closed, codes, _ = run("tracker")
    assert open_loop.mean() > 2e-3  # the model error is real
    assert closed.mean() < 0.3e-3 and closed.max() < 1.0e-3, (closed.mean(), closed.max())
    assert C.TRACKER_LOST not in codes[10:]  # (before the first frame it is lost)


def test_dropout_falls_back_with_a_status_and_resumes_without_a_jump() -> None:
    errors, codes, commands = run("tracker", dropout=(6.0, 6.5))
    lost = [i for i, c in enumerate(codes) if c == C.TRACKER_LOST and i > 10]
    assert lost, "no TRACKER_LOST during a 0.5 s dropout"
    assert 5.95 * RATE < lost[0] < 6.2 * RATE and lost[-1] < 6.6 * RATE  # reported within the timeout
    steps = np.abs(np.diff(commands, axis=0)).max(axis=1)
    around = steps[lost[0] - 20:lost[-1] + 30]
    assert around.max() < 1.5 * steps[int(3 * RATE):].max() + 1e-5  # no jump at loss or return
    assert errors.max() < 2e-3  # the held bias keeps it close while blind


@pytest.mark.slow
def test_tracker_feedback_against_the_cosserat_rod_with_gravity() -> None:
    """The nodes' core objects in lockstep (sim.plant_loop) on 3 s of the paper's circle: the rod sags by
    millimetres open loop; with feedback tracker the true tip stays within the issue's bounds."""
    from cbha_kinematics.rod_plant import RodPlant, RodPlantConfig
    from cbha_kinematics.sim.plant_loop import run_loop

    circle = make_trajectory("circle", duration_s=3.0)
    plant = RodPlant(RodPlantConfig().with_tube_stiffness(9353.0), G, G.home_lengths())
    open_loop = run_loop(circle, controller=G, plant_geometry=G, plant=plant, feedback="commanded",
                         hold_s=1.0)
    closed = run_loop(circle, controller=G, plant_geometry=G, plant=plant, feedback="tracker", hold_s=1.5)
    assert open_loop.true_error().mean() > 2e-3
    assert closed.true_error().mean() < 1.0e-3 and closed.true_error().max() < 3e-3
