"""fk_node's CPU per input when it shares a process with its driver (issue 12 §6: <= 0.15 ms per input).

One host process (rclpy, the events executor of ``nodes.common.make_fast_executor``, as a composed suite
spins) holds a 200 Hz publisher of measured TubeLengths on fk_node's input topic (a reused message, a
slow sweep inside the tube limits, stamped with the node clock: as driver_node publishes them) and, in the
measured run, fk_node itself (``config/cbha.yaml``, ``realtime_priority`` 0: CPU, not latency, is
measured). The same host without fk_node is the baseline, run back to back, alternating which goes first:

    CPU per input = (host CPU-s/s with fk_node - host CPU-s/s without) / (inputs/s with fk_node)

i.e. fk_node's marginal cost in the process: its callbacks, its timers (markers at 20 Hz, diagnostics),
the in-process delivery of its input (the publisher's side included) and its three publications per
input (TipPose, PoseStamped, /tf). Host CPU is ``time.process_time`` (every thread of the process) over
the window. Scenarios:

  (a) ``none``: no reader of fk_node's outputs (their publishes find no reader);
  (b) ``remote``: a reader process subscribed to TipPose, PoseStamped and /tf with the recorder's QoS
      (``nodes.common.recorder_qos``, raw callbacks), as recorder_node is in a composed ``cbha run``;
      it runs in both runs of a pair (nothing to read without fk_node) and its own CPU per received
      message is printed apart.

``--floor`` adds the same pairs with a stand-in instead of fk_node: a node with fk_node's input
subscription (raw, same QoS) whose callback publishes three fixed serialised messages (a TipPose, a
PoseStamped, a TFMessage of the segments' transforms, as fk_node's bytes) on fk_node's three topics with its
QoS, and does nothing else: the per-input cost of fk_node's messages alone in rclpy and Fast DDS (``io``),
and of the input alone (``rx``, a callback that returns at once), which no Python code of fk_node can go
below without receiving or publishing fewer messages.

Also printed: fk_node's measured-lengths callback alone (``time.thread_time`` around ``on_lengths``, per
input) and the marker timer's share (per input), so the marginal figure can be split into fk_node's own
Python and the rest (the executor's dispatch, DDS delivery and publication).

    python bench/bench_fk_input.py [--seconds 10] [--warmup 2] [--pairs 3] [--rate 200]
                                   [--scenarios none remote] [--domain N]

Run at normal priority, one timing bench at a time (the team's bench lock), best inside ``unshare -n``
with ``ip link set lo up`` (no other DDS traffic).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
TARGET_S = 0.15e-3
READY = "READY"


def _ros_args() -> list[str]:
    """The config's parameters, then fk_node's realtime_priority 0 (a later file wins; ``-p`` would not
    beat the file's /**/fk_node section): SCHED_FIFO would apply to the whole host process."""
    override = Path(tempfile.mkdtemp(prefix="bench_fk_input_")) / "normal_scheduling.yaml"
    override.write_text("/**/fk_node:\n  ros__parameters:\n    realtime_priority: 0\n")
    return ["--ros-args", "--params-file", str(REPO / "config/cbha.yaml"), "--params-file", str(override)]


def stand_in(kind: str) -> Any:
    """A node with fk_node's input and, for ``io``, its three outputs (same topics and QoS), publishing three
    fixed serialised messages per input (``rx``: none): the messages' cost without fk_node's Python."""
    import rclpy
    from geometry_msgs.msg import PoseStamped, TransformStamped
    from rclpy.serialization import serialize_message
    from tf2_msgs.msg import TFMessage

    from cbha_kinematics import names
    from cbha_kinematics.nodes.common import TF_QOS, stream_qos
    from cbha_msgs.msg import TipPose, TubeLengths

    node = rclpy.create_node("fk_node", namespace=names.DEFAULT_NAMESPACE)
    node.received = node.published = 0
    qos = stream_qos(node)
    frame = names.frame(names.BASE_FRAME, node.get_namespace())
    tip, stamped = TipPose(), PoseStamped()
    tip.header.frame_id = stamped.header.frame_id = frame
    tf = TFMessage(transforms=[TransformStamped(child_frame_id=f"{frame}_segment{k + 1}") for k in range(2)])
    for t in tf.transforms:
        t.header.frame_id = frame
    blobs = [serialize_message(m) for m in (tip, stamped, tf)]
    pubs = [node.create_publisher(TipPose, names.relative(names.TIP_POSE), qos),
            node.create_publisher(PoseStamped, names.relative(names.TIP_POSE_STAMPED), qos),
            node.create_publisher(TFMessage, names.TF, TF_QOS)]
    node.pose_pub, node.pose_stamped_pub, node.tf_pub = pubs
    outputs = list(zip(pubs, blobs, strict=True)) if kind == "io" else []

    def on_lengths(_raw: bytes) -> None:
        node.received += 1
        for pub, blob in outputs:
            pub.publish(blob)
        node.published += 1

    node.create_subscription(TubeLengths, names.relative(names.LENGTH_MEASURED), on_lengths, qos, raw=True)
    return node


def host(fk: str, rate_hz: float, seconds: float, warmup_s: float, readers: int) -> dict[str, float]:
    """The measured process: publisher (+ fk_node, or a stand-in of its messages, or nothing: ``fk`` =
    'fk', 'io', 'rx', 'none'). Returns its window's figures."""
    import numpy as np
    import rclpy

    from cbha_kinematics import names
    from cbha_kinematics.geometry import ManipulatorGeometry
    from cbha_kinematics.nodes.common import STREAM_QOS, make_fast_executor
    from cbha_msgs.msg import TubeLengths

    rclpy.init(args=_ros_args())
    executor = make_fast_executor()
    source = rclpy.create_node("bench_driver", namespace=names.DEFAULT_NAMESPACE)
    pub = source.create_publisher(TubeLengths, names.relative(names.LENGTH_MEASURED), STREAM_QOS)
    geometry = ManipulatorGeometry.default()
    lo, hi = np.asarray(geometry.lower), np.asarray(geometry.upper)
    phase = np.arange(geometry.tube_count) * 2.0 * math.pi / geometry.tube_count
    msg = TubeLengths()
    msg.header.frame_id = names.frame(names.BASE_FRAME, source.get_namespace())
    sent = [0]
    t0 = time.monotonic()

    def tick() -> None:  # driver_node's _on_tick publish: a reused message, stamped with the node clock
        t = time.monotonic() - t0
        msg.lengths = (lo + (hi - lo) * (0.5 + 0.45 * np.sin(2.0 * math.pi * 0.5 * t + phase))).tolist()
        msg.header.stamp = source.get_clock().now().to_msg()
        pub.publish(msg)
        sent[0] += 1

    source.create_timer(1.0 / rate_hz, tick)
    executor.add_node(source)
    node = None
    callback_s = [0.0, 0.0]  # thread CPU in on_lengths, in publish_markers
    if fk in ("io", "rx"):
        node = stand_in(fk)
        executor.add_node(node)
    elif fk == "fk":
        from cbha_kinematics.nodes.fk_node import FkNode

        class TimedFk(FkNode):
            def on_lengths(self, raw: bytes) -> None:
                start = time.thread_time()
                super().on_lengths(raw)
                callback_s[0] += time.thread_time() - start

            def publish_markers(self) -> None:
                start = time.thread_time()
                super().publish_markers()
                callback_s[1] += time.thread_time() - start

        node = TimedFk()
        if node.scheduling != "normal scheduling":
            raise SystemExit(f"fk_node: {node.scheduling}, expected normal scheduling")
        executor.add_node(node)

    def spin_for(duration_s: float, until=None) -> None:
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline and not (until and until()):
            executor.spin_once(timeout_sec=0.05)

    if node is not None and readers:
        outputs = [node.pose_pub, node.pose_stamped_pub, node.tf_pub]
        spin_for(30.0, lambda: all(p.get_subscription_count() >= readers for p in outputs))
        if not all(p.get_subscription_count() >= readers for p in outputs):
            raise SystemExit("the reader never matched fk_node's outputs")
    spin_for(warmup_s)
    received0 = node.received if node is not None else 0
    published0 = node.published if node is not None else 0
    sent0, cb0, mk0 = sent[0], callback_s[0], callback_s[1]
    wall0, cpu0 = time.monotonic(), time.process_time()
    spin_for(seconds)
    wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    result = {"wall_s": wall, "cpu_s": cpu, "sent": sent[0] - sent0,
              "received": (node.received - received0) if node is not None else 0,
              "published": (node.published - published0) if node is not None else 0,
              "callback_s": callback_s[0] - cb0, "markers_s": callback_s[1] - mk0}
    executor.shutdown()
    if node is not None:
        node.destroy_node()
    source.destroy_node()
    rclpy.try_shutdown()
    return result


def reader() -> None:
    """A remote reader of fk_node's three outputs (recorder QoS, raw), counting; reports on stdin's EOF."""
    import threading

    import rclpy
    from geometry_msgs.msg import PoseStamped
    from tf2_msgs.msg import TFMessage

    from cbha_kinematics import names
    from cbha_kinematics.nodes.common import make_fast_executor, recorder_qos
    from cbha_msgs.msg import TipPose

    rclpy.init()
    node = rclpy.create_node("bench_fk_reader")
    counts = {names.TIP_POSE: 0, names.TIP_POSE_STAMPED: 0, names.TF: 0}

    def counter(topic: str):
        def on_message(_raw: bytes) -> None:
            counts[topic] += 1
        return on_message

    for msg_type, topic in ((TipPose, names.TIP_POSE), (PoseStamped, names.TIP_POSE_STAMPED),
                            (TFMessage, names.TF)):
        node.create_subscription(msg_type, topic, counter(topic), recorder_qos(), raw=True)
    executor = make_fast_executor()
    executor.add_node(node)
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    print(READY, flush=True)
    cpu0 = time.process_time()
    while not done.is_set():
        executor.spin_once(timeout_sec=0.05)
    print(json.dumps({"cpu_s": time.process_time() - cpu0, "counts": counts}), flush=True)
    executor.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()


def _child(args: list[str], env: dict[str, str], **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, *args], env=env, text=True, **kw)


def measure(fk: str, scenario: str, opts: argparse.Namespace, env: dict[str, str]) -> dict:
    reader_proc = None
    if scenario == "remote":
        reader_proc = _child(["--reader"], env, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        assert reader_proc.stdout is not None
        if reader_proc.stdout.readline().strip() != READY:
            raise SystemExit("reader did not start")
    try:
        out = subprocess.run(
            [sys.executable, __file__, "--host", "--stand-in", fk, "--seconds", str(opts.seconds),
             "--warmup", str(opts.warmup), "--rate", str(opts.rate),
             "--readers", str(int(reader_proc is not None))],
            env=env, text=True, capture_output=True, timeout=opts.seconds + opts.warmup + 90, check=False)
        if out.returncode != 0:
            raise SystemExit(f"host failed ({out.returncode}):\n{out.stderr[-3000:]}")
        result = json.loads(out.stdout.strip().splitlines()[-1])
    finally:
        if reader_proc is not None:
            stdout, _ = reader_proc.communicate("", timeout=30)
            if fk != "none":
                result["reader"] = json.loads(stdout.strip().splitlines()[-1])
    result["load"] = os.getloadavg()[0]
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--warmup", type=float, default=2.0)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--scenarios", nargs="+", choices=["none", "remote"], default=["none", "remote"])
    ap.add_argument("--domain", type=int, default=None)
    ap.add_argument("--host", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--reader", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--floor", action="store_true",
                    help="also measure stand-ins of fk_node's messages alone (io) and its input alone (rx)")
    ap.add_argument("--stand-in", choices=["fk", "io", "rx", "none"], default="fk", help=argparse.SUPPRESS)
    ap.add_argument("--readers", type=int, default=0, help=argparse.SUPPRESS)
    opts = ap.parse_args()
    if opts.host:
        print(json.dumps(host(opts.stand_in, opts.rate, opts.seconds, opts.warmup, opts.readers)), flush=True)
        return 0
    if opts.reader:
        reader()
        return 0

    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(opts.domain if opts.domain is not None else random.randint(100, 200))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print(f"fk_node CPU per input, host = {opts.rate:g} Hz TubeLengths publisher (+ fk_node), events "
          "executor;\n"
          f" {opts.seconds:g} s windows after {opts.warmup:g} s, {opts.pairs} pairs per scenario,"
          f" ROS_DOMAIN_ID {env['ROS_DOMAIN_ID']}; target <= {TARGET_S * 1e3:.2f} ms")
    summary = {}
    kinds = ["fk", "io", "rx"] if opts.floor else ["fk"]
    label = {"fk": "fk_node", "io": "stand-in io (fk_node's messages only)", "rx": "stand-in rx (input only)"}
    for scenario in opts.scenarios:
        for kind in kinds:
            per_input, callbacks, markers = [], [], []
            for i in range(opts.pairs):
                order = (kind, "none") if i % 2 == 0 else ("none", kind)
                runs = {k: measure(k, scenario, opts, env) for k in order}
                w, wo = runs[kind], runs["none"]
                rate_in = w["received"] / w["wall_s"]
                marginal = (w["cpu_s"] / w["wall_s"] - wo["cpu_s"] / wo["wall_s"]) / rate_in
                per_input.append(marginal)
                callbacks.append(w["callback_s"] / w["received"])
                markers.append(w["markers_s"] / w["received"])
                line = (f"  ({scenario}) {label[kind]} pair {i + 1}: host "
                        f"{w['cpu_s'] / w['wall_s']:.4f} CPU-s/s with it, "
                        f"{wo['cpu_s'] / wo['wall_s']:.4f} without; "
                        f"inputs {rate_in:.1f}/s "
                        f"(published {w['published']} of {w['received']} received, sent {w['sent']}); "
                        f"per input {marginal * 1e3:.3f} ms")
                if kind == "fk":
                    line += f" (on_lengths {callbacks[-1] * 1e3:.3f} ms, markers {markers[-1] * 1e3:.3f} ms)"
                line += f"; load {w['load']:.1f}/{wo['load']:.1f}"
                if "reader" in w:
                    r = w["reader"]
                    got = sum(r["counts"].values())
                    line += (f"; reader got {r['counts']}, {r['cpu_s'] / max(got, 1) * 1e6:.0f} us CPU per "
                             "message")
                print(line, flush=True)
            summary[(scenario, kind)] = per_input
            median = statistics.median(per_input)
            text = (f"({scenario}) {label[kind]} CPU per input: median {median * 1e3:.3f} ms "
                    f"(min {min(per_input) * 1e3:.3f}, max {max(per_input) * 1e3:.3f})")
            if kind == "fk":
                text += (f"; on_lengths median {statistics.median(callbacks) * 1e3:.3f} ms; target <= "
                         f"{TARGET_S * 1e3:.2f} ms: {'met' if median <= TARGET_S else 'NOT met'}")
            print(text, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
