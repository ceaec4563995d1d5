"""The desired shape of a running fleet: the scenario's schedule plus injected changes.

Every process keeps one :class:`ShapeState`. It starts from the scenario's shape schedule,
whose times count from the trajectory's start, and applies ``Shape`` messages in revision
order: each change ramps from the values in force at the message's send time to the new ones
over ``ramp`` seconds. Since every process applies the same messages the same way, they agree
on the shape at any time. A change the definition cannot reach, or one whose configuration is
near-singular (:func:`cluster.conditioning.check_shape_condition`), is refused
(SpecificationError) and the last good shape stays.

:meth:`ShapeState.current` is what a control step calls: between ramps the shape is constant,
and it hands back the same values, with the same version number, without recomputing them.
"""

from __future__ import annotations

import math

import numpy as np

from cluster.base import ClusterDefinition
from cluster.conditioning import check_shape_condition
from cluster.exceptions import SpecificationError
from cluster.trajectory import ShapeRamp, ShapeSchedule
from transport.messages import Shape

__all__ = ["ShapeState"]

#: Samples along a ramp checked for reachability before it is accepted.
RAMP_CHECKS = 21


class ShapeState:
    """Shape of a fleet over wall-clock time.

    Parameters
    ----------
    definition : ClusterDefinition
        Validates every shape (``check_shape``).
    schedule : ShapeSchedule
        The scenario's shape, with ramp times relative to the trajectory start.
    """

    def __init__(self, definition: ClusterDefinition, schedule: ShapeSchedule) -> None:
        self.definition = definition
        self.schedule = schedule
        self.origin: float | None = None
        self.rev = 0
        self.version = 0
        self._last: dict[str, float] | None = None
        # (lo, hi, values, rates): schedule times (lo, hi) over which no ramp is in progress
        self._steady: tuple[float, float, dict[str, float], dict[str, float]] | None = None

    def anchor(self, t0: float) -> None:
        """Fix wall-clock time ``t0`` (s since the epoch) as the schedule's time zero."""
        if self.origin is None:
            self.origin = float(t0)
            self._steady = None

    def current(self, now: float) -> tuple[dict[str, float], dict[str, float], int]:
        """Shape values, rates and version at wall-clock time ``now``, for a control step.

        The version changes exactly when the values do, so a caller can cache what it derives
        from them. Between ramps the same dictionaries come back without being rebuilt: treat
        them as read-only.
        """
        rel = self._rel(now)
        st = self._steady
        if st is not None and st[0] < rel < st[1]:
            return st[2], st[3], self.version
        values, rates = self.schedule.at(rel)
        if values != self._last:
            self.version += 1
            self._last = values
        self._steady = self._window(rel, values, rates)
        return values, rates, self.version

    def _window(self, rel: float, values: dict[str, float],
                rates: dict[str, float]) -> tuple[float, float, dict[str, float],
                                                  dict[str, float]] | None:
        """The open interval around ``rel`` in which no ramp is in progress (its ends are
        ramp edges, which are recomputed), or None inside a ramp (edges included)."""
        lo, hi = -math.inf, math.inf
        for ramp in self.schedule.ramps:
            a, b = ramp.start, ramp.start + ramp.duration
            if ramp.duration > 0 and a <= rel <= b:  # in progress (or at an edge)
                return None
            for edge in (a, b):
                if edge <= rel:
                    lo = max(lo, edge)
                else:
                    hi = min(hi, edge)
        return (lo, hi, values, rates)

    def _rel(self, now: float) -> float:
        return 0.0 if self.origin is None else now - self.origin

    def values(self, now: float) -> dict[str, float]:
        """Shape values in force at wall-clock time ``now``."""
        return self.schedule.at(self._rel(now))[0]

    def rates(self, now: float) -> dict[str, float]:
        """Shape rates (per second) at wall-clock time ``now``."""
        return self.schedule.at(self._rel(now))[1]

    def check(self, msg: Shape) -> ShapeSchedule:
        """The schedule ``msg`` would give, or SpecificationError naming what is unreachable."""
        if not (np.isfinite(msg.ramp) and msg.ramp >= 0):
            raise SpecificationError(f"shape rev {msg.rev}: ramp must be >= 0 s, got {msg.ramp}")
        current = self.values(msg.t)
        unknown = sorted(set(msg.values) - set(current))
        if unknown:
            raise SpecificationError(
                f"shape rev {msg.rev}: unknown shape variable(s) {unknown}; this fleet has "
                f"{sorted(current)}"
            )
        start = self._rel(msg.t)
        ramps = tuple(ShapeRamp(k, current[k], float(v), start, msg.ramp)
                      for k, v in msg.values.items())
        schedule = ShapeSchedule(dict(current), ramps)
        for u in np.linspace(0.0, 1.0, RAMP_CHECKS if msg.ramp > 0 else 2):
            values = schedule.at(start + u * msg.ramp + (u == 1.0))[0]
            self.definition.check_shape(values)
            check_shape_condition(self.definition, values, f"shape rev {msg.rev}")
        return schedule

    def apply(self, msg: Shape) -> bool:
        """Apply a newer shape message; False if it is not newer. Raises if unreachable."""
        if msg.rev <= self.rev:
            return False
        self.schedule = self.check(msg)
        self.rev = msg.rev
        self._steady = None
        return True
