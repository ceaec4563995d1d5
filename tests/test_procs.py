"""The process module with real child processes: stop returns exit codes, a child that ignores
SIGTERM is killed after the grace, a stopped (SIGSTOP) child still stops cleanly, zombies and
processes that are not our children are handled."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from agents.core import procs
from tests.waiting import until

pytestmark = pytest.mark.timeout(60)

#: A child that installs a SIGTERM handler (exit status 3, or ignore), says so, then waits.
CHILD = """
import signal, sys
mode = sys.argv[1]
if mode == "exit3":
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(3))
elif mode == "ignore":
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
print("ready", flush=True)
while True:
    signal.pause()  # until a signal ends it (an ignored SIGTERM does not wake it)
"""


def wait_until(cond: Callable[[], bool], timeout: float, what: str) -> None:
    until(cond, timeout, what)


def child(tmp_path: Path, mode: str) -> subprocess.Popen[bytes]:
    log = tmp_path / f"{mode}.log"
    p = procs.start([sys.executable, "-c", CHILD, mode], log)
    wait_until(lambda: "ready" in log.read_text(), 20, f"the {mode} child")
    return p


def state(pid: int) -> str:
    return Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1][0]


def test_stop_returns_the_exit_code(tmp_path):
    p = child(tmp_path, "exit3")
    out = procs.stop({"c": p}, grace=10)
    assert out["c"] == procs.Exit(p.pid, "exited", 3)
    assert not out["c"].ok


def test_a_child_ignoring_sigterm_is_killed_after_the_grace(tmp_path):
    p = child(tmp_path, "ignore")
    polite = child(tmp_path, "default")
    t = time.monotonic()
    out = procs.stop({"stubborn": p, "polite": polite}, grace=0.5)
    assert time.monotonic() - t >= 0.5
    assert out["stubborn"] == procs.Exit(p.pid, "killed", -signal.SIGKILL)
    assert out["polite"] == procs.Exit(polite.pid, "exited", -signal.SIGTERM)
    assert list(out) == ["stubborn", "polite"]


def test_a_stopped_child_gets_sigcont_and_stops(tmp_path):
    p = child(tmp_path, "exit3")
    p.send_signal(signal.SIGSTOP)
    wait_until(lambda: state(p.pid) == "T", 10, "the child to be stopped")
    assert procs.alive(p.pid)  # stopped is not dead
    out = procs.stop({"c": p}, grace=10)
    assert out["c"].outcome == "exited" and out["c"].code == 3


def test_zombies_are_not_alive(tmp_path):
    p = procs.start([sys.executable, "-c", "pass"], tmp_path / "z.log")
    wait_until(lambda: state(p.pid) == "Z", 20, "the child to become a zombie")
    os.kill(p.pid, 0)  # the pid still exists (no ProcessLookupError) ...
    assert procs.alive(p.pid) is False  # ... but the process is dead
    assert procs.alive(p) is False  # and polling the child reaps it
    assert p.returncode == 0
    out = procs.stop({"z": p})
    assert out["z"] == procs.Exit(p.pid, "not running", 0)
    assert procs.alive(p.pid) is False  # reaped: gone altogether


def test_a_process_that_is_not_our_child(tmp_path):
    # a grandchild: the shell exits at once, its sleep is reparented
    res = subprocess.run(["bash", "-c", "sleep 60 >/dev/null 2>&1 & echo $!"],
                         capture_output=True, text=True, check=True)
    pid = int(res.stdout)
    wait_until(lambda: procs.alive(pid), 10, "the orphan to run")
    out = procs.stop({"orphan": pid}, grace=10)
    assert out["orphan"] == procs.Exit(pid, "exited", None)
    assert out["orphan"].ok
    assert not procs.alive(pid)
    assert procs.stop({"orphan": pid})["orphan"].outcome == "not running"


def test_start_detached_and_log_appended(tmp_path):
    log = tmp_path / "sub" / "a.log"
    for word in ("one", "two"):
        p = procs.start([sys.executable, "-c", f"print('{word}')"], log, detached=True)
        assert p.wait(timeout=20) == 0
    assert log.read_text().split() == ["one", "two"]
    p = procs.start([sys.executable, "-c", "import os; print(os.getsid(0) == os.getpid())"],
                    tmp_path / "sid.log", detached=True)
    p.wait(timeout=20)
    assert (tmp_path / "sid.log").read_text().strip() == "True"
