"""The trajectory a fleet runs: the scenario's, then each newer revision it is sent.

Every process keeps one :class:`TrajectoryState`, the way :class:`agents.core.shaping.ShapeState`
keeps the shape. A ``Trajectory`` message is taken only when its revision is newer and its
spec builds a trajectory; the first one fixes the run's start time ``t0``. Before that the
reference holds the trajectory's start pose, at rest.
"""

from __future__ import annotations

from typing import Any

from cluster.single import Vec3
from cluster.trajectory import Trajectory, trajectory_from_spec
from transport.messages import TrajectoryMsg

__all__ = ["TrajectoryState"]


class TrajectoryState:
    """The trajectory in force and its revision.

    Parameters
    ----------
    initial : Trajectory
        The scenario's trajectory, in force (not started) until a message arrives.

    Attributes
    ----------
    trajectory : Trajectory
    t0 : float or None
        Wall-clock start time (s since the epoch); None until the first trajectory message.
    rev : int
        Revision in force (0: the scenario's, never sent).
    spec : dict
        The trajectory's spec (what a ``Trajectory`` message carries).
    """

    def __init__(self, initial: Trajectory) -> None:
        self.trajectory = initial
        self.spec: dict[str, Any] = initial.to_spec()
        self.t0: float | None = None
        self.rev = 0

    @property
    def started(self) -> bool:
        """Whether a start time is known."""
        return self.t0 is not None

    def running(self, now: float) -> bool:
        """Whether the trajectory has begun at wall-clock time ``now`` (s)."""
        return self.t0 is not None and now >= self.t0

    def apply(self, msg: TrajectoryMsg, where: str = "trajectory") -> bool:
        """Take a newer revision; False if ``msg`` is not newer.

        Raises
        ------
        SpecificationError
            If its spec does not build a trajectory (the one in force stays).
        """
        if msg.rev <= self.rev:
            return False
        self.set(trajectory_from_spec(msg.spec, where), msg.t0, msg.rev)
        return True

    def set(self, trajectory: Trajectory, t0: float, rev: int) -> None:
        """Put ``trajectory`` in force from ``t0`` as revision ``rev`` (no checks)."""
        self.trajectory, self.spec = trajectory, trajectory.to_spec()
        self.t0, self.rev = float(t0), int(rev)

    def message(self) -> TrajectoryMsg | None:
        """The message announcing the trajectory in force (None before it started)."""
        if self.t0 is None:
            return None
        return TrajectoryMsg(rev=self.rev, t0=self.t0, spec=self.spec)

    def sample(self, now: float) -> tuple[Vec3, Vec3]:
        """Reference pose and its rate at wall-clock time ``now``, as float triples."""
        return self.trajectory.sample_floats(-1.0 if self.t0 is None else now - self.t0)
