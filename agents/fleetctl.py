"""Driving a fleet by hand: start it in the background, kill or restart one process, stop it.

``launch_scripts/start_fleet.sh``, ``kill_agent.sh``, ``restart_agent.sh`` and
``stop_fleet.sh`` are thin wrappers around ``clusterspace fleet start|kill|restart|stop``. The
run folder holds ``pids.json`` (every process's pid and command line) and ``faults.jsonl``
(one line per kill, with its wall-clock time, which the report uses to measure detection
times); ``runs/current`` points at the latest run folder.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from agents.run import new_run_dir
from agents.scenario import Scenario, ScenarioError
from transport.config import free_port

__all__ = ["SIGNALS", "kill_process", "restart_process", "start_background", "stop_background"]

#: Signals kill_agent.sh accepts.
SIGNALS = {"KILL": signal.SIGKILL, "STOP": signal.SIGSTOP, "TERM": signal.SIGTERM,
           "CONT": signal.SIGCONT, "INT": signal.SIGINT}


def _cli() -> list[str]:
    return [sys.executable, "-m", "agents.cli"]


def _spawn(cmd: list[str], log: Path) -> int:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(log, "ab") as fh:
        p = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=env,
                             start_new_session=True)
    return p.pid


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie still answers kill 0; check /proc where there is one
    stat = Path(f"/proc/{pid}/stat")
    if stat.exists():
        try:
            return stat.read_text().split(") ", 1)[1][0] != "Z"
        except (OSError, IndexError):
            return True
    return True


def start_background(ref: str, sc: Scenario, runs_dir: Path, *, control_mode: str | None = None,
                     agent_args: list[str] | None = None) -> Path:
    """Start supervisor, controller (if needed) and agents detached; return the run folder."""
    run_dir = new_run_dir(runs_dir, sc.name)
    logs = run_dir / "logs"
    logs.mkdir()
    seed = f"tcp/127.0.0.1:{free_port()}"
    lease = ["--lease-ms", str(sc.lease_ms)]
    procs: dict[str, dict[str, Any]] = {}
    cmd = [*_cli(), "supervisor", "--scenario", ref, "--run-dir", str(run_dir), "--listen", seed,
           "--duration", "0", *lease]
    procs["supervisor"] = {"cmd": cmd, "pid": _spawn(cmd, logs / "supervisor.log")}
    if sc.centralized:
        cmd = [*_cli(), "controller", "--scenario", ref, "--connect", seed, *lease]
        procs["controller"] = {"cmd": cmd, "pid": _spawn(cmd, logs / "controller.log")}
    for rid in sc.ids:
        cmd = [*_cli(), "agent", "--scenario", ref, "--id", str(rid), "--connect", seed, *lease]
        if control_mode:
            cmd += ["--control", control_mode]
        cmd += list(agent_args or [])
        procs[f"agent{rid}"] = {"cmd": cmd, "pid": _spawn(cmd, logs / f"agent{rid}.log")}
    _write_pids(run_dir, {"seed": seed, "scenario": ref, "fleet": sc.fleet, "procs": procs})
    current = Path(runs_dir) / "current"
    if current.is_symlink() or current.exists():
        current.unlink()
    current.symlink_to(run_dir.resolve())
    return run_dir


def _write_pids(run_dir: Path, doc: dict[str, Any]) -> None:
    tmp = run_dir / "pids.json.tmp"
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    tmp.replace(run_dir / "pids.json")


def _read_pids(run_dir: Path) -> dict[str, Any]:
    path = Path(run_dir) / "pids.json"
    if not path.exists():
        raise ScenarioError(f"{run_dir}: no pids.json (was the fleet started with start_fleet.sh?)")
    doc: dict[str, Any] = json.loads(path.read_text())
    return doc


def _name(who: str) -> str:
    return who if who in ("supervisor", "controller") or who.startswith("agent") else f"agent{who}"


def kill_process(run_dir: Path, who: str, sig_name: str = "KILL") -> dict[str, Any]:
    """Send a signal to one process of a background fleet and log it in faults.jsonl."""
    sig_name = sig_name.upper().removeprefix("SIG")
    if sig_name not in SIGNALS:
        raise ScenarioError(f"signal must be one of {sorted(SIGNALS)}, got {sig_name!r}")
    doc = _read_pids(run_dir)
    name = _name(who)
    if name not in doc["procs"]:
        raise ScenarioError(f"{run_dir}: no process {name!r}; have {sorted(doc['procs'])}")
    pid = int(doc["procs"][name]["pid"])
    t = time.time()
    try:
        os.kill(pid, SIGNALS[sig_name])
    except ProcessLookupError:
        raise ScenarioError(f"{name} (pid {pid}) is not running") from None
    robot = int(name[5:]) if name.startswith("agent") else None
    fault = {"t": t, "signal": sig_name, "process": name, "robot": robot, "pid": pid}
    with open(Path(run_dir) / "faults.jsonl", "a", encoding="utf-8") as fh:
        fh.write(json.dumps(fault) + "\n")
    return fault


def restart_process(run_dir: Path, who: str) -> int:
    """Start a process again with the command line it was started with; return its pid."""
    doc = _read_pids(run_dir)
    name = _name(who)
    if name not in doc["procs"]:
        raise ScenarioError(f"{run_dir}: no process {name!r}; have {sorted(doc['procs'])}")
    entry = doc["procs"][name]
    if _alive(int(entry["pid"])):
        raise ScenarioError(f"{name} (pid {entry['pid']}) is still running; kill it first")
    cmd = list(entry["cmd"])
    if name.startswith("agent") and "--rejoin" not in cmd:
        cmd.append("--rejoin")  # a fresh process in a running fleet takes its place first
    entry["pid"] = _spawn(cmd, Path(run_dir) / "logs" / f"{name}.log")
    _write_pids(Path(run_dir), doc)
    with open(Path(run_dir) / "faults.jsonl", "a", encoding="utf-8") as fh:
        fh.write(json.dumps({"t": time.time(), "signal": "RESTART", "process": name,
                             "robot": int(name[5:]) if name.startswith("agent") else None,
                             "pid": entry["pid"]}) + "\n")
    return int(entry["pid"])


def _wait_gone(pids: list[int], timeout: float) -> list[int]:
    deadline = time.monotonic() + timeout
    left = [p for p in pids if _alive(p)]
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = [p for p in left if _alive(p)]
    return left


def stop_background(run_dir: Path, timeout: float = 10.0) -> dict[str, str]:
    """Stop agents and controller (SIGTERM), then the supervisor, which writes the report."""
    doc = _read_pids(run_dir)
    result: dict[str, str] = {}
    order = [n for n in doc["procs"] if n != "supervisor"]
    for group in (order, ["supervisor"]):
        pids = []
        for name in group:
            if name not in doc["procs"]:
                continue
            pid = int(doc["procs"][name]["pid"])
            if not _alive(pid):
                result[name] = "not running"
                continue
            os.kill(pid, signal.SIGCONT)
            os.kill(pid, signal.SIGTERM)
            pids.append(pid)
            result[name] = "stopped"
        for pid in _wait_gone(pids, timeout if group != ["supervisor"] else 60.0):
            os.kill(pid, signal.SIGKILL)
            for name in group:
                if int(doc["procs"][name]["pid"]) == pid:
                    result[name] = "killed after timeout"
    return result
