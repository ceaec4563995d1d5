"""Cluster-space control laws, for a whole cluster or for one robot's block, with the same code.

The controller of docs/conventions.md: ``cdot_cmd = cdot_des + Kp wrap(c_des - c)
(+ Ki integral)``, mapped to robot space through the inverse Jacobian. A centralized process maps
the whole cluster through the dense ``J^-1(c)``; a lead-follower robot maps its own block through
its local inverse block (its leader's velocity plus ``C dc_i``); a potential-field robot takes its
part of the potential's gradient. Velocity limits scale a command as a whole, so the formation
keeps its shape instead of being distorted by per-robot clipping (a distributed block can only
scale its own command; see :func:`scale_to_limits`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.angles import wrap
from cluster.base import ClusterDefinition
from cluster.exceptions import SpecificationError
from cluster.lfkin import lf_local_inverse_apply
from cluster.potential import PotentialField

__all__ = [
    "ClusterController",
    "Gains",
    "VelocityLimits",
    "centralized_command",
    "follower_blocks",
    "follower_command",
    "scale_to_limits",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Gains:
    """Gains of the cluster-space controller.

    Attributes
    ----------
    kp : float
        Proportional gain (1/s) on every cluster variable.
    ki : float
        Integral gain (1/s^2); 0 disables the integral.
    i_limit : float
        Anti-windup clamp on each integral state (units of the variable times s).
    """

    kp: float = 1.0
    ki: float = 0.0
    i_limit: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v < 0:
                raise SpecificationError(f"gains.{f.name} must be a finite number >= 0, got {v!r}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, object], where: str = "gains") -> Gains:
        """Build from a mapping, refusing unknown keys (named in the error)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise SpecificationError(f"{where}: unknown key(s) {unknown}; expected {sorted(known)}")
        return cls(**values)  # type: ignore[arg-type]


@dataclass(frozen=True)
class VelocityLimits:
    """Speed and acceleration limits of one robot.

    Attributes
    ----------
    v_max : float
        Linear speed limit (m/s).
    w_max : float
        Turn-rate limit (rad/s).
    a_max : float
        Linear acceleration limit (m/s^2).
    alpha_max : float
        Angular acceleration limit (rad/s^2).
    tau : float
        Time constant of the first-order velocity response (s); 0 for an instant response.
    """

    v_max: float = 1.0
    w_max: float = 2.0
    a_max: float = 2.0
    alpha_max: float = 8.0
    tau: float = 0.05

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
                raise SpecificationError(f"limits.{f.name} must be a finite number, got {v!r}")
            if v < 0 or (v == 0 and f.name != "tau"):
                raise SpecificationError(f"limits.{f.name} must be > 0, got {v!r}")

    @classmethod
    def from_mapping(cls, values: Mapping[str, object], where: str = "limits") -> VelocityLimits:
        """Build from a mapping, refusing unknown keys (named in the error)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise SpecificationError(f"{where}: unknown key(s) {unknown}; expected {sorted(known)}")
        return cls(**values)  # type: ignore[arg-type]


def scale_to_limits(
    rdot: ArrayLike, limits: VelocityLimits, *, turn: bool = True
) -> tuple[FloatArray, float]:
    """Scale a block of robot velocity commands uniformly so every robot is within limits.

    Parameters
    ----------
    rdot : array_like, shape (k, 3)
        World-frame commands (vx, vy, w) of the robots in the block.
    limits : VelocityLimits
    turn : bool
        Whether the turn-rate commands count. Pass False for robots that do not track heading
        commands (differential drive): their ignored heading command must not slow down the
        formation's translation.

    Returns
    -------
    scaled : ndarray, shape (k, 3)
    factor : float
        The common factor in (0, 1] that was applied.
    """
    v = np.asarray(rdot, dtype=np.float64).reshape(-1, 3)
    speed = float(np.sqrt(v[:, 0] ** 2 + v[:, 1] ** 2).max(initial=0.0))
    rate = float(np.abs(v[:, 2]).max(initial=0.0)) if turn else 0.0
    factor = min(1.0, limits.v_max / speed if speed > 0 else 1.0,
                 limits.w_max / rate if rate > 0 else 1.0)
    return v * factor, factor


@dataclass
class ClusterController:
    """Proportional(-integral) control in cluster space with feed-forward, on any vector size.

    The same object serves a whole cluster (all ``m`` variables) and one robot's block (its
    own rows): pass the matching ``angular`` mask.

    Parameters
    ----------
    angular : ndarray of bool, shape (m,)
        Which variables are angles (errors wrapped to (-pi, pi]).
    gains : Gains
    """

    angular: NDArray[np.bool_]
    gains: Gains = field(default_factory=Gains)
    integral: FloatArray = field(init=False)
    #: Variables whose integral the next :meth:`rate` holds (does not integrate): the law
    #: sets it after a command it had to scale down (velocity limits, or the slowing near a
    #: singularity), so the integral does not wind up while the robot cannot follow
    #: (conditional integration).
    hold: NDArray[np.bool_] = field(init=False)

    def __post_init__(self) -> None:
        self.angular = np.asarray(self.angular, dtype=bool)
        self._angular_idx = np.flatnonzero(self.angular)
        self.integral = np.zeros(self.angular.size)
        self.hold = np.zeros(self.angular.size, dtype=bool)

    def reset(self) -> None:
        """Clear the integral state (and the hold)."""
        self.integral[:] = 0.0
        self.hold[:] = False

    def rate(self, c: ArrayLike, c_des: ArrayLike, cdot_des: ArrayLike, dt: float) -> FloatArray:
        """Commanded cluster rates ``cdot_des + Kp e + Ki int(e)`` for one step of length dt
        (the integral of the variables in :attr:`hold` is kept as it is)."""
        e = np.asarray(c_des, dtype=np.float64) - np.asarray(c, dtype=np.float64)
        e.put(self._angular_idx, wrap(e.take(self._angular_idx)))  # faster than a bool mask
        out = np.asarray(cdot_des, dtype=np.float64) + self.gains.kp * e
        if self.gains.ki > 0:
            lim = self.gains.i_limit
            step = np.where(self.hold, 0.0, e * dt) if self.hold.any() else e * dt
            self.integral = np.clip(self.integral + step, -lim, lim)
            out = out + self.gains.ki * self.integral
        return np.asarray(out, dtype=np.float64)


def centralized_command(
    definition: ClusterDefinition,
    r: ArrayLike,
    c_des: ArrayLike,
    cdot_des: ArrayLike,
    controller: ClusterController,
    dt: float,
    limits: VelocityLimits | None = None,
    *,
    turn: bool = True,
) -> FloatArray:
    """One full-cluster step: ``rdot = J^-1(c) cdot_cmd``, scaled as a whole to the limits
    (``turn`` as in :func:`scale_to_limits`). When the limits scale it down, every variable
    of ``controller`` holds its integral at the next step (:attr:`ClusterController.hold`).

    Returns
    -------
    ndarray, shape (n, 3)
        World-frame velocity commands of every robot.
    """
    if isinstance(definition, PotentialField):
        raise SpecificationError(
            "centralized_command: potential fields use the gradient law "
            "(cluster.gradient.field_velocity)"
        )
    c = definition.kin(r)
    cdot = controller.rate(c, c_des, cdot_des, dt)
    rdot = (definition.inverse_jacobian(c) @ cdot).reshape(-1, 3)
    factor = 1.0
    if limits is not None:
        rdot, factor = scale_to_limits(rdot, limits, turn=turn)
    controller.hold[:] = factor < 1.0  # (anti-windup: see ClusterController.hold)
    return rdot


def follower_command(
    own: ArrayLike,
    leader: ArrayLike,
    leader_vel: ArrayLike,
    cdot_cmd: ArrayLike,
    body: bool = False,
    psi0: float = 0.0,
) -> FloatArray:
    """Map followers' commanded block rates to world velocities through their local blocks.

    ``rdot_i = M_i rdot_l + C_i cdot_i`` (the exact derivative of the local inverse
    kinematics), vectorized over any number of followers.

    Parameters
    ----------
    own, leader, leader_vel : array_like, shape (k, 3)
        Each follower's pose, its leader's pose and its leader's velocity (world frame).
    cdot_cmd : array_like, shape (k, 3)
        Commanded ``(d, psi, phi)`` rates of each follower.
    body : bool
        Body-frame bearings.
    psi0 : float
        The bearings' offset (rad): pi for bearings from follower to leader
        (:class:`~cluster.leadfollower.LeadFollower`'s ``psi0``).

    Returns
    -------
    ndarray, shape (k, 3)
    """
    own_a = np.atleast_2d(np.asarray(own, dtype=np.float64))
    lead_a = np.atleast_2d(np.asarray(leader, dtype=np.float64))
    cb = follower_blocks(own_a, lead_a, body, psi0)
    lv = np.atleast_2d(np.asarray(leader_vel, dtype=np.float64))
    cd = np.atleast_2d(np.asarray(cdot_cmd, dtype=np.float64))
    return lf_local_inverse_apply(cb, lead_a[:, 2], lv, cd, body, psi0)


def follower_blocks(own: FloatArray, leader: FloatArray, body: bool = False,
                    psi0: float = 0.0) -> FloatArray:
    """Cluster blocks ``(d, psi, phi)`` of followers, shape (k, 3), from their poses and their
    leaders' poses (both (k, 3)); ``psi0`` (rad) is added to every bearing."""
    dx = own[:, 0] - leader[:, 0]
    dy = own[:, 1] - leader[:, 1]
    d = np.sqrt(dx * dx + dy * dy)
    psi = np.arctan2(dy, dx) + psi0 - (leader[:, 2] if body else 0.0)
    return np.column_stack([d, wrap(psi), wrap(own[:, 2])])
