"""Simulated time in lockstep over real DDS (docs/simtime.md): determinism, stalls, stray /clock values.

Truth: a run compared with another run of the same seed and parameters (message for message), the clock
seen by an independent subscriber in the test process, the IK's own tube-rate limit.
"""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from helpers.ik_rig import NodeProcess
from helpers.ros_env import REPO, child_env, read_until

pytestmark = pytest.mark.ros

SIM = ("-p", "use_sim_time:=true")
STRAY_AHEAD_NS = 10**6 * 1_000_000_000  # 10^6 s: the stray /clock values "far ahead" start here
# Validation figures of a run that depend only on the simulation (not on wall time or the bag's path).
FIGURES = ("samples", "mean_error_m", "max_error_m", "rms_error_m", "median_error_m", "p95_error_m",
           "per_axis", "tube_min_m", "tube_max_m", "peak_pressure_pa", "ik_status_counts", "trajectories",
           "limit_hits_measured", "limit_hits_commanded")


def sim_run(tmp_path: Path, domain: int, tag: str, *extra: str) -> tuple[dict, str]:
    """`cbha run --sim-time --validate [extra]`; (its JSON summary, its output)."""
    out_json = tmp_path / f"{tag}.json"
    cmd = ["cbha", "run", "--sim-time", "--validate", "--name", f"sim_{tag}_{uuid.uuid4().hex[:6]}",
           "--domain-id", str(domain), "--bags-dir", str(tmp_path / "bags"),
           "--log-dir", str(tmp_path / "logs"), "--json", str(out_json), *extra]
    proc = subprocess.run(cmd, cwd=REPO, env=child_env(domain), stdout=subprocess.PIPE,
                          stderr=subprocess.STDOUT, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout
    return json.loads(out_json.read_text()), proc.stdout


def recorded(bag: str, topic: str) -> list[tuple[int, tuple[float, ...]]]:
    """(header stamp [ns], values) of every message on a TubeLengths topic, straight from the MCAP."""
    from rosbags.highlevel import AnyReader

    rows = []
    with AnyReader([Path(bag)]) as reader:
        for conn, _, raw in reader.messages(connections=[c for c in reader.connections if c.topic == topic]):
            msg = reader.deserialize(raw, conn.msgtype)
            rows.append((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                         tuple(float(v) for v in msg.lengths)))
    return rows


@contextlib.contextmanager
def busy_loops(count: int) -> Iterator[None]:
    """``count`` processes spinning flat out (two saturate this machine's two cores)."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def test_sim_time_runs_are_identical_message_for_message_in_both_process_models_and_next_to_two_busy_loops(
        tmp_path, ros_domains):
    """The quiet run composes the control nodes in one process (cbha run's default); the loaded one runs
    every node in its own process (--separate), next to two busy loops: the lockstep makes neither the
    machine's load nor the process model change a single recorded command."""
    quiet, _ = sim_run(tmp_path, ros_domains(), "quiet")
    assert quiet["processes"]["suite_node"] == ["driver_node", "fk_node", "ik_node", "trajectory_node"]
    with busy_loops(2):
        loaded, out = sim_run(tmp_path, ros_domains(), "loaded", "--separate")
    print(out)
    assert "suite_node" not in loaded["processes"] and "ik_node" in loaded["processes"]
    a = recorded(quiet["bag"], "/cbha/tube_lengths/setpoint")
    b = recorded(loaded["bag"], "/cbha/tube_lengths/setpoint")
    assert len(a) > 1500, len(a)  # 0.1 s warm-up + 3.5 s approach + 13 s circle at 100 Hz
    assert a == b  # the same commanded tube lengths, message for message, bit for bit
    stamps = np.array([s for s, _ in a])
    assert np.all(np.diff(stamps) == 10_000_000)  # every IK cycle, none lost, none doubled
    assert recorded(quiet["bag"], "/cbha/tube_lengths/measured") == \
        recorded(loaded["bag"], "/cbha/tube_lengths/measured")
    for key in FIGURES:
        assert quiet["validation"][key] == loaded["validation"][key], key
    # /diagnostics (1 Hz wall-clock timers) and the markers (drawn at 20 Hz from the newest pose) are not
    # part of the lockstep: their counts may differ.
    other = ("/diagnostics", "/cbha/backbone_markers")
    counts = {k: v for k, v in quiet["validation"]["message_counts"].items() if k not in other}
    assert counts == {k: v for k, v in loaded["validation"]["message_counts"].items() if k not in other}
    assert counts["/cbha/tip_pose"] == counts["/cbha/tube_lengths/measured"]  # nothing lost on the way
    assert counts["/tf"] == counts["/cbha/tube_lengths/measured"] and counts["/tf_static"] >= 1  # TF in bags
    assert quiet["validation"]["mean_error_m"] < 1.0e-3


class ClockProbe:
    """Test-process rclpy node: the newest /clock, /diagnostics lockstep statuses, commanded lengths."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        from cbha_kinematics.nodes.common import SIM_STREAM_QOS
        from cbha_msgs.msg import TubeLengths

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("clock_probe", context=self.context)
        self.clock_ns = 0
        self.lockstep: list[tuple[int, str, dict[str, str]]] = []
        self.commands: list[tuple[int, np.ndarray]] = []
        self.lock = threading.Lock()
        n = self.node
        n.create_subscription(Clock, "/clock", self._on_clock, QoSProfile(depth=10,
                                                                          reliability=ReliabilityPolicy.BEST_EFFORT))
        n.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)
        n.create_subscription(TubeLengths, "/cbha/tube_lengths/setpoint", self._on_command, SIM_STREAM_QOS)
        self.clock_pub = n.create_publisher(Clock, "/clock", 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(n)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # context shut down between the check and the spin
                return

    def _on_clock(self, msg) -> None:
        t_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        if t_ns < STRAY_AHEAD_NS:  # the test's own far-ahead stray values are not the simulation's time
            with self.lock:
                self.clock_ns = max(self.clock_ns, t_ns)

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name == "driver_node: lockstep":
                level = status.level
                level = int.from_bytes(level, "little") if isinstance(level, bytes) else int(level)
                with self.lock:
                    self.lockstep.append((level, status.message, {kv.key: kv.value for kv in status.values}))

    def _on_command(self, msg) -> None:
        with self.lock:
            self.commands.append((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
                                  np.array(msg.lengths)))

    def now(self) -> int:
        with self.lock:
            return self.clock_ns

    def publish_clock(self, t_ns: int) -> None:
        from rosgraph_msgs.msg import Clock

        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(t_ns, 1_000_000_000)
        self.clock_pub.publish(msg)

    def wait_commands(self, timeout_s: float) -> bool:
        """Until ik_node's commands flow (the lockstep has started)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and len(self.commands) < 10:
            time.sleep(0.05)
        return len(self.commands) >= 10

    def wait_clock(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate(self.now()):
                return True
            time.sleep(0.05)
        return predicate(self.now())

    def close(self) -> None:
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)
        self._thread.join(2.0)


def wait_log(proc: NodeProcess, text: str, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if text in proc.log():
            return True
        time.sleep(0.1)
    return text in proc.log()


def test_killed_ik_node_stalls_the_clock_with_a_named_diagnostic_and_it_resumes_when_ik_returns(
        tmp_path, ros_domain):
    driver = NodeProcess("driver_node", ros_domain, tmp_path, *SIM, "-p", "sim.stall_timeout_s:=0.5")
    ik = NodeProcess("ik_node", ros_domain, tmp_path, *SIM)
    probe = ClockProbe(ros_domain)
    try:
        assert probe.wait_commands(30.0), driver.log()
        t_up = probe.now()
        assert probe.wait_clock(lambda t: t > t_up + 1_000_000_000, 30.0), "clock not running in lockstep"
        ik.kill()  # SIGKILL: no goodbye
        assert wait_log(driver, "lockstep stalled at t = ", 20.0), driver.log()
        time.sleep(1.0)
        held = probe.now()
        time.sleep(1.5)
        assert probe.now() == held, "the clock moved on without the killed ik_node's commands"
        line = next(x for x in driver.log().splitlines() if "lockstep stalled" in x)
        # The late node is named (a SIGKILLed participant stays in the graph until its DDS lease ends).
        assert "[ERROR]" in line and "/cbha/tube_lengths/setpoint" in line and "ik_node" in line, line
        with probe.lock:
            stalled = [s for s in probe.lockstep if s[0] == 2]  # DiagnosticStatus.ERROR
        assert stalled, probe.lockstep
        assert stalled[-1][2]["waiting_for"] == "/cbha/tube_lengths/setpoint"
        assert "lockstep stalled" in stalled[-1][1]

        ik = NodeProcess("ik_node", ros_domain, tmp_path, *SIM, tag="_restarted")
        assert probe.wait_clock(lambda t: t > held + 500_000_000, 30.0), driver.log()[-2000:]
        assert wait_log(driver, "lockstep resumed at t = ", 10.0), driver.log()
        assert driver.alive() and ik.alive()
    finally:
        probe.close()
        ik.stop()
        driver.stop()


def test_stray_clock_values_backwards_and_far_ahead_are_rejected_and_commands_do_not_jump(tmp_path,
                                                                                         ros_domain):
    from cbha_kinematics import config

    # The clock paced to 0.2 real time: /clock is best effort, depth 1, and at full speed the master's next
    # value (every few ms) overwrote a stray one before ik_node took it, so ik_node never saw it.
    paced = {"driver_node": ("-p", "sim.realtime_factor:=0.2")}
    nodes = {exe: NodeProcess(exe, ros_domain, tmp_path, *SIM, *paced.get(exe, ()))
             for exe in ("driver_node", "ik_node", "trajectory_node")}
    probe = ClockProbe(ros_domain)
    try:
        assert probe.wait_commands(30.0), nodes["driver_node"].log()
        assert _start_trajectory(probe), nodes["trajectory_node"].log()
        t0 = probe.now()
        assert probe.wait_clock(lambda t: t > t0 + 500_000_000, 30.0)
        for stray in (500_000_000, STRAY_AHEAD_NS, probe.now() - 200_000_000, 1000 * STRAY_AHEAD_NS):
            probe.publish_clock(stray)
            time.sleep(1.1)  # the rejection log line is throttled to one a second
        t1 = probe.now()
        assert probe.wait_clock(lambda t: t > t1 + 500_000_000, 30.0), "the clock did not go on"
        for name, proc in nodes.items():
            assert proc.alive(), f"{name} died:\n{proc.log()[-2000:]}"
        assert "stray /clock value" in nodes["driver_node"].log()
        # ik_node rejected what it saw (a follower may miss any one stray value: /clock is best effort,
        # depth 1, so the master's next value can overwrite it before it is taken; both kinds were each
        # missed once in CI runs, so at least one rejection is required, not both).
        log = nodes["ik_node"].log()
        assert "rejected: backwards by" in log or "rejected: ahead by" in log, log[-2000:]
        with probe.lock:
            commands = [c for c in probe.commands if c[0] > t0]
        stamps = np.array([s for s, _ in commands])
        odd = np.flatnonzero(np.diff(stamps) != 10_000_000)
        assert odd.size == 0, [(stamps[i] * 1e-9, np.diff(stamps)[i] * 1e-9) for i in odd]  # no time jump
        steps = np.max(np.abs(np.diff([v for _, v in commands], axis=0)), axis=1)
        max_rate = float(config.load_parameters("ik_node")["ik.max_tube_rate_m_s"])
        assert steps.max() <= max_rate * 0.01 * (1 + 1e-9), steps.max()  # at most one rate-limited step
    finally:
        probe.close()
        for proc in nodes.values():
            proc.stop()


def _start_trajectory(probe: ClockProbe, timeout_s: float = 30.0) -> bool:
    """/cbha/trajectory/start, retried while trajectory_node has no /clock yet."""
    from std_srvs.srv import Trigger

    client = probe.node.create_client(Trigger, "/cbha/trajectory/start")
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if client.wait_for_service(timeout_sec=1.0):
            future = client.call_async(Trigger.Request())
            end = time.monotonic() + 5.0
            while not future.done() and time.monotonic() < end:
                time.sleep(0.02)
            if future.done() and future.result().success:
                return True
        time.sleep(0.2)
    return False


def test_cbha_run_hold_under_sim_time_lets_the_clock_run(tmp_path, ros_domain):
    """--hold --sim-time: the clock, held while the nodes come up, runs once 'ready' is printed (a user
    commanding the arm by hand needs time to pass), paced by --realtime-factor."""
    cmd = ["cbha", "run", "--hold", "--sim-time", "--realtime-factor", "1", "--no-recorder",
           "--name", f"hold_{uuid.uuid4().hex[:6]}", "--log-dir", str(tmp_path / "logs")]
    proc = subprocess.Popen(cmd, cwd=REPO, env=child_env(ros_domain), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    probe = None
    try:
        read_until(proc, "ready", 120)
        probe = ClockProbe(ros_domain)
        deadline = time.monotonic() + 20.0
        while probe.clock_ns == 0 and time.monotonic() < deadline:
            time.sleep(0.1)
        first = probe.clock_ns
        time.sleep(3.0)
        advanced_s = (probe.clock_ns - first) * 1e-9
        assert first > 0 and 0.3 < advanced_s <= 3.5, (first, advanced_s)  # running, at most real time
    finally:
        if probe is not None:
            probe.close()
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=90)[0]
    assert proc.returncode == 0, out
