"""The counters of one :class:`~transport.bridge.Node`, which its callbacks and mailboxes write."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["NodeStats"]


@dataclass
class NodeStats:
    """Counters of one :class:`Node` (read them; only the node writes them).

    Attributes
    ----------
    received : int
        Samples received on Zenoh threads (all subscriptions).
    delivered : int
        Samples handed to a handler on the event loop.
    coalesced : int
        Samples of ``latest_only`` (or ``batch``, or mailbox) subscriptions replaced by a
        newer one before delivery.
    published : int
        Successful puts.
    dropped : int
        Puts dropped because the node was closed (or the put failed).
    handler_errors : int
        Exceptions raised by handlers (logged, then swallowed).
    liveliness_events : int
        Liveliness changes delivered.
    """

    received: int = 0
    delivered: int = 0
    coalesced: int = 0
    published: int = 0
    dropped: int = 0
    handler_errors: int = 0
    liveliness_events: int = 0

