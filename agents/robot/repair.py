"""Repair and rejoin of a lead-follower fleet, as pure state machines (no I/O, no clock).

- :class:`Membership`: one process's view of which robots are alive, which came back but are
  not in their place yet, and the leader tree that follows (the shared rule
  :func:`cluster.formation.effective_tree`, cached until the members or the shape change).
- :class:`Rejoin`: a restarted or resumed robot's way back: it is placed in its slot next to the
  robot it follows, must hold that place within a tolerance for a while, and only then counts
  as a member again (its followers ignore it meanwhile).

The robot agent feeds both from liveliness, states and its own pose; the tests drive them
directly (tests/test_repair.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Literal

from cluster.formation import RepairedTree, effective_tree
from cluster.leadfollower import LeadFollower

__all__ = ["REJOIN_HOLD", "REJOIN_TOLERANCE", "Membership", "Rejoin", "RejoinPhase"]

#: A rejoining robot is back in its place when within this distance (m) ...
REJOIN_TOLERANCE = 0.05
#: ... for this long (s).
REJOIN_HOLD = 1.0

#: Where a rejoining robot is: to be placed, holding its place, or a member again.
RejoinPhase = Literal["placing", "holding", "joined"]


class Membership:
    """Who is in the leader tree, as seen by robot index ``me``.

    Parameters
    ----------
    definition : LeadFollower
    me : int
        Index of the robot keeping this view (always counted as a member).
    """

    def __init__(self, definition: LeadFollower, me: int) -> None:
        self.definition = definition
        self.me = me
        self.alive: set[int] = set(range(definition.n))
        #: back (their token is alive again) but not yet holding their place
        self.pending: set[int] = set()
        #: back, and no state heard from them since: whether they are rejoining (pending
        #: rightly) or were only out of this robot's sight (a partition) is not known yet
        self.unheard: set[int] = set()
        self._changes = 0  # bumped on every change of the members: the tree cache's key
        self._cache: tuple[int, int, RepairedTree] | None = None

    @property
    def members(self) -> frozenset[int]:
        """Robot indices the tree is built from: alive, not pending, and ``me``."""
        return frozenset((self.alive - self.pending) | {self.me})

    def lost(self, j: int) -> None:
        """Robot ``j``'s token went away."""
        if j != self.me and j in self.alive and j not in self.pending:
            self._changes += 1  # it was a member (``me`` always is)
        self.alive.discard(j)
        self.pending.discard(j)
        self.unheard.discard(j)

    def appeared(self, j: int) -> None:
        """Robot ``j``'s token is alive (again): a robot that was lost must first rejoin.

        A token seen for a robot already counted alive changes nothing (a fleet starting up
        announces every token to every robot: the tree must not be rebuilt N^2 times)."""
        if j in self.alive:
            return
        # every robot starts alive, so one that is not was lost: it is not a member again
        # until it has rejoined, and the tree does not change yet
        self.alive.add(j)
        self.pending.add(j)
        self.unheard.add(j)

    def heard(self, j: int, rejoining: bool) -> bool:
        """Robot ``j`` published a state with or without role ``rejoining``.

        Returns
        -------
        bool
            Whether the members changed.
        """
        if j not in self.alive or j == self.me:
            return False
        self.unheard.discard(j)
        if rejoining and j not in self.pending:
            self.pending.add(j)
        elif not rejoining and j in self.pending:
            self.pending.discard(j)
        else:
            return False
        self._changes += 1
        return True

    def tree(self, shape: Mapping[str, float], version: int) -> RepairedTree:
        """The effective tree for the members and the shape of version ``version`` (built
        again only when either changed: a control step does not rebuild any key)."""
        c = self._cache
        if c is None or c[0] != self._changes or c[1] != version:
            c = (self._changes, version, effective_tree(self.definition, shape, self.members))
            self._cache = c
        return c[2]


class Rejoin:
    """The rejoin of one robot.

    Parameters
    ----------
    active : bool
        Whether the robot starts rejoining (a restarted process); else it is a member.
    tolerance, hold : float
        Distance (m) within which it must stay of its slot, and for how long (s).
    """

    def __init__(self, active: bool, tolerance: float = REJOIN_TOLERANCE,
                 hold: float = REJOIN_HOLD) -> None:
        self.phase: RejoinPhase = "placing" if active else "joined"
        self.tolerance = tolerance
        self.hold = hold
        self.since: float | None = None
        self.error = math.nan

    @property
    def rejoining(self) -> bool:
        """Whether the robot is not a member yet."""
        return self.phase != "joined"

    def resumed(self) -> None:
        """The process was hung and runs again: it must earn its place again, from where it
        is (a robot that was still to be placed still is)."""
        if self.phase != "placing":
            self.phase = "holding"
        self.since = None

    def update(self, now: float, pose: tuple[float, float],
               slot: tuple[float, float] | None) -> Literal["place", "joined"] | None:
        """Advance with the robot's position and its slot (None while the slot is unknown).

        Returns
        -------
        "place", "joined" or None
            ``"place"``: put the robot at ``slot`` now (only once, for a fresh process whose
            last pose is unknown); ``"joined"``: it held its place long enough and is a member
            again; None: nothing to do.
        """
        if self.phase == "joined" or slot is None:
            return None
        if self.phase == "placing":
            self.phase, self.since = "holding", None
            self.error = 0.0
            return "place"
        self.error = math.hypot(pose[0] - slot[0], pose[1] - slot[1])
        if self.error > self.tolerance:
            self.since = None
        elif self.since is None:
            self.since = now
        elif now - self.since >= self.hold:
            self.phase = "joined"
            return "joined"
        return None
