"""A robot agent's simulated base: its plant integrated to the present, and what a real
base's command watchdog does when the process driving it hangs.

Between two control steps the base tracks the last command. After a gap longer than
:data:`HANG_GAP` (the process was stopped), it kept that command for :data:`BASE_WATCHDOG` s
and then braked to rest under its acceleration limits, as a ``cmd_vel`` watchdog would.
"""

from __future__ import annotations

from cluster.single import Plant, Vec3, advance

__all__ = ["BASE_WATCHDOG", "HANG_GAP", "PLANT_STEP", "SimulatedBase"]

#: Plant integration step (s); a control period is split into steps no longer than this.
PLANT_STEP = 0.01
#: A gap this long (s) between two control steps means the process was hung (SIGSTOP).
HANG_GAP = 1.0
#: After a hang the base keeps its last command this long (s), then brakes to rest.
BASE_WATCHDOG = 0.5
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
