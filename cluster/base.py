"""The interface every cluster definition implements, and what is derived from it.

A cluster definition maps the robot-space vector ``r`` (flat, length ``3n``, ordered
``x1, y1, th1, x2, y2, th2, ...``) to the cluster-space vector ``c`` (length ``m``) and back,
with analytic Jacobians. From the sparsity of those Jacobians this module derives, for every
robot, which robots' states its controller block needs: that set is what a distributed robot
agent subscribes to, so it is computed, never hand-written.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.angles import wrap
from cluster.exceptions import NotInvertibleError, SpecificationError

__all__ = ["ClusterDefinition", "Sparsity", "as_cluster_vector", "as_robot_vector"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Entries of a Jacobian smaller than this (relative to its largest entry) count as zero.
SPARSITY_TOL = 1e-12


def as_robot_vector(r: ArrayLike, n: int, where: str = "r") -> FloatArray:
    """Return ``r`` as a flat float vector of length ``3n``, or raise naming what is wrong.

    Parameters
    ----------
    r : array_like
        Robot-space vector, flat (3n,) or pose array (n, 3).
    n : int
        Number of robots.
    where : str
        Name used in error messages.
    """
    a = np.asarray(r, dtype=np.float64).reshape(-1)
    if a.shape != (3 * n,):
        raise SpecificationError(
            f"{where}: expected {3 * n} values (3 per robot for {n} robots), got shape "
            f"{np.shape(r)}"
        )
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.isfinite(a))[0])
        raise SpecificationError(f"{where}: non-finite value at index {bad} (robot {bad // 3})")
    return a


def as_cluster_vector(c: ArrayLike, names: Sequence[str], where: str) -> FloatArray:
    """Return ``c`` as a flat float vector with one value per name, or raise naming the problem.

    Parameters
    ----------
    c : array_like
        Cluster-space vector.
    names : sequence of str
        Names of the cluster variables, in order (their count is the expected length).
    where : str
        Name used in error messages (for example ``"TriangleCentroid.invkin"``).
    """
    a = np.asarray(c, dtype=np.float64).reshape(-1)
    if a.shape != (len(names),):
        raise SpecificationError(
            f"{where}: c must have {len(names)} values, got shape {np.shape(c)}"
        )
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.isfinite(a))[0])
        raise SpecificationError(
            f"{where}: non-finite value {a[bad]} for cluster variable {names[bad]!r} (index {bad})"
        )
    return a


@dataclass(frozen=True)
class Sparsity:
    """Where a definition's Jacobians are nonzero.

    Attributes
    ----------
    jacobian : ndarray of bool, shape (m, 3n)
        Nonzero pattern of ``J(r) = dc/dr`` (union over sampled configurations).
    inverse : ndarray of bool, shape (3n, m)
        Nonzero pattern of ``J^-1(c) = dr/dc`` (for definitions without an inverse, such as
        distance-metric potential fields, that of the pseudo-inverse of ``J``).
    row_groups : tuple of tuple of int
        Cluster-variable rows grouped into the blocks the paper draws (one group per robot for
        lead-follower, one per edge or goal for potential fields).
    """

    jacobian: BoolArray
    inverse: BoolArray
    row_groups: tuple[tuple[int, ...], ...]

    def block_pattern(self) -> BoolArray:
        """Block-level pattern of J: ``[g, j]`` is True when row group g touches robot j."""
        n = self.jacobian.shape[1] // 3
        out = np.zeros((len(self.row_groups), n), dtype=bool)
        for g, rows in enumerate(self.row_groups):
            for j in range(n):
                out[g, j] = bool(self.jacobian[list(rows), 3 * j : 3 * j + 3].any())
        return out

    def inverse_block_pattern(self) -> BoolArray:
        """Block-level pattern of J^-1: ``[i, g]`` is True when robot i's rows use group g."""
        n = self.inverse.shape[0] // 3
        out = np.zeros((n, len(self.row_groups)), dtype=bool)
        for i in range(n):
            for g, rows in enumerate(self.row_groups):
                out[i, g] = bool(self.inverse[3 * i : 3 * i + 3, list(rows)].any())
        return out

    def density(self) -> float:
        """Share of nonzero entries in J (1.0 = dense, centralized)."""
        return float(self.jacobian.mean())


class ClusterDefinition(ABC):
    """A choice of cluster variables for ``n`` planar robots with 3 DOF each.

    Subclasses implement the analytic kinematics; this base class derives sparsity,
    dependencies, condition numbers and wrapped errors from them.

    Attributes
    ----------
    n : int
        Number of robots.
    labels : tuple of int
        Robot labels (ids) used in variable names and messages; default 1..n as in the paper.
    """

    n: int
    labels: tuple[int, ...]

    def __init__(self, n: int, labels: Sequence[int] | None = None) -> None:
        if n < 1:
            raise SpecificationError(f"a cluster needs at least one robot, got n={n}")
        self.n = n
        lab = tuple(range(1, n + 1)) if labels is None else tuple(int(x) for x in labels)
        if len(lab) != n or len(set(lab)) != n:
            raise SpecificationError(f"labels must be {n} distinct robot ids, got {labels!r}")
        self.labels = lab

    # ----------------------------------------------------------------------------- analytic
    @property
    @abstractmethod
    def names(self) -> tuple[str, ...]:
        """Names of the cluster variables, in the order of ``c``."""

    @property
    @abstractmethod
    def angular(self) -> BoolArray:
        """Mask over ``c``: True for angles (wrapped to (-pi, pi], errors wrapped)."""

    @property
    @abstractmethod
    def shape_mask(self) -> BoolArray:
        """Mask over ``c``: True for shape variables, False for the cluster's pose/headings."""

    @abstractmethod
    def kin(self, r: ArrayLike) -> FloatArray:
        """Forward kinematics ``c = KIN(r)``; ``r`` flat (3n,), returns (m,)."""

    @abstractmethod
    def invkin(self, c: ArrayLike) -> FloatArray:
        """Inverse kinematics ``r = INVKIN(c)``; returns flat (3n,)."""

    @abstractmethod
    def jacobian(self, r: ArrayLike) -> FloatArray:
        """Jacobian ``J(r) = dc/dr``, shape (m, 3n)."""

    @abstractmethod
    def inverse_jacobian(self, c: ArrayLike) -> FloatArray:
        """Inverse Jacobian ``J^-1(c) = dr/dc``, shape (3n, m)."""

    @abstractmethod
    def random_configuration(self, rng: np.random.Generator) -> FloatArray:
        """A random, well-conditioned robot-space vector (for tests and sparsity sampling)."""

    @abstractmethod
    def block_rows(self, i: int) -> tuple[int, ...]:
        """Rows of ``c`` that robot index ``i``'s controller block regulates.

        A centralized definition returns every row: its one block is the whole cluster.
        """

    @abstractmethod
    def row_groups(self) -> tuple[tuple[int, ...], ...]:
        """Rows of ``c`` grouped as the paper's block matrices group them."""

    @abstractmethod
    def desired(
        self,
        ref: ArrayLike,
        ref_rate: ArrayLike,
        shape: Mapping[str, float],
        shape_rate: Mapping[str, float] | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """Desired cluster state and its time derivative.

        Parameters
        ----------
        ref, ref_rate : array_like, shape (3,)
            Reference pose (x, y, heading) of the cluster from the trajectory, and its rate.
        shape : mapping of str to float
            Shape variables by name (see ``shape_names``); missing ones take defaults.
        shape_rate : mapping of str to float, optional
            Time derivatives of shape variables (for smooth shape changes).

        Returns
        -------
        c_des, cdot_des : ndarray, shape (m,)
        """

    @property
    @abstractmethod
    def shape_names(self) -> tuple[str, ...]:
        """Names of the shape variables ``desired`` accepts."""

    @abstractmethod
    def check_shape(self, shape: Mapping[str, float]) -> dict[str, float]:
        """Validate and complete a shape; raise SpecificationError for unreachable ones."""

    def formation_error(self, r: ArrayLike, shape: Mapping[str, float]) -> FloatArray:
        """Per-robot distance (m) from where the desired shape would put it, shape (n,).

        The default keeps the cluster's pose and headings as they are, sets the shape
        variables to their desired values and measures how far ``invkin`` moves each robot.
        """
        c = self.kin(r)
        mask = self.shape_mask
        c[mask] = self.desired(np.zeros(3), np.zeros(3), shape)[0][mask]
        target = self.invkin(c).reshape(self.n, 3)
        P = as_robot_vector(r, self.n).reshape(self.n, 3)
        d = P[:, :2] - target[:, :2]
        return np.asarray(np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2), dtype=np.float64)

    def complete_shape(self, shape: Mapping[str, float], defaults: Mapping[str, float],
                       hint: str = "") -> dict[str, float]:
        """Shape values by name with defaults filled in.

        Raises
        ------
        SpecificationError
            Naming unknown variables (with ``hint`` or the known names) and values that are not
            finite numbers.
        """
        who = type(self).__name__
        unknown = sorted(set(shape) - set(defaults))
        if unknown:
            raise SpecificationError(f"{who}: unknown shape variable(s) {unknown}; "
                                     f"{hint or f'expected some of {sorted(defaults)}'}")
        out = dict(defaults)
        for k, v in shape.items():
            try:
                out[k] = float(v)
            except (TypeError, ValueError):
                raise SpecificationError(f"{who}: shape {k} must be a number, got {v!r}") from None
        for k, v in out.items():
            if not np.isfinite(v):
                raise SpecificationError(f"{who}: shape {k} must be finite, got {v}")
        return out

    # ------------------------------------------------------------------------------ derived
    @property
    def m(self) -> int:
        """Number of cluster variables."""
        return len(self.names)

    def error(self, c_des: ArrayLike, c: ArrayLike) -> FloatArray:
        """``c_des - c`` with angular components wrapped to (-pi, pi]."""
        e = np.asarray(c_des, dtype=np.float64) - np.asarray(c, dtype=np.float64)
        ang = self.angular
        e[ang] = wrap(e[ang])
        return e

    def condition(self, r: ArrayLike) -> float:
        """2-norm condition number of ``J(r)`` (``inf`` at a singularity)."""
        return float(np.linalg.cond(self.jacobian(r)))

    def sparsity(self, samples: int = 6, seed: int = 0) -> Sparsity:
        """Nonzero patterns of J and J^-1, the union over random configurations.

        Parameters
        ----------
        samples : int
            Number of random configurations to sample.
        seed : int
            Seed of the configurations (the pattern does not depend on it for generic ones).
        """
        rng = np.random.default_rng(seed)
        jp = np.zeros((self.m, 3 * self.n), dtype=bool)
        ip = np.zeros((3 * self.n, self.m), dtype=bool)
        for _ in range(samples):
            r = self.random_configuration(rng)
            J = self.jacobian(r)
            try:
                Ji = self.inverse_jacobian(self.kin(r))
            except NotInvertibleError:
                Ji = np.asarray(np.linalg.pinv(J), dtype=np.float64)
            jp |= np.abs(J) > SPARSITY_TOL * max(1.0, float(np.abs(J).max()))
            ip |= np.abs(Ji) > SPARSITY_TOL * max(1.0, float(np.abs(Ji).max()))
        return Sparsity(jacobian=jp, inverse=ip, row_groups=self.row_groups())

    def dependencies(self, sparsity: Sparsity | None = None) -> dict[int, frozenset[int]]:
        """For each robot index, the robot indices whose state its controller block needs.

        Derived from the Jacobian's sparsity: robot ``i`` regulates the rows
        ``block_rows(i)``; measuring those cluster variables needs every robot with a nonzero
        entry in those rows of ``J``.
        """
        sp = self.sparsity() if sparsity is None else sparsity
        out: dict[int, frozenset[int]] = {}
        for i in range(self.n):
            rows = list(self.block_rows(i))
            cols = np.flatnonzero(sp.jacobian[rows].any(axis=0))
            out[i] = frozenset(int(c) // 3 for c in cols) | {i}
        return out

    def is_distributed(self) -> bool:
        """True when some robot's block needs fewer than all robots (no central controller)."""
        everyone = frozenset(range(self.n))
        return any(dep != everyone for dep in self.dependencies().values())
