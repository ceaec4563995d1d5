"""Formation control laws per definition family, as whole-fleet laws and as one robot's block.

- :class:`CentralizedLaw`: any invertible definition (the centroid triangle, virtual
  structures, or a lead-follower cluster run centrally): ``rdot = J^-1(c) cdot_cmd``, the whole
  command scaled to the limits.
- :class:`LeaderBlock` and :class:`FollowerBlocks`: the distributed lead-follower law. The root
  tracks the trajectory; each follower regulates its ``(d, psi, phi)`` and maps the command
  through its local inverse block using its leader's published velocity.
- :class:`PotentialBlock`: the gradient law of a potential field (:mod:`cluster.gradient`),
  for any set of robots.

The simulator uses the fleet forms; a robot agent builds the block of its own index. Both run
the same code, so the distributed run can be compared with the reference simulator exactly.

Every law takes ``controls_heading``: for robots that ignore heading commands (differential
drive), the turn-rate limit does not take part in scaling the commands, so an unreachable
heading target cannot throttle the formation's motion.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.angles import wrap
from cluster.base import ClusterDefinition
from cluster.conditioning import follower_condition, speed_scale
from cluster.control import (
    ClusterController,
    Gains,
    VelocityLimits,
    centralized_command,
    follower_blocks,
    follower_command,
    scale_to_limits,
)
from cluster.exceptions import SpecificationError
from cluster.gradient import field_velocity
from cluster.leadfollower import LeadFollower
from cluster.options import FEEDFORWARDS, LAW_MODES, Feedforward, LawMode, check_option
from cluster.potential import PotentialField
from cluster.sensing import Knowledge, feedforward_velocity

__all__ = [
    "MODES",
    "CentralizedLaw",
    "DistributedLeadFollowerLaw",
    "FollowerBlocks",
    "FormationLaw",
    "LeaderBlock",
    "PotentialBlock",
    "make_law",
]

FloatArray = NDArray[np.float64]
Shape = Mapping[str, float]

#: The ways a fleet law can run (:data:`cluster.options.LawMode`).
MODES = LAW_MODES


class FormationLaw:
    """Velocity commands for a whole fleet from its poses and velocities."""

    definition: ClusterDefinition

    def command(
        self,
        poses: FloatArray,
        vels: FloatArray,
        ref: FloatArray,
        ref_rate: FloatArray,
        shape: Shape,
        shape_rate: Shape,
        dt: float,
    ) -> FloatArray:
        """World-frame commands (n, 3) for poses and velocities (n, 3)."""
        raise NotImplementedError


class CentralizedLaw(FormationLaw):
    """Full-cluster kinematic control through the dense inverse Jacobian."""

    def __init__(
        self, definition: ClusterDefinition, gains: Gains, limits: VelocityLimits | None,
        *, controls_heading: bool = True,
    ) -> None:
        if isinstance(definition, PotentialField):
            raise SpecificationError("potential fields use the gradient law (PotentialBlock)")
        self.definition = definition
        self.controller = ClusterController(definition.angular, gains)
        self.limits = limits
        self.controls_heading = controls_heading
        #: cond(J) at the last command and the share of the command kept
        #: (:mod:`cluster.conditioning`).
        self.condition = 1.0
        self.scale = 1.0

    def command(self, poses: FloatArray, vels: FloatArray, ref: FloatArray,
                ref_rate: FloatArray, shape: Shape, shape_rate: Shape, dt: float) -> FloatArray:
        """Commands (n, 3), scaled to the limits, then by
        :func:`~cluster.conditioning.speed_scale` of ``cond(J)``."""
        c_des, cd_des = self.definition.desired(ref, ref_rate, shape, shape_rate)
        u = centralized_command(self.definition, poses.reshape(-1), c_des, cd_des,
                                self.controller, dt, self.limits, turn=self.controls_heading)
        self.condition = self.definition.condition(poses.reshape(-1))
        self.scale = speed_scale(self.condition)
        if self.scale < 1.0:
            self.controller.hold[:] = True  # (anti-windup: see ClusterController.hold)
        return u * self.scale if self.scale < 1.0 else u


class LeaderBlock:
    """The lead robot's block: track the trajectory's pose directly (``J = I``)."""

    def __init__(self, gains: Gains, limits: VelocityLimits | None, *,
                 controls_heading: bool = True) -> None:
        self.controller = ClusterController(np.array([False, False, True]), gains)
        self.limits = limits
        self.controls_heading = controls_heading

    def command(self, pose: ArrayLike, ref: ArrayLike, ref_rate: ArrayLike,
                dt: float) -> FloatArray:
        """Command (3,) of the lead robot."""
        u = self.controller.rate(pose, ref, ref_rate, dt)
        factor = 1.0
        if self.limits is not None:
            scaled, factor = scale_to_limits(u, self.limits, turn=self.controls_heading)
            u = scaled.reshape(3)
        self.controller.hold[:] = factor < 1.0  # (anti-windup: see ClusterController.hold)
        return u


class FollowerBlocks:
    """Blocks of ``k`` followers of a lead-follower definition, vectorized.

    Parameters
    ----------
    definition : LeadFollower
    indices : sequence of int
        Robot indices of the followers handled here (one for a robot agent).
    gains, limits
        Each follower scales its own command to the limits (it cannot see the others').
    feedforward : {"leader_velocity", "none", "estimated"}
        "none" drops the leader-velocity term ``M rdot_l`` (the paper's position-only
        follower); the other two use the ``leader_vel`` given (published or estimated, see
        :mod:`cluster.sensing`).
    """

    def __init__(self, definition: LeadFollower, indices: Sequence[int], gains: Gains,
                 limits: VelocityLimits | None, *, controls_heading: bool = True,
                 feedforward: Feedforward = "leader_velocity") -> None:
        self.definition = definition
        self.feedforward = check_option("feedforward", feedforward, FEEDFORWARDS)
        self.controls_heading = controls_heading
        self.indices = np.asarray(indices, dtype=np.int64)
        if np.any(definition.parents[self.indices] < 0):
            raise SpecificationError("FollowerBlocks: the root has no follower block")
        k = self.indices.size
        self.labels = [definition.labels[int(i)] for i in self.indices]
        self.controller = ClusterController(np.tile([False, True, True], k), gains)
        self.limits = limits
        #: Each follower's block condition number at the last command, and the share kept.
        self.condition = np.ones(k)
        self.scale = np.ones(k)

    def targets(self, shape: Shape, shape_rate: Shape, ref: ArrayLike,
                ref_rate: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Desired blocks and rates (k, 3) from a shape and the reference heading."""
        s = self.definition.check_shape(shape)
        x = np.asarray(ref, dtype=np.float64)
        xd = np.asarray(ref_rate, dtype=np.float64)
        c = np.array([[s[f"d{lab}"], s[f"psi{lab}"], x[2] + s[f"phi{lab}"]]
                      for lab in self.labels])
        cd = np.array([[shape_rate.get(f"d{lab}", 0.0), shape_rate.get(f"psi{lab}", 0.0),
                        xd[2] + shape_rate.get(f"phi{lab}", 0.0)] for lab in self.labels])
        c[:, 1:] = wrap(c[:, 1:])
        return c, cd

    def command(self, own: FloatArray, leader: FloatArray, leader_vel: FloatArray,
                c_des: FloatArray, cd_des: FloatArray, dt: float) -> FloatArray:
        """Commands (k, 3) of the followers from their and their leaders' states (k, 3)."""
        body, psi0 = self.definition.body, self.definition.psi0
        cb = follower_blocks(own, leader, body, psi0)
        cdot = self.controller.rate(cb.reshape(-1), c_des.reshape(-1), cd_des.reshape(-1), dt)
        if self.feedforward == "none":
            leader_vel = np.zeros_like(np.asarray(leader_vel, dtype=np.float64))
        u = follower_command(own, leader, leader_vel, cdot.reshape(-1, 3), body, psi0)
        factors = np.ones(len(u))
        if self.limits is not None:
            rows = [scale_to_limits(row, self.limits, turn=self.controls_heading) for row in u]
            u = np.vstack([r for r, _ in rows])
            factors = np.array([f for _, f in rows])
        self.condition = np.array([follower_condition(float(d), body) for d in cb[:, 0]])
        self.scale = np.array([speed_scale(float(c)) for c in self.condition])
        # anti-windup: a follower whose command was scaled down holds its block's integral
        self.controller.hold[:] = np.repeat((factors < 1.0) | (self.scale < 1.0), 3)
        return np.asarray(u * self.scale[:, None], dtype=np.float64)


class DistributedLeadFollowerLaw(FormationLaw):
    """Every lead-follower block run side by side with zero communication delay.

    With a ``knowledge`` other than the exact one, every follower senses its leader through
    its own :class:`~cluster.sensing.LeaderSensor`: call :meth:`observe` with the time before
    each :meth:`command`.
    """

    definition: LeadFollower

    def __init__(self, definition: LeadFollower, gains: Gains,
                 limits: VelocityLimits | None, *, controls_heading: bool = True,
                 knowledge: Knowledge | None = None) -> None:
        self.definition = definition
        self.knowledge = knowledge or Knowledge()
        self.leader = LeaderBlock(gains, limits, controls_heading=controls_heading)
        fol = [i for i in range(definition.n) if i != definition.root]
        self.followers = (FollowerBlocks(definition, fol, gains, limits,
                                         controls_heading=controls_heading,
                                         feedforward=self.knowledge.feedforward)
                          if fol else None)
        self.sensors = ({i: self.knowledge.sensor(i) for i in fol}
                        if not self.knowledge.exact else {})
        self._sensed: tuple[FloatArray, FloatArray] | None = None

    def observe(self, t: float, poses: FloatArray, vels: FloatArray) -> None:
        """Every follower's sensor receives its leader's state at time ``t`` (s), poses and
        velocities (n, 3); the next :meth:`command` uses what each senses at ``t``."""
        if not self.sensors or self.followers is None:
            return
        idx = self.followers.indices
        par = self.definition.parents[idx]
        lp, lv = poses[par].copy(), vels[par].copy()
        for row, (i, p) in enumerate(zip(idx.tolist(), par.tolist(), strict=True)):
            sensor = self.sensors[i]
            pp, vv = poses[p], vels[p]
            sensor.observe(t, (float(pp[0]), float(pp[1]), float(pp[2])),
                           (float(vv[0]), float(vv[1]), float(vv[2])), None)
            got = sensor.sensed(t)
            if got is None:  # nothing sensed yet: the follower waits where it is
                lp[row], lv[row] = np.nan, 0.0
                continue
            lp[row] = got.pose
            lv[row] = feedforward_velocity(self.knowledge.feedforward, got)
        self._sensed = (lp, lv)

    def command(self, poses: FloatArray, vels: FloatArray, ref: FloatArray,
                ref_rate: FloatArray, shape: Shape, shape_rate: Shape, dt: float) -> FloatArray:
        lf = self.definition
        out = np.zeros_like(poses)
        out[lf.root] = self.leader.command(poses[lf.root], ref, ref_rate, dt)
        if self.followers is not None:
            idx = self.followers.indices
            par = lf.parents[idx]
            c_des, cd_des = self.followers.targets(shape, shape_rate, ref, ref_rate)
            if self.sensors:
                if self._sensed is None:
                    raise SpecificationError("DistributedLeadFollowerLaw: with a sensing model, "
                                             "call observe(t, poses, vels) before command")
                lp, lv = self._sensed
                self._sensed = None
                blind = np.isnan(lp[:, 0])
                lp = np.where(blind[:, None], poses[idx], lp)
                cmd = self.followers.command(poses[idx], lp, lv, c_des, cd_des, dt)
                cmd[blind] = 0.0
                out[idx] = cmd
            else:
                out[idx] = self.followers.command(poses[idx], poses[par], vels[par], c_des,
                                                  cd_des, dt)
        return out


class PotentialBlock(FormationLaw):
    """Gradient law of a potential field for a set of robots (all of them by default)."""

    definition: PotentialField

    def __init__(self, definition: PotentialField, robots: Sequence[int] | None,
                 limits: VelocityLimits | None, *, controls_heading: bool = True) -> None:
        self.definition = definition
        self.robots = list(range(definition.n)) if robots is None else list(robots)
        self.limits = limits
        self.controls_heading = controls_heading

    def command(self, poses: FloatArray, vels: FloatArray, ref: FloatArray,
                ref_rate: FloatArray, shape: Shape, shape_rate: Shape, dt: float) -> FloatArray:
        u = field_velocity(self.definition, poses.reshape(-1), ref, ref_rate, shape, self.robots)
        if self.limits is not None:
            u = np.vstack([scale_to_limits(row, self.limits, turn=self.controls_heading)[0]
                           for row in u])
        out = np.zeros_like(poses)
        out[self.robots] = u
        return out


def make_law(definition: ClusterDefinition, gains: Gains | None = None,
             limits: VelocityLimits | None = None, mode: LawMode = "auto", *,
             controls_heading: bool = True, knowledge: Knowledge | None = None) -> FormationLaw:
    """The fleet law for a definition.

    Parameters
    ----------
    mode : {"auto", "centralized", "distributed"}
        "auto" runs lead-follower and potential fields distributed and the others centrally.
    controls_heading : bool
        Whether the robots track heading commands (False for differential drive: the
        turn-rate limit then does not scale the commands).
    knowledge : Knowledge, optional
        What distributed lead-follower followers know of their leader (default: everything,
        exactly); refused for the other laws unless exact.
    """
    h = controls_heading
    mode = check_option("mode", mode, MODES)
    g = gains or Gains()
    if isinstance(definition, PotentialField):
        if mode == "centralized":
            raise SpecificationError("potential fields run with the gradient law only")
        return PotentialBlock(definition, None, limits, controls_heading=h)
    if isinstance(definition, LeadFollower) and mode != "centralized":
        return DistributedLeadFollowerLaw(definition, g, limits, controls_heading=h,
                                          knowledge=knowledge)
    if knowledge is not None and not knowledge.exact:
        raise SpecificationError("follower knowledge (feed-forward, sensing) applies to "
                                 "distributed lead-follower clusters only")
    if mode == "distributed":
        raise SpecificationError(
            f"{type(definition).__name__} is a centralized definition (every cluster variable "
            "depends on every robot); it cannot run distributed"
        )
    return CentralizedLaw(definition, g, limits, controls_heading=h)
