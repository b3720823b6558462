"""Where a recording's memory goes: BagWriter driven with the suite's topic mix, chunk after chunk, as fast
as it runs (printed, not asserted; the bound itself is asserted by test/test_bag_writer_memory.py).

Each chunk holds ``--chunk-age-s`` of the suite's messages (bag/synthetic.py's rates and payloads, the
optional tracked tip left out) and is closed with ``BagWriter.flush()``, as the recorder closes one every
``max_chunk_age_s`` (0.5 s). 3600 chunks are the 30 minutes of the soak. Printed: the Python heap the
writer holds (tracemalloc) after the warm-up and at the end, per chunk, the allocation sites that grew, and
the process RSS (``--no-tracemalloc`` for RSS without tracemalloc's own overhead).

    python bench/bench_bag_memory.py [--chunks 3600] [--chunk-age-s 0.5] [--no-tracemalloc]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--chunks", type=int, default=3600, help="chunks to write (3600 = 30 min at 0.5 s)")
    parser.add_argument("--chunk-age-s", type=float, default=0.5, help="suite time per chunk [s]")
    parser.add_argument("--warmup-chunks", type=int, default=100)
    parser.add_argument("--compression", default="zstd", choices=("zstd", "none"))
    parser.add_argument("--no-tracemalloc", action="store_true", help="RSS only")
    parser.add_argument("--top", type=int, default=8, help="allocation sites to print")
    args = parser.parse_args(argv)

    from cbha_kinematics import names
    from cbha_kinematics.bag.synthetic import SUITE_RATES, synthetic_run
    from cbha_kinematics.bag.writer import BagWriter, qos_profile

    rates = {t: hz for t, hz in SUITE_RATES.items() if t not in names.OPTIONAL_TOPICS}
    template = list(synthetic_run(args.chunk_age_s, rates=rates))
    t0 = template[0][2]
    period_ns = round(args.chunk_age_s * 1e9)
    print(f"{args.chunks} chunks of {args.chunk_age_s:g} s: {len(template)} messages each "
          f"({len(template) / args.chunk_age_s:.0f} msgs/s, {len(rates)} topics), {args.compression}")
    trace = not args.no_tracemalloc
    with tempfile.TemporaryDirectory() as tmp:
        if trace:
            tracemalloc.start(4)
        w = BagWriter(Path(tmp) / "mem", compression=args.compression,
                      max_chunk_age_s=1e9).open()  # chunks closed here, by flush(), not by the wall clock
        conns = {topic: w.add_topic(topic, msgtype, [qos_profile(depth=10)])
                 for topic, msgtype, _, _ in template}
        rows = [(conns[topic], t_ns - t0, data) for topic, _, t_ns, data in template]
        heap0 = rss0 = 0.0
        snap0 = None
        t_start = time.perf_counter()
        for k in range(args.chunks):
            base = t0 + k * period_ns
            for conn, dt, data in rows:
                w.write_connection(conn, base + dt, data)
            w.flush()
            if k + 1 == args.warmup_chunks:
                rss0 = rss_mb()
                if trace:
                    heap0 = tracemalloc.get_traced_memory()[0]
                    snap0 = tracemalloc.take_snapshot()
        n = args.chunks - args.warmup_chunks
        rss1 = rss_mb()
        elapsed = time.perf_counter() - t_start
        print(f"written in {elapsed:.1f} s ({args.chunks * len(rows) / elapsed:,.0f} msgs/s"
              f"{', tracemalloc on' if trace else ''})")
        if trace:
            heap1 = tracemalloc.get_traced_memory()[0]
            snap1 = tracemalloc.take_snapshot()
            assert snap0 is not None
            print(f"Python heap (tracemalloc) after {args.warmup_chunks} chunks {heap0 / 1e6:.2f} MB, after "
                  f"{args.chunks} {heap1 / 1e6:.2f} MB: {(heap1 - heap0) / 1e6:+.2f} MB, "
                  f"{(heap1 - heap0) / n:.0f} B per chunk")
            stats = snap1.compare_to(snap0, "lineno")
            print(f"allocation sites that grew most over the last {n} chunks:")
            for s in stats[: args.top]:
                frame = s.traceback[0]
                where = f"{Path(frame.filename).parent.name}/{Path(frame.filename).name}:{frame.lineno}"
                print(f"  {s.size_diff / 1e6:+8.3f} MB {s.count_diff:+8d} blocks  {where}")
        print(f"RSS after {args.warmup_chunks} chunks {rss0:.1f} MB, after {args.chunks} {rss1:.1f} MB: "
              f"{rss1 - rss0:+.2f} MB ({(rss1 - rss0) * 1e6 / n:.0f} B per chunk)")
        t = time.perf_counter()
        w.close()
        print(f"close (summary) {time.perf_counter() - t:.2f} s; bag "
              f"{w.mcap_path.stat().st_size / 1e6:.1f} MB")
        if trace:
            tracemalloc.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
