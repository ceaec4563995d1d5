"""Potential-field clusters of the paper's section V.

Cluster variables are relative positions ``d_ij = p_j - p_i`` over the edges of a formation
graph, goal variables ``d_ig = v_k - p_i`` to virtual leaders ``v_k`` (the goal moving along
the trajectory, plus optional extra leaders), and the robots' headings. The Jacobian is the
incidence-matrix form of eq. (19). The control laws (:mod:`cluster.gradient`) descend the
quadratic potential of eq. (20), ``U = sum 1/2 xi |d - d_des|^2``, in robot space
(``gradient="robot"``, graph neighbours only) or in cluster space (``"cluster"``, the paper's
law; :meth:`PotentialField.dependencies`), each robot fed its own virtual leader's velocity.

Variants: ``metric="distance"`` uses ``|d_ij|`` instead of the vector (rotation left free, the
paper's [20]; extra virtual leaders pin it, [9]); short-range repulsion between neighbours.

Over-defined vector specifications must be consistent (``d_ji = -d_ij``, zero sum around every
cycle, goals agreeing with edges): :meth:`PotentialField.check_shape` solves for the positions
in the least-squares sense and refuses a shape whose residuals do not vanish, naming the edges.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.angles import rot2, wrap
from cluster.base import ClusterDefinition, Sparsity, as_cluster_vector, as_robot_vector
from cluster.exceptions import NotInvertibleError, SingularityError, SpecificationError
from cluster.options import GRADIENTS, METRICS, Gradient, Metric, check_option

__all__ = ["GRADIENTS", "METRICS", "PotentialField"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class PotentialField(ClusterDefinition):
    """Relative-position (or distance) variables over a formation graph, plus goals.

    Parameters
    ----------
    n : int
        Number of robots.
    edges : sequence of (int, int)
        Robot index pairs ``(i, j)``; each defines ``d_ij = p_j - p_i``. Both ``(i, j)`` and
        ``(j, i)`` may be given (the paper allows it); the shape must then be consistent.
    goals : sequence of (int, int)
        ``(robot, leader)`` pairs: robot is attracted to virtual leader ``leader``.
    leaders : sequence of (float, float), optional
        Offsets of the virtual leaders from the trajectory point, in the trajectory's frame
        (rotated by its heading); default one leader at the trajectory point.
    metric : {"vector", "distance"}
        Vector potentials fix the formation's orientation in the world frame; distance
        potentials leave it free (then extra virtual leaders are the way to pin it).
    xi, xi_goal, heading_gain : float
        Gains of the edge and goal potentials and of the heading loop (1/s).
    repulsion_radius, repulsion_gain : float
        Short-range repulsion between graph neighbours (off when 0).
    gradient : {"robot", "cluster"}
        The control law: robot-space gradient, or the paper's cluster-space gradient through
        ``J^-1`` (see the module's docstring).
    labels : sequence of int, optional
        Robot ids, default 1..n.
    """

    def __init__(
        self,
        n: int,
        edges: Sequence[tuple[int, int]],
        goals: Sequence[tuple[int, int]] = ((0, 0),),
        *,
        leaders: Sequence[tuple[float, float]] | None = None,
        metric: Metric = "vector",
        xi: float = 1.0,
        xi_goal: float = 1.0,
        heading_gain: float = 1.0,
        repulsion_radius: float = 0.0,
        repulsion_gain: float = 0.0,
        gradient: Gradient = "robot",
        labels: Sequence[int] | None = None,
    ) -> None:
        super().__init__(n, labels)
        self.metric: Metric = check_option("metric", metric, METRICS)
        self.gradient: Gradient = check_option("gradient", gradient, GRADIENTS)
        self.edges = self._pairs(edges, "edges", n, n)
        self.leaders = np.zeros((1, 2)) if leaders is None else np.asarray(leaders, float)
        if self.leaders.ndim != 2 or self.leaders.shape[1] != 2 or not self.leaders.shape[0]:
            raise SpecificationError(
                f"leaders must be a list of (x, y) offsets, got shape {self.leaders.shape}"
            )
        self.goals = self._pairs(goals, "goals", n, self.leaders.shape[0])
        for name, v in (("xi", xi), ("xi_goal", xi_goal), ("heading_gain", heading_gain),
                        ("repulsion_radius", repulsion_radius),
                        ("repulsion_gain", repulsion_gain)):
            if not (np.isfinite(v) and v >= 0):
                raise SpecificationError(f"PotentialField: {name} must be >= 0, got {v}")
        self.xi, self.xi_goal, self.heading_gain = float(xi), float(xi_goal), float(heading_gain)
        self.repulsion_radius, self.repulsion_gain = float(repulsion_radius), float(repulsion_gain)
        self._k = 2 if self.metric == "vector" else 1
        E, G = len(self.edges), len(self.goals)
        self._n_edge_rows = self._k * E
        self._n_goal_rows = self._k * G
        # incidence matrix over positions: one row per edge / goal variable
        inc = np.zeros((E + G, n))
        for e, (i, j) in enumerate(self.edges):
            inc[e, i], inc[e, j] = -1.0, 1.0
        for g, (i, _) in enumerate(self.goals):
            inc[E + g, i] = -1.0
        self._incidence = inc
        if self.metric == "vector":
            rank = np.linalg.matrix_rank(inc) if inc.size else 0
            if rank < n:
                raise SpecificationError(
                    "PotentialField: every connected group of robots needs a goal (vector "
                    f"metric); robots {self._ungoaled()} are not tied to any goal"
                )
            pinv = np.linalg.pinv(inc)
            pinv[np.abs(pinv) < 1e-12] = 0.0  # exact zeros: the sparsity J^-1 is known to have
            self._pinv = pinv

    @staticmethod
    def _pairs(pairs: Sequence[tuple[int, int]], what: str, n: int, m: int) -> IntArray:
        arr = np.asarray(list(pairs), dtype=np.int64).reshape(-1, 2)
        for k, (a, b) in enumerate(arr):
            if not (0 <= a < n) or not (0 <= b < m) or (what == "edges" and a == b):
                raise SpecificationError(f"PotentialField: {what}[{k}] = ({a}, {b}) is invalid")
        if len({(int(a), int(b)) for a, b in arr}) != len(arr):
            raise SpecificationError(f"PotentialField: duplicate entries in {what}")
        return arr

    def _ungoaled(self) -> list[int]:
        adj: dict[int, set[int]] = {i: set() for i in range(self.n)}
        for i, j in self.edges:
            adj[int(i)].add(int(j))
            adj[int(j)].add(int(i))
        seen = {int(i) for i, _ in self.goals}
        stack = list(seen)
        while stack:
            for k in adj[stack.pop()]:
                if k not in seen:
                    seen.add(k)
                    stack.append(k)
        return [self.labels[i] for i in range(self.n) if i not in seen]

    # ------------------------------------------------------------------ variable bookkeeping
    def _edge_name(self, e: int) -> str:
        i, j = self.edges[e]
        return f"{self.labels[i]}_{self.labels[j]}"

    def _goal_name(self, g: int) -> str:
        i, k = self.goals[g]
        return f"{self.labels[i]}_{k}"

    @property
    def names(self) -> tuple[str, ...]:
        out: list[str] = []
        for e in range(len(self.edges)):
            s = self._edge_name(e)
            out += [f"x{s}", f"y{s}"] if self._k == 2 else [f"d{s}"]
        for g in range(len(self.goals)):
            s = self._goal_name(g)
            out += [f"gx{s}", f"gy{s}"] if self._k == 2 else [f"g{s}"]
        out += [f"phi{lab}" for lab in self.labels]
        return tuple(out)

    @property
    def angular(self) -> NDArray[np.bool_]:
        a = np.zeros(self.m, dtype=bool)
        a[-self.n :] = True
        return a

    @property
    def shape_mask(self) -> NDArray[np.bool_]:
        s = np.zeros(self.m, dtype=bool)
        s[: self._n_edge_rows] = True
        return s

    @property
    def shape_names(self) -> tuple[str, ...]:
        return self.names

    def _edge_rows(self, e: int) -> tuple[int, ...]:
        return tuple(range(self._k * e, self._k * e + self._k))

    def _goal_rows(self, g: int) -> tuple[int, ...]:
        base = self._n_edge_rows + self._k * g
        return tuple(range(base, base + self._k))

    def block_rows(self, i: int) -> tuple[int, ...]:
        rows: list[int] = []
        for e, (a, b) in enumerate(self.edges):
            if i in (a, b):
                rows += self._edge_rows(e)
        for g, (a, _) in enumerate(self.goals):
            if a == i:
                rows += self._goal_rows(g)
        rows.append(self.m - self.n + i)
        return tuple(rows)

    def row_groups(self) -> tuple[tuple[int, ...], ...]:
        groups = [self._edge_rows(e) for e in range(len(self.edges))]
        groups += [self._goal_rows(g) for g in range(len(self.goals))]
        groups += [(self.m - self.n + i,) for i in range(self.n)]
        return tuple(groups)

    def neighbours(self, i: int) -> frozenset[int]:
        """Robots sharing an edge with robot index i."""
        out = {int(b) for a, b in self.edges if a == i} | {int(a) for a, b in self.edges if b == i}
        return frozenset(out)

    # ---------------------------------------------------------------------------- leaders
    def leader_points(self, ref: ArrayLike) -> FloatArray:
        """Virtual-leader positions (L, 2) for a reference pose (x, y, heading)."""
        x = np.asarray(ref, dtype=np.float64)
        return np.asarray(x[:2] + self.leaders @ rot2(float(x[2])).T, dtype=np.float64)

    def leader_rates(self, ref: ArrayLike, ref_rate: ArrayLike) -> FloatArray:
        """Virtual-leader velocities (L, 2) for a reference pose and its rate."""
        x = np.asarray(ref, dtype=np.float64)
        xd = np.asarray(ref_rate, dtype=np.float64)
        th = float(x[2])
        drot = np.array([[-np.sin(th), -np.cos(th)], [np.cos(th), -np.sin(th)]])
        return np.asarray(xd[:2] + xd[2] * self.leaders @ drot.T, dtype=np.float64)

    def feed_forward(self, leader_rates: ArrayLike) -> FloatArray:
        """Each robot's feed-forward velocity from the virtual leaders' velocities.

        A robot with goals moves with its own virtual leaders (the mean of their velocities
        when it has several); a robot without a goal moves with the mean of all virtual
        leaders (the formation's translation).

        Parameters
        ----------
        leader_rates : array_like, shape (L, 2)
            Virtual-leader velocities (m/s), from :meth:`leader_rates`.

        Returns
        -------
        ndarray, shape (n, 2)
            Feed-forward velocity of every robot (m/s).
        """
        Vd = np.asarray(leader_rates, dtype=np.float64).reshape(-1, 2)
        out = np.tile(Vd.mean(axis=0), (self.n, 1))
        if self.goals.size:
            total = np.zeros((self.n, 2))
            count = np.zeros(self.n)
            np.add.at(total, self.goals[:, 0], Vd[self.goals[:, 1]])
            np.add.at(count, self.goals[:, 0], 1.0)
            has = count > 0
            out[has] = total[has] / count[has, None]
        return out

    # ----------------------------------------------------------------------------- kinematics
    def kin(self, r: ArrayLike, leaders: ArrayLike | None = None) -> FloatArray:
        """Forward kinematics; ``leaders`` (L, 2) are the virtual-leader positions (default 0)."""
        P = as_robot_vector(r, self.n).reshape(self.n, 3)
        V = self._leaders(leaders)
        d = P[self.edges[:, 1], :2] - P[self.edges[:, 0], :2]
        dg = V[self.goals[:, 1]] - P[self.goals[:, 0], :2]
        if self._k == 1:
            d = np.hypot(d[:, 0], d[:, 1])[:, None]
            dg = np.hypot(dg[:, 0], dg[:, 1])[:, None]
        return np.concatenate([d.reshape(-1), dg.reshape(-1), wrap(P[:, 2])])

    def _leaders(self, leaders: ArrayLike | None) -> FloatArray:
        if leaders is None:
            return np.zeros((self.leaders.shape[0], 2))
        V = np.asarray(leaders, dtype=np.float64).reshape(-1, 2)
        if V.shape[0] != self.leaders.shape[0]:
            raise SpecificationError(
                f"PotentialField: expected {self.leaders.shape[0]} leader positions, got {V.shape}"
            )
        if not np.all(np.isfinite(V)):
            raise SpecificationError("PotentialField: virtual-leader positions must be finite")
        return V

    def jacobian(self, r: ArrayLike, leaders: ArrayLike | None = None) -> FloatArray:
        P = as_robot_vector(r, self.n).reshape(self.n, 3)
        V = self._leaders(leaders)
        J = np.zeros((self.m, 3 * self.n))
        if self._k == 2:
            for row, coeffs in enumerate(self._incidence):
                for i in np.flatnonzero(coeffs):
                    J[2 * row, 3 * i] = coeffs[i]
                    J[2 * row + 1, 3 * i + 1] = coeffs[i]
        else:
            E = len(self.edges)
            for e, (i, j) in enumerate(self.edges):
                d = P[j, :2] - P[i, :2]
                nd = float(np.hypot(*d))
                if nd < 1e-9:
                    raise SingularityError(
                        f"PotentialField: robots {self.labels[i]} and {self.labels[j]} coincide;"
                        " distance gradient undefined"
                    )
                J[e, 3 * j : 3 * j + 2], J[e, 3 * i : 3 * i + 2] = d / nd, -d / nd
            for g, (i, k) in enumerate(self.goals):
                dg = V[k] - P[i, :2]
                nd = float(np.hypot(*dg))
                if nd < 1e-9:
                    raise SingularityError(
                        f"PotentialField: robot {self.labels[i]} sits on its virtual leader"
                    )
                J[E + g, 3 * i : 3 * i + 2] = -dg / nd
        for h in range(self.n):
            J[self.m - self.n + h, 3 * h + 2] = 1.0
        return J

    def invkin(self, c: ArrayLike, leaders: ArrayLike | None = None) -> FloatArray:
        """Least-squares positions from the relative vectors (exact for consistent ``c``)."""
        if self._k == 1:
            raise NotInvertibleError(
                "PotentialField(metric='distance') leaves the formation's rotation free, so the "
                "robots' poses are not a function of its cluster variables"
            )
        cv = self._c(c)
        V = self._leaders(leaders)
        E = len(self.edges)
        rhs = np.zeros((E + len(self.goals), 2))
        rhs[:E] = cv[: 2 * E].reshape(E, 2)
        rhs[E:] = cv[2 * E : self.m - self.n].reshape(-1, 2) - V[self.goals[:, 1]]
        pos = self._pinv @ rhs
        return np.column_stack([pos, wrap(cv[-self.n :])]).reshape(-1)

    @property
    def position_pinv(self) -> FloatArray:
        """Vector metric: the constant left inverse (n, E + G) of the incidence matrix."""
        if self._k == 1:
            raise NotInvertibleError("PotentialField(metric='distance') has no constant J^-1")
        return np.asarray(self._pinv, dtype=np.float64)

    def _c(self, c: ArrayLike) -> FloatArray:
        return as_cluster_vector(c, self.names, "PotentialField")

    def inverse_jacobian(self, c: ArrayLike) -> FloatArray:
        """Vector metric: the constant left inverse (``J^-1 J = I``; also ``J J^-1 = I`` when
        the specification is minimal). Distance metric: not defined (see :meth:`invkin`)."""
        if self._k == 1:
            raise NotInvertibleError(
                "PotentialField(metric='distance'): use pseudo_inverse_jacobian(r) instead"
            )
        self._c(c)
        Ji = np.zeros((3 * self.n, self.m))
        for i in range(self.n):
            for row in range(self._pinv.shape[1]):
                Ji[3 * i, 2 * row] = self._pinv[i, row]
                Ji[3 * i + 1, 2 * row + 1] = self._pinv[i, row]
            Ji[3 * i + 2, self.m - self.n + i] = 1.0
        return Ji

    def pseudo_inverse_jacobian(
        self, r: ArrayLike, leaders: ArrayLike | None = None
    ) -> FloatArray:
        """Moore-Penrose pseudo-inverse of ``J(r)`` (right inverse when J has full row rank)."""
        return np.asarray(np.linalg.pinv(self.jacobian(r, leaders)), dtype=np.float64)

    # ---------------------------------------------------------------------------- control
    def check_shape(self, shape: Mapping[str, float]) -> dict[str, float]:
        names = self.names
        out = self.complete_shape(shape, dict.fromkeys(names, 0.0), f"expected {list(names)}")
        missing = [k for k in names[: self.m - self.n] if k not in shape]
        if missing:
            raise SpecificationError(f"PotentialField: shape is missing {missing}")
        vals = np.array([out[k] for k in names])
        if self._k == 1:
            neg = [k for k, v in zip(names[: self.m - self.n], vals, strict=False) if v <= 0]
            if neg:
                raise SpecificationError(f"PotentialField: distances must be > 0: {neg}")
            return out
        self._check_consistent(vals)
        return out

    def _check_consistent(self, vals: FloatArray) -> None:
        E = len(self.edges)
        rhs = np.zeros((E + len(self.goals), 2))
        rhs[:E] = vals[: 2 * E].reshape(E, 2)
        V = self.leaders  # reference heading 0
        rhs[E:] = vals[2 * E : self.m - self.n].reshape(-1, 2) - V[self.goals[:, 1]]
        pos = self._pinv @ rhs
        resid = np.hypot(*(self._incidence @ pos - rhs).T)
        scale = 1.0 + float(np.abs(rhs).max(initial=0.0))
        bad = np.flatnonzero(resid > 1e-6 * scale)
        if bad.size:
            labels = [
                f"d{self._edge_name(k)}" if k < E else f"goal {self._goal_name(k - E)}"
                for k in bad.tolist()
            ]
            raise SpecificationError(
                "PotentialField: inconsistent over-defined shape; these variables disagree "
                f"(residual up to {resid.max():.3g} m): {', '.join(labels)}"
            )

    def desired(
        self,
        ref: ArrayLike,
        ref_rate: ArrayLike,
        shape: Mapping[str, float],
        shape_rate: Mapping[str, float] | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """Desired edge and goal variables (the shape) and headings ``ref heading + phi``."""
        s = self.check_shape(shape)
        rate = dict(shape_rate or {})
        x = np.asarray(ref, dtype=np.float64)
        xd = np.asarray(ref_rate, dtype=np.float64)
        c = np.array([s[k] for k in self.names])
        cd = np.array([rate.get(k, 0.0) for k in self.names])
        c[-self.n :] = wrap(x[2] + c[-self.n :])
        cd[-self.n :] += xd[2]
        return c, cd

    def split_shape(self, shape: Mapping[str, float]) -> tuple[FloatArray, FloatArray]:
        """Desired edge values and goal values as arrays ((E, k), (G, k)), k = 2 or 1."""
        s = self.check_shape(shape)
        vals = np.array([s[k] for k in self.names])
        E, k = len(self.edges), self._k
        ed = vals[: k * E].reshape(E, k)
        gd = vals[k * E : self.m - self.n].reshape(-1, k)
        return (ed, gd) if k == 2 else (ed[:, 0], gd[:, 0])

    def dependencies(self, sparsity: Sparsity | None = None) -> dict[int, frozenset[int]]:
        """Robot-space gradient: the graph neighbours (the base rule). Cluster-space gradient:
        every robot that a variable used by the robot's rows of ``J^-1`` depends on."""
        if self.gradient == "robot":
            return super().dependencies(sparsity)
        sp = self.sparsity() if sparsity is None else sparsity
        uses, touches = sp.inverse_block_pattern(), sp.block_pattern()
        return {r: frozenset(np.flatnonzero(touches[uses[r]].any(axis=0)).tolist()) | {r}
                for r in range(self.n)}

    def formation_error(self, r: ArrayLike, shape: Mapping[str, float]) -> FloatArray:
        """For each robot, the largest error (m) of the edge variables that touch it."""
        P = as_robot_vector(r, self.n).reshape(self.n, 3)
        ed, _ = self.split_shape(shape)
        d = P[self.edges[:, 1], :2] - P[self.edges[:, 0], :2]
        e = np.hypot(*(d - ed).T) if self._k == 2 else np.abs(np.hypot(d[:, 0], d[:, 1]) - ed)
        err = np.zeros(self.n)
        np.maximum.at(err, self.edges[:, 0], e)
        np.maximum.at(err, self.edges[:, 1], e)
        return err

    def random_configuration(self, rng: np.random.Generator) -> FloatArray:
        while True:
            P = np.column_stack([rng.uniform(-10, 10, (self.n, 2)),
                                 rng.uniform(-np.pi, np.pi, self.n)])
            d = P[self.edges[:, 1], :2] - P[self.edges[:, 0], :2]
            dg = -P[self.goals[:, 0], :2]
            if (np.hypot(*d.T).min(initial=9.0) > 0.5
                    and np.hypot(*dg.T).min(initial=9.0) > 0.5):
                return np.asarray(P.reshape(-1), dtype=np.float64)
