"""Copy part of a bag into a new one: a time window and/or a subset of topics (e.g. a ≤ 2 MB reference bag).

Messages are copied as recorded (same CDR bytes, log times, types, definitions, offered QoS and
custom_data); the result is a regular rosbag2 v8 MCAP bag written by ``BagWriter``. Pure: no rclpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from cbha_kinematics.bag.reader import _custom_data, open_bag
from cbha_kinematics.bag.writer import BagWriter


@dataclass
class TrimReport:
    source: Path
    target: Path
    message_counts: dict[str, int]
    size_bytes: int

    def summary(self) -> str:
        lines = [
            f"wrote {self.target}: {sum(self.message_counts.values())} messages, "
            f"{self.size_bytes / 1e6:.3f} MB (from {self.source})"
        ]
        lines += [f"  {t}: {n}" for t, n in self.message_counts.items()]
        return "\n".join(lines)


def trim_bag(
    source: str | Path,
    target: str | Path,
    *,
    topics: Sequence[str] | None = None,
    exclude: Sequence[str] = (),
    start_s: float | None = None,
    end_s: float | None = None,
    compression: str = "zstd",
) -> TrimReport:
    """Copy messages with log time in [start_s, end_s] (s after the first message) of the chosen topics."""
    source, target = Path(source), Path(target)
    if start_s is not None and end_s is not None and end_s <= start_s:
        raise ValueError(f"--end ({end_s}) must be after --start ({start_s})")
    if target.exists():
        raise ValueError(f"{target} exists already")
    with open_bag(source) as reader:
        have = {c.topic for c in reader.connections}
        unknown = sorted(set(topics or ()) - have) + sorted(set(exclude) - have)
        if unknown:
            raise ValueError(f"topic(s) {unknown} not in {source} (it has: {', '.join(sorted(have))})")
        conns = [
            c for c in reader.connections if (topics is None or c.topic in topics) and c.topic not in exclude
        ]
        if not conns:
            raise ValueError(f"no topic of {source} left to copy")
        t0 = reader.start_time
        lo = None if start_s is None else t0 + round(start_s * 1e9)
        hi = None if end_s is None else t0 + round(end_s * 1e9) + 1
        with BagWriter(target, compression=compression, custom_data=_custom_data(source)) as w:
            out = {}
            for c in conns:
                out[c.id] = w.add_topic(
                    c.topic, c.msgtype, list(getattr(c.ext, "offered_qos_profiles", []) or [])
                )
            for conn, t_ns, raw in reader.messages(connections=conns, start=lo, stop=hi):
                w.write_connection(out[conn.id], t_ns, raw)
            counts = dict(w.counts)
    size = sum(p.stat().st_size for p in target.iterdir() if p.is_file())
    return TrimReport(source, target, counts, size)
