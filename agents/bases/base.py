"""What a robot agent drives: the robot-base interface (:class:`RobotBase`) and the timing
constants every base shares.

The agent's control code knows only :class:`RobotBase`: it sends a world-frame velocity
command, reads the pose and velocity with the time they are valid, and stops. The simulated
base (holonomic or differential drive, :mod:`cluster.single`) is
:class:`agents.bases.sim.SimulatedBase`; the ROS 2 robot over Zenoh is
:class:`agents.bases.ros2.Ros2Base`; :func:`agents.robot.hardware.make_base` builds the one a
scenario names.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

from cluster.single import Vec3

if TYPE_CHECKING:
    from transport.bridge import Node

__all__ = ["BASE_WATCHDOG", "HANG_GAP", "PLANT_STEP", "Reading", "RobotBase"]

#: Plant integration step (s); a control period is split into steps no longer than this.
PLANT_STEP = 0.01
#: A gap this long (s) between two control steps means the process was hung (SIGSTOP).
HANG_GAP = 1.0
#: After a hang the base keeps its last command this long (s), then brakes to rest.
BASE_WATCHDOG = 0.5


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


