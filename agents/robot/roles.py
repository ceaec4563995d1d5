"""What each kind of robot computes in its control step: the robot agent's role objects.

A robot agent (:mod:`agents.robot.agent`) runs exactly one role at a time:

- :class:`Leader`: the root of a lead-follower tree tracks the trajectory (at its own slot
  when it was promoted after the root was lost);
- :class:`Follower`: regulates its ``(d, psi, phi)`` block relative to its effective leader,
  feeding the leader's published velocity forward (the local inverse block), on floats; with
  the scenario's ``[follower]``/``[sensing]`` it senses its leader through a
  :class:`~cluster.sensing.LeaderSensor` instead (rate, delay, noise, feed-forward); it
  slows down near a singularity and says so (``near_singular`` / ``singularity_clear``
  events, :mod:`cluster.conditioning`);
- :class:`PotentialMember`: a potential-field robot descends the potential of its graph
  neighbours' positions;
- :class:`Member`: a robot of a centralized cluster applies the controller's latest command,
  and brakes when commands stop (its base's watchdog).

A role only computes: ``source(now)`` names the leader state its next command is computed
from (the provenance the agent publishes), and ``command(now, pose, dt)`` returns that
world-frame velocity command. Subscriptions, repair and publishing stay in the
agent, which hands each role what it needs through the agent's attributes.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import NDArray

from agents.core.ordering import newer, order_time
from cluster.conditioning import COND_SLOW, ConditionWatch
from cluster.control import VelocityLimits
from cluster.exceptions import NotInvertibleError, SingularityError, SpecificationError
from cluster.formation import formation_poses
from cluster.law import PotentialBlock
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField
from cluster.rewire import rewire
from cluster.sensing import LeaderSensor, feedforward_velocity
from cluster.single import FollowerLaw, LeaderLaw, Vec3
from transport.codec import Command, Provenance, State

if TYPE_CHECKING:
    from agents.robot.agent import RobotAgent

__all__ = ["Follower", "Leader", "Member", "PotentialMember", "Role", "RoleName"]

#: The role a state announces (``rejoining`` overrides it while a robot earns its place).
RoleName = Literal["leader", "follower", "potential", "member"]

_ZERO: Vec3 = (0.0, 0.0, 0.0)


def provenance(s: State) -> Provenance:
    """The provenance a state computed from ``s`` carries (the chain's origin time)."""
    return Provenance(s.id, s.seq, s.src.origin if s.src is not None else s.t)


class Role(ABC):
    """One kind of robot's control step."""

    name: RoleName

    def __init__(self, agent: RobotAgent) -> None:
        self.agent = agent

    def source(self, now: float) -> Provenance | None:
        """Provenance of the state the next command is computed from (None: none)."""
        return None

    @abstractmethod
    def command(self, now: float, pose: Vec3, dt: float) -> Vec3:
        """World-frame command for the robot at ``pose``."""

    def slot(self, now: float) -> tuple[float, float] | None:
        """Where this robot belongs (x, y) now, if its role knows (for a rejoin)."""
        return None


class Leader(Role):
    """The tree's (effective) root: track the trajectory at this robot's slot."""

    name: RoleName = "leader"

    def __init__(self, agent: RobotAgent) -> None:
        super().__init__(agent)
        sc = agent.sc
        self.law = LeaderLaw(sc.gains, sc.limits, controls_heading=agent.turns)
        self._offset: tuple[int, tuple[float, float]] | None = None  # (shape version, dx dy)

    def offset(self, now: float, heading: float) -> tuple[float, float]:
        """This robot's place relative to the original root's (world frame, m) with the
        reference at ``heading`` (0 for the root itself): a promoted leader keeps its slot
        instead of jumping onto the lost root's path."""
        d = self.agent.sc.definition
        if not isinstance(d, LeadFollower) or self.agent.index == d.root:
            return (0.0, 0.0)
        values, _, version = self.agent.shape.current(now)
        if d.body:  # offsets turn with the headings: no cache
            return self._place(d, values, heading)
        if self._offset is None or self._offset[0] != version:
            # global bearings: the offsets do not depend on the reference heading
            self._offset = (version, self._place(d, values, 0.0))
        return self._offset[1]

    def _place(self, d: LeadFollower, values: dict[str, float],
               heading: float) -> tuple[float, float]:
        P = formation_poses(d, np.array([0.0, 0.0, heading]), values)
        i, r = self.agent.index, d.root
        return (float(P[i, 0] - P[r, 0]), float(P[i, 1] - P[r, 1]))

    def reference(self, now: float) -> tuple[Vec3, Vec3]:
        """The trajectory's reference moved to this robot's slot, and its rate."""
        (x, y, th), rate = self.agent.track.sample(now)
        ox, oy = self.offset(now, th)
        return (x + ox, y + oy, th), rate

    def slot(self, now: float) -> tuple[float, float] | None:
        if not self.agent.track.started:
            return None
        (x, y, _), _ = self.reference(now)
        return (x, y)

    def command(self, now: float, pose: Vec3, dt: float) -> Vec3:
        if not self.agent.track.started:
            return _ZERO
        self.agent.unhalt()  # a robot that leads (again) is not halted
        ref, rate = self.reference(now)
        return self.law.command(pose, ref, rate, dt)


class Follower(Role):
    """A lead-follower follower: hold its block relative to its effective leader."""

    name: RoleName = "follower"

    def __init__(self, agent: RobotAgent) -> None:
        super().__init__(agent)
        sc = agent.sc
        d = sc.definition
        body = isinstance(d, LeadFollower) and d.body
        psi0 = d.psi0 if isinstance(d, LeadFollower) else 0.0
        self.knowledge = sc.knowledge
        self.law = FollowerLaw(sc.gains, sc.limits, body=body, controls_heading=agent.turns,
                               psi0=psi0, feedforward=sc.knowledge.feedforward)
        lab = sc.definition.labels[agent.index]
        self.keys = (f"d{lab}", f"psi{lab}", f"phi{lab}")
        self.watch = ConditionWatch()
        self.sensor: LeaderSensor[State] | None = (
            None if sc.knowledge.exact else LeaderSensor(sc.knowledge, agent.index))
        self._sensing: int | None = None  # the leader index the sensor has been fed

    def sensed(self, now: float, heard: State | None) -> tuple[Vec3, Vec3, State] | None:
        """The leader's pose, the velocity fed forward and the state they come from, as this
        follower knows them at ``now``, given the leader's fresh state ``heard`` (None:
        nothing heard or sensed yet)."""
        a = self.agent
        if self.sensor is None:
            return None if heard is None else (heard.pose, heard.vel, heard)
        if a.current_leader != self._sensing:
            self.sensor.reset()  # another leader: start sensing afresh
            self._sensing = a.current_leader
        if heard is None:
            return None
        # stamped by the ordering rule's time, min(t, received): a leader whose clock runs
        # ahead cannot hold its states back from the sensor (agents/core/ordering.py)
        h = a.heard.get(a.current_leader) if a.current_leader is not None else None
        self.sensor.observe(heard.t if h is None else order_time(heard.t, h[1]),
                            heard.pose, heard.vel, heard)
        got = self.sensor.sensed(now)
        if got is None:
            return None
        return got.pose, feedforward_velocity(self.knowledge.feedforward, got), got.tag

    def source(self, now: float) -> Provenance | None:
        got = self.sensed(now, self.agent.leader_state(now))
        return None if got is None else provenance(got[2])

    def slot(self, now: float) -> tuple[float, float] | None:
        a = self.agent
        lead = a.leader_state(now)
        if lead is None or a.membership is None:
            return None
        values, _, version = a.shape.current(now)
        x, y = a.membership.tree(values, version).slot(a.index, lead.pose)
        return (float(x), float(y))

    def command(self, now: float, pose: Vec3, dt: float) -> Vec3:
        a = self.agent
        heard = a.leader_state(now)
        if heard is None:  # brake to rest (under the base's limits): never drive on stale data
            if self.sensor is not None:
                self.sensor.reset()  # what was sensed before the silence is stale too
            lead = a.current_leader
            if lead is not None:
                h = a.heard.get(lead)
                a.halt("stale_leader", {"leader": a.sc.ids[lead],
                                        "age_s": None if h is None else now - h[1]})
            elif a.halted is None:
                a.halt("no_leader", {})
            return _ZERO
        a.unhalt()
        got = self.sensed(now, heard)
        if got is None:  # heard, but nothing sensed yet (a sensing delay)
            return _ZERO
        lead_pose, lead_vel, _ = got
        values, rates, version = a.shape.current(now)
        tree = a.membership.tree(values, version) if a.membership else None
        shape = tree.shape if tree is not None else values
        kd, kp, kf = self.keys
        (_, _, ref_th), (_, _, ref_w) = a.track.sample(now)
        c_des, cd_des = self.law.targets(
            shape[kd], shape[kp], shape[kf],
            (rates.get(kd, 0.0), rates.get(kp, 0.0), rates.get(kf, 0.0)), ref_th, ref_w)
        u = self.law.command(pose, lead_pose, lead_vel, c_des, cd_des, dt)
        warn = self.watch.update(self.law.condition)
        if warn is not None:
            a.event(warn, {"condition": self.law.condition, "speed_scale": self.law.scale,
                           "threshold": COND_SLOW, "leader": got[2].id})
        return u


class _Wiring:
    """A potential field re-wired around lost robots (:func:`cluster.rewire.rewire`), over
    the survivors only (``live[k]`` is the original index of its robot ``k``)."""

    def __init__(self, pf: PotentialField, lost: frozenset[int], values: Mapping[str, float],
                 me: int, limits: VelocityLimits, turns: bool) -> None:
        ed, gd = pf.split_shape(values)
        P: NDArray[np.float64] | None = None
        V: NDArray[np.float64] | None = None
        try:  # a realization of the designed formation (vector potentials have one)
            P = formation_poses(pf, np.zeros(3), values)[:, :2]
            V = pf.leader_points(np.zeros(3))
        except NotInvertibleError:
            pass
        r = rewire(pf.n, [(int(a), int(b)) for a, b in pf.edges], ed,
                   [(int(a), int(b)) for a, b in pf.goals], gd, lost, metric=pf.metric,
                   positions=P, leaders=V)
        self.rewired = r
        self.live = [i for i in range(pf.n) if i not in lost]
        at = {i: k for k, i in enumerate(self.live)}
        labels = [pf.labels[i] for i in self.live]
        self.field = PotentialField(
            len(self.live), [(at[a], at[b]) for a, b in r.edges],
            [(at[i], v) for i, v in r.goals],
            leaders=[(float(x), float(y)) for x, y in pf.leaders], metric=pf.metric, xi=pf.xi,
            xi_goal=pf.xi_goal, heading_gain=pf.heading_gain,
            repulsion_radius=pf.repulsion_radius, repulsion_gain=pf.repulsion_gain,
            gradient=pf.gradient, labels=labels)
        shape: dict[str, float] = {}
        for (a, b), des in zip(r.edges, r.edge_des, strict=True):
            name = f"{pf.labels[a]}_{pf.labels[b]}"
            shape.update({f"x{name}": des[0], f"y{name}": des[1]} if len(des) == 2
                         else {f"d{name}": des[0]})
        for (i, v), des in zip(r.goals, r.goal_des, strict=True):
            name = f"{pf.labels[i]}_{v}"
            shape.update({f"gx{name}": des[0], f"gy{name}": des[1]} if len(des) == 2
                         else {f"g{name}": des[0]})
        for lab in labels:
            shape[f"phi{lab}"] = values[f"phi{lab}"]
        self.shape = shape
        self.me = at[me]
        self.block = PotentialBlock(self.field, [self.me], limits, controls_heading=turns)
        #: original indices of the robots this robot's block needs in the re-wired graph
        #: (its neighbours; with the cluster-space law, the robots along its row of J^-1)
        self.neighbours = frozenset(self.live[k]
                                    for k in self.field.dependencies()[self.me] - {self.me})


class PotentialMember(Role):
    """A potential-field robot: the gradient of its neighbours' potential (numpy law).

    A neighbour whose token went (lost) is re-wired around by the shared rule
    (:func:`cluster.rewire.rewire`); a neighbour that is alive but silent (its state stale)
    is never taken as satisfied: the robot brakes to rest until it hears it again or it is
    declared lost.
    """

    name: RoleName = "potential"

    def __init__(self, agent: RobotAgent) -> None:
        super().__init__(agent)
        pf = agent.sc.definition
        if not isinstance(pf, PotentialField):  # pragma: no cover - the agent checks
            raise TypeError("PotentialMember needs a PotentialField")
        self.pf = pf
        self.block = PotentialBlock(pf, [agent.index], agent.sc.limits,
                                    controls_heading=agent.turns)
        self.lost: frozenset[int] = frozenset()
        self._wiring: tuple[frozenset[int], int, _Wiring] | None = None

    def wiring(self, now: float) -> _Wiring | None:
        """The re-wired field for the robots lost and the shape now (None: none lost)."""
        if not self.lost:
            return None
        values, _, version = self.agent.shape.current(now)
        w = self._wiring
        if w is None or w[0] != self.lost or w[1] != version:
            w = (self.lost, version, _Wiring(self.pf, self.lost, values, self.agent.index,
                                              self.agent.sc.limits, self.agent.turns))
            self._wiring = w
        return w[2]

    def rewired(self, lost: frozenset[int], t_detect: float) -> frozenset[int]:
        """Robots ``lost`` are gone (or back): re-wire; return the neighbours to hear now."""
        a = self.agent
        lost = frozenset(j for j in lost if j != a.index)
        if lost == self.lost:
            return self.neighbours(time.time())
        self.lost = lost
        w = self.wiring(time.time())
        nbrs = self.neighbours(time.time())
        a.event("rewired", {
            "lost": sorted(a.sc.ids[j] for j in lost),
            "neighbours": sorted(a.sc.ids[j] for j in nbrs),
            "added": [] if w is None else [[a.sc.ids[i], a.sc.ids[j]]
                                           for i, j in w.rewired.added],
            "rigid": True if w is None else w.rewired.rigid,
            "goal": [] if w is None else sorted({a.sc.ids[w.live[i]]
                                                 for i, _ in w.field.goals}),
            "detect_ms": max(0.0, (time.time() - t_detect) * 1000.0)})
        return nbrs

    def neighbours(self, now: float) -> frozenset[int]:
        """Original indices of the robots whose states this robot's block needs now."""
        w = self.wiring(now)
        return self.agent.dependencies if w is None else w.neighbours

    def source(self, now: float) -> Provenance | None:
        """The oldest information among the fresh neighbours (the longest chain)."""
        best: Provenance | None = None
        for j in self.neighbours(now):
            s = self.agent.fresh(j, now)
            if s is not None:
                p = provenance(s)
                if best is None or p.origin < best.origin:
                    best = p
        return best

    def command(self, now: float, pose: Vec3, dt: float) -> Vec3:
        try:
            return self._command(now, pose, dt)
        except (SpecificationError, SingularityError) as exc:
            # a re-wired field that cannot be built, or neighbours at one point: brake and
            # say why rather than end the control task
            self.agent.halt("unsolvable", {"error": str(exc)})
            return _ZERO

    def _command(self, now: float, pose: Vec3, dt: float) -> Vec3:
        a = self.agent
        w = self.wiring(now)
        field, block = (self.pf, self.block) if w is None else (w.field, w.block)
        live = list(range(self.pf.n)) if w is None else w.live
        me = a.index if w is None else w.me
        values, rates, _ = a.shape.current(now)
        shape = values if w is None else w.shape
        poses = np.tile(np.asarray(pose, dtype=np.float64), (field.n, 1))
        silent = []
        for j in self.neighbours(now):
            s = a.fresh(j, now)
            if s is None:
                silent.append(a.sc.ids[j])
            else:
                poses[live.index(j)] = s.pose
        if silent:  # alive but not heard: never assume its edge is satisfied
            a.halt("stale_neighbour", {"neighbours": sorted(silent)})
            return _ZERO
        if not a.quorum():  # cut off (a partitioned host): do not drive on alone
            a.halt("no_quorum", {"lost": sorted(a.sc.ids[j] for j in self.lost),
                                 "of": a.sc.n, "supervisor": a.supervisor_seen})
            return _ZERO
        a.unhalt()
        ref, rate = a.track.sample(now)
        u = block.command(poses, np.zeros_like(poses), np.asarray(ref), np.asarray(rate),
                          shape, rates, dt)[me]
        return (float(u[0]), float(u[1]), float(u[2]))


class Member(Role):
    """A robot of a centralized cluster: apply the controller's latest command."""

    name: RoleName = "member"

    def __init__(self, agent: RobotAgent) -> None:
        super().__init__(agent)
        self.cmd: Command | None = None
        self.received = 0.0
        self.tripped = False

    def on_command(self, key: str, payload: bytes, t_recv: float) -> None:
        """Handler of this robot's ``cmd`` key: decode, check, keep the newest."""
        a = self.agent
        msg = a.decode_or_reject(key, payload, Command, rid=a.id, received=t_recv)
        if msg is None:
            return
        a.received += 1
        if not self.take(msg, time.time()):
            a.stale += 1

    def take(self, msg: Command, now: float) -> bool:
        """A command for this robot arrived at ``now``; False if it is not the newest
        (reordered, duplicated or shadowed: :mod:`agents.core.ordering`)."""
        if self.cmd is not None and not newer(msg.t, now, self.cmd.t, self.received):
            return False
        self.cmd, self.received = msg, now
        return True

    def command(self, now: float, pose: Vec3, dt: float) -> Vec3:
        a = self.agent
        if self.cmd is not None and now - self.received <= a.sc.command_timeout:
            self.tripped = False
            return self.cmd.vel
        if not self.tripped and a.track.started:
            self.tripped = True
            a.event("watchdog", {"last_command_age_s":
                                 None if self.cmd is None else now - self.received})
        return _ZERO
