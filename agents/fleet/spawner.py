"""A fork server for agents: one process imports the agent's code once, and every agent of a
large fleet is forked from it instead of starting Python afresh.

An agent spends about 0.4 s of CPU importing its code (numpy is half of it) before it opens
its Zenoh session; a hundred of them starting at once on two cores take 20 s just for that.
Forked from one process that has imported everything, they start in milliseconds, and the
pages of that code stay shared between them (copy-on-write), which the kernel's PSS counts
once for the fleet instead of once per agent.

The server (``python -OO -m agents.fleet.spawner``) never opens a Zenoh session and runs one
thread: a process with a session must not be forked (Zenoh's threads would not survive it), and
it checks before each fork that it still has only its own thread. It reads requests on stdin,
one JSON object per line, ``{"argv": [...], "log": "...", "session": bool, "env": {...}}`` (the
``clusterspace`` arguments of one agent, its log file, whether it gets a session of its own,
variables added to its environment). It resolves each request's scenario once
(:func:`agents.scenario.catalog.keep_resolved`) before it forks, so the agents inherit it instead
of each generating or parsing it again. and answers each on stdout with ``{"pid": N}`` or
``{"error": "..."}``. It forks twice, so the agent is not its child: the intermediate exits at
once and the agent is re-parented to the nearest subreaper, the process that started the server
(:class:`Spawner` makes it one), which can then wait for it and read its exit status as for any
child. The server exits when its stdin closes; the agents it started run on.

:class:`Spawner` is the starting side; :class:`Forked` is a forked agent as a handle that
:mod:`agents.core.procs` stops and polls like a :class:`subprocess.Popen`.
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from agents.core.memory import trim
from agents.core.procs import alive
from agents.core.service import name_thread

__all__ = ["FORK_THRESHOLD", "Forked", "SpawnError", "Spawner", "serve"]

#: A fleet of more than this many robots has its agents forked by the fork server
#: (BENCHMARKS.md, "Start-up": started one by one, 50 agents take 10-13 s to all be up).
FORK_THRESHOLD = 25

#: prctl option: orphaned descendants are re-parented to this process instead of init.
_PR_SET_CHILD_SUBREAPER = 36

#: What the server imports before it serves: everything an agent process runs. The server runs
#: it with ``python -OO``, so that the agents hold no docstrings (about 1.9 MB of a forked
#: agent's RSS; BENCHMARKS.md, "Memory of a forked agent"); ``launch_scripts/_venv.sh``
#: compiles the agents' code so once.
PRELOAD = ("numpy", "msgpack", "transport.bridge", "agents.robot.main", "agents.robot.agent",
           "agents.core.service")

#: Seconds the starting side waits for the server to answer one request.
ANSWER_TIMEOUT = 10.0

#: Seconds the starting side waits for the server to be ready (it compiles what it imports
#: on its first start in a checkout not prepared by ``launch_scripts/_venv.sh``).
READY_TIMEOUT = 60.0

#: Seconds a given-up request's answer is still waited for (to kill what it forked).
LATE_ANSWER = 1.0


class SpawnError(RuntimeError):
    """The fork server could not be started or could not start an agent."""


class Forked:
    """An agent forked by the server and re-parented to this process: the part of the
    :class:`subprocess.Popen` interface that :mod:`agents.core.procs` and the launchers use.

    Parameters
    ----------
    pid : int
        Its process id.
    """

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None

    def __repr__(self) -> str:
        return f"Forked(pid={self.pid}, returncode={self.returncode})"

    def _reap(self, flags: int) -> int | None:
        if self.returncode is not None:
            return self.returncode
        try:
            pid, status = os.waitpid(self.pid, flags)
        except ChildProcessError:  # not (or no longer) our child: look it up instead
            if not alive(self.pid):  # (a zombie of another parent has ended too)
                self.returncode = -1  # ended, status unknown (it was not re-parented here)
            return self.returncode
        if pid == 0:
            return None
        self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def poll(self) -> int | None:
        """Its exit status once it has ended (reaped now), else None."""
        return self._reap(os.WNOHANG)

    def wait(self, timeout: float | None = None) -> int:
        """Wait until it ends; raise :class:`subprocess.TimeoutExpired` after ``timeout``."""
        end = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            if end is not None and time.monotonic() >= end:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            time.sleep(0.02)
        return code

    def send_signal(self, sig: int) -> None:
        """Signal it (nothing if it has ended)."""
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _make_subreaper() -> bool:
    """Make this process the subreaper of its descendants (Linux); False where it cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return bool(libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0)
    except (OSError, AttributeError):
        return False


class Spawner:
    """The starting side of the fork server: start it, ask it for agents, close it.

    Use it as a context manager, or call :meth:`close`; closing ends the server, not the
    agents.

    Parameters
    ----------
    log : pathlib.Path
        The server's own log (what it prints on stderr).
    cwd : pathlib.Path, optional
        Its working directory (the agents inherit it).

    Raises
    ------
    SpawnError
        If this process cannot become a subreaper (not Linux) or the server does not come up.
    """

    def __init__(self, log: Path, *, cwd: Path | None = None) -> None:
        if not _make_subreaper():
            raise SpawnError("cannot make this process a subreaper (prctl): fork server off")
        log = Path(log)
        log.parent.mkdir(parents=True, exist_ok=True)
        # one thread in the server: numpy's BLAS must not start a pool of its own
        env = dict(os.environ, PYTHONUNBUFFERED="1", OPENBLAS_NUM_THREADS="1",
                   OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
        with open(log, "ab") as fh:
            self._proc = subprocess.Popen(
                [sys.executable, "-OO", "-m", "agents.fleet.spawner"], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, stderr=fh, env=env, cwd=cwd)
        self._lock = threading.Lock()
        self._dead = False
        try:
            ready = self._answer(READY_TIMEOUT)
        except SpawnError:
            self.close()
            raise
        if ready.get("ready") is not True:
            self.close()
            raise SpawnError(f"the fork server did not start: {ready}")

    def __enter__(self) -> Spawner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def pid(self) -> int:
        """The server's process id."""
        return self._proc.pid

    def _answer(self, timeout: float | None = None) -> dict[str, Any]:
        timeout = ANSWER_TIMEOUT if timeout is None else timeout
        out = self._proc.stdout
        if out is None:  # pragma: no cover - started with a pipe
            raise SpawnError("no pipe from the fork server")
        try:
            ready, _, _ = select.select([out], [], [], timeout)
            line = out.readline() if ready else b""
            answer = json.loads(line) if line else None
        except (OSError, ValueError) as exc:
            raise SpawnError(f"the fork server (pid {self._proc.pid}) answered badly: "
                             f"{type(exc).__name__}: {exc}") from None
        if answer is None:
            raise SpawnError(f"the fork server (pid {self._proc.pid}) did not answer "
                             f"within {timeout:g} s (status {self._proc.poll()})")
        if not isinstance(answer, dict):
            raise SpawnError(f"the fork server answered {answer!r}")
        return answer

    def _abandon(self) -> None:
        """Stop using the server after a request went wrong half-way (a late answer would
        pair with the next request): close it, and kill the agent it may still have forked
        for that request, which nobody would know of."""
        self._dead = True
        with contextlib.suppress(SpawnError):
            late = self._answer(timeout=LATE_ANSWER)
            if isinstance(late.get("pid"), int):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(late["pid"], signal.SIGKILL)
                with contextlib.suppress(ChildProcessError):
                    os.waitpid(late["pid"], 0)
        self.close()

    def start(self, argv: Sequence[str], log: Path, *, session: bool = False,
              env: Mapping[str, str] | None = None) -> Forked:
        """Fork one process running ``clusterspace <argv>`` (an ``agent``), its stdout and
        stderr appended to ``log``, in a session of its own if ``session``, with ``env`` added
        to its environment.

        Raises
        ------
        SpawnError
            If the server cannot fork it (it says why).
        """
        log = Path(log)
        log.parent.mkdir(parents=True, exist_ok=True)
        request = json.dumps({"argv": list(argv), "log": str(log.resolve()),
                              "session": bool(session), "env": dict(env or {})}) + "\n"
        with self._lock:
            if self._dead:
                raise SpawnError("the fork server was closed after a failed request")
            if self._proc.stdin is None or self._proc.poll() is not None:
                raise SpawnError(f"the fork server has exited (status {self._proc.poll()})")
            try:
                self._proc.stdin.write(request.encode())
                self._proc.stdin.flush()
                answer = self._answer()
            except BaseException as exc:  # a timeout, a broken pipe, Ctrl-C: give it up
                self._abandon()
                if isinstance(exc, OSError):
                    raise SpawnError(f"the fork server went away: {exc}") from None
                raise
        if "pid" not in answer:
            raise SpawnError(f"the fork server could not start {list(argv)}: "
                             f"{answer.get('error', answer)}")
        return Forked(int(answer["pid"]))

    def close(self) -> None:
        """End the server (its stdin closes); the agents it started run on. Idempotent."""
        proc = self._proc
        if proc.stdout is not None and proc.stdout.closed:
            return
        if proc.stdin is not None and not proc.stdin.closed:
            with contextlib.suppress(OSError):
                proc.stdin.close()
        try:
            proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


# ------------------------------------------------------------------------------ server side
def _threads() -> int:
    try:
        return len(os.listdir("/proc/self/task"))
    except OSError:
        return threading.active_count()


def _name_process(argv: list[str]) -> None:
    """Name the forked process ``agent<ID>`` where ``ps -o comm`` and ``top`` look (its
    command line stays the server's: ``python -OO -m agents.fleet.spawner``)."""
    name = "agent"
    if "--id" in argv[:-1]:
        name += argv[argv.index("--id") + 1]
    name_thread(name)  # (the main thread's name is the process's)


def _child(argv: list[str], log: str, session: bool, env: dict[str, str]) -> None:
    """In the forked agent: its own files, session and environment, then the agent's main;
    never returns."""
    code = 1
    try:
        if session:
            os.setsid()
        os.environ.update(env)
        _name_process(argv)
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        os.close(null)
        sys.stdout.reconfigure(line_buffering=True)  # type: ignore[union-attr]
        sys.argv = ["clusterspace", *argv]
        from agents.robot.main import main

        code = main(argv)
    except SystemExit as exc:  # as the interpreter ends on it
        if exc.code is None or isinstance(exc.code, int):
            code = exc.code or 0
        else:
            print(exc.code, file=sys.stderr)
    except BaseException:
        import traceback

        traceback.print_exc()
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def _settle() -> None:
    """Leave the preloaded heap as the agents will share it: collect what is garbage, move
    every object left into the collector's permanent generation (an agent's collections then
    neither scan them nor write to their pages, which would copy those pages), and give the
    freed memory back to the system (glibc) so no agent inherits it."""
    gc.collect()
    gc.freeze()
    trim()


def _fork(request: dict[str, Any]) -> dict[str, Any]:
    argv, log, session = request.get("argv"), request.get("log"), request.get("session", False)
    env = request.get("env", {})
    if not (isinstance(argv, list) and all(isinstance(a, str) for a in argv)
            and isinstance(log, str) and isinstance(session, bool) and isinstance(env, dict)
            and all(isinstance(k, str) and isinstance(v, str) for k, v in env.items())):
        return {"error": 'a request is {"argv": [str...], "log": str, "session": bool, '
                         '"env": {str: str}}'}
    if argv[:1] != ["agent"]:
        return {"error": f"only agents are forked, not {argv[:1]}"}
    if "--scenario" in argv[:-1]:  # resolved once here, inherited by every agent
        from agents.scenario.catalog import keep_resolved

        with contextlib.suppress(Exception):  # a bad scenario: the agent itself says why
            keep_resolved(argv[argv.index("--scenario") + 1])
            gc.freeze()  # (what it built is shared too)
            trim()  # (and what resolving it freed is not inherited)
    if _threads() != 1:  # (checked last: nothing may start a thread before the fork)
        return {"error": f"the server runs {_threads()} threads: it must not fork"}
    read_end, write_end = os.pipe()
    mid = os.fork()
    if mid == 0:  # the intermediate: fork the agent, tell its pid, go
        os.close(read_end)
        try:
            pid = os.fork()
            if pid == 0:
                os.close(write_end)
                _child(argv, log, session, env)
            os.write(write_end, str(pid).encode())
        finally:
            os._exit(0)
    os.close(write_end)
    try:
        data = b""
        while chunk := os.read(read_end, 64):
            data += chunk
    finally:
        os.close(read_end)
    os.waitpid(mid, 0)  # once it has gone, the agent is re-parented: answer only then
    if not data:
        return {"error": "the intermediate process could not fork"}
    return {"pid": int(data)}


def serve() -> int:
    """The server's main loop: preload, say ready, answer requests until stdin closes."""
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    _settle()
    out = sys.stdout
    out.write(json.dumps({"ready": True, "threads": _threads()}) + "\n")
    out.flush()
    for line in sys.stdin:
        try:
            request = json.loads(line)
            answer = (_fork(request) if isinstance(request, dict)
                      else {"error": "a request must be a JSON object"})
        except (ValueError, OSError) as exc:
            answer = {"error": f"{type(exc).__name__}: {exc}"}
        out.write(json.dumps(answer) + "\n")
        out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(serve())
