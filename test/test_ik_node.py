"""ik_node as a real process over Fast DDS: parameters from config/, hold/stale/absent logic, bad input.

The test process stands in for the driver (helpers.ik_rig.Rig: an 'echo' plant whose measured lengths are
the newest command, or fixed lengths, or raw bad arrays) and for the trajectory (setpoints as a function
of time). Truth comes from outside the node: the raw YAML files, the FK of the commanded lengths vs the
target, the limits of the tubes, the exact measured lengths.
"""

from __future__ import annotations

import math
import subprocess
import time

import numpy as np
import pytest
import yaml
from helpers.ik_rig import NodeProcess, Rig
from helpers.ros_env import REPO, wait_until

from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import tip_pose
from cbha_kinematics.status import IKStatusCode as C

pytestmark = pytest.mark.ros

GEOMETRY = ManipulatorGeometry.default()
LOWER, UPPER = GEOMETRY.lower, GEOMETRY.upper
# A bent, in-limit configuration (not the home pose), and a reachable target of another one.
L_BENT = np.array([0.100, 0.112, 0.108, 0.104, 0.115, 0.099])
L_TARGET = np.array([0.111, 0.101, 0.106, 0.109, 0.098, 0.113])
TARGET = tip_pose(L_TARGET, GEOMETRY)[2:]


@pytest.fixture
def ros(tmp_path, ros_domain):
    """(rig, start_ik) on this test's own DDS domain; every child killed at the end."""
    rig = Rig(ros_domain)
    procs: list[NodeProcess] = []

    def start_ik(*extra: str, gains: str | None = None) -> NodeProcess:
        proc = NodeProcess("ik_node", ros_domain, tmp_path, *extra, gains=gains, tag=f"_{len(procs)}")
        procs.append(proc)
        return proc

    yield rig, start_ik
    rig.setpoint_fn = None
    rig.plant = None
    for proc in procs:
        proc.stop()
    rig.close()


def codes(samples) -> set[int]:
    return {s.code for s in samples}


def assert_alive(proc: NodeProcess) -> None:
    assert proc.alive(), f"ik_node died (exit {proc.proc.returncode}):\n{proc.log()}"


def wait_code(rig: Rig, proc: NodeProcess, code: int, timeout_s: float = 10.0, since: float | None = None):
    got = rig.wait_status(lambda s: s.code == code, timeout_s, since)
    last = rig.last_status()
    assert got is not None, (f"no {C(code).name} status within {timeout_s} s; last: "
                             f"{last and (C(last.code).name, last.message)}\n{proc.log()[-3000:]}")
    return got


def start_bent(rig: Rig, start_ik, *extra: str) -> NodeProcess:
    """ik_node on the echo plant whose first measurements are L_BENT: started, holding them
    (WAITING_FOR_SETPOINT), then the plant echoes the commands."""
    rig.plant = "echo"
    rig.measured_override = L_BENT.tolist()  # first measurement: the bent pose, then echo the command
    proc = start_ik(*extra)
    wait_code(rig, proc, C.WAITING_FOR_SETPOINT, 20)
    rig.measured_override = None
    return proc


def unchanged(commands) -> bool:
    """Every command exactly the same (held)."""
    return np.ptp(np.array([c.values for c in commands]), axis=0).max() == 0.0


def within_limits(commands) -> bool:
    arr = np.array([c.values for c in commands])
    return bool(np.all(np.isfinite(arr)) and np.all(arr >= LOWER - 1e-12) and np.all(arr <= UPPER + 1e-12))


def test_parameters_come_from_config_files_and_change_only_when_valid(ros):
    rig, start_ik = ros
    proc = start_ik(gains="paper_gains")
    rig.plant = L_BENT
    wait_code(rig, proc, C.WAITING_FOR_SETPOINT, 20)
    base = yaml.safe_load((REPO / "config/cbha.yaml").read_text())["/**/ik_node"]["ros__parameters"]["ik"]
    paper_file = yaml.safe_load((REPO / "config/paper_gains.yaml").read_text())
    paper = paper_file["/**/ik_node"]["ros__parameters"]["ik"]
    names = ["ik.gains", "ik.joint_weights", "ik.rate_hz", "ik.max_tube_rate_m_s", "ik.task",
             "ik.joint_limit_avoidance", "setpoint_timeout_s", "geometry.tube_length_max_m"]
    got = rig.get_parameters("ik_node", names)
    assert got["ik.gains"] == pytest.approx(paper["gains"])  # preset wins over cbha.yaml
    assert got["ik.joint_weights"] == pytest.approx(paper["joint_weights"])
    assert got["ik.joint_limit_avoidance"] is paper["joint_limit_avoidance"]
    assert got["ik.rate_hz"] == pytest.approx(base["rate_hz"])  # not in the preset: cbha.yaml's value
    assert got["ik.max_tube_rate_m_s"] == pytest.approx(base["max_tube_rate_m_s"])
    assert got["ik.task"] == paper["task"]
    assert got["geometry.tube_length_max_m"] == pytest.approx(0.125)

    # Valid run-time change of K and W: accepted and read back.
    new_k = [0.0, 0.0, 20.0, 20.0, 5.0]
    new_w = [1.0, 2.0, 1.0, 1.0, 1.0, 0.5]
    result = rig.set_parameters("ik_node", {"ik.gains": new_k, "ik.joint_weights": new_w})
    assert result == [(True, ""), (True, "")]
    got = rig.get_parameters("ik_node", ["ik.gains", "ik.joint_weights"])
    assert got == {"ik.gains": pytest.approx(new_k), "ik.joint_weights": pytest.approx(new_w)}
    # Invalid changes: rejected with a reason, values unchanged.
    for bad in ({"ik.gains": [1.0, 1.0, 10.0, 10.0]}, {"ik.gains": [1.0, 1.0, -10.0, 10.0, 1.0]},
                {"ik.joint_weights": [1.0, 1.0, 0.0, 1.0, 1.0, 1.0]}, {"ik.joint_weights": [1.0] * 5},
                {"ik.task": "wiggle"}, {"feedback": "psychic"}, {"ik.rate_hz": 0.0}):
        (ok, reason), = rig.set_parameters("ik_node", bad)
        assert not ok, f"{bad} was accepted"
        assert reason, f"{bad} rejected without a reason"
    got = rig.get_parameters("ik_node", ["ik.gains", "ik.joint_weights", "ik.task", "ik.rate_hz"])
    assert got["ik.gains"] == pytest.approx(new_k) and got["ik.joint_weights"] == pytest.approx(new_w)
    assert got["ik.task"] == paper["task"] and got["ik.rate_hz"] == pytest.approx(base["rate_hz"])
    time.sleep(0.3)
    assert_alive(proc)
    assert rig.last_status().code == C.WAITING_FOR_SETPOINT


def test_a_parameter_set_with_one_bad_value_applies_none_of_it(ros):
    """Issue 11 §4: SetParameters with one good and one bad value applied the good one."""
    rig, start_ik = ros
    proc = start_ik()
    rig.plant = L_BENT
    wait_code(rig, proc, C.WAITING_FOR_SETPOINT, 20)
    watched = ["ik.gains", "ik.nullspace_gain", "feedback"]
    before = rig.get_parameters("ik_node", watched)
    results = rig.set_parameters("ik_node", {"ik.gains": [0.0, 0.0, 20.0, 20.0, 5.0],
                                             "ik.nullspace_gain": 0.5, "feedback": "psychic"})
    assert [ok for ok, _ in results] == [False, False, False], results
    assert all("psychic" in reason for _, reason in results), results
    assert rig.get_parameters("ik_node", watched) == before
    # A set that is valid value by value but not as a whole (5 weights for 6 tubes) is refused the same way.
    results = rig.set_parameters("ik_node", {"ik.nullspace_gain": 0.5, "ik.joint_weights": [1.0] * 5})
    assert [ok for ok, _ in results] == [False, False], results
    assert rig.get_parameters("ik_node", watched) == before
    # Read-only parameters are refused at run time, naming the parameter.
    (ok, reason), = rig.set_parameters("ik_node", {"diagnostics_period_s": 5.0})
    assert not ok and "diagnostics_period_s" in reason
    assert_alive(proc)


def test_an_unreachable_rate_is_warned_about_with_the_achieved_rate(ros):
    """Issue 11 §4: ik.rate_hz = 2000 was accepted, the node ran at ~700 Hz and said nothing.

    Truth from outside the node: its status messages (one per cycle, stamped by the node). This process may
    drop some at 2 kHz, so the count gives a lower bound of the node's rate and the median stamp gap its
    period; whether 2000 Hz is reached depends on the machine, so both outcomes are checked.
    """
    rig, start_ik = ros
    proc = start_ik("-p", "ik_node:realtime_priority:=0")  # normal scheduling, as a user's first run
    rig.plant = L_BENT
    wait_code(rig, proc, C.WAITING_FOR_SETPOINT, 20)
    assert rig.set_parameters("ik_node", {"ik.rate_hz": 2000.0}) == [(True, "")]
    time.sleep(1.0)  # the new timer runs
    since = time.monotonic()
    time.sleep(4.5)  # two of the node's 2 s windows
    stamps = np.array([s.stamp for s in rig.statuses_since(since)])
    received_hz = (len(stamps) - 1) / (stamps[-1] - stamps[0])
    median_hz = 1.0 / float(np.median(np.diff(stamps)))
    warnings = [line for line in proc.log().splitlines() if "ik.rate_hz 2000 Hz is not reached" in line]
    assert len(warnings) <= 1, "warned once per setting"
    if warnings:
        reported = float(warnings[0].split("achieved ")[1].split(" Hz")[0])
        assert reported < 0.9 * 2000.0
        assert reported >= 0.8 * received_hz, (reported, received_hz)
    else:
        assert median_hz > 0.8 * 2000.0, f"{median_hz:.0f} Hz (received {received_hz:.0f}) without a warning"
    assert_alive(proc)


def test_absent_setpoint_waits_and_holds_the_measured_lengths(ros):
    rig, start_ik = ros
    rig.plant = L_BENT
    proc = start_ik()
    wait_code(rig, proc, C.WAITING_FOR_SETPOINT, 20)
    t = time.monotonic()
    time.sleep(0.5)
    commands = rig.commands_since(t)
    assert len(commands) > 20
    # The command is exactly the measured (bent) lengths: no jump to a home pose, no drift.
    assert np.max(np.abs(np.array([c.values for c in commands]) - L_BENT)) < 1e-12
    assert codes(rig.statuses_since(t)) == {C.WAITING_FOR_SETPOINT}
    assert "no setpoint" in rig.last_status().message
    # /diagnostics (~1 Hz) says the same.
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and "ik_node: resolved-rate IK" not in rig.diagnostics:
        time.sleep(0.05)
    diag = rig.diagnostics.get("ik_node: resolved-rate IK")
    assert diag is not None, f"no ik_node diagnostics; saw {sorted(rig.diagnostics)}"
    values = {kv.key: kv.value for kv in diag.values}
    assert values["code"] == "WAITING_FOR_SETPOINT" and int(values["cycles"]) > 0
    assert_alive(proc)


@pytest.mark.parametrize("bad", ["ik_node:ik.gains:=[1.0, 1.0]", "ik_node:ik.joint_weights:=[1.0, 0.0, 1.0]",
                                 "ik_node:feedback:=psychic", "ik_node:setpoint_timeout_s:=-1.0"])
def test_invalid_parameters_stop_the_node_at_start_with_a_reason(ros, bad):
    _, start_ik = ros
    proc = start_ik("-p", bad)
    try:
        code = proc.proc.wait(30)
    except subprocess.TimeoutExpired:
        pytest.fail(f"ik_node kept running with {bad}:\n{proc.log()}")
    name = bad.split(":")[1]
    assert code == 2, proc.log()  # run_node's "invalid parameters" exit, not a traceback
    fatal = [line for line in proc.log().splitlines() if "[FATAL]" in line]
    assert fatal and name in fatal[0], proc.log()  # one fatal line naming the parameter
    assert "Traceback" not in proc.log()


def test_static_target_is_reached_inside_the_limits(ros):
    rig, start_ik = ros
    proc = start_bent(rig, start_ik)
    t = time.monotonic()
    rig.static_setpoint(TARGET)
    ok = rig.wait_status(lambda s: s.code == C.OK and np.linalg.norm(s.values[2:]) < 1e-5, 5.0, t)
    assert ok is not None, f"target not reached; last {rig.last_status()}\n{proc.log()[-2000:]}"
    time.sleep(0.3)
    reached = tip_pose(rig.last_command(), GEOMETRY)[2:]
    assert np.linalg.norm(reached - TARGET) < 2e-5  # FK of the command puts the tip on the target
    assert within_limits(rig.commands_since(t))
    assert_alive(proc)


def test_stale_setpoint_decelerates_then_holds_and_fresh_ones_resume(ros):
    rig, start_ik = ros
    proc = start_bent(rig, start_ik, "-p", "ik_node:setpoint_timeout_s:=0.2",
                      "-p", "ik_node:stop_ramp_s:=0.1")
    start = tip_pose(L_BENT, GEOMETRY)[2:]
    velocity = np.array([0.02, -0.01, 0.0])
    t0 = time.monotonic()
    rig.setpoint_fn = lambda t: (start + velocity * (t - t0), velocity)  # a steady 22 mm/s line
    wait_code(rig, proc, C.OK, 5.0, t0)
    time.sleep(1.0)
    moving = rig.commands_since(time.monotonic() - 0.3)
    step_moving = np.max(np.abs(np.diff([c.values for c in moving], axis=0)))
    assert step_moving > 1e-6  # it was moving
    t_cut = time.monotonic()
    rig.setpoint_fn = None  # the trajectory goes silent
    stale = wait_code(rig, proc, C.STALE_SETPOINT, 2.0, t_cut)
    assert stale.t - t_cut < 0.2 + 0.3, "stale detection far later than the timeout"
    assert "old" in stale.message and "timeout" in stale.message
    time.sleep(0.6)
    after = rig.commands_since(stale.t)
    steps = np.abs(np.diff([c.values for c in after], axis=0))
    assert np.max(steps) <= step_moving + 1e-9  # decelerates: never a bigger step than while moving
    held = rig.commands_since(time.monotonic() - 0.25)
    assert unchanged(held)  # then holds exactly
    assert codes(rig.statuses_since(stale.t + 0.05)) == {C.STALE_SETPOINT}

    # Setpoints stamped 1 s in the past are stale too (age by header stamp, not arrival).
    rig.setpoint_stamp_offset_s = -1.0
    rig.static_setpoint(start)
    time.sleep(0.5)
    assert rig.last_status().code == C.STALE_SETPOINT
    # Fresh setpoints resume tracking.
    rig.setpoint_stamp_offset_s = 0.0
    wait_code(rig, proc, C.OK, 2.0, time.monotonic())
    assert within_limits(rig.commands_since(t0))
    assert_alive(proc)


def test_far_future_stamps_and_implausible_lengths_are_rejected_and_silence_never_reads_ok(ros):
    """Issue 11 findings 1 and 2: one setpoint stamped 1e6 s ahead disabled the stale check (after silence
    ik_node reported OK and tracked that point). Now it is rejected (INVALID_INPUT, reason in the status),
    the command decelerates and holds, and silence after it is never OK; the same for measured lengths
    stamped ahead or outside the plausible range (limits ± 5 mm)."""
    rig, start_ik = ros
    proc = start_bent(rig, start_ik)
    rig.static_setpoint(TARGET)
    wait_code(rig, proc, C.OK, 5.0)
    rig.setpoint_stamp_offset_s = 1e6
    got = wait_code(rig, proc, C.INVALID_INPUT, 3.0, time.monotonic())
    assert "rejected /cbha/setpoint: setpoint header.stamp is " in got.message, got.message
    assert "s ahead of this node's clock (limit 0.1 s)" in got.message
    rig.setpoint_fn = None  # silence after the far-future setpoint
    time.sleep(1.0)
    quiet = rig.statuses_since(time.monotonic() - 0.6)
    assert quiet and codes(quiet) == {C.INVALID_INPUT}, {C(c).name for c in codes(quiet)}
    assert unchanged(rig.commands_since(time.monotonic() - 0.5))
    rig.setpoint_stamp_offset_s = 0.0
    rig.static_setpoint(TARGET)
    wait_code(rig, proc, C.OK, 3.0, time.monotonic())
    for field, value, words in (("measured_stamp_offset_s", 1e6, "measured lengths header.stamp"),
                                ("measured_override", [1.0, *L_BENT[1:]], "outside the plausible range")):
        setattr(rig, field, value)
        got = wait_code(rig, proc, C.INVALID_INPUT, 3.0, time.monotonic())
        assert words in got.message, got.message
        setattr(rig, field, 0.0 if field == "measured_stamp_offset_s" else None)
        wait_code(rig, proc, C.OK, 3.0, time.monotonic())
    assert "ahead of this node's clock" in proc.log()
    assert_alive(proc)


def test_a_new_kind_of_rejected_input_is_logged_at_once_and_only_repeats_of_a_kind_are_throttled(ros):
    """A rejection of a new kind (a stamp problem after a value problem, of a setpoint or a measurement) is
    news: its line comes at once, inside log_throttle_s (30 s here) of the previous rejection's line at the
    same place in ik_node (rclpy's per-call-site throttle held it back for the whole period). The rig streams
    every bad input at 100 / 200 Hz: each kind is logged once."""
    rig, start_ik = ros
    proc = start_bent(rig, start_ik, "-p", "ik_node:log_throttle_s:=30.0")
    rig.static_setpoint(TARGET)
    wait_code(rig, proc, C.OK, 5.0)
    setpoint = "rejected /cbha/setpoint: setpoint "
    measured = "rejected /cbha/tube_lengths/measured: measured lengths"
    steps = [({"setpoint_nan": True}, f"{setpoint}position.y is not finite (nan)"),
             ({"setpoint_nan": False, "setpoint_stamp_offset_s": 1e6}, f"{setpoint}header.stamp is "),
             ({"setpoint_stamp_offset_s": 0.0, "measured_override": [math.nan, *L_BENT[1:]]},
              f"{measured}: l11 (index 0) is not finite (nan)"),
             ({"measured_override": None, "measured_stamp_offset_s": 1e6}, f"{measured} header.stamp is "),
             ({"measured_stamp_offset_s": 0.0, "measured_override": [1.0, *L_BENT[1:]]},
              f"{measured}: l11 = 1000.000 mm is outside the plausible range")]
    for change, line in steps:
        for field, value in change.items():
            setattr(rig, field, value)
        logged = wait_until(lambda line=line: line in proc.log(), 5.0)
        assert logged, f"{line!r} not logged within 5 s:\n{proc.log()[-3000:]}"
        time.sleep(0.5)  # 50-100 more of the same kind: not logged
    rig.measured_override = None
    # (a 'status INVALID_INPUT: <reason>' line quotes a reason too: only the rejection lines counted)
    rejections = [text for text in proc.log().splitlines() if ": status " not in text]
    for _, line in steps:
        assert sum(line in text for text in rejections) == 1, [text for text in rejections if line in text]
    assert_alive(proc)


def test_second_driver_makes_ik_hold_and_report_duplicate_driver(ros):
    """Issue 11 finding 3: a second driver_node made the measured lengths jump 31 mm between messages and
    nothing reported it. A second publisher of measured lengths: ik_node holds its command and reports
    DUPLICATE_DRIVER naming both nodes within 1 s; with one driver again it tracks."""
    from rclpy import create_node

    from cbha_kinematics import names
    from cbha_msgs.msg import TubeLengths

    rig, start_ik = ros
    proc = start_bent(rig, start_ik)
    rig.static_setpoint(TARGET)
    wait_code(rig, proc, C.OK, 5.0)
    second = create_node("second_driver", context=rig.context)
    t = time.monotonic()
    pub = second.create_publisher(TubeLengths, names.LENGTH_MEASURED, 10)
    try:
        got = wait_code(rig, proc, C.DUPLICATE_DRIVER, 3.0, t)
        assert got.t - t < 1.0, f"reported after {got.t - t:.2f} s"
        # The nodes' names follow as discovery completes (until then: _NODE_NAME_UNKNOWN_).
        named = "2 publishers on /cbha/tube_lengths/measured: /ik_test_rig, /second_driver"
        assert rig.wait_status(lambda st: named in st.message, 3.0, t), rig.last_status()
        time.sleep(0.4)
        assert unchanged(rig.commands_since(got.t + 0.05))
    finally:
        second.destroy_publisher(pub)
        second.destroy_node()
    wait_code(rig, proc, C.OK, 3.0, time.monotonic())
    assert "DUPLICATE_DRIVER" in proc.log()
    assert_alive(proc)


def test_nan_and_wrong_sized_measurements_are_rejected_and_the_command_held(ros):
    rig, start_ik = ros
    proc = start_bent(rig, start_ik)
    rig.static_setpoint(TARGET)
    wait_code(rig, proc, C.OK, 5.0)
    for bad, words in (([math.nan, *L_BENT[1:]], "not finite"), ([math.inf, *L_BENT[1:]], "not finite"),
                       (L_BENT[:5].tolist(), "expected 6"), ([*L_BENT, 0.1], "expected 6")):
        t = time.monotonic()
        rig.measured_override = bad
        got = wait_code(rig, proc, C.INVALID_INPUT, 3.0, t)
        assert words in got.message, got.message
        assert "measured" in got.message
        time.sleep(0.3)
        held = rig.commands_since(got.t + 0.15)
        assert held and within_limits(held)
        assert unchanged(held)
        rig.measured_override = None  # valid again: tracking resumes
        wait_code(rig, proc, C.OK, 3.0, time.monotonic())
    log = proc.log()
    assert "rejected /cbha/tube_lengths/measured" in log and "not finite" in log and "expected 6" in log
    assert_alive(proc)


def test_non_finite_setpoint_is_rejected_and_the_command_held(ros):
    rig, start_ik = ros
    proc = start_bent(rig, start_ik)
    rig.static_setpoint(TARGET)
    wait_code(rig, proc, C.OK, 5.0)
    t = time.monotonic()
    rig.setpoint_nan = True
    got = wait_code(rig, proc, C.INVALID_INPUT, 3.0, t)
    assert "setpoint position.y is not finite" in got.message
    time.sleep(0.4)
    held = rig.commands_since(got.t + 0.15)
    assert held and within_limits(held)
    assert unchanged(held)
    rig.setpoint_nan = False
    wait_code(rig, proc, C.OK, 3.0, time.monotonic())
    assert "rejected /cbha/setpoint: setpoint position.y is not finite" in proc.log()
    assert_alive(proc)


@pytest.mark.parametrize("target", [(0.0, 0.0, 0.40), (0.30, -0.05, 0.10)])
def test_unreachable_target_is_reported_and_commands_stay_inside_the_limits(ros, target):
    rig, start_ik = ros
    proc = start_bent(rig, start_ik)
    t = time.monotonic()
    rig.static_setpoint(target)
    got = wait_code(rig, proc, C.UNREACHABLE, 5.0, t)
    assert "unreachable" in got.message
    time.sleep(1.0)
    commands = rig.commands_since(t)
    assert within_limits(commands)
    final = tip_pose(rig.last_command(), GEOMETRY)[2:]
    start = tip_pose(L_BENT, GEOMETRY)[2:]
    # It converged towards the target (closest reachable point), not away and not beyond the limits.
    assert np.linalg.norm(final - np.array(target)) < np.linalg.norm(start - np.array(target))
    last = rig.last_status()
    assert last.code == C.UNREACHABLE and np.linalg.norm(last.values[2:]) > 0.01
    assert_alive(proc)


def test_lost_feedback_holds_the_command(ros):
    rig, start_ik = ros
    proc = start_bent(rig, start_ik, "-p", "ik_node:feedback_timeout_s:=0.1")
    rig.static_setpoint(TARGET)
    wait_code(rig, proc, C.OK, 5.0)
    t = time.monotonic()
    rig.plant = None  # the driver goes silent
    got = wait_code(rig, proc, C.NO_FEEDBACK, 2.0, t)
    assert "measured tube lengths" in got.message and "old" in got.message
    time.sleep(0.4)
    held = rig.commands_since(got.t + 0.02)
    assert held and unchanged(held)
    rig.plant = "echo"
    wait_code(rig, proc, C.OK, 3.0, time.monotonic())
    assert_alive(proc)


def test_restart_resumes_from_the_measured_lengths_without_a_jump(ros):
    rig, start_ik = ros
    first = start_bent(rig, start_ik)
    start = tip_pose(L_BENT, GEOMETRY)[2:]
    velocity = np.array([-0.015, 0.015, 0.0])
    t0 = time.monotonic()
    rig.setpoint_fn = lambda t: (start + velocity * min(t - t0, 1.5), velocity * (t - t0 < 1.5))
    wait_code(rig, first, C.OK, 5.0, t0)
    time.sleep(0.8)  # mid-motion
    first.kill()  # SIGKILL: no goodbye
    time.sleep(0.3)
    measured_at_restart = rig.last_command()  # the echo plant holds the last command it got
    t_restart = time.monotonic()
    second = start_ik()
    wait_code(rig, second, C.OK, 20, t_restart)
    commands = rig.commands_since(t_restart)
    got = rig.get_parameters("ik_node", ["ik.max_tube_rate_m_s", "ik.rate_hz"])
    max_step = got["ik.max_tube_rate_m_s"] / got["ik.rate_hz"]
    # The new process starts from the measured lengths: its first command is at most one rate-limited
    # eq. 7 step away from them (a step happens in the first cycle when a setpoint is already there).
    assert np.max(np.abs(commands[0].values - measured_at_restart)) <= 1.5 * max_step + 1e-12
    steps = np.max(np.abs(np.diff([c.values for c in commands[:50]], axis=0)), axis=1)
    assert steps.max() <= max_step * 5.0 + 1e-9  # bounded by the rate limit: no jump
    assert "initialised from the measured lengths" in second.log()
    assert_alive(second)
