"""lockstep.py (rclpy-free): stamp matching, the clock master's schedule, the /clock filter.

Truth: hand-derived tick sequences (200 Hz ticks, a 100 Hz command stream), wall times chosen by the test.
"""

from __future__ import annotations

import numpy as np
import pytest

from cbha_kinematics.lockstep import (
    ClockFilter,
    LockstepClock,
    StampedStream,
    held_tick_missing,
    seconds_to_ns,
)

MS = 1_000_000
S = 1_000_000_000


def commands(period_ms: int = 10) -> StampedStream:
    return StampedStream("/cbha/tube_lengths/setpoint", period_ms * MS)


def test_stream_is_due_one_period_after_its_newest_stamp() -> None:
    s = commands()
    assert not s.missing_at(5 * S)  # nothing seen: nothing due
    assert s.accept(1 * S) == ""
    assert s.due_ns == 1 * S + 10 * MS
    assert not s.missing_at(1 * S + 5 * MS)
    assert s.missing_at(1 * S + 10 * MS)
    assert s.accept(1 * S + 10 * MS) == ""
    assert not s.missing_at(1 * S + 15 * MS)


def test_stream_rejects_stamps_ahead_of_the_master_clock_and_repeats() -> None:
    s = commands()
    assert "ahead of the clock" in s.accept(2 * S, now_ns=1 * S)
    assert s.newest_ns is None
    assert s.accept(1 * S, now_ns=1 * S) == ""
    assert "not newer" in s.accept(1 * S, now_ns=1 * S)
    assert "not newer" in s.accept(S - 10 * MS)
    assert s.newest_ns == 1 * S


def test_wait_for_first_and_ended_streams() -> None:
    s = StampedStream("/cbha/tube_lengths/measured", 5 * MS, wait_for_first=True)
    assert s.missing_at(0)
    s.ended = True
    assert not s.missing_at(10 * S)
    s.accept(S)  # a message revives an ended stream
    assert not s.ended and s.missing_at(S + 5 * MS)


def test_an_announced_end_stops_the_wait_once_the_last_message_is_in_whichever_arrives_first() -> None:
    setpoints = StampedStream("/cbha/setpoint", 10 * MS, required=False)
    # the end after its last message
    setpoints.accept(1 * S)
    assert setpoints.missing_at(1 * S + 10 * MS)
    setpoints.end_after(1 * S)
    assert setpoints.ended and not setpoints.missing_at(5 * S)
    assert setpoints.accept(2 * S) == "" and not setpoints.ended  # the next stream is awaited again
    assert setpoints.missing_at(2 * S + 10 * MS)
    # the end before its last message (another topic): still missing until that message is in
    setpoints.end_after(2 * S + 20 * MS)
    assert not setpoints.ended and setpoints.missing_at(2 * S + 10 * MS)
    setpoints.accept(2 * S + 10 * MS)
    assert not setpoints.ended and setpoints.missing_at(2 * S + 20 * MS)
    setpoints.accept(2 * S + 20 * MS)
    assert setpoints.ended and not setpoints.missing_at(9 * S)
    # an end whose last message never counted (rejected) is overtaken by the next stream's first message
    setpoints.end_after(3 * S)
    setpoints.accept(4 * S)
    assert not setpoints.ended and setpoints.end_ns is None and setpoints.missing_at(4 * S + 10 * MS)
    setpoints.reset()
    assert setpoints.end_ns is None and not setpoints.ended


def test_expect_and_reset() -> None:
    s = commands()
    s.accept(1 * S)
    assert s.missing_at(3 * S)
    s.expect(3 * S)  # resume at 3 s: the command of the held tick is owed
    assert s.missing_at(3 * S) and not s.missing_at(3 * S - 1 * MS)
    assert s.accept(3 * S) == "" and not s.missing_at(3 * S + 5 * MS)
    s.expect(3 * S)  # already there: still not missing
    assert not s.missing_at(3 * S + 5 * MS)
    s.reset()  # a new publisher: nothing due before its first message
    assert not s.missing_at(100 * S)


def test_clock_waits_for_the_command_of_each_tick_only() -> None:
    """200 Hz ticks, 100 Hz commands: the ticks with a command due wait for it, the others do not."""
    cmd = commands()
    clock = LockstepClock(5 * MS, [cmd], start_ns=S)
    cmd.expect(S + 10 * MS)  # the commander's first command is due at 1.01 s
    history = []
    for _ in range(6):
        action, _ = clock.poll(0.0)
        if action == "input":
            history.append(("wait", clock.now_ns))
            assert cmd.accept(clock.now_ns, now_ns=clock.now_ns) == ""
            action, _ = clock.poll(0.0)
        assert action == "tick"
        clock.advance(0.0)
        history.append(("tick", clock.now_ns))
    ms = [(kind, (t - S) // MS) for kind, t in history]
    # Leaving t = 10 ms and t = 20 ms waits for their commands; leaving the odd ticks does not.
    assert ms == [("tick", 5), ("tick", 10), ("wait", 10), ("tick", 15), ("tick", 20), ("wait", 20),
                  ("tick", 25), ("tick", 30)]


def test_clock_pauses_at_pause_at_and_resumes() -> None:
    clock = LockstepClock(5 * MS, [], start_ns=S, pause_at_ns=S + 10 * MS)
    for _ in range(2):
        assert clock.poll(0.0)[0] == "tick"
        clock.advance(0.0)
    assert clock.now_ns == S + 10 * MS
    assert clock.poll(0.0) == ("paused", 0.0)
    clock.set_pause_at(None)
    assert clock.poll(0.0)[0] == "tick"


def test_free_running_clock_is_capped_at_real_time_until_a_stream_starts() -> None:
    cmd = commands()
    clock = LockstepClock(5 * MS, [cmd], start_ns=S)  # as fast as possible, once commands flow
    assert clock.poll(10.0) == pytest.approx(("pace", 0.005))
    cmd.accept(S)
    assert clock.poll(10.0)[0] == "tick"


def test_realtime_factor_paces_ticks_to_the_wall_clock() -> None:
    clock = LockstepClock(5 * MS, [], start_ns=0, realtime_factor=0.5)  # 5 ms simulated per 10 ms wall
    assert clock.poll(100.0) == pytest.approx(("pace", 0.010))
    assert clock.poll(100.010)[0] == "tick"
    clock.advance(100.010)
    assert clock.poll(100.015) == pytest.approx(("pace", 0.005))
    clock.set_realtime_factor(0.0)
    assert clock.poll(100.015)[0] == "tick"


def test_stall_is_reported_once_after_the_timeout_and_ends_with_the_tick() -> None:
    cmd = commands()
    clock = LockstepClock(5 * MS, [cmd], start_ns=S, stall_timeout_s=1.0)
    cmd.accept(S - 10 * MS)  # the command due at 1 s is missing
    assert clock.poll(50.0)[0] == "input"
    assert clock.check_stall(50.5) is None
    stall = clock.check_stall(51.2)
    assert stall is not None and stall.topic == cmd.topic and stall.due_ns == S
    assert stall.waited_s == pytest.approx(1.2)
    assert "lockstep stalled at t = 1.000 s" in stall.describe("none")
    assert clock.check_stall(52.0) is None  # reported once
    cmd.accept(S, now_ns=S)
    assert clock.poll(53.0)[0] == "tick"
    now, ended = clock.advance(53.0)
    assert now == S + 5 * MS and ended is not None and ended.waited_s == pytest.approx(3.0)
    assert clock.stall is None


def test_a_follower_with_slack_may_lag_that_far_and_no_further() -> None:
    """fk_node's poses (one per 5 ms tick, 20 ms slack): the clock runs on while the pose due 20 ms ago has
    arrived and waits once it is missing."""
    poses = StampedStream("/cbha/tip_pose", 5 * MS, required=False, slack_ns=20 * MS)
    clock = LockstepClock(5 * MS, [poses], start_ns=S)
    poses.accept(S)  # the pose of t = 1.000 s; the next one is due at 1.005 s
    ticks = 0
    while clock.poll(0.0)[0] == "tick":
        clock.advance(0.0)
        ticks += 1
    # leaving 1.025 s needs the pose due at 1.025 - 0.020 = 1.005 s: the newest lags 20 ms + one tick
    assert ticks == 5 and clock.now_ns == S + 25 * MS
    assert clock.poll(0.0)[0] == "input" and clock.missing() is poses
    poses.accept(S + 5 * MS)
    assert clock.poll(0.0)[0] == "tick"


def test_an_optional_stream_that_stays_away_is_reported_and_then_no_longer_awaited() -> None:
    poses = StampedStream("/cbha/tip_pose", 5 * MS, required=False)
    clock = LockstepClock(5 * MS, [poses], start_ns=S, stall_timeout_s=1.0)
    poses.accept(S - 5 * MS)
    assert clock.poll(10.0)[0] == "input"
    stall = clock.check_stall(11.5)
    assert stall is not None and not stall.required and "no longer waited for" in stall.describe("fk_node")
    assert clock.poll(11.5)[0] == "tick" and clock.stall is None  # the clock runs on without it
    clock.advance(11.5)
    poses.accept(S + 5 * MS)  # its next message revives it: awaited again from then on
    assert not poses.ended and poses.due_ns == S + 10 * MS


def test_awaited_commands_are_owed_from_the_start_tick_whenever_the_commander_joins() -> None:
    """await_required (cbha run starts ik_node): the clock does not leave its start (1 s) without the command
    stamped 1 s, however long the commander takes to come up; a command stamped later (an IK that joined on
    a later tick) does not count; once it has come, the clock runs flat out (no real-time cap)."""
    cmd = commands()
    clock = LockstepClock(5 * MS, [cmd], start_ns=S, await_required=True, stall_timeout_s=1.0)
    assert cmd.due_ns == S and clock.missing() is cmd
    assert clock.poll(10.0) == ("input", 0.0)  # not ('pace', 0.005): no free run at real time
    assert clock.poll(10.5) == ("input", 0.5)
    assert "ahead of the clock" in cmd.accept(S + 10 * MS, now_ns=clock.now_ns)
    assert clock.missing() is cmd and clock.now_ns == S
    assert cmd.accept(S, now_ns=clock.now_ns) == ""
    assert clock.poll(10.6) == ("tick", 0.0)
    history = []
    for _ in range(4):
        action, _ = clock.poll(10.6)
        if action == "input":
            history.append(("wait", (clock.now_ns - S) // MS))
            cmd.accept(clock.now_ns, now_ns=clock.now_ns)
        assert clock.poll(10.6)[0] == "tick"
        clock.advance(10.6)
        history.append(("tick", (clock.now_ns - S) // MS))
    # from the start on, every even tick waits for its command: 1.000 s (above), 1.010 s, 1.020 s
    assert history == [("tick", 5), ("tick", 10), ("wait", 10), ("tick", 15), ("tick", 20)]


def test_awaited_commander_that_never_comes_is_a_stall_at_the_start() -> None:
    cmd = commands()
    clock = LockstepClock(5 * MS, [cmd], start_ns=S, await_required=True, stall_timeout_s=1.0)
    assert clock.poll(20.0)[0] == "input"
    stall = clock.check_stall(21.5)
    assert stall is not None and stall.required and stall.due_ns == S and stall.now_ns == S
    assert "no message on /cbha/tube_lengths/setpoint stamped 1.000 s" in stall.describe("none")
    # without await_required the same clock free-runs at real time until the first command
    free = LockstepClock(5 * MS, [commands()], start_ns=S)
    assert free.poll(20.0) == pytest.approx(("pace", 0.005))


def test_a_new_publisher_keeps_an_owed_command_until_the_tick_inputs_went_out() -> None:
    """The commander shows up in the graph after the owed command was set (it was started, the release came
    first): its tick's measurements are not out yet, so it can still send that command: still owed. A
    publisher appearing after they went out (a restarted ik_node) cannot: the stream starts afresh."""
    s = commands()
    s.expect(S)
    assert s.new_publisher(inputs_sent=False) is False
    assert s.due_ns == S and s.missing_at(S) and not s.missing_at(S - 5 * MS)
    assert s.accept(S, now_ns=S) == "" and s.due_ns == S + 10 * MS
    assert s.new_publisher(inputs_sent=True) is True
    assert s.newest_ns is None and not s.missing_at(100 * S)


def test_a_publisher_that_joined_during_a_hold_owes_nothing_on_resume() -> None:
    """Resume of a held clock: a started stream, or one whose held tick's inputs are not out yet, owes the
    held tick's message; a publisher that joined after those inputs went out (a restarted ik_node, its
    stream reset) cannot send it, since its first measurement comes with the next tick: nothing is owed
    until its first message (it was owed until 2026-12-23, and the clock stalled for good)."""
    s = commands()
    s.accept(3 * S - 10 * MS)
    assert s.resume(3 * S, inputs_sent=True) is True and s.missing_at(3 * S)
    s = commands()
    assert s.resume(S, inputs_sent=False) is True and s.missing_at(S)  # the start tick, inputs held back
    s = commands()
    s.accept(3 * S - 10 * MS)
    assert s.new_publisher(inputs_sent=True) is True  # the commander restarted during the hold at 3 s
    assert s.resume(3 * S, inputs_sent=True) is False
    assert s.newest_ns is None and not s.missing_at(3 * S) and not s.missing_at(100 * S)
    clock = LockstepClock(5 * MS, [s], start_ns=3 * S)
    assert clock.poll(0.0)[0] == "pace"  # runs at most at real time until its first message
    assert s.accept(3 * S + 5 * MS, now_ns=3 * S + 5 * MS) == "" and s.due_ns == 3 * S + 15 * MS


def test_held_tick_missing_names_the_started_streams_short_of_the_held_tick() -> None:
    held = 17 * S + 600 * MS
    newest = {"command": held - 10 * MS, "status": held, "pose": held - 5 * MS, "setpoint": 0,
              "never": None}
    assert held_tick_missing(newest, held) == ["command", "pose"]
    newest.update(command=held - 500, pose=held + 5 * MS)  # within the 1 µs stamp tolerance; past it
    assert held_tick_missing(newest, held) == []


def test_lockstep_clock_rejects_bad_settings() -> None:
    with pytest.raises(ValueError, match="tick"):
        LockstepClock(0, [])
    with pytest.raises(ValueError, match="realtime factor"):
        LockstepClock(MS, [], realtime_factor=-1.0)
    with pytest.raises(ValueError, match="realtime factor"):
        LockstepClock(MS, [], realtime_factor=float("nan"))
    with pytest.raises(ValueError, match="stall timeout"):
        LockstepClock(MS, [], stall_timeout_s=0.0)
    with pytest.raises(ValueError, match="period"):
        StampedStream("/x", 0)


def test_clock_filter_rejects_backwards_and_far_jumps_of_a_stray_publisher() -> None:
    f = ClockFilter(max_forward_jump_ns=S)
    assert f.offer(10 * S) == (True, "")
    assert f.offer(10 * S + 5 * MS) == (True, "")
    ok, why = f.offer(3 * S)  # stray: backwards
    assert not ok and "backwards by 7.005000 s" in why
    ok, why = f.offer(10**6 * S)  # stray: far ahead
    assert not ok and "ahead by" in why
    assert f.offer(10 * S + 10 * MS) == (True, "")  # the real clock goes on
    assert f.now_ns == 10 * S + 10 * MS and f.rejected == 2


def test_clock_filter_rebases_on_a_new_clock_that_keeps_going() -> None:
    f = ClockFilter(max_forward_jump_ns=S, rebase_after=3)
    f.offer(100 * S)
    assert not f.offer(1 * S)[0]
    assert not f.offer(1 * S + 5 * MS)[0]
    ok, why = f.offer(1 * S + 10 * MS)  # three values in a row continue the new time: a new clock
    assert ok and "re-based" in why and f.now_ns == 1 * S + 10 * MS
    assert f.offer(1 * S + 15 * MS) == (True, "")


def test_clock_filter_interleaved_stray_values_never_rebase() -> None:
    f = ClockFilter(max_forward_jump_ns=S, rebase_after=3)
    t = 5 * S
    f.offer(t)
    for k in range(10):  # the master and a stray publisher alternate
        assert f.offer(t + (k + 1) * 5 * MS)[0]
        assert not f.offer(10**4 * S + k * 5 * MS)[0]
    assert f.now_ns == t + 50 * MS


def test_seconds_to_ns_rounds() -> None:
    assert seconds_to_ns(0.01) == 10 * MS
    assert seconds_to_ns(1.0 / 200.0) == 5 * MS


def _firings(timer_period_s: float, clock_ns: list[int], start_ns: int = 0) -> list[int]:
    from cbha_kinematics.lockstep import ClockTimer

    fired: list[int] = []
    now = [start_ns]
    timer = ClockTimer(timer_period_s, lambda: fired.append(now[0]), start_ns)
    for t in clock_ns:
        now[0] = t
        timer.on_clock(t)
    return fired


def test_clock_timer_fires_at_the_first_clock_value_at_or_after_each_due_time() -> None:
    """Against a brute-force definition: a call at clock value t_i iff some due time d = start + k*P (k >= 1)
    lies in (t_{i-1}, t_i], i.e. missed periods are skipped, never called twice for one clock value."""
    rng = np.random.default_rng(3)
    period_ns = 10_000_000
    for _ in range(50):
        steps = rng.choice([1_000_000, 5_000_000, 10_000_000, 25_000_000], size=200)
        clock = (1_000_000_000 + np.cumsum(steps)).tolist()
        start = 1_000_000_000
        fired = _firings(period_ns * 1e-9, clock, start)
        expected, prev = [], start
        for t in clock:
            # a due time start + k*P (k >= 1) in (prev, t]: the last one at or before t is start + k_t*P
            k_t = (t - start) // period_ns
            if k_t >= 1 and start + k_t * period_ns > prev:
                expected.append(t)
            prev = t
        assert fired == expected
        assert len(fired) <= (clock[-1] - start) // period_ns  # at most one call per period boundary


def test_clock_timer_on_a_5_ms_tick_fires_every_second_tick_and_holds_with_the_clock() -> None:
    ticks = [1_000_000_000 + 5_000_000 * k for k in range(9)]
    held = [*ticks[:3], ticks[2], ticks[2], *ticks[3:]]  # the clock holds at 1.010 s: one call there
    assert _firings(0.01, held, 1_000_000_000) == [1_010_000_000, 1_020_000_000, 1_030_000_000,
                                                    1_040_000_000]


def test_clock_timer_cancel_and_reset_as_rclpy_timers() -> None:
    from cbha_kinematics.lockstep import ClockTimer

    calls: list[int] = []
    timer = ClockTimer(0.01, lambda: calls.append(1), 0)
    timer.cancel()
    assert timer.is_canceled()
    timer.on_clock(50_000_000)
    assert calls == []
    timer.reset()  # one period after the current clock value (50 ms): due at 60 ms
    assert not timer.is_canceled()
    timer.on_clock(59_000_000)
    assert calls == []
    timer.on_clock(60_000_000)
    assert calls == [1]
    with pytest.raises(ValueError, match="period"):
        ClockTimer(0.0, lambda: None)
