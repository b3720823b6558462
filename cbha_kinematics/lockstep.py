"""Lockstep simulated time, rclpy-free (docs/simtime.md has the design).

Three small pieces, used by the nodes' thin rclpy glue:

- ``StampedStream``: one periodic input stream matched by header stamp. Its next message is *due* at
  ``newest stamp + period``; a consumer at time t waits while a message due at or before t is missing.
- ``LockstepClock``: the clock master's schedule (driver_node). Simulated time moves from t_k to
  t_{k+1} = t_k + tick only when no input is missing for t_k, not before the wall-clock instant
  the real-time factor allows, and not past ``pause_at_ns``. A wait longer than ``stall_timeout_s``
  (wall) is a stall: reported, never skipped (an optional input, such as fk_node's poses, is then no
  longer waited for until its next message). Until a required stream has started (no message yet),
  nothing can be waited for: the clock then runs at most at real time (``FREE_RUN_FACTOR``), so nodes
  that are still starting see time pass at a natural pace. With ``await_required`` (the publishers are
  announced: ``cbha run`` starts ik_node) the start tick's message is owed instead: the clock does not
  leave its start without it, so the first command has the same stamp in every run.
- ``held_tick_missing``: which streams of a held clock have not yet delivered their message of the held
  tick (``cbha run`` stops the nodes, or starts the next phase, only once the tick is complete).
- ``ClockFilter``: what a node accepts from ``/clock``: forward steps up to ``max_forward_jump_ns``; a
  step backwards or a larger jump (a stray publisher) is rejected, unless several values in a row
  continue the new time (a new clock source such as a fresh replay: re-based).

Every time is integer nanoseconds (the ROS ``builtin_interfaces/Time`` resolution), so tick arithmetic is
exact; wall times are seconds of a monotonic clock passed in by the caller.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

NS_PER_S = 1_000_000_000
NO_CLOCK_YET = "no /clock received yet"  # trajectory_node's refusal under use_sim_time (cbha run retries)
FREE_RUN_FACTOR = 1.0  # real-time factor cap while no required input stream has started
STAMP_TOLERANCE_NS = 1_000  # stamps within 1 µs of a due instant count as on time (float round trips)


def seconds_to_ns(seconds: float) -> int:
    """Seconds -> integer nanoseconds (rounded)."""
    return round(float(seconds) * NS_PER_S)


@dataclass
class StampedStream:
    """A periodic input matched by header stamp: which message is due, which one arrived last.

    ``required``: the clock master holds the clock while this stream is late (the command stream); an
    optional stream (setpoints, which legitimately stop) is declared ``ended`` after a wall timeout.
    ``wait_for_first``: before its first message the stream is missing too (an input nothing can be done
    without, such as the IK's measured lengths).
    ``slack_ns``: a consumer may run this far ahead of the stream before it waits (a follower outside the
    tick's chain, such as fk_node's poses: its lag is bounded, not its every message awaited).
    """

    topic: str
    period_ns: int
    required: bool = True
    wait_for_first: bool = False
    slack_ns: int = 0
    newest_ns: int | None = None
    ended: bool = False
    end_ns: int | None = None  # announced end (``end_after``) whose last message has not arrived yet

    def __post_init__(self) -> None:
        if self.period_ns <= 0:
            raise ValueError(f"{self.topic}: lockstep period must be > 0 ns, got {self.period_ns}")

    def accept(self, stamp_ns: int, now_ns: int | None = None) -> str:
        """Record a message stamped ``stamp_ns``; ``now_ns``: the receiver's clock, when it is the master.

        Returns '' when it advances the stream, else why it does not count (the message itself may still
        be used by the caller): stamped ahead of the master's clock (a stray clock at its publisher) or
        not newer than the newest (a repeat, or a new publisher restarting at an older stamp). A follower
        passes no ``now_ns``: the tick's data may arrive before the tick's /clock message.
        """
        if now_ns is not None and stamp_ns > now_ns + STAMP_TOLERANCE_NS:
            return (f"{self.topic}: stamp {stamp_ns * 1e-9:.6f} s is ahead of the clock "
                    f"{now_ns * 1e-9:.6f} s; not counted for lockstep")
        if self.newest_ns is not None and stamp_ns <= self.newest_ns:
            return (f"{self.topic}: stamp {stamp_ns * 1e-9:.6f} s is not newer than "
                    f"{self.newest_ns * 1e-9:.6f} s")
        self.newest_ns = stamp_ns
        self.ended = stamp_ns == self.end_ns  # the announced last message
        if self.end_ns is not None and stamp_ns >= self.end_ns:
            self.end_ns = None  # reached, or overtaken by a new stream (the last one never counted)
        return ""

    def end_after(self, stamp_ns: int) -> None:
        """The publisher announced the end of its stream, whose last message is stamped ``stamp_ns``: once
        that message has arrived nothing more is due (``ended``), and a consumer does not wait for the next
        one. The announcement travels on a topic of its own, so it may arrive before that message."""
        if self.newest_ns is not None and self.newest_ns >= stamp_ns:
            self.ended, self.end_ns = True, None
        else:
            self.end_ns = stamp_ns

    @property
    def due_ns(self) -> int | None:
        """Stamp of the next expected message; None before the first one or after the stream ended."""
        if self.newest_ns is None or self.ended:
            return None
        return self.newest_ns + self.period_ns

    def missing_at(self, t_ns: int) -> bool:
        """True while a message due at or before ``t_ns`` - slack has not arrived."""
        if self.newest_ns is None:
            return self.wait_for_first and not self.ended
        due = self.due_ns
        return due is not None and due <= t_ns - self.slack_ns + STAMP_TOLERANCE_NS

    def expect(self, due_ns: int) -> None:
        """A message is due at ``due_ns`` at the latest (the clock resumes and the publisher is known); one
        that has arrived already counts."""
        if self.newest_ns is None or self.newest_ns < due_ns - self.period_ns:
            self.newest_ns = due_ns - self.period_ns
        self.ended, self.end_ns = False, None

    def reset(self) -> None:
        """Forget the stream (a new publisher replaces a dead one): nothing is due until its first message,
        which it can only send once it has seen the clock move."""
        self.newest_ns = None
        self.ended, self.end_ns = False, None

    def new_publisher(self, inputs_sent: bool) -> bool:
        """A publisher not seen before (a restarted node, or the first one to show up); True when the stream
        starts afresh (``reset``).

        ``inputs_sent``: the consumer has already sent the data a publisher needs for its message (the
        current tick's measurements). A new publisher cannot have received those (volatile streams): the
        stream starts afresh with its first message, else the clock would wait for a message that cannot
        come. Before they are sent nothing was missed: an owed message (``expect``) stays owed.
        """
        if not inputs_sent:
            return False
        self.reset()
        return True

    def resume(self, held_ns: int, inputs_sent: bool) -> bool:
        """The held clock runs again at ``held_ns`` with this stream's publisher known; True when the held
        tick's message is owed (``expect``).

        It is owed unless the stream has not started and the held tick's inputs went out already
        (``inputs_sent``): a publisher that joined during the hold (a restarted ik_node, ``new_publisher``)
        cannot have them, and the next ones come only with the next tick, which would wait for it. As after
        any reset, nothing is due then until its first message.
        """
        if self.newest_ns is None and inputs_sent:
            return False
        self.expect(held_ns)
        return True


@dataclass(frozen=True)
class Stall:
    """A lockstep wait longer than the stall timeout: what is missing and since when."""

    topic: str
    due_ns: int
    now_ns: int
    waited_s: float
    required: bool = True

    def describe(self, publishers: str) -> str:
        then = ("simulated time holds until it arrives" if self.required else
                "an optional stream: no longer waited for, until its next message")
        return (f"lockstep stalled at t = {self.now_ns * 1e-9:.3f} s: no message on {self.topic} stamped "
                f"{self.due_ns * 1e-9:.3f} s for {self.waited_s:.1f} s wall (publishers: {publishers}); "
                f"{then}")


class LockstepClock:
    """The clock master's tick schedule (module docstring). ``now_ns`` is the current simulated time."""

    def __init__(self, tick_ns: int, inputs: list[StampedStream], *, realtime_factor: float = 0.0,
                 stall_timeout_s: float = 1.0, start_ns: int = 0, pause_at_ns: int | None = None,
                 await_required: bool = False) -> None:
        """``await_required``: the required inputs' publishers are announced (``cbha run`` starts them), so
        their message of the start tick is owed from the start (``StampedStream.expect``) instead of the
        clock free-running until their first message: whenever the publisher joins, its first message
        is the one stamped ``start_ns``."""
        if tick_ns <= 0:
            raise ValueError(f"lockstep tick must be > 0 ns, got {tick_ns}")
        if not math.isfinite(realtime_factor) or realtime_factor < 0.0:
            raise ValueError(f"realtime factor must be >= 0 (0 = as fast as possible), got {realtime_factor}")
        if not stall_timeout_s > 0.0:
            raise ValueError(f"stall timeout must be > 0 s, got {stall_timeout_s}")
        self.tick_ns = int(tick_ns)
        self.inputs = inputs
        self.realtime_factor = float(realtime_factor)
        self.stall_timeout_s = float(stall_timeout_s)
        self.now_ns = int(start_ns)
        self.pause_at_ns = pause_at_ns
        self.ticks = 0
        self._pace_origin: tuple[float, int, float] | None = None  # (wall s, sim ns, factor) of the pacing
        self._wait_since: float | None = None  # wall time the current input wait began
        self.stall: Stall | None = None  # the stall being reported, None when not stalled
        self.await_required = bool(await_required)
        if self.await_required:
            for stream in inputs:
                if stream.required:
                    stream.expect(self.now_ns)

    def paused(self) -> bool:
        return self.pause_at_ns is not None and self.now_ns >= self.pause_at_ns

    def set_pause_at(self, pause_at_ns: int | None) -> None:
        self.pause_at_ns = pause_at_ns
        self._pace_origin = None  # pacing restarts from the resume instant

    def set_realtime_factor(self, factor: float) -> None:
        if not math.isfinite(factor) or factor < 0.0:
            raise ValueError(f"realtime factor must be >= 0 (0 = as fast as possible), got {factor}")
        self.realtime_factor = float(factor)
        self._pace_origin = None

    def missing(self) -> StampedStream | None:
        """The first input whose message for the current tick has not arrived (an optional one until it
        is declared ended by ``check_stall``)."""
        for stream in self.inputs:
            if stream.missing_at(self.now_ns):
                return stream
        return None

    def pace_factor(self) -> float:
        """The real-time factor in force: the setting, capped at FREE_RUN_FACTOR while free-running."""
        required = [s for s in self.inputs if s.required]
        if not required or any(s.newest_ns is not None for s in required):
            return self.realtime_factor
        return min(self.realtime_factor, FREE_RUN_FACTOR) if self.realtime_factor > 0.0 else FREE_RUN_FACTOR

    def wall_due(self, wall_now: float) -> float:
        """Wall time at which the next tick may be taken (``wall_now`` when unpaced)."""
        factor = self.pace_factor()
        if factor <= 0.0:
            return wall_now
        if self._pace_origin is None or self._pace_origin[2] != factor:
            self._pace_origin = (wall_now, self.now_ns, factor)
        wall0, sim0, _ = self._pace_origin
        return wall0 + (self.now_ns + self.tick_ns - sim0) / NS_PER_S / factor

    def poll(self, wall_now: float) -> tuple[str, float]:
        """What the master does now: ('tick', 0), ('paused', 0), ('input', waited_s) or ('pace', wait_s)."""
        if self.paused():
            self._wait_since = None
            return "paused", 0.0
        if self.missing() is not None:
            if self._wait_since is None:
                self._wait_since = wall_now
            return "input", wall_now - self._wait_since
        wait = self.wall_due(wall_now) - wall_now
        if wait > 0.0:
            return "pace", wait
        return "tick", 0.0

    def check_stall(self, wall_now: float) -> Stall | None:
        """A new Stall when the current input wait just exceeded the timeout (once per stall), else None."""
        stream = self.missing()
        if stream is None or self._wait_since is None or self.paused():
            return None
        waited = wall_now - self._wait_since
        if waited < self.stall_timeout_s or self.stall is not None:
            return None
        due = stream.due_ns
        assert due is not None
        if not stream.required:  # not waited for any more; its next message (accept) revives it
            stream.ended = True
            self._wait_since = None
            return Stall(stream.topic, due, self.now_ns, waited, required=False)
        self.stall = Stall(stream.topic, due, self.now_ns, waited)
        return self.stall

    def advance(self, wall_now: float) -> tuple[int, Stall | None]:
        """Take one tick; returns the new simulated time and the stall that just ended (if any)."""
        ended = self.stall
        if ended is not None and self._wait_since is not None:
            ended = Stall(ended.topic, ended.due_ns, ended.now_ns, wall_now - self._wait_since)
        self.stall = None
        self._wait_since = None
        self.now_ns += self.tick_ns
        self.ticks += 1
        return self.now_ns, ended


def held_tick_missing(newest_ns: dict[str, int | None], held_ns: int) -> list[str]:
    """Streams (name -> newest stamp, None or 0 before the first message) that have started but not yet
    delivered their message of the held tick ``held_ns``. A stream that never started owes nothing."""
    return [name for name, stamp in newest_ns.items()
            if stamp and stamp < held_ns - STAMP_TOLERANCE_NS]


class ClockFilter:
    """Which /clock values a node accepts (module docstring). ``now_ns`` is None before the first one.

    A value off the accepted timeline (backwards, or more than ``max_forward_jump_ns`` ahead) is rejected.
    When ``rebase_after`` off-line values in a row continue each other (no in-line value between them),
    the clock source itself has moved on (a new replay, a master that ran ahead of a slow follower):
    the newest of them is accepted and reported as a re-base.
    """

    def __init__(self, max_forward_jump_ns: int, rebase_after: int = 3) -> None:
        if max_forward_jump_ns <= 0:
            raise ValueError(f"max forward clock jump must be > 0 ns, got {max_forward_jump_ns}")
        if rebase_after < 2:
            raise ValueError(f"rebase_after must be >= 2 values, got {rebase_after}")
        self.max_forward_jump_ns = int(max_forward_jump_ns)
        self.rebase_after = int(rebase_after)
        self.now_ns: int | None = None
        self.rejected = 0
        self._offline: list[int] = []  # consecutive rejected values continuing each other

    def _in_line(self, reference_ns: int, t_ns: int) -> bool:
        return 0 <= t_ns - reference_ns <= self.max_forward_jump_ns

    def offer(self, t_ns: int) -> tuple[bool, str]:
        """(accepted, why) for a /clock value; ``why`` is '' for an ordinary step."""
        if self.now_ns is None or self._in_line(self.now_ns, t_ns):
            self.now_ns = t_ns
            self._offline.clear()
            return True, ""
        step = t_ns - self.now_ns
        kind = (f"backwards by {-step * 1e-9:.6f} s" if step < 0 else
                f"ahead by {step * 1e-9:.3f} s (more than {self.max_forward_jump_ns * 1e-9:g} s)")
        if self._offline and not self._in_line(self._offline[-1], t_ns):
            self._offline.clear()
        self._offline.append(t_ns)
        if len(self._offline) >= self.rebase_after:
            old = self.now_ns
            self.now_ns = t_ns
            self._offline.clear()
            return True, (f"/clock re-based from {old * 1e-9:.6f} s to {t_ns * 1e-9:.6f} s ({kind}; "
                          f"{self.rebase_after} values in a row continue the new time)")
        self.rejected += 1
        return False, (f"/clock value {t_ns * 1e-9:.6f} s rejected: {kind} of the clock "
                       f"{self.now_ns * 1e-9:.6f} s (a stray /clock publisher?)")


class ClockTimer:
    """A periodic callback on simulated time, driven by the node's accepted /clock values (``guard_clock``)
    instead of an rclpy timer; the same interface as the rclpy ``Timer`` the nodes use (``cancel``,
    ``reset``, ``timer_period_ns``, ``is_canceled``).

    Under use_sim_time the lockstep's cycles (ik_node's IK cycle, trajectory_node's setpoint tick) must fire
    at every clock value they are due at. rclpy's events executor sometimes left a ROS-time timer due exactly
    at a held /clock value unfired (a stalled lockstep), which kept every sim-time node on the
    SingleThreadedExecutor, at twice its CPU per message (docs/simtime.md "Speed"). A ClockTimer fires from
    the /clock callback itself, after the node's clock has taken the value: when ``t >= due``, once, with the
    next due time the first period boundary after ``t`` (missed periods are skipped, as rclpy's timers do).
    """

    def __init__(self, period_s: float, callback: Callable[[], None], now_ns: int = 0) -> None:
        self.timer_period_ns = seconds_to_ns(period_s)
        if self.timer_period_ns <= 0:
            raise ValueError(f"ClockTimer period must be > 0 s, got {period_s}")
        self.callback = callback
        self._now_ns = now_ns
        self._due_ns: int | None = now_ns + self.timer_period_ns

    def is_canceled(self) -> bool:
        return self._due_ns is None

    def cancel(self) -> None:
        self._due_ns = None

    def reset(self) -> None:
        """Start (again): the next call one period after the current clock value."""
        self._due_ns = self._now_ns + self.timer_period_ns

    def on_clock(self, t_ns: int) -> None:
        """An accepted /clock value (the node clock already shows it): fire if due."""
        self._now_ns = t_ns
        due = self._due_ns
        if due is None or t_ns < due:
            return
        self._due_ns = due + ((t_ns - due) // self.timer_period_ns + 1) * self.timer_period_ns
        self.callback()
