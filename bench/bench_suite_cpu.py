"""CPU of the node suite: CPU-seconds per second of every node process of a `cbha run` at default rates.

Starts ``cbha run`` (all five nodes, recording included, config/cbha.yaml), waits until the trajectory has
started plus a warm-up, then samples utime + stime of every node process from /proc/<pid>/stat over a
steady window (``--seconds``; the paper's 12 s circle by default, its duration is stretched to cover the
window). Prints CPU-s/s per node and the total (target <= 0.5), the busiest threads per node
(``--threads``), fk_node's CPU per input (its CPU over the window / the measured-length messages it
received in that window; target <= 0.15 ms), the achieved rate of every topic in the same window (from the
recorded bag's log times: the proof of "same rates"), and the load average.

    python bench/bench_suite_cpu.py [--mode both|composed|separate] [--seconds 10] [--warmup 2] [--repeat 1]
                                    [--threads] [--graph] [--keep]

``cbha run`` composes driver, fk, ik and trajectory into one process (suite_node) by default; ``--mode both``
(the default) measures that and ``cbha run --separate`` (one process per node) one after the other, so the
two totals come from one run of this script. fk_node's CPU per input needs its own process: separate only.

The `cbha run` orchestrator (which watches the tip error over DDS) is not a node; its CPU is printed apart.
On a machine shared with other work, CPU time per message rises with the load (cache, migrations):
compare figures from one run of this script, or runs at a similar load average.
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
NODES = ("recorder_node", "driver_node", "ik_node", "fk_node", "trajectory_node")
COMPOSED = ("recorder_node", "suite_node")  # cbha run's default: the recorder and one control process
TARGET_TOTAL_CPU_S_PER_S = 0.5
TARGET_FK_CPU_PER_INPUT_S = 0.15e-3
MEASURED_TOPIC = "/cbha/tube_lengths/measured"
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int, task: int | None = None) -> float:
    """utime + stime of a process (or one of its threads) [s] from /proc; NaN once it is gone."""
    path = f"/proc/{pid}/task/{task}/stat" if task is not None else f"/proc/{pid}/stat"
    try:
        fields = Path(path).read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK
    except (OSError, ValueError, IndexError):
        return math.nan


def thread_cpu(pid: int) -> dict[str, float]:
    """Thread name (comm, with its tid) -> CPU seconds, for every thread of ``pid``."""
    result = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return result
    for tid in tids:
        try:
            comm = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
        except OSError:
            continue
        result[f"{comm}[{tid}]"] = cpu_seconds(pid, int(tid))
    return result


def node_pids(parent: int) -> dict[str, int]:
    """Node name -> pid of the children of ``parent`` (the `cbha run` process) whose command runs a node."""
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            if ppid != parent:
                continue
            argv = Path(f"/proc/{entry}/cmdline").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        for arg in argv[:3]:
            name = os.path.basename(arg.decode(errors="replace"))
            if name in NODES or name in COMPOSED:
                found[name] = int(entry)
    return found


def topic_rates(bag_dir: Path, start_ns: int, end_ns: int) -> dict[str, float]:
    """Messages per second of every topic with a log time in [start_ns, end_ns) (the mcap library)."""
    from mcap.reader import make_reader

    counts: collections.Counter[str] = collections.Counter()
    for path in sorted(bag_dir.glob("*.mcap")):
        with open(path, "rb") as f:
            for _schema, channel, _message in make_reader(f).iter_messages(
                starting_at=start_ns, ending_before=end_ns
            ):
                counts[channel.topic] += 1
    seconds = (end_ns - start_ns) * 1e-9
    return {topic: n / seconds for topic, n in sorted(counts.items())}


class GraphProbe:
    """A node of this process in the run's domain that reads the DDS graph (no subscriptions of its own)."""

    def __init__(self) -> None:
        import rclpy

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("bench_graph_probe", context=self.context)

    def endpoints(self, topic: str) -> tuple[list[str], list[str]]:
        """(publisher node names, subscriber node names) of ``topic``, this probe excluded."""
        pubs = [i.node_name for i in self.node.get_publishers_info_by_topic(topic)]
        subs = [i.node_name for i in self.node.get_subscriptions_info_by_topic(topic)]
        return pubs, [n for n in subs if n != self.node.get_name()]

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


class StaticGraph:
    """The endpoints read by a GraphProbe while the run was up (the run ends before the rates are known)."""

    def __init__(self, endpoints: dict[str, tuple[list[str], list[str]]]) -> None:
        self._endpoints = endpoints

    def endpoints(self, topic: str) -> tuple[list[str], list[str]]:
        return self._endpoints.get(topic, ([], []))


def names_recorded() -> list[str]:
    """The topics a `cbha run` records (the suite's namespace is the default one)."""
    sys.path.insert(0, str(REPO))
    from cbha_kinematics.names import RECORDED_TYPES

    return list(RECORDED_TYPES)


def print_deliveries(probe: GraphProbe | StaticGraph, rates: dict[str, float]) -> None:
    """Per topic its readers; per node the messages published, the deliveries they make and the messages
    received, per second (a topic's rate from the bag times its readers in the graph)."""
    published: collections.Counter[str] = collections.Counter()
    delivered: collections.Counter[str] = collections.Counter()
    received: collections.Counter[str] = collections.Counter()
    print("deliveries (topic rate x readers in the DDS graph):")
    total = 0.0
    for topic, rate in rates.items():
        pubs, subs = probe.endpoints(topic)
        total += rate * len(subs)
        print(f"  {topic:<34} {rate:>7.1f} Hz x {len(subs)} = {rate * len(subs):>7.1f}/s  "
              f"({', '.join(pubs)} -> {', '.join(subs)})")
        for p in set(pubs):
            published[p] += rate / len(pubs)
            delivered[p] += rate * len(subs) / len(pubs)
        for n in subs:
            received[n] += rate
    print(f"  {'total':<34} {total:>24.1f}/s")
    print(f"{'node':<16} {'published/s':>12} {'delivered/s':>12} {'received/s':>11}")
    for n in (*NODES, "cbha_run"):
        print(f"{n:<16} {published[n]:>12.1f} {delivered[n]:>12.1f} {received[n]:>11.1f}")


def measure(seconds: float, warmup: float, threads: bool, keep: bool, extra: list[str],
            graph: bool = False, composed: bool = False) -> int:
    processes = COMPOSED if composed else NODES
    work = Path(tempfile.mkdtemp(prefix="bench_suite_cpu_"))
    name = "suite_cpu"
    cbha = shutil.which("cbha")
    if cbha is None:
        raise SystemExit("cbha not on PATH: `bash scripts/setup.sh && source ./env.sh`")
    # The circle's duration is stretched so that the whole window falls inside the trajectory.
    duration = max(12.0, warmup + seconds + 1.0)
    argv = [cbha, "run", "--name", name, "--bags-dir", str(work / "bags"), "--log-dir", str(work / "log"),
            "--approach", "0", "--settle", "0.5", "--duration", f"{duration:.1f}",
            "--set", f"trajectory_node:trajectory.circle.duration_s={duration:.1f}", *extra,
            *([] if composed else ["--separate"])]
    run = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           cwd=REPO, start_new_session=True)
    started = threading.Event()
    output: list[str] = []

    def read_output() -> None:
        assert run.stdout is not None
        for line in run.stdout:
            output.append(line)
            if line.strip().startswith("started "):
                started.set()

    reader = threading.Thread(target=read_output, daemon=True)
    reader.start()
    code = 1
    probe = None
    try:
        # While the suite starts (rclpy's import and discovery take seconds; they must not shift the window,
        # which ends 1 s before the trajectory): it subscribes to nothing and publishes nothing.
        probe = GraphProbe() if graph else None
        if not started.wait(120.0):
            raise SystemExit("cbha run did not start the trajectory:\n" + "".join(output))
        time.sleep(warmup)
        pids = node_pids(run.pid)
        missing = [n for n in processes if n not in pids]
        if missing:
            raise SystemExit(f"node processes not found: {missing}")
        load_before = os.getloadavg()
        before = {n: cpu_seconds(p) for n, p in pids.items()}
        before_threads = {n: thread_cpu(p) for n, p in pids.items()} if threads else {}
        before_run = cpu_seconds(run.pid)
        t0_ns, t0 = time.time_ns(), time.monotonic()
        time.sleep(seconds)
        after = {n: cpu_seconds(p) for n, p in pids.items()}
        after_threads = {n: thread_cpu(p) for n, p in pids.items()} if threads else {}
        after_run = cpu_seconds(run.pid)
        elapsed, t1_ns = time.monotonic() - t0, time.time_ns()
        load_after = os.getloadavg()
        endpoints = {t: probe.endpoints(t) for t in names_recorded()} if probe else {}
        run.wait(duration + 60.0)
        reader.join(5.0)
        if run.returncode != 0:
            print("".join(output))
            raise SystemExit(f"cbha run exited {run.returncode}")

        gone = [n for n in processes if math.isnan(after[n])]
        if gone:
            print("".join(output))
            raise SystemExit(f"node processes ended during the window: {gone}")
        rates = topic_rates(work / "bags" / name, t0_ns, t1_ns)
        per_node = {n: (after[n] - before[n]) / elapsed for n in processes}
        total = sum(per_node.values())
        print(f"node CPU of `cbha run` (default rates, recording on), window {elapsed:.1f} s after "
              f"{warmup:g} s warm-up; load average {load_before[0]:.2f} -> {load_after[0]:.2f} on "
              f"{os.cpu_count()} CPUs")
        print(f"{'node':<16} {'CPU-s/s':>8}")
        for n in processes:
            print(f"{n:<16} {per_node[n]:>8.3f}")
        verdict = "met" if total <= TARGET_TOTAL_CPU_S_PER_S else "NOT met"
        print(f"{'total':<16} {total:>8.3f}   (target <= {TARGET_TOTAL_CPU_S_PER_S:g}: {verdict})")
        print(f"{'(cbha run)':<16} {(after_run - before_run) / elapsed:>8.3f}   orchestrator, not a node")
        inputs = rates.get(MEASURED_TOPIC, 0.0) * elapsed
        if inputs and "fk_node" in processes:
            fk_per_input = (after["fk_node"] - before["fk_node"]) / inputs
            verdict = "met" if fk_per_input <= TARGET_FK_CPU_PER_INPUT_S else "NOT met"
            print(f"fk_node CPU per input: {fk_per_input * 1e3:.3f} ms ({inputs:.0f} inputs on "
                  f"{MEASURED_TOPIC}; all of fk_node's CPU, markers and diagnostics included; target <= "
                  f"{TARGET_FK_CPU_PER_INPUT_S * 1e3:g} ms: {verdict})")
        print("achieved topic rates in the window (recorded bag, log time):")
        for topic, rate in rates.items():
            print(f"  {topic:<34} {rate:>7.1f} Hz")
        if probe is not None:
            print_deliveries(StaticGraph(endpoints), rates)
        if threads:
            print("busiest threads (CPU-s/s):")
            for n in processes:
                used = {t: (after_threads[n].get(t, math.nan) - c) / elapsed
                        for t, c in before_threads[n].items()}
                top = sorted(((v, t) for t, v in used.items() if v > 0.002), reverse=True)[:6]
                print(f"  {n:<16} " + ", ".join(f"{t} {v:.3f}" for v, t in top))
        code = 0
    finally:
        if probe is not None:
            probe.close()
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGINT)
            try:
                run.wait(30.0)
            except subprocess.TimeoutExpired:
                os.killpg(run.pid, signal.SIGKILL)
        if keep or code:
            print(f"bag and node logs kept in {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)
    return code


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="sampling window [s]")
    parser.add_argument("--warmup", type=float, default=2.0, help="wait after the trajectory starts [s]")
    parser.add_argument("--repeat", type=int, default=1, help="number of runs (each prints its figures)")
    parser.add_argument("--threads", action="store_true", help="also print the busiest threads per node")
    parser.add_argument("--graph", action="store_true",
                        help="also print the readers per topic and each node's deliveries per second")
    parser.add_argument("--keep", action="store_true", help="keep the bag and the node logs")
    parser.add_argument("--mode", choices=("composed", "separate", "both"), default="both",
                        help="composed: cbha run's default (driver, fk, ik, trajectory in one process, "
                             "suite_node); separate: cbha run --separate, one process per node (per-node "
                             "figures, fk_node per input); both (default): one after the other")
    parser.add_argument("--set", action="append", default=[], metavar="NODE:NAME=VALUE",
                        help="parameter override passed to cbha run (repeatable)")
    args = parser.parse_args(argv)
    extra = [a for s in args.set for a in ("--set", s)]
    code = 0
    modes = ("composed", "separate") if args.mode == "both" else (args.mode,)
    for i in range(args.repeat):
        for mode in modes:
            if i or mode != modes[0]:
                print()
            print(f"--- {mode}: `cbha run{'' if mode == 'composed' else ' --separate'}`")
            code |= measure(args.seconds, args.warmup, args.threads, args.keep, extra, args.graph,
                            mode == "composed")
    return code


if __name__ == "__main__":
    sys.exit(main())
