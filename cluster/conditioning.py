"""How near a formation is to a singularity, and what the controllers do about it.

The kinematics raise :class:`~cluster.exceptions.SingularityError` only at (numerically) a
singularity. Before that, the condition number of the Jacobian ``J`` says how much a command
or a measurement error is amplified: at ``rho = 1e-5`` m the centroid triangle's ``cond(J)`` is
2e11 and its commands are meaningless long before anything raises. So:

- every controller watches the condition number of the rows of ``J`` it regulates
  (:func:`watched_condition`; a lead-follower follower its own block, on floats in
  :func:`follower_condition`; a centralized controller the whole ``J``);
- its command is scaled by :func:`speed_scale`: 1 up to :data:`COND_SLOW`, then smoothly (a
  smoothstep in ``log cond``) down to :data:`SPEED_FLOOR` at :data:`COND_STOP` and beyond, so a
  fleet drifting toward a singularity slows down instead of being flung by huge commands, yet
  can still correct itself away from it;
- :class:`ConditionWatch` turns the condition numbers of successive steps into the events an
  agent publishes (``near_singular`` once on the way in, ``singularity_clear`` once on the way
  out, with hysteresis);
- a shape whose configuration would be watched at a condition number above
  :data:`COND_SLOW` is refused (:func:`check_shape_condition`): it could only be held crawling.

The thresholds. ``cond(J)`` mixes metres and radians. A lead-follower block's is
``max(sqrt 2 / d, d, sqrt 2)`` for a follower ``d`` m from its leader (global bearings), so
:data:`COND_SLOW` = 1e3 starts slowing a follower 1.4 mm from its leader (or 1 km away), and
:data:`COND_STOP` = 1e5 holds it at the floor from 14 um. The paper's formations read 1 to 10
(the centroid triangle 6, the star 8, a 100-robot chain's whole ``J`` 128), so neither threshold
touches them. Potential fields are not watched: the robot-space gradient never inverts ``J``,
and with vector potentials ``J`` is constant.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from cluster.base import ClusterDefinition
from cluster.exceptions import NotInvertibleError, SingularityError, SpecificationError
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField

__all__ = [
    "CLEAR_FACTOR",
    "COND_SLOW",
    "COND_STOP",
    "SPEED_FLOOR",
    "ConditionWatch",
    "check_shape_condition",
    "follower_condition",
    "shape_condition",
    "speed_scale",
    "watched_condition",
]

#: Condition number above which commands are scaled down (and shapes refused).
COND_SLOW = 1e3
#: Condition number at and above which commands are scaled to :data:`SPEED_FLOOR`.
COND_STOP = 1e5
#: The smallest scale (a share of the command): enough to correct away from the singularity.
SPEED_FLOOR = 0.05
#: A watch that warned clears once the condition number is below ``CLEAR_FACTOR * COND_SLOW``.
CLEAR_FACTOR = 0.8

_SQRT2 = math.sqrt(2.0)


def speed_scale(cond: float, slow: float = COND_SLOW, stop: float = COND_STOP,
                floor: float = SPEED_FLOOR) -> float:
    """Share of the command kept at condition number ``cond``.

    Parameters
    ----------
    cond : float
        Condition number (>= 1; ``inf`` or NaN count as singular).
    slow, stop : float
        Where the scaling starts (1 at and below) and where it reaches ``floor``.
    floor : float
        Scale at and beyond ``stop``, in [0, 1].

    Returns
    -------
    float
        ``1 - (1 - floor) * s(x)`` with ``s`` the smoothstep ``3x^2 - 2x^3`` and ``x`` the
        position of ``log cond`` between ``log slow`` and ``log stop`` (clipped to [0, 1]):
        continuous with a continuous slope, non-increasing in ``cond``.
    """
    if not (1.0 <= slow < stop and 0.0 <= floor <= 1.0):
        raise SpecificationError(f"speed_scale: need 1 <= slow < stop and 0 <= floor <= 1, got "
                                 f"slow={slow}, stop={stop}, floor={floor}")
    if math.isnan(cond) or cond >= stop:
        return floor
    if cond <= slow:
        return 1.0
    x = (math.log(cond) - math.log(slow)) / (math.log(stop) - math.log(slow))
    return 1.0 - (1.0 - floor) * x * x * (3.0 - 2.0 * x)


def follower_condition(d: float, body: bool) -> float:
    """Condition number of a lead-follower follower's block rows of ``J`` (3 x 6: its
    ``d, psi, phi`` over its own and its leader's pose), in closed form.

    The three rows are orthogonal, with norms ``sqrt 2`` (d), ``sqrt 2 / d`` (psi; with body
    bearings ``sqrt(2 / d^2 + 1)``, the leader's heading enters) and 1 (phi).

    Parameters
    ----------
    d : float
        Distance (m) from the follower to its leader; ``inf`` at 0.
    body : bool
        Bearings in the leader's body frame.
    """
    if not d > 0:
        return math.inf
    psi = math.sqrt(2.0 / (d * d) + 1.0) if body else _SQRT2 / d
    return max(_SQRT2, psi, 1.0) / min(_SQRT2, psi, 1.0)


def watched_condition(definition: ClusterDefinition, r: ArrayLike) -> float | None:
    """The condition number a controller of ``definition`` watches at configuration ``r``.

    Lead-follower: the largest over the followers of :func:`follower_condition` (what each
    follower watches of its own block). Potential fields: None (not watched). Any other
    definition: ``cond(J(r))``, the centralized controller's.
    """
    if isinstance(definition, PotentialField):
        return None
    if isinstance(definition, LeadFollower):
        P = np.asarray(r, dtype=np.float64).reshape(definition.n, 3)
        worst = 1.0
        for i, p in enumerate(definition.parents.tolist()):
            if p >= 0:
                d = math.hypot(P[i, 0] - P[p, 0], P[i, 1] - P[p, 1])
                worst = max(worst, follower_condition(d, definition.body))
        return worst
    try:
        return definition.condition(r)
    except SingularityError as exc:
        return exc.condition


def shape_condition(definition: ClusterDefinition, shape: Mapping[str, float]) -> float | None:
    """:func:`watched_condition` at the configuration ``shape`` asks for (the reference at the
    origin, heading 0); None where it is not watched or the poses are not a function of the
    shape (distance potentials)."""
    c_des, _ = definition.desired(np.zeros(3), np.zeros(3), shape)
    try:
        r = definition.invkin(c_des)
    except NotInvertibleError:
        return None
    except SingularityError as exc:
        return exc.condition
    return watched_condition(definition, r)


def check_shape_condition(definition: ClusterDefinition, shape: Mapping[str, float],
                          where: str = "shape", limit: float = COND_SLOW) -> None:
    """Refuse a shape whose configuration is near-singular.

    Raises
    ------
    SpecificationError
        When the condition number the controllers would watch there exceeds ``limit``; the
        message names the shape's values and the condition number.
    """
    cond = shape_condition(definition, shape)
    if cond is not None and not cond <= limit:
        values = ", ".join(f"{k}={v:.6g}" for k, v in sorted(shape.items()))
        raise SpecificationError(
            f"{where}: {values} is ill-conditioned (near a singularity): cond(J) = "
            f"{cond:.3g} at the configuration it asks for, above the limit {limit:.3g}; its "
            "commands could not be reached (cluster.conditioning)")


@dataclass
class ConditionWatch:
    """Edge-triggered warnings from successive condition numbers.

    ``update`` returns ``"near_singular"`` on the step the condition number first exceeds
    ``slow``, ``"singularity_clear"`` on the step it is back below ``CLEAR_FACTOR * slow``, and
    None otherwise, so an agent publishes one event per episode, not one per step.
    """

    slow: float = COND_SLOW
    warned: bool = False

    def update(self, cond: float) -> Literal["near_singular", "singularity_clear"] | None:
        """The event to publish for this step's condition number, if any."""
        high = math.isnan(cond) or cond > self.slow
        if high and not self.warned:
            self.warned = True
            return "near_singular"
        if self.warned and not math.isnan(cond) and cond < CLEAR_FACTOR * self.slow:
            self.warned = False
            return "singularity_clear"
        return None
