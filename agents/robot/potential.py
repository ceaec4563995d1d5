"""A potential-field robot's role: the gradient of its neighbours' potential, re-wired
around lost robots by the shared rule (:func:`cluster.rewire.rewire`)."""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np
from numpy.typing import NDArray

from agents.robot.host import RoleHost
from agents.robot.roles import ZERO, Role, RoleName, provenance
from cluster.control import VelocityLimits
from cluster.exceptions import NotInvertibleError, SingularityError, SpecificationError
from cluster.formation import formation_poses
from cluster.law import PotentialBlock
from cluster.potential import PotentialField
from cluster.rewire import rewire
from cluster.single import Vec3
from transport.messages import Provenance

__all__ = ["PotentialMember"]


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

    def __init__(self, host: RoleHost) -> None:
        super().__init__(host)
        pf = host.sc.definition
        if not isinstance(pf, PotentialField):  # pragma: no cover - the agent checks
            raise TypeError("PotentialMember needs a PotentialField")
        self.pf = pf
        self.block = PotentialBlock(pf, [host.index], host.sc.limits,
                                    controls_heading=host.turns)
        self.lost: frozenset[int] = frozenset()
        self._wiring: tuple[frozenset[int], int, _Wiring] | None = None

    def wiring(self, now: float) -> _Wiring | None:
        """The re-wired field for the robots lost and the shape now (None: none lost)."""
        if not self.lost:
            return None
        values, _, version = self.host.shape.current(now)
        w = self._wiring
        if w is None or w[0] != self.lost or w[1] != version:
            w = (self.lost, version, _Wiring(self.pf, self.lost, values, self.host.index,
                                              self.host.sc.limits, self.host.turns))
            self._wiring = w
        return w[2]

    def rewired(self, lost: frozenset[int], t_detect: float) -> frozenset[int]:
        """Robots ``lost`` are gone (or back): re-wire; return the neighbours to hear now."""
        a = self.host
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
        return self.host.dependencies if w is None else w.neighbours

    def source(self, now: float) -> Provenance | None:
        """The oldest information among the fresh neighbours (the longest chain)."""
        best: Provenance | None = None
        for j in self.neighbours(now):
            s = self.host.fresh(j, now)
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
            self.host.halt("unsolvable", {"error": str(exc)})
            return ZERO

    def _command(self, now: float, pose: Vec3, dt: float) -> Vec3:
        a = self.host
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
            return ZERO
        if not a.quorum():  # cut off (a partitioned host): do not drive on alone
            a.halt("no_quorum", {"lost": sorted(a.sc.ids[j] for j in self.lost),
                                 "of": a.sc.n, "supervisor": a.supervisor_seen})
            return ZERO
        a.unhalt()
        ref, rate = a.track.sample(now)
        u = block.command(poses, np.zeros_like(poses), np.asarray(ref), np.asarray(rate),
                          shape, rates, dt)[me]
        return (float(u[0]), float(u[1]), float(u[2]))
