"""A polled mailbox of the samples of one key, and the copy-out of a Zenoh sample.

:func:`copy_out` takes ``(key, payload bytes, receive time)`` out of a Zenoh sample, on the
Zenoh thread that received it (:func:`copy_out_direct` for a callback that runs on Zenoh's own
receiving thread). A :class:`Mailbox` (:meth:`transport.bridge.Node.mailbox`) keeps the
samples of one key on Zenoh's receiving thread and wakes nobody: its owner takes them when it
needs them (a periodic control tick), so a state stream costs no hand-over to the event loop.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import threading
import time
from typing import Any

import zenoh

from transport.exceptions import ConfigError
from transport.stats import NodeStats
from transport.threadstate import keep_thread_state

__all__ = ["Mailbox", "copy_out", "copy_out_direct"]

_log = logging.getLogger(__name__)


def copy_out(sample: Any) -> tuple[str, bytes, float] | None:
    """``(key, payload, receive time)`` of a PUT sample; None for anything else."""
    if sample.kind != zenoh.SampleKind.PUT:
        return None
    return str(sample.key_expr), sample.payload.to_bytes(), time.time()


def copy_out_direct(sample: Any) -> tuple[str, bytes, float] | None:
    """:func:`copy_out` for a callback that runs on Zenoh's own receiving thread: that
    thread keeps its Python thread state, and a sample that cannot be read is skipped."""
    keep_thread_state()
    try:
        return copy_out(sample)
    except Exception as exc:
        _log.debug("zenoh callback failed: %s", exc)
        return None


class Mailbox:
    """The samples of one key expression that arrived since its reader last looked, for a
    reader that polls (see :meth:`~transport.bridge.Node.mailbox`).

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
        got = copy_out_direct(sample)  # (on a Zenoh thread: it keeps its thread state)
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
