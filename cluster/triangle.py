"""The three-robot centroid cluster of the paper's section III (a centralized definition).

``c = (xc, yc, thc, phi1, phi2, phi3, p, q, beta)``: the centroid, the cluster heading (+Y_c
points from the centroid to robot 1, so ``thc = atan2(-ux, uy)`` with ``u = r1 - centroid``),
each robot's heading relative to the cluster, the distances ``p = |r2 - r1|``, ``q = |r3 - r1|``
and the signed skew angle ``beta`` at robot 1 from ``r2 - r1`` to ``r3 - r1``.

The inverse is exact for any p, q (the published half-angle split only holds for p == q): with
``rho = |(r2 - r1) + (r3 - r1)| = 3 |centroid - r1|``, the angles
``g2 = atan2(q sin beta, p + q cos beta)`` and ``g3 = beta - g2`` place r2 and r3 either side
of the direction from robot 1 to the centroid.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.angles import wrap, wrap1
from cluster.base import ClusterDefinition, as_cluster_vector, as_robot_vector
from cluster.exceptions import SingularityError, SpecificationError

__all__ = ["TriangleCentroid"]

FloatArray = NDArray[np.float64]

_NAMES = ("xc", "yc", "thc", "phi1", "phi2", "phi3", "p", "q", "beta")
_SHAPE_DEFAULTS = {"p": 2.0, "q": 4.0, "beta": 0.0, "phi1": 0.0, "phi2": 0.0, "phi3": 0.0}


def _perp(v: FloatArray) -> FloatArray:
    return np.array([-v[1], v[0]])


class TriangleCentroid(ClusterDefinition):
    """Three robots, cluster frame at their centroid, oriented with +Y_c toward robot 1.

    Parameters
    ----------
    heading_offset : float, optional
        Cluster heading relative to the trajectory's heading (rad): ``thc_des = heading +
        heading_offset``.
    min_distance : float, optional
        Distances p, q or rho below this (m) are treated as singular.
    labels : sequence of int, optional
        Robot ids, default (1, 2, 3).
    """

    def __init__(
        self,
        *,
        heading_offset: float = 0.0,
        min_distance: float = 1e-6,
        labels: tuple[int, int, int] | None = None,
    ) -> None:
        super().__init__(3, labels)
        if not np.isfinite(heading_offset):
            raise SpecificationError(f"heading_offset must be finite, got {heading_offset}")
        if not min_distance > 0:
            raise SpecificationError(f"min_distance must be > 0, got {min_distance}")
        self.heading_offset = float(heading_offset)
        self.min_distance = float(min_distance)

    # ------------------------------------------------------------------ variable bookkeeping
    @property
    def names(self) -> tuple[str, ...]:
        return _NAMES

    @property
    def angular(self) -> NDArray[np.bool_]:
        return np.array([0, 0, 1, 1, 1, 1, 0, 0, 1], dtype=bool)

    @property
    def shape_mask(self) -> NDArray[np.bool_]:
        return np.array([0, 0, 0, 0, 0, 0, 1, 1, 1], dtype=bool)

    @property
    def shape_names(self) -> tuple[str, ...]:
        return tuple(_SHAPE_DEFAULTS)

    def block_rows(self, i: int) -> tuple[int, ...]:
        return tuple(range(9))

    def row_groups(self) -> tuple[tuple[int, ...], ...]:
        return ((0, 1, 2), (3, 4, 5), (6, 7, 8))

    # ------------------------------------------------------------------------ singularities
    def _check(self, p: float, q: float, rho: float, where: str) -> None:
        small = [name for name, v in (("p", p), ("q", q), ("rho", rho)) if v < self.min_distance]
        if small:
            detail = ", ".join(f"{k}={v:.3g} m" for k, v in (("p", p), ("q", q), ("rho", rho)))
            cond = self.min_distance / max(min(p, q, rho), 1e-300)
            raise SingularityError(
                f"TriangleCentroid.{where}: {' and '.join(small)} below {self.min_distance} m "
                f"({detail}); robot 1 must be apart from robots 2, 3 and from the centroid",
                condition=cond,
            )

    # ----------------------------------------------------------------------------- forward
    # kin and inverse_jacobian run in every centralized control step: they work on Python
    # floats (math) rather than on 2-vectors, whose numpy overhead dominated the step's time.
    def kin(self, r: ArrayLike) -> FloatArray:
        x1, y1, t1, x2, y2, t2, x3, y3, t3 = as_robot_vector(r, 3).tolist()
        cx, cy = (x1 + x2 + x3) / 3.0, (y1 + y2 + y3) / 3.0
        ux, uy = x1 - cx, y1 - cy
        ax, ay = x2 - x1, y2 - y1
        bx, by = x3 - x1, y3 - y1
        p, q = math.hypot(ax, ay), math.hypot(bx, by)
        self._check(p, q, 3.0 * math.hypot(ux, uy), "kin")
        thc = math.atan2(-ux, uy)
        beta = math.atan2(ax * by - ay * bx, ax * bx + ay * by)
        return np.array([cx, cy, thc, wrap1(t1 - thc), wrap1(t2 - thc), wrap1(t3 - thc),
                         p, q, beta])

    def jacobian(self, r: ArrayLike) -> FloatArray:
        v = as_robot_vector(r, 3)
        P = v.reshape(3, 3)
        cen = P[:, :2].mean(axis=0)
        u = P[0, :2] - cen
        a = P[1, :2] - P[0, :2]
        b = P[2, :2] - P[0, :2]
        p2, q2, u2 = float(a @ a), float(b @ b), float(u @ u)
        p, q = np.sqrt(p2), np.sqrt(q2)
        self._check(p, q, 3.0 * np.sqrt(u2), "jacobian")
        J = np.zeros((9, 9))
        w = (2.0 / 3.0, -1.0 / 3.0, -1.0 / 3.0)
        for k in range(3):
            J[0, 3 * k] = 1.0 / 3.0
            J[1, 3 * k + 1] = 1.0 / 3.0
            J[2, 3 * k] = -u[1] / u2 * w[k]
            J[2, 3 * k + 1] = u[0] / u2 * w[k]
        for i in range(3):
            J[3 + i] = -J[2]
            J[3 + i, 3 * i + 2] += 1.0
        J[6, 3:5], J[6, 0:2] = a / p, -a / p
        J[7, 6:8], J[7, 0:2] = b / q, -b / q
        ga = _perp(a) / p2  # gradient of angle(a) w.r.t. r2
        gb = _perp(b) / q2  # gradient of angle(b) w.r.t. r3
        J[8, 6:8] = gb
        J[8, 3:5] = -ga
        J[8, 0:2] = ga - gb
        return J

    # ----------------------------------------------------------------------------- inverse
    def _geometry(self, c: FloatArray) -> tuple[float, float, float, float, float]:
        p, q, beta = float(c[6]), float(c[7]), float(c[8])
        X, Y = p + q * np.cos(beta), q * np.sin(beta)
        rho = float(np.hypot(X, Y))
        self._check(p, q, rho, "invkin")
        g2 = float(np.arctan2(Y, X))
        return p, q, beta, rho, g2

    def invkin(self, c: ArrayLike) -> FloatArray:
        cv = as_cluster_vector(c, _NAMES, "TriangleCentroid.invkin")
        p, q, beta, rho, g2 = self._geometry(cv)
        thc = float(cv[2])
        alpha = thc - np.pi / 2.0
        r1 = cv[:2] + rho / 3.0 * np.array([-np.sin(thc), np.cos(thc)])
        r2 = r1 + p * np.array([np.cos(alpha - g2), np.sin(alpha - g2)])
        r3 = r1 + q * np.array([np.cos(alpha + beta - g2), np.sin(alpha + beta - g2)])
        th = wrap(cv[3:6] + thc)
        return np.array([*r1, th[0], *r2, th[1], *r3, th[2]])

    def inverse_jacobian(self, c: ArrayLike) -> FloatArray:
        _, _, thc, _, _, _, p, q, beta = as_cluster_vector(
            c, _NAMES, "TriangleCentroid.inverse_jacobian").tolist()
        cb, sb = math.cos(beta), math.sin(beta)
        X, Y = p + q * cb, q * sb
        rho = math.hypot(X, Y)
        self._check(p, q, rho, "inverse_jacobian")
        g2 = math.atan2(Y, X)
        alpha = thc - math.pi / 2.0
        rho2 = rho * rho
        # partial derivatives of rho and g2 w.r.t. (p, q, beta); g3 = beta - g2
        drp, drq, drb = X / rho, (q + p * cb) / rho, -p * q * sb / rho
        dgp, dgq, dgb = -Y / rho2, p * sb / rho2, q * (q + p * cb) / rho2
        ex, ey = -math.sin(thc), math.cos(thc)  # +Y_c in the world frame
        uax, uay = math.cos(alpha - g2), math.sin(alpha - g2)  # direction r1 -> r2
        ubx, uby = math.cos(alpha + beta - g2), math.sin(alpha + beta - g2)  # r1 -> r3
        nax, nay, nbx, nby = -uay, uax, -uby, ubx
        # columns: xc yc thc phi1 phi2 phi3 p q beta; rows of r1's position
        k = rho / 3.0
        r1x = [1.0, 0.0, -k * ey, 0.0, 0.0, 0.0, ex * drp / 3.0, ex * drq / 3.0, ex * drb / 3.0]
        r1y = [0.0, 1.0, k * ex, 0.0, 0.0, 0.0, ey * drp / 3.0, ey * drq / 3.0, ey * drb / 3.0]
        # r2 = r1 + p ua(thc, g2); r3 = r1 + q ub(thc, g3)
        da = ((p * nax, uax - p * nax * dgp, -p * nax * dgq, -p * nax * dgb),
              (p * nay, uay - p * nay * dgp, -p * nay * dgq, -p * nay * dgb))
        db = ((q * nbx, -q * nbx * dgp, ubx - q * nbx * dgq, q * nbx * (1.0 - dgb)),
              (q * nby, -q * nby * dgp, uby - q * nby * dgq, q * nby * (1.0 - dgb)))
        rows = [r1x, r1y, [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
        for d, heading in ((da, 4), (db, 5)):
            for base, (t, dp, dq, dbeta) in zip((r1x, r1y), d, strict=True):
                rows.append([base[0], base[1], base[2] + t, 0.0, 0.0, 0.0,
                             base[6] + dp, base[7] + dq, base[8] + dbeta])
            head = [0.0] * 9
            head[2] = head[heading] = 1.0
            rows.append(head)
        return np.array(rows)

    # ---------------------------------------------------------------------------- control
    def check_shape(self, shape: Mapping[str, float]) -> dict[str, float]:
        out = self.complete_shape(shape, _SHAPE_DEFAULTS)
        if out["p"] <= 0 or out["q"] <= 0:
            raise SpecificationError(
                f"TriangleCentroid: p and q are distances and must be > 0, got "
                f"p={out['p']}, q={out['q']}"
            )
        p, q, b = out["p"], out["q"], out["beta"]
        rho = float(np.sqrt(max(p * p + q * q + 2 * p * q * np.cos(b), 0.0)))
        if rho < 1e-3 * max(p, q):
            raise SpecificationError(
                f"TriangleCentroid: shape p={p}, q={q}, beta={b} puts robot 1 on the centroid "
                f"(rho={rho:.3g} m), where the cluster heading is undefined (singular)"
            )
        return out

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
        c = np.array(
            [x[0], x[1], float(wrap(x[2] + self.heading_offset)),
             s["phi1"], s["phi2"], s["phi3"], s["p"], s["q"], s["beta"]]
        )
        cd = np.array(
            [xd[0], xd[1], xd[2], rate.get("phi1", 0.0), rate.get("phi2", 0.0),
             rate.get("phi3", 0.0), rate.get("p", 0.0), rate.get("q", 0.0),
             rate.get("beta", 0.0)]
        )
        return c, cd

    def random_configuration(self, rng: np.random.Generator) -> FloatArray:
        while True:
            P = np.column_stack([rng.uniform(-10, 10, (3, 2)), rng.uniform(-np.pi, np.pi, 3)])
            a, b = P[1, :2] - P[0, :2], P[2, :2] - P[0, :2]
            if min(np.hypot(*a), np.hypot(*b), np.hypot(*(a + b))) > 0.5:
                return np.asarray(P.reshape(-1), dtype=np.float64)
