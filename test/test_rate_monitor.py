"""nodes/common.RateMonitor: the achieved rate of a timer against the one asked for (no DDS needed)."""

from __future__ import annotations

import pytest

from cbha_kinematics.nodes.common import RateMonitor


def ticks(monitor: RateMonitor, period_s: float, seconds: float, start_s: float = 0.0) -> list[str]:
    warnings = []
    for k in range(round(seconds / period_s) + 1):
        text = monitor.tick(start_s + k * period_s)
        if text:
            warnings.append(text)
    return warnings


def test_a_rate_below_the_tolerance_is_warned_once_with_the_achieved_rate():
    monitor = RateMonitor("ik.rate_hz", 2000.0)
    warnings = ticks(monitor, 1.0 / 700.0, 6.0)  # 700 Hz achieved for 2000 asked: three 2 s windows
    assert len(warnings) == 1
    assert warnings[0].startswith("ik.rate_hz 2000 Hz is not reached: achieved 700 Hz")
    assert monitor.achieved_hz == pytest.approx(700.0, rel=1e-3)
    monitor.reset(1000.0)  # a new setting is measured afresh and warned about again
    assert len(ticks(monitor, 1.0 / 700.0, 2.5, start_s=10.0)) == 1


def test_a_reached_rate_is_not_warned():
    monitor = RateMonitor("ik.rate_hz", 100.0)
    assert ticks(monitor, 1.0 / 95.0, 10.0) == []  # 95 % of the rate: within the 90 % tolerance
    assert monitor.achieved_hz == pytest.approx(95.0, rel=1e-3)
