"""Machine-wide unique ROS_DOMAIN_IDs for DDS tests, held by lock files.

Each id ``n`` is owned by whoever holds an exclusive ``fcntl.flock`` on ``<lock dir>/<n>.lock``. The lock
lives as long as the open file: :meth:`DomainLease.release` (fixture teardown) frees it, and so does the
kernel when the holding process dies, so a killed test run leaves no stale ids. Any number of pytest
runs, worktrees and users on one machine therefore never share a domain. Fast DDS accepts ids 0..232;
0 is left to people running the suite by hand (``cbha run`` defaults to it), so tests take 1..232.

An id released less than ``COOLDOWN_S`` ago is taken only when no other is free: the participants of the
test that held it (a SIGKILLed node, or a rig whose goodbye was lost) stay in the DDS graph until their
lease ends (3 s, config/fastdds.xml), and the next test on that id would see them as a second driver or
commander. The release time is the lock file's mtime.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import random
import time
from pathlib import Path

DEFAULT_LOCK_DIR = Path(os.environ.get("CBHA_TEST_DOMAIN_LOCK_DIR", "/tmp/cbha-ros-domains"))
TEST_DOMAIN_IDS = range(1, 233)  # Fast DDS: 0..232 valid with its default port mapping; 0 left free
COOLDOWN_S = 10.0  # > the 3 s participant lease of config/fastdds.xml, with room for a loaded machine


class DomainsExhaustedError(RuntimeError):
    """Every id of the range is held by some other process."""


class DomainLease:
    """Takes unique domain ids one at a time; keeps them until :meth:`release`."""

    def __init__(self, lock_dir: Path = DEFAULT_LOCK_DIR, ids: range = TEST_DOMAIN_IDS) -> None:
        self.lock_dir = lock_dir
        self.ids = ids
        self._held: dict[int, int] = {}  # domain id -> open lock-file descriptor

    def take(self) -> int:
        """A domain id nobody else on this machine holds; raises :class:`DomainsExhaustedError`."""
        self.lock_dir.mkdir(mode=0o1777, parents=True, exist_ok=True)
        candidates = list(self.ids)
        start = random.randrange(len(candidates))  # spread concurrent runs over the range
        ordered = candidates[start:] + candidates[:start]
        now = time.time()
        cooled = [d for d in ordered if now - self._released_at(d) >= COOLDOWN_S]
        for domain in cooled + [d for d in ordered if d not in cooled]:
            if domain in self._held:
                continue
            path = self.lock_dir / f"{domain}.lock"
            try:
                fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o666)  # flock needs no write access
            except PermissionError:  # a lock file another user made unreadable: treat as taken
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            self._held[domain] = fd
            return domain
        raise DomainsExhaustedError(f"every ROS_DOMAIN_ID in {self.ids.start}..{self.ids.stop - 1} is locked "
                               f"under {self.lock_dir} by other processes")

    @property
    def held(self) -> list[int]:
        return list(self._held)

    def _released_at(self, domain: int) -> float:
        try:
            return (self.lock_dir / f"{domain}.lock").stat().st_mtime
        except OSError:
            return 0.0

    def release(self) -> None:
        """Give every id back (closing a descriptor drops its flock), stamping the release time."""
        for domain, fd in self._held.items():
            with contextlib.suppress(OSError):  # another user's lock file: no cooldown for it
                os.utime(self.lock_dir / f"{domain}.lock")
            os.close(fd)
        self._held.clear()
