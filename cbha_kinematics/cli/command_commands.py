"""`cbha send` (a FollowTipTrajectory action client) and `cbha jog` (keyboard tele-operation on servo/twist).

``cbha send NAME`` sends a goal with a trajectory of trajectory_node (its current parameters); ``cbha send
--waypoints FILE.yaml`` the file's waypoints (the format of config/waypoints_example.yaml:
``waypoints: [[t, x, y, z], ...]`` or ``[{t, position: [x, y, z]}, ...]``, SI units). A live progress bar
shows the phase, progress and tip error from the action feedback; Ctrl-C cancels the goal (and waits for
CANCELED); ``--json`` prints the result fields as JSON. Exit code 0 only on SUCCESSFUL, 1 for any other
result or a rejected goal, 2 for bad arguments, 3 when no action server answers (none found, or the goal
unanswered and not in the server's status). An answer to the goal lost in transport (docs/reliability.md)
is not a failure: the goal is found in the server's status, or sent again with the same goal id.

``cbha jog`` reads single keys from the terminal, like teleop_twist_keyboard, and publishes
geometry_msgs/TwistStamped on servo/twist at 20 Hz while a direction key is held: arrow keys / WASD move the
tip in x / y, R / F up and down (z), + / - change the speed in steps, space stops, Q or Ctrl-C quits.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import sys
import time
from typing import Any

from cbha_kinematics import names
from cbha_kinematics.cli.process_group import INTERRUPT

EXIT_NO_SERVER = 3


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("send", help="send a FollowTipTrajectory goal (progress bar, Ctrl-C cancels)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("name", nargs="?", default="",
                   help="a trajectory of trajectory_node (circle, line, figure_eight, hold, waypoints)")
    p.add_argument("--waypoints", metavar="FILE.yaml", help="waypoints file instead of NAME")
    p.add_argument("--path-tolerance", type=float, default=0.0, metavar="M",
                   help="abort when the tip is farther than this from the path [m] (0 = not checked)")
    p.add_argument("--goal-tolerance", type=float, default=0.0, metavar="M",
                   help="end within this distance of the last point [m] (0 = the node's default)")
    p.add_argument("--goal-time-tolerance", type=float, default=0.0, metavar="S",
                   help="time after the end to get within the goal tolerance [s] (0 = the node's default)")
    add_common(p)
    p.add_argument("--json", action="store_true", help="print the result fields as JSON (no progress bar)")
    p.add_argument("--timeout", type=float, default=10.0,
                   help="wait this long for the action server, and then for its answer to the goal (or "
                        "the goal in the server's status; sent again with the same goal id every 3 s "
                        "meanwhile) [s]")
    p.set_defaults(func=send)

    j = subparsers.add_parser("jog", help="keyboard tele-operation of the tip over servo/twist",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_common(j)
    j.add_argument("--speed", type=float, default=0.01, help="initial tip speed [m/s] (default 0.01)")
    j.add_argument("--step", type=float, default=1.5, help="factor of a speed step (+ / -) (default 1.5)")
    j.add_argument("--rate", type=float, default=20.0, help="twist publish rate [Hz] (default 20)")
    j.set_defaults(func=jog)


def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--namespace", default=names.DEFAULT_NAMESPACE, metavar="NS",
                   help="namespace of the arm (default /cbha)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID)")


def _node(args: argparse.Namespace, name: str) -> tuple[Any, Any, Any]:
    """(rclpy, context, node) in the arm's namespace."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    if args.domain_id is not None:
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    namespace = names.normalize_namespace(args.namespace)
    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    return rclpy, context, rclpy.create_node(name, namespace=namespace, context=context)


# --- cbha send ----------------------------------------------------------------------------------
def goal_from_args(args: argparse.Namespace) -> Any:
    """The FollowTipTrajectory goal of the command line (ValueError for a bad file or no NAME/file)."""
    from cbha_kinematics.trajectories import load_waypoints
    from cbha_msgs.action import FollowTipTrajectory
    from cbha_msgs.msg import TipWaypoint

    if bool(args.name) == bool(args.waypoints):
        raise ValueError("give a trajectory NAME or --waypoints FILE.yaml (one of them)")
    for option in ("path_tolerance", "goal_tolerance", "goal_time_tolerance"):
        value = getattr(args, option)
        if not math.isfinite(value) or value < 0.0:
            raise ValueError(f"--{option.replace('_', '-')} {value}: must be finite and >= 0")
    goal = FollowTipTrajectory.Goal(trajectory_name=args.name, path_tolerance_m=args.path_tolerance,
                                    goal_tolerance_m=args.goal_tolerance,
                                    goal_time_tolerance_s=args.goal_time_tolerance)
    if args.waypoints:
        trajectory = load_waypoints(args.waypoints)
        for t, p in zip(trajectory.times_s, trajectory.waypoint_positions, strict=True):
            w = TipWaypoint()
            w.position.x, w.position.y, w.position.z = (float(v) for v in p)
            whole = math.floor(float(t))
            w.time_from_start.sec, w.time_from_start.nanosec = whole, round((float(t) - whole) * 1e9)
            goal.waypoints.append(w)
    return goal


def _bar(feedback: Any, width: int = 30) -> str:
    done = round(max(0.0, min(1.0, feedback.progress)) * width)
    error = "" if math.isnan(feedback.error_m) else f"error {feedback.error_m * 1e3:6.2f} mm"
    return (f"\r[{'#' * done}{'.' * (width - done)}] {feedback.progress * 100:5.1f} % {feedback.phase:<8} "
            f"t {feedback.time_from_start_s:6.2f} s  {error}  ik {feedback.ik_status}")


def result_fields(result: Any, status: int) -> dict[str, Any]:
    from cbha_kinematics.goals import Outcome

    code = int(result.error_code)
    try:
        name = Outcome(code).name
    except ValueError:
        name = str(code)
    return {"status": status, "error_code": code, "outcome": name, "error_string": result.error_string,
            "mean_error_m": result.mean_error_m, "max_error_m": result.max_error_m,
            "final_error_m": result.final_error_m, "samples": result.samples, "duration_s": result.duration_s}


def send(args: argparse.Namespace) -> int:
    from rclpy.executors import SingleThreadedExecutor

    from cbha_kinematics.goals import Outcome
    from cbha_kinematics.nodes.common import GoalSender
    from cbha_msgs.action import FollowTipTrajectory

    goal = goal_from_args(args)
    rclpy, context, node = _node(args, "cbha_send")
    try:
        sender = GoalSender(node, FollowTipTrajectory, names.relative(names.FOLLOW_TIP_TRAJECTORY),
                            report=lambda line: print(f"cbha send: {line}", file=sys.stderr))
        client, server = sender.client, sender.server
        if not client.wait_for_server(timeout_sec=args.timeout):
            print(f"cbha send: no action server {server} within {args.timeout:g} s "
                  f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})", file=sys.stderr)
            return EXIT_NO_SERVER
        show = not args.json and sys.stdout.isatty()

        def on_feedback(message: Any) -> None:
            if show:
                print(_bar(message.feedback), end="", flush=True)

        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def spin_until(done: Any, timeout_s: float = math.inf) -> bool:
            # Ctrl-C is raised between executor passes, never inside an rclpy call (DeferredInterrupt)
            deadline = time.monotonic() + timeout_s
            while not done() and time.monotonic() < deadline:
                with INTERRUPT.deferred():
                    executor.spin_once(timeout_sec=0.05)
            return bool(done())

        goal_id = sender.new_goal_id()
        handle = None
        previous = signal.signal(signal.SIGINT, INTERRUPT.handler)
        try:
            # An answer lost right after discovery (docs/reliability.md): the sender finds the goal in the
            # server's status, or resends it with the same id (never run twice).
            answer = sender.send(goal, spin_until, args.timeout, feedback_callback=on_feedback,
                                 goal_id=goal_id)
            if answer.handle is None:
                print(f"cbha send: {answer.message}", file=sys.stderr)
                return EXIT_NO_SERVER if answer.state == "unanswered" else 1
            handle = answer.handle
            result_future = handle.get_result_async()
            spin_until(result_future.done)
        except KeyboardInterrupt:
            try:
                if handle is None:
                    # Ctrl-C before the goal was settled: the server may have accepted it already (it runs);
                    # look for it (its answer or the server's status, at most --timeout; nothing resent) to
                    # cancel it, rather than leave it running without its sender.
                    handle = sender.find(goal_id, spin_until, args.timeout)
                    if handle is None:
                        return 130
                print("\ncbha send: canceling the goal ...", file=sys.stderr)
                canceling = handle.cancel_goal_async()
                spin_until(canceling.done)
                result_future = handle.get_result_async()
                spin_until(result_future.done)
            except KeyboardInterrupt:
                print("cbha send: interrupted again; not waiting for the cancel to complete", file=sys.stderr)
                return 130
        finally:
            signal.signal(signal.SIGINT, previous)
        response = result_future.result()
        fields = result_fields(response.result, int(response.status))
        if args.json:
            print(json.dumps(fields, indent=2))
        else:
            if show:
                print()
            mean, peak = fields["mean_error_m"] * 1e3, fields["max_error_m"] * 1e3
            print(f"{fields['outcome']}{': ' + fields['error_string'] if fields['error_string'] else ''} "
                  f"(tip error mean {mean:.3f} mm, max {peak:.3f} mm over {fields['samples']} measurements, "
                  f"{fields['duration_s']:.2f} s)")
        return 0 if fields["error_code"] == Outcome.SUCCESSFUL else 1
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


# --- cbha jog -----------------------------------------------------------------------------------
KEYS = {  # key -> unit direction (x, y, z) in cbha_base
    "w": (1, 0, 0), "s": (-1, 0, 0), "a": (0, 1, 0), "d": (0, -1, 0), "r": (0, 0, 1), "f": (0, 0, -1),
    "\x1b[A": (1, 0, 0), "\x1b[B": (-1, 0, 0), "\x1b[D": (0, 1, 0), "\x1b[C": (0, -1, 0),
}
HELP = """cbha jog: keyboard tele-operation of the CBHA tip on {topic} (TwistStamped, cbha_base)
  w / up     +x        s / down   -x
  a / left   +y        d / right  -y
  r          +z        f          -z
  + / -      speed x / / {step:g}       space  stop       q / Ctrl-C  quit
A key moves the tip while it repeats (hold it); no key for {timeout:.1f} s stops it (the arm decelerates)."""


def key_twist(key: str, speed: float) -> tuple[float, float, float] | None:
    """The linear velocity [m/s] of a key (None: not a motion key)."""
    direction = KEYS.get(key.lower() if len(key) == 1 else key)
    return None if direction is None else tuple(speed * c for c in direction)  # type: ignore[return-value]


def jog(args: argparse.Namespace) -> int:
    import termios
    import tty

    from geometry_msgs.msg import TwistStamped

    from cbha_kinematics.nodes.common import STREAM_QOS

    if not sys.stdin.isatty():
        raise ValueError("cbha jog reads keys from a terminal (stdin is not a TTY)")
    if not (args.speed > 0 and args.step > 1 and args.rate > 0):
        raise ValueError("--speed and --rate must be > 0, --step > 1")
    rclpy, context, node = _node(args, "cbha_jog")
    pub = node.create_publisher(TwistStamped, names.relative(names.SERVO_TWIST), STREAM_QOS)
    topic = node.resolve_topic_name(names.relative(names.SERVO_TWIST))
    hold_s = 0.6  # a held key repeats faster than this (terminal auto-repeat)
    print(HELP.format(topic=topic, step=args.step, timeout=hold_s))
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    speed, velocity, last_key = args.speed, (0.0, 0.0, 0.0), -math.inf
    msg = TwistStamped()
    msg.header.frame_id = names.BASE_FRAME
    try:
        tty.setcbreak(fd)
        while True:
            ready, _, _ = select.select([sys.stdin], [], [], 1.0 / args.rate)
            now = time.monotonic()
            if ready:
                key = os.read(fd, 3).decode(errors="ignore")
                if key in ("q", "Q", "\x03"):
                    break
                if key in ("+", "="):
                    speed *= args.step
                elif key == "-":
                    speed /= args.step
                elif key == " ":
                    velocity, last_key = (0.0, 0.0, 0.0), -math.inf
                else:
                    twist = key_twist(key, speed)
                    if twist is not None:
                        velocity, last_key = twist, now
                shown = ", ".join(f"{v * 1e3:+6.1f}" for v in velocity)
                print(f"\rspeed {speed * 1e3:6.1f} mm/s  v = ({shown}) mm/s   ", end="", flush=True)
            if now - last_key > hold_s:
                velocity = (0.0, 0.0, 0.0)
            msg.header.stamp = node.get_clock().now().to_msg()
            msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = velocity
            pub.publish(msg)
    except KeyboardInterrupt:
        pass
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)
        msg.twist.linear.x = msg.twist.linear.y = msg.twist.linear.z = 0.0
        pub.publish(msg)
        print()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return 0
