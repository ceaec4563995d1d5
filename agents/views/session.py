"""Joining a running fleet read-only: opening a session that may not be reachable yet, and
following the fleet into a :class:`agents.views.watch.FleetWatch`.

The node of :func:`follow` only subscribes: it declares no liveliness token and publishes
nothing, so with ``--secure`` it needs only the read-only ``observer`` identity.
``clusterspace view`` (:mod:`agents.views.foxglove`) and ``clusterspace top``
(:mod:`agents.views.top`) are built on it, and ``clusterspace run`` opens its own follower's
session with :func:`open_node`.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable

from agents.views.watch import FleetWatch
from transport.bridge import Node
from transport.config import SessionSettings
from transport.exceptions import TransportError

__all__ = ["OPEN_RETRY", "OPEN_WAIT", "follow", "open_node"]

#: How long (s) :func:`open_node` keeps trying to open its session, by default.
OPEN_WAIT = 60.0
#: Seconds between two tries of :func:`open_node`, by default.
OPEN_RETRY = 0.5


async def open_node(settings: SessionSettings, stop: asyncio.Event, *, name: str,
                    open_wait: float = OPEN_WAIT, retry: float = OPEN_RETRY,
                    keep_trying: Callable[[], bool] | None = None,
                    on_retry: Callable[[TransportError], None] | None = None) -> Node | None:
    """Open a node on ``settings``, trying again while the fleet's endpoint is not open yet.

    Parameters
    ----------
    settings : SessionSettings
        How to join the fleet.
    stop : asyncio.Event
        Set it to give up (the wait between two tries ends at once).
    name : str
        Node name in logs.
    open_wait : float
        How long (s) to keep trying.
    retry : float
        Seconds between two tries.
    keep_trying : callable, optional
        Asked after each failed try; False gives up at once (the process that opens the
        endpoint is gone, say).
    on_retry : callable, optional
        ``on_retry(error)`` before each wait for the next try.

    Returns
    -------
    Node or None
        The open node (the caller closes it), or None if ``stop`` was set first.

    Raises
    ------
    TransportError
        The last failure, once ``open_wait`` s have passed or ``keep_trying()`` says no.
    """
    deadline = time.monotonic() + open_wait
    while True:
        node = Node(settings, name=name)
        try:
            await node.open()
            return node
        except TransportError as exc:
            if stop.is_set():
                return None
            if time.monotonic() >= deadline or (keep_trying is not None and not keep_trying()):
                raise
            if on_retry is not None:
                on_retry(exc)
            with contextlib.suppress(TimeoutError):  # a failure can be quick: not a hot loop
                await asyncio.wait_for(stop.wait(), timeout=retry)
            if stop.is_set():
                return None


async def follow(watch: FleetWatch, settings: SessionSettings, stop: asyncio.Event, *,
                 tick: Callable[[float], None], period: float, name: str = "watch",
                 end_when_gone: float | None = 1.0, open_wait: float = OPEN_WAIT) -> str:
    """Follow a fleet until ``stop`` is set or the fleet is gone; call ``tick`` meanwhile.

    The node subscribes to states (each taken or dropped on Zenoh's thread, holding the node's
    lock), events, trajectory, shape and the fleet's liveliness; it declares no token and
    publishes nothing. A session that cannot be opened (the fleet's endpoint not listening
    yet, as when the view starts with its fleet on a loaded machine) is tried again every
    half second for ``open_wait`` s (:func:`open_node`).

    Parameters
    ----------
    watch : FleetWatch
        The model to feed.
    settings : SessionSettings
        How to join the fleet.
    stop : asyncio.Event
        Set it to end.
    tick : callable
        ``tick(now)`` every ``period`` s on the event loop (``now``: ``time.time()``), holding
        the node's lock, so the model does not change under it.
    period : float
        Seconds between ticks.
    name : str
        Node name in logs.
    end_when_gone : float or None
        End this many seconds after every process of the fleet is gone (None: never).
    open_wait : float
        How long (s) to keep trying to open the session.

    Returns
    -------
    str
        Why it ended: ``"stopped"`` or ``"fleet gone"``.

    Raises
    ------
    TransportError
        If the session cannot be opened within ``open_wait`` s.
    """
    node = await open_node(settings, stop, name=name, open_wait=open_wait)
    if node is None:
        return "stopped"
    try:
        return await _follow_on(watch, node, stop, tick, period, end_when_gone)
    finally:
        await node.close()


async def _follow_on(watch: FleetWatch, node: Node, stop: asyncio.Event,
                     tick: Callable[[float], None], period: float,
                     end_when_gone: float | None) -> str:
    """The body of :func:`follow` on an open node."""
    k = watch.keys
    # every state meets the ordering rule on arrival (none is dropped for a stale one first)
    node.subscribe(k.all_states, watch.on_state, direct=True)
    for key in k.event_keys:  # every sender's own events key
        node.subscribe(key, watch.on_event)
    node.subscribe(k.trajectory, watch.on_trajectory)
    node.subscribe(k.shape, watch.on_shape)
    node.watch_liveliness(k.everything, watch.on_alive)
    gone_since: float | None = None
    while not stop.is_set():
        now = time.time()
        with node.lock:
            tick(now)
            gone = watch.fleet_gone
        gone_since = (gone_since or time.monotonic()) if gone else None
        if (end_when_gone is not None and gone_since is not None
                and time.monotonic() - gone_since >= end_when_gone):
            return "fleet gone"
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), timeout=period)
    return "stopped"
