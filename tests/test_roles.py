"""The roles of a robot (agents.robot.roles, agents.robot.potential) against a fake host: a
role computes from what its RoleHost gives it, halts and says why when that is not enough,
and never counts or subscribes itself."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import pytest

from agents.core.shaping import ShapeState
from agents.core.tracking import TrajectoryState
from agents.robot.host import RoleHost
from agents.robot.potential import PotentialMember
from agents.robot.repair import Membership
from agents.robot.roles import ZERO, Follower, Leader, Member
from agents.scenario.catalog import resolve_scenario
from agents.scenario.spec import Scenario
from cluster.leadfollower import LeadFollower
from cluster.single import HolonomicPlant
from transport.messages import Command, State


@dataclass
class FakeHost:
    """A RoleHost whose states, liveness and clock the test sets."""

    sc: Scenario
    index: int
    turns: bool = False
    current_leader: int | None = None
    supervisor_seen: bool = True
    halted: str | None = None
    stale_after: float = 0.5
    membership: Membership | None = None
    states: dict[int, tuple[State, float]] = field(default_factory=dict)
    events: list[tuple[str, dict[str, object]]] = field(default_factory=list)
    halts: list[str] = field(default_factory=list)
    track: TrajectoryState = field(init=False)
    shape: ShapeState = field(init=False)

    def __post_init__(self) -> None:
        self.track = TrajectoryState(self.sc.trajectory)
        self.shape = ShapeState(self.sc.definition, self.sc.shape)
        if isinstance(self.sc.definition, LeadFollower):
            self.membership = Membership(self.sc.definition, self.index)

    @property
    def dependencies(self) -> frozenset[int]:
        return frozenset(self.sc.definition.dependencies()[self.index] - {self.index})

    def start(self, t0: float) -> None:
        self.track.t0 = t0
        self.shape.anchor(t0)

    def hear(self, j: int, state: State, at: float) -> None:
        self.states[j] = (state, at)

    def fresh(self, j: int, now: float) -> State | None:
        h = self.states.get(j)
        return h[0] if h is not None and now - h[1] <= self.stale_after else None

    def leader_state(self, now: float) -> State | None:
        return None if self.current_leader is None else self.fresh(self.current_leader, now)

    def heard_since(self, j: int) -> float | None:
        h = self.states.get(j)
        return None if h is None else h[1]

    def quorum(self) -> bool:
        return self.supervisor_seen

    def halt(self, reason: str, detail: dict[str, object]) -> None:
        if self.halted != reason:
            self.halts.append(reason)
        self.halted = reason

    def unhalt(self) -> None:
        self.halted = None

    def event(self, what: str, detail: dict[str, object]) -> None:
        self.events.append((what, detail))


def _host(ref: str, index: int) -> FakeHost:
    host = FakeHost(resolve_scenario(ref), index)
    _: RoleHost = host  # (the fake is a RoleHost)
    return host


def _state(rid: int, t: float, pose: tuple[float, float, float],
           vel: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> State:
    return State(id=rid, seq=1, t=t, pose=pose, vel=vel, src=None, role="leader")


def test_a_follower_without_its_leaders_state_halts_and_says_why() -> None:
    host = _host("chain:3", 1)
    role = Follower(host)
    now = time.time()
    assert role.command(now, (0.0, 0.0, 0.0), 0.05) == ZERO
    assert host.halts == ["no_leader"]
    host.current_leader = 0
    host.hear(0, _state(1, now - 2.0, (0.0, 0.0, 0.0)), now - 2.0)  # 2 s old: stale
    assert role.command(now, (0.0, 0.0, 0.0), 0.05) == ZERO
    assert host.halts == ["no_leader", "stale_leader"]
    assert host.events == []  # a halt is the host's to announce, not the role's


def test_a_follower_drives_to_its_slot_behind_a_leader_at_rest() -> None:
    """Closed loop on a holonomic plant: from 1 m off, the follower settles at (d, psi)
    from its leader, the shape chain:3 asks (1.5 m at pi/2: due north)."""
    host = _host("chain:3", 1)
    host.current_leader = 0
    role = Follower(host)
    plant = HolonomicPlant((1.0, 0.5, 0.0), host.sc.limits)
    now = time.time()
    host.start(now)
    dt = 0.05
    for k in range(600):
        t = now + k * dt
        host.hear(0, _state(1, t, (0.0, 0.0, 0.0)), t)
        u = role.command(t, plant.pose, dt)
        plant.step(u, dt)
    x, y, _ = plant.pose
    assert host.halted is None
    assert math.hypot(x - 0.0, y - 1.5) < 0.01, (x, y)


def test_a_leader_waits_for_the_trajectory_then_tracks_it() -> None:
    host = _host("chain:3", 0)
    host.halted = "no_quorum"
    role = Leader(host)
    now = time.time()
    assert role.command(now, (0.0, 0.0, 0.0), 0.05) == ZERO  # not started: at rest
    assert role.slot(now) is None
    host.start(now)
    u = role.command(now + 1.0, (0.0, 0.0, 0.0), 0.05)
    assert u != ZERO and host.halted is None  # leading again: not halted
    ref, _ = host.track.sample(now + 1.0)
    assert role.slot(now + 1.0) == pytest.approx(ref[:2])


def test_a_member_keeps_the_newest_command_and_trips_its_watchdog_once() -> None:
    host = _host("paper_centralized_line", 0)
    role = Member(host)
    now = time.time()
    host.start(now)
    first = Command(id=host.sc.ids[0], seq=2, t=now, vel=(0.1, 0.0, 0.0), origin=now)
    older = Command(id=host.sc.ids[0], seq=1, t=now - 0.5, vel=(9.0, 0.0, 0.0), origin=now)
    assert role.take(first, now) and not role.take(older, now + 0.01)
    assert role.command(now + 0.01, (0.0, 0.0, 0.0), 0.05) == first.vel
    late = now + host.sc.command_timeout + 0.1
    assert role.command(late, (0.0, 0.0, 0.0), 0.05) == ZERO
    assert role.command(late + 0.1, (0.0, 0.0, 0.0), 0.05) == ZERO
    assert [w for w, _ in host.events] == ["watchdog"]


def test_a_potential_member_brakes_for_a_silent_neighbour_and_without_quorum() -> None:
    host = _host("potential:3", 1)
    role = PotentialMember(host)
    now = time.time()
    host.start(now)
    assert role.command(now, (0.0, 1.5, 0.0), 0.05) == ZERO
    assert host.halts == ["stale_neighbour"]
    for j in role.neighbours(now):
        host.hear(j, _state(host.sc.ids[j], now, (0.0, 1.5 * j, 0.0)), now)
    host.supervisor_seen = False  # cut off: no quorum
    assert role.command(now, (0.0, 1.5, 0.0), 0.05) == ZERO
    assert host.halts == ["stale_neighbour", "no_quorum"]
    host.supervisor_seen = True
    role.command(now, (0.3, 1.5, 0.0), 0.05)
    assert host.halted is None
