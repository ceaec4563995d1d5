"""What a robot hears of the others: its subscriptions to their states, the mailboxes they
wait in until a control tick takes them, and the check of each state as it is taken.

:class:`Inbox` is a part of :class:`~agents.robot.agent.RobotAgent`; :class:`InboxHost`
names what its methods use of the agent. A state is decoded and checked (malformed or forged
ones are rejected and counted), then the ordering rule of the roster keeps only the newest of
each robot; a new state of the leader a follower follows wakes or steps it.
"""

from __future__ import annotations

import time
from typing import Protocol

from agents.core.roster import Roster
from agents.robot.hoptiming import HopTiming
from agents.robot.link import Link
from agents.robot.repair import Membership
from agents.robot.roles import Follower, Role
from agents.scenario.spec import ControlMode, Scenario
from transport.bridge import Node
from transport.keys import FleetKeys
from transport.mailbox import Mailbox
from transport.messages import State

__all__ = ["Inbox", "InboxHost"]

class InboxHost(Protocol):
    """What :class:`Inbox`'s methods read and change of their robot."""

    sc: Scenario
    node: Node | None
    keys: FleetKeys
    link: Link
    heard: Roster
    membership: Membership | None
    role: Role
    follower_role: Follower | None
    current_leader: int | None
    mode: ControlMode
    polled: bool
    direct: bool
    subscribed: set[int]
    mailboxes: dict[int, Mailbox]
    stale_after: float
    stale: int
    arrival: float | None
    news: int
    hops: HopTiming

    def state_of(self, key: str, payload: bytes, t_recv: float) -> State | None: ...

    def on_state(self, key: str, payload: bytes, t_recv: float) -> None: ...

    def accept_state(self, msg: State, t_recv: float) -> None: ...

    def accept_locked(self, msg: State, t_recv: float) -> None: ...

    def fresh(self, j: int, now: float) -> State | None: ...

    def refresh_tree(self, t_detect: float) -> None: ...

    def step(self) -> None: ...


class Inbox:
    """The robot's part that hears the states its block depends on.

    Attributes
    ----------
    The ones its methods set (the agent initialises them):

    arrival : float or None
        Monotonic time (s) the current leader's newest state arrived.
    news : int
        The current leader's states accepted since the last step.
    """

    arrival: float | None
    news: int

    def listen(self: InboxHost, index: int) -> None:
        """Subscribe to robot ``index``'s state (once); an event-mode follower handles it on
        the Zenoh thread."""
        if index in self.subscribed or self.node is None:
            return
        self.subscribed.add(index)
        key = self.keys.state(self.sc.ids[index])
        if self.polled:
            self.mailboxes[index] = self.node.mailbox(key)
        else:
            self.node.subscribe(key, self.on_state, latest_only=not self.direct,
                                direct=self.direct)

    def collect(self: InboxHost) -> None:
        """Take the states that arrived since the last tick from the mailboxes, each robot's
        in order (on the control thread, holding the node's lock): every one is checked, as
        if it had been handled on arrival."""
        node = self.node
        for box in list(self.mailboxes.values()):
            for key, payload, t_recv in box.take():
                try:
                    self.on_state(key, payload, t_recv)
                except Exception:  # counted and logged; the stream and the step go on
                    if node is not None:
                        node.handler_failed(key)

    def on_state(self: InboxHost, key: str, payload: bytes, t_recv: float) -> None:
        msg = self.state_of(key, payload, t_recv)
        if msg is None:
            return
        # a delayed state is accepted later on the loop: holding the node's lock there, as
        # everything does that the control thread may be reading
        self.link.deliver(self.accept_locked if self.link.delays else self.accept_state,
                          msg, t_recv)

    def accept_locked(self: InboxHost, msg: State, t_recv: float) -> None:
        node = self.node
        if node is None:
            return
        with node.lock:
            self.accept_state(msg, t_recv)

    def accept_state(self: InboxHost, msg: State, t_recv: float) -> None:
        j = self.sc.ids.index(msg.id)
        now = t_recv if self.polled else time.time()  # (a mailbox is read after the arrival)
        if self.heard.offer(msg, now) != "newer":
            self.stale += 1  # reordered, duplicated or shadowed (agents/core/ordering.py)
            return
        node = self.node
        if self.membership is not None and self.membership.heard(j, msg.role == "rejoining"):
            if not self.direct:
                self.refresh_tree(now)  # on the loop: apply the repair before stepping
            elif node is not None:  # on a Zenoh thread: repair (and subscribe) on the loop,
                node.call_soon(lambda: self.refresh_tree(time.time()))
                return  # and do not step against a tree not applied yet
        if j == self.current_leader and self.role is self.follower_role:
            self.arrival = time.monotonic() - max(0.0, time.time() - t_recv)
            self.news += 1
            self.hops.received(msg.id, msg.seq, msg.t, now)
            if self.mode == "event":
                self.step()  # event-driven: act on the new leader state right away

    def fresh(self: InboxHost, j: int, now: float) -> State | None:
        """Robot ``j``'s latest state if it is usable and not stale."""
        return self.heard.fresh(j, now, self.stale_after)

    def heard_since(self: InboxHost, j: int) -> float | None:
        """When robot ``j``'s newest state was taken (None: none kept)."""
        h = self.heard.get(j)
        return None if h is None else h[1]

    def leader_state(self: InboxHost, now: float) -> State | None:
        """The current leader's fresh state, or None."""
        return None if self.current_leader is None else self.fresh(self.current_leader, now)
