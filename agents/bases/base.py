"""What a robot agent drives: the robot-base interface (:class:`RobotBase`), and the simulated
base, its plant integrated to the present with what a real base's command watchdog does when
the process driving it hangs.

The agent's control code knows only :class:`RobotBase`: it sends a world-frame velocity
command, reads the pose and velocity with the time they are valid, and stops. The simulated
base (holonomic or differential drive, :mod:`cluster.single`) is here; the ROS 2 robot over
Zenoh is :class:`agents.bases.ros2.Ros2Base`; :func:`make_base` builds the one a scenario names.

Between two control steps the base tracks the last command. After a gap longer than
:data:`HANG_GAP` (the process was stopped), it kept that command for :data:`BASE_WATCHDOG` s
and then braked to rest under its acceleration limits, as a ``cmd_vel`` watchdog would.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

from cluster.single import Plant, Vec3, advance, make_plant

if TYPE_CHECKING:
    from agents.scenario.spec import Scenario
    from transport.bridge import Node

__all__ = ["BASE_WATCHDOG", "HANG_GAP", "PLANT_STEP", "Reading", "RobotBase", "SimulatedBase",
           "make_base"]

#: Plant integration step (s); a control period is split into steps no longer than this.
PLANT_STEP = 0.01
#: A gap this long (s) between two control steps means the process was hung (SIGSTOP).
HANG_GAP = 1.0
#: After a hang the base keeps its last command this long (s), then brakes to rest.
BASE_WATCHDOG = 0.5
#: Longest braking integrated after a hang (s): a base at rest stays at rest.
_BRAKE_MAX = 3.0
_ZERO: Vec3 = (0.0, 0.0, 0.0)


class Reading(NamedTuple):
    """A base's pose and velocity and when they are valid.

    Attributes
    ----------
    pose : (x, y, th)
        World frame (m, rad): the look-ahead point of a differential-drive robot.
    vel : (vx, vy, w)
        World frame (m/s, rad/s).
    t : float
        Time (s since the epoch) they are valid at.
    fresh : bool
        False when the base has no recent measurement (its robot is lost or not heard yet).
    """

    pose: Vec3
    vel: Vec3
    t: float
    fresh: bool = True


#: An event sink: ``event(what, detail)`` (the agent's :meth:`FleetService.event`).
EventSink = Callable[[str, dict[str, Any]], None]
#: A stop-aware sleep: ``await sleep(s)`` is True once the process is stopping.
Sleeper = Callable[[float], Coroutine[Any, Any, bool]]


class RobotBase(Protocol):
    """What an agent needs from its robot."""

    @property
    def controls_heading(self) -> bool:
        """Whether heading commands are obeyed (False: a diff-drive look-ahead point)."""
        ...

    def attach(self, node: Node, event: EventSink) -> None:
        """Start talking to the robot (the agent's node is open)."""
        ...

    def advance(self, dt: float) -> bool:
        """Bring the base up to now, ``dt`` s after the last call; True if the agent's
        process was hung meanwhile."""
        ...

    def read(self, now: float) -> Reading:
        """The pose and velocity at (or just before) ``now``."""
        ...

    def command(self, u: Vec3) -> None:
        """Track world-frame velocity ``u`` (vx, vy, w) from now on."""
        ...

    def stop(self) -> None:
        """Bring the robot to rest (a zero command, sent at once)."""
        ...

    def place(self, pose: Vec3) -> bool:
        """Put the robot at ``pose`` at once, if the base can (only a simulated one can)."""
        ...

    def tasks(self, sleep: Sleeper) -> list[tuple[str, Coroutine[Any, Any, None]]]:
        """Long-running tasks of the base (run by the agent until it stops)."""
        ...

    def stats(self) -> dict[str, object]:
        """Counters for the agent's ``stats`` events."""
        ...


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


def make_base(sc: Scenario, index: int) -> RobotBase:
    """The base the scenario gives the robot at definition index ``index``."""
    spec = sc.base_of(index)
    pose = tuple(float(v) for v in sc.initial[index])
    initial: Vec3 = (pose[0], pose[1], pose[2])
    if spec.is_ros2:
        from agents.bases.ros2 import Ros2Base

        return Ros2Base(spec, sc.model, initial, sc.lookahead, sc.ids[index])
    return SimulatedBase(make_plant(sc.model, initial, sc.limits, sc.lookahead))
