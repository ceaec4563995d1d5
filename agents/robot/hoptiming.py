"""Where the age of the leader states a follower acts on comes from: the follower's side of
a run report's lag budget (:mod:`agents.runs.budget`).

A follower's step at ``now`` acts on one leader state (its provenance). That state's age,
``now`` minus its stamp, splits at two instants the follower knows:

- *transport*: from the stamp (the leader's clock) to when the state was received, or became
  usable behind an injected link delay (the follower's clock);
- *compute*: from the receive to the follower's first step after it;
- *hold*: from that step to the step acting on the state (zero when every step acts on the
  newest state; the sensing model's sample and hold and delay otherwise).

:class:`HopTiming` sums the three per leader over the steps, and the periodic ``stats`` event
carries the running sums (:meth:`HopTiming.detail`), so a report can take the mean over any
window between two stats events and correct the transport for the two clocks' offsets.
"""

from __future__ import annotations

from collections import OrderedDict

from transport.messages import Provenance

__all__ = ["KEEP", "HopTiming"]

#: Leader states remembered (their stamp, receive time and first step after it): at 20 Hz,
#: 12.8 s of states, longer than any sensing delay a follower would act on.
KEEP = 256


class HopTiming:
    """Running sums of the transport, compute and hold (s) of the leader states a follower
    acts on, per leader id (the module docstring)."""

    def __init__(self, keep: int = KEEP) -> None:
        self._keep = keep
        #: (leader id, seq) -> [stamp (leader clock), received, first step after it (or -1)]
        self._seen: OrderedDict[tuple[int, int], list[float]] = OrderedDict()
        self._pending: list[list[float]] = []
        #: leader id -> [steps, transport, compute, hold] (count, s, s, s)
        self._sums: dict[int, list[float]] = {}

    def received(self, leader: int, seq: int, stamp: float, at: float) -> None:
        """The leader state ``(leader, seq)`` stamped ``stamp`` (s, the leader's clock) was
        received, or became usable, at ``at`` (s, this robot's clock)."""
        row = [float(stamp), float(at), -1.0]
        self._seen[(leader, seq)] = row
        self._pending.append(row)
        while len(self._seen) > self._keep:
            self._seen.popitem(last=False)

    def step(self, now: float, src: Provenance | None) -> None:
        """A step at ``now`` (s) acting on the leader state ``src`` names (None: none)."""
        for row in self._pending:
            row[2] = now
        self._pending.clear()
        used = None if src is None else self._seen.get((src.leader, src.leader_seq))
        if src is None or used is None or used[2] < 0:
            return
        stamp, received, first = used
        s = self._sums.setdefault(src.leader, [0.0, 0.0, 0.0, 0.0])
        s[0] += 1
        s[1] += received - stamp
        s[2] += first - received
        s[3] += now - first

    def detail(self) -> dict[str, dict[str, float]]:
        """The ``hop_timing`` of a stats event: per leader id (a string), the running
        ``steps`` and the sums ``transport_s`` (receive time on this robot's clock minus
        stamp on the leader's), ``compute_s`` and ``hold_s``."""
        return {str(k): {"steps": v[0], "transport_s": v[1], "compute_s": v[2], "hold_s": v[3]}
                for k, v in sorted(self._sums.items())}
