"""The service skeleton's thread bodies (agents/core/service.py): a body run by ``in_thread`` ends
when the service stops, what it raises reaches the awaiting task, and a cancelled task tells
its body to stop; a stopping process's session close gets what its stop left of the stop
budget (:func:`agents.core.fleetservice.close_budget`, a property). No Zenoh: the skeleton's own
logic."""

from __future__ import annotations

import asyncio
import contextlib
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.core.fleetservice import MIN_CLOSE, STOP_BUDGET, close_budget
from agents.core.service import PAUSE_SLICE, Service
from tests.waiting import until_async


class Ticking(Service):
    """Counts ticks on a thread until it is stopped."""

    name = "ticking"

    def __init__(self, period: float = 0.01, fail_after: int | None = None) -> None:
        super().__init__()
        self.period = period
        self.fail_after = fail_after
        self.ticks = 0
        self.thread: str | None = None
        self.ended = threading.Event()

    def body(self) -> None:
        self.thread = threading.current_thread().name
        try:
            while not self.pause(self.period):
                self.ticks += 1
                if self.fail_after is not None and self.ticks >= self.fail_after:
                    raise ValueError(f"tick {self.ticks} failed")
        finally:
            self.ended.set()

    async def main(self) -> None:
        await self.in_thread(self.body, "ticks")


async def test_a_thread_body_runs_off_the_loop_and_ends_at_the_stop():
    svc = Ticking()
    task = asyncio.create_task(svc.main())
    await until_async(lambda: svc.ticks >= 5, 5, "five ticks")
    assert svc.thread == "ticking:ticks" != threading.current_thread().name
    t_stop = time.monotonic()
    svc.stop("test")
    await asyncio.wait_for(task, 5)
    # it saw the stop at its next pause: within one slice (plus scheduling slack)
    assert time.monotonic() - t_stop < PAUSE_SLICE + 0.5
    assert svc.ended.is_set()


async def test_what_a_thread_body_raises_reaches_the_awaiting_task():
    svc = Ticking(fail_after=3)
    with pytest.raises(ValueError, match="tick 3 failed"):
        await asyncio.wait_for(svc.main(), 5)
    assert svc.ended.is_set()


async def test_a_cancelled_task_tells_its_body_to_stop():
    svc = Ticking()
    task = asyncio.create_task(svc.main())
    await until_async(lambda: svc.ticks >= 2, 5, "two ticks")
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    # the body has returned by the time the cancelled task ends: what runs after the task
    # (a robot's finish() stopping its base) cannot race it
    assert svc.ended.is_set()
    assert svc.threads_stopping and not svc.stopping  # the service was not asked to stop


async def test_pause_returns_at_once_when_stopping_and_waits_otherwise():
    svc = Ticking()
    t0 = time.monotonic()
    assert svc.pause(0.03) is False
    assert time.monotonic() - t0 >= 0.03
    svc.stop("test")
    t0 = time.monotonic()
    assert svc.pause(10.0) is True
    assert time.monotonic() - t0 < 0.1
    assert svc.pause(-1.0) is True  # a stop is reported even for a sleep already over


_FULL_PIPE = """
import asyncio, sys, threading
from agents.core.service import Service, run_service

class Busy(Service):
    name = "busy"

    async def main(self) -> None:
        loop = asyncio.get_running_loop()
        filled = threading.Event()

        def spam() -> None:  # as Zenoh's threads do, while the loop is busy: the pipe fills
            for _ in range(400_000):
                loop.call_soon_threadsafe(int)
            filled.set()

        threading.Thread(target=spam, daemon=True).start()
        while not filled.wait(0.05):  # the loop is blocked: nothing reads the self-pipe
            pass
        print("full", flush=True)
        sys.stdin.readline()  # still blocked until the parent has sent its SIGTERM
        try:
            await asyncio.wait_for(self.wait_stopped(), 20)
        except TimeoutError:
            print("signal lost", flush=True)
            sys.exit(3)
        print("stopped", self.stop_reason, flush=True)

sys.exit(run_service(Busy()))
"""


@pytest.mark.integration
def test_a_sigterm_stops_a_service_whose_self_pipe_is_full() -> None:
    import signal
    import subprocess
    import sys
    from pathlib import Path

    proc = subprocess.Popen([sys.executable, "-c", _FULL_PIPE], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "full"
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate("sent\n", timeout=60)  # (unblocks the loop)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, (out, err[-600:])
    assert "stopped signal SIGTERM" in out


@settings(max_examples=300, deadline=None)
@given(cap=st.floats(0.0, 10.0), since=st.one_of(st.none(), st.floats(-1.0, 100.0)),
       later=st.floats(0.0, 10.0))
def test_a_close_gets_what_the_stop_left_of_its_budget(cap, since, later):
    got = close_budget(cap, since)
    assert MIN_CLOSE <= got <= max(cap, MIN_CLOSE)
    spent = since if since is not None else 0.0
    if MIN_CLOSE <= STOP_BUDGET - spent <= cap:  # within the bounds: exactly what is left
        assert got == pytest.approx(STOP_BUDGET - spent)
    if since is not None:  # a later close never gets more
        assert close_budget(cap, since + later) <= got


@pytest.mark.integration
@pytest.mark.timeout(60)
async def test_sigterms_that_keep_coming_while_it_stops_do_not_make_it_a_crash(tmp_path):
    """Two stoppers at once (``fleet stop`` and the run that started the fleet) send a
    process more than one SIGTERM. One that came after the service stopped, while the process
    tore down, used to kill it (status -15, reported as a crash). A real router process is
    sent SIGTERM every 10 ms until it exits: its status is 0."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = (tmp_path / "router.log").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "agents.cli", "router", "--listen",
                             f"tcp/127.0.0.1:{port}"], stdout=subprocess.PIPE, stderr=log,
                            text=True)
    try:
        assert proc.stdout is not None
        line = await asyncio.wait_for(asyncio.to_thread(proc.stdout.readline), 30)
        assert "listening" in line, line
        deadline = time.monotonic() + 30
        code = None
        while code is None and time.monotonic() < deadline:
            proc.send_signal(signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                code = proc.wait(timeout=0.01)  # (else the next SIGTERM, 10 ms on)
        assert code == 0, (code, (tmp_path / "router.log").read_text())
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
