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
- a :class:`Mailbox` (:meth:`Node.mailbox`) keeps the samples of one key on Zenoh's
  receiving thread and wakes nobody: its owner takes them when it needs them (a periodic
  control tick), so a state stream costs no hand-over to the loop at all;
- :meth:`Node.close` (also run by ``async with``, and :meth:`Node.close_sync` for ``finally``
  blocks) undeclares every publisher, subscriber, liveliness token and liveliness subscriber,
  then closes the session. A process whose session is left open hangs at interpreter exit and
  ``atexit`` is too late to close it, so as a last resort every node still open at exit is
  closed from a ``threading`` exit hook, which runs before the interpreter waits on threads.

Never fork a process that has an open node (start children with ``subprocess`` or the
``spawn`` start method).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import os
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Final, Literal, cast, get_args

import zenoh

from cluster.options import check_option
from transport.config import SessionSettings, build_config
from transport.exceptions import ConfigError, TransportError
from transport.threadstate import keep_thread_state

__all__ = [
    "BATCH_DEPTH", "AttachedHandler", "Congestion", "DataHandler", "LivelinessHandler",
    "Mailbox", "Node", "NodeStats",
]

_log = logging.getLogger(__name__)

#: What a put does when Zenoh's transmit queue is full: ``"drop"`` the sample (Zenoh's
#: default, right for state streams where a newer sample follows), or ``"block"`` until it
#: is queued (nothing is lost, for senders whose every message must arrive).
Congestion = Literal["drop", "block"]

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

# Nodes that are open right now, closed by the exit hook if their owner did not.
_open_nodes: set[Node] = set()
_open_nodes_lock = threading.Lock()
_exit_hook_installed = False
_zenoh_log_initialized = False


def _close_leftover_nodes() -> None:
    """Exit hook: close every node that is still open (runs before threads are joined)."""
    with _open_nodes_lock:
        nodes = list(_open_nodes)
    for node in nodes:
        _log.warning("closing Zenoh node %r left open at interpreter exit", node.name)
        node.close_sync()


def _install_process_hooks() -> None:
    """Once per process: Zenoh's log level, and the exit hook that closes leftover nodes.

    Zenoh logs errors only (``RUST_LOG`` overrides that); zenoh-python 1.10 writes its log
    lines to stdout, it has no bridge to :mod:`logging`.
    """
    global _exit_hook_installed, _zenoh_log_initialized
    with _open_nodes_lock:
        if not _zenoh_log_initialized:
            _zenoh_log_initialized = True
            with contextlib.suppress(Exception):  # a logger may already be installed
                zenoh.init_log_from_env_or("error")
        if not _exit_hook_installed:
            # threading._register_atexit hooks run in threading._shutdown, before non-daemon
            # threads are joined; a plain atexit hook runs after and closing there hangs.
            register = getattr(threading, "_register_atexit", None)
            if register is not None:
                try:
                    register(_close_leftover_nodes)
                    _exit_hook_installed = True
                except RuntimeError:  # interpreter already shutting down
                    pass


def _copy_out(sample: Any) -> tuple[str, bytes, float] | None:
    """``(key, payload, receive time)`` of a PUT sample; None for anything else."""
    if sample.kind != zenoh.SampleKind.PUT:
        return None
    return str(sample.key_expr), sample.payload.to_bytes(), time.time()


def _copy_out_direct(sample: Any) -> tuple[str, bytes, float] | None:
    """:func:`_copy_out` for a callback that runs on Zenoh's own receiving thread: that
    thread keeps its Python thread state, and a sample that cannot be read is skipped."""
    keep_thread_state()
    try:
        return _copy_out(sample)
    except Exception as exc:
        _log.debug("zenoh callback failed: %s", exc)
        return None


def _bind_attachment(handler: AttachedHandler, attachment: bytes | None) -> DataHandler:
    """``handler`` as a :data:`DataHandler` for one sample whose attachment is
    ``attachment``."""
    return lambda key, payload, t: handler(key, payload, attachment, t)


def _retrieve_exception(future: asyncio.Future[None]) -> None:
    """Done callback of an abandoned open: consume its outcome (no "never retrieved")."""
    if not future.cancelled():
        future.exception()


class Mailbox:
    """The samples of one key expression that arrived since its reader last looked, for a
    reader that polls (see :meth:`Node.mailbox`).

    The Zenoh callback runs on Zenoh's receiving thread and only stores the payload bytes
    and the receive time, waking nobody unless a reader is blocked in :meth:`wait`;
    :meth:`take` hands over what arrived, oldest first.
    At most ``size`` samples wait: when more arrive the oldest is dropped. Both ends are safe
    from any thread, and every sample is counted exactly once: taken (``stats.delivered``)
    or dropped for a newer one (``stats.coalesced``).

    Attributes
    ----------
    key_expr : str
        What it is subscribed to.
    size : int
        How many samples wait at most.
    """

    __slots__ = ("_armed", "_fd", "_items", "_lock", "_poll", "_stats", "_woken", "key_expr",
                 "size")

    def __init__(self, key_expr: str, stats: NodeStats, size: int = 32) -> None:
        self._fd = -1  # an eventfd, made by the first wait() (set first: __del__ reads it)
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise ConfigError(f"mailbox {key_expr!r}: size must be an int >= 1, got {size!r}")
        self.key_expr = key_expr
        self.size = size
        self._stats = stats
        self._items: list[tuple[str, bytes, float]] = []
        self._lock = threading.Lock()
        self._armed = False  # a reader is blocked in wait(): keep() writes to _fd
        self._woken = False  # wake() was called since the last wait() ended
        self._poll: Any = None  # select.poll on _fd (select.select fails past fd 1023)

    def __del__(self) -> None:
        # only once nothing refers to the box, so no callback can write to a reused fd
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def put(self, sample: Any) -> None:
        """Zenoh callback: keep this sample (dropping the oldest one when full)."""
        got = _copy_out_direct(sample)  # (on a Zenoh thread: it keeps its thread state)
        if got is not None:
            self.keep(*got)

    def keep(self, key: str, payload: bytes, t_recv: float) -> None:
        """Keep one sample's key, payload and receive time (dropping the oldest when full)."""
        stats = self._stats
        with self._lock:
            stats.received += 1
            if len(self._items) >= self.size:
                del self._items[0]
                stats.coalesced += 1
            self._items.append((key, payload, t_recv))
        if self._armed:  # (after the append: a reader that saw no item is woken)
            os.eventfd_write(self._fd, 1)

    def wait(self, timeout: float) -> bool:
        """Block the calling thread until a sample is waiting, :meth:`wake` is called, or
        for ``timeout`` s.

        One reader at a time. The timeout is relative (``poll``), as in ``Service.pause``,
        so a clock shifted by libfaketime does not break it. A reader that polled the
        mailbox instead would wake many times per sample.

        Returns
        -------
        bool
            Whether a sample is waiting.
        """
        if self._items:
            return True
        if self._fd < 0:
            self._fd = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
            self._poll = select.poll()
            self._poll.register(self._fd, select.POLLIN)
        end = time.monotonic() + timeout
        self._armed = True
        try:
            while not self._items and not self._woken:  # (one may have come before)
                left = end - time.monotonic()
                if left <= 0:
                    break
                # (ms; a write may be left from an earlier wait: go round)
                if self._poll.poll(max(1, math.ceil(left * 1000))):
                    with contextlib.suppress(BlockingIOError):
                        os.eventfd_read(self._fd)
        finally:
            self._armed = False
            self._woken = False  # (a wake ends the wait it came in, or the next one)
        return bool(self._items)

    def wake(self) -> None:
        """End the current :meth:`wait` now, sample or not (from any thread): its reader has
        something else to look at (it follows another leader, or it stops). A wake that
        comes while no one waits ends the next wait at once, so none is lost."""
        self._woken = True
        if self._armed:
            os.eventfd_write(self._fd, 1)

    @property
    def waiting(self) -> bool:
        """Whether a sample arrived that was not taken yet (thread-safe, without the lock)."""
        return bool(self._items)

    def take(self) -> list[tuple[str, bytes, float]]:
        """``(key, payload, receive time)`` of every sample not taken yet, oldest first."""
        if not self._items:  # (the common empty case without the lock)
            return []
        with self._lock:
            items, self._items = self._items, []
            self._stats.delivered += len(items)
        return items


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


class Node:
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

    def __init__(self, settings: SessionSettings, *, name: str = "",
                 congestion: Congestion = "drop", close_timeout: float | None = None) -> None:
        if not isinstance(settings, SessionSettings):
            raise ConfigError(f"settings: expected SessionSettings, got {settings!r}")
        check_option("congestion", congestion, get_args(Congestion), ConfigError)
        self._settings = settings
        self.close_timeout = close_timeout
        self._congestion = (zenoh.CongestionControl.BLOCK if congestion == "block"
                            else zenoh.CongestionControl.DROP)
        self.name = name
        self.subscriptions: list[str] = []
        self.liveliness_watches: list[str] = []
        self.tokens: list[str] = []
        self.stats = NodeStats()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._session: Any = None
        self._publishers: dict[str, Any] = {}
        self._subscribers: list[Any] = []
        self._live_subscribers: list[Any] = []
        self._live_tokens: list[Any] = []
        self._lock = threading.Lock()
        self._batch_drains: list[Callable[[], bool]] = []  # one per batch subscription
        #: Held by every handler and by loop code that shares state with direct handlers.
        self.lock = threading.RLock()
        self._opening = False
        self._abandoned = False
        self._closed = False
        self._last_error_log = 0.0
        self._suppressed_errors = 0

    def __repr__(self) -> str:
        state = "closed" if self._closed else ("open" if self._session is not None else "new")
        return f"Node(name={self.name!r}, mode={self._settings.mode!r}, {state})"

    # --- life cycle ---

    @property
    def settings(self) -> SessionSettings:
        """The session settings."""
        return self._settings

    @property
    def is_open(self) -> bool:
        """Whether the session is open (opened and not closed yet)."""
        return self._session is not None and not self._closed

    @property
    def zid(self) -> str:
        """The Zenoh id of the session.

        Raises
        ------
        TransportError
            If the node is not open.
        """
        return str(self._require_open("zid").zid())

    async def open(self) -> Node:
        """Open the session (what ``async with`` does on entry).

        Returns
        -------
        Node
            ``self``.

        Raises
        ------
        ConfigError
            If the Zenoh configuration is refused.
        TransportError
            If the session cannot be opened, or the node was opened before.
        """
        if self._opening or self._session is not None or self._closed:
            raise TransportError(f"node {self.name!r}: open() may be called only once")
        self._opening = True
        loop = asyncio.get_running_loop()
        config = build_config(self._settings)
        _install_process_hooks()
        future = loop.run_in_executor(None, self._open_blocking, config)
        try:
            await asyncio.shield(future)
        except asyncio.CancelledError:
            # The thread cannot be stopped: close_sync marks the node abandoned, so the thread
            # closes its session itself when zenoh.open returns.
            future.add_done_callback(_retrieve_exception)
            self.close_sync()
            raise
        except ConfigError:
            self._closed = True
            raise
        except Exception as exc:
            self._closed = True
            raise TransportError(f"node {self.name!r}: cannot open zenoh session: {exc}") from exc
        self._loop = loop
        return self

    def _open_blocking(self, config: Any) -> None:
        """Open the session (in a worker thread); close it at once if open was abandoned."""
        session: Any = zenoh.open(config)
        with self._lock:
            abandoned = self._abandoned
            if not abandoned:
                self._session = session
                with _open_nodes_lock:
                    _open_nodes.add(self)
        if abandoned:
            session.close()

    async def __aenter__(self) -> Node:
        return await self.open()

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self.close()

    async def close(self) -> None:
        """Undeclare everything and close the session; idempotent, never raises."""
        self.close_sync()

    def close_sync(self) -> None:
        """Synchronous :meth:`close`, for ``finally`` blocks; idempotent, never raises.

        Undeclares the liveliness subscribers, data subscribers, liveliness tokens and
        publishers this node declared, then closes the session. Samples still queued for the
        event loop are dropped.
        """
        with self._lock:
            self._abandoned = True
            if self._closed and self._session is None:
                return
            self._closed = True
            session, self._session = self._session, None
            entities: list[Any] = [
                *self._live_subscribers,
                *self._subscribers,
                *self._live_tokens,
                *self._publishers.values(),
            ]
            self._live_subscribers.clear()
            self._subscribers.clear()
            self._live_tokens.clear()
            self._publishers.clear()
        if self.close_timeout is None:
            self._teardown(entities, session)
            return
        # bounded: a fleet of 100 stopping at once through one busy router can keep a close
        # waiting for seconds; the process must still exit (it ends with os._exit)
        closer = threading.Thread(target=self._teardown, args=(entities, session),
                                  name=f"zenoh-close-{self.name}", daemon=True)
        closer.start()
        closer.join(self.close_timeout)
        if closer.is_alive():
            _log.warning("node %r: the zenoh session is still closing after %.1f s; going on",
                         self.name, self.close_timeout)

    def _teardown(self, entities: list[Any], session: Any) -> None:
        """Undeclare ``entities`` and close ``session`` (never raises)."""
        for entity in entities:
            try:
                entity.undeclare()
            except Exception as exc:  # already gone with the session: nothing to do
                _log.debug("node %r: undeclare failed: %s", self.name, exc)
        if session is not None:
            try:
                session.close()
            except Exception as exc:
                _log.warning("node %r: closing the zenoh session failed: %s", self.name, exc)
        with _open_nodes_lock:
            _open_nodes.discard(self)

    def _require_open(self, what: str) -> Any:
        session = self._session
        if session is None or self._closed:
            state = "closed" if self._closed else "not open yet"
            raise TransportError(f"node {self.name!r}: {what}: the node is {state}")
        return session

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
        session = self._require_open("publish")
        publisher = self._publishers.get(key)
        if publisher is None:
            try:
                publisher = session.declare_publisher(key, congestion_control=self._congestion)
            except Exception as exc:
                if self._closed:
                    self.stats.dropped += 1
                    return
                raise TransportError(
                    f"node {self.name!r}: cannot declare a publisher on {key!r}: {exc}"
                ) from exc
            self._publishers[key] = publisher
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
                  direct: bool = False, batch: float | None = None) -> None:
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

        Raises
        ------
        ConfigError
            If ``batch`` is not a number in range, or is given with ``direct``.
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
        session = self._require_open("subscribe")
        loop = self._loop
        if loop is None:
            raise TransportError(f"node {self.name!r}: subscribe: no event loop")
        callback: Any
        if batch is not None:
            self._subscribe_batched(session, loop, key_expr, handler, float(batch),
                                    1 if latest_only else BATCH_DEPTH)
            return
        if direct:
            # on Zenoh's own receiving thread: no hand-over to a thread of zenoh-python's
            callback = zenoh.handlers.Callback(self._direct_callback(handler), indirect=False)
        elif latest_only:
            callback = self._latest_callback(loop, handler)
        else:
            callback = self._fifo_callback(loop, handler)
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
        loop = self._loop
        if loop is None:
            raise TransportError(f"node {self.name!r}: subscribe_attached: no event loop")
        self._declare_subscriber(session, key_expr, self._fifo_callback(loop, attached=handler))

    def _fifo_callback(
        self, loop: asyncio.AbstractEventLoop, handler: DataHandler | None = None, *,
        attached: AttachedHandler | None = None,
    ) -> Callable[[Any], None]:
        """The Zenoh-thread callback of an event-loop subscription: copy the sample out and
        hand it to ``handler(key, payload, t)`` on the loop, or, with ``attached``, to
        ``attached(key, payload, attachment, t)`` (exactly one of the two is given)."""
        if (handler is None) == (attached is None):
            raise TypeError("_fifo_callback: give exactly one of handler and attached")
        stats = self.stats
        deliver = self._deliver
        plain = cast(DataHandler, handler)  # (None only with attached, then unused)

        def on_sample(sample: Any) -> None:  # on a zenoh thread: copy out, hand over, return
            try:
                got = _copy_out(sample)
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

    def _direct_callback(self, handler: DataHandler) -> Callable[[Any], None]:
        stats = self.stats
        lock = self.lock

        def on_sample(sample: Any) -> None:  # on a zenoh thread: handle it here
            got = _copy_out_direct(sample)
            if got is None:
                return
            key, payload, now = got
            with lock:
                if self._closed:
                    return
                stats.received += 1
                stats.delivered += 1
                try:
                    handler(key, payload, now)
                except Exception:
                    stats.handler_errors += 1
                    self._log_error("direct handler for %r raised", key, exc_info=True)

        return on_sample

    def _latest_callback(
        self, loop: asyncio.AbstractEventLoop, handler: DataHandler
    ) -> Callable[[Any], None]:
        stats = self.stats
        deliver = self._deliver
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
                got = _copy_out(sample)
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

    def _subscribe_batched(self, session: Any, loop: asyncio.AbstractEventLoop, key_expr: str,
                           handler: DataHandler, period: float, depth: int) -> None:
        """``subscribe(..., batch=period)``: samples wait on the Zenoh thread, and a timer of
        the loop delivers them every ``period`` s while the subscription lasts."""
        stats = self.stats
        pending: dict[str, list[tuple[bytes, float]]] = {}
        lock = threading.Lock()

        def on_sample(sample: Any) -> None:  # on Zenoh's receiving thread: store, return
            got = _copy_out_direct(sample)
            if got is None:
                return
            key, payload, now = got
            with lock:
                stats.received += 1
                waiting = pending.get(key)
                if waiting is None:
                    pending[key] = [(payload, now)]
                    return
                if len(waiting) >= depth:
                    del waiting[0]
                    stats.coalesced += 1
                waiting.append((payload, now))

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
        loop = self._loop
        if loop is None:
            raise TransportError(f"node {self.name!r}: watch_liveliness: no event loop")
        deliver = self._deliver_liveliness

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

    # --- logging ---

    def handler_failed(self, key: str) -> None:
        """Count and log (rate-limited, with the traceback) a handler that raised on ``key``,
        for owners that run handlers themselves (the samples of a :class:`Mailbox`)."""
        self.stats.handler_errors += 1
        self._log_error("handler for %r raised", key, exc_info=True)

    def _log_error(self, fmt: str, *args: Any, exc_info: bool = False) -> None:
        """Log an error at most once per second per node, counting the ones left out."""
        now = time.monotonic()
        if now - self._last_error_log < 1.0:
            self._suppressed_errors += 1
            return
        suppressed, self._suppressed_errors = self._suppressed_errors, 0
        self._last_error_log = now
        suffix = f" ({suppressed} similar errors not logged)" if suppressed else ""
        _log.error(f"node %r: {fmt}{suffix}", self.name, *args, exc_info=exc_info)
