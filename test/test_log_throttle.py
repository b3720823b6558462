"""nodes/common.KindThrottle and the rejection kinds it is keyed by (no DDS needed).

Truth: the rule the nodes document for ``log_throttle_s`` / driver_node's 1/s: "minimum period between
repeated log lines of one kind"; a line of another kind is news and passes at once.
"""

from __future__ import annotations

import math

from cbha_kinematics.nodes.common import KindThrottle, lengths_problem_kind, stamp_problem_kind
from cbha_kinematics.stamps import stamp_problem


class FakeClock:
    def __init__(self) -> None:
        self.now_s = 100.0

    def __call__(self) -> float:
        return self.now_s


def test_the_first_line_of_each_kind_passes_at_once_and_repeats_of_a_kind_wait_the_period():
    clock = FakeClock()
    throttle = KindThrottle(1.0, clock=clock)
    assert throttle.allow("non_finite")
    clock.now_s += 0.01
    assert throttle.allow("future_stamp")  # another kind 10 ms later: logged
    assert throttle.allow(("measurement", "future_stamp"))  # the same kind of another input: its own
    assert not throttle.allow("non_finite")
    clock.now_s += 0.98
    assert not throttle.allow("non_finite")  # 0.99 s after the logged one
    assert not throttle.allow("future_stamp")  # 0.98 s
    clock.now_s += 0.01
    assert throttle.allow("non_finite")  # 1.0 s after the logged one
    clock.now_s += 0.5
    assert not throttle.allow("non_finite")  # measured from the last logged line, not the suppressed ones
    assert throttle.allow("future_stamp")  # 1.5 s after its logged line (its suppressed one did not count)


def test_the_kinds_of_rejected_lengths_and_stamps():
    assert lengths_problem_kind([0.1] * 5, 6) == "wrong_size"
    assert lengths_problem_kind([0.1, math.nan, 0.1, 0.1, 0.1, 0.1], 6) == "non_finite"
    assert lengths_problem_kind([0.1, 0.1, 0.1, 0.1, -math.inf, 0.1], 6) == "non_finite"
    assert lengths_problem_kind([-0.01, *[0.1] * 5], 6) == "invalid"
    assert lengths_problem_kind([0.1, 1.0, *[0.1] * 4], 6) == "invalid"
    now = 1000.0
    for stamp, kind in ((now + 1e6, "future_stamp"), (now - 5.0, "old_stamp"), (0.0, "old_stamp")):
        assert stamp_problem(stamp, now, 1.0, 0.1) is not None
        assert stamp_problem_kind(stamp, now) == kind


def test_a_period_of_zero_throttles_nothing():
    throttle = KindThrottle(0.0, clock=FakeClock())
    assert [throttle.allow("invalid") for _ in range(3)] == [True] * 3
