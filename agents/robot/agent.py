"""The robot agent: one OS process per robot, one Zenoh session, one role at a time.

The agent owns its simulated robot (:mod:`cluster.single`, on floats), its role
(:mod:`agents.robot.roles`: leader, follower, potential-field member or centralized member) and its
view of the leader tree (:mod:`agents.robot.repair`). It subscribes only to the states its Jacobian
block depends on, as derived from the definition's sparsity (a follower hears its effective
leader, a potential-field robot its graph neighbours, a centralized member only its own
command), and publishes its state with the provenance of the leader state it used.

Timing: the root and centralized members run a fixed-rate loop; a periodic follower is
phase-locked to its leader by default (:mod:`agents.robot.timing`). The loop runs on a thread of its
own (:meth:`agents.core.service.Service.in_thread`) and holds the node's lock for each step; the
states it needs wait in mailboxes on Zenoh's receiving thread until its tick takes them. In
``event`` mode a follower steps on every new leader state, on the Zenoh thread that received
it (holding the node's lock), as a bare relay would. Liveliness, trajectory, shape and stats
stay on the event loop. The robot base it drives (simulated, or a ROS 2 robot):
:mod:`agents.bases.base`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Coroutine
from typing import Any

from agents.bases.sim import SimulatedBase
from agents.core.fleetservice import CLOSE_TIMEOUT, FleetService
from agents.core.roster import Roster
from agents.robot.hardware import make_base
from agents.robot.hoptiming import HopTiming
from agents.robot.inbox import Inbox
from agents.robot.link import Link, LinkImpairment
from agents.robot.loop import ControlLoop
from agents.robot.potential import PotentialMember
from agents.robot.repair import Membership, Rejoin
from agents.robot.roles import Follower, Leader, Member, Role
from agents.robot.timing import TIMINGS, LeadBalance, Timing
from agents.robot.tree import TreeRepair
from agents.scenario.errors import ScenarioError
from agents.scenario.spec import CONTROL_MODES, ControlMode, Scenario
from cluster.leadfollower import LeadFollower
from cluster.options import check_option
from cluster.potential import PotentialField
from cluster.single import Vec3
from transport.bridge import Node
from transport.codec import encode_state
from transport.config import SessionSettings
from transport.mailbox import Mailbox
from transport.messages import Command, State

__all__ = ["RobotAgent"]

_log = logging.getLogger(__name__)

#: A neighbour state older than this many control periods (at least 0.5 s, and at least the
#: lease) is stale.
STALE_PERIODS = 10

class RobotAgent(Inbox, TreeRepair, FleetService):
    """One robot of a fleet.

    Parameters
    ----------
    scenario : Scenario
    robot_id : int
        This robot's id (one of the scenario's ids).
    settings : SessionSettings
    control_mode : {"periodic", "event"}, optional
        Overrides the scenario's control mode.
    rate : float, optional
        Overrides the scenario's control rate (Hz).
    link : LinkImpairment, optional
        Injected delay and loss on received states.
    rejoin : bool
        Restarted into a running fleet: place itself in its slot and stay ``rejoining``
        (ignored by its followers) until it holds its place; then the repair is undone.
    timing : {"locked", "free"}
        How a periodic follower places its ticks.
    """

    close_timeout = CLOSE_TIMEOUT

    def __init__(self, scenario: Scenario, robot_id: int, settings: SessionSettings, *,
                 control_mode: ControlMode | None = None, rate: float | None = None,
                 link: LinkImpairment | None = None, rejoin: bool = False,
                 timing: Timing = "locked") -> None:
        super().__init__(scenario, settings, f"agent{int(robot_id)}", robot=int(robot_id))
        self.id, self.index = int(robot_id), scenario.index_of(int(robot_id))
        self.mode: ControlMode = check_option("control mode",
                                              control_mode or scenario.control_mode,
                                              CONTROL_MODES, ScenarioError)
        self.timing: Timing = check_option("timing", timing, TIMINGS, ScenarioError)
        self.rate = float(rate or scenario.rate)
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ScenarioError(f"control rate must be > 0 Hz, got {rate!r}")
        self.period = 1.0 / self.rate
        self.lease_s = settings.lease_ms / 1000.0
        # a leader is stale only after both several periods and the lease: a fleet with a
        # longer lease (a large one, agents.fleet.capacity.fleet_lease) runs on a loaded
        # machine, where a leader that is alive can go quiet for longer than 0.5 s
        self.stale_after = max(0.5, STALE_PERIODS / self.rate, self.lease_s)
        self.link = Link(link or LinkImpairment(), self.id)
        d = scenario.definition
        #: robot indices whose state this block needs (derived from the Jacobian's sparsity)
        self.dependencies = frozenset(d.dependencies()[self.index] - {self.index})
        self.base = make_base(scenario, self.index)
        #: a real base's zero command must get out before the session closes
        self.budget_close = isinstance(self.base, SimulatedBase)
        self.turns = self.base.controls_heading
        self.heard = Roster(scenario.ids)  # by index: newest state and when it became usable
        self.membership: Membership | None = None
        self.member: Member | None = None
        self.leader_role: Leader | None = None
        self.follower_role: Follower | None = None
        self.role: Role
        if scenario.centralized:
            self.role = self.member = Member(self)
        elif isinstance(d, LeadFollower):
            self.membership = Membership(d, self.index)
            self.leader_role, self.follower_role = Leader(self), Follower(self)
            self.role = self.leader_role if d.root == self.index else self.follower_role
        elif isinstance(d, PotentialField):
            self.role = PotentialMember(self)
        else:  # pragma: no cover - scenario validation prevents this
            raise ScenarioError(f"{type(d).__name__} cannot run distributed")
        self.rejoin = Rejoin(rejoin and self.membership is not None)
        #: an event-mode follower handles its leader's states on the Zenoh thread that
        #: received them, and steps there
        self.direct = self.mode == "event" and not self.link.delays and self.membership is not None
        #: otherwise the states of each robot wait in a mailbox until the control tick takes
        #: them (no hand-over to the loop per state); a delaying link needs the loop
        self.polled = not self.direct and not self.link.delays
        self.mailboxes: dict[int, Mailbox] = {}
        self.current_leader: int | None = None
        #: the supervisor's token is seen (with a majority of robots, a quorum: see quorum)
        self.supervisor_seen = False
        #: cut off from the fleet (no quorum): halted, and rejoining once it is back
        self.cut_off = False
        self.halted: str | None = None  # why the robot is braked to rest, if it is
        #: robots lost (their token went): a potential-field member re-wires around them
        self.lost: set[int] = set()
        self.subscribed: set[int] = set()
        self.tree_known = False
        self.arrival: float | None = None  # monotonic time the current leader's state came
        self.seq = self.stale = 0
        #: a follower's steps that took no new leader state (at its deadline, or on its
        #: free-running schedule), and leader states taken beyond the first by one step
        self.idle_steps = self.merged_states = 0
        self.news = 0  # the current leader's states accepted since the last step
        #: a phase-locked follower's states out against its current leader's in
        self.balance = LeadBalance()
        self.hops = HopTiming()  # the age of the leader states acted on (stats: hop_timing)
        self.state_key = self.keys.state(self.id)  # (built once: the step publishes on it)
        self.last_step = time.time()
        self.loop = ControlLoop(self)

    @property
    def token(self) -> str:
        return self.keys.alive(self.id)

    def setup(self, node: Node) -> None:
        self.base.attach(node, self.event)
        node.declare_publisher(self.state_key)
        self.follow_plan(node)
        self.answer_clock(node)
        if self.member is not None:
            node.subscribe(self.keys.cmd(self.id), self._on_command, latest_only=True)
        elif self.membership is None:
            for j in sorted(self.dependencies):
                self.listen(j)
            node.watch_liveliness(self.keys.supervisor_alive, self.on_supervisor)
            node.watch_liveliness(self.keys.all_alive, self.on_alive)
        else:
            node.watch_liveliness(self.keys.supervisor_alive, self.on_supervisor)
            node.watch_liveliness(self.keys.all_alive, self.on_alive)
            self.refresh_tree(time.time())
        self.event("started", {
            "role": self.role.name, "mode": self.mode, "rate": self.rate, "timing": self.timing,
            "depends_on": sorted(self.sc.ids[j] for j in self.dependencies),
            "link_delay": self.link.spec.delay, "link_loss": self.link.spec.loss})
        self.last_step = time.time()

    def tasks(self) -> list[tuple[str, Coroutine[Any, Any, None]]]:
        return [("control", self._control_loop()), *self.base.tasks(self.sleep)]

    def finish(self) -> None:
        self.base.stop()  # a real robot is left at rest

    def _on_command(self, key: str, payload: bytes, t_recv: float) -> None:
        """This robot's ``cmd`` key (a centralized member): decode, check, keep the newest."""
        msg = self.decode_or_reject(key, payload, Command, rid=self.id, received=t_recv)
        if msg is None or self.member is None:
            return
        self.received += 1
        if not self.member.take(msg, time.time()):
            self.stale += 1

    # ---------------------------------------------------------------------------- control
    def step(self) -> None:
        """Integrate the robot to now, compute the next command and publish the state (a
        phase-locked follower: unless an earlier step stood in for it, :class:`LeadBalance`)."""
        now = time.time()
        dt = min(max(now - self.last_step, 0.0), 30.0)
        self.last_step = now
        if self.held is not None:
            self.announce_repair()  # (one lease at the latest after it was held)
        publish = True
        if self.role is self.follower_role:
            news, self.news = self.news, 0
            if news == 0:
                self.idle_steps += 1
            elif news > 1:
                self.merged_states += news - 1
            if (self.current_leader is not None and self.mode == "periodic"
                    and self.timing == "locked"):
                publish = self.balance.publish(news)  # (one state out for one in)
        if self.base.advance(dt):
            self.event("resumed", {"gap_s": dt})
            if self.membership is not None and self.track.running(now):
                # it may have moved off its place while it did not run; a stall at rest
                # before the trajectory runs (a loaded machine starting a fleet) leaves it
                # where it was
                self.rejoin.resumed()
        reading = self.base.read(now)
        if not reading.fresh and self.membership is not None and not self.rejoin.rejoining:
            self.rejoin.resumed()  # robot lost: out of the tree until it holds its place again
        if self.rejoin.rejoining and reading.fresh:
            self._rejoin_step(now, reading.pose)
            reading = self.base.read(now)
        pose, vel = reading.pose, reading.vel
        # the state is published before the next command is computed: its pose and velocity
        # do not depend on that command, only its provenance (the leader state the command
        # is computed from) does, so the law's work stays off a chain's critical path.
        # t is when pose and velocity are valid (a stall after this must not skew it)
        src = self.role.source(now)
        self.hops.step(now, src)
        node = self.node
        try:
            if node is not None and publish:
                self.seq += 1
                state = State(id=self.id, seq=self.seq, t=now, pose=pose, vel=vel, src=src,
                              role="rejoining" if self.rejoin.rejoining else self.role.name)
                node.publish(self.state_key, encode_state(state))
                self.sent += 1
        finally:  # a state that cannot be sent must not leave the base on an old command
            self.base.command(self.role.command(now, pose, max(dt, 1e-3)))

    def _rejoin_step(self, now: float, pose: Vec3) -> None:
        slot = self.role.slot(now)
        action = self.rejoin.update(now, (pose[0], pose[1]), slot)
        if action == "place" and slot is not None:
            if self.base.place((slot[0], slot[1], pose[2])):
                self.event("placed", {"x": slot[0], "y": slot[1]})
        elif action == "joined":
            self.event("rejoined", {"error_m": self.rejoin.error})

    async def _control_loop(self) -> None:
        if self.node is not None:
            await self.in_thread(self.loop.run, "control")

    def following(self) -> bool:
        """The robot follows a leader now."""
        return self.role is self.follower_role and self.current_leader is not None

    def leader_mailbox(self) -> Mailbox | None:
        """The mailbox of the current leader's states (None: no leader, or not polled)."""
        lead = self.current_leader
        return None if lead is None else self.mailboxes.get(lead)

    def stop(self, reason: str = "requested", exit_code: int | None = None) -> None:
        super().stop(reason, exit_code)
        for box in list(self.mailboxes.values()):
            box.wake()  # the control thread sees the stop now, not at its next slice

    def stats_detail(self) -> dict[str, object]:
        lead = self.current_leader
        return {
            "dropped_link": self.link.dropped, "stale": self.stale,
            "idle_steps": self.idle_steps, "merged_states": self.merged_states,
            "unpublished_steps": self.balance.unpublished,
            "ticks": dict(self.loop.ticks),
            "superseded": self.node.stats.coalesced if self.node else 0,
            "role": self.role.name, "leader": None if lead is None else self.sc.ids[lead],
            "traj_rev": self.track.rev, "traj_t0": self.track.t0, "shape_rev": self.shape.rev,
            "traj_spec": self.track.spec if self.track.rev else None, "timing": self.timing,
            "mode": self.mode, "rate": self.rate, "heap_trimmed": self.loop.heap_trimmed,
            "depends_on": sorted(self.sc.ids[j] for j in self.dependencies),
            "subscriptions": list(self.node.subscriptions) if self.node else [],
            "hop_timing": self.hops.detail(),
            **self.base.stats()}
