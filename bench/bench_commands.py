"""Command latencies and the action path's accuracy, over real Fast DDS against a whole suite.

Starts `cbha run --hold --no-recorder` (driver, fk, ik, trajectory nodes as processes) on its own domain and
measures, from this process (all times are receive times on this machine's clock):

- goal accepted -> first moving setpoint: the goal response arrives here, then the first
  TrajectorySetpoint of the new goal with a non-zero velocity (target <= 20 ms);
- twist -> first IK command that uses it: a servo/twist published while the arm is halted, then the first
  tube_lengths/setpoint that differs from the held command (target <= 15 ms at ik.rate_hz 100);
- stale-twist stop time: 20 mm/s twists for 1 s, then none: the time from the last twist (its header stamp)
  until the tip (FK of the measured lengths, 50 ms windows) stays below 1 mm/s (target <= 0.3 s), split
  into: timeout detected (ik/status DECELERATING), ramp end (HALTED), the command stopped (FK of
  tube_lengths/setpoint by header stamp, same windows) and the tip stopped. Measured on a second
  suite whose string sensors have no noise and no quantisation (the simulated tube lengths, i.e. the tip's
  true motion): with the default 0.05 mm sensor noise the FK tip scatters by ~0.25 mm per sample, and a
  speed over 50 ms then reads several mm/s on a tip at rest;
- the paper's circle sent as a FollowTipTrajectory goal (trajectory_name circle): the node's result
  figures, FK(measured) vs desired over the path (targets: mean <= 1.0 mm, max <= 3 mm).

    python bench/bench_commands.py [--repeats 20] [--circles 3] [--stops 5] [--parts latency,circle,stop]
                                   [--set NODE:NAME=VALUE ...] [--domain 97]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


NOISE_FREE_SENSORS = ("--set", "driver_node:pneumatics.noise_std_m=0.0",
                      "--set", "driver_node:pneumatics.quantization_m=0.0")


def start_suite(domain: int, log_dir: str, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.Popen(["cbha", "run", "--hold", "--no-recorder", "--name", "bench", "--log-dir",
                             log_dir, "--domain-id", str(domain), *extra], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if line.strip() == "ready":
            threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
            return proc
    raise SystemExit("suite did not come up:\n" + "".join(lines))


class Bench:
    def __init__(self, domain: int) -> None:
        import rclpy
        from geometry_msgs.msg import TwistStamped
        from rclpy.action import ActionClient
        from rclpy.executors import MultiThreadedExecutor

        from cbha_kinematics import names
        from cbha_kinematics.geometry import ManipulatorGeometry
        from cbha_kinematics.kinematics import tip_pose
        from cbha_kinematics.nodes.common import STREAM_QOS
        from cbha_msgs.action import FollowTipTrajectory
        from cbha_msgs.msg import IKStatus, TipWaypoint, TrajectorySetpoint, TubeLengths

        self.rclpy, self.Action, self.Waypoint = rclpy, FollowTipTrajectory, TipWaypoint
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("bench_commands", context=self.context)
        geometry = ManipulatorGeometry.default()
        self.lock = threading.Lock()
        self.setpoints: list[tuple[float, float]] = []  # (rx, speed)
        self.commands: list[tuple[float, np.ndarray]] = []
        self.tips: list[tuple[float, np.ndarray]] = []  # (stamp, FK tip)
        self.command_tips: list[tuple[float, np.ndarray]] = []  # (stamp, FK of the commanded lengths)
        self.codes: list[tuple[float, int]] = []  # (stamp, IK status code)
        self.last_twist_s = 0.0  # header stamp of the newest twist sent

        def on_setpoint(m):
            with self.lock:
                self.setpoints.append((time.monotonic(), float(np.linalg.norm([m.velocity.x, m.velocity.y,
                                                                              m.velocity.z]))))

        def on_command(m):
            lengths = np.asarray(m.lengths)
            with self.lock:
                self.commands.append((time.monotonic(), lengths))
                self.command_tips.append((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9,
                                          tip_pose(lengths, geometry)[2:]))

        def on_status(m):
            with self.lock:
                self.codes.append((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, int(m.code)))

        def on_measured(m):
            with self.lock:
                self.tips.append((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9,
                                  tip_pose(np.asarray(m.lengths), geometry)[2:]))

        n = self.node
        n.create_subscription(TrajectorySetpoint, names.SETPOINT, on_setpoint, STREAM_QOS)
        n.create_subscription(TubeLengths, names.LENGTH_SETPOINT, on_command, STREAM_QOS)
        n.create_subscription(TubeLengths, names.LENGTH_MEASURED, on_measured, STREAM_QOS)
        n.create_subscription(IKStatus, names.IK_STATUS, on_status, STREAM_QOS)
        self.IKStatus = IKStatus
        self.twist_pub = n.create_publisher(TwistStamped, names.SERVO_TWIST, STREAM_QOS)
        self.Twist = TwistStamped
        self.client = ActionClient(n, FollowTipTrajectory, names.FOLLOW_TIP_TRAJECTORY)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(n)
        threading.Thread(target=self._spin, daemon=True).start()
        if not self.client.wait_for_server(timeout_sec=30):
            raise SystemExit("no action server")

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:
            pass

    def wait(self, future, timeout_s: float = 60.0):
        deadline = time.monotonic() + timeout_s
        while not future.done():
            if time.monotonic() > deadline:
                raise SystemExit("timeout")
            time.sleep(0.001)
        return future.result()

    def goal(self, points, name: str = ""):
        g = self.Action.Goal(trajectory_name=name)
        for t, p in points:
            w = self.Waypoint()
            w.position.x, w.position.y, w.position.z = p
            w.time_from_start.sec, w.time_from_start.nanosec = int(t), round((t % 1) * 1e9)
            g.waypoints.append(w)
        return g

    def run_goal(self, goal, accepted_at: list | None = None):
        handle = self.wait(self.client.send_goal_async(goal))
        if accepted_at is not None:
            accepted_at.append(time.monotonic())
        return self.wait(handle.get_result_async(), 120).result

    def twist(self, vx: float, vy: float = 0.0) -> None:
        m = self.Twist()
        m.header.frame_id = "cbha_base"
        now = self.node.get_clock().now()
        m.header.stamp = now.to_msg()
        m.twist.linear.x, m.twist.linear.y = vx, vy
        self.twist_pub.publish(m)
        self.last_twist_s = now.nanoseconds * 1e-9


def pct(values, q) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def stop_suite(suite: subprocess.Popen) -> None:
    suite.send_signal(signal.SIGINT)
    try:
        suite.wait(60)
    except subprocess.TimeoutExpired:
        os.killpg(suite.pid, signal.SIGKILL)


def goal_latency(b: Bench, repeats: int) -> None:
    """1. goal accepted -> first moving setpoint."""
    p1, p2 = (0.02, -0.005, 0.205), (-0.02, 0.005, 0.205)
    b.run_goal(b.goal([(0.0, p1), (1.0, p1)]))
    latencies = []
    for k in range(repeats):
        target = p2 if k % 2 == 0 else p1
        handle = b.wait(b.client.send_goal_async(b.goal([(0.0, target), (0.5, target)])))
        accepted = time.monotonic()
        result = b.wait(handle.get_result_async(), 60).result
        with b.lock:
            moving = [t for t, speed in b.setpoints if t >= accepted - 0.05 and speed > 0.0]
        if moving and result.error_code == 0:
            latencies.append(moving[0] - accepted)
        time.sleep(0.3)
    lat = np.array(latencies) * 1e3
    print(f"goal accepted -> first moving setpoint: median {pct(lat, 50):.2f} ms, p90 {pct(lat, 90):.2f} ms, "
          f"max {lat.max():.2f} ms over {lat.size} goals (target <= 20 ms)")


def twist_latency(b: Bench, repeats: int) -> None:
    """2. twist -> first IK command using it."""
    time.sleep(0.5)
    latencies = []
    for k in range(repeats):
        time.sleep(0.6)  # halted: the command is steady
        with b.lock:
            held = b.commands[-1][1]
        t_send = time.monotonic()
        b.twist(0.01 if k % 2 == 0 else -0.01)
        deadline = t_send + 0.5
        found = None
        while time.monotonic() < deadline and found is None:
            with b.lock:
                found = next((t for t, c in b.commands if t > t_send and np.any(c != held)), None)
            time.sleep(0.0005)
        if found is not None:
            latencies.append(found - t_send)
    lat = np.array(latencies) * 1e3
    print(f"twist -> first IK command using it: median {pct(lat, 50):.2f} ms, p90 {pct(lat, 90):.2f} ms, "
          f"max {lat.max():.2f} ms over {lat.size} twists (target <= 15 ms, ik.rate_hz 100)")


def stopped_after(samples: list[tuple[float, np.ndarray]], since: float, window: float = 0.05,
                  speed_limit: float = 0.001) -> float:
    """The end of the last ``window`` over which the positions (stamp, p) moved at >= ``speed_limit``
    [m/s], after ``since`` (``since`` if none)."""
    samples = sorted(x for x in samples if x[0] >= since - 0.2)
    stamps = np.array([s for s, _ in samples])
    pos = np.array([p for _, p in samples])
    moving_until = since
    for i in range(len(stamps)):
        j = np.searchsorted(stamps, stamps[i] + window)
        if j >= len(stamps):
            break
        speed = np.linalg.norm(pos[j] - pos[i]) / (stamps[j] - stamps[i])
        if speed >= speed_limit:
            moving_until = stamps[j]
    return moving_until


def stop_time(b: Bench, stops: int) -> None:
    """3. stale twist -> tip below 1 mm/s (noise-free sensors: module docstring), with its split."""
    decelerating, halted = int(b.IKStatus.DECELERATING), int(b.IKStatus.HALTED)
    rows = []
    for k in range(stops):
        sign = 1.0 if k % 2 == 0 else -1.0
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            b.twist(0.0, 0.02 * sign)
            time.sleep(0.02)
        last = b.last_twist_s
        time.sleep(1.5)
        with b.lock:
            tips, commands, codes = list(b.tips), list(b.command_tips), list(b.codes)
        after = [(s, c) for s, c in codes if s > last]
        detected = next((s for s, c in after if c == decelerating), float("nan"))
        ramp_end = next((s for s, c in after if c == halted), float("nan"))
        rows.append((detected - last, ramp_end - last, stopped_after(commands, last) - last,
                     stopped_after(tips, last) - last))
    arr = np.array(rows)
    for name, col in zip(("timeout detected (DECELERATING)", "ramp end (HALTED)", "command below 1 mm/s",
                          "tip below 1 mm/s"), arr.T, strict=True):
        print(f"  last twist -> {name}: {', '.join(f'{x:.3f}' for x in col)} s (median {np.median(col):.3f})")
    tips = arr[:, 3]
    print(f"stale twist -> tip below 1 mm/s: {', '.join(f'{s:.3f}' for s in tips)} s "
          f"(max {tips.max():.3f} s; target <= 0.3 s; from the last twist's stamp; noise-free sensors)")


def circle_goal(b: Bench) -> None:
    """4. the circle as an action goal."""
    result = b.run_goal(b.goal([], "circle"))
    print(f"circle via FollowTipTrajectory: {result.error_code} {result.error_string!r}; tip error mean "
          f"{result.mean_error_m * 1e3:.3f} mm, max {result.max_error_m * 1e3:.3f} mm over {result.samples} "
          f"measurements, {result.duration_s:.1f} s (target mean <= 1.0 mm, max <= 3 mm)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--circles", type=int, default=3, help="circle goals (default 3)")
    ap.add_argument("--stops", type=int, default=5, help="stale-twist stops (default 5)")
    ap.add_argument("--parts", default="latency,circle,stop",
                    help="comma-separated subset of latency, circle, stop (default all)")
    ap.add_argument("--set", action="append", default=[], metavar="NODE:NAME=VALUE",
                    help="a parameter override for both suites (cbha run --set)")
    ap.add_argument("--domain", type=int, default=97)
    a = ap.parse_args()
    parts = set(a.parts.split(","))
    if parts - {"latency", "circle", "stop"}:
        ap.error(f"--parts: unknown {sorted(parts - {'latency', 'circle', 'stop'})}")
    overrides = tuple(x for value in a.set for x in ("--set", value))
    runs = []
    if parts & {"latency", "circle"}:
        runs.append(((), parts & {"latency", "circle"}))
    if "stop" in parts:
        runs.append((NOISE_FREE_SENSORS, {"stop"}))
    for extra, run_parts in runs:
        suite = start_suite(a.domain, tempfile.mkdtemp(prefix="bench_commands_"), *extra, *overrides)
        try:
            b = Bench(a.domain)
            if "stop" in run_parts:
                b.run_goal(b.goal([(0.0, (0.0, 0.0, 0.205)), (0.5, (0.0, 0.0, 0.205))]))
                stop_time(b, a.stops)
            if "latency" in run_parts:
                goal_latency(b, a.repeats)
                twist_latency(b, a.repeats)
            if "circle" in run_parts:
                for _ in range(a.circles):
                    circle_goal(b)
            print(f"load average {os.getloadavg()[0]:.2f} (2 cores)")
            b.rclpy.try_shutdown(context=b.context)
        finally:
            stop_suite(suite)
    return 0


if __name__ == "__main__":
    sys.exit(main())
