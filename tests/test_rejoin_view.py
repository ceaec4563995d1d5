"""A robot back from a partition sees the fleet's tokens come back one by one: a partial view
(issue 28). It announces no repair the repair rule would not give for the robots it sees,
whatever order the tokens and the first states come back in."""

from __future__ import annotations

import time

from hypothesis import given, settings
from hypothesis import strategies as st

from agents.robot.agent import RobotAgent
from agents.scenario.catalog import resolve_scenario
from cluster.formation import effective_tree
from tests.fakes import FakeNode
from transport.codec import decode
from transport.config import SessionSettings
from transport.messages import Event, State


def _agent() -> tuple[RobotAgent, FakeNode]:
    sc = resolve_scenario("chain:3")
    a = RobotAgent(sc, sc.ids[2], SessionSettings())
    node = FakeNode()
    a.node = node  # type: ignore[assignment]
    a.supervisor_seen = True
    a.track.t0 = time.time()  # the trajectory runs
    a.refresh_tree(time.time())
    assert a.current_leader == 1
    return a, node


def _repairs(a: RobotAgent, node: FakeNode, since: int, t: float = 0.0) -> list[Event]:
    """The repair events published from ``since`` on that were made at ``t`` or later (what
    the robot sends again from before its return is not new)."""
    evs = [decode(p, Event) for k, p in node.published[since:] if k == a.events_key]
    return [e for e in evs if isinstance(e, Event) and e.what == "repair" and e.t >= t]


def _state(a: RobotAgent, j: int, seq: int) -> State:
    rid = a.sc.ids[j]
    return State(rid, seq, time.time(), (0.0, 1.5 * j, 0.0), (0.0, 0.0, 0.0),
                 role="leader" if j == 0 else "follower")


def _cut_off(a: RobotAgent) -> None:
    now = time.time()
    a.on_supervisor(a.keys.supervisor_alive, False, now)
    for j in (0, 1):
        a.on_alive(a.keys.alive(a.sc.ids[j]), False, now)
    assert a.cut_off


def _consistent(a: RobotAgent, ev: Event) -> bool:
    """The repair rule's leader for the robots the event says are alive (none rejoining)."""
    members = frozenset(a.sc.ids.index(r) for r in ev.detail["alive"])  # type: ignore[union-attr]
    values, _, _ = a.shape.current(time.time())
    lead = effective_tree(a.sc.definition, values, members).leader_of(a.index)  # type: ignore[arg-type]
    want = None if lead is None else a.sc.ids[lead]
    role = "follower" if want is not None else ("leader" if a.quorum() else "follower")
    return ev.detail["new_leader"] == want and ev.detail["role"] == role


@settings(max_examples=30, deadline=None)
@given(order=st.permutations(["sup", 0, 1]), heard_first=st.permutations([0, 1]))
def test_a_robot_back_from_a_partition_announces_only_what_the_rule_gives(order, heard_first):
    a, node = _agent()
    _cut_off(a)
    back, t_back = len(node.published), time.time()
    for who in order:  # the tokens come back, in any order
        if who == "sup":
            a.on_supervisor(a.keys.supervisor_alive, True, time.time())
        else:
            a.on_alive(a.keys.alive(a.sc.ids[who]), True, time.time())
    for seq, j in enumerate(heard_first, start=1):  # then the first states
        a.accept_state(_state(a, j, seq), time.time())
    assert a.current_leader == 1  # back behind robot 2, as designed
    evs = _repairs(a, node, back, t_back)
    assert evs, "the return to robot 2 is announced"
    bad = [e.detail for e in evs if not _consistent(a, e)]
    assert bad == []


def test_a_repair_held_for_an_unheard_robot_is_announced_within_one_lease() -> None:
    """A robot that came back but says nothing holds the announcement one lease at most."""
    a, node = _agent()
    _cut_off(a)
    back, t_back = len(node.published), time.time()
    a.on_alive(a.keys.alive(a.sc.ids[0]), True, time.time())
    a.on_supervisor(a.keys.supervisor_alive, True, time.time())
    assert _repairs(a, node, back, t_back) == [] and a.held is not None
    old, role, t_detect, _ = a.held
    a.held = (old, role, t_detect, time.time() - 0.001)  # one lease later
    a.announce_repair()
    evs = _repairs(a, node, back, t_back)
    assert len(evs) == 1 and a.held is None


def test_what_a_cut_off_robot_said_is_sent_again_when_it_is_back() -> None:
    """The halts of a robot cut off (and what it said just before) are published again, the
    same bytes with their own times, once it sees a quorum again; stats are not."""
    a, node = _agent()
    a.event("halt", {"reason": "stale_leader"})  # its leader went quiet first
    a.publish_stats()
    _cut_off(a)
    said = [(k, p) for k, p in node.published if k == a.events_key]
    halts = [p for _, p in said if decode(p, Event).what == "halt"]
    assert len(halts) == 2  # stale_leader, then no_quorum
    mark = len(node.published)
    a.on_alive(a.keys.alive(a.sc.ids[0]), True, time.time())  # a quorum again: back
    again = [p for k, p in node.published[mark:] if k == a.events_key]
    assert [p for p in again if p in halts] == halts
    assert all(decode(p, Event).what != "stats" for p in again)
    assert not a.keeping and not a.kept_events


def test_the_supervisor_records_an_event_sent_again_once(tmp_path) -> None:
    from agents.supervisor import Supervisor

    sc = resolve_scenario("chain:3")
    sup = Supervisor(sc, SessionSettings(), tmp_path, progress=None)
    key = sup.keys.robot_events(3)
    ev = Event(t=100.0, what="halt", robot=3, detail={"reason": "no_quorum"})
    assert sup._first_time(key, ev) and not sup._first_time(key, ev)
    later = Event(t=100.5, what="halt", robot=3, detail={"reason": "no_quorum"})
    assert sup._first_time(key, later)  # another halt, said again later, is new
