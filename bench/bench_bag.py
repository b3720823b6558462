"""Bag figures (printed, not asserted): writer throughput, bag size, read and validate time of a 60 s run.

Targets (issue 5): writer >= 50,000 msgs/s; `cbha validate` on a 60 s bag <= 5 s.
Run: python bench/bench_bag.py [--duration 60]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="synthetic run length [s]")
    parser.add_argument("--no-live", action="store_true", help="skip the live DDS recording figures")
    args = parser.parse_args()

    from cbha_kinematics.bag.plots import write_plots
    from cbha_kinematics.bag.reader import load_run
    from cbha_kinematics.bag.synthetic import SUITE_RATES, synthetic_run
    from cbha_kinematics.bag.validate import validate_bag
    from cbha_kinematics.bag.writer import BagWriter, qos_profile

    rate = sum(SUITE_RATES.values())
    print(
        f"synthetic run: {args.duration:.0f} s at the suite's rates "
        f"({rate:.0f} msgs/s, {len(SUITE_RATES)} topics)"
    )
    t = time.perf_counter()
    items = list(synthetic_run(args.duration, lag_s=0.03, offset_m=(0.0, 0.0, 0.001)))
    print(f"  generated {len(items)} messages (serialized CDR) in {time.perf_counter() - t:.2f} s")

    with tempfile.TemporaryDirectory() as tmp:
        for compression in ("zstd", "none"):
            bag = Path(tmp) / f"run_{compression}"
            t = time.perf_counter()
            with BagWriter(bag, compression=compression) as w:
                conns = {}
                for topic, msgtype, _, _ in items:
                    if topic not in conns:
                        conns[topic] = w.add_topic(topic, msgtype, [qos_profile(depth=10)])
                t_write = time.perf_counter()
                for topic, _, t_ns, data in items:
                    w.write_connection(conns[topic], t_ns, data)
                t_written = time.perf_counter()
            t_closed = time.perf_counter()
            size = sum(p.stat().st_size for p in bag.iterdir())
            print(
                f"writer ({compression:>4}, 256 KiB / 0.5 s chunks): "
                f"{len(items) / (t_written - t_write):,.0f} msgs/s write(), "
                f"{len(items) / (t_closed - t):,.0f} msgs/s incl. open+close; bag {size / 1e6:.2f} MB "
                f"({size / len(items):.0f} B/msg)"
            )

        bag = Path(tmp) / "run_zstd"
        t = time.perf_counter()
        run = load_run(bag)
        t_load = time.perf_counter() - t
        print(
            f"load_run (decode the validation topics, {len(run.measured) + len(run.setpoint)} + others): "
            f"{t_load:.2f} s"
        )
        t = time.perf_counter()
        report = validate_bag(bag)
        t_val = time.perf_counter() - t
        t = time.perf_counter()
        write_plots(validate_bag(bag), Path(tmp) / "plots")
        t_plots = time.perf_counter() - t
        print(
            f"validate_bag: {t_val:.2f} s (with 5 PNG plots: {t_plots:.2f} s); mean error "
            f"{report.mean_error_m * 1e3:.3f} mm, lag found {report.tracking_lag_s * 1e3:.0f} ms "
            "(30 ms built in)"
        )
        t = time.perf_counter()
        proc = subprocess.run(
            ["cbha", "validate", str(bag), "--plots", str(Path(tmp) / "plots_cli")],
            capture_output=True,
            text=True,
        )
        t_cli = time.perf_counter() - t
        print(
            f"`cbha validate BAG --plots DIR` wall time (process start, imports, table, plots): {t_cli:.2f} s"
            f"{'' if proc.returncode == 0 else ' (FAILED: ' + proc.stderr.strip() + ')'}"
        )
        if not args.no_live:
            live_recording(Path(tmp))
    return 0


def live_recording(tmp: Path, rates: tuple[float, ...] = (1.0, 2.0, 4.0), domain: int = 79) -> None:
    """recorder_node recording `cbha replay` of a 5 s suite-rate bag at 1x, 2x, 4x speed (two processes).

    Prints, per speed: messages published, recorded, missing at the start of a topic (DDS late matching,
    not throughput) and missing after a topic's first recorded message (= recorder loss).
    """
    import os
    import signal

    from rosbags.highlevel import AnyReader

    from cbha_kinematics.bag.synthetic import synthetic_run, write_bag

    src = tmp / "live_src"
    items = list(synthetic_run(5.0))
    write_bag(src, items)
    want: dict[str, list[bytes]] = {}
    for topic, _, _, data in items:
        want.setdefault(topic, []).append(data)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    print(f"live recording (recorder_node <- cbha replay, ROS_DOMAIN_ID={domain}, {len(items)} messages):")
    for rate in rates:
        out = tmp / f"live_{rate:g}x"
        rec = subprocess.Popen(
            ["recorder_node", "--ros-args", "-p", f"bag_path:={out}"],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(2.5)
        play = subprocess.run(
            [
                "cbha",
                "replay",
                str(src),
                "--rate",
                str(rate),
                "--wait-for-subscribers",
                "20",
                "--delay",
                "1.5",
            ],
            env=env,
            capture_output=True,
            text=True,
        )
        time.sleep(0.5)
        rec.send_signal(signal.SIGINT)
        rec.wait(30)
        got: dict[str, list[bytes]] = {}
        with AnyReader([out]) as r:
            for conn, _, raw in r.messages():
                got.setdefault(conn.topic, []).append(bytes(raw))
        start_missing = gaps = 0
        for topic, msgs in want.items():
            index = {m: i for i, m in enumerate(msgs)}
            # DDS pads payloads to a multiple of 4 bytes: match on the original length.
            pos = [i for d in got.get(topic, []) if (i := _find(index, msgs, d)) is not None]
            first = pos[0] if pos else len(msgs)
            start_missing += first
            gaps += (len(msgs) - first) - len(pos)
        recorded = sum(map(len, got.values()))
        print(
            f"  {rate:g}x ({rate * len(items) / 5.0:,.0f} msgs/s): published {len(items)}, "
            f"recorded {recorded}; "
            f"missing at topic starts {start_missing} (discovery), missing after {gaps} (loss)"
            f"{'' if play.returncode == 0 else ' replay FAILED: ' + play.stderr.strip()}"
        )


def _find(index: dict[bytes, int], msgs: list[bytes], data: bytes) -> int | None:
    """Position of a received payload among the originals (DDS may have padded it by 1-3 bytes)."""
    if data in index:
        return index[data]
    for cut in (1, 2, 3):
        if data[:-cut] in index:
            return index[data[:-cut]]
    return None


if __name__ == "__main__":
    sys.exit(main())
