"""When a periodic follower ticks: phase-locked to its leader's states, or free-running.

A free-running 20 Hz follower keeps a fixed, random phase to its leader's loop, so every hop
waits a random 0-50 ms that holds for the whole run. A phase-locked follower's tick is due
:data:`LOCK_MARGIN` s after its leader's next state is due (the last one's arrival plus whole
periods), so a hop costs transport plus compute. The robot agent steps as soon as that state
arrives, woken by it, never within half a period of its last tick, and waits for a state
that is late for :func:`late_wait` past the tick (``RobotAgent._await_leader``). It falls
back to its free-running schedule while the leader is silent. :class:`Ticker` is the rule
for the ticks, without I/O (tests/test_timing.py).
"""

from __future__ import annotations

from typing import Literal, get_args

__all__ = ["BALANCE_BOUND", "CAP_TOLERANCE", "FRESH_TOLERANCE", "LATE_SHARE", "LOCK_MARGIN",
           "TIMINGS", "LeadBalance", "RateCap", "Ticker", "Timing", "late_wait"]

#: How a periodic follower places its ticks.
Timing = Literal["locked", "free"]
#: Allowed values of :data:`Timing`.
TIMINGS: tuple[Timing, ...] = get_args(Timing)

#: A phase-locked follower's tick is due this long (s) after its leader's state is: enough for
#: the arrival jitter seen on loopback (p99 under 1 ms), far below a period.
LOCK_MARGIN = 0.002

#: Periods a phase-locked follower waits past its tick for a leader state that is late (on a
#: loaded machine the leader's own wake can slip, and a chain adds up its leaders' slips):
#: one, until the lock would be lost. A step without the state uses the previous one, and
#: the late state then makes one step more; its followers step on both, so down a chain the
#: surplus adds up. With a fifth of a period a 50-robot chain on a loaded machine published
#: 25-27 Hz instead of 20; with one period, 20.0-21.4 Hz with 6-12% host steal (median
#: robot), and 20.0 with none. Three periods cut the surplus under 9-12% steal (15 states
#: computed from a leader state used before, against 180), but a follower then waits for a
#: slow leader instead of keeping its own rate: under 26% steal the median robot fell to
#: 16.6 Hz, against 19.5 with one period (BENCHMARKS.md).
LATE_SHARE = 1.0

#: How far (periods) a step may come before its slot in :class:`RateCap`'s schedule: over any
#: window of W s a robot then steps at most W x rate + 1 + this many times. With half a period
#: a follower behind a leader that stalls and catches up fell 5% under the rate; with one, it
#: kept it exactly (tests/test_rate_cap.py's leader).
CAP_TOLERANCE = 1.0

#: How far (periods) a step that takes a new leader state may come before its slot in
#: :class:`RateCap`'s schedule. Such a step is held only past this, which a follower whose
#: leader keeps the rate never reaches, so the hold does not set its phase; a leader's burst
#: (a starved leader catching up) is still capped.
FRESH_TOLERANCE = 3.0

#: How many states :class:`LeadBalance` lets a follower be ahead of (or behind) its leader
#: before it forgets the difference (a leader silent for longer, or a burst of merges).
BALANCE_BOUND = 4


def late_wait(period: float, timing: Timing, locked: bool) -> float:
    """How long (s) a follower whose tick finds no new leader state waits for one:
    :data:`LATE_SHARE` periods when it is phase-locked to a leader that is not silent, else 0
    (a free-running loop, or one that lost its leader, steps on time)."""
    return LATE_SHARE * period if timing == "locked" and locked else 0.0


class Ticker:
    """The tick schedule of one control loop (times in monotonic seconds).

    Parameters
    ----------
    period : float
        Control period (s).
    timing : {"locked", "free"}
    start : float
        Time of the first tick.
    margin : float
        :data:`LOCK_MARGIN` by default.
    """

    def __init__(self, period: float, timing: Timing, start: float,
                 margin: float = LOCK_MARGIN) -> None:
        self.period = period
        self.timing = timing
        self.margin = margin
        self.scheduled = start

    def locked(self, now: float, arrival: float | None) -> bool:
        """Whether a tick at ``now`` is phase-locked: timing ``"locked"`` and the leader's
        latest state (arrived at ``arrival``) at most two periods old."""
        return (self.timing == "locked" and arrival is not None
                and now - arrival <= 2 * self.period)

    def restart(self, at: float) -> None:
        """The robot ticked at ``at`` off the schedule (a locked follower that gave up
        waiting for a late state): the free-running schedule goes on from there, so the
        next free tick is a period later, not at once."""
        self.scheduled = max(self.scheduled, at)

    def next(self, now: float, arrival: float | None) -> float:
        """The next tick after one at ``now``; ``arrival``: when the latest state of the
        leader arrived (None when there is no leader to lock to).

        A locked tick is at least half a period after ``now``: the state just used is never
        ticked for twice, and the free-running schedule goes on from the locked phase.
        """
        if arrival is None or not self.locked(now, arrival):
            self.scheduled += self.period  # free-running (no leader, or it is silent)
            if self.scheduled < now - self.period:  # fell behind (busy or stopped): resync
                self.scheduled = now
            return self.scheduled
        due = arrival + self.margin
        while due < now + self.period / 2:
            due += self.period
        self.scheduled = due
        return due


class RateCap:
    """At most the asked rate, whatever wakes the loop: a virtual schedule (the generic cell
    rate algorithm) that gives every step a slot one period after the previous slot, or after
    the step itself when it came late. A step may come :data:`CAP_TOLERANCE` periods before
    its slot (:data:`FRESH_TOLERANCE` if it takes a new leader state), no earlier, so over
    any window of W s there are at most ``W / period + 1 + FRESH_TOLERANCE`` steps.

    A phase-locked follower steps on its leader's states and, when one is late, once more at
    its deadline without it: without a cap the late state then makes a step of its own, and a
    chain adds its followers' extra steps up (robots published 23.9 Hz at 20 Hz asked, issue
    27). Such a step's longer tolerance (``ControlLoop._wait_for_slot``) keeps the follower on
    its leader's phase; :class:`LeadBalance` keeps the late state from being one too many.

    Parameters
    ----------
    period : float
        Control period (s); :meth:`hold` and :meth:`took` may be given another (the rate
        changed).
    """

    def __init__(self, period: float) -> None:
        self.period = period
        self.slot: float | None = None  # when the next step's slot is (monotonic s)

    def hold(self, now: float, period: float | None = None, fresh: bool = False) -> float:
        """How long (s) a step at ``now`` must wait for its slot (0: it may step now);
        ``fresh``: the step takes a new leader state, which may come :data:`FRESH_TOLERANCE`
        periods before its slot."""
        if self.slot is None:
            return 0.0
        p = self.period if period is None else period
        return max(0.0, self.slot - (FRESH_TOLERANCE if fresh else CAP_TOLERANCE) * p - now)

    def took(self, now: float, period: float | None = None) -> None:
        """A step ran at ``now``: the next slot is a period after this one's."""
        if period is not None:
            self.period = period
        self.slot = max(self.slot if self.slot is not None else now, now) + self.period


class LeadBalance:
    """States a follower published against the leader states it took: one out for one in.

    A step without a new leader state (the leader is late: a deadline step) publishes and
    stands in for the state that did not come. When that state then arrives, the step on it
    moves the robot but publishes nothing, so down a chain the followers do not pass the
    extra state on and add their own to it. A step that takes two states (merged) publishes
    one, and a later deadline step makes it up. The balance is kept within
    :data:`BALANCE_BOUND` states either way. The root has no leader and no balance; its
    steps are capped in time (:class:`RateCap`).
    """

    def __init__(self) -> None:
        self.balance = 0  # states published minus leader states taken
        self.unpublished = 0  # steps that published nothing (counted for the stats)

    def publish(self, news: int) -> bool:
        """Whether a step that takes ``news`` new leader states publishes a state."""
        if news < 0:
            raise ValueError(f"news must be >= 0, got {news}")
        if news > 0 and self.balance + 1 - news > 0:
            self.balance = max(-BALANCE_BOUND, self.balance - news)
            self.unpublished += 1
            return False
        self.balance = max(-BALANCE_BOUND, min(BALANCE_BOUND, self.balance + 1 - news))
        return True

    def reset(self) -> None:
        """A new leader: nothing is owed to it."""
        self.balance = 0
