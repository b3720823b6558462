"""fk_node latency: measurement stamp -> TipPose received, over real Fast DDS (two OS processes).

Starts the installed fk_node as its own process (``--ros-args --params-file config/cbha.yaml``), publishes
measured TubeLengths (a slow sweep inside the tube limits) at 200 Hz and 1 kHz with header.stamp = the
system time at publish, and records receive time - header.stamp of every TipPose (both clocks are the
same system clock). Prints median / p90 / p99 / max latency, loss, and fk_node's own compute time
(from its /diagnostics). Target: median <= 1 ms.

fk_node's CPU per message is printed in total and by thread kind (the executor thread named after the
node, Fast DDS's dds.shm receive thread, ...).

Run twice by default: normal scheduling, and with ``realtime_priority`` 40 (config/cbha.yaml's value:
SCHED_FIFO for fk_node's threads, and for this process's), which keeps the latency low on a machine
loaded by other work.

    python bench/bench_fk_latency.py [--seconds 5] [--rates 200 1000] [--priorities 0 40] [--domain 99]
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
TARGET_MEDIAN_S = 1e-3


def fk_executable() -> str:
    """The installed fk_node (where `ros2 run cbha_kinematics fk_node` looks), else PATH."""
    candidate = REPO / "install/cbha_kinematics/lib/cbha_kinematics/fk_node"
    if candidate.is_file():
        return str(candidate)
    found = shutil.which("fk_node")
    if not found:
        raise SystemExit("fk_node not found: run `bash scripts/setup.sh` and `source env.sh`")
    return found


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process [s] (Linux /proc), NaN elsewhere."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


def thread_cpu_seconds(pid: int) -> dict[str, float]:
    """Thread kind (comm without its number: ``dds.shm``, ``fk_node``, ...) -> CPU seconds of its threads."""
    result: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            comm = (task / "comm").read_text().strip().rstrip("0123456789.")
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        result[comm] = result.get(comm, 0.0) + (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return result


def run(rates: list[float], seconds: float, domain: int, priority: int) -> int:
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    from cbha_kinematics import names
    from cbha_kinematics.geometry import ManipulatorGeometry
    from cbha_kinematics.nodes.common import (
        DIAGNOSTICS_QOS,
        STREAM_QOS,
        make_fast_executor,
        set_realtime_priority,
        stamp_to_nanoseconds,
    )
    from cbha_msgs.msg import TipPose, TubeLengths

    log = tempfile.NamedTemporaryFile(prefix="bench_fk_", suffix=".log", delete=False)  # noqa: SIM115
    fk = subprocess.Popen(
        [fk_executable(), "--ros-args", "--params-file", str(REPO / "config/cbha.yaml"),
         "-p", f"fk_node:realtime_priority:={priority}"],  # node-scoped: beats the file's fk_node section
        stdout=log, stderr=subprocess.STDOUT, env=dict(os.environ),
    )
    rclpy.init()
    node = rclpy.create_node("bench_fk_latency")
    executor = make_fast_executor()
    executor.add_node(node)
    scheduling = set_realtime_priority(priority)  # the measuring side too (after its DDS threads exist)
    latencies: list[int] = []
    phase_start_ns = [0]
    diag: dict[str, str] = {}

    def on_pose(msg: TipPose) -> None:
        stamp = stamp_to_nanoseconds(msg.header.stamp)
        if stamp >= phase_start_ns[0]:  # ignore answers to the warm-up of an earlier phase
            latencies.append(time.time_ns() - stamp)

    def on_diag(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith("fk_node"):
                diag.update({kv.key: kv.value for kv in status.values})

    node.create_subscription(TipPose, names.TIP_POSE, on_pose, STREAM_QOS)
    node.create_subscription(DiagnosticArray, names.DIAGNOSTICS, on_diag, DIAGNOSTICS_QOS)
    pub = node.create_publisher(TubeLengths, names.LENGTH_MEASURED, STREAM_QOS)
    geometry = ManipulatorGeometry.default()
    lo, hi = geometry.lower, geometry.upper
    phase = np.arange(geometry.tube_count) * 2.0 * math.pi / geometry.tube_count
    msg = TubeLengths()
    msg.header.frame_id = names.BASE_FRAME

    def publish(t: float) -> None:
        msg.lengths = (lo + (hi - lo) * (0.5 + 0.45 * np.sin(2.0 * math.pi * 0.5 * t + phase))).tolist()
        now = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
        pub.publish(msg)

    code = 1
    try:
        # Discovery and warm-up: wait until fk_node answers a measurement.
        deadline = time.monotonic() + 30.0
        while not latencies and time.monotonic() < deadline:
            if fk.poll() is not None:
                raise SystemExit(f"fk_node exited ({fk.returncode}); log: {log.name}")
            publish(0.0)
            executor.spin_once(timeout_sec=0.1)
        if not latencies:
            raise SystemExit(f"fk_node never answered; log: {log.name}")
        for _ in range(200):  # warm-up at 1 kHz, not measured
            publish(0.0)
            executor.spin_once(timeout_sec=0.001)
        print(f"fk_node latency (stamp of TubeLengths -> TipPose received), {seconds:g} s per rate, "
              f"Fast DDS loopback, two processes; realtime_priority {priority}: {scheduling}")
        print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs (other processes add latency)")
        print(f"{'rate':>8} {'sent':>6} {'recv':>6} {'median':>9} {'p90':>9} {'p99':>9} {'max':>9} "
              f"{'fk CPU/msg':>11}")
        results = []
        for rate in rates:
            latencies.clear()
            phase_start_ns[0] = time.time_ns()
            count = int(rate * seconds)
            period = 1.0 / rate
            cpu_before = cpu_seconds(fk.pid)
            threads_before = thread_cpu_seconds(fk.pid)
            start = time.monotonic()
            for i in range(count):
                target = start + i * period
                while (wait := target - time.monotonic()) > 0:
                    executor.spin_once(timeout_sec=wait)
                publish(i * period)
            drain = time.monotonic() + 1.0
            while len(latencies) < count and time.monotonic() < drain:
                executor.spin_once(timeout_sec=0.05)
            cpu_per_msg_ms = (cpu_seconds(fk.pid) - cpu_before) / count * 1e3
            per_thread = {k: (v - threads_before.get(k, 0.0)) / count * 1e3
                          for k, v in thread_cpu_seconds(fk.pid).items()}
            ms = np.asarray(latencies, dtype=float) * 1e-6
            med, p90, p99, worst = np.percentile(ms, [50, 90, 99, 100]) if ms.size else [math.nan] * 4
            results.append(med)
            print(f"{rate:>6g}Hz {count:>6} {ms.size:>6} {med:>7.3f}ms {p90:>7.3f}ms {p99:>7.3f}ms "
                  f"{worst:>7.3f}ms {cpu_per_msg_ms:>9.3f}ms")
            print("         fk CPU/msg by thread: " + ", ".join(
                f"{k} {v:.3f} ms" for k, v in sorted(per_thread.items(), key=lambda kv: -kv[1]) if v > 0))
        wait = time.monotonic() + 2.5
        while "compute_time_mean_s" not in diag and time.monotonic() < wait:
            executor.spin_once(timeout_sec=0.1)
        if diag:
            print(f"fk_node compute per input (its /diagnostics): mean "
                  f"{float(diag['compute_time_mean_s']) * 1e3:.3f} ms, max "
                  f"{float(diag['compute_time_max_s']) * 1e3:.3f} ms; received {diag.get('received')}, "
                  f"published {diag.get('published')}, rejected {diag.get('rejected')}")
        ok = all(m <= TARGET_MEDIAN_S * 1e3 for m in results)
        print(f"target median <= {TARGET_MEDIAN_S * 1e3:g} ms: {'met' if ok else 'NOT met'}")
        code = 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        fk.send_signal(2)
        try:
            fk.wait(10)
        except subprocess.TimeoutExpired:
            fk.kill()
            fk.wait(5)
        log.close()
        if code == 0:
            os.unlink(log.name)
        else:
            print(f"fk_node log kept: {log.name}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="duration per rate [s]")
    parser.add_argument("--rates", type=float, nargs="+", default=[200.0, 1000.0], help="publish rates [Hz]")
    parser.add_argument("--domain", type=int, default=99, help="ROS_DOMAIN_ID (fk's range is 80..99)")
    parser.add_argument("--priorities", type=int, nargs="+", default=[0, 40],
                        help="realtime_priority of each run (0 = normal scheduling)")
    parser.add_argument("--priority", type=int, default=None, help=argparse.SUPPRESS)  # one run, in a child
    args = parser.parse_args(argv)
    if args.priority is not None:
        return run(args.rates, args.seconds, args.domain, args.priority)
    code = 0
    for priority in args.priorities:  # each in its own process: a SCHED_FIFO process stays SCHED_FIFO
        cmd = [sys.executable, __file__, "--seconds", str(args.seconds), "--domain", str(args.domain),
               "--priority", str(priority), "--rates", *(str(r) for r in args.rates)]
        code |= subprocess.call(cmd)
        print(flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
