"""ik_loop.IKLoop, the ik_node's cycle without ROS: start, hold, stale ramp, extrapolation, bad input.

A stub solver stands in for eq. 7 where the loop's own arithmetic is the subject (it records what the loop
asked for and returns fixed rates); the real ResolvedRateIK where convergence is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.ik import IKConfig, ResolvedRateIK
from cbha_kinematics.ik_loop import IKLoop, LoopSettings, parse_setpoint
from cbha_kinematics.kinematics import tip_pose
from cbha_kinematics.status import IKStatusCode as C

G = ManipulatorGeometry()
L0 = np.array([0.100, 0.112, 0.108, 0.104, 0.115, 0.099])
RATES = np.array([0.01, -0.02, 0.005, 0.0, 0.015, -0.01])


@dataclass
class StubStep:
    lengths: np.ndarray
    rates: np.ndarray
    code: int = 0
    message: str = "ok"


class StubIK:
    """Returns fixed tube rates; records every (lengths, x_d, xdot_d, dt) it was called with."""

    def __init__(self, rates: np.ndarray = RATES) -> None:
        self.rates = rates
        self.calls: list[tuple[np.ndarray, np.ndarray, np.ndarray, float]] = []

    def step(self, lengths, x_d, xdot_d, dt):
        self.calls.append((np.array(lengths), np.array(x_d), np.array(xdot_d), dt))
        return StubStep(np.clip(np.asarray(lengths) + self.rates * dt, G.lower, G.upper), self.rates.copy())


def setpoint(position, velocity=(0.0, 0.0, 0.0), stamp=0.0):
    return parse_setpoint(position, velocity, False, (0.0, 0.0), (0.0, 0.0), stamp)


def make(settings: LoopSettings | None = None, ik=None) -> IKLoop:
    return IKLoop(G, ik if ik is not None else StubIK(), settings or LoopSettings(rate_hz=100.0))


def test_nothing_is_commanded_before_the_first_measurement():
    loop = make()
    r = loop.cycle(0.0)
    assert r.code == C.NO_FEEDBACK and r.command is None


def test_the_command_starts_at_the_measured_lengths_and_holds_without_a_setpoint():
    loop = make()
    loop.on_measurement(L0, 0.0, 0.0)
    for k in range(1, 20):
        loop.on_measurement(L0 + 1e-4 * k, k * 0.01, k * 0.01)  # the arm drifts; the hold does not follow
        r = loop.cycle(k * 0.01)
        assert r.code == C.WAITING_FOR_SETPOINT
        assert np.array_equal(r.command, L0)
        assert np.all(r.rates == 0.0)


def test_setpoints_are_extrapolated_by_their_age_up_to_the_limit():
    ik = StubIK()
    loop = make(LoopSettings(rate_hz=100.0, max_extrapolation_s=0.05, setpoint_timeout_s=0.2), ik)
    loop.on_measurement(L0, 0.0, 0.0)
    v = np.array([0.02, -0.01, 0.0])
    loop.on_setpoint(setpoint((0.05, 0.0, 0.2), v, stamp=1.0))
    for now, used_age in ((1.03, 0.03), (1.12, 0.05), (0.98, -0.02)):
        loop.on_measurement(L0, now, now)
        loop.cycle(now)
        x_d = ik.calls[-1][1]
        assert x_d[2:] == pytest.approx(np.array([0.05, 0.0, 0.2]) + v * used_age, abs=1e-12)


@pytest.mark.parametrize("feedback", ["commanded", "measured", "hybrid", "tracker"])
def test_the_target_leads_by_the_plant_delay_and_the_tracker_mode_by_its_own(feedback):
    ik = StubIK()
    loop = make(LoopSettings(rate_hz=100.0, feedback=feedback, lead_time_s=0.01, plant_delay_s=0.03,
                             tracker_plant_delay_s=0.02), ik)
    loop.on_measurement(L0, 1.0, 1.0)
    v = np.array([0.02, -0.01, 0.005])
    loop.on_setpoint(setpoint((0.05, 0.0, 0.2), v, stamp=1.0))
    loop.cycle(1.0)
    # lead_time_s + the mode's delay (less the cycle period the command already leads by, but tracker)
    lead = 0.01 + (0.02 if feedback == "tracker" else 0.03 - 0.01)
    assert ik.calls[-1][1][2:] == pytest.approx(np.array([0.05, 0.0, 0.2]) + v * lead, abs=1e-12)


def test_a_stale_setpoint_ramps_the_rates_to_zero_then_holds_and_a_fresh_one_resumes():
    s = LoopSettings(rate_hz=100.0, setpoint_timeout_s=0.2, stop_ramp_s=0.1)
    loop = make(s)
    loop.on_measurement(L0, 0.0, 0.0)
    loop.on_setpoint(setpoint((0.05, 0.0, 0.2), stamp=0.0))
    t, results = 0.0, []
    while t < 0.6:
        t = round(t + 0.01, 10)
        loop.on_measurement(L0, t, t)
        results.append((t, loop.cycle(t)))
    fresh = [r for t, r in results if t <= 0.2]
    stale = [(t, r) for t, r in results if t > 0.2 + 1e-9]
    assert all(r.code == C.OK for r in fresh) and all(r.code == C.STALE_SETPOINT for _, r in stale)
    t_stale = stale[0][0]
    for t, r in stale:  # linear ramp from the last rates to zero over stop_ramp_s
        expected = RATES * max(0.0, 1.0 - (t - t_stale) / 0.1)
        assert r.rates == pytest.approx(expected, abs=1e-12)
    held = [r.command for t, r in stale if t > t_stale + 0.1]
    assert len(held) > 10 and all(np.array_equal(c, held[0]) for c in held)
    # distance travelled during the ramp: about half of rate * ramp (trapezoid)
    travelled = held[0] - fresh[-1].command
    assert np.abs(travelled) == pytest.approx(np.abs(RATES) * 0.1 / 2, rel=0.15, abs=1e-9)
    loop.on_setpoint(setpoint((0.05, 0.0, 0.2), stamp=t))
    assert loop.cycle(t + 0.01).code == C.OK


def test_rejected_input_decelerates_and_holds_until_a_valid_one_of_that_kind():
    loop = make(LoopSettings(rate_hz=100.0, stop_ramp_s=0.0))
    loop.on_measurement(L0, 0.0, 0.0)
    loop.on_setpoint(setpoint((0.05, 0.0, 0.2), stamp=0.0))
    loop.cycle(0.01)
    with pytest.raises(ValueError, match="not finite"):
        loop.on_measurement([math.nan, *L0[1:]], 0.02, 0.02)
    loop.on_invalid("measurement", "measured lengths: l11 (index 0) is not finite (nan)")
    before = loop.command.copy()
    r = loop.cycle(0.02)
    assert r.code == C.INVALID_INPUT and "not finite" in r.message and np.array_equal(r.command, before)
    loop.on_setpoint(setpoint((0.05, 0.0, 0.2), stamp=0.02))  # a valid setpoint does not clear it
    assert loop.cycle(0.03).code == C.INVALID_INPUT
    loop.on_measurement(L0, 0.03, 0.03)
    assert loop.cycle(0.04).code == C.OK
    with pytest.raises(ValueError, match="expected 6"):
        loop.on_measurement(L0[:5], 0.05, 0.05)


def test_lost_feedback_holds_the_last_command():
    loop = make(LoopSettings(rate_hz=100.0, feedback_timeout_s=0.1))
    loop.on_measurement(L0, 0.0, 0.0)
    for k in range(1, 40):
        loop.on_setpoint(setpoint((0.05, 0.0, 0.2), stamp=k * 0.01))
        r = loop.cycle(k * 0.01)
    assert r.code == C.NO_FEEDBACK and "old" in r.message
    assert np.all(r.rates == 0.0)
    assert np.all(r.command >= G.lower) and np.all(r.command <= G.upper)


def test_the_real_solver_converges_on_a_reachable_target_from_the_measured_start():
    target = tip_pose(np.array([0.111, 0.101, 0.106, 0.109, 0.098, 0.113]), G)[2:]
    loop = make(LoopSettings(rate_hz=200.0), ResolvedRateIK(G, IKConfig()))
    loop.on_measurement(L0, 0.0, 0.0)
    for k in range(1, 600):
        t = k / 200.0
        loop.on_setpoint(setpoint(target, stamp=t))
        loop.on_measurement(loop.command, t, t)  # perfect actuator
        r = loop.cycle(t)
    assert np.linalg.norm(tip_pose(r.command, G)[2:] - target) < 1e-6


def test_hybrid_correction_is_bounded():
    s = LoopSettings(rate_hz=100.0, feedback="hybrid", correction_gain=50.0, correction_limit_m=0.002)
    loop = make(s, ResolvedRateIK(G, IKConfig()))
    loop.on_measurement(L0, 0.0, 0.0)
    far = tip_pose(L0, G)[2:] + np.array([0.0, 0.0, 0.03])
    for k in range(1, 100):
        t = k * 0.01
        loop.on_setpoint(setpoint(far, stamp=t))
        loop.on_measurement(L0, t, t)  # a plant that never moves
        loop.cycle(t)
    assert np.linalg.norm(loop.correction) == pytest.approx(0.002, rel=1e-9)


@pytest.mark.parametrize("change", [{"rate_hz": 0.0}, {"setpoint_timeout_s": -1.0}, {"feedback": "psychic"},
                                    {"stop_ramp_s": math.nan}, {"max_dt_factor": 0.5},
                                    {"plant_delay_s": -0.01}])
def test_invalid_settings_are_rejected(change):
    with pytest.raises(ValueError):
        LoopSettings(**change).validated()


def test_non_finite_setpoint_fields_are_named():
    with pytest.raises(ValueError, match=r"velocity\.z"):
        parse_setpoint((0.0, 0.0, 0.2), (0.0, 0.0, math.inf), False, (0.0, 0.0), (0.0, 0.0), 1.0)
    with pytest.raises(ValueError, match="theta_y"):
        parse_setpoint((0.0, 0.0, 0.2), (0.0, 0.0, 0.0), True, (0.0, math.nan), (0.0, 0.0), 1.0)
    # tilt fields are ignored when has_tilt is false
    sp = parse_setpoint((0.0, 0.0, 0.2), (0.0, 0.0, 0.0), False, (math.nan, 0.0), (0.0, 0.0), 1.0)
    assert sp.chi[0] == 0.0


def test_pose_task_without_a_desired_tilt_keeps_the_current_tilt():
    ik = StubIK(np.zeros(6))
    ik.config = IKConfig(task="pose")
    loop = make(LoopSettings(rate_hz=100.0), ik)
    loop.on_measurement(L0, 0.0, 0.0)
    loop.on_setpoint(setpoint((0.05, 0.0, 0.2), stamp=0.0))
    loop.cycle(0.01)
    assert ik.calls[-1][1][:2] == pytest.approx(tip_pose(L0, G)[:2], abs=1e-15)
    assert np.any(np.abs(tip_pose(L0, G)[:2]) > 1e-3)  # a bent pose: the tilt is not trivially zero
    plain = StubIK(np.zeros(6))  # no config: position task, tilt entries unused (0)
    loop = make(LoopSettings(rate_hz=100.0), plain)
    loop.on_measurement(L0, 0.0, 0.0)
    loop.on_setpoint(setpoint((0.05, 0.0, 0.2), stamp=0.0))
    loop.cycle(0.01)
    assert np.all(plain.calls[-1][1][:2] == 0.0)


def test_with_calibrated_length_offsets_the_commands_keep_the_readings_inside_the_limits():
    """An overlay's offsets shift what a model length means as a reading: the limits are the readings', so the
    IK keeps model lengths in [lower + offset, upper + offset] (a command past them, clipped by the driver,
    would leave the IK believing in a shape the arm cannot take)."""
    offsets = (0.004, -0.004, 0.003, -0.003, 0.002, -0.002)
    g = G.replace(tube_length_offset_m=offsets)
    np.testing.assert_allclose(g.model_lower, G.lower + offsets)
    np.testing.assert_allclose(g.model_upper, G.upper + offsets)
    loop = IKLoop(g, ResolvedRateIK(g, IKConfig()), LoopSettings(rate_hz=100.0))
    readings = g.home_lengths()
    lowest, highest = np.full(6, np.inf), np.full(6, -np.inf)
    for k, target in enumerate([(0.12, 0.0, 0.15), (-0.12, 0.05, 0.15), (0.0, -0.12, 0.14), (0.0, 0.0, 0.3)]):
        loop.on_setpoint(setpoint(target, stamp=k * 2.0))
        for i in range(200):  # unreachable targets: the IK runs into the limits
            t = k * 2.0 + i * 0.01
            loop.on_measurement(readings, t, t)
            r = loop.cycle(t)
            readings = g.sensor_lengths(r.command)
            lowest, highest = np.minimum(lowest, readings), np.maximum(highest, readings)
    assert np.all(lowest >= G.lower - 1e-9) and np.all(highest <= G.upper + 1e-9)
    assert np.any(lowest < G.lower + 0.001)  # the lower limits were reached


def test_the_command_leads_its_target_by_one_period_in_steady_tracking():
    """Why plant_delay_s is led by less one period: on a ramp the real step puts FK(l_cmd) at x_d(t + dt)."""
    loop = IKLoop(G, ResolvedRateIK(G, IKConfig()), LoopSettings(rate_hz=100.0))
    loop.on_measurement(L0, 0.0, 0.0)
    start = tip_pose(L0, G)[2:]
    v = np.array([0.02, 0.01, 0.0])
    for k in range(300):
        t = k * 0.01
        loop.on_measurement(L0, t, t)
        loop.on_setpoint(setpoint(start + v * t, v, stamp=t))
        r = loop.cycle(t)
    x = tip_pose(r.command, G)[2:]
    step = np.linalg.norm(v) * 0.01  # 0.22 mm
    assert np.linalg.norm(x - (start + v * (t + 0.01))) < 0.05 * step  # x_d(t + dt) (curvature: µm)
    assert np.linalg.norm(x - (start + v * t)) == pytest.approx(step, rel=0.05)
