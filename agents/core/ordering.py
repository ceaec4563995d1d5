"""Which message of a sender is its newest: the rule every receiver applies to states and
commands, so that no single well-formed message can lock a robot out.

Sequence numbers are not trusted for ordering (a sender that restarts counts from 1 again, and
a forged ``seq`` of 2**63 would otherwise hide every real message after it), and neither is a
send time far in the future. The rule:

1. A message whose send time ``t`` is more than :data:`FUTURE_TOLERANCE` s ahead of its local
   receive time is rejected (reason ``future``).
2. Of two messages of one sender, the newer is the one with the later *order time*
   ``min(t, receive time)``: a send time is believed only up to the moment the message was
   seen; on equal order times, the later send time. A message that is not newer than the one
   kept is stale and dropped.

So a restart (``seq`` back to 1, ``t`` going on) and a jump ahead in ``seq`` are ordinary, and
a forged message can shadow the real sender only until the sender's next message sent after
the forgery arrived. A reordered or duplicated message is dropped when the sender's clock is
not ahead of the receiver's by more than the transport delay; from a sender whose clock is
ahead, messages are ordered by arrival (one publisher's samples arrive in order over Zenoh's
TCP links, so that only matters when there are several paths). ``tests/test_ordering.py``
holds these properties.
"""

from __future__ import annotations

__all__ = ["FUTURE_TOLERANCE", "newer", "order_time", "too_far_ahead"]

#: How far (s) a send time may be ahead of the receiver's clock: clock offsets between hosts
#: must stay below this (NTP keeps them to milliseconds).
FUTURE_TOLERANCE = 0.5


def too_far_ahead(t: float, received: float, tolerance: float = FUTURE_TOLERANCE) -> bool:
    """Whether send time ``t`` lies more than ``tolerance`` s after its receive time."""
    return t > received + tolerance


def order_time(t: float, received: float) -> float:
    """The time a message is ordered by: its send time, but never later than its arrival."""
    return t if t < received else received


def newer(t: float, received: float, kept_t: float, kept_received: float) -> bool:
    """Whether a message (``t``, ``received``) replaces the one kept from the same sender."""
    mine, kept = order_time(t, received), order_time(kept_t, kept_received)
    return mine > kept or (mine == kept and t > kept_t)
