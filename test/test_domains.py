"""The per-test ROS_DOMAIN_ID allocator (helpers/domains.py, fixtures in conftest.py).

Truth: ids printed by separate OS processes that allocate at the same moment from one small range; the
range is exactly big enough for all of them, so any id taken twice would show as a duplicate.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from helpers.domains import TEST_DOMAIN_IDS, DomainLease, DomainsExhaustedError
from helpers.ros_env import child_env

TAKER = """
import sys
from pathlib import Path
from helpers.domains import DomainLease
lease = DomainLease(Path(sys.argv[1]), range(int(sys.argv[2]), int(sys.argv[3])))
sys.stdin.readline()                              # start line: every process takes at the same moment
print(" ".join(str(lease.take()) for _ in range(int(sys.argv[4]))), flush=True)
sys.stdin.readline()                              # hold the ids until the test has seen all of them
"""


def _takers(lock_dir: Path, ids: range, per_process: int, processes: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", TAKER, str(lock_dir), str(ids.start), str(ids.stop),
                              str(per_process)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=child_env(0))
            for _ in range(processes)]


def test_concurrent_processes_never_share_a_domain_id(tmp_path):
    ids = range(10, 34)  # 24 ids for 4 processes x 6
    procs = _takers(tmp_path, ids, 6, 4)
    try:
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        taken = [[int(v) for v in p.stdout.readline().split()] for p in procs]
        assert all(len(t) == 6 for t in taken), [p.stderr.read() for p in procs if p.poll() is not None]
        flat = [d for t in taken for d in t]
        assert len(set(flat)) == len(flat), f"an id was handed out twice: {taken}"
        assert set(flat) == set(ids)
        # While they hold every id, this process gets none.
        with pytest.raises(DomainsExhaustedError, match=f"10..33 is locked under {tmp_path}"):
            DomainLease(tmp_path, ids).take()
    finally:
        for p in procs:
            p.communicate("done\n", timeout=20)


def test_ids_come_back_on_release_and_when_the_holder_dies(tmp_path):
    ids = range(5, 8)
    holder = _takers(tmp_path, ids, 3, 1)[0]
    holder.stdin.write("go\n")
    holder.stdin.flush()
    assert sorted(int(v) for v in holder.stdout.readline().split()) == [5, 6, 7]
    holder.kill()  # no teardown ran: the kernel drops the flocks with the process
    holder.wait(10)
    lease = DomainLease(tmp_path, ids)
    assert sorted(lease.take() for _ in ids) == [5, 6, 7]
    assert sorted(lease.held) == [5, 6, 7]
    lease.release()
    again = DomainLease(tmp_path, ids)
    assert again.take() in ids
    again.release()


def test_fixture_factory_gives_distinct_valid_ids(ros_domains, ros_domain):
    more = [ros_domains() for _ in range(3)]
    assert len({ros_domain, *more}) == 4
    assert all(d in TEST_DOMAIN_IDS and 1 <= d <= 232 for d in [ros_domain, *more])
    other = DomainLease()  # a second lease, even in this process, cannot take them
    try:
        assert other.take() not in {ros_domain, *more}
    finally:
        other.release()


def test_a_just_released_id_is_taken_last(tmp_path):
    """Its old participants may still be in the DDS graph for their lease: another id is preferred, and
    the released one is used only when nothing else is free."""
    ids = range(40, 44)
    first = DomainLease(tmp_path, ids)
    recent = first.take()
    first.release()
    lease = DomainLease(tmp_path, ids)
    others = [lease.take() for _ in range(3)]
    assert recent not in others and sorted([*others, recent]) == list(ids)
    assert lease.take() == recent  # nothing else free: still handed out, never refused
    lease.release()
