"""Virtual-structure clusters of the paper's section VI.

A rigid structure with body-frame points ``s_i`` (centred on their centroid) is fitted to the
robots by least squares (2-D Procrustes): its position ``t`` is the robots' centroid and its
heading ``th = atan2(sum s_i x d_i, sum s_i . d_i)`` with ``d_i = p_i - t``. The robots'
positions in the structure frame, ``q_i = R(-th) d_i``, then satisfy three linear constraints
(``sum q_i = 0``, ``sum s_i x q_i = 0``), so the deviation from rigidity has ``2n - 3``
independent coordinates ``sigma = N^T (q - s)`` with ``N`` an orthonormal basis of those
constraints' null space. ``c = (x, y, th, sigma, phi_1..phi_n)`` with ``phi_i = th_i - th``:
``3n`` variables, a bijection wherever the fit is unique, with exact closed-form inverse
``p_i = t + R(th) (s_i + (N sigma)_i)``.

Control is the paper's five steps: fit (forward kinematics), move the structure along the
trajectory (desired ``x, y, th``; ``sigma = 0`` keeps it rigid), cluster-space control, map
through ``J^-1``, repeat. Every variable depends on every robot: a centralized definition.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.angles import rot2, wrap
from cluster.base import ClusterDefinition, as_cluster_vector, as_robot_vector
from cluster.exceptions import SingularityError, SpecificationError

__all__ = ["VirtualStructure"]

FloatArray = NDArray[np.float64]


def _drot(th: float) -> FloatArray:
    """Derivative of rot2(th) with respect to th."""
    c, s = np.cos(th), np.sin(th)
    return np.array([[-s, -c], [c, -s]])


class VirtualStructure(ClusterDefinition):
    """Rigid virtual structure fitted to ``n >= 2`` robots.

    Parameters
    ----------
    points : sequence of (float, float)
        Each robot's point on the structure, in the structure frame (m). They are centred on
        their centroid, which becomes the structure's reference point.
    heading_offset : float
        Structure heading relative to the trajectory heading (rad).
    labels : sequence of int, optional
        Robot ids, default 1..n.
    """

    def __init__(
        self,
        points: Sequence[tuple[float, float]],
        *,
        heading_offset: float = 0.0,
        labels: Sequence[int] | None = None,
    ) -> None:
        S = np.asarray(points, dtype=np.float64)
        if S.ndim != 2 or S.shape[1] != 2 or S.shape[0] < 2:
            raise SpecificationError(
                f"VirtualStructure: points must be at least two (x, y) pairs, got shape {S.shape}"
            )
        if not np.all(np.isfinite(S)):
            raise SpecificationError("VirtualStructure: points must be finite")
        super().__init__(S.shape[0], labels)
        self.offset = S.mean(axis=0)
        self.points = S - self.offset
        if float(np.sum(self.points**2)) < 1e-12:
            raise SpecificationError("VirtualStructure: all points coincide; no orientation")
        self.heading_offset = float(heading_offset)
        n = self.n
        A = np.zeros((3, 2 * n))
        A[0, 0::2] = 1.0
        A[1, 1::2] = 1.0
        A[2, 0::2] = -self.points[:, 1]
        A[2, 1::2] = self.points[:, 0]
        _, _, vt = np.linalg.svd(A)
        self.basis = vt[3:].T  # (2n, 2n-3), orthonormal null space of A
        self._ns = 2 * n - 3

    # ------------------------------------------------------------------ variable bookkeeping
    @property
    def names(self) -> tuple[str, ...]:
        return ("x", "y", "th", *(f"sigma{k}" for k in range(self._ns)),
                *(f"phi{lab}" for lab in self.labels))

    @property
    def angular(self) -> NDArray[np.bool_]:
        a = np.zeros(self.m, dtype=bool)
        a[2] = True
        a[-self.n :] = True
        return a

    @property
    def shape_mask(self) -> NDArray[np.bool_]:
        s = np.zeros(self.m, dtype=bool)
        s[3 : 3 + self._ns] = True
        return s

    @property
    def shape_names(self) -> tuple[str, ...]:
        return tuple(f"phi{lab}" for lab in self.labels)

    def block_rows(self, i: int) -> tuple[int, ...]:
        return tuple(range(self.m))

    def row_groups(self) -> tuple[tuple[int, ...], ...]:
        return ((0, 1, 2), tuple(range(3, 3 + self._ns)),
                tuple(range(3 + self._ns, self.m)))

    # ----------------------------------------------------------------------------- kinematics
    def _fit(self, P: FloatArray, where: str) -> tuple[FloatArray, float, FloatArray]:
        t = P[:, :2].mean(axis=0)
        d = P[:, :2] - t
        S = float(np.sum(self.points[:, 0] * d[:, 1] - self.points[:, 1] * d[:, 0]))
        C = float(np.sum(self.points * d))
        if np.hypot(S, C) < 1e-9 * (1.0 + float(np.abs(d).max())):
            raise SingularityError(
                f"VirtualStructure.{where}: the structure's heading is undefined for these "
                "robot positions (the least-squares fit has no unique rotation)"
            )
        return t, float(np.arctan2(S, C)), d

    def kin(self, r: ArrayLike) -> FloatArray:
        P = as_robot_vector(r, self.n).reshape(self.n, 3)
        t, th, d = self._fit(P, "kin")
        q = d @ rot2(th)  # rows: R(-th) d_i
        sigma = self.basis.T @ (q - self.points).reshape(-1)
        return np.concatenate([t, [th], sigma, wrap(P[:, 2] - th)])

    def _q(self, cv: FloatArray, where: str) -> FloatArray:
        q = self.points + (self.basis @ cv[3 : 3 + self._ns]).reshape(self.n, 2)
        if float(np.sum(q * self.points)) <= 1e-9:
            raise SingularityError(
                f"VirtualStructure.{where}: shape coordinates sigma deform the structure so far "
                "that its least-squares fit would turn it around (sum s.q <= 0)"
            )
        return np.asarray(q, dtype=np.float64)

    def _cv(self, c: ArrayLike) -> FloatArray:
        return as_cluster_vector(c, self.names, "VirtualStructure")

    def invkin(self, c: ArrayLike) -> FloatArray:
        cv = self._cv(c)
        q = self._q(cv, "invkin")
        th = float(cv[2])
        pos = cv[:2] + q @ rot2(th).T
        return np.column_stack([pos, wrap(cv[-self.n :] + th)]).reshape(-1)

    def jacobian(self, r: ArrayLike) -> FloatArray:
        P = as_robot_vector(r, self.n).reshape(self.n, 3)
        n = self.n
        _, th, d = self._fit(P, "jacobian")
        s = self.points
        S = float(np.sum(s[:, 0] * d[:, 1] - s[:, 1] * d[:, 0]))
        C = float(np.sum(s * d))
        h2 = S * S + C * C
        dS = np.column_stack([-s[:, 1], s[:, 0]])  # dS/dp_j
        dC = s  # dC/dp_j
        dth = (C * dS - S * dC) / h2  # (n, 2)
        Rt = rot2(th).T
        dRt = _drot(th).T  # d R(-th)... derivative of R(th)^T w.r.t. th
        # dq_i/dp_j = Rt (delta_ij - 1/n) + dRt d_i (x) dth_j   -> (2n, 2n)
        dq = np.zeros((2 * n, 2 * n))
        for i in range(n):
            col = dRt @ d[i]
            for j in range(n):
                blk = Rt * ((1.0 if i == j else 0.0) - 1.0 / n) + np.outer(col, dth[j])
                dq[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] = blk
        J = np.zeros((self.m, 3 * n))
        pos_cols = np.array([[3 * j, 3 * j + 1] for j in range(n)]).reshape(-1)
        J[0, 0::3] = 1.0 / n
        J[1, 1::3] = 1.0 / n
        J[2, pos_cols] = dth.reshape(-1)
        J[3 : 3 + self._ns, pos_cols] = self.basis.T @ dq
        for i in range(n):
            row = 3 + self._ns + i
            J[row, pos_cols] = -dth.reshape(-1)
            J[row, 3 * i + 2] = 1.0
        return J

    def inverse_jacobian(self, c: ArrayLike) -> FloatArray:
        cv = self._cv(c)
        n = self.n
        q = self._q(cv, "inverse_jacobian")
        th = float(cv[2])
        R, dR = rot2(th), _drot(th)
        Ji = np.zeros((3 * n, self.m))
        for i in range(n):
            Ji[3 * i, 0] = Ji[3 * i + 1, 1] = 1.0
            Ji[3 * i : 3 * i + 2, 2] = dR @ q[i]
            Ji[3 * i : 3 * i + 2, 3 : 3 + self._ns] = R @ self.basis[2 * i : 2 * i + 2]
            Ji[3 * i + 2, 2] = 1.0
            Ji[3 * i + 2, 3 + self._ns + i] = 1.0
        return Ji

    # ---------------------------------------------------------------------------- control
    def check_shape(self, shape: Mapping[str, float]) -> dict[str, float]:
        return self.complete_shape(
            shape, dict.fromkeys(self.shape_names, 0.0),
            f"the structure is rigid, only heading offsets {list(self.shape_names)} can be set")

    def desired(
        self,
        ref: ArrayLike,
        ref_rate: ArrayLike,
        shape: Mapping[str, float],
        shape_rate: Mapping[str, float] | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        s = self.check_shape(shape)
        rate = dict(shape_rate or {})
        x = np.asarray(ref, dtype=np.float64)
        xd = np.asarray(ref_rate, dtype=np.float64)
        th = float(wrap(x[2] + self.heading_offset))
        # the reference point is the structure's centroid
        c = np.concatenate([x[:2], [th], np.zeros(self._ns),
                            [s[k] for k in self.shape_names]])
        cd = np.concatenate([xd[:3], np.zeros(self._ns),
                             [rate.get(k, 0.0) for k in self.shape_names]])
        return c, cd

    def random_configuration(self, rng: np.random.Generator) -> FloatArray:
        while True:
            c = np.concatenate([rng.uniform(-10, 10, 2), rng.uniform(-np.pi, np.pi, 1),
                                rng.normal(0, 0.3, self._ns), rng.uniform(-np.pi, np.pi, self.n)])
            try:
                return self.invkin(c)
            except SingularityError:
                continue
