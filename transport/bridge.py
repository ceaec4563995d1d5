"""One Zenoh session bridged into asyncio: :class:`Node`.

zenoh-python has no asyncio API and runs subscriber callbacks on its own threads. A
:class:`Node` owns one session and everything declared on it, and keeps the threads apart:

- the Zenoh callbacks only copy ``(key, payload bytes, receive time)`` out of the sample and
  hand them to the event loop with ``loop.call_soon_threadsafe``; they never block and never
  call Zenoh;
- every handler runs on the event-loop thread, holding :attr:`Node.lock`; a handler that
  raises is logged (rate-limited) and counted, and the stream goes on;
- the one exception is a ``direct=True`` subscription, whose handler runs on the Zenoh thread
  that received the sample, holding the same :attr:`Node.lock` (the bare-relay path of an
  event-driven follower: no hand-over to the loop). Such a handler must not block, must not
  touch asyncio objects, and must not declare anything; loop-side code that shares state with
  it holds :attr:`Node.lock` too (:meth:`Node.locked`);
- with ``latest_only=True`` only the newest sample per key is kept while the loop is busy, and
  at most one drain is scheduled per burst (for state streams, where old samples are useless);
- with ``batch=SECONDS`` the Zenoh thread only stores the sample (each key's newest
  :data:`BATCH_DEPTH`, in order) and a timer of the loop delivers what arrived every
  ``batch`` s: no wake-up of the loop per sample, for a subscriber of many streams that is
  not on any control path (the supervisor's recording);
- a :class:`~transport.mailbox.Mailbox` (:meth:`Node.mailbox`) keeps the samples of one key
  on Zenoh's receiving thread and wakes nobody: its owner takes them when it needs them;
- :meth:`Node.close` undeclares everything and closes the session
  (:class:`~transport.session.Session`, the life cycle; :mod:`transport.callbacks`, the
  Zenoh-thread callbacks).

Never fork a process that has an open node (start children with ``subprocess`` or the
``spawn`` start method).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from transport.callbacks import (
    BATCH_DEPTH,
    AttachedHandler,
    DataHandler,
    LivelinessHandler,
    batch_callback,
    direct_callback,
    direct_handler,
    fifo_callback,
    latest_callback,
    liveliness_callback,
)
from transport.exceptions import ConfigError, TransportError
from transport.mailbox import Mailbox
from transport.session import Session

__all__ = ["Node"]

_log = logging.getLogger(__name__)


class Node(Session):
    """One Zenoh session, bridged into the asyncio event loop that opens it.

    Use it as an async context manager (``async with Node(settings) as node:``); everything
    else is synchronous and must be called from the event-loop thread.

    Parameters
    ----------
    settings : SessionSettings
        Session settings (mode, endpoints, lease...).
    name : str, default ""
        Name used in log messages.
    congestion : {"drop", "block"}, default "drop"
        Congestion control of this node's publishers (see :data:`Congestion`).
    close_timeout : float or None, default None
        Longest wait (s) for :meth:`close_sync` to undeclare everything and close the
        session; past it the teardown goes on in a daemon thread and ``close_sync`` returns
        (for a process that exits right after). None: wait for it.

    Attributes
    ----------
    name : str
        The node's name.
    subscriptions : list of str
        Key expressions of the data subscriptions declared so far, in order.
    liveliness_watches : list of str
        Key expressions of the liveliness subscriptions declared so far.
    tokens : list of str
        Keys of the liveliness tokens declared so far.
    stats : NodeStats
        Counters.
    """

    # --- publishing ---

    def declare_publisher(self, key: str) -> None:
        """Declare the publisher of ``key`` now rather than on its first :meth:`publish`.

        Publishing from a ``direct`` handler (a Zenoh thread) must not declare anything, so a
        process that does declares its publishers up front.

        Raises
        ------
        TransportError
            If the node is not open or Zenoh refuses the key.
        """
        session = self._require_open("declare_publisher")
        if key in self._publishers:
            return
        try:
            self._publishers[key] = session.declare_publisher(
                key, congestion_control=self._congestion)
        except Exception as exc:
            raise TransportError(
                f"node {self.name!r}: cannot declare a publisher on {key!r}: {exc}"
            ) from exc

    def call_soon(self, fn: Callable[[], None]) -> None:
        """Run ``fn()`` on the event loop, holding :attr:`lock` (callable from any thread)."""
        loop = self._loop
        if loop is None or self._closed:
            return

        def run() -> None:
            if not self._closed:
                with self.lock:
                    fn()

        with contextlib.suppress(RuntimeError):  # loop closed: the node is going away
            loop.call_soon_threadsafe(run)

    def publish(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        """Publish ``payload`` on ``key`` (a publisher per key is declared on first use).

        After :meth:`close` the payload is dropped silently (and counted in
        ``stats.dropped``), so shutdown races never raise into agent code.

        Parameters
        ----------
        key : str
            A concrete key (no wildcards).
        payload : bytes
            The bytes to send.
        attachment : bytes, optional
            Zenoh attachment of the sample (rmw_zenoh's sequence number, time and GID).

        Raises
        ------
        TransportError
            If the node was never opened, or Zenoh refuses ``key`` as a publisher key.
        """
        if self._closed:
            self.stats.dropped += 1
            return
        self._require_open("publish")
        publisher = self._publishers.get(key)
        if publisher is None:
            try:
                self.declare_publisher(key)
            except TransportError:
                if self._closed:
                    self.stats.dropped += 1
                    return
                raise
            publisher = self._publishers[key]
        try:
            if attachment is None:
                publisher.put(payload)
            else:
                publisher.put(payload, attachment=attachment)
        except Exception as exc:
            self.stats.dropped += 1
            self._log_error("put on %r failed: %s", key, exc)
            return
        self.stats.published += 1

    # --- subscribing ---

    def subscribe(self, key_expr: str, handler: DataHandler, *, latest_only: bool = False,
                  direct: bool = False, batch: float | None = None,
                  first: DataHandler | None = None) -> None:
        """Subscribe ``handler`` to ``key_expr``.

        Parameters
        ----------
        key_expr : str
            Key expression, wildcards allowed.
        handler : callable
            ``handler(key, payload, receive_time)``, called on the event-loop thread with the
            concrete key, the payload bytes and ``time.time()`` taken on arrival. Exceptions
            it raises are logged and counted, never propagated. Zenoh DELETE samples are not
            delivered (clusterspace never publishes them).
        latest_only : bool, default False
            Deliver only the newest sample per key among those that arrived while the loop
            was busy (older ones are counted in ``stats.coalesced``); else deliver every
            sample, in order.
        direct : bool, default False
            Run ``handler`` on the Zenoh thread that received the sample, holding
            :attr:`lock`, instead of on the event loop (see the module docstring for what
            such a handler may do). ``latest_only`` does not apply: every sample is handled.
        batch : float or None, default None
            Deliver on a timer of the event loop, every ``batch`` s (0.001 to 10), what
            arrived since the last delivery: each key's newest :data:`BATCH_DEPTH` samples
            (only the newest with ``latest_only``), in order per key, keys in the order they
            first arrived. Each sample keeps its receive time. The loop is not woken per
            sample; on a machine whose caches go cold between wake-ups each of those costs
            more than the handling (BENCHMARKS.md). For subscribers of many streams that are
            not on a control path. Samples still waiting at :meth:`close` are dropped.
        first : callable, optional
            With ``batch``: run on the Zenoh thread for every sample first, as ``direct`` does.

        Raises
        ------
        ConfigError
            If ``batch`` is out of range or given with ``direct``, or ``first`` without it.
        TransportError
            If the node is not open or Zenoh refuses the key expression.
        """
        if batch is not None:
            if isinstance(batch, bool) or not isinstance(batch, (int, float)) \
                    or not 0.001 <= batch <= 10.0:
                raise ConfigError(f"subscribe {key_expr!r}: batch must be a number of seconds "
                                  f"within 0.001..10, got {batch!r}")
            if direct:
                raise ConfigError(f"subscribe {key_expr!r}: batch and direct exclude each other")
        elif first is not None:
            raise ConfigError(f"subscribe {key_expr!r}: first needs batch")
        session = self._require_open("subscribe")
        loop = self._require_loop("subscribe")
        callback: Any
        if batch is not None:
            self._subscribe_batched(session, loop, key_expr, handler, float(batch),
                                    1 if latest_only else BATCH_DEPTH, first)
            return
        if direct:
            # on Zenoh's own receiving thread: no hand-over to a thread of zenoh-python's
            callback = zenoh.handlers.Callback(
                direct_callback(handler, self.stats, self.lock, lambda: self._closed,
                                self._log_error), indirect=False)
        elif latest_only:
            callback = latest_callback(loop, self.stats, self._deliver, handler)
        else:
            callback = fifo_callback(loop, self.stats, self._deliver, handler)
        self._declare_subscriber(session, key_expr, callback)

    def _declare_subscriber(self, session: Any, key_expr: str, callback: Any) -> None:
        try:
            subscriber = session.declare_subscriber(key_expr, callback)
        except Exception as exc:
            raise TransportError(
                f"node {self.name!r}: cannot subscribe to {key_expr!r}: {exc}"
            ) from exc
        self._subscribers.append(subscriber)
        self.subscriptions.append(key_expr)

    def mailbox(self, key_expr: str, size: int = 32) -> Mailbox:
        """Subscribe to ``key_expr`` into a :class:`Mailbox` of at most ``size`` samples.

        Nothing runs on the event loop when a sample arrives; the owner takes what arrived
        with :meth:`Mailbox.take` when it needs it (samples dropped for newer ones before
        that are counted in ``stats.coalesced``). :meth:`unsubscribe` ends it like any
        subscription.

        Raises
        ------
        TransportError
            If the node is not open or Zenoh refuses the key expression.
        """
        session = self._require_open("mailbox")
        box = Mailbox(key_expr, self.stats, size)
        self._declare_subscriber(session, key_expr,
                                 zenoh.handlers.Callback(box.put, indirect=False))
        return box

    def unsubscribe(self, key_expr: str) -> bool:
        """Undeclare the subscription to ``key_expr`` (the first one, if there are several).

        The undeclare runs on the event loop, outside :attr:`lock`, so a ``direct`` handler
        waiting for the lock on a Zenoh thread never waits on it; until then a sample or two
        may still be handled. Callable from any thread.

        Returns
        -------
        bool
            Whether there was such a subscription.
        """
        with self._lock:
            if self._closed:  # close_sync undeclared everything already
                return False
            try:
                i = self.subscriptions.index(key_expr)
            except ValueError:
                return False
            del self.subscriptions[i]
            subscriber = self._subscribers.pop(i)
        loop = self._loop

        def undeclare() -> None:
            try:
                subscriber.undeclare()
            except Exception as exc:  # closed meanwhile: close_sync no longer holds it
                _log.debug("node %r: undeclare of %r failed: %s", self.name, key_expr, exc)

        if loop is None or self._closed:
            undeclare()
        else:
            with contextlib.suppress(RuntimeError):  # loop closed: the node is going away
                loop.call_soon_threadsafe(undeclare)
        return True

    def subscribe_attached(self, key_expr: str, handler: AttachedHandler) -> None:
        """Subscribe ``handler`` to ``key_expr``, with each sample's attachment.

        Like :meth:`subscribe` (every sample, in order, on the event loop), for streams whose
        samples carry metadata in their attachment (ROS 2 over rmw_zenoh).

        Raises
        ------
        TransportError
            If the node is not open or Zenoh refuses the key expression.
        """
        session = self._require_open("subscribe_attached")
        loop = self._require_loop("subscribe_attached")
        self._declare_subscriber(session, key_expr,
                                 fifo_callback(loop, self.stats, self._deliver, attached=handler))

    def _subscribe_batched(self, session: Any, loop: asyncio.AbstractEventLoop, key_expr: str,
                           handler: DataHandler, period: float, depth: int,
                           first: DataHandler | None) -> None:
        """``subscribe(..., batch=period)``: samples wait on the Zenoh thread, and a timer of
        the loop delivers them every ``period`` s while the subscription lasts."""
        pending: dict[str, list[tuple[bytes, float]]] = {}
        lock = threading.Lock()
        on_sample = batch_callback(self.stats, pending, lock, depth, None if first is None else
                                   direct_handler(first, self.stats, self.lock,
                                                  lambda: self._closed, self._log_error))

        def drain() -> bool:  # on the loop: deliver what waits; False once it has ended
            if self._closed or subscriber not in self._subscribers:
                return False  # closed or unsubscribed: what still waits is dropped
            with lock:
                items = list(pending.items())
                pending.clear()
            for key, samples in items:
                for payload, now in samples:
                    self._deliver(handler, key, payload, now)
            return True

        def tick() -> None:
            if drain():
                loop.call_later(period, tick)
            else:
                self._batch_drains.remove(drain)

        self._declare_subscriber(session, key_expr,
                                 zenoh.handlers.Callback(on_sample, indirect=False))
        subscriber = self._subscribers[-1]
        self._batch_drains.append(drain)
        loop.call_later(period, tick)

    def flush(self) -> None:
        """Deliver now what the ``batch`` subscriptions hold (on the event-loop thread): a
        recorder that stops calls it first, so the last batch is not lost."""
        for drain in list(self._batch_drains):
            drain()

    def _deliver(self, handler: DataHandler, key: str, payload: bytes, now: float) -> None:
        """Run a data handler on the loop, containing its exceptions."""
        if self._closed:
            return
        self.stats.delivered += 1
        try:
            with self.lock:
                handler(key, payload, now)
        except Exception:
            self.stats.handler_errors += 1
            self._log_error("handler for %r raised", key, exc_info=True)
    # --- liveliness ---

    def declare_token(self, key: str) -> None:
        """Declare a liveliness token on ``key``; it lives until the node closes or dies.

        Parameters
        ----------
        key : str
            A concrete key, for example ``FleetKeys.alive(rid)``.

        Raises
        ------
        TransportError
            If the node is not open or Zenoh refuses the key.
        """
        session = self._require_open("declare_token")
        try:
            token = session.liveliness().declare_token(key)
        except Exception as exc:
            raise TransportError(
                f"node {self.name!r}: cannot declare a liveliness token on {key!r}: {exc}"
            ) from exc
        self._live_tokens.append(token)
        self.tokens.append(key)

    def watch_liveliness(self, key_expr: str, on_change: LivelinessHandler) -> None:
        """Watch the liveliness tokens matching ``key_expr``.

        Tokens already alive are reported at once (``history=True``), then every appearance
        and disappearance, in order.

        Parameters
        ----------
        key_expr : str
            Key expression, wildcards allowed (for example ``FleetKeys.all_alive``).
        on_change : callable
            ``on_change(key, alive, detect_time)`` on the event-loop thread: ``alive`` is
            False when the token went away (Zenoh ``SampleKind.DELETE``: the process undeclared
            it, closed, died or lost its lease); ``detect_time`` is ``time.time()`` on arrival.

        Raises
        ------
        TransportError
            If the node is not open or Zenoh refuses the key expression.
        """
        session = self._require_open("watch_liveliness")
        loop = self._require_loop("watch_liveliness")
        on_sample = liveliness_callback(loop, self._deliver_liveliness, on_change)
        try:
            subscriber = session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
        except Exception as exc:
            raise TransportError(
                f"node {self.name!r}: cannot watch liveliness of {key_expr!r}: {exc}"
            ) from exc
        self._live_subscribers.append(subscriber)
        self.liveliness_watches.append(key_expr)

    def _deliver_liveliness(
        self, on_change: LivelinessHandler, key: str, alive: bool, now: float
    ) -> None:
        if self._closed:
            return
        self.stats.liveliness_events += 1
        try:
            with self.lock:
                on_change(key, alive, now)
        except Exception:
            self.stats.handler_errors += 1
            self._log_error("liveliness handler for %r raised", key, exc_info=True)

