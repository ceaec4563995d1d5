"""The supervisor's clock probes: :class:`ProbeBook`, which pongs count.

The supervisor sends a ``ping`` (its send time ``t1``) on the fleet's ``clock`` key every
2 s; every process answers with a ``pong`` on its own events key. A pong counts only when

- its ``t1`` is that of a ping the supervisor sent (not any number a sender makes up),
- that ping is still outstanding (sent less than :data:`PROBE_TIMEOUT` s ago, and among the
  last :data:`OUTSTANDING` pings), and
- it is the first answer of its sender (the events key it came on) to that ping.

So a flood of answers costs a set lookup each and cannot crowd out the real one: each sender
gets at most one probe per ping, and only its own key can give it one.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable

__all__ = ["OUTSTANDING", "PROBE_TIMEOUT", "ProbeBook"]

#: Seconds after its ping a pong may still answer it (pings go every 2 s; an answer later
#: than this would have queued so long that its round trip says nothing of the clocks).
PROBE_TIMEOUT = 1.5
#: How many recent pings may be outstanding at once.
OUTSTANDING = 4


class ProbeBook:
    """The outstanding pings and who answered each.

    Parameters
    ----------
    timeout : float
        :data:`PROBE_TIMEOUT`.

    Attributes
    ----------
    accepted, refused : int
        Pongs counted and pongs refused so far.
    """

    def __init__(self, timeout: float = PROBE_TIMEOUT) -> None:
        if not timeout > 0:
            raise ValueError(f"timeout: expected > 0 s, got {timeout!r}")
        self.timeout = timeout
        self._pings: OrderedDict[float, tuple[float, set[Hashable]]] = OrderedDict()
        self.accepted = 0
        self.refused = 0

    def sent(self, t1: float, now: float) -> None:
        """Note a ping with send time ``t1``, sent at local monotonic time ``now``."""
        self._pings[t1] = (now, set())
        while len(self._pings) > OUTSTANDING:
            self._pings.popitem(last=False)

    def answer(self, sender: Hashable, t1: object, now: float) -> str:
        """Whether a pong of ``sender`` answering the ping ``t1`` counts, at monotonic ``now``.

        Returns
        -------
        str
            ``""`` when it counts (and ``sender`` has then answered that ping), else why not:
            ``"unknown ping"``, ``"late"`` or ``"answered"``.
        """
        ping = self._pings.get(t1) if isinstance(t1, float) else None
        why = ""
        if ping is None:
            why = "unknown ping"
        elif now - ping[0] > self.timeout:
            why = "late"
        elif sender in ping[1]:
            why = "answered"
        if why:
            self.refused += 1
            return why
        assert ping is not None
        ping[1].add(sender)
        self.accepted += 1
        return ""
