"""Soak: the whole suite for ``--minutes`` (30 by default, as `make bench` runs it) of looping trajectories.

Starts ``cbha run --hold`` (all five nodes, recording on, config/cbha.yaml) with
``trajectory_node:loop=true``, starts the eq. 10 circle, which then repeats for the whole soak, and prints:

- RSS growth per node process (VmRSS from /proc, end minus the value after the warm-up; target <= 5 MB);
- recorded = published: every message this process received on the stamped topics (a raw subscription per
  topic, reliable, deep queue) inside the window, matched by (topic, header stamp) against the bag the
  recorder wrote (read raw with the mcap library): missing and extra per topic (target: none missing);
- IK statuses (``/cbha/ik/status``) and driver codes (``/diagnostics``) seen in the window, with the ones
  outside the expected tracking set called out (target: none);
- node processes that exited or restarted during the soak (target: none).

    python bench/bench_soak.py [--minutes 30] [--warmup-s 60] [--keep] [--wall-clock]

On simulated time by default (``cbha run --hold --sim-time --realtime-factor 1``: the lockstep paced to the
wall clock, so a loaded machine slows the soak's simulated time down instead of starving a node into
NO_FEEDBACK or STALE_SETPOINT); ``--wall-clock`` runs it on the wall clock. The minutes are wall minutes;
the simulated time the window covered is printed. The domain id is a machine-wide unique one (the tests'
lock-file allocator), so a soak never crosses another run on this machine.
"""

from __future__ import annotations

import argparse
import collections
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bench_suite_cpu import NODES, node_pids

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "test"))
from helpers.domains import DomainLease  # noqa: E402

TARGET_RSS_GROWTH_MB = 5.0
EXPECTED_IK = {"OK", "RATE_LIMITED", "TUBE_LIMIT", "NEAR_SINGULARITY"}
EXPECTED_DRIVER = {"OK"}


def rss_mb(pid: int) -> float:
    """VmRSS of a process [MB] (nan once it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def header_stamp(cdr: bytes) -> tuple[int, int]:
    """(sec, nanosec) of a message that starts with std_msgs/Header: right after the 4-byte CDR header."""
    return struct.unpack_from("<iI", cdr, 4)


class Listener:
    """Raw subscriptions to every stamped topic: (topic, stamp) of each message received, plus statuses."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from cbha_kinematics import names
        from cbha_kinematics.nodes.recorder_node import message_class
        from cbha_msgs.msg import IKStatus

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("cbha_soak", context=self.context)
        self.lock = threading.Lock()
        self.received: collections.Counter[tuple[str, int, int]] = collections.Counter()
        self.ik_codes: collections.Counter[str] = collections.Counter()
        self.driver_codes: collections.Counter[str] = collections.Counter()
        self.counting = False
        self.clock_ns = 0  # newest /clock (simulated time), 0 on the wall clock
        from rosgraph_msgs.msg import Clock

        self.node.create_subscription(Clock, "/clock", self._on_clock, 10)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.topics = [t for t in names.TOPIC_TYPES if t != names.BACKBONE_MARKERS  # no header
                       and t not in names.OPTIONAL_TOPICS]
        for topic in self.topics:
            self.node.create_subscription(message_class(names.TOPIC_TYPES[topic]), topic,
                                          lambda raw, t=topic: self._on_raw(t, raw), qos, raw=True)
        from cbha_kinematics.status import IKStatusCode

        self.node.create_subscription(IKStatus, names.IK_STATUS, lambda m: self._count(
            self.ik_codes, IKStatusCode(m.code).name), qos)
        self.node.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self._on_diagnostics, qos)
        from std_srvs.srv import Trigger

        self.start_client = self.node.create_client(Trigger, names.TRAJECTORY_START)
        self.trigger = Trigger
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # context shut down under us
            pass

    def _on_clock(self, msg) -> None:
        self.clock_ns = max(self.clock_ns, msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def _on_raw(self, topic: str, raw: bytes) -> None:
        if self.counting:
            with self.lock:
                self.received[(topic, *header_stamp(raw))] += 1

    def _count(self, counter: collections.Counter[str], key: str) -> None:
        if self.counting:
            with self.lock:
                counter[key] += 1

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name == "driver_node: pneumatics":
                code = next((kv.value for kv in status.values if kv.key == "code_name"), "?")
                self._count(self.driver_codes, code)

    def start_trajectory(self, timeout_s: float = 30.0) -> str:
        """Call the start service, again while it is refused (under sim time: until /clock reaches it)."""
        if not self.start_client.wait_for_service(timeout_sec=timeout_s):
            raise SystemExit("no trajectory start service")
        deadline = time.monotonic() + timeout_s
        while True:
            future = self.start_client.call_async(self.trigger.Request())
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.05)
            if future.done() and future.result().success:
                return future.result().message
            if time.monotonic() >= deadline:
                raise SystemExit("trajectory start refused: "
                                 f"{future.result() if future.done() else 'no answer'}")
            time.sleep(0.5)

    def close(self) -> None:
        self.rclpy.try_shutdown(context=self.context)
        self.thread.join(5.0)


def recorded(bag_dir: Path, topics: list[str]) -> collections.Counter[tuple[str, int, int]]:
    """(topic, stamp) of every message of ``topics`` in the bag (raw records, the mcap library)."""
    from mcap.reader import make_reader

    out: collections.Counter[tuple[str, int, int]] = collections.Counter()
    wanted = set(topics)
    for path in sorted(bag_dir.glob("*.mcap")):
        with open(path, "rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages():
                if channel.topic in wanted:
                    out[(channel.topic, *header_stamp(message.data))] += 1
    return out


def missing_runs(stamps: list[tuple[str, int, int]], missing: collections.Counter[tuple[str, int, int]],
                 first_ns: int) -> str:
    """Where the missing messages of one topic are, among the ones received in stamp order: how many runs
    of consecutive missing messages, the longest, and the stamps [s after the window's first] of the three
    longest (a queue overflowing loses runs; scattered single losses, or losses only at the window's
    edges, point elsewhere)."""
    runs: list[tuple[int, int]] = []  # (length, stamp of the run's first message)
    length = 0
    start = 0
    for key in [*stamps, ("", 2**62, 0)]:
        if key in missing:
            if length == 0:
                start = key[1] * 1_000_000_000 + key[2]
            length += 1
        elif length:
            runs.append((length, start))
            length = 0
    longest = sorted(runs, reverse=True)[:3]
    return (f"{len(runs)} runs, longest {longest[0][0]}; at "
            + ", ".join(f"{(t - first_ns) * 1e-9:.1f} s ({n})" for n, t in longest))


def soak(minutes: float, warmup_s: float, keep: bool, wall_clock: bool = False) -> int:
    cbha = shutil.which("cbha")
    if cbha is None:
        raise SystemExit("cbha not on PATH: `bash scripts/setup.sh && source ./env.sh`")
    work = Path(tempfile.mkdtemp(prefix="bench_soak_"))
    lease = DomainLease()
    domain = lease.take()
    name = "soak"
    argv = [cbha, "run", "--hold", "--name", name, "--domain-id", str(domain),
            "--bags-dir", str(work / "bags"), "--log-dir", str(work / "log"),
            "--set", "trajectory_node:loop=true",
            "--separate"]  # one process per node: the RSS target is per node
    if not wall_clock:
        argv += ["--sim-time", "--realtime-factor", "1"]
    run = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO,
                           start_new_session=True)
    output: list[str] = []
    ready = threading.Event()

    def read_output() -> None:
        assert run.stdout is not None
        for line in run.stdout:
            output.append(line)
            if line.strip() == "ready":
                ready.set()

    threading.Thread(target=read_output, daemon=True).start()
    listener: Listener | None = None
    code = 1
    try:
        if not ready.wait(120.0):
            raise SystemExit("cbha run --hold never became ready:\n" + "".join(output))
        listener = Listener(domain)
        print(f"soak: {minutes:g} min of the looping eq. 10 circle, ROS_DOMAIN_ID={domain}; "
              f"{listener.start_trajectory()}", flush=True)
        pids = node_pids(run.pid)
        missing = [n for n in NODES if n not in pids]
        if missing:
            raise SystemExit(f"node processes not found: {missing}")
        time.sleep(warmup_s)
        rss_start = {n: rss_mb(p) for n, p in pids.items()}
        listener.counting = True
        t_start, clock_start = time.monotonic(), listener.clock_ns
        end = t_start + minutes * 60.0 - warmup_s
        samples = []
        while time.monotonic() < end:
            time.sleep(min(30.0, max(0.0, end - time.monotonic())))
            samples.append({n: rss_mb(p) for n, p in pids.items()})
            elapsed = time.monotonic() - t_start
            print(f"  t = {elapsed / 60:5.1f} min  RSS [MB] " +
                  ", ".join(f"{n} {samples[-1][n]:.1f}" for n in NODES), flush=True)
        listener.counting = False
        time.sleep(1.0)  # the last messages reach the recorder
        window_s = time.monotonic() - t_start
        simulated = (f"{(listener.clock_ns - clock_start) * 1e-9 / 60:.1f} min simulated time"
                     if not wall_clock else "wall clock")
        restarted = {n for n, p in node_pids(run.pid).items() if pids.get(n) != p} | {
            n for n in NODES if n not in node_pids(run.pid)}
        run.send_signal(signal.SIGINT)
        run.wait(120.0)
        received = listener.received
        bag = recorded(work / "bags" / name, listener.topics)

        load = os.getloadavg()
        print(f"soak window {window_s / 60:.1f} min ({simulated}) after {warmup_s:g} s warm-up; "
              f"load average {load[0]:.2f} "
              f"on {os.cpu_count()} CPUs; cbha run exit {run.returncode}")
        print(f"{'node':<16} {'RSS start':>10} {'RSS end':>9} {'growth':>8}")
        worst = 0.0
        for n in NODES:
            growth = samples[-1][n] - rss_start[n]
            worst = max(worst, growth)
            print(f"{n:<16} {rss_start[n]:>9.1f}M {samples[-1][n]:>8.1f}M {growth:>+7.2f}M")
        print(f"largest RSS growth {worst:+.2f} MB (target <= {TARGET_RSS_GROWTH_MB:g} MB: "
              f"{'met' if worst <= TARGET_RSS_GROWTH_MB else 'NOT met'})")
        print("recorded = published (messages this process received in the window, by topic and stamp):")
        lost_total = 0
        first_ns = min((sec * 1_000_000_000 + ns for _, sec, ns in received), default=0)
        for topic in listener.topics:
            seen = collections.Counter({k: v for k, v in received.items() if k[0] == topic})
            missing = seen - bag
            lost = sum(missing.values())
            lost_total += lost
            print(f"  {topic:<34} received {sum(seen.values()):>8}, missing from the bag {lost}"
                  + (f": {missing_runs(sorted(seen), missing, first_ns)}" if lost else ""))
        print(f"  {'all':<34} missing {lost_total} (target 0: {'met' if lost_total == 0 else 'NOT met'})")
        unexpected_ik = {k: v for k, v in listener.ik_codes.items() if k not in EXPECTED_IK}
        unexpected_driver = {k: v for k, v in listener.driver_codes.items() if k not in EXPECTED_DRIVER}
        print(f"IK statuses {dict(listener.ik_codes)}; unexpected {unexpected_ik or 'none'}")
        print(f"driver codes (1 Hz diagnostics) {dict(listener.driver_codes)}; unexpected "
              f"{unexpected_driver or 'none'}")
        print(f"node processes restarted or gone during the soak: {sorted(restarted) or 'none'}")
        code = 0 if run.returncode == 0 else 1
    finally:
        if listener is not None:
            listener.close()
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGINT)
            try:
                run.wait(60.0)
            except subprocess.TimeoutExpired:
                os.killpg(run.pid, signal.SIGKILL)
        lease.release()
        if keep or code:
            print(f"bag and node logs kept in {work}")
            if code:
                print("".join(output[-40:]))
        else:
            shutil.rmtree(work, ignore_errors=True)
    return code


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=30.0, help="soak length [min] (default 30)")
    parser.add_argument("--warmup-s", type=float, default=60.0,
                        help="time after the start before RSS is taken as the baseline [s] (default 60)")
    parser.add_argument("--keep", action="store_true", help="keep the bag and the node logs")
    parser.add_argument("--wall-clock", action="store_true",
                        help="run the suite on the wall clock (default: simulated time paced at factor 1)")
    args = parser.parse_args(argv)
    if args.minutes * 60.0 <= args.warmup_s:
        parser.error("--minutes must be longer than the warm-up")
    return soak(args.minutes, args.warmup_s, args.keep, args.wall_clock)


if __name__ == "__main__":
    sys.exit(main())
