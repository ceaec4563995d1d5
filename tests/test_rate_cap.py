"""No state surplus (issue 27): a robot never steps faster than the rate asked, whatever wakes
its loop. The cap's rule (agents/robot/timing.py, RateCap) over random wake-ups, and a real
phase-locked follower's loop (on real mailboxes, without Zenoh) behind a leader whose states
come late: over its window it publishes at most 2% more states than the rate asks."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.robot import loop
from agents.robot.agent import RobotAgent
from agents.robot.timing import CAP_TOLERANCE, FRESH_TOLERANCE, RateCap
from agents.scenario.catalog import resolve_scenario
from tests.fakes import FakeNode
from tests.waiting import until
from transport.codec import decode_state, encode_state
from transport.config import SessionSettings
from transport.messages import State

PERIOD = 0.05


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(0.0, 2 * PERIOD), min_size=2, max_size=300),
       st.floats(PERIOD, 40 * PERIOD))
def test_the_cap_allows_no_more_steps_in_any_window_than_the_rate_and_its_tolerance(gaps,
                                                                                   window):
    cap = RateCap(PERIOD)
    now, steps = 0.0, []
    for gap in gaps:  # the loop wakes after `gap`, waits for its slot, steps
        now += gap
        now += cap.hold(now)
        assert cap.hold(now) == 0.0
        cap.took(now)
        steps.append(now)
    bound = window / PERIOD + 1 + CAP_TOLERANCE + 1e-9
    for i, t0 in enumerate(steps):
        assert sum(1 for t in steps[i:] if t <= t0 + window) <= bound


def test_a_late_step_does_not_make_the_next_wait():
    cap = RateCap(PERIOD)
    cap.took(0.0)
    assert cap.hold(10 * PERIOD) == 0.0  # (long after its slot)
    cap.took(10 * PERIOD)
    cap.took(10.1 * PERIOD)  # (within the tolerance: the slot is 12 periods in)
    assert cap.hold(11.0 * PERIOD) == 0.0  # one period before its slot
    assert cap.hold(10.5 * PERIOD) == pytest.approx(0.5 * PERIOD)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 2 * PERIOD), st.booleans()), min_size=2,
                max_size=300), st.floats(PERIOD, 40 * PERIOD))
def test_steps_on_leader_states_are_capped_too_with_their_own_tolerance(wakes, window):
    """Steps that take a leader state (fresh) may come FRESH_TOLERANCE periods early, the
    others CAP_TOLERANCE: over any window there are at most W / period + 1 + the larger."""
    cap = RateCap(PERIOD)
    now, steps = 0.0, []
    for gap, fresh in wakes:
        now += gap
        now += cap.hold(now, fresh=fresh)
        assert cap.hold(now, fresh=fresh) < 1e-12  # (floating point)
        cap.took(now)
        steps.append(now)
    bound = window / PERIOD + 1 + max(CAP_TOLERANCE, FRESH_TOLERANCE) + 1e-9
    for i, t0 in enumerate(steps):
        assert sum(1 for t in steps[i:] if t <= t0 + window) <= bound


def test_a_step_on_a_leader_state_is_held_only_past_its_tolerance():
    cap = RateCap(PERIOD)
    for _ in range(int(FRESH_TOLERANCE) + 2):  # a burst at one instant
        cap.took(0.0)
    ahead = (int(FRESH_TOLERANCE) + 2) * PERIOD  # the next slot
    assert cap.hold(0.0) == pytest.approx(ahead - CAP_TOLERANCE * PERIOD)
    assert cap.hold(0.0, fresh=True) == pytest.approx(ahead - FRESH_TOLERANCE * PERIOD)


@pytest.fixture
def follower(monkeypatch: pytest.MonkeyPatch) -> RobotAgent:
    monkeypatch.setattr(loop, "ARRIVAL_SLICE", 30.0)  # only arrivals and deadlines wake it
    sc = resolve_scenario("chain:3")
    a = RobotAgent(sc, sc.ids[2], SessionSettings(), rate=1.0 / PERIOD)
    a.node = FakeNode()  # type: ignore[assignment]
    a.supervisor_seen = True
    a.refresh_tree(time.time())
    assert a.current_leader == 1 and a.mode == "periodic" and a.timing == "locked"
    return a


def _behind_leader(a: RobotAgent, offsets: Sequence[float],
                   wait: Callable[[dict[int, float], FakeNode], None]) -> dict[int, float]:
    """Run follower ``a``'s loop while its leader's states 1, 2, ... land in its mailbox
    ``offsets`` periods after a common start, until ``wait`` returns; returns when each state
    was put there (seq -> wall time)."""
    stop = threading.Event()
    box = a.mailboxes[1]
    key = a.keys.state(a.sc.ids[1])
    t0 = time.monotonic() + 0.1
    arrived: dict[int, float] = {}

    def leader() -> None:
        for k, off in enumerate(offsets, start=1):
            if stop.wait(max(0.0, t0 + off * PERIOD - time.monotonic())):
                return
            arrived[k] = time.time()
            box.keep(key, encode_state(State(a.sc.ids[1], k, time.time(), (0.0, 0.0, 0.0),
                                             (0.0, 0.0, 0.0), role="follower")), time.time())

    threads = [threading.Thread(target=leader, daemon=True),
               threading.Thread(target=a.loop.run, daemon=True)]
    for t in threads:
        t.start()
    try:
        wait(arrived, a.node)  # type: ignore[arg-type]
    finally:
        stop.set()
        a.stop("test")
        for t in threads:
            t.join(5)
    return arrived


def test_a_follower_behind_a_late_leader_publishes_at_most_2_percent_over_the_rate(follower):
    """Every ten periods the leader's states stop for three periods, then the late ones come
    0.6 periods apart (a leader that stalled and catches up): the follower steps on its own
    schedule while they are missing, and uncapped it then stepped on each late state too
    (10% over the rate, measured). Capped, it keeps the rate."""
    cycle = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 8.0, 8.6, 9.2, 9.8)  # (periods into a cycle)
    offsets = [10 * (k // 10) + cycle[k % 10]
               for k in range(1, int(30 / PERIOD))]  # (far longer than the test runs)
    counts: list[tuple[float, int]] = []

    def window(_: dict[int, float], node: FakeNode) -> None:
        until(lambda: len(node.published) >= 10, 10, "the follower to step")
        w0 = time.monotonic()
        counts.append((w0, len(node.published)))
        until(lambda: time.monotonic() >= w0 + 5.0, 10, "the window")
        counts.append((time.monotonic(), len(node.published)))

    a = follower
    _behind_leader(a, offsets, window)
    (w0, n0), (w1, n1) = counts
    steps = n1 - n0
    asked = (w1 - w0) / PERIOD
    assert a.idle_steps > 0  # (late states did make it step without them)
    assert steps <= 1.02 * asked, (steps, asked, dict(a.loop.ticks))
    assert steps >= 0.75 * asked, (steps, asked)  # (and it did keep stepping)


def test_a_capped_follower_keeps_its_phase_lock(follower):
    """The leader's phase runs early (20 states 0.9 periods apart: its own leader caught up,
    say), then it sends every period again, half a period off its old phase. When the cap
    held every early step, a held step kept the cap's phase once its tolerance was spent,
    and the follower then stepped about 26 ms after each of its leader's states for good (up
    to 145 ms a hop in chain:200, BENCHMARKS.md). A step on a new leader state is not held:
    the follower steps on its leader's states as they arrive, and uses every one (none is
    passed over, as the reverted relock did)."""
    a = follower
    offsets = ([float(k) for k in range(10)] + [10.0 + 0.9 * k for k in range(20)]
               + [28.5 + k for k in range(120)])  # (periods after t0: half a period off)
    last = len(offsets)
    arrived = _behind_leader(a, offsets, lambda arrived, _: until(
        lambda: last in arrived and time.time() > arrived[last] + 2 * PERIOD, 30,
        "the leader's last state"))
    node: FakeNode = a.node  # type: ignore[assignment]
    used, lags = set(), []  # the follower's step after the leader state it used
    for _, payload in node.published:
        s = decode_state(payload)
        if s.src is not None:
            used.add(s.src.leader_seq)
            if s.src.leader_seq > last - 40:
                lags.append(s.t - arrived[s.src.leader_seq])
    assert len(lags) >= 30, lags
    assert sorted(lags)[len(lags) // 2] < 0.1 * PERIOD, sorted(lags)
    # no state of the steady part was passed over (the reverted relock lost such steps)
    assert len(set(range(31, last + 1)) - used) <= 2, sorted(set(range(31, last + 1)) - used)
