"""OS processes of a fleet: start one, tell whether one is alive, stop a group of them.

Every place that starts or stops fleet processes (``clusterspace run``, the launch scripts
through :mod:`agents.fleet.control`, the test harness, the benchmarks) goes through here, so they
all stop the same way: SIGCONT (a stopped process cannot act on SIGTERM), SIGTERM, wait up to a
grace period, then SIGKILL whatever is left, and report how each one ended.

Processes are started with :mod:`subprocess` (fork and exec at once), never with a bare
``os.fork``: a process that has a Zenoh session open must not be forked. The one exception is
the agents of a large fleet, forked by :mod:`agents.fleet.spawner` from a process that has imported
their code, has no session and runs one thread; they are stopped here like any other child.
This module imports only the standard library, so the benchmarks' bare Zenoh processes can use
it too.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

__all__ = ["STOP_GRACE", "Child", "Exit", "Handle", "Outcome", "alive", "start", "stop"]

#: Seconds a process gets to exit after SIGTERM before it is killed.
STOP_GRACE = 5.0

class Child(Protocol):
    """A process this one can wait for: a :class:`subprocess.Popen`, or an agent forked by
    the fork server and re-parented here (:class:`agents.fleet.spawner.Forked`)."""

    @property
    def pid(self) -> int: ...

    @property
    def returncode(self) -> int | None: ...

    def poll(self) -> int | None: ...

    def wait(self, timeout: float | None = None) -> int: ...

    def send_signal(self, sig: int) -> None: ...


#: A process to stop: a child we started (its exit code can be read) or a bare pid (a
#: process started by another command, e.g. ``fleet start``; its exit code cannot).
Handle = Child | int

#: How a process ended under :func:`stop`: it ``"exited"`` within the grace period, was
#: ``"killed"`` after it, or was ``"not running"`` already.
Outcome = Literal["exited", "killed", "not running"]

_POLL = 0.05


@dataclass(frozen=True)
class Exit:
    """How one process ended.

    Attributes
    ----------
    pid : int
        Its process id.
    outcome : {"exited", "killed", "not running"}
        See :data:`Outcome`.
    code : int or None
        Its exit status as :attr:`subprocess.Popen.returncode` gives it (negative: the signal
        that ended it), or None when it is not our child (the status is its parent's).
    """

    pid: int
    outcome: Outcome
    code: int | None

    @property
    def ok(self) -> bool:
        """Exited by itself with status 0, or not our child and gone without a kill."""
        return self.outcome != "killed" and self.code in (0, None)


def start(cmd: Sequence[str], log: Path, *, detached: bool = False,
          env: Mapping[str, str] | None = None, cwd: Path | None = None) -> subprocess.Popen[bytes]:
    """Start ``cmd`` with stdout and stderr appended to ``log`` and stdin closed.

    Parameters
    ----------
    cmd : sequence of str
        The command line.
    log : pathlib.Path
        Log file (its folder is created; the file is appended to, so a restarted process
        continues its predecessor's log).
    detached : bool, default False
        Start it in a new session (``start_new_session``): it outlives the terminal and
        ignores the terminal's Ctrl-C. For fleets started in the background.
    env : mapping, optional
        Extra environment variables (on top of this process's, plus ``PYTHONUNBUFFERED=1``).
    cwd : pathlib.Path, optional
        Working directory.

    Returns
    -------
    subprocess.Popen
        The child.

    Raises
    ------
    OSError
        If the program cannot be started.
    """
    log = Path(log)
    log.parent.mkdir(parents=True, exist_ok=True)
    full_env = dict(os.environ, PYTHONUNBUFFERED="1", **dict(env or {}))
    with open(log, "ab") as fh:
        return subprocess.Popen(list(cmd), stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=full_env, cwd=cwd,
                                start_new_session=detached)


def _pid(h: Handle) -> int:
    return h if isinstance(h, int) else h.pid


def alive(h: Handle) -> bool:
    """Whether a process is running (a zombie, dead but not yet reaped, is not).

    Parameters
    ----------
    h : subprocess.Popen or int
        A child (it is reaped if it has exited) or any pid.

    Returns
    -------
    bool
        True while the process exists and is not a zombie. A pid owned by another user counts
        as alive.
    """
    if not isinstance(h, int):
        return h.poll() is None
    try:
        os.kill(h, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie still answers kill 0: look at its state in /proc where there is one
    try:
        stat = Path(f"/proc/{h}/stat").read_text()
    except FileNotFoundError:
        return False
    except OSError:
        return True
    try:
        return stat.rsplit(") ", 1)[1][0] != "Z"
    except IndexError:
        return True


def _signal(h: Handle, sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError):
        if isinstance(h, int):
            os.kill(h, sig)
        else:
            h.send_signal(sig)


def _code(h: Handle) -> int | None:
    return None if isinstance(h, int) else h.returncode


def stop(procs: Mapping[str, Handle], grace: float = STOP_GRACE, *,
         tick: Callable[[], None] | None = None) -> dict[str, Exit]:
    """Stop processes: SIGCONT and SIGTERM to each, wait, SIGKILL the ones left after ``grace``.

    Parameters
    ----------
    procs : mapping of str to Popen or int
        The processes by name; they are signalled together and share one deadline.
    grace : float, default :data:`STOP_GRACE`
        Seconds from the SIGTERM to the SIGKILL (0: kill at once).
    tick : callable, optional
        Called about every 50 ms while waiting (for example to relay a log).

    Returns
    -------
    dict of str to Exit
        How each one ended, by name.
    """
    result: dict[str, Exit] = {}
    waiting: dict[str, Handle] = {}
    for name, h in procs.items():
        if not alive(h):
            result[name] = Exit(_pid(h), "not running", _code(h))
            continue
        _signal(h, signal.SIGCONT)
        _signal(h, signal.SIGTERM)
        waiting[name] = h
    deadline = time.monotonic() + max(0.0, grace)
    while waiting:
        for name, h in list(waiting.items()):
            if not alive(h):
                result[name] = Exit(_pid(h), "exited", _code(h))
                del waiting[name]
        if not waiting or time.monotonic() >= deadline:
            break
        if tick is not None:
            tick()
        time.sleep(_POLL)
    for h in waiting.values():  # SIGKILL every straggler at once, then reap them
        _signal(h, signal.SIGKILL)
    kill_deadline = time.monotonic() + 5.0
    for name, h in waiting.items():
        if isinstance(h, int):
            while alive(h) and time.monotonic() < kill_deadline:
                time.sleep(_POLL)
        else:
            h.wait()
        result[name] = Exit(_pid(h), "killed", _code(h))
    return {name: result[name] for name in procs}
