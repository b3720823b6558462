"""A stalled recorder, on purpose: what it loses when its process cannot run (printed, not asserted).

recorder_node records one topic (measured lengths) that this process publishes at ``--rate-hz``, reliable
keep-last with the writer history depth under test; the recorder process is stopped (SIGSTOP) for
``--stop-s`` three times, as a loaded machine deschedules it, and continued (SIGCONT). Printed per (stop,
writer depth): messages sent, recorded, missing, and the runs of consecutive missing messages. The soak
on the wall clock lost messages in runs while the recorder received 0.2-2 s late (docs/reliability.md);
this separates the recorder's stall from the rest of the suite's starvation.

    python bench/bench_recorder_stall.py [--stop-s 1,3] [--depths 10,1000] [--rate-hz 200] [--plain]

``--plain``: the stalled process is a plain rclpy subscription (reliable keep-last 1000, raw, one
executor) instead of recorder_node, to tell the recorder's code from DDS. The transport is Fast DDS's
default (shared memory on one host); ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` in the environment tries UDP.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "test"))
from helpers.domains import DomainLease  # noqa: E402

PLAIN_SUBSCRIBER = """
import signal, struct, sys, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
from cbha_msgs.msg import TubeLengths
rclpy.init()
node = rclpy.create_node("stall_subscriber")
got = set()
qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)
node.create_subscription(TubeLengths, sys.argv[2], lambda raw: got.add(struct.unpack_from("<iI", raw, 4)),
                         qos, raw=True)
stop = [False]
signal.signal(signal.SIGINT, lambda *_: stop.__setitem__(0, True))
executor = rclpy.executors.SingleThreadedExecutor()
executor.add_node(node)
while not stop[0]:
    executor.spin_once(timeout_sec=0.05)
with open(sys.argv[1], "w") as f:
    f.writelines(f"{sec} {ns}\\n" for sec, ns in sorted(got))
"""


def trial(stop_s: float, depth: int, rate_hz: float, domain: int, work: Path, plain: bool = False) -> str:
    import rclpy
    from mcap.reader import make_reader
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from cbha_kinematics import names
    from cbha_msgs.msg import TubeLengths

    bag = work / f"stall_{stop_s:g}_{depth}"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    stamps_file = work / "stamps.txt"
    topic = names.LENGTH_MEASURED
    argv = ([sys.executable, "-c", PLAIN_SUBSCRIBER, str(stamps_file), topic] if plain else
            ["recorder_node", "--ros-args", "-p", f"bag_path:={bag}", "-p", f"topics:=['{topic}']"])
    rec = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("stall_publisher", context=context)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    pub = node.create_publisher(TubeLengths, names.LENGTH_MEASURED, qos)
    try:
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)
        msg = TubeLengths(lengths=[0.1] * 6)
        sent: list[tuple[int, int]] = []
        stops = [2.0 + k * (stop_s + 2.0) for k in range(3)]
        end = stops[-1] + stop_s + 2.0
        resume_at = None
        t0 = time.monotonic()
        while (now := time.monotonic() - t0) < end:
            if stops and now >= stops[0]:
                os.kill(rec.pid, signal.SIGSTOP)
                resume_at = stops.pop(0) + stop_s
            if resume_at is not None and now >= resume_at:
                os.kill(rec.pid, signal.SIGCONT)
                resume_at = None
            i = len(sent)
            msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + i // 1000, (i % 1000) * 1000
            pub.publish(msg)
            sent.append((msg.header.stamp.sec, msg.header.stamp.nanosec))
            time.sleep(max(0.0, t0 + len(sent) / rate_hz - time.monotonic()))
        time.sleep(2.0)
    finally:
        os.kill(rec.pid, signal.SIGCONT)
        rec.send_signal(signal.SIGINT)
        rec.wait(60)
        rclpy.try_shutdown(context=context)
    got = set()
    if plain:
        got = {(int(a), int(b)) for a, b in (line.split() for line in stamps_file.read_text().splitlines())}
    else:
        with open(bag / f"{bag.name}.mcap", "rb") as f:
            for _schema, _channel, message in make_reader(f).iter_messages():
                got.add(struct.unpack_from("<iI", message.data, 4))
    runs: list[int] = []
    previous_missing = False
    for key in sent:
        missing = key not in got
        if missing and previous_missing:
            runs[-1] += 1
        elif missing:
            runs.append(1)
        previous_missing = missing
    shutil.rmtree(bag, ignore_errors=True)
    who = "plain subscriber" if plain else "recorder_node"
    return (f"{who} stopped {stop_s:g} s x3, writer depth {depth:>4}: sent {len(sent)}, recorded "
            f"{len(got & set(sent))}, missing {sum(runs)}, runs {runs}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--stop-s", default="1,3", help="comma-separated stall lengths [s]")
    parser.add_argument("--depths", default="10,1000", help="comma-separated writer history depths")
    parser.add_argument("--rate-hz", type=float, default=200.0)
    parser.add_argument("--plain", action="store_true", help="stall a plain rclpy subscriber instead")
    args = parser.parse_args(argv)
    if shutil.which("recorder_node") is None:
        raise SystemExit("recorder_node not on PATH: `bash scripts/setup.sh && source ./env.sh`")
    lease = DomainLease()
    who = "a plain subscriber" if args.plain else "recorder_node"
    print(f"{who} stalled by SIGSTOP, one topic at {args.rate_hz:g} Hz, reliable keep-last writer; "
          f"load average {os.getloadavg()[0]:.2f}")
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for stop_s in (float(s) for s in args.stop_s.split(",")):
                for depth in (int(d) for d in args.depths.split(",")):
                    print(trial(stop_s, depth, args.rate_hz, lease.take(), Path(tmp), args.plain), flush=True)
    finally:
        lease.release()
    return 0


if __name__ == "__main__":
    sys.exit(main())
