"""The simulated closed loop over real DDS: driver_node + ik_node + fk_node as processes (and `cbha run`).

Truth is outside the nodes: the paper's eq. 10 circle written out here, the kinematics core's FK of the
*measured* lengths (what the string sensors report) at their stamps, and the tube limits. The test process
publishes the setpoints (helpers.ik_rig.Rig), so the loop is trajectory -> ik -> driver -> fk exactly.

Every test here that asserts a tracking error runs on simulated time in lockstep (docs/simtime.md), so
machine load slows it down but cannot change what it measures: the `cbha run --validate` circle
(--sim-time) and the `loop` fixture's tests (driver_node the /clock master, the rig a lockstep member whose
setpoints carry the simulated time of their tick), the ik_node-killed test included (the clock held over
the restart). The other `cbha run` tests (Ctrl-C, a node dying at the start or mid-run, --respawn) assert
process handling, not tracking, and stay on the wall clock, the default of `make run`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import subprocess
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from helpers.ik_rig import NODE_EXES, NodeProcess, Rig, sim_parameters
from helpers.ros_env import REPO, child_env, read_until, wait_until

from cbha_kinematics import names
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import batch_tip_pose, tip_pose
from cbha_kinematics.status import IKStatusCode as C

pytestmark = pytest.mark.ros

GEOMETRY = ManipulatorGeometry.default()
# Eq. 10: x = 90 cos(0.52 t), y = -5 + 90 sin(0.52 t), z = 180 (mm); one circle in 12 s (ω = 2π/12).
RADIUS, CENTRE, OMEGA, PERIOD = 0.090, np.array([0.0, -0.005, 0.180]), 2.0 * math.pi / 12.0, 12.0
L_TARGET = np.array([0.111, 0.101, 0.106, 0.109, 0.098, 0.113])


def circle(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 10 position and velocity at t; before t = 0 the start point at rest."""
    if t < 0.0:
        return CENTRE + RADIUS * np.array([1.0, 0.0, 0.0]), np.zeros(3)
    c, s = math.cos(OMEGA * t), math.sin(OMEGA * t)
    return CENTRE + RADIUS * np.array([c, s, 0.0]), RADIUS * OMEGA * np.array([-s, c, 0.0])


# The loop's real-time factor: 0, as fast as the nodes keep up. Nothing the loop tests assert is a wall
# time; they wait and judge in simulated seconds (stamps), so the pace is only the module's duration.
LOOP_REALTIME_FACTOR = 0.0


def loop_node(exe: str, rig: Rig, logs: Path, tag: str = "") -> NodeProcess:
    return NodeProcess(exe, rig.domain, logs, *sim_parameters(exe, LOOP_REALTIME_FACTOR), tag=tag)


@pytest.fixture(scope="module")
def loop(tmp_path_factory, module_ros_domains):
    """driver_node, fk_node, ik_node and the rig on one DDS domain, shared by this module's tests, on
    simulated time: driver_node publishes /clock and steps its plant one sensor tick at a time once the
    tick's command is in; ik_node's cycle waits for the setpoint stamped at its tick, which the rig
    publishes from its own /clock (helpers.ik_rig: Rig(sim_time=True)). Times below are simulated seconds
    (measurement stamps) unless they say wall."""
    logs = tmp_path_factory.mktemp("closed_loop")
    rig = Rig(module_ros_domains(), fake_driver=False, sim_time=True)
    procs = {exe: loop_node(exe, rig, logs) for exe in NODE_EXES}
    yield rig, procs, logs
    stop_loop(rig, procs)


def stop_loop(rig: Rig, procs: dict[str, NodeProcess]) -> None:
    """A fixture's end: no more setpoints, the node processes stopped, the rig's node out of the graph."""
    rig.setpoint_fn = None
    for proc in procs.values():
        proc.stop()
    rig.close()


def measured_since(rig: Rig, stamp: float) -> tuple[np.ndarray, np.ndarray]:
    """Stamps and lengths of the measurements stamped at or after ``stamp`` (simulated time)."""
    rows = rig.measured_stamped_since(stamp)
    return np.array([r.stamp for r in rows]), np.array([r.values for r in rows])


def measured_last(rig: Rig, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """The measurements stamped within ``seconds`` before the newest one."""
    return measured_since(rig, rig.newest_measured_stamp() - seconds)


def wait_for_measured(rig: Rig, procs: dict, timeout_s: float = 120.0) -> None:
    """Until the rig has a measurement and an IK status: a wall hang guard for the node processes' start
    (next to two busy loops at normal priority the nice-19 nodes took 25-30 s wall to log their first line,
    ~1 s otherwise; with 30 s the loop was once "not up")."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if rig.measured and rig.status:
            return
        time.sleep(0.05)
    logs = "\n".join(f"--- {k}:\n{p.log()[-1500:]}" for k, p in procs.items())
    raise AssertionError(f"loop not up:\n{logs}")


def assert_all_alive(procs: dict) -> None:
    for name, proc in procs.items():
        assert proc.alive(), f"{name} died (exit {proc.proc.returncode}):\n{proc.log()[-3000:]}"


def settle_on(rig: Rig, target: np.ndarray, seconds: float = 3.0) -> float:
    """Static setpoint at ``target`` for ``seconds`` simulated; |mean FK(measured) - target| over the last
    0.5 s [m]."""
    rig.static_setpoint(target)
    rig.sleep_sim(seconds)
    _, lengths = measured_last(rig, 0.5)
    return float(np.linalg.norm(batch_tip_pose(lengths, GEOMETRY)[:, 2:].mean(axis=0) - target))


def read_bag(path) -> tuple[list[tuple[float, float, str]], np.ndarray, np.ndarray]:
    """Straight from the MCAP with rosbags (not the project's reader): setpoints (stamp, trajectory_time,
    name) and measured lengths (stamps, (N, 6))."""
    from pathlib import Path

    from rosbags.highlevel import AnyReader

    setpoints, stamps, lengths = [], [], []
    with AnyReader([Path(path)]) as reader:
        topics = ("/cbha/setpoint", "/cbha/tube_lengths/measured")
        wanted = [c for c in reader.connections if c.topic in topics]
        for conn, _, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, conn.msgtype)
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            if conn.topic == "/cbha/setpoint":
                setpoints.append((stamp, msg.trajectory_time, msg.trajectory_name))
            else:
                stamps.append(stamp)
                lengths.append(np.array(msg.lengths))
    return setpoints, np.array(stamps), np.array(lengths)


def test_make_run_path_one_circle_tracks_within_1mm_mean_3mm_max(tmp_path, ros_domain):
    """`cbha run --validate` (what `make run` calls) on simulated time (--sim-time, lockstep: machine load
    slows the run down but cannot change its result): all five nodes, one 12 s circle, recorded, validated;
    then the bag is checked independently against eq. 10 written out in this file."""
    proc = _run_cbha(tmp_path, ros_domain, "--sim-time", "--validate", "--max-mean-error-mm", "1.0",
                     "--max-max-error-mm", "3.0")
    with _reaped(proc):
        out, _ = proc.communicate(timeout=900)  # simulated time: a slow machine slows the run down
    print(out)
    assert proc.returncode == 0, out
    summary = json.loads((tmp_path / "run.json").read_text())
    assert all(v["clean"] for v in summary["stop"].values()), summary["stop"]
    # cbha run's default process model: the recorder, and the four control nodes in one process
    assert set(summary["stop"]) == {"recorder_node", "suite_node"}, summary["stop"]
    assert summary["processes"]["suite_node"] == ["driver_node", "fk_node", "ik_node", "trajectory_node"]
    assert summary["validation"]["mean_error_m"] <= 1.0e-3 and summary["validation"]["max_error_m"] <= 3.0e-3

    setpoints, stamps, lengths = read_bag(summary["bag"])
    circle_sp = [(stamp - t) for stamp, t, name in setpoints if name == "circle" and 0.0 <= t < PERIOD]
    assert len(circle_sp) > 0.8 * 100 * PERIOD, f"{len(circle_sp)} circle setpoints recorded"
    t0 = float(np.median(circle_sp))  # stamp - trajectory_time = the circle's start time
    inside = (stamps >= t0) & (stamps <= t0 + PERIOD)
    assert inside.sum() > 0.5 * 200 * PERIOD, f"only {inside.sum()} measurements during the circle"
    actual = batch_tip_pose(lengths[inside], GEOMETRY)[:, 2:]
    desired = np.array([circle(t - t0)[0] for t in stamps[inside]])
    error = np.linalg.norm(desired - actual, axis=1)
    print(f"eq. 10 circle from the bag: mean {error.mean() * 1e3:.3f} mm, max {error.max() * 1e3:.3f} mm, "
          f"{error.size} samples")
    assert error.mean() <= 1.0e-3
    assert error.max() <= 3.0e-3
    # The arm really went round: the measured tip spans the circle's diameter in x and y.
    assert np.ptp(actual[:, 0]) > 0.95 * 2 * RADIUS and np.ptp(actual[:, 1]) > 0.95 * 2 * RADIUS


def _run_cbha(tmp_path, domain: int, *extra: str) -> subprocess.Popen:
    name = f"test_{uuid.uuid4().hex[:8]}"
    cmd = ["cbha", "run", "--name", name, "--domain-id", str(domain), "--bags-dir", str(tmp_path / "bags"),
           "--log-dir", str(tmp_path / "logs"), "--json", str(tmp_path / "run.json"), *extra]
    env = child_env(domain)
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)


@contextlib.contextmanager
def _reaped(proc: subprocess.Popen) -> Iterator[None]:
    """On leaving the block, SIGKILL the run's process group (its own session) if it is still running."""
    try:
        yield
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


CONTROL_NODES = {"driver_node", "fk_node", "ik_node", "trajectory_node"}


@pytest.mark.parametrize("model", ["composed", "separate"])
def test_cbha_run_is_stopped_cleanly_by_ctrl_c(tmp_path, ros_domain, model):
    """SIGINT stops every node process cleanly (exit 130), in either process model: the four control nodes
    in one suite_node process (the default) or each in its own (--separate)."""
    proc = _run_cbha(tmp_path, ros_domain, "--no-recorder", *(["--separate"] if model == "separate" else []))
    with _reaped(proc):
        lines = []
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "[2/5]" in line:
                break
        assert any("[2/5]" in line for line in lines), "".join(lines)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    text = "".join(lines) + out
    assert proc.returncode == 130, text
    summary = json.loads((tmp_path / "run.json").read_text())
    assert set(summary["stop"]) == (CONTROL_NODES if model == "separate" else {"suite_node"}), text
    assert all(v["clean"] for v in summary["stop"].values()), summary["stop"]
    assert not any(_pid_alive(pid) for pid in summary["pids"].values()), summary["pids"]


def test_cbha_run_names_a_node_that_dies_at_start_and_stops_the_others(tmp_path, ros_domain):
    proc = _run_cbha(tmp_path, ros_domain, "--no-recorder", "--separate", "--set",
                     "ik_node:ik.gains=[1.0, 1.0]", "--startup-timeout", "30")
    with _reaped(proc):
        out, _ = proc.communicate(timeout=90)
    assert proc.returncode == 1, out
    assert "ik_node exited with code 2" in out, out
    assert "ik.gains: expected 5 finite values" in out, out  # the tail of its log is printed
    summary = json.loads((tmp_path / "run.json").read_text())
    assert not any(_pid_alive(pid) for pid in summary["pids"].values()), summary["pids"]
    others = {k: v for k, v in summary["stop"].items() if k != "ik_node"}
    assert others and all(v["clean"] for v in others.values()), summary["stop"]


def test_composed_run_names_the_node_whose_parameters_stop_the_process(tmp_path, ros_domain):
    """Composed (the default), one node's invalid parameter ends suite_node with the exit code of invalid
    parameters (2, not a traceback), and the fatal line printed from its log names the node."""
    proc = _run_cbha(tmp_path, ros_domain, "--no-recorder", "--set", "ik_node:ik.gains=[1.0, 1.0]",
                     "--startup-timeout", "30")
    with _reaped(proc):
        out, _ = proc.communicate(timeout=90)
    assert proc.returncode == 1, out
    assert "suite_node exited with code 2" in out, out
    fatal = [line for line in out.splitlines() if "[FATAL]" in line]
    assert fatal and "ik_node: ik.gains: expected 5 finite values" in fatal[0], out
    assert "Traceback" not in out, out
    summary = json.loads((tmp_path / "run.json").read_text())
    assert not any(_pid_alive(pid) for pid in summary["pids"].values()), summary["pids"]


def _child_pid(parent: int, exe: str) -> int | None:
    """pid of the child of ``parent`` running the node executable ``exe`` (from /proc)."""
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = open(f"/proc/{entry}/stat").read()  # noqa: SIM115
            cmdline = open(f"/proc/{entry}/cmdline", "rb").read().split(b"\0")  # noqa: SIM115
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == parent and any(arg.endswith(exe.encode()) for arg in cmdline[:2]):
            return int(entry)
    return None



def test_cbha_run_runs_on_when_a_node_dies_mid_run(tmp_path, ros_domain):
    """Issue 11 finding 7: `cbha run` aborted everything when one node died. Now the others run on (the
    trajectory completes, every other node stops cleanly) and the exit code is 1, naming the node."""
    proc = _run_cbha(tmp_path, ros_domain, "--no-recorder", "--separate", "--approach", "0",
                     "--duration", "4")
    with _reaped(proc):
        lines = read_until(proc, "[2/5]")
        pid = _child_pid(proc.pid, "ik_node")
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=90)
    text = "".join(lines) + out
    assert proc.returncode == 1, text
    assert "ik_node exited with code -9" in text and "the other nodes run on" in text, text
    assert "[3/5] trajectory circle done" in text, text
    summary = json.loads((tmp_path / "run.json").read_text())
    others = {k: v for k, v in summary["stop"].items() if k != "ik_node"}
    assert set(others) == {"driver_node", "fk_node", "trajectory_node"} and all(
        v["clean"] for v in others.values()), summary["stop"]


@pytest.mark.parametrize("process", ["driver_node", "suite_node"])
def test_cbha_run_respawn_restarts_a_killed_driver_where_its_tubes_were(tmp_path, ros_domain, process):
    """Issue 11 finding 7: with --respawn a killed node is started again; the restarted simulated driver
    resumes from its last lengths (it started at home: a 16.7 mm jump in the measured lengths). Killed:
    driver_node's own process (--separate), or the composed suite_node with the driver in it (default)."""
    model = ["--separate"] if process == "driver_node" else []
    proc = _run_cbha(tmp_path, ros_domain, "--respawn", "--approach", "3", "--duration", "6", *model)
    with _reaped(proc):
        lines = read_until(proc, "started circle")
        time.sleep(1.0)  # mid-circle, the tubes far from home
        pid = _child_pid(proc.pid, process)
        assert pid is not None
        os.kill(pid, signal.SIGKILL)
        out, _ = proc.communicate(timeout=120)
    text = "".join(lines) + out
    assert f"{process} exited with code -9" in text and f"respawned {process}" in text, text
    assert proc.returncode == 0, text
    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["respawns"] == {process: 1}
    log = (Path(summary["logs"]) / f"{process}.1.log").read_text()
    resumed = re.search(r"resuming from \S+: \[([^\]]+)\] mm", log)
    assert resumed, log
    resumed_m = np.array([float(v) for v in resumed.group(1).split(",")]) * 1e-3
    _, stamps, lengths = read_bag(summary["bag"])
    gap = int(np.argmax(np.diff(stamps)))  # the restart: the longest pause in the measurements
    assert stamps[gap + 1] - stamps[gap] > 0.3, "no restart gap in the recorded measurements"
    last = lengths[gap]  # the killed driver's last recorded measurement
    assert float(np.max(np.abs(last - GEOMETRY.home_lengths()))) > 5e-3, "the tubes were near home anyway"
    # (the recorder sees the new driver only after discovery, so its first recorded sample has moved on)
    jump = float(np.max(np.abs(resumed_m - last)))
    assert jump < 0.5e-3, f"the restarted driver started {jump * 1e3:.2f} mm from its last measurement"


# --- driver + fk + ik processes shared by the tests below (module fixture `loop`, started after the
# `cbha run` tests above so the two never compete for the 2 cores) ---------------------------------------
def test_closed_loop_converges_on_a_static_target(loop):
    rig, procs, _ = loop
    wait_for_measured(rig, procs)
    target = tip_pose(L_TARGET, GEOMETRY)[2:]
    error = settle_on(rig, target, 4.0)
    assert error < 1e-4, f"static error {error * 1e3:.3f} mm"  # sensor noise 0.05 mm per tube, averaged
    assert rig.last_status().code in (C.OK, C.RATE_LIMITED)
    # The loop ran in lockstep on simulated time: over the last second one command per 10 ms IK period,
    # none missing, each stamped exactly at a tick the rig published its setpoint for.
    commands = rig.commands_stamped_since(rig.newest_measured_stamp() - 1.0)
    stamps_ns = [round(c.stamp * 1e9) for c in commands]
    assert len(commands) >= 99 and set(np.diff(stamps_ns)) == {10_000_000}, np.diff(stamps_ns)
    with rig.lock:
        assert set(stamps_ns) <= set(rig.setpoint_stamps_ns)
    assert_all_alive(procs)


def test_driver_supply_loss_keeps_commands_bounded_and_the_loop_recovers(loop):
    rig, procs, _ = loop
    wait_for_measured(rig, procs)
    target = tip_pose(L_TARGET, GEOMETRY)[2:]
    assert settle_on(rig, target, 2.0) < 5e-4
    t = rig.newest_measured_stamp()
    assert rig.set_parameters("driver_node", {"fault.supply_loss": True}) == [(True, "")]
    rig.sleep_sim(2.5)
    _, lengths = measured_last(rig, 0.3)
    assert np.all(lengths.mean(axis=0) < L_TARGET - 0.003), "tubes did not deflate on supply loss"
    commands = np.array([c.values for c in rig.commands_stamped_since(t)])
    assert np.all(np.isfinite(commands))
    assert np.all(commands >= GEOMETRY.lower) and np.all(commands <= GEOMETRY.upper)
    assert "SUPPLY_LOSS" in procs["driver_node"].log()
    assert "driver not following" in procs["ik_node"].log()
    assert rig.set_parameters("driver_node", {"fault.supply_loss": False}) == [(True, "")]
    error = settle_on(rig, target, 4.0)
    assert error < 5e-4, f"did not recover after the supply came back: {error * 1e3:.3f} mm"
    assert_all_alive(procs)


def _matched(rig: Rig, topic: str) -> int:
    """Publishers matched by the rig's subscription of ``topic`` (rmw's matched count, not the graph's)."""
    return sum(sub.get_publisher_count() for sub in rig.node.subscriptions if sub.topic_name == topic)


def test_ik_node_killed_mid_motion_restarts_from_the_measured_lengths(loop):
    """ik_node SIGKILLed mid-circle and started again, on simulated time. The clock is held over the
    restart (driver_node's sim.pause_at_s), so the circle does not go on while no IK runs, and it is
    released only once the rig's command and status subscriptions have matched the restarted IK's
    publishers: that IK cannot command before the clock moves (it has no measurement of the held tick, the
    stream is volatile), so the rig has its every command, the first included. Then the restarted IK's
    first command is one rate-limited step from the measured lengths it initialised from, it moves no
    faster than the tube-rate limit, and it tracks the circle again; all judged in simulated time (stamps).
    Last in the module: the restarted ik_node stays in the fixture's loop. (On the wall clock until
    2026-12-23; a simulated-time version without the hold failed its first-command check in 3 of 4 module
    runs next to two busy loops, the rig having missed the restarted IK's first commands. The hold needed
    a driver_node fix, docs/simtime.md "Which tests use simulated time".)"""
    rig, procs, logs = loop
    wait_for_measured(rig, procs)
    start_point, _ = circle(0.0)
    assert settle_on(rig, start_point, 2.0) < 5e-4
    t0 = rig.newest_measured_stamp()
    rig.setpoint_fn = lambda t: circle(t - t0)
    rig.sleep_sim(2.0)
    command_topic, status_topic = names.LENGTH_SETPOINT, names.IK_STATUS
    got = rig.get_parameters("ik_node", ["ik.max_tube_rate_m_s", "ik.rate_hz"])
    max_rate, period = got["ik.max_tube_rate_m_s"], 1.0 / got["ik.rate_hz"]
    driver_log = procs["driver_node"].log
    new_publisher_lines = driver_log().count(f"{command_topic} published by")
    assert rig.set_parameters("driver_node", {"sim.pause_at_s": 0.0}) == [(True, "")]  # hold the clock now
    try:
        procs["ik_node"].kill()  # SIGKILL mid-circle
        # its publishers leave the rig's matches when its DDS lease ends (3 s, config/fastdds.xml)
        assert wait_until(lambda: _matched(rig, command_topic) == 0 and _matched(rig, status_topic) == 0,
                          30.0), "the killed ik_node's publishers are still matched"
        t_held = rig.newest_measured_stamp()
        t_restart = time.monotonic()
        procs["ik_node"] = loop_node("ik_node", rig, logs, tag="_restarted")
        assert wait_until(lambda: _matched(rig, command_topic) == 1 and _matched(rig, status_topic) == 1,
                          60.0), f"the rig did not match the restarted ik_node:\n{procs['ik_node'].log()}"
        assert wait_until(lambda: driver_log().count(f"{command_topic} published by") > new_publisher_lines,
                          30.0), f"driver_node did not see the restarted ik_node:\n{driver_log()[-3000:]}"
        assert rig.newest_measured_stamp() == t_held, "the clock moved while held"
        assert not rig.commands_since(t_restart), "the restarted ik_node commanded before the clock moved"
    finally:
        assert rig.set_parameters("driver_node", {"sim.pause_at_s": -1.0}) == [(True, "")]
    got = rig.wait_status(lambda s: s.code in (C.OK, C.TUBE_LIMIT, C.RATE_LIMITED), 60.0, t_restart)
    assert got is not None, f"{procs['ik_node'].log()[-3000:]}\n--- driver_node:\n{driver_log()[-3000:]}"
    commands = rig.commands_since(t_restart)
    statuses = rig.statuses_since(t_restart)
    # The rig has the restarted IK's first command: the stamp of its first cycle with a command.
    first_cycle = min(s.stamp for s in statuses if s.code != C.NO_FEEDBACK)
    assert commands[0].stamp == first_cycle, (commands[0].stamp, first_cycle)
    # It is at most one rate-limited step from a measured sample (initialised from the measurement, then
    # possibly one eq. 7 step in the same cycle) ...
    _, recent = measured_since(rig, t_held - 1.0)
    assert np.min(np.max(np.abs(recent - commands[0].values), axis=1)) <= max_rate * period * 1.5 + 1e-12
    # ... from the one it logged it initialised from, a measurement of the resumed clock:
    logged = re.search(r"initialised from the measured lengths \[mm\]: \[([^\]]+)\]", procs["ik_node"].log())
    assert logged, procs["ik_node"].log()
    initial = np.array([float(v) for v in logged.group(1).split(",")]) * 1e-3
    _, after = measured_since(rig, t_held + 1e-6)
    assert np.min(np.max(np.abs(after - initial), axis=1)) <= 0.5e-6 + 1e-12, "not a measured sample"
    assert np.max(np.abs(commands[0].values - initial)) <= max_rate * period * 1.5 + 0.5e-6 + 1e-12
    # ... and then moves at most at the IK's tube-rate limit: no jump.
    steps = np.max(np.abs(np.diff([c.values for c in commands[:200]], axis=0)), axis=1)
    dt = np.diff([c.stamp for c in commands[:200]])
    assert np.all(steps <= max_rate * np.maximum(dt, 1e-3) * 1.5 + 1e-9)
    # The clock resumed where it held: the restarted IK tracks the circle again, judged over 1 s windows of
    # measurement stamps until 20 s simulated after its first command.
    errors = []
    while True:
        rig.sleep_sim(0.5)
        stamps, lengths = measured_last(rig, 1.0)
        actual = batch_tip_pose(lengths, GEOMETRY)[:, 2:]
        desired = np.array([circle(s - t0)[0] for s in stamps])
        errors.append(float(np.linalg.norm(desired - actual, axis=1).mean()))
        if errors[-1] < 1.0e-3 or stamps[-1] > first_cycle + 20.0:
            break
    print(f"held at {t_held:.3f} s; restarted IK's first command stamped {first_cycle:.3f} s, "
          f"{np.max(np.abs(commands[0].values - initial)) * 1e3:.3f} mm from its initial lengths (one step "
          f"{max_rate * period * 1e3:.3f} mm); mean error per 1 s window "
          f"{np.round(np.array(errors) * 1e3, 3)} mm")
    assert errors[-1] < 1.0e-3, f"not tracking again: mean error per 1 s window {np.round(errors, 5)} m"
    rig.setpoint_fn = None
    assert_all_alive(procs)
