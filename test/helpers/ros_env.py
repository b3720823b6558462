"""Helpers for tests that run ROS processes: domain ids, child-process environment, graph waits."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]
# Every child a test starts carries this mark (the pytest process's pid), so conftest can find the ones a
# module left running, even after they were re-parented to init (``leftover_children``).
TEST_RUN_MARK = "CBHA_TEST_RUN"


def child_env(domain_id: int, **extra: str) -> dict[str, str]:
    """Environment for a child ROS process on its own DDS domain, loopback discovery only."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    env[TEST_RUN_MARK] = str(os.getpid())
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "test"), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.update(extra)
    return env


def spawn(cmd: list[str], domain_id: int, log_path: Path, **extra: str) -> subprocess.Popen:
    """Start a child process whose stdout+stderr go to ``log_path`` (the child holds its own descriptor)."""
    with open(log_path, "wb") as log:
        return subprocess.Popen(cmd, env=child_env(domain_id, **extra), stdout=log, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen, timeout_s: float = 5.0) -> int:
    """SIGINT, then SIGKILL after ``timeout_s``; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)
    return proc.returncode


def wait_until(
    predicate: Callable[[], bool], timeout_s: float, spin: Callable[[], None] | None = None
) -> bool:
    """Poll ``predicate`` (calling ``spin`` between polls) until true or ``timeout_s`` passes."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        if spin is not None:
            spin()
        else:
            time.sleep(0.02)
    return predicate()


def read_until(proc: subprocess.Popen, marker: str, timeout_s: float = 60.0, exact: bool = False
               ) -> list[str]:
    """Lines of ``proc``'s text stdout up to and including the first holding ``marker`` (``exact``: the
    first that is ``marker``, surrounding white space aside); AssertionError (with what was read) if it
    does not come within ``timeout_s`` or stdout ends first."""
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if (line.strip() == marker) if exact else (marker in line):
            return lines
    raise AssertionError(f"no {marker!r} within {timeout_s:g} s:\n{''.join(lines)}")


def close_node(rclpy: Any, context: Any, executor: Any, node: Any, thread: threading.Thread) -> None:
    """Stop a test node spun by ``thread`` (a loop while ``context.ok()``) and take it out of the graph:
    context shut down (the loop ends), thread joined, executor shut down, node destroyed."""
    rclpy.try_shutdown(context=context)
    thread.join(timeout=5)
    executor.shutdown(timeout_sec=1.0)
    node.destroy_node()


def leftover_children(mark: str | None = None) -> list[tuple[int, str]]:
    """(pid, command line) of every live process but this one whose environment carries ``mark``
    (default: this pytest run's ``TEST_RUN_MARK``). Linux /proc; processes of other users are skipped."""
    needle = f"{TEST_RUN_MARK}={mark or os.getpid()}".encode()
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if needle not in (entry / "environ").read_bytes().split(b"\0"):
                continue
            if (entry / "stat").read_text().rsplit(")", 1)[1].split()[0] == "Z":  # a zombie: exited
                continue
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:  # gone meanwhile, or not ours
            continue
        found.append((int(entry.name), cmdline))
    return found


PYTHON = sys.executable
