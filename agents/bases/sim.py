"""The simulated robot base: a plant integrated to the present, with the command watchdog a
real base has when the process driving it hangs.

Between two control steps the base tracks the last command. After a gap longer than
:data:`~agents.bases.base.HANG_GAP` (the process was stopped), it kept that command for
:data:`~agents.bases.base.BASE_WATCHDOG` s and then braked to rest under its acceleration
limits, as a ``cmd_vel`` watchdog would.
"""

from __future__ import annotations

from collections.abc import Coroutine
from typing import TYPE_CHECKING, Any

from agents.bases.base import BASE_WATCHDOG, HANG_GAP, PLANT_STEP, EventSink, Reading, Sleeper
from cluster.single import Plant, Vec3, advance

if TYPE_CHECKING:
    from transport.bridge import Node

__all__ = ["SimulatedBase"]


#: Longest braking integrated after a hang (s): a base at rest stays at rest.
_BRAKE_MAX = 3.0


_ZERO: Vec3 = (0.0, 0.0, 0.0)


class SimulatedBase:
    """A plant driven by velocity commands, with a hang watchdog.

    Parameters
    ----------
    plant : Plant
        The single-robot plant (:func:`cluster.single.make_plant`).
    """

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.u: Vec3 = _ZERO

    @property
    def controls_heading(self) -> bool:
        return self.plant.controls_heading

    def attach(self, node: Node, event: EventSink) -> None:
        """Nothing to reach: the plant is in the process."""

    def advance(self, dt: float) -> bool:
        return self.run_for(dt)

    def read(self, now: float) -> Reading:
        return Reading(self.plant.pose, self.plant.velocity, now)

    def stop(self) -> None:
        self.u = _ZERO

    def place(self, pose: Vec3) -> bool:
        self.plant.reset(pose)
        return True

    def tasks(self, sleep: Sleeper) -> list[tuple[str, Coroutine[Any, Any, None]]]:
        return []

    def stats(self) -> dict[str, object]:
        return {}

    def run_for(self, dt: float) -> bool:
        """Integrate ``dt`` s under the current command; True if that was a hang (the base
        then braked and its command is zero)."""
        hung = dt > HANG_GAP
        advance(self.plant, self.u, min(dt, BASE_WATCHDOG) if hung else dt, PLANT_STEP)
        if hung:
            advance(self.plant, _ZERO, min(dt - BASE_WATCHDOG, _BRAKE_MAX), PLANT_STEP)
            self.u = _ZERO
        return hung

    def command(self, u: Vec3) -> None:
        """Track ``u`` from now on (a non-finite command stops the base)."""
        self.u = u if all(v == v and abs(v) != float("inf") for v in u) else _ZERO
