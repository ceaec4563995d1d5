"""Which events the live views and the supervisor's log show, and how they read."""

from __future__ import annotations

from agents.views.events import watched
from transport.messages import Event


def test_a_halt_reads_with_its_reason_as_a_warning() -> None:
    shown = watched(Event(t=1.0, what="halt", robot=3,
                          detail={"reason": "stale_leader", "leader": 2}))
    assert shown is not None and shown.level == "warning"
    assert shown.text == "robot 3 halt: stale_leader {'leader': 2}"


def test_repairs_rejoins_and_rewirings_are_shown_and_stats_are_not() -> None:
    rep = watched(Event(t=1.0, what="repair", robot=3,
                        detail={"old_leader": 2, "new_leader": 1, "role": "follower"}))
    assert rep is not None and rep.text == "robot 3 repair: leader 2 -> 1 (role follower)"
    back = watched(Event(t=2.0, what="rejoined", robot=2, detail={"error_m": 0.04}))
    assert back is not None and back.text == "robot 2 rejoined (error 0.04 m)"
    assert watched(Event(t=2.0, what="rewired", robot=2, detail={"lost": [1]})) is not None
    assert watched(Event(t=3.0, what="stats", robot=2, detail={})) is None
