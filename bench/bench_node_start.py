"""Node start-up time (target <= 1 s): where it goes, per node.

For every node executable (config/cbha.yaml, a domain of its own): the wall time from exec to the node's
first log line (imports + rclpy init + the node's constructor) and to its first output seen over DDS by
this process (discovery included), each the median of ``--repeat`` starts; then the import time of the
node's module alone (a fresh interpreter, ``python -X importtime``) with its heaviest imports.

    python bench/bench_node_start.py [--repeat 3] [--top 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "test"))
from helpers.domains import DomainLease  # noqa: E402
from helpers.ros_env import spawn, stop  # noqa: E402

# node -> (topic it publishes first, its type) for the "seen over DDS" time
FIRST_OUTPUT = {
    "driver_node": ("/cbha/tube_lengths/measured", "cbha_msgs.msg:TubeLengths"),
    "fk_node": ("/diagnostics", "diagnostic_msgs.msg:DiagnosticArray"),
    "ik_node": ("/cbha/ik/status", "cbha_msgs.msg:IKStatus"),
    "trajectory_node": ("/diagnostics", "diagnostic_msgs.msg:DiagnosticArray"),
}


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


def start_once(exe: str, domain: int, tmp: Path) -> tuple[float, float]:
    """(exec -> first log line, exec -> first output received here) [s]."""
    import importlib

    import rclpy
    from rclpy.qos import QoSProfile

    from cbha_kinematics.cli.process_group import find_executable

    topic, type_path = FIRST_OUTPUT[exe]
    module, cls = type_path.split(":")
    msg_type = getattr(importlib.import_module(module), cls)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("start_probe", context=context)
    got: list[float] = []
    node.create_subscription(msg_type, topic, lambda _m: got.append(time.monotonic()) if not got else None,
                             QoSProfile(depth=10))
    executor = rclpy.executors.SingleThreadedExecutor(context=context)
    executor.add_node(node)
    log = tmp / f"{exe}.log"
    t0 = time.monotonic()
    cmd = [find_executable(exe), "--ros-args", "--params-file", str(REPO / "config/cbha.yaml")]
    proc = spawn(cmd, domain, log)
    first_log = None
    try:
        while time.monotonic() - t0 < 60 and not got:
            executor.spin_once(timeout_sec=0.005)
            if first_log is None and log.exists() and log.stat().st_size > 0:
                first_log = time.monotonic()
    finally:
        stop(proc)
        rclpy.try_shutdown(context=context)
    return (first_log or float("nan")) - t0, (got[0] if got else float("nan")) - t0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--top", type=int, default=5)
    args = parser.parse_args(argv)
    lease = DomainLease()
    domain = lease.take()
    print(f"node start-up (median of {args.repeat}; load average {os.getloadavg()[0]:.2f} on "
          f"{os.cpu_count()} CPUs; target <= 1 s to the first output)")
    print(f"{'node':<16} {'first log':>10} {'first output':>13} {'import alone':>13}  heaviest imports")
    with tempfile.TemporaryDirectory() as tmp:
        for exe in FIRST_OUTPUT:
            runs = [start_once(exe, domain, Path(tmp)) for _ in range(args.repeat)]
            first_log = statistics.median(r[0] for r in runs)
            first_out = statistics.median(r[1] for r in runs)
            total, heavy = import_profile(f"cbha_kinematics.nodes.{exe}", args.top)
            print(f"{exe:<16} {first_log:>9.2f}s {first_out:>12.2f}s {total:>12.2f}s  "
                  + ", ".join(f"{n} {c:.2f}s" for c, n in heavy))
    lease.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
