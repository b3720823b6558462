"""stamps.stamp_problem: the one two-sided age check (hand cases on either side of each bound)."""

from __future__ import annotations

import pytest

from cbha_kinematics.stamps import stamp_problem

NOW = 1_800_000_000.0


@pytest.mark.parametrize(("stamp", "expected"), [
    (NOW, None),
    (NOW - 0.5, None),  # exactly the age limit
    (NOW + 0.1, None),  # exactly the future limit
    (NOW - 0.5001, "header.stamp is 0.500 s old (limit 0.5 s)"),
    (NOW + 0.1001, "header.stamp is 0.100 s ahead of this node's clock (limit 0.1 s): clock skew"),
    (NOW + 1e6, "header.stamp is 1000000.000 s ahead"),
    (1.0, "header.stamp is 1799999999.000 s old"),  # sec=1
    (0.0, "header.stamp is zero (unset): cannot judge its age"),
])
def test_stamps_are_bounded_both_ways(stamp, expected):
    problem = stamp_problem(stamp, NOW, 0.5, 0.1)
    if expected is None:
        assert problem is None
    else:
        assert problem is not None and problem.startswith(expected), problem


def test_an_infinite_age_limit_still_bounds_the_future():
    assert stamp_problem(NOW - 1e9, NOW, float("inf"), 0.1) is None
    assert stamp_problem(NOW + 1.0, NOW, float("inf"), 0.1) is not None
