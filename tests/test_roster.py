"""The roster (agents/core/roster.py): each robot's newest state under the ordering rule, and
its liveness; the watch model and the supervisor read their states from it."""

from __future__ import annotations

from pathlib import Path

from agents.core.ordering import FUTURE_TOLERANCE
from agents.core.roster import Roster
from agents.scenario.catalog import resolve_scenario
from agents.supervisor import Supervisor
from transport.codec import encode
from transport.config import SessionSettings
from transport.messages import State


def st(rid: int, t: float, seq: int = 1, x: float = 0.0) -> State:
    return State(id=rid, seq=seq, t=t, pose=(x, 0.0, 0.0), vel=(0.0, 0.0, 0.0))


def test_offer_keeps_the_newest_by_order_time_not_by_seq() -> None:
    r = Roster([4, 7])
    assert r.offer(st(7, 100.0, seq=5), 100.01) == "newer"
    assert r.offer(st(7, 99.0, seq=6), 100.02) == "stale"  # older send time, later seq
    assert r.offer(st(7, 100.1, seq=1), 100.11) == "newer"  # a restart: seq back to 1
    assert r.offer(st(9, 100.0), 100.0) == "unknown"
    assert r.offer(st(4, 100.0 + FUTURE_TOLERANCE + 1.0), 100.0) == "future"
    assert r.state(1) is not None and r.state(1).t == 100.1  # type: ignore[union-attr]
    assert r.index(7) == 1 and r.index(9) is None and r.index(None) is None
    assert 0 not in r and len(r) == 1


def test_a_stale_flood_does_not_replace_the_newest_state() -> None:
    r = Roster([1, 2])
    r.offer(st(1, 1000.0, seq=40, x=5.0), 1000.0)
    for k in range(1000):  # seq 1, sent 1000 s before
        assert r.offer(st(1, 0.0, seq=1, x=-50.0), 1000.0 + k * 1e-4) == "stale"
    h = r.get(0)
    assert h is not None and h.state.pose[0] == 5.0 and h.received == 1000.0


def test_fresh_missing_forget_and_liveness() -> None:
    r = Roster([1, 2, 3])
    r.offer(st(1, 10.0), 10.0)
    r.offer(st(2, 9.0), 9.0)
    assert r.fresh(0, 10.4, 0.5) is not None and r.fresh(1, 10.4, 0.5) is None
    assert r.missing(10.4, 0.5) == [1, 2]
    assert r.alive_of(0) is None and r.alive == frozenset()
    r.set_alive(0, True)
    r.set_alive(1, False)
    assert r.alive == {0} and r.alive_of(1) is False
    assert r.state(1) is not None  # a lost robot's last state stays until forgotten
    r.forget(1)
    assert r.state(1) is None and [j for j, _ in r.heard()] == [0]
    assert r.offer(st(2, 1.0), 11.0) == "newer"  # forgotten: any time is taken again


def test_the_supervisors_formation_ignores_a_flood_of_stale_copies(tmp_path: Path) -> None:
    """The supervisor's state handling fed a stale flood: its formation error stays put."""
    sc = resolve_scenario("chain:3")
    sup = Supervisor(sc, SessionSettings(), tmp_path, progress=None)
    keys = sup.keys
    t = 5000.0
    slots = [(0.0, 0.0), (0.0, 1.5), (0.0, 3.0)]  # chain:N: each 1.5 m north of its leader
    for rid, (x, y) in zip(sc.ids, slots, strict=True):
        s = State(id=rid, seq=40, t=t, pose=(x, y, 0.0), vel=(0.0, 0.0, 0.0))
        sup._on_state(keys.state(rid), encode(s), t + 0.001)
    base = sup.formation_error()
    assert base is not None and base < 0.01
    stale = encode(State(id=1, seq=1, t=t - 1000.0, pose=(3.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0)))
    for k in range(2000):
        sup._on_state(keys.state(1), stale, t + 0.002 + k * 1e-5)
    assert sup.formation_error() == base
