"""A robot agent's control loop: when each step runs, on a thread of its own.

The root and centralized members step on a fixed-rate schedule; a periodic follower is
phase-locked to its leader (:mod:`agents.robot.timing`) and sleeps on its leader's mailbox
until the next state arrives; an event-mode follower is stepped by its leader's states and
steps here only when none came for two periods. Every step holds the node's lock.
"""

from __future__ import annotations

import time
from typing import Literal, Protocol

from agents.core.memory import TRIM_AFTER, trim
from agents.robot.timing import RateCap, Ticker, Timing, late_wait
from agents.scenario.spec import ControlMode
from transport.bridge import Node
from transport.mailbox import Mailbox

__all__ = ["ARRIVAL_SLICE", "ControlLoop", "LoopHost", "TickCause"]

#: The longest (s) a phase-locked follower sleeps on its leader's mailbox before it looks
#: whether it must stop: longer than a 20 Hz period, so the state's arrival, not the slice,
#: ends the sleep (a slice of one period woke it twice a step).
ARRIVAL_SLICE = 0.1

#: What ended a wait of the periodic loop: the leader's state, its deadline, the schedule
#: (free-running, a root, or a leader gone silent), or a repair.
TickCause = Literal["arrival", "deadline", "schedule", "repair"]


class LoopHost(Protocol):
    """What the control loop reads of its robot and asks it to do."""

    node: Node | None
    period: float
    timing: Timing
    mode: ControlMode
    #: wall-clock time (s) of the last step
    last_step: float
    #: monotonic time the current leader's newest state came, if one did
    arrival: float | None
    #: the current leader's states accepted since the last step
    news: int

    @property
    def threads_stopping(self) -> bool:
        """The service is stopping: the loop's thread must return."""
        ...

    def pause(self, seconds: float) -> bool:
        """Sleep up to ``seconds`` (stop-aware); True when the service is stopping."""
        ...

    def following(self) -> bool:
        """The robot follows a leader now."""
        ...

    def leader_mailbox(self) -> Mailbox | None:
        """The mailbox of the current leader's states, if the robot polls one."""
        ...

    def collect(self) -> None:
        """Take what arrived in the mailboxes (holding the node's lock)."""
        ...

    def step(self) -> None:
        """One control step (holding the node's lock)."""
        ...


class ControlLoop:
    """The loop that places a robot's steps.

    Parameters
    ----------
    host : LoopHost
        The robot it steps.

    Attributes
    ----------
    ticks : dict of str to int
        How many waits each :data:`TickCause` ended.
    heap_trimmed : bool
        Whether the loop has given start-up's freed heap back (:mod:`agents.core.memory`).
    """

    def __init__(self, host: LoopHost) -> None:
        self.host = host
        self.ticks: dict[TickCause, int] = {"arrival": 0, "deadline": 0, "schedule": 0,
                                            "repair": 0}
        self.heap_trimmed = False
        #: the cap on the step rate of the running loop (set by :meth:`run`)
        self.cap: RateCap | None = None

    def _event_paced(self) -> bool:
        """An event-mode follower that stepped within two periods: its leader paces it."""
        h = self.host
        return (h.mode == "event" and h.following()
                and time.time() - h.last_step < 2 * h.period)

    def run(self) -> None:
        """The loop, on a thread of its own (a timed wake there costs about a quarter of one
        through the event loop); every step holds the node's lock."""
        h = self.host
        node = h.node
        if node is None:
            return
        ticker = Ticker(h.period, h.timing, time.monotonic())
        cap = self.cap = RateCap(h.period)
        h.last_step = time.time()  # start-up (setup, history) is not a stall
        trim_at: float | None = time.monotonic() + TRIM_AFTER
        while True:
            if trim_at is not None and time.monotonic() >= trim_at:
                # what start-up freed goes back to the system, once (agents.core.memory); here at
                # the top, as an event-mode follower's loop below goes round without stepping
                self.heap_trimmed = trim()
                trim_at = None
            if self._event_paced():
                # leader states step the robot; step here only when none came for two
                # periods, so a silent leader still gets the stale-state stop
                if h.pause(2 * h.period - (time.time() - h.last_step)):
                    return
                continue
            # never faster than the rate asked, whatever woke the loop (RateCap): a step that
            # takes no new leader state and comes before its slot waits for it
            if self._wait_for_slot(cap):
                return
            with node.lock:
                if h.threads_stopping:
                    return  # finish() may have stopped the base: no step after it
                h.collect()
                if not self._event_paced():
                    h.step()  # (an event step may have come while waiting for the lock)
                    cap.took(time.monotonic(), h.period)
                following = h.following()
            now = time.monotonic()
            due = ticker.next(now, h.arrival if following else None)
            box = h.leader_mailbox() if following and h.mode == "periodic" else None
            late = late_wait(h.period, h.timing, ticker.locked(now, h.arrival))
            if box is not None and late > 0:
                # phase-locked: step on the leader's next state as it arrives, at the latest
                # when the lock would be lost (agents.robot.timing.LATE_SHARE)
                got = self.await_leader(box, now + h.period / 2, due + late)
                if got == "stop":
                    return
                self.ticks[got] += 1
                if got == "deadline":  # this step is the slot's tick: the free-running
                    ticker.restart(time.monotonic())  # schedule must not add one at once
            elif h.pause(due - time.monotonic()):
                return
            elif h.mode == "periodic":
                self.ticks["schedule"] += 1

    def _wait_for_slot(self, cap: RateCap) -> bool:
        """Hold a step until its slot in ``cap``; True when the service is stopping.

        A step on a new leader state is held only when it comes more than
        :data:`~agents.robot.timing.FRESH_TOLERANCE` periods early: one held within the
        cap's own tolerance kept the cap's phase, and the follower then stepped that late
        after each of its leader's states for good. A step without one (a deadline or a
        free-running tick) is held to the cap's tolerance, and still takes a leader state
        that arrives meanwhile, at once.
        """
        h = self.host
        fresh = h.news > 0
        hold = cap.hold(time.monotonic(), h.period, fresh=fresh)
        if hold <= 0.0:
            return False
        if fresh:
            return h.pause(hold)
        box = h.leader_mailbox() if h.following() and h.mode == "periodic" else None
        if box is None:
            return h.pause(hold)
        now = time.monotonic()
        return self.await_leader(box, now, now + hold) == "stop"

    def await_leader(self, box: Mailbox, earliest: float,
                      deadline: float) -> Literal["arrival", "deadline", "repair", "stop"]:
        """Sleep until the leader's next state is in ``box``, woken by its arrival (one wake
        per step, and no margin on the hop), but not before ``earliest`` (never two ticks
        within half a period) and not after ``deadline`` (monotonic s). Returns whether a
        state came, the deadline passed, the robot lost its leader (it leads now: step at
        once), or the service is stopping.

        What arrives is checked at once (:meth:`LoopHost.collect`, holding the node's lock): only a
        state of the leader that is accepted ends the wait, so a malformed, forged-id or
        stale sample on the leader's key is counted and the robot sleeps on; it cannot set
        when the robot steps.

        A repair that gives the robot another leader wakes it (:meth:`Mailbox.wake`): it
        goes on waiting on the new leader's mailbox, with the whole late wait for the new
        leader's first state.
        """
        h = self.host
        while True:
            if h.threads_stopping:
                return "stop"
            now = time.monotonic()
            if box.waiting:
                node = h.node
                if node is None:
                    return "stop"
                with node.lock:
                    h.collect()
                    came = h.news > 0
                if came:
                    return "stop" if h.pause(earliest - time.monotonic()) else "arrival"
                continue  # rejected or stale (counted): wait on
            if now >= deadline:
                return "deadline"
            box.wait(min(deadline - now, ARRIVAL_SLICE))  # (stop-aware slices)
            current = h.leader_mailbox()
            if current is not box:  # repaired meanwhile
                if current is None or not h.following():
                    return "repair"
                box = current
                deadline = max(deadline, time.monotonic()
                               + late_wait(h.period, h.timing, True) + h.period)
