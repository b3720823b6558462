"""Bench: ik_node at 500 Hz (default) for --duration s in the closed loop with driver_node: period jitter.

    python bench/bench_ik_node.py [--duration 60] [--rate 500] [--domain 38] [--realtime-priority 50]

Starts driver_node and ik_node (installed executables, config/cbha.yaml, -p ik.rate_hz:=RATE) as separate
processes; this process publishes the paper's eq. 10 circle as setpoints at 100 Hz and records every
IKStatus. Jitter = |period - 1/RATE|, from the status's ``cycle_period`` (the node's own timer period)
and from the arrival times here (adds DDS delivery). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def spawn(exe: str, args: list[str], log: Path, env: dict[str, str]) -> subprocess.Popen:
    from cbha_kinematics.cli.process_group import find_executable

    argv = [find_executable(exe), "--ros-args", "--params-file", str(REPO / "config/cbha.yaml"), *args]
    return subprocess.Popen(argv, stdout=open(log, "wb"), stderr=subprocess.STDOUT, env=env)


def stats(label: str, periods: np.ndarray, nominal: float) -> None:
    jitter = np.abs(periods - nominal) * 1e3
    late = int(np.sum(periods > 1.5 * nominal))
    print(f"  {label:<34} n={periods.size:6d}  mean period {periods.mean() * 1e3:.4f} ms  "
          f"jitter p50 {np.percentile(jitter, 50):.3f}  p99 {np.percentile(jitter, 99):.3f}  "
          f"max {jitter.max():.3f} ms  periods > 1.5x nominal: {late}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0, help="measured time [s] (default 60)")
    parser.add_argument("--rate", type=float, default=500.0, help="ik.rate_hz [Hz] (default 500)")
    parser.add_argument("--domain", type=int, default=38, help="ROS_DOMAIN_ID (default 38)")
    parser.add_argument("--realtime-priority", type=int, default=50,
                        help="ik_node realtime_priority parameter (SCHED_FIFO, default 50; 0 = normal "
                             "scheduling)")
    args = parser.parse_args(argv)

    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    env = dict(os.environ, PYTHONUNBUFFERED="1", ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    logs = Path(tempfile.mkdtemp(prefix="bench_ik_node_"))
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from cbha_kinematics import names
    from cbha_kinematics.nodes.common import STREAM_QOS
    from cbha_msgs.msg import IKStatus, TrajectorySetpoint

    ik_args = ["-p", f"ik_node:ik.rate_hz:={float(args.rate)}",
               "-p", f"ik_node:realtime_priority:={args.realtime_priority}"]
    procs = [spawn("driver_node", [], logs / "driver_node.log", env),
             spawn("ik_node", ik_args, logs / "ik_node.log", env)]
    rclpy.init()
    node = rclpy.create_node("bench_ik_node")
    rows: list[tuple[float, float, float, int, float]] = []
    recording = [False]

    def on_status(msg: IKStatus) -> None:
        if recording[0]:
            stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            rows.append((time.perf_counter(), msg.cycle_period, msg.compute_time, msg.code, stamp))

    # A deep queue: this (normal-priority) process may be descheduled; statuses wait instead of dropping.
    deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    node.create_subscription(IKStatus, names.IK_STATUS, on_status, deep)
    pub = node.create_publisher(TrajectorySetpoint, names.SETPOINT, STREAM_QOS)
    R, w, cx, cy, cz = 0.09, 2 * math.pi / 12.0, 0.0, -0.005, 0.18
    t_start = time.time() + 3.0
    msg = TrajectorySetpoint()

    def publish() -> None:
        t = max(0.0, time.time() - t_start)
        moving = time.time() >= t_start
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        msg.position.x, msg.position.y = cx + R * math.cos(w * t), cy + R * math.sin(w * t)
        msg.position.z = cz
        msg.velocity.x = -R * w * math.sin(w * t) if moving else 0.0
        msg.velocity.y = R * w * math.cos(w * t) if moving else 0.0
        pub.publish(msg)

    node.create_timer(0.01, publish)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 30
        while not rows and time.monotonic() < deadline:
            recording[0] = True
            executor.spin_once(timeout_sec=0.1)
        if not rows:
            print(f"ik_node published no status within 30 s; logs in {logs}", file=sys.stderr)
            return 1
        rows.clear()
        warm_end = time.monotonic() + 3.0
        while time.monotonic() < warm_end:
            executor.spin_once(timeout_sec=0.1)
        rows.clear()
        end = time.monotonic() + args.duration
        print(f"ik_node at {args.rate:g} Hz (realtime_priority {args.realtime_priority}) with driver_node "
              f"(feedback 200 Hz) and the eq. 10 circle, {args.duration:g} s, {os.cpu_count()} CPUs, "
              f"logs {logs}", flush=True)
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        recording[0] = False
    finally:
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        node.destroy_node()
        rclpy.try_shutdown()
    data = np.array(rows)
    nominal = 1.0 / args.rate
    expected = args.duration * args.rate
    span = data[-1, 4] - data[0, 4]
    rate = 1.0 / data[:, 1].mean()
    print(f"  ik_node sustained {rate:.1f} Hz (1 / mean cycle_period; nominal {args.rate:g})"
          f" over {span:.2f} s of status stamps; statuses received here {len(data)} of {expected:.0f} "
          f"({100.0 * len(data) / expected:.2f} %)")
    stamps = np.diff(data[:, 4])
    stats("node cycle stamps (header)", stamps[stamps > 0], nominal)
    stats("node timer period (cycle_period)", data[:, 1], nominal)
    stats("arrival period here (+ DDS)", np.diff(data[:, 0]), nominal)
    comp = data[:, 2] * 1e3
    print(f"  compute time per cycle: mean {comp.mean():.3f} ms  p99 {np.percentile(comp, 99):.3f} ms  "
          f"max {comp.max():.3f} ms")
    codes, counts = np.unique(data[:, 3].astype(int), return_counts=True)
    from cbha_kinematics.status import IKStatusCode

    names = [f"{IKStatusCode(c).name} {n}" for c, n in zip(codes, counts, strict=True)]
    print("  status codes: " + ", ".join(names))
    print(f"  exit codes: {[p.returncode for p in procs]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
