"""Waiting for a condition with a deadline, the one way the tests wait for something that has
no event to wait on (a file written by another process, a port opened by a child, a frame
drawn on a terminal).

The condition is checked every :data:`POLL` s until it holds or the deadline passes; the
error names what was awaited. Nothing here sleeps for a fixed time to let something happen.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

__all__ = ["POLL", "until", "until_async"]

#: How often a condition is checked (s).
POLL = 0.05


def until(cond: Callable[[], bool], timeout: float, what: str, *,
          give_up: Callable[[], bool] | None = None) -> None:
    """Block until ``cond()`` holds.

    Parameters
    ----------
    cond : callable
        The condition.
    timeout : float
        Seconds to wait at most.
    what : str
        What is awaited, for the error.
    give_up : callable, optional
        Stop waiting early when it returns True (a child that exited, say).

    Raises
    ------
    TimeoutError
        If the condition does not hold in time, or ``give_up()`` returned True.
    """
    deadline = time.monotonic() + timeout
    while not cond():
        if give_up is not None and give_up():
            raise TimeoutError(f"gave up waiting for {what}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(POLL)


async def until_async(cond: Callable[[], bool], timeout: float, what: str, *,
                      give_up: Callable[[], bool] | None = None) -> None:
    """:func:`until` without blocking the event loop."""
    deadline = time.monotonic() + timeout
    while not cond():
        if give_up is not None and give_up():
            raise TimeoutError(f"gave up waiting for {what}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
        await asyncio.sleep(POLL)
