"""The life cycle of one Zenoh session opened from asyncio: :class:`Session`, the base of
:class:`~transport.bridge.Node`.

:meth:`Session.open` opens the session in a worker thread (``async with`` does it on entry);
:meth:`Session.close` (also run by ``async with``, and :meth:`Session.close_sync` for
``finally`` blocks) undeclares every publisher, subscriber, liveliness token and liveliness
subscriber the node declared, then closes the session. A process whose session is left open
hangs at interpreter exit and ``atexit`` is too late to close it, so as a last resort every
session still open at exit is closed from a ``threading`` exit hook, which runs before the
interpreter waits on threads. Handler errors are logged at most once per second per node.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any, Literal, Self, get_args

import zenoh

from cluster.options import check_option
from transport.config import SessionSettings, build_config
from transport.exceptions import ConfigError, TransportError
from transport.stats import NodeStats

__all__ = ["Congestion", "Session"]

_log = logging.getLogger(__name__)

#: What a put does when Zenoh's transmit queue is full: ``"drop"`` the sample (Zenoh's
#: default, right for state streams where a newer sample follows), or ``"block"`` until it
#: is queued (nothing is lost, for senders whose every message must arrive).
Congestion = Literal["drop", "block"]

# Nodes that are open right now, closed by the exit hook if their owner did not.
_open_nodes: set[Session] = set()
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


def _retrieve_exception(future: asyncio.Future[None]) -> None:
    """Done callback of an abandoned open: consume its outcome (no "never retrieved")."""
    if not future.cancelled():
        future.exception()


class Session:
    """One Zenoh session and the entities declared on it, from open to close.

    The parameters and attributes are :class:`~transport.bridge.Node`'s, which adds the
    publishing, subscribing and liveliness on top.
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
        return f"{type(self).__name__}(name={self.name!r}, mode={self._settings.mode!r}, {state})"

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

    async def open(self) -> Self:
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

    async def __aenter__(self) -> Self:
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

    def _require_loop(self, what: str) -> asyncio.AbstractEventLoop:
        loop = self._loop
        if loop is None:
            raise TransportError(f"node {self.name!r}: {what}: no event loop")
        return loop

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
