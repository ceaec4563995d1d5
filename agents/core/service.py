"""Long-running process skeleton: a service with explicit start and stop, supervised tasks, a
stop-aware sleep, and SIGTERM/SIGINT handling that always ends in a clean shutdown.

Every process of a fleet (robot agent, controller, supervisor) is a :class:`Service`. Its
``main()`` opens the Zenoh node inside ``async with`` and runs its tasks in an
``asyncio.TaskGroup``; a signal sets the stop event, tasks see it through :meth:`Service.sleep`
or :meth:`Service.wait_stopped`, and the ``async with`` closes the session on every exit path.

A task whose every iteration is a timed wake (a robot's 20 Hz control loop) may run its body
on a thread of its own (:meth:`Service.in_thread`), sleeping with :meth:`Service.pause`: a
wake there costs about a quarter of one through the event loop (BENCHMARKS.md). The task still
supervises it: it ends when the body returns and fails with what the body raised.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import logging
import os
import select
import signal
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Coroutine
from typing import Any

__all__ = ["PAUSE_SLICE", "Service", "name_thread", "run_service"]

_log = logging.getLogger(__name__)

#: Longest single wait of :meth:`Service.pause` (s): how late a thread body sees a stop.
PAUSE_SLICE = 0.05
#: How long a cancelled :meth:`Service.in_thread` waits for its body to return (s).
THREAD_STOP_WAIT = 1.0


#: prctl option: the calling thread's name (what ``top -H`` and ``/proc/<pid>/task`` show).
_PR_SET_NAME = 15


def name_thread(name: str) -> None:
    """Give the calling OS thread ``name`` (its first 15 bytes), where ``top -H``, ``ps -L``
    and ``/proc/<pid>/task/<tid>/comm`` look; Python's own thread names stay inside Python."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0)


def _wake(fut: asyncio.Future[None]) -> None:
    if not fut.done():
        fut.set_result(None)


class Service(ABC):
    """A process-level service.

    Subclasses implement :meth:`main`, which should return when :attr:`stopping` is set (use
    :meth:`sleep` and :meth:`wait_stopped`, never bare ``asyncio.sleep`` in loops).
    """

    name = "service"

    def __init__(self) -> None:
        self._stop: asyncio.Event | None = None
        self._sleepers: set[asyncio.Future[None]] = set()
        #: set with the stop event, and when a task running a thread body is cancelled
        self._threads_stop = threading.Event()
        self.stop_reason = ""
        self.exit_code = 0
        #: ``time.monotonic()`` of the first stop request (None: still running)
        self.stop_requested: float | None = None

    @property
    def stop_event(self) -> asyncio.Event:
        """The stop event (created on first use, inside the running loop)."""
        if self._stop is None:
            self._stop = asyncio.Event()
        return self._stop

    @property
    def stopping(self) -> bool:
        """Whether a stop was requested."""
        return self.stop_event.is_set()

    def stop(self, reason: str = "requested", exit_code: int | None = None) -> None:
        """Ask the service to stop (idempotent; the first reason wins)."""
        if not self.stop_event.is_set():
            self.stop_requested = time.monotonic()
            self.stop_reason = reason
            if exit_code is not None:
                self.exit_code = exit_code
            self.stop_event.set()
            self._threads_stop.set()
            for fut in list(self._sleepers):
                _wake(fut)

    async def sleep(self, seconds: float) -> bool:
        """Sleep up to ``seconds``; return True at once if the service is stopping.

        One future and one timer per call, no task: a control loop calls this every period.
        """
        if self.stopping:
            return True
        if seconds <= 0:
            return False
        loop = asyncio.get_running_loop()
        fut: asyncio.Future[None] = loop.create_future()
        self._sleepers.add(fut)
        timer = loop.call_later(seconds, _wake, fut)
        try:
            await fut
        finally:
            timer.cancel()
            self._sleepers.discard(fut)
        return self.stopping

    @property
    def threads_stopping(self) -> bool:
        """Whether thread bodies must return (the service stops, or their task was
        cancelled); thread-safe."""
        return self._threads_stop.is_set()

    def pause(self, seconds: float) -> bool:
        """The stop-aware sleep of a thread body (:meth:`in_thread`): sleep up to ``seconds``
        in slices of at most :data:`PAUSE_SLICE`; return True once the service is stopping."""
        end = time.monotonic() + seconds
        while not self._threads_stop.is_set():
            left = end - time.monotonic()
            if left <= 0:
                return False
            # a relative timeout: libfaketime (a host's shifted clock in the multi-host
            # drills) breaks time.sleep's absolute monotonic deadline (EINVAL)
            select.select([], [], [], min(left, PAUSE_SLICE))
        return True

    async def in_thread(self, body: Callable[[], None], name: str) -> None:
        """Run ``body()`` on a thread of its own and wait until it returns.

        ``body`` sleeps with :meth:`pause` and returns once that says the service is
        stopping; whatever it shares with the event loop it guards with a lock both sides
        hold. What it raises is raised here. If this task is cancelled, the body is told to
        stop (it sees it at its next :meth:`pause`), the task waits up to
        :data:`THREAD_STOP_WAIT` s for it to return, and the cancellation goes on.
        """
        loop = asyncio.get_running_loop()
        done: asyncio.Future[None] = loop.create_future()

        def settle(exc: BaseException | None) -> None:
            if done.done():
                return
            if exc is None:
                done.set_result(None)
            else:
                done.set_exception(exc)

        ended = threading.Event()

        def run() -> None:
            outcome: BaseException | None = None
            try:
                name_thread(f"{self.name}:{name}")  # e.g. agent25:control, in top -H
                body()
            except BaseException as exc:  # handed to the awaiting task, which re-raises it
                outcome = exc
            finally:
                ended.set()
            with contextlib.suppress(RuntimeError):  # loop closed: nobody waits any more
                loop.call_soon_threadsafe(settle, outcome)

        threading.Thread(target=run, name=f"{self.name}:{name}", daemon=True).start()
        try:
            await done
        except asyncio.CancelledError:
            # what follows this task (a robot's finish() stopping its base) must not race
            # the body: let it see the stop and return (bounded: it pauses in short slices)
            self._threads_stop.set()
            deadline = loop.time() + THREAD_STOP_WAIT
            with contextlib.suppress(asyncio.CancelledError):  # (cancelled again: go)
                while not ended.is_set() and loop.time() < deadline:
                    await asyncio.sleep(PAUSE_SLICE / 5)
            raise

    def _signal_handler(self, loop: asyncio.AbstractEventLoop,
                        sig: signal.Signals) -> Callable[[int, object], None]:
        def handler(signum: int, frame: object) -> None:
            with contextlib.suppress(RuntimeError):  # the loop has closed
                loop.call_soon_threadsafe(self.stop, f"signal {sig.name}")

        return handler

    async def wait_stopped(self) -> None:
        """Wait until a stop is requested."""
        await self.stop_event.wait()

    def spawn(self, tg: asyncio.TaskGroup, coro: Coroutine[Any, Any, None], name: str) -> None:
        """Start a supervised task: if it fails, the whole service stops with an error."""

        async def guarded() -> None:
            try:
                await coro
            except asyncio.CancelledError:
                raise
            except Exception:
                _log.exception("%s: task %s failed", self.name, name)
                # a crash is an error exit even when a stop was already under way
                self.exit_code = 1
                self.stop(f"task {name} failed", exit_code=1)

        tg.create_task(guarded(), name=f"{self.name}:{name}")

    @abstractmethod
    async def main(self) -> None:
        """The service's body; returns once the service is stopping."""

    async def run(self, process: bool = False) -> int:
        """Run :meth:`main` with SIGTERM/SIGINT wired to :meth:`stop`; return the exit code.

        ``process``: the service is its process's main program (:func:`run_service`); once
        :meth:`main` has returned, SIGTERM is ignored (a process that runs services in turn,
        such as a test, keeps its default, and so do the children it starts later).

        asyncio learns of a signal from a byte its C handler writes to the loop's self-pipe,
        the pipe that every ``call_soon_threadsafe`` from Zenoh's threads also writes to. A
        busy loop lets that pipe fill, and then the byte, and the signal, is lost: a loaded
        supervisor went on running after its SIGTERM until it was killed, without writing its
        report. So the Python-level handler, which runs in the main thread whether or not the
        byte got through, also asks for the stop (:meth:`stop` is idempotent).
        """
        loop = asyncio.get_running_loop()
        installed: list[signal.Signals] = []
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                loop.add_signal_handler(sig, self.stop, f"signal {sig.name}")
                signal.signal(sig, self._signal_handler(loop, sig))
                installed.append(sig)
            except (NotImplementedError, RuntimeError, ValueError):  # not the main thread
                pass
        try:
            await self.main()
        finally:
            for sig in installed:
                loop.remove_signal_handler(sig)  # (which puts back SIGTERM's default: death)
            if process and signal.SIGTERM in installed:
                # stopped: a second SIGTERM (two stoppers at once, as `fleet stop` and the
                # run that started the fleet) must not kill the process while it tears down
                # and make a clean exit look like a crash; SIGKILL still ends it
                signal.signal(signal.SIGTERM, signal.SIG_IGN)
        return self.exit_code


def run_service(service: Service, *, fast_exit: bool = False) -> int:
    """Run a service in a fresh event loop and return its exit code.

    ``fast_exit``: once the service has stopped (its Zenoh session closed, its files closed),
    flush the logs and end the process at once with ``os._exit`` instead of tearing the
    interpreter down module by module. A fleet of 50 agents stopped together otherwise spends
    seconds of CPU on teardown (BENCHMARKS.md); for a process that holds nothing else it is the
    same exit, sooner.
    """
    logging.basicConfig(
        level=logging.INFO, stream=sys.stderr,
        format=f"%(asctime)s {service.name} %(levelname)s %(message)s",
    )
    code = asyncio.run(service.run(process=True))
    if fast_exit:
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    return code
