"""What each kind of robot computes in its control step: the robot agent's role objects.

A robot agent (:mod:`agents.robot`) runs exactly one role at a time:

- :class:`Leader`: the root of a lead-follower tree tracks the trajectory (at its own slot
  when it was promoted after the root was lost);
- :class:`Follower`: regulates its ``(d, psi, phi)`` block relative to its effective leader,
  feeding the leader's published velocity forward (the local inverse block), on floats; it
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
from typing import TYPE_CHECKING, Literal

import numpy as np

from agents.ordering import newer
from cluster.conditioning import COND_SLOW, ConditionWatch
from cluster.formation import formation_poses
from cluster.law import PotentialBlock
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField
from cluster.single import FollowerLaw, LeaderLaw, Vec3
from transport.codec import Command, Provenance, State

if TYPE_CHECKING:
    from agents.robot import RobotAgent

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
        self.law = FollowerLaw(sc.gains, sc.limits, body=body, controls_heading=agent.turns)
        lab = sc.definition.labels[agent.index]
        self.keys = (f"d{lab}", f"psi{lab}", f"phi{lab}")
        self.watch = ConditionWatch()

    def source(self, now: float) -> Provenance | None:
        heard = self.agent.leader_state(now)
        return None if heard is None else provenance(heard)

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
        if heard is None:
            return _ZERO
        values, rates, version = a.shape.current(now)
        tree = a.membership.tree(values, version) if a.membership else None
        shape = tree.shape if tree is not None else values
        kd, kp, kf = self.keys
        (_, _, ref_th), (_, _, ref_w) = a.track.sample(now)
        c_des, cd_des = self.law.targets(
            shape[kd], shape[kp], shape[kf],
            (rates.get(kd, 0.0), rates.get(kp, 0.0), rates.get(kf, 0.0)), ref_th, ref_w)
        u = self.law.command(pose, heard.pose, heard.vel, c_des, cd_des, dt)
        warn = self.watch.update(self.law.condition)
        if warn is not None:
            a.event(warn, {"condition": self.law.condition, "speed_scale": self.law.scale,
                           "threshold": COND_SLOW, "leader": heard.id})
        return u


class PotentialMember(Role):
    """A potential-field robot: the gradient of its neighbours' potential (numpy law)."""

    name: RoleName = "potential"

    def __init__(self, agent: RobotAgent) -> None:
        super().__init__(agent)
        pf = agent.sc.definition
        if not isinstance(pf, PotentialField):  # pragma: no cover - the agent checks
            raise TypeError("PotentialMember needs a PotentialField")
        self.pf = pf
        self.block = PotentialBlock(pf, [agent.index], agent.sc.limits,
                                    controls_heading=agent.turns)

    def source(self, now: float) -> Provenance | None:
        """The oldest information among the fresh neighbours (the longest chain)."""
        best: Provenance | None = None
        for j in self.agent.dependencies:
            s = self.agent.fresh(j, now)
            if s is not None:
                p = provenance(s)
                if best is None or p.origin < best.origin:
                    best = p
        return best

    def command(self, now: float, pose: Vec3, dt: float) -> Vec3:
        a, pf = self.agent, self.pf
        values, rates, _ = a.shape.current(now)
        ed, _ = pf.split_shape(values)
        poses = np.tile(np.asarray(pose, dtype=np.float64), (pf.n, 1))
        ref, rate = a.track.sample(now)
        unplaced = []
        for j in a.dependencies:
            s = a.fresh(j, now)
            if s is not None:
                poses[j] = s.pose
                continue
            # a silent neighbour exerts no force: place it where its edge is satisfied
            placed = False
            for e, (p, q) in enumerate(pf.edges):
                if pf.metric == "vector" and p == a.index and q == j:
                    poses[j, :2], placed = poses[a.index, :2] + ed[e], True
                elif pf.metric == "vector" and q == a.index and p == j:
                    poses[j, :2], placed = poses[a.index, :2] - ed[e], True
            if not placed:
                unplaced.append(j)
        if unplaced and pf.metric == "vector":
            # (cluster-space law) a silent robot further along J^-1's row: where the shape
            # puts it relative to this robot
            want = pf.invkin(pf.desired(ref, rate, values)[0], pf.leader_points(ref))
            want = want.reshape(pf.n, 3)
            for j in unplaced:
                poses[j, :2] = poses[a.index, :2] + want[j, :2] - want[a.index, :2]
        u = self.block.command(poses, np.zeros_like(poses), np.asarray(ref), np.asarray(rate),
                               values, rates, dt)[a.index]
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
        (reordered, duplicated or shadowed: :mod:`agents.ordering`)."""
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
