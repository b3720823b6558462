"""servo.py (rclpy-free): twist and pose streaming, stale-command stop ramp, limits, anti-windup.

Truths: distances integrated by hand (v·t, the ramp's v·T/2), scipy's rotation for the tilt of a
quaternion, a stuck 'commanded' tip for the wind-up bound.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from cbha_kinematics.kinematics import z_axis_from_tilt
from cbha_kinematics.servo import Servo, ServoSettings, tilt_from_quaternion
from cbha_kinematics.status import IKStatusCode as C

START = np.array([0.0, 0.0, 0.0, 0.0, 0.215])
DT = 0.01


def drive(servo: Servo, t0: float, t1: float, commanded=None, command=None, start=START):
    """Cycles at 100 Hz from t0 to t1 with a perfect tracker (commanded = the servo target, from ``start``)
    unless a fixed ``commanded`` is given; ``command(t)`` is called before each cycle. Returns [(t, step)]."""
    steps = []
    chi = np.array(start if commanded is None else commanded, dtype=float)
    for k in range(round((t1 - t0) / DT)):
        t = t0 + k * DT
        if command is not None:
            command(t)
        step = servo.step(t, DT, chi)
        steps.append((t, step))
        if commanded is None:
            chi = step.chi
    return steps


def test_a_twist_moves_v_times_t_and_a_zero_twist_stops_after_half_the_ramp():
    servo = Servo(ServoSettings())
    v = [0.02, 0.0, 0.0]
    steps = drive(servo, 100.0, 101.0, command=lambda t: servo.on_twist(v, (0, 0), "cbha_base", t))
    assert steps[-1][1].chi[2] == pytest.approx(0.020, abs=1e-9)  # 20 mm/s for 1 s
    assert all(s.code is None for _, s in steps)
    stop = drive(servo, 101.0, 101.5, start=steps[-1][1].chi,
                 command=lambda t: servo.on_twist((0, 0, 0), (0, 0), "", t))
    # after a zero twist the velocity ramps to 0 over stop_ramp_s: v·T/2 = 1 mm further
    codes = [s.code for _, s in stop]
    assert codes[0] == C.DECELERATING and codes[-1] == C.HALTED
    travelled = stop[-1][1].chi[2] - steps[-1][1].chi[2]
    assert travelled == pytest.approx(0.02 * 0.1 / 2, abs=2e-4)
    assert np.all(stop[-1][1].chi_rate == 0.0)


def test_a_stale_twist_keeps_moving_until_the_timeout_then_ramps_down_by_the_node_clock():
    servo = Servo(ServoSettings(command_timeout_s=0.1, stop_ramp_s=0.1))
    servo.on_twist((0.0, 0.01, 0.0), (0, 0), "cbha_base", 5000.0)  # simulated time: any clock origin
    steps = drive(servo, 5000.0, 5000.5)
    by_time = {round(t - 5000.0, 2): s for t, s in steps}
    assert by_time[0.09].code is None and by_time[0.09].chi_rate[3] == pytest.approx(0.01)
    assert by_time[0.15].code == C.DECELERATING
    assert by_time[0.25].code == C.HALTED and by_time[0.25].chi_rate[3] == 0.0
    assert steps[-1][1].chi[3] == pytest.approx(0.01 * (0.1 + 0.1 / 2), abs=2e-4)


def test_a_twist_above_the_speed_limit_is_scaled_keeping_its_direction():
    servo = Servo(ServoSettings(max_speed_m_s=0.05))
    warning = servo.on_twist((0.3, 0.4, 0.0), (0, 0), "cbha_base", 0.0)
    assert "500.0 mm/s above servo.max_speed_m_s 50.0 mm/s" in warning
    (_, step), = drive(servo, 0.0, 0.01)
    assert np.allclose(step.chi_rate[2:], [0.03, 0.04, 0.0])


@pytest.mark.parametrize("linear, frame, match", [
    ((math.nan, 0, 0), "cbha_base", r"twist\.linear\.x is not finite"),
    ((0, 0, math.inf), "cbha_base", r"twist\.linear\.z is not finite"),
    ((0.01, 0, 0), "world", "frame_id 'world' is unknown"),
])
def test_bad_twists_are_refused_by_name_and_leave_the_servo_as_it_was(linear, frame, match):
    servo = Servo(ServoSettings())
    with pytest.raises(ValueError, match=match):
        servo.on_twist(linear, (0, 0), frame, 0.0)
    assert not servo.active
    (_, step), = drive(servo, 0.0, 0.01)
    assert np.all(step.chi_rate == 0.0) and step.code == C.HALTED  # never an unbounded command


def test_a_namespaced_arm_takes_commands_in_its_own_base_frame_only():
    servo = Servo(ServoSettings(), base_frame="arm1/cbha_base")
    assert servo.on_twist((0.01, 0, 0), (0, 0), "arm1/cbha_base", 0.0) == ""
    with pytest.raises(ValueError, match="'cbha_base' is unknown: servo commands are in 'arm1/cbha_base'"):
        servo.on_pose((0.0, 0.0, 0.2), None, "cbha_base", 0.0)


def test_a_pose_target_is_reached_at_no_more_than_the_speed_limit_then_achieved():
    cfg = ServoSettings(max_speed_m_s=0.02)
    servo = Servo(cfg)
    target = START[2:] + np.array([0.01, -0.005, -0.01])
    steps = drive(servo, 0.0, 3.0, command=lambda t: servo.on_pose(target, None, "cbha_base", t))
    speeds = [np.linalg.norm(s.chi_rate[2:]) for _, s in steps]
    assert max(speeds) <= cfg.max_speed_m_s + 1e-12
    assert np.linalg.norm(steps[-1][1].chi[2:] - target) < cfg.pose_tolerance_m
    assert steps[-1][1].code == C.POSE_ACHIEVED


def test_the_target_does_not_wind_up_against_a_stuck_tip():
    cfg = ServoSettings()
    servo = Servo(cfg)
    stuck = START.copy()
    steps = drive(servo, 0.0, 2.0, commanded=stuck,
                  command=lambda t: servo.on_twist((0.05, 0, 0), (0, 0), "", t))
    leads = [np.linalg.norm(s.chi[2:] - stuck[2:]) for _, s in steps]
    assert max(leads) <= cfg.max_lead_m + 1e-12


@given(st.floats(-2.5, 2.5), st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi))
@settings(max_examples=100, deadline=None)
def test_tilt_of_a_quaternion_gives_back_its_z_axis(angle, azimuth, spin):
    # any orientation whose z axis is tilted by `angle` towards `azimuth`, spun about that axis
    rotation = Rotation.from_euler("ZYZ", [azimuth, angle, spin])
    x, y, z, w = rotation.as_quat()
    tilt = tilt_from_quaternion(x, y, z, w)
    assert np.allclose(z_axis_from_tilt(tilt), rotation.as_matrix()[:, 2], atol=1e-9)


def test_unset_orientation_means_no_tilt_and_nan_is_refused():
    assert tilt_from_quaternion(0.0, 0.0, 0.0, 0.0) is None
    assert np.allclose(tilt_from_quaternion(0.0, 0.0, 0.0, 1.0), 0.0)
    with pytest.raises(ValueError, match=r"orientation\.w is not finite"):
        tilt_from_quaternion(0.0, 0.0, 0.0, math.nan)
