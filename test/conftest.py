"""Shared fixtures. DDS isolation: every test that talks DDS takes its ROS_DOMAIN_ID(s) from here.

``ros_domain``            one machine-wide unique id for this test (released at teardown)
``ros_domains``           a factory: ``ros_domains()`` returns another unique id, as many as the test needs
``module_ros_domains``    the same factory for module-scoped fixtures (ids held until the module ends)
``arm``                   a whole suite (`cbha run --hold`) and a command client, shared by a module's tests

The ids are locked with ``fcntl.flock`` on files in /tmp/cbha-ros-domains/ (``helpers/domains.py``), so
concurrent pytest runs on one machine (other worktrees, other users) never share a domain. Pass the id to
the child processes (``helpers.ros_env.child_env(domain)``) and to in-process rclpy
(``rclpy.init(context=..., domain_id=domain)``); never hard-code one.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable, Iterator

import pytest
from helpers.domains import DomainLease
from helpers.ros_env import leftover_children

LEFTOVER_GRACE_S = 10.0  # a child stopped at teardown may take this long to finish exiting


@pytest.fixture
def ros_domains() -> Iterator[Callable[[], int]]:
    lease = DomainLease()
    try:
        yield lease.take
    finally:
        lease.release()


@pytest.fixture(scope="module")
def module_ros_domains() -> Iterator[Callable[[], int]]:
    lease = DomainLease()
    try:
        yield lease.take
    finally:
        lease.release()


@pytest.fixture(scope="module")
def arm(module_ros_domains: Callable[[], int], tmp_path_factory: pytest.TempPathFactory,
        request: pytest.FixtureRequest) -> Iterator[tuple]:
    """One `cbha run --hold --no-recorder` suite and a command client (helpers/suite.py) per module: the
    command tests' arm (FollowTipTrajectory, trajectory/path, servo). A module's ``ARM_SUITE_ARGS`` (a
    tuple of `cbha run` arguments, e.g. ``("--set", "ik_node:name=value")``) go to its suite."""
    from helpers.suite import Client, Suite

    args = getattr(request.module, "ARM_SUITE_ARGS", ())
    suite = Suite(module_ros_domains(), tmp_path_factory.mktemp("suite"), *args)
    client = Client(suite.domain, sim_time="--sim-time" in args)
    yield suite, client
    client.close()
    suite.stop()


@pytest.fixture
def ros_domain(ros_domains: Callable[[], int]) -> int:
    return ros_domains()


def _realtime_threads() -> list[tuple[int, int]]:
    """(thread id, policy) of this process's threads that are not under normal scheduling."""
    found = []
    for tid in os.listdir("/proc/self/task"):
        with contextlib.suppress(OSError):
            policy = os.sched_getscheduler(int(tid))
            if policy not in (os.SCHED_OTHER, os.SCHED_BATCH, os.SCHED_IDLE):
                found.append((int(tid), policy))
    return found


@pytest.fixture(autouse=True)
def test_process_stays_normally_scheduled() -> Iterator[None]:
    """A node made in the test process (e.g. fk_node with config/cbha.yaml's realtime_priority 40) turns
    the pytest process's threads SCHED_FIFO, and every process a later test starts inherits it: two busy
    loops at FIFO 40 then starved a whole sim-time run for 12 minutes. After each test any such thread is
    put back to normal scheduling and the test fails, named."""
    yield
    if not hasattr(os, "sched_getscheduler"):
        return
    found = _realtime_threads()
    for tid, _ in found:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    assert not found, f"this test left threads of the test process real-time (tid, policy): {found}"


@pytest.fixture(scope="module", autouse=True)
def no_leftover_children() -> Iterator[None]:
    """After each module: no process a test started (``helpers.ros_env.child_env``) may still run. A leftover
    suite on another domain takes CPU from every later test (on 2 cores that made command tests flaky);
    the leftovers are killed and the module reported."""
    yield
    deadline = time.monotonic() + LEFTOVER_GRACE_S
    while (left := leftover_children()) and time.monotonic() < deadline:
        time.sleep(0.2)
    for pid, _ in left:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    assert not left, "processes left running by this module (killed now):\n" + "\n".join(
        f"  {pid}: {cmd}" for pid, cmd in left)
