"""Shared fixtures. DDS isolation: every test that talks DDS takes its ROS_DOMAIN_ID(s) from here.

``ros_domain``            one machine-wide unique id for this test (released at teardown)
``ros_domains``           a factory: ``ros_domains()`` returns another unique id, as many as the test needs
``module_ros_domains``    the same factory for module-scoped fixtures (ids held until the module ends)

The ids are locked with ``fcntl.flock`` on files in /tmp/cbha-ros-domains/ (``helpers/domains.py``), so
concurrent pytest runs on one machine (other worktrees, other users) never share a domain. Pass the id to
the child processes (``helpers.ros_env.child_env(domain)``) and to in-process rclpy
(``rclpy.init(context=..., domain_id=domain)``); never hard-code one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import pytest
from helpers.domains import DomainLease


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


@pytest.fixture
def ros_domain(ros_domains: Callable[[], int]) -> int:
    return ros_domains()
