"""``clusterspace run``: start a whole fleet on this machine, follow it, stop it, report.

Starts the supervisor (which listens on a free loopback port and is the peers' seed), the
centralized controller where the definition needs one, and one OS process per robot, all
spawned with ``subprocess`` (never forked from a process with an open Zenoh session). It relays
the supervisor's progress lines, stops the agents with SIGTERM when the run is finished (or on
Ctrl-C), then the supervisor, which closes the recording and writes the report.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from agents.scenario import Scenario
from transport.config import free_port

__all__ = ["Fleet", "new_run_dir", "run_fleet"]

#: Seconds a process gets to exit after SIGTERM before it is killed.
STOP_GRACE = 5.0
#: The supervisor also closes the recording and writes the report (reference run, plots).
SUPERVISOR_GRACE = 120.0


def new_run_dir(runs_dir: Path, name: str) -> Path:
    """A fresh ``runs/<scenario>-<time>`` folder (suffixed if the second is taken)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(runs_dir) / f"{name}-{stamp}"
    path, k = base, 1
    while path.exists():
        k += 1
        path = base.with_name(f"{base.name}-{k}")
    path.mkdir(parents=True)
    return path


def _cli() -> list[str]:
    return [sys.executable, "-m", "agents.cli"]


@dataclass
class Fleet:
    """The processes of one fleet started by :func:`start_fleet`."""

    run_dir: Path
    seed: str
    supervisor: subprocess.Popen[str]
    controller: subprocess.Popen[bytes] | None
    agents: dict[int, subprocess.Popen[bytes]] = field(default_factory=dict)
    logs: list[IO[bytes]] = field(default_factory=list)

    def pids(self) -> dict[str, int]:
        """Process ids by role name."""
        out = {"supervisor": self.supervisor.pid}
        if self.controller is not None:
            out["controller"] = self.controller.pid
        out.update({f"agent{rid}": p.pid for rid, p in self.agents.items()})
        return out

    def stop_agents(self) -> dict[str, int | None]:
        """SIGTERM every agent and the controller, wait, kill stragglers; exit codes."""
        procs: dict[str, subprocess.Popen[bytes]] = {f"agent{r}": p for r, p in self.agents.items()}
        if self.controller is not None:
            procs["controller"] = self.controller
        return _terminate(procs)

    def close_logs(self) -> None:
        for f in self.logs:
            f.close()


def _terminate(procs: dict[str, subprocess.Popen[bytes]],
               grace: float = STOP_GRACE) -> dict[str, int | None]:
    for p in procs.values():
        if p.poll() is None:
            try:
                p.send_signal(signal.SIGCONT)  # a stopped process cannot handle SIGTERM
                p.send_signal(signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace
    codes: dict[str, int | None] = {}
    for name, p in procs.items():
        try:
            codes[name] = p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            codes[name] = p.wait()
    return codes


def start_fleet(ref: str, sc: Scenario, run_dir: Path, *, duration: float | None = None,
                control_mode: str | None = None, agent_args: list[str] | None = None,
                lease_ms: int | None = None) -> Fleet:
    """Spawn supervisor, controller (if needed) and agents; return without waiting."""
    port = free_port()
    seed = f"tcp/127.0.0.1:{port}"
    logs_dir = run_dir / "logs"
    logs_dir.mkdir(parents=True, exist_ok=True)
    lease = ["--lease-ms", str(lease_ms or sc.lease_ms)]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sup_cmd = [*_cli(), "supervisor", "--scenario", ref, "--run-dir", str(run_dir),
               "--listen", seed, *lease]
    if duration is not None:
        sup_cmd += ["--duration", str(duration)]
    sup_log = open(logs_dir / "supervisor.log", "wb")  # noqa: SIM115 - closed by Fleet
    supervisor = subprocess.Popen(sup_cmd, stdout=subprocess.PIPE, stderr=sup_log, text=True,
                                  env=env)
    fleet = Fleet(run_dir=run_dir, seed=seed, supervisor=supervisor, controller=None,
                  logs=[sup_log])
    if sc.centralized:
        log = open(logs_dir / "controller.log", "wb")  # noqa: SIM115
        fleet.logs.append(log)
        fleet.controller = subprocess.Popen(
            [*_cli(), "controller", "--scenario", ref, "--connect", seed, *lease],
            stdout=log, stderr=subprocess.STDOUT, env=env)
    for rid in sc.ids:
        cmd = [*_cli(), "agent", "--scenario", ref, "--id", str(rid), "--connect", seed, *lease]
        if control_mode:
            cmd += ["--control", control_mode]
        cmd += list(agent_args or [])
        log = open(logs_dir / f"agent{rid}.log", "wb")  # noqa: SIM115
        fleet.logs.append(log)
        fleet.agents[rid] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    (run_dir / "pids.json").write_text(json.dumps(
        {"seed": seed, "scenario": ref, "pids": fleet.pids()}, indent=2) + "\n")
    return fleet


def _reader(stream: IO[str], lines: queue.Queue[str | None]) -> None:
    for line in stream:
        lines.put(line)
    lines.put(None)


def run_fleet(ref: str, sc: Scenario, runs_dir: Path, *, duration: float | None = None,
              control_mode: str | None = None, agent_args: list[str] | None = None,
              quiet: bool = False, out: IO[str] = sys.stdout) -> tuple[int, Path]:
    """Run a scenario end to end; returns (exit code, run folder)."""
    run_dir = new_run_dir(runs_dir, sc.name)
    fleet = start_fleet(ref, sc, run_dir, duration=duration, control_mode=control_mode,
                        agent_args=agent_args)
    assert fleet.supervisor.stdout is not None
    lines: queue.Queue[str | None] = queue.Queue()
    threading.Thread(target=_reader, args=(fleet.supervisor.stdout, lines), daemon=True).start()
    interrupted = False
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    failed: list[str] = []
    try:
        while True:
            try:
                line = lines.get(timeout=0.5)
            except queue.Empty:
                line = ""
            if line is None:
                break
            if line and (not quiet or "FINISHED" in line or "LOST" in line):
                out.write(line)
                out.flush()
            if "FINISHED" in (line or ""):
                break
            dead = [f"agent{r}" for r, p in fleet.agents.items() if p.poll() not in (None, 0)]
            if fleet.controller is not None and fleet.controller.poll() not in (None, 0):
                dead.append("controller")
            for name in dead:
                if name not in failed:
                    failed.append(name)
                    out.write(f"[run] {name} exited unexpectedly; see {run_dir}/logs/{name}.log\n")
            if fleet.supervisor.poll() is not None:
                break
    except KeyboardInterrupt:
        interrupted = True
        out.write("[run] interrupted: stopping the fleet\n")
    finally:
        signal.signal(signal.SIGINT, previous)
        codes = fleet.stop_agents()
        sup_code = _terminate({"supervisor": fleet.supervisor},  # type: ignore[dict-item]
                              SUPERVISOR_GRACE)["supervisor"]
        while True:  # relay what the supervisor printed while writing the report
            try:
                line = lines.get(timeout=2.0)
            except queue.Empty:
                break
            if line is None:
                break
            if not quiet or "report" in line:
                out.write(line)
        fleet.close_logs()
    bad = {k: v for k, v in codes.items() if v not in (0, None)}
    if bad:
        out.write(f"[run] processes that did not exit cleanly: {bad}\n")
    out.write(f"[run] run folder: {run_dir}\n")
    if sup_code is not None and sup_code < 0:
        out.write(f"[run] the supervisor was killed (signal {-sup_code}) before it finished\n")
        sup_code = 1
    code = 130 if interrupted else (sup_code or 0)
    if bad or failed:
        code = code or 1
    return code, run_dir
