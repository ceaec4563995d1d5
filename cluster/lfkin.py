"""Lead-follower kinematics as pure functions on arrays, vectorized over thousands of robots.

Poses are ``(n, 3)`` arrays ``(x, y, th)`` (m, rad); a leader tree is a parent array with
``-1`` at the root (:func:`validate_parents`); a cluster vector is ``(n, 3)`` blocks: the root's
pose, then every follower's ``(d, psi, phi)`` relative to its local leader. ``body`` selects the
bearing in the leader's body frame, ``psi0`` (0 or pi, rad) the direction of ``psi``.
:class:`cluster.leadfollower.LeadFollower` is the definition built on these functions.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from cluster.angles import wrap
from cluster.exceptions import SingularityError, SpecificationError

__all__ = [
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
