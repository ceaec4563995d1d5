"""How a lead-follower robot keeps its place in the leader tree: liveliness in, the repair
rule applied, the new leader followed, and a halt when it may neither follow nor lead.

:class:`TreeRepair` is a part of :class:`~agents.robot.agent.RobotAgent`; :class:`TreeHost`
names what its methods use of the agent.
"""

from __future__ import annotations

import logging
import time
from typing import Protocol

from agents.core.roster import Roster
from agents.core.shaping import ShapeState
from agents.core.tracking import TrajectoryState
from agents.robot.potential import PotentialMember
from agents.robot.repair import Membership, Rejoin
from agents.robot.roles import Follower, Leader, Role
from agents.robot.timing import LeadBalance
from agents.scenario.spec import Scenario
from transport.bridge import Node
from transport.keys import FleetKeys
from transport.mailbox import Mailbox

__all__ = ["TreeHost", "TreeRepair"]

_log = logging.getLogger(__name__)


class TreeHost(Protocol):
    """What :class:`TreeRepair`'s methods read and change of their robot."""

    name: str
    sc: Scenario
    id: int
    index: int
    node: Node | None
    keys: FleetKeys
    shape: ShapeState
    track: TrajectoryState
    heard: Roster
    membership: Membership | None
    leader_role: Leader | None
    follower_role: Follower | None
    role: Role
    rejoin: Rejoin
    current_leader: int | None
    supervisor_seen: bool
    cut_off: bool
    halted: str | None
    lost: set[int]
    subscribed: set[int]
    mailboxes: dict[int, Mailbox]
    tree_known: bool
    news: int
    balance: LeadBalance
    stale_after: float
    lease_s: float
    held: tuple[int | None, Role, float, float] | None

    @property
    def stopping(self) -> bool: ...

    def robot_of(self, key: str) -> int | None: ...

    def event(self, what: str, detail: dict[str, object]) -> None: ...

    def listen(self, index: int) -> None: ...

    def quorum(self) -> bool: ...

    def halt(self, reason: str, detail: dict[str, object]) -> None: ...

    def refresh_tree(self, t_detect: float) -> None: ...

    def announce_repair(self) -> None: ...

    def keep_events(self, since: float) -> None: ...

    def send_kept(self) -> int: ...

    def prune(self) -> None: ...


class TreeRepair:
    """The robot's part that follows the fleet's liveliness and repairs its leader tree.

    Attributes
    ----------
    The ones its methods set (the agent initialises them):

    role : Role
        The role the robot runs now.
    current_leader : int or None
        Index of the robot it follows now.
    supervisor_seen, cut_off, tree_known : bool
        The supervisor's token is seen; the robot is cut off (no quorum); the tree has
        been applied once.
    halted : str or None
        Why the robot is braked to rest, if it is.
    news : int
        The current leader's states accepted since the last step.
    balance : LeadBalance
        The states published against the current leader's taken (reset with the leader).
    """

    role: Role
    current_leader: int | None
    supervisor_seen: bool
    cut_off: bool
    tree_known: bool
    halted: str | None
    news: int
    balance: LeadBalance
    #: a repair not announced yet: the leader and role before it, when it was detected, and
    #: the latest it may wait (the view had robots back whose states were not heard yet)
    held: tuple[int | None, Role, float, float] | None = None

    def on_alive(self: TreeHost, key: str, alive: bool, t: float) -> None:
        if self.stopping:
            return  # a fleet stopping together: no repair (and no subscribing) on the way out
        rid = self.robot_of(key)
        if rid is None or rid not in self.sc.ids or rid == self.id:
            return
        j = self.sc.ids.index(rid)
        if self.membership is None:  # potential field: re-wire around the lost robots
            (self.lost.discard if alive else self.lost.add)(j)
            if not alive:
                self.heard.forget(j)
            if isinstance(self.role, PotentialMember):
                for k in self.role.rewired(frozenset(self.lost), t):
                    self.listen(k)
            return
        if alive:
            self.membership.appeared(j)
            if j in self.membership.pending:
                # hear it say it is back in its place: any robot, not only an ancestor (a
                # replacement root may be a sibling), until it has rejoined
                self.listen(j)
        else:
            self.membership.lost(j)
            self.heard.forget(j)
        self.refresh_tree(t)

    def on_supervisor(self: TreeHost, key: str, alive: bool, t: float) -> None:
        if self.stopping:
            return
        self.supervisor_seen = alive
        if self.membership is not None:
            self.refresh_tree(t)

    def quorum(self: TreeHost) -> bool:
        """Whether this robot may lead: it sees the supervisor or a strict majority of the
        fleet's robots (itself included). A robot cut off from both (a partitioned host) must
        not take over the trajectory on its own: it halts and rejoins when it is back."""
        if self.membership is None:
            seen = self.sc.n - len(self.lost - {self.index})
        else:
            seen = len(self.membership.alive | {self.index})
        return self.supervisor_seen or 2 * seen > self.sc.n

    def halt(self: TreeHost, reason: str, detail: dict[str, object]) -> None:
        """The robot brakes to rest (its command is zero) because of ``reason``: say so once."""
        if not self.track.started:
            return  # at rest anyway; a halt that lasts into the run is said once it starts
        if self.halted != reason:
            # the event may not get out (a partitioned host): the log says it too
            _log.warning("%s: halt (%s): braking to rest; %s", self.name, reason, detail)
            self.event("halt", {"reason": reason, "brake_after_s": self.stale_after, **detail})
        self.halted = reason

    def unhalt(self: TreeHost) -> None:
        """The robot has fresh information again."""
        self.halted = None

    def refresh_tree(self: TreeHost, t_detect: float) -> None:
        """Apply the repair rule; follow the new leader and announce a change."""
        if self.membership is None or self.leader_role is None or self.follower_role is None:
            return
        values, _, version = self.shape.current(time.time())
        lead = self.membership.tree(values, version).leader_of(self.index)
        quorum = self.quorum()
        if not quorum and not self.cut_off:
            self.cut_off = True
            # what it said since its leader went quiet may not have got out, nor what it says
            # now: kept, and sent again once it is back
            self.keep_events(time.time() - self.stale_after - 2 * self.lease_s)
            self.rejoin.resumed()  # back in the fleet, it must first earn its place again
            self.halt("no_quorum", {
                "sees": sorted(self.sc.ids[j] for j in self.membership.alive | {self.index}),
                "of": self.sc.n, "supervisor": self.supervisor_seen})
        elif quorum and self.cut_off:
            self.cut_off = False
            sent = self.send_kept()
            _log.info("%s: back in the fleet; %d events sent again", self.name, sent)
        halted = lead is None and not quorum  # no leader and no right to lead: stand still
        role = self.follower_role if lead is not None or halted else self.leader_role
        if lead == self.current_leader and role is self.role and (
                lead is None or lead in self.subscribed):
            self.prune()  # (a robot that rejoined is no longer heard)
            self.announce_repair()  # (a view made consistent may release a held one)
            return
        old, old_role = self.current_leader, self.role
        old_box = self.mailboxes.get(old) if old is not None else None
        if lead is not None:
            self.listen(lead)  # (its mailbox first: the control thread looks for it)
        self.current_leader = lead
        self.news = 0  # (counted against the leader followed)
        self.balance.reset()  # (nothing is owed to a new leader)
        self.prune()
        self.role = role
        if old_box is not None:
            old_box.wake()  # a control thread asleep on it follows the new leader now
        first, self.tree_known = not self.tree_known, True
        if first and lead == self.membership.definition.leader_of(self.index):
            return  # the tree as designed: nothing was repaired
        if self.held is None:
            self.held = (old, old_role, t_detect, time.time() + self.lease_s)
        self.announce_repair()

    def announce_repair(self: TreeHost) -> None:
        """Announce the repair held, once the view is consistent: every robot that came back
        has been heard (it says whether it is rejoining), or one lease has passed. A robot
        returning from a partition so announces no leader it would not follow once it knows
        who is rejoining. Nothing is announced when the leader and role ended as they were."""
        held, m = self.held, self.membership
        if held is None or m is None:
            return
        old, old_role, t_detect, deadline = held
        if m.unheard and time.time() < deadline:
            return
        self.held = None
        lead = self.current_leader
        if lead == old and self.role is old_role:
            return
        self.event("repair", {
            "old_leader": None if old is None else self.sc.ids[old],
            "new_leader": None if lead is None else self.sc.ids[lead],
            "role": self.role.name, "detect_ms": max(0.0, (time.time() - t_detect) * 1000.0),
            "alive": sorted(self.sc.ids[j] for j in m.alive | {self.index})})

    def prune(self: TreeHost) -> None:
        """Drop the subscriptions a repair made that the tree no longer needs: keep the
        leader and the robots still rejoining (to hear them say they are back)."""
        if self.membership is None or self.node is None:
            return
        keep = set(self.membership.pending)
        if self.current_leader is not None:
            keep.add(self.current_leader)
        for j in sorted(self.subscribed - keep):
            self.subscribed.discard(j)
            self.mailboxes.pop(j, None)
            self.heard.forget(j)
            self.node.unsubscribe(self.keys.state(self.sc.ids[j]))
