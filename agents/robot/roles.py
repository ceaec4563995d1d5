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
- :class:`~agents.robot.potential.PotentialMember` (its own module): a potential-field
  robot descends the potential of its graph neighbours' positions;
- :class:`Member`: a robot of a centralized cluster applies the controller's latest command,
  and brakes when commands stop (its base's watchdog).

A role only computes: ``source(now)`` names the leader state its next command is computed
from (the provenance the agent publishes), and ``command(now, pose, dt)`` returns that
world-frame velocity command. Subscriptions, repair, publishing and counting stay in the
agent, which hands each role what it needs through :class:`~agents.robot.host.RoleHost`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Literal

import numpy as np

from agents.core.ordering import newer, order_time
from agents.robot.host import RoleHost
from cluster.conditioning import COND_SLOW, ConditionWatch
from cluster.formation import formation_poses
from cluster.leadfollower import LeadFollower
from cluster.sensing import LeaderSensor, feedforward_velocity
from cluster.single import FollowerLaw, LeaderLaw, Vec3
from transport.messages import Command, Provenance, State

__all__ = ["ZERO", "Follower", "Leader", "Member", "Role", "RoleName", "provenance"]

#: The role a state announces (``rejoining`` overrides it while a robot earns its place).
RoleName = Literal["leader", "follower", "potential", "member"]

#: The command of a robot braked to rest.
ZERO: Vec3 = (0.0, 0.0, 0.0)


def provenance(s: State) -> Provenance:
    """The provenance a state computed from ``s`` carries (the chain's origin time)."""
    return Provenance(s.id, s.seq, s.src.origin if s.src is not None else s.t)


class Role(ABC):
    """One kind of robot's control step."""

    name: RoleName

    def __init__(self, host: RoleHost) -> None:
        self.host = host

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

    def __init__(self, host: RoleHost) -> None:
        super().__init__(host)
        sc = host.sc
        self.law = LeaderLaw(sc.gains, sc.limits, controls_heading=host.turns)
        self._offset: tuple[int, tuple[float, float]] | None = None  # (shape version, dx dy)

    def offset(self, now: float, heading: float) -> tuple[float, float]:
        """This robot's place relative to the original root's (world frame, m) with the
        reference at ``heading`` (0 for the root itself): a promoted leader keeps its slot
        instead of jumping onto the lost root's path."""
        d = self.host.sc.definition
        if not isinstance(d, LeadFollower) or self.host.index == d.root:
            return (0.0, 0.0)
        values, _, version = self.host.shape.current(now)
        if d.body:  # offsets turn with the headings: no cache
            return self._place(d, values, heading)
        if self._offset is None or self._offset[0] != version:
            # global bearings: the offsets do not depend on the reference heading
            self._offset = (version, self._place(d, values, 0.0))
        return self._offset[1]

    def _place(self, d: LeadFollower, values: dict[str, float],
               heading: float) -> tuple[float, float]:
        P = formation_poses(d, np.array([0.0, 0.0, heading]), values)
        i, r = self.host.index, d.root
        return (float(P[i, 0] - P[r, 0]), float(P[i, 1] - P[r, 1]))

    def reference(self, now: float) -> tuple[Vec3, Vec3]:
        """The trajectory's reference moved to this robot's slot, and its rate."""
        (x, y, th), rate = self.host.track.sample(now)
        ox, oy = self.offset(now, th)
        return (x + ox, y + oy, th), rate

    def slot(self, now: float) -> tuple[float, float] | None:
        if not self.host.track.started:
            return None
        (x, y, _), _ = self.reference(now)
        return (x, y)

    def command(self, now: float, pose: Vec3, dt: float) -> Vec3:
        if not self.host.track.started:
            return ZERO
        self.host.unhalt()  # a robot that leads (again) is not halted
        ref, rate = self.reference(now)
        return self.law.command(pose, ref, rate, dt)


class Follower(Role):
    """A lead-follower follower: hold its block relative to its effective leader."""

    name: RoleName = "follower"

    def __init__(self, host: RoleHost) -> None:
        super().__init__(host)
        sc = host.sc
        d = sc.definition
        body = isinstance(d, LeadFollower) and d.body
        psi0 = d.psi0 if isinstance(d, LeadFollower) else 0.0
        self.knowledge = sc.knowledge
        self.law = FollowerLaw(sc.gains, sc.limits, body=body, controls_heading=host.turns,
                               psi0=psi0, feedforward=sc.knowledge.feedforward)
        lab = sc.definition.labels[host.index]
        self.keys = (f"d{lab}", f"psi{lab}", f"phi{lab}")
        self.watch = ConditionWatch()
        self.sensor: LeaderSensor[State] | None = (
            None if sc.knowledge.exact else LeaderSensor(sc.knowledge, host.index))
        self._sensing: int | None = None  # the leader index the sensor has been fed

    def sensed(self, now: float, heard: State | None) -> tuple[Vec3, Vec3, State] | None:
        """The leader's pose, the velocity fed forward and the state they come from, as this
        follower knows them at ``now``, given the leader's fresh state ``heard`` (None:
        nothing heard or sensed yet)."""
        a = self.host
        if self.sensor is None:
            return None if heard is None else (heard.pose, heard.vel, heard)
        if a.current_leader != self._sensing:
            self.sensor.reset()  # another leader: start sensing afresh
            self._sensing = a.current_leader
        if heard is None:
            return None
        # stamped by the ordering rule's time, min(t, received): a leader whose clock runs
        # ahead cannot hold its states back from the sensor (agents/core/ordering.py)
        since = a.heard_since(a.current_leader) if a.current_leader is not None else None
        self.sensor.observe(heard.t if since is None else order_time(heard.t, since),
                            heard.pose, heard.vel, heard)
        got = self.sensor.sensed(now)
        if got is None:
            return None
        return got.pose, feedforward_velocity(self.knowledge.feedforward, got), got.tag

    def source(self, now: float) -> Provenance | None:
        got = self.sensed(now, self.host.leader_state(now))
        return None if got is None else provenance(got[2])

    def slot(self, now: float) -> tuple[float, float] | None:
        a = self.host
        lead = a.leader_state(now)
        if lead is None or a.membership is None:
            return None
        values, _, version = a.shape.current(now)
        x, y = a.membership.tree(values, version).slot(a.index, lead.pose)
        return (float(x), float(y))

    def command(self, now: float, pose: Vec3, dt: float) -> Vec3:
        a = self.host
        heard = a.leader_state(now)
        if heard is None:  # brake to rest (under the base's limits): never drive on stale data
            if self.sensor is not None:
                self.sensor.reset()  # what was sensed before the silence is stale too
            lead = a.current_leader
            if lead is not None:
                since = a.heard_since(lead)
                a.halt("stale_leader", {"leader": a.sc.ids[lead],
                                        "age_s": None if since is None else now - since})
            elif a.halted is None:
                a.halt("no_leader", {})
            return ZERO
        a.unhalt()
        got = self.sensed(now, heard)
        if got is None:  # heard, but nothing sensed yet (a sensing delay)
            return ZERO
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


class Member(Role):
    """A robot of a centralized cluster: apply the controller's latest command."""

    name: RoleName = "member"

    def __init__(self, host: RoleHost) -> None:
        super().__init__(host)
        self.cmd: Command | None = None
        self.received = 0.0
        self.tripped = False

    def take(self, msg: Command, now: float) -> bool:
        """A command for this robot arrived at ``now``; False if it is not the newest
        (reordered, duplicated or shadowed: :mod:`agents.core.ordering`)."""
        if self.cmd is not None and not newer(msg.t, now, self.cmd.t, self.received):
            return False
        self.cmd, self.received = msg, now
        return True

    def command(self, now: float, pose: Vec3, dt: float) -> Vec3:
        a = self.host
        if self.cmd is not None and now - self.received <= a.sc.command_timeout:
            self.tripped = False
            return self.cmd.vel
        if not self.tripped and a.track.started:
            self.tripped = True
            a.event("watchdog", {"last_command_age_s":
                                 None if self.cmd is None else now - self.received})
        return ZERO
