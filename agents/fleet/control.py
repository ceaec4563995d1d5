"""Driving a running fleet from its run folder: kill or restart one process, stop them all.

:func:`kill_process`, :func:`restart_process` and :func:`stop_background` (behind
``kill_agent.sh``, ``restart_agent.sh`` and ``stop_fleet.sh``) work on any run folder, however
its fleet was started; kills and restarts are logged in ``faults.jsonl``.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from agents.core import procs
from agents.core.command import EXIT_USAGE
from agents.fleet.flags import fleet_args, fleet_scenario, fleet_settings, view_port
from agents.fleet.launch import start_background, stop_fleet
from agents.fleet.plan import FleetError
from agents.fleet.run import viewer_line
from agents.robot.link import link_argv
from agents.runs.rundir import (
    REPORT_MD,
    Fault,
    FleetRecord,
    ProcEntry,
    RunDirError,
    append_fault,
    process_name,
    read_pids,
    robot_of,
    write_pids,
)

__all__ = ["SIGNALS", "add_parser", "kill_process", "restart_process", "run", "stop_background"]


#: Signals kill_agent.sh accepts.
SIGNALS: dict[str, signal.Signals] = {
    "KILL": signal.SIGKILL, "STOP": signal.SIGSTOP, "TERM": signal.SIGTERM,
    "CONT": signal.SIGCONT, "INT": signal.SIGINT}


# ------------------------------------------------------------------------- drive a fleet
def _entry(run_dir: Path, who: str) -> tuple[FleetRecord, str, ProcEntry]:
    record = read_pids(run_dir)
    name = process_name(who)
    if name not in record.procs:
        raise FleetError(f"{run_dir}: no process {name!r}; have {', '.join(record.procs)}")
    return record, name, record.procs[name]


def kill_process(run_dir: Path, who: str, sig_name: str = "KILL") -> Fault:
    """Send a signal to one process of a fleet and log it in ``faults.jsonl``.

    Parameters
    ----------
    run_dir : pathlib.Path
        The run folder.
    who : str
        Robot id, ``agent<ID>``, ``controller``, ``supervisor`` or ``router``.
    sig_name : str, default "KILL"
        One of :data:`SIGNALS` (``SIG`` prefix allowed).

    Returns
    -------
    Fault
        The logged fault.

    Raises
    ------
    FleetError
        For an unknown signal or process, or a process that is not running.
    RunDirError
        If ``pids.json`` is missing or malformed.
    """
    sig = sig_name.upper().removeprefix("SIG")
    if sig not in SIGNALS:
        raise FleetError(f"signal must be one of {', '.join(SIGNALS)}, got {sig_name!r}")
    _, name, entry = _entry(run_dir, who)
    if not procs.alive(entry.pid):
        raise FleetError(f"{name} (pid {entry.pid}) is not running")
    fault = Fault(t=time.time(), signal=sig, process=name,  # type: ignore[arg-type]
                  robot=robot_of(name), pid=entry.pid)
    try:
        os.kill(entry.pid, SIGNALS[sig])
    except ProcessLookupError:
        raise FleetError(f"{name} (pid {entry.pid}) is not running") from None
    append_fault(run_dir, fault)
    return fault


def restart_process(run_dir: Path, who: str) -> int:
    """Start a process of a fleet again with the command line it was started with (agents
    with ``--rejoin``: they take their place in the running fleet first); return its pid.

    Raises
    ------
    FleetError
        For an unknown process or one that is still running.
    RunDirError
        If ``pids.json`` is missing or malformed.
    """
    run_dir = Path(run_dir)
    record, name, entry = _entry(run_dir, who)
    if procs.alive(entry.pid):
        raise FleetError(f"{name} (pid {entry.pid}) is still running; kill it first")
    cmd = list(entry.cmd)
    if name.startswith("agent") and "--rejoin" not in cmd:
        cmd.append("--rejoin")
    child = procs.start(cmd, run_dir / entry.log, detached=True)
    record.procs[name] = replace(entry, pid=child.pid)
    write_pids(run_dir, record)
    append_fault(run_dir, Fault(t=time.time(), signal="RESTART", process=name,
                                robot=robot_of(name), pid=child.pid))
    return child.pid


def stop_background(run_dir: Path, timeout: float = procs.STOP_GRACE) -> dict[str, procs.Exit]:
    """Stop every process of a fleet (``stop_fleet.sh``), in the order of :func:`stop_fleet`.

    Raises
    ------
    RunDirError
        If ``pids.json`` is missing or malformed.
    """
    record = read_pids(run_dir)
    return stop_fleet({name: e.pid for name, e in record.procs.items()}, grace=timeout,
                      run_dir=run_dir)


def add_parser(sub: Any) -> None:
    """The ``clusterspace fleet start|kill|restart|stop`` subcommands."""
    p = sub.add_parser("fleet", help="drive a background fleet (used by launch_scripts/)")
    p.set_defaults(run=run)
    fsub = p.add_subparsers(dest="action", required=True)
    f = fsub.add_parser("start", help="start supervisor, controller and agents in the background")
    fleet_args(f)
    for action, text in (("kill", "send a signal to one process"),
                         ("restart", "start a killed process again"),
                         ("stop", "stop the fleet; the supervisor writes the report")):
        f = fsub.add_parser(action, help=text)
        f.add_argument("--run-dir", type=Path, default=Path("runs/current"))
        if action != "stop":
            f.add_argument("who", help="robot id, agent<ID>, controller, supervisor or router")
        if action == "kill":
            f.add_argument("signal", nargs="?", default="KILL", help="KILL, STOP, TERM, CONT")


def _start(ns: argparse.Namespace) -> Path:
    sc = fleet_scenario(ns)
    agent_args = link_argv(ns)
    port = view_port(ns)
    run_dir = start_background(ns.scenario, sc, ns.runs_dir, control_mode=ns.control,
                               agent_args=agent_args, settings=fleet_settings(ns, sc),
                               topology=ns.topology, view_port=port)
    rec = read_pids(run_dir)
    print(f"topology: {rec.topology} ({rec.topology_reason})\n"
          f"join this fleet with: {' '.join(rec.join)}", file=sys.stderr)
    if port is not None:
        print(viewer_line(port, run_dir), file=sys.stderr)
    print(run_dir)
    return run_dir


def run(ns: argparse.Namespace) -> int:
    """Start a background fleet, or kill, restart or stop one process of it."""
    try:
        if ns.action == "start":
            _start(ns)
            return 0
        run_dir = ns.run_dir.resolve()
        if ns.action == "kill":
            fault = kill_process(run_dir, ns.who, ns.signal)
            print(f"sent SIG{fault.signal} to {fault.process} (pid {fault.pid})")
            return 0
        if ns.action == "restart":
            pid = restart_process(run_dir, ns.who)
            print(f"restarted {ns.who} (pid {pid})")
            return 0
        for name, ex in stop_background(run_dir).items():
            code = "" if ex.code is None else f" (status {ex.code})"
            print(f"{name}: {ex.outcome}{code}")
    except (FleetError, RunDirError) as exc:
        print(f"clusterspace fleet {ns.action}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    report = run_dir / REPORT_MD
    print(f"report: {report}" if report.exists() else f"no report in {run_dir}")
    return 0
