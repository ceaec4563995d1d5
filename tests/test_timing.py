"""The tick rule of periodic followers (agents/robot/timing.py): a phase-locked follower ticks a
margin after its leader's state is due, whatever its own start phase, never twice for one
state and without its schedule running ahead; a free-running one keeps its own schedule; a
silent leader makes a locked follower run free from the locked phase."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from agents.robot.timing import LATE_SHARE, LOCK_MARGIN, Ticker, late_wait

PERIOD = 0.05


@settings(max_examples=300, deadline=None)
@given(st.floats(0, PERIOD), st.floats(0, PERIOD), st.lists(st.floats(0, 0.0015), min_size=5,
                                                          max_size=40))
def test_a_locked_follower_ticks_a_margin_after_each_leader_state(phase, start, jitter):
    arrivals = [phase + k * PERIOD + j for k, j in enumerate(jitter)]
    t = Ticker(PERIOD, "locked", start)
    now = start
    for _ in range(3 * len(arrivals)):
        seen = [a for a in arrivals if a <= now]
        due = t.next(now, seen[-1] if seen else None)
        coming = [a for a in arrivals if a > now]
        if seen and coming and len(seen) >= 2:  # locked: just after the next state arrives
            assert 0 < due - coming[0] <= LOCK_MARGIN + 0.0015 + 1e-12, (due, coming[0])
        now = due
        if now > arrivals[-1]:
            break


@given(st.floats(0, 10), st.integers(1, 50))
def test_a_free_running_follower_keeps_its_own_period(start, n):
    t = Ticker(PERIOD, "free", start)
    now = start
    for k in range(1, n + 1):
        now = t.next(now, arrival=now - 0.001)  # a leader state just came: ignored
        assert abs(now - (start + k * PERIOD)) < 1e-9


def test_a_silent_leader_makes_a_locked_follower_run_free():
    t = Ticker(PERIOD, "locked", 0.0)
    assert t.next(0.0, arrival=None) == PERIOD
    assert t.next(PERIOD, arrival=PERIOD - 3 * PERIOD) == 2 * PERIOD  # last state too old


def test_a_follower_that_fell_behind_resyncs_instead_of_bursting():
    t = Ticker(PERIOD, "free", 0.0)
    assert t.next(5.0, arrival=None) == 5.0  # stalled 5 s: next tick now, not 100 at once


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-0.004, 0.004), min_size=50, max_size=400))
def test_late_and_early_states_never_make_two_ticks_a_period_nor_run_the_schedule_ahead(jit):
    """Regression: a state arriving just after its predicted time made a second tick within
    a few ms, and each such tick moved the free-running schedule a period ahead, so a follower
    whose leader then went silent slept for a second."""
    t = Ticker(PERIOD, "locked", 0.0)
    now, ticks = 0.0, [0.0]
    arrivals = [k * PERIOD + 0.01 + j for k, j in enumerate(jit)]
    for _ in range(len(arrivals) * 2):
        seen = [a for a in arrivals if a <= now]
        due = t.next(now, seen[-1] if seen else None)
        assert due - now >= PERIOD / 2 - 1e-12
        ticks.append(due)
        now = due
        if now > arrivals[-1]:
            break
    # the leader goes silent: the next free-running ticks follow at once, a period apart
    silent = now + 3 * PERIOD
    after = t.next(silent, arrivals[-1])
    assert silent <= after <= silent + PERIOD + 1e-9, (after - silent)


@settings(max_examples=200, deadline=None)
@given(st.floats(1e-3, 1.0), st.sampled_from(["locked", "free"]), st.booleans())
def test_only_a_locked_follower_waits_for_a_late_state_and_never_long(period, timing, locked):
    """A phase-locked follower with a live leader waits a share of a period for a late
    state (at most a period, until its lock would be lost); a free-running one, or
    one whose leader is silent, does not wait."""
    wait = late_wait(period, timing, locked)  # type: ignore[arg-type]
    if timing == "locked" and locked:
        assert wait == LATE_SHARE * period
        assert wait <= period  # (until the lock would be lost, two periods after the state)
    else:
        assert wait == 0.0


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 10), st.floats(0, PERIOD), st.floats(0, PERIOD))
def test_a_tick_off_the_schedule_is_not_followed_by_another_at_once(arrival, eps, slip):
    """Regression: a locked follower that gave up waiting for a late state stepped at its
    deadline, after which the free-running schedule, a period behind, ticked again at once."""
    t = Ticker(PERIOD, "locked", arrival)
    now = arrival + eps
    due = t.next(now, arrival)  # locked on the state that came at ``arrival``
    deadline = due + late_wait(PERIOD, "locked", True) + slip  # no state came: step here
    t.restart(deadline)
    after = t.next(deadline, arrival)  # the lock is lost (more than two periods)
    assert after - deadline >= PERIOD - 1e-9
