"""What a role may read of its robot and ask it to do: the :class:`RoleHost` interface.

A role (:mod:`agents.robot.roles`, :mod:`agents.robot.potential`) computes a robot's command
from what its host gives it; it never subscribes, publishes or counts. The robot agent
(:class:`agents.robot.agent.RobotAgent`) is the host of a running robot; a test can be one.
"""

from __future__ import annotations

from typing import Protocol

from agents.core.shaping import ShapeState
from agents.core.tracking import TrajectoryState
from agents.robot.repair import Membership
from agents.scenario.spec import Scenario
from transport.messages import State

__all__ = ["RoleHost"]


class RoleHost(Protocol):
    """The robot a role runs on, as the role may see it.

    Robot indices are the scenario's (``sc.ids[j]`` is robot ``j``'s id).
    """

    @property
    def sc(self) -> Scenario:
        """The fleet's scenario."""
        ...

    @property
    def index(self) -> int:
        """This robot's index in the scenario."""
        ...

    @property
    def turns(self) -> bool:
        """Whether the robot's base controls its heading."""
        ...

    @property
    def dependencies(self) -> frozenset[int]:
        """Indices of the robots whose states this robot's designed block needs."""
        ...

    @property
    def track(self) -> TrajectoryState:
        """The trajectory the fleet runs."""
        ...

    @property
    def shape(self) -> ShapeState:
        """The desired shape now."""
        ...

    @property
    def membership(self) -> Membership | None:
        """The robot's view of the leader tree (None: not a lead-follower fleet)."""
        ...

    @property
    def current_leader(self) -> int | None:
        """Index of the robot this one follows now (None: none)."""
        ...

    @property
    def supervisor_seen(self) -> bool:
        """Whether the supervisor's liveliness token is seen."""
        ...

    @property
    def halted(self) -> str | None:
        """Why the robot is braked to rest, if it is."""
        ...

    def fresh(self, j: int, now: float) -> State | None:
        """Robot ``j``'s newest state if it is usable and not stale at ``now`` (s)."""
        ...

    def leader_state(self, now: float) -> State | None:
        """The current leader's fresh state at ``now`` (s), or None."""
        ...

    def heard_since(self, j: int) -> float | None:
        """When (s since the epoch) robot ``j``'s newest state was taken (None: none kept)."""
        ...

    def quorum(self) -> bool:
        """Whether the robot sees the supervisor or a strict majority of the fleet."""
        ...

    def halt(self, reason: str, detail: dict[str, object]) -> None:
        """Brake to rest because of ``reason``, and say so once."""
        ...

    def unhalt(self) -> None:
        """The robot has fresh information again."""
        ...

    def event(self, what: str, detail: dict[str, object]) -> None:
        """Publish an event of this robot."""
        ...
