"""Process orchestration for `cbha run` (rclpy-free): start nodes as OS processes, stop them in order.

Each child gets its own session (``start_new_session``), so a Ctrl-C at the terminal reaches only the
orchestrator, which then stops the children in a chosen order (the recorder last, so nothing is lost).
On Linux each child also gets PR_SET_PDEATHSIG = SIGTERM: if the orchestrator itself is killed, its
children do not outlive it. stdout and stderr of a child go to one log file.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

PACKAGE = "cbha_kinematics"
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    """preexec_fn: ask the kernel to SIGTERM this child when its parent dies (Linux only)."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


class DeferredInterrupt:
    """SIGINT / SIGTERM as KeyboardInterrupt, but never raised inside an rclpy (pybind11) call.

    A KeyboardInterrupt raised while pybind11 converts the arguments of `take_message` surfaces as
    ``RuntimeError: Unable to convert call argument '0'`` and skips the clean stop. Inside
    `deferred()` the handler only notes the signal; the interrupt is raised when the block ends.
    """

    def __init__(self) -> None:
        self._depth = 0
        self._pending = False

    def handler(self, _signum: int, _frame: Any) -> None:
        if self._depth:
            self._pending = True
            return
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        self._depth += 1
        try:
            yield
        finally:
            self._depth -= 1
        if self._pending and not self._depth:
            self._pending = False
            raise KeyboardInterrupt


# One per process: a CLI process runs one command.
INTERRUPT = DeferredInterrupt()


def find_executable(name: str) -> str:
    """Path of a node executable: where `ros2 run cbha_kinematics NAME` looks, else on PATH.

    Raises FileNotFoundError naming the executable and where it was looked for.
    """
    looked: list[str] = []
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix

        try:
            candidate = Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE / name
            looked.append(str(candidate.parent))
            if candidate.is_file() and os.access(candidate, os.X_OK):
                return str(candidate)
        except PackageNotFoundError:
            looked.append(f"ament index (package {PACKAGE} not found)")
    except ImportError:
        looked.append("ament index (ament_index_python not importable)")
    found = shutil.which(name)
    if found:
        return found
    looked.append("PATH")
    raise FileNotFoundError(f"executable {name!r} not found in {', '.join(looked)}: build and source env.sh")


@dataclass
class ChildProcess:
    """One named child process whose output goes to ``log_path``."""

    name: str
    argv: list[str]
    log_path: Path
    env: Mapping[str, str] | None = None
    process: subprocess.Popen | None = field(default=None, init=False, repr=False)
    stop_requested: bool = field(default=False, init=False)
    stop_signal: str = field(default="", init=False)
    _log_file: object = field(default=None, init=False, repr=False)

    def start(self) -> None:
        """Start the process (its own session; stdout+stderr -> log_path)."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log_file = open(self.log_path, "wb")  # noqa: SIM115 - closed in wait()/stop()
        self.process = subprocess.Popen(
            self.argv,
            stdout=self._log_file,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=dict(self.env) if self.env is not None else None,
            start_new_session=True,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )

    def set_realtime(self, priority: int) -> str:
        """SCHED_FIFO ``priority`` for the child (as ``chrt -f -p``; threads it creates later inherit it).

        Returns '' on success, else the reason (e.g. no CAP_SYS_NICE); the child keeps running either way.
        """
        if self.process is None or priority <= 0:
            return "not started" if self.process is None else ""
        try:
            os.sched_setscheduler(self.process.pid, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as exc:
            return str(exc)
        return ""

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process else None

    @property
    def returncode(self) -> int | None:
        return self.process.poll() if self.process else None

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def died_unexpectedly(self) -> bool:
        """Exited although nobody asked it to stop."""
        return self.process is not None and not self.stop_requested and self.process.poll() is not None

    def signal(self, signum: int) -> None:
        """Send ``signum`` to the child (only the child: it has its own session, no broad kill)."""
        if self.alive():
            assert self.process is not None
            self.stop_requested = True
            self.stop_signal = signal.Signals(signum).name
            with contextlib.suppress(ProcessLookupError):
                self.process.send_signal(signum)

    def wait(self, timeout_s: float) -> int | None:
        """Wait up to ``timeout_s`` for the exit; the exit code or None if still running."""
        if self.process is None:
            return None
        try:
            code = self.process.wait(timeout=max(0.0, timeout_s))
        except subprocess.TimeoutExpired:
            return None
        self._close_log()
        return code

    def _close_log(self) -> None:
        if self._log_file is not None:
            self._log_file.close()  # type: ignore[attr-defined]
            self._log_file = None

    def tail(self, lines: int = 20) -> str:
        """The last ``lines`` lines of the child's log."""
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


@dataclass
class StopResult:
    """How a child ended: exit code and the strongest signal that was needed."""

    name: str
    returncode: int | None
    signal: str
    clean: bool


def stop_children(
    children: Sequence[ChildProcess], sigint_timeout_s: float = 10.0, sigterm_timeout_s: float = 5.0,
    kill_timeout_s: float = 5.0,
) -> list[StopResult]:
    """Stop ``children`` together: SIGINT, then SIGTERM, then SIGKILL after the timeouts.

    Clean = exited with code 0 after SIGINT (or had already exited with 0).
    """
    results: dict[str, StopResult] = {}
    escalation = ((signal.SIGINT, sigint_timeout_s), (signal.SIGTERM, sigterm_timeout_s),
                  (signal.SIGKILL, kill_timeout_s))
    pending = [c for c in children if c.process is not None]
    for signum, timeout_s in escalation:
        for child in pending:
            if child.alive():
                child.signal(signum)
        deadline = time.monotonic() + timeout_s
        still: list[ChildProcess] = []
        for child in pending:
            code = child.wait(deadline - time.monotonic())
            if code is None:
                still.append(child)
            else:
                sig = child.stop_signal or "none (had exited)"
                results[child.name] = StopResult(child.name, code, sig, code == 0 and signum == signal.SIGINT)
        pending = still
        if not pending:
            break
    for child in pending:
        results[child.name] = StopResult(child.name, child.returncode, "SIGKILL (did not exit)", False)
    return [results[c.name] for c in children if c.name in results]


def stop_in_stages(stages: Iterable[Sequence[ChildProcess]], **timeouts: float) -> list[StopResult]:
    """Stop each stage (a group of children) completely before the next one (e.g. recorder last)."""
    results: list[StopResult] = []
    for stage in stages:
        results.extend(stop_children(stage, **timeouts))
    return results


def child_environment(domain_id: int | None = None, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The orchestrator's environment for a child node: own DDS domain, unbuffered output."""
    env = dict(os.environ if base is None else base)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("PYTHONFAULTHANDLER", "1")  # a crashing child logs its Python stack
    return env


def ros_args(params_files: Sequence[str | os.PathLike[str]], namespace: str | None = None) -> list[str]:
    """``--ros-args --params-file F ... [-r __ns:=NAMESPACE]`` (later files win).

    Parameter overrides go in a file of their own (``write_overrides_file``), last: ``-p node:name:=value``
    matches only a node in the root namespace (the suite's nodes live in /cbha) and a plain
    ``-p name:=value`` (a ``/**`` entry) loses against a node's own section of a params file.
    """
    args = ["--ros-args"]
    for path in params_files:
        args += ["--params-file", str(path)]
    if namespace:
        args += ["-r", f"__ns:={namespace}"]
    return args


def write_overrides_file(path: Path, node: str, overrides: Mapping[str, object]) -> Path:
    """Write ``overrides`` (dotted names -> values) as a params file for ``node`` in any namespace.

    The section is ``/**/<node>``; YAML types the values as ROS reads them (``500.0`` a double,
    ``[0.0, 1.0]`` a double array, ``true`` a bool).
    """
    import yaml

    tree: dict[str, object] = {}
    for dotted, value in overrides.items():
        *parents, leaf = dotted.split(".")
        branch = tree
        for key in parents:
            branch = branch.setdefault(key, {})  # type: ignore[assignment]
        branch[leaf] = list(value) if isinstance(value, tuple) else value  # type: ignore[index]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({f"/**/{node}": {"ros__parameters": tree}}, sort_keys=False))
    return path
