"""The roster of a fleet's robots: each one's newest state and whether it is alive.

Every receiver of states keeps one (the robot agent, the centralized controller, the
supervisor through its :class:`agents.views.watch.FleetWatch`), so that all of them take and
drop the same states: :meth:`Roster.offer` applies the ordering rule of
:mod:`agents.core.ordering` to each state as it arrives (before anything could drop a newer
one for it), and it marks whose liveliness token is present. A roster does no locking: its
owner serializes the calls (the node's lock).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Literal, NamedTuple

from agents.core.ordering import newer, too_far_ahead
from transport.messages import State

__all__ = ["Heard", "Roster", "Verdict"]

#: What :meth:`Roster.offer` did with a state: ``newer`` (kept), ``stale`` (not newer than
#: the one kept), ``future`` (sent too far ahead of its arrival) or ``unknown`` (not a robot
#: of the roster).
Verdict = Literal["newer", "stale", "future", "unknown"]


class Heard(NamedTuple):
    """A robot's newest state and the local time (s since the epoch) it was taken."""

    state: State
    received: float


class Roster:
    """The newest state and the liveness of each robot of a fleet, by robot index.

    Parameters
    ----------
    ids : sequence of int
        The robots' ids, in the scenario's order: robot index ``j`` has id ``ids[j]``.

    Attributes
    ----------
    ids : tuple of int
        As given.
    """

    __slots__ = ("_alive", "_heard", "_index", "ids")

    def __init__(self, ids: Sequence[int]) -> None:
        self.ids = tuple(int(i) for i in ids)
        self._index = {rid: j for j, rid in enumerate(self.ids)}
        self._heard: dict[int, Heard] = {}
        self._alive: dict[int, bool] = {}

    def index(self, rid: int | None) -> int | None:
        """Index of robot id ``rid``, or None if it is not in the roster."""
        return None if rid is None else self._index.get(rid)

    # ------------------------------------------------------------------------- states
    def offer(self, msg: State, received: float) -> Verdict:
        """Keep ``msg`` if it is its robot's newest state under the ordering rule.

        Parameters
        ----------
        msg : State
            A decoded state (its ``id`` names the robot).
        received : float
            Local time (s since the epoch) it arrived, or became usable.

        Returns
        -------
        Verdict
            ``newer`` when it is kept; otherwise why it was dropped.
        """
        j = self._index.get(msg.id)
        if j is None:
            return "unknown"
        if too_far_ahead(msg.t, received):
            return "future"
        old = self._heard.get(j)
        if old is not None and not newer(msg.t, received, old.state.t, old.received):
            return "stale"
        self._heard[j] = Heard(msg, received)
        return "newer"

    def get(self, j: int | None) -> Heard | None:
        """Robot ``j``'s newest state and its receive time, or None."""
        return None if j is None else self._heard.get(j)

    def __getitem__(self, j: int) -> Heard:
        return self._heard[j]

    def state(self, j: int) -> State | None:
        """Robot ``j``'s newest state, or None."""
        h = self._heard.get(j)
        return None if h is None else h.state

    def fresh(self, j: int, now: float, max_age: float) -> State | None:
        """Robot ``j``'s newest state if it was taken at most ``max_age`` s before ``now``."""
        h = self._heard.get(j)
        return h.state if h is not None and now - h.received <= max_age else None

    def missing(self, now: float, max_age: float) -> list[int]:
        """Indices of the robots with no state taken within ``max_age`` s before ``now``."""
        return [j for j in range(len(self.ids)) if self.fresh(j, now, max_age) is None]

    def forget(self, j: int) -> None:
        """Drop robot ``j``'s state (the next one it sends is taken whatever its time)."""
        self._heard.pop(j, None)

    def heard(self) -> Iterator[tuple[int, Heard]]:
        """The robots with a state, as (index, newest), in index order."""
        return iter(sorted(self._heard.items()))

    def __contains__(self, j: object) -> bool:
        return j in self._heard

    def __len__(self) -> int:
        return len(self._heard)

    # ------------------------------------------------------------------------- liveness
    def set_alive(self, j: int, alive: bool) -> None:
        """Robot ``j``'s liveliness token appeared (``alive``) or went away.

        Its state is kept (a view still shows where a lost robot was): a receiver that must
        not use it any more calls :meth:`forget`.
        """
        self._alive[j] = alive

    def alive_of(self, j: int) -> bool | None:
        """Whether robot ``j``'s token is present; None if it was never seen."""
        return self._alive.get(j)

    @property
    def alive(self) -> frozenset[int]:
        """Indices of the robots whose token is present."""
        return frozenset(j for j, a in self._alive.items() if a)
