"""Simulated time in lockstep (docs/simtime.md): figures printed, nothing asserted.

1. The same circle run (3 s approach + 12 s circle + 1 s settle, recorder on) on the wall clock and under
   --sim-time: wall time of each `cbha run` process, their ratio (target <= 0.6) and the real-time factor.
2. Lockstep cost per tick: wall time per 5 ms tick of the sim-time run, next to the plant's own step time
   (PneumaticDriver.advance(5 ms), timed here).
3. Stall detection time: driver_node + ik_node under sim time (sim.stall_timeout_s 0.5), ik_node killed;
   time from the SIGKILL to the driver's "lockstep stalled" log line.

    python bench/bench_simtime.py [--separate]   (BENCH=simtime make bench)

Both runs use `cbha run`'s default process model (the control nodes composed in suite_node), or with
--separate one process per node.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "test"))


def timed_run(tmp: Path, tag: str, *extra: str) -> tuple[float, dict]:
    """Wall time of one `cbha run` process and its JSON summary."""
    out = tmp / f"{tag}.json"
    cmd = ["cbha", "run", "--name", f"bench_{tag}_{os.getpid()}", "--bags-dir", str(tmp / "bags"),
           "--log-dir", str(tmp / "logs"), "--json", str(out), "--validate", *extra]
    start = time.monotonic()
    proc = subprocess.run(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wall = time.monotonic() - start
    if proc.returncode != 0:
        print(proc.stdout[-3000:])
    return wall, json.loads(out.read_text())


def plant_step_s(steps: int = 2000) -> float:
    """Wall time of one 5 ms plant step (PneumaticDriver.advance), averaged."""
    import numpy as np

    from cbha_kinematics.geometry import ManipulatorGeometry
    from cbha_kinematics.pneumatics import Faults, PneumaticDriver, PneumaticsConfig, with_limits

    g = ManipulatorGeometry.default()
    config = with_limits(PneumaticsConfig(), g.tube_count, float(np.min(g.lower)), float(np.max(g.upper)))
    driver = PneumaticDriver(config, np.asarray(g.home_lengths()), Faults())
    driver.set_setpoint(np.asarray(g.home_lengths()) + 0.002, stamp_s=0.0)
    start = time.perf_counter()
    for _ in range(steps):
        driver.advance(0.005)
    return (time.perf_counter() - start) / steps


# the driver's ERROR line; its logger is namespaced ("cbha.driver_node")
STALL_LINE = re.compile(r"\[ERROR\] \[(\d+\.\d+)\] \[(?:[\w/]+\.)?driver_node\]: lockstep stalled")


def stall_detection_s(tmp: Path) -> float:
    """Seconds from SIGKILL of ik_node to driver_node's 'lockstep stalled' line (log timestamps)."""
    from helpers.ik_rig import NodeProcess

    sim = ("-p", "use_sim_time:=true")
    driver = NodeProcess("driver_node", 0, tmp, *sim, "-p", "sim.stall_timeout_s:=0.5",
                         "-p", "driver.realtime_priority:=0")
    ik = NodeProcess("ik_node", 0, tmp, *sim, "-p", "realtime_priority:=0")
    try:
        deadline = time.monotonic() + 60
        while "published by" not in driver.log() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)  # lockstep running
        killed = time.time()
        os.kill(ik.proc.pid, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            m = STALL_LINE.search(driver.log())
            if m:
                return float(m.group(1)) - killed
            time.sleep(0.05)
        return float("nan")
    finally:
        ik.stop()
        driver.stop()


def main(argv: list[str] | None = None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--separate", action="store_true",
                        help="both runs with cbha run --separate (one process per node; default: cbha run's "
                             "composed control process)")
    args = parser.parse_args(argv)
    extra = ["--separate"] if args.separate else []
    load = os.getloadavg()
    print(f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} (2 cores): wall times scale with it; "
          f"process model: {'one process per node (--separate)' if args.separate else 'composed (default)'}")
    with tempfile.TemporaryDirectory(prefix="bench_simtime_") as name:
        tmp = Path(name)
        wall_s, wall_summary = timed_run(tmp, "wall", *extra)
        sim_s, sim_summary = timed_run(tmp, "sim", "--sim-time", *extra)
        ratio = sim_s / wall_s
        print(f"circle run (approach 3 s + 12 s + 1 s, recorded, validated): wall clock {wall_s:.1f} s, "
              f"--sim-time {sim_s:.1f} s: ratio {ratio:.2f} (target <= 0.6)")
        sim = sim_summary.get("sim_time", {})
        rtf = sim.get("realtime_factor", float("nan"))
        print(f"real-time factor of the sim-time circle phase: {rtf:.2f} (simulated s per wall s)")
        for tag, summary in (("wall", wall_summary), ("sim", sim_summary)):
            v = summary.get("validation", {})
            print(f"  {tag}: mean {v.get('mean_error_m', float('nan')) * 1e3:.3f} mm, "
                  f"max {v.get('max_error_m', float('nan')) * 1e3:.3f} mm")
        ticks = 13.0 / 0.005
        per_tick = sim.get("wall_s", float("nan")) / ticks
        step = plant_step_s()
        print(f"lockstep: {per_tick * 1e3:.2f} ms wall per 5 ms tick (plant step {step * 1e3:.3f} ms of it; "
              f"the rest is the round trip driver -> /clock -> trajectory/ik -> driver and the other nodes)")
        print(f"stall detection (sim.stall_timeout_s 0.5 s, watchdog every 0.1 s): "
              f"{stall_detection_s(tmp):.2f} s from SIGKILL of ik_node to the ERROR line")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
