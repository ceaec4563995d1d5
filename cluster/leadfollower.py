"""Lead-follower clusters of the paper's section IV: stars, chains of local leaders, any tree.

The cluster frame sits on the root (lead) robot: its block of ``c`` is its pose
``(x, y, th)``. Every follower ``i`` has a local leader ``l(i)``; its block is
``(d, psi, phi)`` with ``d = |r_i - r_l|``, ``psi = atan2(y_i - y_l, x_i - x_l)`` (global
bearing, the default) or that minus ``th_l`` (bearing in the leader's body frame), and
``phi = th_i``. The inverse is ``x_i = x_l + d cos(psi [+ th_l])``, ``y_i = y_l + d sin(...)``.
With ``psi_direction="follower_to_leader"`` (the paper's eq. 11) ``psi`` is the bearing of the
leader seen from the follower instead, ``atan2(y_l - y_i, x_l - x_i)``: ours plus pi, which
every function takes as ``psi0`` (0 or pi, rad).

The module has two layers: pure functions on arrays (``lf_kin``, ``lf_invkin``,
``lf_blocks``, ``lf_local_inverse``), vectorized over thousands of robots, and the thin
:class:`LeadFollower` definition on top. Follower ``i``'s rows of ``J`` touch only robots ``i``
and ``l(i)`` (paper eq. 14); its local inverse block ``dr_i = M dr_l + C dc_i`` needs only its
leader's state and velocity, which is what lets it run as its own process. (For chains, the
global ``J^-1`` is dense along each robot's ancestors; the local block form is the distributed
one.)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.angles import wrap
from cluster.base import ClusterDefinition, Sparsity, as_cluster_vector, as_robot_vector
from cluster.exceptions import SingularityError, SpecificationError
from cluster.options import BEARINGS, PSI_DIRECTIONS, Bearing, PsiDirection, check_option

__all__ = [
    "LeadFollower",
    "lf_blocks",
    "lf_depths",
    "lf_invkin",
    "lf_jacobian_apply",
    "lf_kin",
    "lf_local_inverse",
    "lf_local_inverse_apply",
    "lf_order",
    "validate_parents",
]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]



def validate_parents(parents: Sequence[int]) -> IntArray:
    """Check a parent array (``-1`` marks the root) and return it as an int array.

    Raises
    ------
    SpecificationError
        Unless there is exactly one root, every parent is a valid index and there is no cycle.
    """
    par = np.asarray(parents, dtype=np.int64).reshape(-1)
    n = par.size
    if n == 0:
        raise SpecificationError("lead-follower: parents is empty")
    roots = np.flatnonzero(par == -1)
    if roots.size != 1:
        raise SpecificationError(
            f"lead-follower: exactly one robot must have no leader (-1), got {roots.tolist()}"
        )
    bad = np.flatnonzero((par < -1) | (par >= n) | (par == np.arange(n)))
    if bad.size:
        i = int(bad[0])
        raise SpecificationError(f"lead-follower: robot index {i} has invalid leader {par[i]}")
    lf_depths(par)  # raises on cycles
    return par


def lf_depths(parents: IntArray) -> IntArray:
    """Depth of every robot in the leader tree (root 0) by pointer jumping, O(n log depth)."""
    n = parents.size
    root = int(np.flatnonzero(parents == -1)[0])
    anc = np.where(parents < 0, root, parents)
    depth = np.where(parents < 0, 0, 1).astype(np.int64)
    for _ in range(int(np.ceil(np.log2(max(n, 2)))) + 2):
        depth = depth + np.where(anc == root, 0, depth[anc])
        anc = anc[anc]
        if np.all(anc == root):
            break
    if not np.all(anc == root):
        cyc = np.flatnonzero(anc != root)
        raise SpecificationError(
            f"lead-follower: robots {cyc[:8].tolist()} are in a leader cycle (not a tree)"
        )
    return depth


def lf_order(parents: IntArray) -> IntArray:
    """Robot indices sorted so that every leader comes before its followers."""
    return np.argsort(lf_depths(parents), kind="stable").astype(np.int64)


def lf_kin(poses: FloatArray, parents: IntArray, body: bool = False,
           psi0: float = 0.0) -> FloatArray:
    """Forward kinematics on a pose array.

    Parameters
    ----------
    poses : ndarray, shape (n, 3)
        Robot poses (x, y, th) in m and rad.
    parents : ndarray of int, shape (n,)
        Local leader of each robot, -1 for the root.
    body : bool
        Bearing in the leader's body frame instead of the global frame.
    psi0 : float
        Added to every bearing (rad): 0, or pi for bearings from follower to leader.

    Returns
    -------
    ndarray, shape (n, 3)
        Cluster blocks: the root's pose, then ``(d, psi, phi)`` for each follower.
    """
    lead = np.where(parents < 0, np.arange(parents.size), parents)
    # column gathers and sqrt: several times faster than row fancy-indexing and np.hypot
    dx = poses[:, 0] - poses[:, 0].take(lead)
    dy = poses[:, 1] - poses[:, 1].take(lead)
    d = np.sqrt(dx * dx + dy * dy)
    psi = np.arctan2(dy, dx) + psi0
    if body:
        psi = psi - poses[:, 2].take(lead)
    out = np.column_stack([d, wrap(psi), wrap(poses[:, 2])])
    root = parents < 0
    out[root] = poses[root]
    out[root, 2] = wrap(poses[root, 2])
    return out


def _offsets(cb: FloatArray, parents: IntArray, body: bool, psi0: float) -> FloatArray:
    lead = np.where(parents < 0, np.arange(parents.size), parents)
    ang = cb[:, 1] - psi0 + (cb[lead, 2] if body else 0.0)
    off = cb[:, 0:1] * np.column_stack([np.cos(ang), np.sin(ang)])
    off[parents < 0] = 0.0
    return np.asarray(off, dtype=np.float64)


def lf_invkin(cb: FloatArray, parents: IntArray, body: bool = False,
              psi0: float = 0.0) -> FloatArray:
    """Inverse kinematics on cluster blocks (n, 3) -> poses (n, 3), vectorized.

    Positions are summed along each robot's ancestor path by pointer jumping, so a chain of
    10,000 robots takes about 14 vectorized steps. Headings come straight from ``phi``.
    """
    n = parents.size
    root = int(np.flatnonzero(parents < 0)[0])
    acc = _offsets(cb, parents, body, psi0)
    anc = np.where(parents < 0, root, parents)
    while not np.all(anc == root):
        acc = acc + np.where((anc == root)[:, None], 0.0, acc[anc])
        anc = np.where(anc == root, root, anc[anc])
    poses = np.empty((n, 3))
    poses[:, :2] = cb[root, :2] + acc
    poses[:, 2] = wrap(cb[:, 2])
    return poses


def lf_blocks(
    poses: FloatArray, parents: IntArray, body: bool = False, min_distance: float = 1e-9
) -> tuple[FloatArray, FloatArray]:
    """Jacobian blocks of every robot's cluster rows (paper eq. 14), vectorized.

    Returns
    -------
    A, B : ndarray, shape (n, 3, 3)
        ``dc_i = A_i dr_l(i) + B_i dr_i``. For the root, ``A = 0`` and ``B = I``.

    Raises
    ------
    SingularityError
        When a follower sits on its leader (``d < min_distance``): bearing undefined.
    """
    n = parents.size
    lead = np.where(parents < 0, np.arange(n), parents)
    dx = poses[:, 0] - poses[:, 0].take(lead)
    dy = poses[:, 1] - poses[:, 1].take(lead)
    d2 = dx * dx + dy * dy
    d = np.sqrt(d2)
    fol = parents >= 0
    close = fol & (d < min_distance)
    if close.any():
        i = int(np.flatnonzero(close)[0])
        raise SingularityError(
            f"lead-follower: follower index {i} is {d[i]:.3g} m from its leader {parents[i]}; "
            "the bearing is undefined",
            condition=float("inf") if d[i] == 0 else 1.0 / float(d[i]),
        )
    dsafe = np.where(fol, d, 1.0)
    d2safe = np.where(fol, d2, 1.0)
    B = np.zeros((n, 3, 3))
    B[:, 0, 0], B[:, 0, 1] = dx / dsafe, dy / dsafe
    B[:, 1, 0], B[:, 1, 1] = -dy / d2safe, dx / d2safe
    B[:, 2, 2] = 1.0
    A = np.zeros((n, 3, 3))
    A[:, 0, 0], A[:, 0, 1] = -B[:, 0, 0], -B[:, 0, 1]
    A[:, 1, 0], A[:, 1, 1] = -B[:, 1, 0], -B[:, 1, 1]
    if body:
        A[:, 1, 2] = -1.0
    A[~fol] = 0.0
    B[~fol] = np.eye(3)
    return A, B


def lf_jacobian_apply(poses: FloatArray, parents: IntArray, vels: FloatArray,
                      body: bool = False) -> FloatArray:
    """``J(r) @ rdot`` block by block in closed form, without forming the blocks.

    The same numbers as ``A_i rdot_l + B_i rdot_i`` from :func:`lf_blocks` (checked in the
    tests), for all robots at once; the root's rows are its velocity.

    Parameters
    ----------
    poses, vels : ndarray, shape (n, 3)
        Robot poses and world-frame velocities.
    parents : ndarray of int, shape (n,)
    body : bool
        Body-frame bearings.

    Returns
    -------
    ndarray, shape (n, 3)
        Cluster rates ``(d, psi, phi)`` per follower (the root's pose rate in its row).
    """
    n = parents.size
    lead = np.where(parents < 0, np.arange(n), parents)
    dx = poses[:, 0] - poses[:, 0].take(lead)
    dy = poses[:, 1] - poses[:, 1].take(lead)
    rvx = vels[:, 0] - vels[:, 0].take(lead)
    rvy = vels[:, 1] - vels[:, 1].take(lead)
    d2 = dx * dx + dy * dy
    fol = parents >= 0
    d2 = np.where(fol, d2, 1.0)
    out = np.empty((n, 3))
    out[:, 0] = (dx * rvx + dy * rvy) / np.sqrt(d2)
    out[:, 1] = (dx * rvy - dy * rvx) / d2
    if body:
        out[:, 1] -= vels[:, 2].take(lead)
    out[:, 2] = vels[:, 2]
    root = ~fol
    out[root] = vels[root]
    return out


def lf_local_inverse_apply(cb: FloatArray, leader_heading: FloatArray, leader_vel: FloatArray,
                           cdot: FloatArray, body: bool = False,
                           psi0: float = 0.0) -> FloatArray:
    """``M_i rdot_l + C_i cdot_i`` of :func:`lf_local_inverse` in closed form, vectorized.

    Parameters
    ----------
    cb : ndarray, shape (k, 3)
        Follower blocks ``(d, psi, phi)``.
    leader_heading : ndarray, shape (k,)
    leader_vel : ndarray, shape (k, 3)
        Leaders' world-frame velocities.
    cdot : ndarray, shape (k, 3)
        Commanded (or measured) follower block rates.
    body : bool
        Body-frame bearings.
    psi0 : float
        The bearings' offset (rad), as in :func:`lf_kin`.

    Returns
    -------
    ndarray, shape (k, 3)
        Followers' world-frame velocities.
    """
    ang = cb[:, 1] - psi0 + (leader_heading if body else 0.0)
    ca, sa = np.cos(ang), np.sin(ang)
    d = cb[:, 0]
    turn = d * cdot[:, 1]
    if body:
        turn = turn + d * leader_vel[:, 2]
    out = np.empty_like(cdot)
    out[:, 0] = leader_vel[:, 0] + ca * cdot[:, 0] - sa * turn
    out[:, 1] = leader_vel[:, 1] + sa * cdot[:, 0] + ca * turn
    out[:, 2] = cdot[:, 2]
    return out


def lf_local_inverse(
    cb: FloatArray, leader_heading: FloatArray, body: bool = False, psi0: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """Local inverse-Jacobian blocks of followers: ``dr_i = M_i dr_l + C_i dc_i``.

    Parameters
    ----------
    cb : ndarray, shape (k, 3)
        Follower blocks ``(d, psi, phi)``.
    leader_heading : ndarray, shape (k,)
        Heading of each follower's leader (used only for body-frame bearings).
    body : bool
        Body-frame bearings.
    psi0 : float
        The bearings' offset (rad), as in :func:`lf_kin`.

    Returns
    -------
    M, C : ndarray, shape (k, 3, 3)
        ``M`` maps the leader's velocity, ``C`` the follower's own cluster rates (paper
        eq. 16's ``[A B]`` with the local leader in the place of the cluster frame).
    """
    k = cb.shape[0]
    ang = cb[:, 1] - psi0 + (leader_heading if body else 0.0)
    ca, sa = np.cos(ang), np.sin(ang)
    d = cb[:, 0]
    C = np.zeros((k, 3, 3))
    C[:, 0, 0], C[:, 0, 1] = ca, -d * sa
    C[:, 1, 0], C[:, 1, 1] = sa, d * ca
    C[:, 2, 2] = 1.0
    M = np.zeros((k, 3, 3))
    M[:, 0, 0] = M[:, 1, 1] = 1.0
    if body:
        M[:, 0, 2], M[:, 1, 2] = -d * sa, d * ca
    return M, C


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
