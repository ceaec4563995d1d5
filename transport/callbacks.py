"""The Zenoh-thread callbacks of a :class:`~transport.bridge.Node`'s subscriptions.

Each factory returns the callback Zenoh runs for every sample. It copies the sample out
(:func:`transport.mailbox.copy_out`) and either hands it to the event loop
(:func:`fifo_callback`: every sample in order; :func:`latest_callback`: the newest per key
while the loop is busy; :func:`liveliness_callback`), stores it for a timer of the loop
(:func:`batch_callback`), or runs the handler on the Zenoh thread (:func:`direct_callback`).
The callbacks never block and never call Zenoh.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Final, cast

import zenoh

from transport.mailbox import copy_out, copy_out_direct
from transport.stats import NodeStats

__all__ = [
    "BATCH_DEPTH", "AttachedHandler", "DataHandler", "Deliver", "LivelinessHandler",
    "batch_callback", "direct_callback", "direct_handler", "fifo_callback", "latest_callback",
    "liveliness_callback",
]

_log = logging.getLogger(__name__)

#: How many samples per key a ``batch`` subscription keeps between two deliveries (older
#: ones are dropped and counted in ``NodeStats.coalesced``): a 20 Hz stream brings one or
#: two per 50 ms batch, and a flood on one key costs bounded work.
BATCH_DEPTH: Final = 8

#: A data handler: ``handler(key, payload, receive_time)``, called on the event-loop thread.
DataHandler = Callable[[str, bytes, float], None]

#: A data handler that also gets the sample's attachment (None: it had none):
#: ``handler(key, payload, attachment, receive_time)``, on the event-loop thread.
AttachedHandler = Callable[[str, bytes, bytes | None, float], None]

#: A liveliness handler: ``on_change(key, alive, detect_time)``, on the event-loop thread.
LivelinessHandler = Callable[[str, bool, float], None]

#: The node's delivery on the loop: ``deliver(handler, key, payload, receive_time)``.
Deliver = Callable[[DataHandler, str, bytes, float], None]


def _bind_attachment(handler: AttachedHandler, attachment: bytes | None) -> DataHandler:
    """``handler`` as a :data:`DataHandler` for one sample whose attachment is
    ``attachment``."""
    return lambda key, payload, t: handler(key, payload, attachment, t)


def fifo_callback(
    loop: asyncio.AbstractEventLoop, stats: NodeStats, deliver: Deliver,
    handler: DataHandler | None = None, *, attached: AttachedHandler | None = None,
) -> Callable[[Any], None]:
    """The Zenoh-thread callback of an event-loop subscription: copy the sample out and
    hand it to ``handler(key, payload, t)`` on the loop, or, with ``attached``, to
    ``attached(key, payload, attachment, t)`` (exactly one of the two is given)."""
    if (handler is None) == (attached is None):
        raise TypeError("fifo_callback: give exactly one of handler and attached")
    plain = cast(DataHandler, handler)  # (None only with attached, then unused)

    def on_sample(sample: Any) -> None:  # on a zenoh thread: copy out, hand over, return
        try:
            got = copy_out(sample)
            if got is None:
                return
            stats.received += 1
            if attached is None:
                loop.call_soon_threadsafe(deliver, plain, *got)
            else:
                att = sample.attachment
                loop.call_soon_threadsafe(
                    deliver, _bind_attachment(attached, None if att is None
                                              else att.to_bytes()), *got)
        except RuntimeError:  # event loop closed: the node is going away
            pass
        except Exception as exc:
            _log.debug("zenoh callback failed: %s", exc)

    return on_sample


def direct_callback(
    handler: DataHandler, stats: NodeStats, lock: threading.RLock,
    is_closed: Callable[[], bool], log_error: Callable[..., None],
) -> Callable[[Any], None]:
    """The callback of a ``direct`` subscription: run ``handler`` on the Zenoh thread that
    received the sample, holding the node's ``lock``, unless the node closed."""
    handle = direct_handler(handler, stats, lock, is_closed, log_error)

    def on_sample(sample: Any) -> None:  # on a zenoh thread: handle it here
        got = copy_out_direct(sample)
        if got is not None:
            handle(*got)

    return on_sample


def direct_handler(
    handler: DataHandler, stats: NodeStats, lock: threading.RLock,
    is_closed: Callable[[], bool], log_error: Callable[..., None],
) -> DataHandler:
    """``handler`` wrapped to run on a Zenoh thread: holding the node's ``lock``, unless the
    node closed, counted, its exceptions logged and contained."""

    def handle(key: str, payload: bytes, now: float) -> None:
        with lock:
            if is_closed():
                return
            stats.received += 1
            stats.delivered += 1
            try:
                handler(key, payload, now)
            except Exception:
                stats.handler_errors += 1
                log_error("direct handler for %r raised", key, exc_info=True)

    return handle


def latest_callback(
    loop: asyncio.AbstractEventLoop, stats: NodeStats, deliver: Deliver, handler: DataHandler
) -> Callable[[Any], None]:
    """The callback of a ``latest_only`` subscription: keep the newest sample per key and
    schedule at most one drain on the loop per burst."""
    pending: dict[str, tuple[bytes, float]] = {}
    lock = threading.Lock()
    scheduled = False

    def drain() -> None:  # on the event loop
        nonlocal scheduled
        with lock:
            items = list(pending.items())
            pending.clear()
            scheduled = False
        for key, (payload, now) in items:
            deliver(handler, key, payload, now)

    def on_sample(sample: Any) -> None:  # on a zenoh thread
        nonlocal scheduled
        try:
            got = copy_out(sample)
            if got is None:
                return
            key, payload, now = got
            with lock:
                if key in pending:
                    stats.coalesced += 1
                pending[key] = (payload, now)
                stats.received += 1
                if scheduled:
                    return
                scheduled = True
            loop.call_soon_threadsafe(drain)
        except RuntimeError:  # event loop closed
            pass
        except Exception as exc:
            _log.debug("zenoh callback failed: %s", exc)

    return on_sample


def batch_callback(
    stats: NodeStats, pending: dict[str, list[tuple[bytes, float]]], lock: threading.Lock,
    depth: int, first: DataHandler | None = None,
) -> Callable[[Any], None]:
    """The callback of a ``batch`` subscription: store the sample in ``pending`` (each key's
    newest ``depth``, in order), under ``lock``, for the loop's timer to deliver; with
    ``first`` (from :func:`direct_handler`), hand it to that on the Zenoh thread before."""

    def on_sample(sample: Any) -> None:  # on Zenoh's receiving thread: store, return
        got = copy_out_direct(sample)
        if got is None:
            return
        key, payload, now = got
        if first is not None:
            first(key, payload, now)  # (it counts the sample as received)
        with lock:
            stats.received += first is None
            waiting = pending.get(key)
            if waiting is None:
                pending[key] = [(payload, now)]
                return
            if len(waiting) >= depth:
                del waiting[0]
                stats.coalesced += 1
            waiting.append((payload, now))

    return on_sample


def liveliness_callback(
    loop: asyncio.AbstractEventLoop,
    deliver: Callable[[LivelinessHandler, str, bool, float], None],
    on_change: LivelinessHandler,
) -> Callable[[Any], None]:
    """The callback of a liveliness subscription: hand ``(key, alive, detect time)`` to
    ``deliver(on_change, ...)`` on the loop (``alive`` False for a DELETE)."""

    def on_sample(sample: Any) -> None:  # on a zenoh thread
        try:
            key = str(sample.key_expr)
            alive = sample.kind != zenoh.SampleKind.DELETE
            now = time.time()
            loop.call_soon_threadsafe(deliver, on_change, key, alive, now)
        except RuntimeError:  # event loop closed
            pass
        except Exception as exc:
            _log.debug("zenoh liveliness callback failed: %s", exc)

    return on_sample
