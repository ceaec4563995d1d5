"""Simulated velocity-controlled robots (the paper's eq. 6 plants), vectorized over a fleet.

Two models, both with speed and acceleration limits and a first-order velocity response:

- :class:`HolonomicRobots`: tracks all three commanded velocities (vx, vy, w) in the world frame.
- :class:`DifferentialDriveRobots`: Pioneer-like unicycles. They track the world velocity of a
  point a distance ``L`` ahead of the axle (``v = cos th ux + sin th uy``,
  ``w = (-sin th ux + cos th uy) / L``), which makes that point fully controllable; the heading
  is then not controlled (the heading command is ignored) and follows the motion.

Both expose ``pose`` (n, 3) and ``velocity`` (n, 3) of the controlled point, which is what the
cluster definitions see as the robots' state.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.angles import wrap
from cluster.control import VelocityLimits
from cluster.exceptions import SpecificationError
from cluster.options import ROBOT_MODELS, RobotModel, check_option

__all__ = ["MODELS", "DifferentialDriveRobots", "HolonomicRobots", "Robots", "make_robots"]

FloatArray = NDArray[np.float64]

#: The robot models (:data:`cluster.options.RobotModel`).
MODELS = ROBOT_MODELS


def _clip(x: FloatArray, bound: float) -> FloatArray:
    """``np.clip(x, -bound, bound)`` without np.clip's per-call overhead (hot loop)."""
    return np.minimum(np.maximum(x, -bound), bound)


def _first_order(current: FloatArray, target: FloatArray, dt: float, tau: float) -> FloatArray:
    if tau <= 0:
        return target.copy()
    return np.asarray(current + (target - current) * (1.0 - np.exp(-dt / tau)), dtype=np.float64)


class Robots(ABC):
    """A group of simulated robots stepped together."""

    limits: VelocityLimits

    @property
    @abstractmethod
    def pose(self) -> FloatArray:
        """Poses (n, 3) of the controlled points: x, y (m), heading (rad)."""

    @property
    @abstractmethod
    def velocity(self) -> FloatArray:
        """World-frame velocities (n, 3) of the controlled points: vx, vy (m/s), w (rad/s)."""

    @abstractmethod
    def step(self, cmd: ArrayLike, dt: float) -> None:
        """Advance by ``dt`` seconds under world-frame velocity commands ``cmd`` (n, 3)."""

    @abstractmethod
    def reset(self, pose: ArrayLike) -> None:
        """Place the robots' controlled points at ``pose`` (n, 3), at rest."""

    @property
    def controls_heading(self) -> bool:
        """Whether the heading command is tracked."""
        return True


def _check_poses(pose: ArrayLike) -> FloatArray:
    P = np.atleast_2d(np.asarray(pose, dtype=np.float64))
    if P.ndim != 2 or P.shape[1] != 3 or not np.all(np.isfinite(P)):
        raise SpecificationError(f"robot poses must be finite (n, 3), got shape {P.shape}")
    return P.copy()


class HolonomicRobots(Robots):
    """Omnidirectional robots tracking (vx, vy, w) with a first-order lag and limits."""

    def __init__(self, pose: ArrayLike, limits: VelocityLimits | None = None) -> None:
        self.limits = limits or VelocityLimits()
        self.reset(pose)

    def reset(self, pose: ArrayLike) -> None:
        self._pose = _check_poses(pose)
        self._pose[:, 2] = wrap(self._pose[:, 2])
        self._vel = np.zeros_like(self._pose)

    @property
    def pose(self) -> FloatArray:
        return self._pose.copy()

    @property
    def velocity(self) -> FloatArray:
        return self._vel.copy()

    def step(self, cmd: ArrayLike, dt: float) -> None:
        lim = self.limits
        u = np.asarray(cmd, dtype=np.float64).reshape(self._pose.shape)
        target = _first_order(self._vel, u, dt, lim.tau)
        dv = target[:, :2] - self._vel[:, :2]
        norm = np.hypot(dv[:, 0], dv[:, 1])
        cap = lim.a_max * dt
        dv *= np.where(norm > cap, cap / np.maximum(norm, 1e-300), 1.0)[:, None]
        dw = _clip(target[:, 2] - self._vel[:, 2], lim.alpha_max * dt)
        v = self._vel[:, :2] + dv
        speed = np.hypot(v[:, 0], v[:, 1])
        v *= np.where(speed > lim.v_max, lim.v_max / np.maximum(speed, 1e-300), 1.0)[:, None]
        w = _clip(self._vel[:, 2] + dw, lim.w_max)
        vel = np.empty_like(self._vel)
        vel[:, :2] = v
        vel[:, 2] = w
        self._vel = vel
        self._pose += self._vel * dt
        self._pose[:, 2] = wrap(self._pose[:, 2])


class DifferentialDriveRobots(Robots):
    """Unicycles tracking the velocity of a point ``lookahead`` metres ahead of the axle.

    Parameters
    ----------
    pose : array_like, shape (n, 3)
        Initial poses of the controlled (look-ahead) points; the axle sits behind them.
    limits : VelocityLimits
        ``v_max``/``a_max`` bound the forward speed and acceleration, ``w_max``/``alpha_max``
        the turn rate.
    lookahead : float
        Distance L (m) of the controlled point ahead of the axle, > 0.
    """

    def __init__(
        self, pose: ArrayLike, limits: VelocityLimits | None = None, lookahead: float = 0.2
    ) -> None:
        if not (np.isfinite(lookahead) and lookahead > 0):
            raise SpecificationError(f"lookahead must be > 0 m, got {lookahead}")
        self.limits = limits or VelocityLimits()
        self.lookahead = float(lookahead)
        self.reset(pose)

    def reset(self, pose: ArrayLike) -> None:
        P = _check_poses(pose)
        th = wrap(P[:, 2])
        self._axle = np.column_stack(
            [P[:, 0] - self.lookahead * np.cos(th), P[:, 1] - self.lookahead * np.sin(th), th]
        )
        self._vw = np.zeros((P.shape[0], 2))

    @property
    def controls_heading(self) -> bool:
        return False

    @property
    def pose(self) -> FloatArray:
        th = self._axle[:, 2]
        L = self.lookahead
        return np.column_stack(
            [self._axle[:, 0] + L * np.cos(th), self._axle[:, 1] + L * np.sin(th), th]
        )

    @property
    def velocity(self) -> FloatArray:
        th = self._axle[:, 2]
        v, w = self._vw[:, 0], self._vw[:, 1]
        L = self.lookahead
        return np.column_stack(
            [v * np.cos(th) - L * w * np.sin(th), v * np.sin(th) + L * w * np.cos(th), w]
        )

    def step(self, cmd: ArrayLike, dt: float) -> None:
        lim = self.limits
        u = np.asarray(cmd, dtype=np.float64).reshape(-1, 3)
        th = self._axle[:, 2]
        c, s = np.cos(th), np.sin(th)
        target = np.empty((u.shape[0], 2))
        target[:, 0] = c * u[:, 0] + s * u[:, 1]
        target[:, 1] = (-s * u[:, 0] + c * u[:, 1]) / self.lookahead
        target = _first_order(self._vw, target, dt, lim.tau)
        dv = _clip(target[:, 0] - self._vw[:, 0], lim.a_max * dt)
        dw = _clip(target[:, 1] - self._vw[:, 1], lim.alpha_max * dt)
        v = _clip(self._vw[:, 0] + dv, lim.v_max)
        w = _clip(self._vw[:, 1] + dw, lim.w_max)
        vw = np.empty_like(self._vw)
        vw[:, 0] = v
        vw[:, 1] = w
        self._vw = vw
        # exact unicycle integration over the step
        dth = w * dt
        small = np.abs(dth) < 1e-9
        k = np.where(small, dt, np.sin(dth) / np.where(small, 1.0, w))
        k2 = np.where(small, 0.0, (1 - np.cos(dth)) / np.where(small, 1.0, w))
        self._axle[:, 0] += v * (k * c - k2 * s)
        self._axle[:, 1] += v * (k * s + k2 * c)
        self._axle[:, 2] = wrap(th + dth)


def make_robots(
    model: RobotModel, pose: ArrayLike, limits: VelocityLimits | None = None,
    lookahead: float = 0.2,
) -> Robots:
    """Build robots of a named model.

    Parameters
    ----------
    model : {"holonomic", "diffdrive"}
        The robot model.
    pose : array_like, shape (n, 3)
        Initial poses of the controlled points.
    limits : VelocityLimits, optional
        Speed and acceleration limits (defaults when None).
    lookahead : float, default 0.2
        Look-ahead distance of differential-drive robots (m).

    Returns
    -------
    Robots
        The robots.

    Raises
    ------
    SpecificationError
        If ``model`` is not one of :data:`MODELS` (or the poses or limits are bad).
    """
    if check_option("robot model", model, MODELS) == "holonomic":
        return HolonomicRobots(pose, limits)
    return DifferentialDriveRobots(pose, limits, lookahead)
