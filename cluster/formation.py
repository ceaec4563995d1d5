"""Formation geometry helpers: where a shape puts the robots, and how a lead-follower tree is
repaired when robots are lost.

:func:`formation_poses` places robots in a desired shape at a reference pose (initial poses,
plots). :func:`effective_tree` is the chain-repair rule every process applies the same way:
a follower whose local leader is gone follows its nearest live ancestor with the composed
offset, so the survivors keep their geometry; when the root is gone, its live follower with the
smallest id becomes the root and takes over the trajectory. A robot that comes back is simply
alive again, and the tree it belongs to is restored.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.angles import rot2, wrap
from cluster.base import ClusterDefinition
from cluster.exceptions import NotInvertibleError, SpecificationError
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField

__all__ = ["RepairedTree", "effective_tree", "formation_poses"]

FloatArray = NDArray[np.float64]


def formation_poses(
    definition: ClusterDefinition, ref: ArrayLike, shape: Mapping[str, float]
) -> FloatArray:
    """Robot poses (n, 3) that realise ``shape`` exactly at reference pose ``ref``.

    Raises
    ------
    NotInvertibleError
        For definitions whose shape does not determine the poses (distance potentials).
    """
    x = np.asarray(ref, dtype=np.float64)
    c, _ = definition.desired(x, np.zeros(3), shape)
    if isinstance(definition, PotentialField):
        if definition.metric != "vector":
            raise NotInvertibleError(
                "distance potentials do not determine the robots' poses; give initial poses"
            )
        return definition.invkin(c, definition.leader_points(x)).reshape(-1, 3)
    return definition.invkin(c).reshape(-1, 3)


class RepairedTree:
    """The leader tree a lead-follower fleet runs after losing some robots.

    Attributes
    ----------
    parents : dict of int to int or None
        For each live robot index, its effective leader index (None for the effective root).
    shape : dict of str to float
        Shape variables (``d<id>``, ``psi<id>``, ``phi<id>``) of the effective tree.
    root : int or None
        Effective root index (None when no robot is alive).
    """

    def __init__(self, definition: LeadFollower, parents: dict[int, int | None],
                 shape: dict[str, float], root: int | None) -> None:
        self.definition = definition
        self.parents = parents
        self.shape = shape
        self.root = root

    def leader_of(self, i: int) -> int | None:
        """Effective leader of robot index i (None for the root or a dead robot)."""
        return self.parents.get(i)

    def slot(self, i: int, leader_pose: ArrayLike) -> FloatArray:
        """Where follower index i belongs (x, y) given its effective leader's pose."""
        L = np.asarray(leader_pose, dtype=np.float64)
        lab = self.definition.labels[i]
        d = self.definition
        ang = self.shape[f"psi{lab}"] - d.psi0 + (float(L[2]) if d.body else 0.0)
        return np.asarray(L[:2] + self.shape[f"d{lab}"] * np.array([np.cos(ang), np.sin(ang)]),
                          dtype=np.float64)

    def errors(self, poses: ArrayLike) -> dict[int, float]:
        """Distance (m) of every live robot from its slot next to its effective leader, given
        all robots' poses (n, 3); 0 for the root."""
        P = np.asarray(poses, dtype=np.float64)
        out: dict[int, float] = {}
        for i, lead in self.parents.items():
            d = 0.0 if lead is None else P[i, :2] - self.slot(i, P[lead])
            out[i] = float(np.sqrt(np.sum(np.square(d))))
        return out


def effective_tree(
    definition: LeadFollower, shape: Mapping[str, float], alive: Iterable[int]
) -> RepairedTree:
    """Repair a lead-follower tree for the set of live robot indices.

    Followers of a lost robot re-attach to its nearest live ancestor with the composed offset;
    a lost root is replaced by its live descendant with the smallest id (nearest first), and the
    remaining orphans attach to it with the offsets their desired formation implies. Offsets are
    composed in the formation frame (reference heading 0), so body-frame bearings, which depend
    on each leader's heading, are composed with every robot facing the reference direction.

    Parameters
    ----------
    definition : LeadFollower
    shape : mapping
        The full shape of the original tree.
    alive : iterable of int
        Robot indices currently alive.
    """
    live = sorted(set(int(i) for i in alive))
    for i in live:
        if not 0 <= i < definition.n:
            raise SpecificationError(f"effective_tree: robot index {i} out of range")
    s = definition.check_shape(shape)
    if not live:
        return RepairedTree(definition, {}, {}, None)
    pos = formation_poses(definition, np.zeros(3), s)
    heading = pos[:, 2]
    par = definition.parents
    labels = definition.labels
    live_set = set(live)

    def nearest_live_ancestor(i: int) -> int | None:
        p = int(par[i])
        while p >= 0 and p not in live_set:
            p = int(par[p])
        return p if p >= 0 else None

    root = definition.root
    if root not in live_set:
        # the new root: a live robot of minimal depth, ties broken by smallest id
        root = min(live, key=lambda i: (int(definition.depths[i]), labels[i]))
    parents: dict[int, int | None] = {}
    for i in live:
        if i == root:
            parents[i] = None
            continue
        a = nearest_live_ancestor(i)
        parents[i] = root if a is None else a
    out: dict[str, float] = {}
    for i in live:
        lead = parents[i]
        if lead is None:
            continue
        lab = labels[i]
        delta = pos[i, :2] - pos[lead, :2]
        if definition.body:
            delta = rot2(-float(heading[lead])) @ delta
        out[f"d{lab}"] = float(np.hypot(*delta))
        out[f"psi{lab}"] = float(wrap(np.arctan2(delta[1], delta[0]) + definition.psi0))
        out[f"phi{lab}"] = s[f"phi{lab}"]
    return RepairedTree(definition, parents, out, root)
