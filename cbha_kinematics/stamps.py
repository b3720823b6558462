"""The one age check of a stamped input, both ways: too old, or too far ahead of the receiver's clock.

Pure (no rclpy): the nodes pass their own clock's now (``node.get_clock().now()``), so the check holds
under simulated time (/clock) as well as wall time. A stamp far in the future is a clock-skew or a bad
stamp; taken at face value it would never grow old (one setpoint stamped 1e6 s ahead disabled ik_node's
stale check).
"""

from __future__ import annotations

#: Default tolerance for stamps ahead of the receiver's clock [s]: on one host 0; across hosts the clock
#: offset (NTP/PTP keep it to milliseconds) plus nothing else, since a stamp is taken before sending.
MAX_FUTURE_STAMP_S = 0.1


def stamp_problem(stamp_s: float, now_s: float, max_age_s: float, max_future_s: float) -> str | None:
    """None when ``now_s - max_age_s <= stamp_s <= now_s + max_future_s``, else the reason (for a log line).

    A zero stamp is reported as unset. Seconds on one clock.
    """
    if stamp_s == 0.0:
        return "header.stamp is zero (unset): cannot judge its age"
    age = now_s - stamp_s
    if age > max_age_s:
        return f"header.stamp is {age:.3f} s old (limit {max_age_s:g} s)"
    if -age > max_future_s:
        return (f"header.stamp is {-age:.3f} s ahead of this node's clock (limit {max_future_s:g} s): "
                "clock skew or a bad stamp")
    return None
