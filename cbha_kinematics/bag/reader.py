"""Reading rosbag2 bags (MCAP or SQLite, any rosbag2 version rosbags reads) with clear errors.

``bag_info`` summarises a bag (topics, types, counts, time range, custom_data); ``iter_messages`` yields
decoded messages; ``load_run`` extracts the arrays offline validation needs from a cbha run. Pure.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import yaml
from rosbags.highlevel import AnyReader

from cbha_kinematics import names
from cbha_kinematics.bag.errors import (
    BagContentError,
    BagCorruptError,
    BagError,
    BagMetadataError,
    BagNotFoundError,
    BagTruncatedError,
    NotABagError,
)
from cbha_kinematics.bag.typestore import jazzy_typestore
from cbha_kinematics.cdr import tube_lengths_cdr_layout

MCAP_MAGIC = b"\x89MCAP0\r\n"
# Smallest complete MCAP: magic, Header record (9 + 8 bytes for two empty strings), Footer (9 + 20), magic.
MIN_MCAP_SIZE = 8 + 17 + 29 + 8


def read_metadata(bag_dir: Path) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping of ``bag_dir/metadata.yaml``; BagMetadataError if the
    file cannot be read, is not UTF-8, not YAML or not rosbag2 metadata."""
    try:
        text = (bag_dir / "metadata.yaml").read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise BagMetadataError(
            bag_dir, f"metadata.yaml is not UTF-8 text ({exc.reason} at byte {exc.start})"
        ) from exc
    except OSError as exc:
        raise BagMetadataError(bag_dir, f"metadata.yaml cannot be read ({exc.strerror or exc})") from exc
    try:
        meta = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        detail = " ".join(str(exc).split())
        raise BagMetadataError(bag_dir, f"metadata.yaml is not valid YAML: {detail}") from exc
    info = meta.get("rosbag2_bagfile_information") if isinstance(meta, dict) else None
    if not isinstance(info, dict):
        raise BagMetadataError(
            bag_dir, "metadata.yaml is not rosbag2 metadata (no 'rosbag2_bagfile_information')"
        )
    files = info.get("relative_file_paths")
    if files is not None and not (isinstance(files, list) and all(isinstance(f, str) for f in files)):
        raise BagMetadataError(bag_dir, "metadata.yaml: relative_file_paths is not a list of file names")
    custom = info.get("custom_data")
    if custom is not None and not isinstance(custom, dict):
        raise BagMetadataError(bag_dir, "metadata.yaml: custom_data is not a mapping")
    return info


def _check_bag_path(path: Path) -> None:
    if not path.exists():
        raise BagNotFoundError(path)
    if path.is_dir():
        if not (path / "metadata.yaml").exists():
            if any(f.is_file() for f in path.glob("*.mcap")):
                raise BagMetadataError(
                    path, f"metadata.yaml is missing (was the recorder killed?): run `cbha bag repair {path}`"
                )
            raise NotABagError(path, "not a rosbag2 bag directory (no metadata.yaml, no .mcap file)")
        info = read_metadata(path)
        for rel in info.get("relative_file_paths") or []:
            f = path / rel
            if not f.exists():
                raise BagMetadataError(path, f"metadata.yaml lists {rel}, which does not exist")
            if not f.is_file():
                raise NotABagError(f, "is not a file (metadata.yaml lists it as the bag's storage file)")
            if f.suffix == ".mcap":
                _check_mcap_ends(f)
    elif path.suffix == ".mcap":
        _check_mcap_ends(path)


def _check_mcap_ends(f: Path) -> None:
    try:
        with f.open("rb") as fh:
            head = fh.read(8)
            size = fh.seek(0, 2)
            fh.seek(max(0, size - 8))
            tail = fh.read(8)
    except OSError as exc:
        raise NotABagError(f, f"cannot be read ({exc.strerror or exc})") from exc
    if head != MCAP_MAGIC:
        raise NotABagError(f, f"not an MCAP file (starts with {head!r})")
    if size < MIN_MCAP_SIZE or tail != MCAP_MAGIC:
        raise BagTruncatedError(
            f,
            f"MCAP file is truncated (no footer; was the recorder killed?): run `cbha bag repair {f.parent}`",
        )


@contextmanager
def open_bag(path: str | Path) -> Iterator[AnyReader]:
    """An open rosbags AnyReader; every failure becomes a BagError naming the bag and the problem.

    Whatever rosbags raises on damaged data (its own errors, or struct/EOF/Overflow/Memory/Key/Index/
    Unicode/Type errors of a parser reading garbage) becomes BagCorruptError: the input is untrusted.
    """
    path = Path(path)
    _check_bag_path(path)
    store = jazzy_typestore()
    try:
        reader = AnyReader([path], default_typestore=store)
        reader.open()
    except Exception as exc:  # any parser failure on untrusted bytes means a corrupt bag
        raise BagCorruptError(path, f"cannot read as a rosbag2 bag: {_describe(exc)}") from exc
    try:
        yield reader
    except BagError:
        raise
    except OSError as exc:
        if exc.filename is not None:  # about a named file (e.g. a trim target): not the bag's bytes
            raise
        raise BagCorruptError(path, f"read failed, the file is corrupt: {_describe(exc)}") from exc
    except Exception as exc:  # as above, for the messages read in the with-block
        raise BagCorruptError(path, f"read failed, the file is corrupt: {_describe(exc)}") from exc
    finally:
        with suppress(Exception):  # closing a half-open reader of a corrupt file
            reader.close()


def _describe(exc: BaseException) -> str:
    """One line: the exception's type and its message, whitespace collapsed, at most 300 characters."""
    text = " ".join(str(exc).split()) or "no detail"
    return f"{type(exc).__name__}: {text[:300]}{'...' if len(text) > 300 else ''}"


@dataclass
class TopicInfo:
    name: str
    msgtype: str
    message_count: int
    offered_qos: str = ""


@dataclass
class BagInfo:
    """What `cbha bag info` prints."""

    path: Path
    start_ns: int
    end_ns: int
    message_count: int
    topics: list[TopicInfo]
    custom_data: dict[str, str] = field(default_factory=dict)
    storage: str = "mcap"
    size_bytes: int = 0

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) * 1e-9

    def counts(self) -> dict[str, int]:
        return {t.name: t.message_count for t in self.topics}

    def format(self) -> str:
        lines = [
            f"Bag:           {self.path}",
            f"Storage:       {self.storage}  ({self.size_bytes / 1e6:.3f} MB)",
            f"Duration:      {self.duration_s:.3f} s",
            f"Start (ns):    {self.start_ns}",
            f"Messages:      {self.message_count}",
            "Topics:",
        ]
        width = max((len(t.name) for t in self.topics), default=0)
        for t in self.topics:
            lines.append(f"  {t.name:<{width}}  {t.msgtype:<40} {t.message_count:>8}")
        for k, v in sorted(self.custom_data.items()):
            if k != "cbha.parameters_yaml":
                lines.append(f"custom_data {k}: {v}")
        return "\n".join(lines)


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.iterdir() if p.is_file() and not p.name.endswith(".orig"))


def _custom_data(path: Path) -> dict[str, str]:
    if path.is_dir() and (path / "metadata.yaml").is_file():
        return {str(k): str(v) for k, v in (read_metadata(path).get("custom_data") or {}).items()}
    return {}


def bag_info(path: str | Path) -> BagInfo:
    """Summary of a bag, from its index (no message is decoded)."""
    path = Path(path)
    with open_bag(path) as reader:
        topics: dict[str, TopicInfo] = {}
        for c in reader.connections:
            t = topics.setdefault(c.topic, TopicInfo(c.topic, c.msgtype, 0))
            t.message_count += c.msgcount
            qos = getattr(c.ext, "offered_qos_profiles", None)
            if qos:
                t.offered_qos = str(qos)
        return BagInfo(
            path=path,
            start_ns=int(reader.start_time) if reader.message_count else 0,
            end_ns=int(reader.end_time) if reader.message_count else 0,
            message_count=int(reader.message_count),
            topics=list(topics.values()),
            custom_data=_custom_data(path),
            storage="mcap" if any(path.glob("*.mcap")) or path.suffix == ".mcap" else "sqlite3",
            size_bytes=_size(path),
        )


def check_bag(path: str | Path, progress: bool = False) -> dict[str, tuple[int, int]]:
    """Read every message: topic -> (count the index lists, count readable). BagError if they differ."""
    path = Path(path)
    with open_bag(path) as reader:
        listed: dict[str, int] = {}
        for c in reader.connections:
            listed[c.topic] = listed.get(c.topic, 0) + c.msgcount
        readable = dict.fromkeys(listed, 0)
        for conn, _, _ in _with_progress(reader.messages(), sum(listed.values()), progress, "checking"):
            readable[conn.topic] += 1
    result = {t: (listed[t], readable[t]) for t in listed}
    bad = {t: v for t, v in result.items() if v[0] != v[1]}
    if bad:
        lines = ", ".join(f"{t}: {r} of {n} readable" for t, (n, r) in bad.items())
        raise BagCorruptError(
            path, f"{lines}; `cbha bag repair {path}` rebuilds the index from what is readable"
        )
    return result


def iter_messages(
    path: str | Path, topics: Iterable[str] | None = None, progress: bool = False
) -> Iterator[tuple[str, str, int, Any]]:
    """(topic, msgtype, log_time_ns, decoded message) in log-time order."""
    with open_bag(path) as reader:
        wanted = set(topics) if topics is not None else None
        conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
        total = sum(c.msgcount for c in conns)
        messages = reader.messages(connections=conns) if conns else ()
        for conn, t_ns, raw in _with_progress(messages, total, progress, "reading"):
            yield conn.topic, conn.msgtype, t_ns, reader.deserialize(raw, conn.msgtype)


_T = TypeVar("_T")


def _with_progress(items: Iterable[_T], total: int, enabled: bool, desc: str) -> Iterable[_T]:
    """``items`` counted on a tqdm bar when ``enabled`` and ``total`` >= 20000 (the bar closes when they end
    or the loop stops early); else ``items`` themselves (no per-item cost)."""
    if not enabled or total < 20000:
        return items
    return _counted(items, total, desc)


def _counted(items: Iterable[_T], total: int, desc: str) -> Iterator[_T]:
    from tqdm import tqdm

    with tqdm(total=total, desc=desc, unit="msg", leave=False) as bar:
        for item in items:
            bar.update(1)
            yield item


# --- the arrays of one cbha run -----------------------------------------------------------------
def _stamp(msg: Any) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


@dataclass
class Series:
    """Samples of one topic: header stamps [s], log times [s], values (N, k).

    Times are seconds relative to the bag's first log time (RunData.start_ns), computed from integer
    nanoseconds, so they keep ns resolution (absolute epoch seconds in float64 would keep only ~0.2 µs).
    """

    stamp_s: np.ndarray
    log_s: np.ndarray
    values: np.ndarray

    @classmethod
    def empty(cls, width: int) -> Series:
        return cls(np.zeros(0), np.zeros(0), np.zeros((0, width)))

    def __len__(self) -> int:
        return len(self.stamp_s)


@dataclass
class RunData:
    """Everything offline validation uses from a bag (SI units)."""

    path: Path
    measured: Series  # tube lengths [m]
    length_setpoint: Series  # commanded tube lengths [m]
    setpoint: Series  # desired position [m] (3)
    pressures: Series  # chamber pressures [Pa] (n)
    supply_pressure: Series  # supply [Pa] (1)
    ik_status: Series  # columns: code, position_error [m], cycle_period [s], compute_time [s]
    message_counts: dict[str, int]
    start_ns: int
    end_ns: int
    custom_data: dict[str, str]
    types: dict[str, str]
    setpoint_names: list[str] = field(default_factory=list)  # trajectory_name of every setpoint
    tracked: Series = field(default_factory=lambda: Series.empty(3))  # tracked tip position [m] (3)

    @property
    def duration_s(self) -> float:
        return max(0, self.end_ns - self.start_ns) * 1e-9


_EXTRACT = {
    names.LENGTH_MEASURED: ("cbha_msgs/msg/TubeLengths", lambda m: m.lengths),
    names.LENGTH_SETPOINT: ("cbha_msgs/msg/TubeLengths", lambda m: m.lengths),
    names.SETPOINT: (
        "cbha_msgs/msg/TrajectorySetpoint",
        lambda m: (m.position.x, m.position.y, m.position.z),
    ),
    names.PRESSURES: ("cbha_msgs/msg/TubePressures", lambda m: m.pressures),
    names.IK_STATUS: (
        "cbha_msgs/msg/IKStatus",
        lambda m: (m.code, m.position_error, m.cycle_period, m.compute_time),
    ),
    names.TIP_TRACKED: (
        "geometry_msgs/msg/PoseStamped",
        lambda m: (m.pose.position.x, m.pose.position.y, m.pose.position.z),
    ),
}




def decode_tube_lengths(raw: bytes | memoryview) -> tuple[int, np.ndarray] | None:
    """(stamp_ns, lengths) of a little-endian CDR cbha_msgs/TubeLengths, without building a message.

    The two most frequent validation topics are TubeLengths; this is ~10x faster than a generic decode.
    Returns None for anything but plain little-endian CDR (then the generic decoder is used).
    """
    layout = tube_lengths_cdr_layout(raw)
    if layout is None:
        return None
    sec, nsec, _frame_end, n, o = layout
    return sec * 1_000_000_000 + nsec, np.frombuffer(raw, dtype="<f8", count=n, offset=o)


def load_run(path: str | Path, progress: bool = False) -> RunData:
    """Decode the topics validation needs; other topics are only counted (from the index).

    The arm's namespace is the recorder's (custom_data ``cbha.namespace``, default /cbha): a bag of
    ``cbha run --namespace /arm1`` holds /arm1/setpoint, ... (RunData's series are those topics).
    """
    path = Path(path)
    custom_data = _custom_data(path)
    namespace = custom_data.get("cbha.namespace", names.DEFAULT_NAMESPACE)
    suite_name = {names.in_namespace(t, namespace): t for t in _EXTRACT}
    with open_bag(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        counts: dict[str, int] = {}
        for c in reader.connections:
            counts[c.topic] = counts.get(c.topic, 0) + c.msgcount
        for full, topic in suite_name.items():
            msgtype = _EXTRACT[topic][0]
            if full in types and types[full] != msgtype:
                raise BagContentError(path, f"topic {full} has type {types[full]}, expected {msgtype}")
        conns = [c for c in reader.connections if c.topic in suite_name]
        stamps: dict[str, list[int]] = {t: [] for t in _EXTRACT}
        logs: dict[str, list[int]] = {t: [] for t in _EXTRACT}
        values: dict[str, list[Any]] = {t: [] for t in _EXTRACT}
        supply: list[float] = []
        setpoint_names: list[str] = []
        deserialize = reader.deserialize
        messages = reader.messages(connections=conns) if conns else ()  # [] would mean all
        for conn, t_ns, raw in _with_progress(messages, sum(c.msgcount for c in conns), progress, "decoding"):
            topic = suite_name[conn.topic]
            fast = decode_tube_lengths(raw) if conn.msgtype == "cbha_msgs/msg/TubeLengths" else None
            if fast is not None:
                stamps[topic].append(fast[0])
                logs[topic].append(t_ns)
                values[topic].append(fast[1])
                continue
            msg: Any = deserialize(raw, conn.msgtype)  # its class is known only at run time (msgtype)
            stamps[topic].append(_stamp(msg))
            logs[topic].append(t_ns)
            values[topic].append(_EXTRACT[topic][1](msg))
            if topic == names.PRESSURES:
                supply.append(msg.supply_pressure)
            elif topic == names.SETPOINT:
                setpoint_names.append(msg.trajectory_name)
        for full, topic in suite_name.items():
            if full in counts and len(stamps[topic]) != counts[full]:
                raise BagCorruptError(
                    path,
                    f"read {len(stamps[topic])} of the {counts[full]} messages the index lists on "
                    f"{full}: the file is corrupt (`cbha bag repair {path}` keeps the readable records)",
                )
        start = int(reader.start_time) if reader.message_count else 0
        end = int(reader.end_time) if reader.message_count else 0

    def series(topic: str, width: int) -> Series:
        if not stamps[topic]:
            return Series.empty(width)
        try:
            vals = np.asarray(values[topic], dtype=float).reshape(len(stamps[topic]), -1)
        except ValueError as exc:
            raise BagContentError(path, f"{topic} messages have inconsistent array sizes: {exc}") from exc
        stamp = (np.asarray(stamps[topic], dtype=np.int64) - start) * 1e-9
        return Series(stamp, (np.asarray(logs[topic], dtype=np.int64) - start) * 1e-9, vals)

    pressures = series(names.PRESSURES, 6)
    return RunData(
        path=path,
        measured=series(names.LENGTH_MEASURED, 6),
        length_setpoint=series(names.LENGTH_SETPOINT, 6),
        setpoint=series(names.SETPOINT, 3),
        pressures=pressures,
        supply_pressure=Series(
            pressures.stamp_s, pressures.log_s, np.asarray(supply, dtype=float).reshape(-1, 1)
        ),
        ik_status=series(names.IK_STATUS, 4),
        message_counts=counts,
        start_ns=start,
        end_ns=end,
        custom_data=custom_data,
        types=types,
        setpoint_names=setpoint_names,
        tracked=series(names.TIP_TRACKED, 3),
    )


def geometry_parameters(run: RunData) -> dict[str, Any] | None:
    """The run's geometry.* parameters stored by the recorder (custom_data 'cbha.geometry'), or None."""
    text = run.custom_data.get("cbha.geometry")
    if not text:
        return None
    try:
        params = json.loads(text)
    except json.JSONDecodeError as exc:
        raise BagContentError(run.path, f"custom_data cbha.geometry is not JSON: {exc}") from exc
    if not isinstance(params, dict):
        raise BagContentError(run.path, "custom_data cbha.geometry must be a JSON object")
    return params
