"""Node start-up time (issue 11, target <= 1 s from exec to ready): where it goes, per node.

"Ready" is the first moment another process can use the node, seen from this process over DDS
(discovery both ways included), with config/cbha.yaml, each start in a fresh domain of its own:

- driver_node: its first measured lengths received here;
- ik_node: its first IKStatus received here;
- fk_node: its first TipPose received here, answering the lengths this process publishes at 100 Hz;
- trajectory_node: its answer to a /cbha/trajectory/stop call received here (the service a user calls);
- recorder_node: its subscription matched to this process's measured-lengths publisher.

For each, the median over ``--repeat`` starts of: exec -> first log line (imports, rclpy init, most of the
constructor), exec -> ready, and the node process's own CPU time (user + system, /proc) when it was ready:
the figure that does not depend on how many other processes share the CPUs. Then the import time of the
node's module alone (a fresh interpreter, ``python -X importtime``) with its heaviest imports.

    python bench/bench_node_start.py [--repeat 5] [--top 5] [--nodes fk_node,ik_node]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "test"))
from helpers.domains import DomainLease  # noqa: E402
from helpers.ros_env import spawn, stop  # noqa: E402

NODES = ("driver_node", "fk_node", "ik_node", "trajectory_node", "recorder_node")
TICKS_PER_S = os.sysconf("SC_CLK_TCK")


def import_profile(module: str, top: int) -> tuple[float, list[tuple[float, str]]]:
    """(total import time [s], the ``top`` heaviest top-level-ish imports (cumulative [s], name))."""
    out = subprocess.run([sys.executable, "-X", "importtime", "-c", f"import {module}"], capture_output=True,
                         text=True, check=True).stderr
    rows = []
    for line in out.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        _, cumulative, name = line.split("|")
        try:
            rows.append((int(cumulative) * 1e-6, name.rstrip()))
        except ValueError:
            continue
    total = next(c for c, n in rows if n.strip() == module)
    shallow = [(c, n.strip()) for c, n in rows if len(n) - len(n.lstrip()) <= 3 and n.strip() != module]
    return total, sorted(shallow, reverse=True)[:top]


def process_cpu_s(pid: int) -> float:
    """utime + stime of a process so far [s] (/proc/<pid>/stat; clock-tick resolution)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS_PER_S


class Probe:
    """What this process does to see one node become ready: ``ready()`` true once it is; ``poke()`` is
    called every few milliseconds (publish a stimulus, call a service)."""

    def __init__(self, node: Any, exe: str) -> None:
        from rclpy.qos import QoSProfile
        from std_srvs.srv import Trigger

        from cbha_kinematics import names
        from cbha_kinematics.geometry import ManipulatorGeometry
        from cbha_msgs.msg import IKStatus, TipPose, TubeLengths

        self.node, self.exe = node, exe
        self.got: list[float] = []
        self._poke: Callable[[], None] = lambda: None
        self._ready: Callable[[], bool] = lambda: bool(self.got)
        qos = QoSProfile(depth=10)

        def first(_msg: Any) -> None:
            if not self.got:
                self.got.append(time.monotonic())

        if exe == "driver_node":
            node.create_subscription(TubeLengths, names.LENGTH_MEASURED, first, qos)
        elif exe == "ik_node":
            node.create_subscription(IKStatus, names.IK_STATUS, first, qos)
        elif exe == "fk_node":
            node.create_subscription(TipPose, names.TIP_POSE, first, qos)
            lengths = [float(v) for v in ManipulatorGeometry.default().home_lengths()]
            pub = node.create_publisher(TubeLengths, names.LENGTH_MEASURED, qos)
            msg = TubeLengths(lengths=lengths)
            msg.header.frame_id = names.BASE_FRAME
            next_s = [0.0]

            def publish_lengths() -> None:
                if time.monotonic() >= next_s[0]:
                    next_s[0] = time.monotonic() + 0.01
                    msg.header.stamp = node.get_clock().now().to_msg()
                    pub.publish(msg)

            self._poke = publish_lengths
        elif exe == "trajectory_node":
            client = node.create_client(Trigger, names.TRAJECTORY_STOP)
            pending: list[Any] = []

            def call_stop() -> None:
                if not pending and client.service_is_ready():
                    future = client.call_async(Trigger.Request())
                    future.add_done_callback(first)
                    pending.append(future)

            self._poke = call_stop
        elif exe == "recorder_node":
            pub = node.create_publisher(TubeLengths, names.LENGTH_MEASURED, qos)

            def matched() -> bool:
                if not self.got and pub.get_subscription_count() > 0:
                    self.got.append(time.monotonic())
                return bool(self.got)

            self._ready = matched
        else:
            raise ValueError(f"no readiness probe for {exe}")

    def poke(self) -> None:
        self._poke()

    def ready(self) -> bool:
        return self._ready()


def start_once(exe: str, domain: int, tmp: Path) -> tuple[float, float, float]:
    """(exec -> first log line [s], exec -> ready [s], the node's CPU time when ready [s]).

    ``domain``: a fresh one per start, so no endpoint of an earlier start can be taken for this one's.
    """
    import rclpy

    from cbha_kinematics.cli.process_group import find_executable

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("start_probe", context=context)
    probe = Probe(node, exe)
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    log = tmp / f"{exe}.log"
    cmd = [find_executable(exe), "--ros-args", "--params-file", str(REPO / "config/cbha.yaml")]
    if exe == "recorder_node":
        cmd += ["-p", f"bag_path:={tmp / 'start_bag'}"]
    t0 = time.monotonic()
    proc = spawn(cmd, domain, log)
    first_log = ready_at = cpu = float("nan")
    try:
        while time.monotonic() - t0 < 60 and proc.poll() is None:
            executor.spin_once(timeout_sec=0.002)
            if first_log != first_log and log.stat().st_size > 0:
                first_log = time.monotonic()
            if probe.ready():
                cpu = process_cpu_s(proc.pid)
                ready_at = probe.got[0]
                break
            probe.poke()
    finally:
        stop(proc)
        rclpy.try_shutdown(context=context)
        shutil.rmtree(tmp / "start_bag", ignore_errors=True)
    if ready_at != ready_at:
        print(f"  {exe}: not ready within 60 s (exit {proc.returncode}); its log:\n{log.read_text()[-2000:]}")
    return first_log - t0, ready_at - t0, cpu


def median(values: list[float]) -> float:
    """Median of the finite values (NaN: none, e.g. a node that logs nothing before it is ready)."""
    finite = [v for v in values if v == v]
    return statistics.median(finite) if finite else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--top", type=int, default=5)
    parser.add_argument("--nodes", default=",".join(NODES), help="comma-separated node executables")
    args = parser.parse_args(argv)
    lease = DomainLease()
    load_before = os.getloadavg()[0]
    print(f"node start-up (median of {args.repeat}; load average {load_before:.2f} on {os.cpu_count()} "
          f"CPUs; target <= 1 s from exec to ready)")
    print(f"{'node':<16} {'first log':>10} {'ready':>8} {'CPU@ready':>10} {'import alone':>13}  "
          "heaviest imports")
    with tempfile.TemporaryDirectory() as tmp:
        for exe in args.nodes.split(","):
            runs = [start_once(exe, lease.take(), Path(tmp)) for _ in range(args.repeat)]
            first_log, ready, cpu = (median([r[i] for r in runs]) for i in range(3))
            total, heavy = import_profile(f"cbha_kinematics.nodes.{exe}", args.top)
            print(f"{exe:<16} {first_log:>9.2f}s {ready:>7.2f}s {cpu:>9.2f}s {total:>12.2f}s  "
                  + ", ".join(f"{n} {c:.2f}s" for c, n in heavy), flush=True)
    print(f"load average at the end {os.getloadavg()[0]:.2f}")
    lease.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
