"""CPU of `cbha view` next to a running suite (issue 9 target: <= 0.1 CPU-s/s); figures printed only.

Starts ``cbha run`` (the paper's circle, looping; all nodes at default rates; no recorder) and ``cbha view``
on a free port, subscribes a Foxglove WebSocket client (subprotocol foxglove.sdk.v1, ``websockets``) to every
channel the view advertises, waits until scenes arrive at >= 10 per second (the suite is up) and ``--warmup``
s more, and samples the view process's utime + stime over ``--seconds``.
Prints the view's CPU-s/s, the scene messages per second the client received, and the load average.

    python bench/bench_view.py [--seconds 10] [--warmup 4]       (BENCH=view make bench)
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time

from bench_suite_cpu import cpu_seconds
from websockets.sync.client import connect


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--warmup", type=float, default=4.0)
    a = ap.parse_args(argv)
    port = free_port()
    # The looping circle, for longer than the bench needs (stopped at the end): every input at its rate.
    run = subprocess.Popen(["cbha", "run", "--duration", "600", "--set", "trajectory_node:loop=true",
                            "--no-recorder"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    view = subprocess.Popen([sys.executable, "-m", "cbha_kinematics.cli.main", "view", "--port", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    scene_times: list[float] = []
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=2,
                             legacy=True)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        channels: dict[int, str] = {}
        t_end = time.monotonic() + 5
        while time.monotonic() < t_end and len(channels) < 3:
            msg = ws.recv(timeout=5)
            if isinstance(msg, str) and json.loads(msg)["op"] == "advertise":
                channels |= {c["id"]: c["topic"] for c in json.loads(msg)["channels"]}
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": cid, "channelId": cid} for cid in channels]}))
        scene_id = next(c for c, t in channels.items() if t.endswith("/scene"))

        def consume() -> None:
            try:
                for msg in ws:
                    if isinstance(msg, bytes) and int.from_bytes(msg[1:5], "little") == scene_id:
                        scene_times.append(time.monotonic())
            except Exception:  # the connection closes at the end
                pass

        threading.Thread(target=consume, daemon=True).start()
        deadline = time.monotonic() + 180  # the suite's start-up takes long on a loaded machine
        while sum(1 for t in scene_times if t > time.monotonic() - 1.0) < 10:
            if time.monotonic() > deadline:
                raise SystemExit("no steady scene stream within 180 s (is the suite up?)")
            time.sleep(0.5)
        time.sleep(a.warmup)
        t0, c0 = time.monotonic(), cpu_seconds(view.pid)
        time.sleep(a.seconds)
        t1, c1 = time.monotonic(), cpu_seconds(view.pid)
        scenes = sum(1 for t in scene_times if t0 <= t <= t1)
        per_scene_ms = (c1 - c0) / max(scenes, 1) * 1e3
        print(f"cbha view: {(c1 - c0) / (t1 - t0):.3f} CPU-s/s (target <= 0.1) over {t1 - t0:.1f} s, "
              f"client received {scenes / (t1 - t0):.1f} scene msgs/s ({per_scene_ms:.2f} ms CPU per scene, "
              f"{per_scene_ms * 20e-3:.3f} CPU-s/s at the full 20 Hz); load average {os.getloadavg()[0]:.2f}")
        ws.close()
    finally:
        for p in (view, run):
            p.send_signal(2)
        for p in (view, run):
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
    return 0


if __name__ == "__main__":
    sys.exit(main())
