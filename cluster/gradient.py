"""The gradient control laws of potential fields (:mod:`cluster.potential`), on arrays.

- :func:`potential_velocity`: ``-dU/dp``, the negative gradient of the formation potential
  ``U = sum 1/2 xi |d - d_des|^2`` (plus optional short-range repulsion) in robot space.
- :func:`field_velocity`: a field's commands for some or all robots, the robot-space law
  (``gradient="robot"``) or the paper's cluster-space law (``gradient="cluster"``), each with a
  heading loop.
- :func:`cluster_gradient_velocity`: the paper's law ``pdot = J^-1 (F - B vdot)``.

Two laws (``gradient``): ``"robot"`` (the default) descends ``U`` in robot space, ``rdot =
-dU/dr = J^T F``, which needs only graph neighbours but converges at the rates of the
eigenvalues of ``J J^T`` (on the paper's Fig. 11 tree the slowest mode is 0.268 xi);
``"cluster"`` is the paper's law, ``F = -dU/dc`` in cluster space mapped through ``J^-1``, so
every cluster variable converges at its own gain, at the price of robots needing the variables
their row of ``J^-1`` uses (on a tree, the edges to the goal;
:meth:`~cluster.potential.PotentialField.dependencies`).

:class:`cluster.law.PotentialBlock` runs these as a fleet law or as one robot's block.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.angles import wrap
from cluster.base import as_robot_vector
from cluster.exceptions import SingularityError
from cluster.options import METRICS, Metric, check_option
from cluster.potential import PotentialField

__all__ = ["cluster_gradient_velocity", "field_velocity", "potential_velocity"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


def potential_velocity(
    pos: FloatArray,
    edges: IntArray,
    edge_des: FloatArray,
    goal_robot: IntArray,
    goal_points: FloatArray,
    goal_des: FloatArray,
    *,
    xi: float,
    xi_goal: float,
    metric: Metric = "vector",
    repulsion_radius: float = 0.0,
    repulsion_gain: float = 0.0,
) -> FloatArray:
    """Negative gradient of the formation potential with respect to every robot position.

    Parameters
    ----------
    pos : ndarray, shape (n, 2)
        Robot positions (m).
    edges : ndarray of int, shape (E, 2)
        Edges (i, j), each meaning the variable ``d_ij = p_j - p_i``.
    edge_des : ndarray, shape (E, 2) or (E,)
        Desired ``d_ij`` (vector metric) or ``|d_ij|`` (distance metric).
    goal_robot : ndarray of int, shape (G,)
        Robot of each goal term.
    goal_points : ndarray, shape (G, 2)
        Position of each goal term's virtual leader (m).
    goal_des : ndarray, shape (G, 2) or (G,)
        Desired ``d_ig = v - p_i`` (vector) or its norm (distance).
    xi, xi_goal : float
        Potential gains for edges and goals (1/s).
    metric : {"vector", "distance"}
    repulsion_radius, repulsion_gain : float
        Edges shorter than the radius (m) add ``1/2 k (1/|d| - 1/R)^2``.

    Returns
    -------
    ndarray, shape (n, 2)
        ``-dU/dp`` for every robot (m/s with the gains in 1/s).
    """
    metric = check_option("metric", metric, METRICS)
    grad = np.zeros_like(pos)
    if edges.size:
        i, j = edges[:, 0], edges[:, 1]
        d = pos[j] - pos[i]
        if metric == "vector":
            f = xi * (d - edge_des)
        else:
            norm = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
            f = (xi * (norm - edge_des) / norm)[:, None] * d
        if repulsion_radius > 0 and repulsion_gain > 0:
            norm = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-6)
            close = norm < repulsion_radius
            mag = np.where(close, repulsion_gain * (1 / norm - 1 / repulsion_radius) / norm**2, 0)
            f = f - (mag / norm)[:, None] * d
        # U depends on p_j through +d and on p_i through -d
        np.add.at(grad, j, f)
        np.add.at(grad, i, -f)
    if goal_robot.size:
        dg = goal_points - pos[goal_robot]
        if metric == "vector":
            fg = xi_goal * (dg - goal_des)
        else:
            norm = np.maximum(np.hypot(dg[:, 0], dg[:, 1]), 1e-12)
            fg = (xi_goal * (norm - goal_des) / norm)[:, None] * dg
        np.add.at(grad, goal_robot, -fg)
    return -grad


def field_velocity(
    field: PotentialField,
    r: ArrayLike,
    ref: ArrayLike,
    ref_rate: ArrayLike,
    shape: Mapping[str, float],
    robots: Sequence[int] | None = None,
) -> FloatArray:
    """Gradient control law and a heading loop: ``rdot_i = v_i - dU/dp_i`` with ``v_i``
    robot i's own virtual leaders' velocity (``gradient="robot"``,
    :meth:`~cluster.potential.PotentialField.feed_forward`), or the paper's
    :func:`cluster_gradient_velocity` (``gradient="cluster"``); repulsion, if any, is added in
    robot space under both.

    Parameters
    ----------
    field : PotentialField
        The field whose robots are commanded.
    r : array_like, shape (3n,)
        Robot poses. In a distributed block only the robot and its neighbours need be
        current; the others do not enter its rows.
    ref, ref_rate : array_like, shape (3,)
        Trajectory reference of the goal (x, y, heading) and its rate.
    shape : mapping
        Desired shape (all edge and goal variables).
    robots : sequence of int, optional
        Only compute these robots' commands (a distributed block passes its own index).

    Returns
    -------
    ndarray, shape (len(robots), 3)
        World-frame velocity commands (vx, vy, w).
    """
    P = as_robot_vector(r, field.n).reshape(field.n, 3)
    idx = np.arange(field.n) if robots is None else np.asarray(robots, dtype=np.int64)
    ed, gd = field.split_shape(shape)
    emask = np.isin(field.edges[:, 0], idx) | np.isin(field.edges[:, 1], idx)
    gmask = np.isin(field.goals[:, 0], idx)
    V = field.leader_points(ref)
    Vd = field.leader_rates(ref, ref_rate)
    cluster_law = field.gradient == "cluster"
    grad = potential_velocity(
        P[:, :2], field.edges[emask], ed[emask], field.goals[gmask, 0],
        V[field.goals[gmask, 1]], gd[gmask], xi=0.0 if cluster_law else field.xi,
        xi_goal=0.0 if cluster_law else field.xi_goal, metric=field.metric,
        repulsion_radius=field.repulsion_radius, repulsion_gain=field.repulsion_gain,
    )
    c_des, cd_des = field.desired(ref, ref_rate, shape)
    th_des = c_des[-field.n :]
    out = np.zeros((idx.size, 3))
    if cluster_law:
        out[:, :2] = grad[idx] + cluster_gradient_velocity(field, P, V, Vd, ed, gd)[idx]
    else:
        out[:, :2] = grad[idx] + field.feed_forward(Vd)[idx]
    out[:, 2] = cd_des[-field.n :][idx] + field.heading_gain * wrap(th_des[idx] - P[idx, 2])
    return out


def cluster_gradient_velocity(field: PotentialField, P: FloatArray, V: FloatArray,
                              Vd: FloatArray, ed: FloatArray, gd: FloatArray) -> FloatArray:
    """The paper's law: ``pdot = J^-1 (F - B vdot)`` with ``F = -dU/dc``.

    ``F`` holds ``xi (c_des - c)`` for the edge variables and ``xi_goal (c_des - c)`` for
    the goals; ``B vdot`` is how the moving virtual leaders change the goal variables
    (``vdot_k`` for a vector goal, ``u . vdot_k`` with ``u`` the unit vector to the leader
    for a distance goal), so that each cluster variable obeys ``cdot = F``. ``J^-1`` is
    the constant left inverse (vector metric) or the pseudo-inverse of ``J(r)`` over the
    positions (distance metric).

    Parameters
    ----------
    field : PotentialField
        The field (gains, graph and the constant ``J^-1`` of the vector metric).
    P : ndarray, shape (n, 3)
        Robot poses (only the robots of a row's dependencies need be current).
    V, Vd : ndarray, shape (L, 2)
        Virtual-leader positions (m) and velocities (m/s).
    ed, gd : ndarray
        Desired edge and goal values, as
        :meth:`~cluster.potential.PotentialField.split_shape` returns them.

    Returns
    -------
    ndarray, shape (n, 2)
        Position velocity of every robot (m/s).
    """
    i, j = field.edges[:, 0], field.edges[:, 1]
    gi, gk = field.goals[:, 0], field.goals[:, 1]
    d = P[j, :2] - P[i, :2]
    dg = V[gk] - P[gi, :2]
    if field.metric == "vector":
        rhs = np.concatenate([field.xi * (ed - d), field.xi_goal * (gd - dg) - Vd[gk]])
        return np.asarray(field.position_pinv @ rhs, dtype=np.float64)
    nd = np.hypot(d[:, 0], d[:, 1])
    ng = np.hypot(dg[:, 0], dg[:, 1])
    if np.any(nd < 1e-9) or np.any(ng < 1e-9):
        raise SingularityError("PotentialField: robots coincide with a neighbour or their "
                               "virtual leader; the distance law's J^-1 is undefined")
    u, ug = d / nd[:, None], dg / ng[:, None]
    E, G = len(field.edges), len(field.goals)
    Jp = np.zeros((E + G, 2 * field.n))
    for e in range(E):
        Jp[e, 2 * i[e] : 2 * i[e] + 2] = -u[e]
        Jp[e, 2 * j[e] : 2 * j[e] + 2] = u[e]
    for g in range(G):
        Jp[E + g, 2 * gi[g] : 2 * gi[g] + 2] = -ug[g]
    rhs = np.concatenate([field.xi * (ed - nd), field.xi_goal * (gd - ng)
                          - np.einsum("ij,ij->i", ug, Vd[gk])])
    return np.asarray((np.linalg.pinv(Jp) @ rhs).reshape(field.n, 2), dtype=np.float64)
