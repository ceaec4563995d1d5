"""Processes, ``/proc`` readers and statistics shared by the runtime benchmarks.

Process bookkeeping that always cleans up (SIGTERM, wait, SIGKILL the stragglers: the
project's one way of doing it, :mod:`agents.core.procs`), readers of ``/proc`` (CPU time, RSS,
PSS, threads, machine-wide CPU), percentiles, tables and a description of the machine. The
processes the benchmarks start as a floor (``_bare.py``, ``_relay.py``) import none of it, so
they stay free of the project.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import math
import os
import platform
import signal
import socket
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

from agents.core import procs as _procs
from agents.fleet.spawner import Spawner
from agents.runs import metrics

__all__ = [
    "REPO",
    "Busy",
    "Proc",
    "ProcGroup",
    "agent_cli",
    "cpu_seconds",
    "exit_on_signals",
    "fmt",
    "machine_cpu",
    "machine_info",
    "machine_steal",
    "maximum",
    "median",
    "minimum",
    "percentile",
    "print_machine",
    "pss_mb",
    "rss_mb",
    "table",
    "threads_of",
    "wait_port",
]

REPO = Path(__file__).resolve().parent.parent
CLK_TCK = os.sysconf("SC_CLK_TCK")


# ------------------------------------------------------------------------------ statistics
def percentile(values: Sequence[float], q: float) -> float:
    """The report's ``q``-th percentile (0..100, :func:`agents.runs.metrics.percentile`), as
    NaN when ``values`` is empty: the tables print it as ``-`` and a ratio with it is NaN."""
    p = metrics.percentile(values, q)
    return math.nan if p is None else p


def median(xs: Sequence[float]) -> float:
    """The median; NaN when empty."""
    return statistics.median(xs) if xs else math.nan


def maximum(xs: Sequence[float]) -> float:
    """The largest value; NaN when empty."""
    return max(xs) if xs else math.nan


def minimum(xs: Sequence[float]) -> float:
    """The smallest value; NaN when empty."""
    return min(xs) if xs else math.nan


def fmt(x: float, digits: int = 2) -> str:
    """A number for a table; ``-`` for NaN; never ``-0.000`` (a negative that rounds to
    zero reads as zero)."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    text = f"{x:.{digits}f}"
    return text[1:] if text.startswith("-") and float(text) == 0 else text


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A Markdown table (right-aligned columns), as one string."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(header)]
    line = "| " + " | ".join(h.rjust(w) for h, w in zip(header, widths, strict=True)) + " |"
    sep = "|" + "|".join("-" * (w + 1) + ":" for w in widths) + "|"
    body = ["| " + " | ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) + " |"
            for r in rows]
    return "\n".join([line, sep, *body])


# --------------------------------------------------------------------------------- machine
def machine_info() -> dict[str, str]:
    """nproc, CPU model, Python, zenoh and kernel versions, load average now."""
    model = "unknown"
    with contextlib.suppress(OSError):
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                model = ln.split(":", 1)[1].strip()
                break
    try:
        zv = importlib.metadata.version("eclipse-zenoh")
    except importlib.metadata.PackageNotFoundError:
        zv = "not installed"
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return {"nproc": str(os.cpu_count()), "cpu": model,
            "python": platform.python_version(), "zenoh": f"eclipse-zenoh {zv}",
            "kernel": platform.release(), "loadavg": load}


def print_machine() -> None:
    info = machine_info()
    print(f"machine: {info['nproc']} x {info['cpu']}; Python {info['python']}, "
          f"{info['zenoh']}, Linux {info['kernel']}; load average {info['loadavg']}",
          flush=True)


def wait_port(port: int, timeout: float, host: str = "127.0.0.1") -> bool:
    """Wait until something accepts TCP connections on ``host:port``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.05)
    return False


# ------------------------------------------------------------------------------------ /proc
def cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of ``pid`` (all its threads), seconds; None if gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()
    # fields[0] is field 3 (state); utime and stime are fields 14 and 15
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def _proc_field(pid: int, name: str, key: str) -> int | None:
    """The first number after ``key`` in ``/proc/<pid>/<name>``; None if gone or absent."""
    try:
        for ln in Path(f"/proc/{pid}/{name}").read_text().splitlines():
            if ln.startswith(key):
                return int(ln.split()[1])
    except OSError:
        return None
    return None


def rss_mb(pid: int) -> float | None:
    """Resident set size (VmRSS) of ``pid`` in MB (2**20 bytes); None if gone."""
    kb = _proc_field(pid, "status", "VmRSS:")
    return None if kb is None else kb / 1024.0


def pss_mb(pid: int) -> float | None:
    """Proportional set size of ``pid`` in MB, from ``/proc/<pid>/smaps_rollup``."""
    kb = _proc_field(pid, "smaps_rollup", "Pss:")
    return None if kb is None else kb / 1024.0


def threads_of(pid: int) -> int | None:
    """Number of threads of ``pid``."""
    return _proc_field(pid, "status", "Threads:")


def machine_cpu() -> tuple[float, float]:
    """(busy, total) CPU seconds of the whole machine since boot, from /proc/stat."""
    parts = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    vals = [int(x) / CLK_TCK for x in parts[:8]]
    idle = vals[3] + vals[4]  # idle + iowait
    total = sum(vals)
    return total - idle, total


def machine_steal() -> tuple[float, float]:
    """(steal, total) CPU seconds of the whole machine since boot, from /proc/stat: time this
    virtual machine's CPUs wanted to run but the host ran something else (counted as busy by
    :func:`machine_cpu`)."""
    parts = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    vals = [int(x) / CLK_TCK for x in parts[:8]]
    return vals[7], sum(vals)


class Busy:
    """Machine-wide CPU busy share between :meth:`start` and :meth:`stop`."""

    def start(self) -> None:
        self.b0, self.t0 = machine_cpu()

    def stop(self) -> float:
        b1, t1 = machine_cpu()
        return (b1 - self.b0) / max(t1 - self.t0, 1e-9)


# -------------------------------------------------------------------------------- processes
@dataclass
class Proc:
    """One started process and its log file."""

    name: str
    popen: _procs.Child
    log: Path
    started: float  # time.time() right after Popen returned

    @property
    def pid(self) -> int:
        return self.popen.pid

    def tail(self, chars: int = 1500) -> str:
        with contextlib.suppress(OSError):
            return self.log.read_text(errors="replace")[-chars:]
        return ""


@dataclass
class ProcGroup:
    """The processes one benchmark configuration started; :meth:`stop_all` ends every one.

    Use it as a context manager, so every exit path (exception, Ctrl-C, SIGTERM turned into
    SystemExit by :func:`exit_on_signals`) stops whatever was started.
    """

    log_dir: Path
    procs: list[Proc] = field(default_factory=list)
    stragglers: list[str] = field(default_factory=list)
    codes: dict[str, int] = field(default_factory=dict)
    #: agents (``agent_cli() agent ...``) are forked by it when set, as a large fleet's are
    spawner: Spawner | None = None

    def spawn(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> Proc:
        """Start ``argv`` with stdout and stderr in ``<log_dir>/<name>.log`` (forked by
        :attr:`spawner` if it is an agent and there is one)."""
        log = self.log_dir / f"{name}.log"
        cli = agent_cli()
        p: _procs.Child
        if self.spawner is not None and argv[:len(cli) + 1] == [*cli, "agent"]:
            p = self.spawner.start(argv[len(cli):], log, env=env)
        else:
            p = _procs.start(argv, log, env=env, cwd=REPO)
        proc = Proc(name, p, log, time.time())
        self.procs.append(proc)
        return proc

    def alive(self) -> list[Proc]:
        return [p for p in self.procs if p.popen.poll() is None]

    def stop_all(self, timeout: float = 10.0) -> dict[str, int]:
        """SIGCONT + SIGTERM every live process, wait up to ``timeout`` s in all, then SIGKILL
        the ones left (recorded in :attr:`stragglers`). Idempotent. Exit codes by name."""
        pending = {p.name: p.popen for p in self.procs if p.name not in self.codes}
        for name, ex in _procs.stop(pending, timeout).items():
            if ex.outcome == "killed":
                self.stragglers.append(name)
            self.codes[name] = ex.code if ex.code is not None else -9
        return self.codes

    def bad_exits(self) -> dict[str, int]:
        """Processes that exited with a code other than 0 (or were killed)."""
        return {n: c for n, c in self.codes.items() if c != 0}

    def __enter__(self) -> ProcGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()


def exit_on_signals() -> None:
    """Turn SIGTERM (and SIGHUP) into SystemExit, so ``finally`` blocks stop the children."""

    def handler(signum: int, frame: FrameType | None) -> None:
        raise SystemExit(128 + signum)

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, handler)


def agent_cli() -> list[str]:
    """``python -m agents.cli`` with this interpreter."""
    return [sys.executable, "-m", "agents.cli"]
