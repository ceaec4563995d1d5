"""Lead-follower clusters of the paper's section IV: stars, chains of local leaders, any tree.

The cluster frame sits on the root (lead) robot: its block of ``c`` is its pose
``(x, y, th)``. Every follower ``i`` has a local leader ``l(i)``; its block is
``(d, psi, phi)`` with ``d = |r_i - r_l|``, ``psi = atan2(y_i - y_l, x_i - x_l)`` (global
bearing, the default) or that minus ``th_l`` (bearing in the leader's body frame), and
``phi = th_i``. The inverse is ``x_i = x_l + d cos(psi [+ th_l])``, ``y_i = y_l + d sin(...)``.
With ``psi_direction="follower_to_leader"`` (the paper's eq. 11) ``psi`` is the bearing of the
leader seen from the follower instead, ``atan2(y_l - y_i, x_l - x_i)``: ours plus pi, which
every function takes as ``psi0`` (0 or pi, rad).

This module holds the thin :class:`LeadFollower` definition; the pure functions on arrays
it is built on (``lf_kin``, ``lf_invkin``, ``lf_blocks``, ``lf_local_inverse``), vectorized
over thousands of robots, are in :mod:`cluster.lfkin`. Follower ``i``'s rows of ``J`` touch
only robots ``i`` and ``l(i)`` (paper eq. 14); its local inverse block
``dr_i = M dr_l + C dc_i`` needs only its leader's state and velocity, which is what lets it
run as its own process. (For chains, the global ``J^-1`` is dense along each robot's
ancestors; the local block form is the distributed one.)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.angles import wrap
from cluster.base import ClusterDefinition, Sparsity, as_cluster_vector, as_robot_vector
from cluster.exceptions import SingularityError, SpecificationError
from cluster.lfkin import (
    lf_blocks,
    lf_depths,
    lf_invkin,
    lf_kin,
    lf_local_inverse,
    lf_order,
    validate_parents,
)
from cluster.options import BEARINGS, PSI_DIRECTIONS, Bearing, PsiDirection, check_option

__all__ = ["LeadFollower"]

FloatArray = NDArray[np.float64]


class LeadFollower(ClusterDefinition):
    """Lead-follower cluster over any leader tree (star, chain, general tree).

    Parameters
    ----------
    parents : sequence of int
        ``parents[i]`` is the index of robot i's local leader; exactly one entry is -1 (root).
    bearing : {"global", "body"}
        Frame of the bearing ``psi``.
    psi_direction : {"leader_to_follower", "follower_to_leader"}
        Which way ``psi`` points: from the leader to the follower (the default), or from the
        follower to its leader (the paper's eq. 11, ``atan2(y_l - y_i, x_l - x_i)``; at
        ``psi = pi/2`` a follower is then *south* of its leader).
    min_distance : float
        A follower closer than this to its leader (m) is a singular configuration.
    labels : sequence of int, optional
        Robot ids used in names and messages, default 1..n.
    """

    def __init__(
        self,
        parents: Sequence[int],
        *,
        bearing: Bearing = "global",
        psi_direction: PsiDirection = "leader_to_follower",
        min_distance: float = 1e-6,
        labels: Sequence[int] | None = None,
    ) -> None:
        par = validate_parents(parents)
        super().__init__(int(par.size), labels)
        bearing = check_option("bearing", bearing, BEARINGS)
        if not min_distance > 0:
            raise SpecificationError(f"min_distance must be > 0, got {min_distance}")
        self.parents = par
        self.body = bearing == "body"
        self.bearing: Bearing = bearing
        self.psi_direction: PsiDirection = check_option("psi_direction", psi_direction,
                                                        PSI_DIRECTIONS)
        #: Offset of every bearing (rad): pi when it points from the follower to its leader.
        self.psi0 = math.pi if self.psi_direction == "follower_to_leader" else 0.0
        self.min_distance = float(min_distance)
        self.root = int(np.flatnonzero(par < 0)[0])
        self.depths = lf_depths(par)

    @classmethod
    def star(cls, n: int, **kw: object) -> LeadFollower:
        """Robot 0 leads every other robot directly (paper Fig. 9)."""
        return cls([-1] + [0] * (n - 1), **kw)  # type: ignore[arg-type]

    @classmethod
    def chain(cls, n: int, **kw: object) -> LeadFollower:
        """Robot i follows robot i-1 (paper Fig. 10)."""
        return cls([-1, *range(n - 1)], **kw)  # type: ignore[arg-type]

    # ------------------------------------------------------------------ variable bookkeeping
    @property
    def names(self) -> tuple[str, ...]:
        out: list[str] = []
        for i, lab in enumerate(self.labels):
            if i == self.root:
                out += ["xc", "yc", "thc"]
            else:
                out += [f"d{lab}", f"psi{lab}", f"phi{lab}"]
        return tuple(out)

    @property
    def angular(self) -> NDArray[np.bool_]:
        ang = np.tile(np.array([False, True, True]), self.n)
        ang[3 * self.root : 3 * self.root + 3] = (False, False, True)
        return ang

    @property
    def shape_mask(self) -> NDArray[np.bool_]:
        mask = np.tile(np.array([True, True, False]), self.n)
        mask[3 * self.root : 3 * self.root + 3] = False
        return mask

    @property
    def shape_names(self) -> tuple[str, ...]:
        out: list[str] = []
        for i, lab in enumerate(self.labels):
            if i != self.root:
                out += [f"d{lab}", f"psi{lab}", f"phi{lab}"]
        return tuple(out)

    def block_rows(self, i: int) -> tuple[int, ...]:
        return (3 * i, 3 * i + 1, 3 * i + 2)

    def row_groups(self) -> tuple[tuple[int, ...], ...]:
        return tuple(self.block_rows(i) for i in range(self.n))

    def dependencies(self, sparsity: Sparsity | None = None) -> dict[int, frozenset[int]]:
        """For each robot index, the robots its block needs: itself and its leader (the root:
        itself). Without ``sparsity`` this is the closed form, which the tests hold equal to
        the rule derived from sampled Jacobians (the base class's) on random trees; an agent
        then neither samples Jacobians nor imports ``numpy.random`` to start."""
        if sparsity is not None:
            return super().dependencies(sparsity)
        return {i: frozenset({i} if p < 0 else {i, p})
                for i, p in enumerate(int(x) for x in self.parents)}

    def leader_of(self, i: int) -> int | None:
        """Index of robot i's local leader, None for the root."""
        p = int(self.parents[i])
        return None if p < 0 else p

    # ----------------------------------------------------------------------------- kinematics
    def _cb(self, c: ArrayLike) -> FloatArray:
        return as_cluster_vector(c, self.names, "LeadFollower").reshape(self.n, 3)

    def kin(self, r: ArrayLike) -> FloatArray:
        poses = as_robot_vector(r, self.n).reshape(self.n, 3)
        lf_blocks(poses, self.parents, self.body, self.min_distance)  # singularity check
        return lf_kin(poses, self.parents, self.body, self.psi0).reshape(-1)

    def invkin(self, c: ArrayLike) -> FloatArray:
        cb = self._cb(c)
        self._check_distances(cb)
        return lf_invkin(cb, self.parents, self.body, self.psi0).reshape(-1)

    def _check_distances(self, cb: FloatArray) -> None:
        fol = self.parents >= 0
        small = fol & (cb[:, 0] < self.min_distance)
        if small.any():
            i = int(np.flatnonzero(small)[0])
            raise SingularityError(
                f"LeadFollower: follower {self.labels[i]} has distance d={cb[i, 0]:.3g} m "
                f"(must be >= {self.min_distance} m)"
            )

    def jacobian(self, r: ArrayLike) -> FloatArray:
        poses = as_robot_vector(r, self.n).reshape(self.n, 3)
        A, B = lf_blocks(poses, self.parents, self.body, self.min_distance)
        J = np.zeros((3 * self.n, 3 * self.n))
        for i in range(self.n):
            J[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = B[i]
            p = int(self.parents[i])
            if p >= 0:
                J[3 * i : 3 * i + 3, 3 * p : 3 * p + 3] = A[i]
        return J

    def inverse_jacobian(self, c: ArrayLike) -> FloatArray:
        cb = self._cb(c)
        self._check_distances(cb)
        lead = np.where(self.parents < 0, np.arange(self.n), self.parents)
        M, C = lf_local_inverse(cb, cb[lead, 2], self.body, self.psi0)
        Ji = np.zeros((3 * self.n, 3 * self.n))
        for i in lf_order(self.parents):
            rows = slice(3 * i, 3 * i + 3)
            p = int(self.parents[i])
            if p < 0:
                Ji[rows, rows] = np.eye(3)
                continue
            Ji[rows] = M[i] @ Ji[3 * p : 3 * p + 3]
            # the leader's heading row of Ji carries th_l = phi_l for body-frame bearings
            Ji[rows, 3 * i : 3 * i + 3] += C[i]
        return Ji

    # ---------------------------------------------------------------------------- control
    def check_shape(self, shape: Mapping[str, float]) -> dict[str, float]:
        followers = [lab for i, lab in enumerate(self.labels) if i != self.root]
        defaults = {f"{k}{lab}": (1.0 if k == "d" else 0.0)
                    for lab in followers for k in ("d", "psi", "phi")}
        out = self.complete_shape(shape, defaults, "expected names like d<id>, psi<id>, "
                                  f"phi<id> for follower ids {followers}")
        for lab in followers:
            d = out[f"d{lab}"]
            if d < self.min_distance:
                raise SpecificationError(
                    f"LeadFollower: shape d{lab}={d} m; a follower's distance to its leader "
                    f"must be > {self.min_distance} m"
                )
        return out

    def desired(
        self,
        ref: ArrayLike,
        ref_rate: ArrayLike,
        shape: Mapping[str, float],
        shape_rate: Mapping[str, float] | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """Desired cluster state; followers' ``phi`` is the reference heading plus their
        shape ``phi`` (a heading offset), so every robot faces the reference direction."""
        s = self.check_shape(shape)
        rate = dict(shape_rate or {})
        x = np.asarray(ref, dtype=np.float64)
        xd = np.asarray(ref_rate, dtype=np.float64)
        c = np.zeros(3 * self.n)
        cd = np.zeros(3 * self.n)
        for i, lab in enumerate(self.labels):
            k = 3 * i
            if i == self.root:
                c[k : k + 3], cd[k : k + 3] = x, xd
                continue
            c[k : k + 3] = (s[f"d{lab}"], s[f"psi{lab}"], wrap(x[2] + s[f"phi{lab}"]))
            cd[k : k + 3] = (
                rate.get(f"d{lab}", 0.0),
                rate.get(f"psi{lab}", 0.0),
                xd[2] + rate.get(f"phi{lab}", 0.0),
            )
        c[self.angular] = wrap(c[self.angular])
        return c, cd

    def formation_error(self, r: ArrayLike, shape: Mapping[str, float]) -> FloatArray:
        """Distance of each follower from where its shape puts it relative to its actual
        leader (0 for the root)."""
        s = self.check_shape(shape)
        poses = as_robot_vector(r, self.n).reshape(self.n, 3)
        err = np.zeros(self.n)
        for i, lab in enumerate(self.labels):
            p = int(self.parents[i])
            if p < 0:
                continue
            ang = s[f"psi{lab}"] - self.psi0 + (poses[p, 2] if self.body else 0.0)
            target = poses[p, :2] + s[f"d{lab}"] * np.array([np.cos(ang), np.sin(ang)])
            err[i] = float(np.hypot(*(poses[i, :2] - target)))
        return err

    def random_configuration(self, rng: np.random.Generator) -> FloatArray:
        cb = np.column_stack(
            [rng.uniform(0.5, 5.0, self.n), rng.uniform(-np.pi, np.pi, (self.n, 2))]
        )
        cb[self.root] = (*rng.uniform(-10, 10, 2), rng.uniform(-np.pi, np.pi))
        return lf_invkin(cb, self.parents, self.body, self.psi0).reshape(-1)
