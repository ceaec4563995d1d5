"""A phase-locked follower's wait for its leader's state (``ControlLoop.await_leader``), on
real mailboxes fed from another thread, without Zenoh: it returns when the state comes (not
before its earliest time), at its deadline when none comes, at once when a repair gives it
another leader (and then waits on that leader's mailbox), and at once when the robot stops."""

from __future__ import annotations

import threading
import time

import pytest

from agents.robot import loop
from agents.robot.agent import RobotAgent
from agents.scenario.catalog import resolve_scenario
from tests.fakes import FakeNode
from tests.waiting import until
from transport.codec import encode_state
from transport.config import SessionSettings
from transport.messages import State

#: A bound far above any wake-up here, far below the deadlines the tests set (s).
PROMPT = 2.0


@pytest.fixture
def agent(monkeypatch: pytest.MonkeyPatch) -> RobotAgent:
    # slices far longer than the test: only an arrival, a wake or the deadline end a wait
    monkeypatch.setattr(loop, "ARRIVAL_SLICE", 30.0)
    sc = resolve_scenario("chain:3")
    a = RobotAgent(sc, sc.ids[2], SessionSettings())
    a.node = FakeNode()  # type: ignore[assignment]
    a.supervisor_seen = True  # (a quorum: it may be repaired)
    a.refresh_tree(time.time())
    assert a.current_leader == 1
    return a


def _arrive(agent: RobotAgent, index: int, seq: int, *, rid: int | None = None,
            t: float | None = None, payload: bytes | None = None) -> None:
    """Put robot ``index``'s state ``seq`` in its mailbox, as Zenoh's thread would (``rid``:
    the id the state claims, ``t``: its time, ``payload``: raw bytes instead)."""
    own = agent.sc.ids[index]
    if payload is None:
        payload = encode_state(State(own if rid is None else rid, seq,
                                     time.time() if t is None else t,
                                     (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), role="follower"))
    agent.mailboxes[index].keep(agent.keys.state(own), payload, time.time())


def _wait_in_thread(agent: RobotAgent, earliest: float, deadline: float) -> tuple[
        threading.Thread, list[tuple[str, float]]]:
    out: list[tuple[str, float]] = []
    box = agent.mailboxes[agent.current_leader]  # type: ignore[index]

    def run() -> None:
        out.append((agent.loop.await_leader(box, earliest, deadline), time.monotonic()))

    t = threading.Thread(target=run, daemon=True)
    t.start()
    until(lambda: box._armed or out, 10, "the follower to sleep on its leader's mailbox")
    return t, out


def test_it_steps_when_the_state_comes_not_before_its_earliest_time(agent):
    now = time.monotonic()
    t, out = _wait_in_thread(agent, now + 0.3, now + 60.0)
    _arrive(agent, 1, 1)
    t.join(PROMPT + 0.3)
    assert out and out[0][0] == "arrival"
    assert now + 0.3 <= out[0][1] < now + 0.3 + PROMPT


def test_it_gives_up_at_its_deadline_when_no_state_comes(agent):
    now = time.monotonic()
    t, out = _wait_in_thread(agent, now, now + 0.15)
    t.join(PROMPT + 0.15)
    assert out and out[0][0] == "deadline" and out[0][1] >= now + 0.15


def test_a_repair_wakes_it_and_it_waits_on_the_new_leaders_mailbox(agent):
    now = time.monotonic()
    old = agent.mailboxes[1]
    t, out = _wait_in_thread(agent, now, now + 60.0)
    agent.on_alive(agent.keys.alive(agent.sc.ids[1]), False, time.time())  # its leader died
    assert agent.current_leader == 0 and 0 in agent.mailboxes and 1 not in agent.mailboxes
    until(lambda: not old._armed, PROMPT, "the follower to leave the old leader's mailbox")
    until(lambda: agent.mailboxes[0]._armed, PROMPT, "the follower to sleep on the new one")
    assert t.is_alive()  # (no state from the new leader yet: still waiting)
    _arrive(agent, 0, 1)
    t.join(PROMPT)
    assert out and out[0][0] == "arrival" and out[0][1] < now + PROMPT


def test_a_stop_wakes_it_at_once(agent):
    now = time.monotonic()
    t, out = _wait_in_thread(agent, now, now + 60.0)
    agent.stop("test")  # (from this thread: no event loop runs here)
    t.join(PROMPT)
    assert out and out[0][0] == "stop" and out[0][1] < now + PROMPT


def test_only_an_accepted_leader_state_ends_the_wait(agent):
    """A malformed sample, one claiming another robot's id and a stale one are counted
    and the follower sleeps on: they cannot set when it steps."""
    _arrive(agent, 1, 5)
    with agent.node.lock:  # (a first state, taken as a tick would)
        agent.collect()
    agent.news = 0  # (stepped on)
    now = time.monotonic()
    t, out = _wait_in_thread(agent, now, now + 60.0)
    before = agent.rejects.total
    _arrive(agent, 1, 0, payload=b"\x93not a state")  # malformed
    until(lambda: agent.rejects.total == before + 1, PROMPT, "the malformed one counted")
    _arrive(agent, 1, 6, rid=agent.sc.ids[0])  # another robot's id on the leader's key
    until(lambda: agent.rejects.total == before + 2, PROMPT, "the forged id counted")
    stale = agent.stale
    _arrive(agent, 1, 4, t=time.time() - 10.0)  # older than the one held
    until(lambda: agent.stale == stale + 1, PROMPT, "the stale one counted")
    until(lambda: agent.mailboxes[1]._armed, PROMPT, "the follower to sleep on")
    assert t.is_alive() and not out
    _arrive(agent, 1, 6)
    t.join(PROMPT)
    assert out and out[0][0] == "arrival"
    assert agent.heard[1][0].seq == 6
