"""Test harness for integration tests: a real fleet of OS processes over real Zenoh sessions on
loopback, plus an observer node in the test process that watches states, events and liveliness.

Nothing is mocked: the supervisor, controller and agents are ``python -m agents.cli`` processes,
each on its own free port, and the observer is a :class:`transport.bridge.Node` connected to the
supervisor's seed endpoint. Waits are on conditions with timeouts, never fixed sleeps.
Processes are started and stopped with :mod:`agents.core.procs`, as ``clusterspace run`` does;
:class:`ScriptFleet` and :class:`RunFleet` drive fleets started by the launch scripts and by
``clusterspace run``, reading their run folder with :mod:`agents.runs.rundir`.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from agents.core import procs
from agents.runs.rundir import read_faults, read_pids
from agents.scenario.catalog import resolve_scenario
from agents.scenario.spec import Scenario
from tests.waiting import until_async
from transport.bridge import Node
from transport.codec import decode
from transport.config import SessionSettings, free_port
from transport.keys import FleetKeys
from transport.messages import Event, State, TrajectoryMsg

__all__ = ["REPO", "FleetHarness", "RunFleet", "ScriptFleet"]

REPO = Path(__file__).resolve().parent.parent


@dataclass
class Proc:
    """One spawned process and its log file."""

    name: str
    popen: subprocess.Popen[bytes]
    log: Path

    def text(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


@dataclass
class FleetHarness:
    """Start a fleet and observe it.

    Parameters
    ----------
    scenario_ref : str
        Scenario path, shipped name or ``chain:N``.
    tmp : Path
        Folder for logs and the run folder.
    """

    scenario_ref: str
    tmp: Path
    agent_args: list[str] = field(default_factory=list)
    supervisor_args: list[str] = field(default_factory=list)
    lease_ms: int = 500

    def __post_init__(self) -> None:
        self.sc: Scenario = resolve_scenario(self.scenario_ref)
        self.keys = FleetKeys(self.sc.fleet)
        self.port = free_port()
        self.seed = f"tcp/127.0.0.1:{self.port}"
        self.run_dir = self.tmp / "run"
        self.procs: dict[str, Proc] = {}
        self.states: dict[int, list[State]] = {}
        self.events: list[Event] = []
        self.alive: dict[str, bool] = {}
        self.alive_log: list[tuple[str, bool, float]] = []
        self.trajectories: list[tuple[float, TrajectoryMsg]] = []  # (receive time, message)
        self.join_mode: Literal["peer", "client"] = "peer"
        self.node: Node | None = None
        self.changed: asyncio.Event | None = None

    # ---------------------------------------------------------------------------- processes
    def spawn(self, name: str, args: list[str]) -> Proc:
        """Start ``python -m agents.cli ARGS`` with its output in a log file."""
        log = self.tmp / f"{name}.log"
        p = procs.start([sys.executable, "-m", "agents.cli", *args], log,
                        env={"PYTHONPATH": str(REPO)}, cwd=REPO)
        proc = Proc(name, p, log)
        self.procs[name] = proc
        return proc

    def common(self) -> list[str]:
        return ["--scenario", self.scenario_ref, "--lease-ms", str(self.lease_ms)]

    def start_supervisor(self) -> Proc:
        return self.spawn("supervisor", ["supervisor", *self.common(), "--run-dir",
                                         str(self.run_dir), "--listen", self.seed,
                                         "--duration", "0", "--adopt-wait", "0.2",
                                         "--lead-in", "0.5", "--no-report",
                                         *self.supervisor_args])

    def start_controller(self) -> Proc:
        return self.spawn("controller", ["controller", *self.common(), "--connect", self.seed])

    def start_agent(self, rid: int, extra: list[str] | None = None) -> Proc:
        return self.spawn(f"agent{rid}", ["agent", *self.common(), "--id", str(rid),
                                          "--connect", self.seed, *self.agent_args,
                                          *(extra or [])])

    async def start(self) -> None:
        """Supervisor first, then the observer (waits to see the supervisor), then the rest,
        so the observer hears every agent's start-up events."""
        self.start_supervisor()
        await self.observe()
        await self.wait_for(lambda: self.alive.get(self.keys.supervisor_alive), 40,
                            "the supervisor's liveliness token")
        if self.sc.centralized:
            self.start_controller()
        for rid in self.sc.ids:
            self.start_agent(rid)

    def running(self) -> bool:
        """Every agent has taken the trajectory (its event or its periodic stats say so)."""
        got = {e.robot for e in self.events
               if e.what == "trajectory" or (e.what == "stats" and e.detail.get("traj_rev"))}
        return got >= set(self.sc.ids)

    def signal(self, name: str, sig: signal.Signals) -> None:
        self.procs[name].popen.send_signal(sig)

    def stop_all(self, timeout: float = 5.0) -> dict[str, int | None]:
        """SIGCONT + SIGTERM everything, wait, SIGKILL stragglers; exit codes by name
        (``-9`` for a process killed after ``timeout``)."""
        exits = procs.stop({n: p.popen for n, p in self.procs.items()}, timeout)
        return {n: e.code for n, e in exits.items()}

    # ----------------------------------------------------------------------------- observer
    async def observe(self) -> Node:
        """Open the observer node (connected to the supervisor's seed).

        Its puts block rather than drop when Zenoh's queue is full, so a test that counts
        what arrives can count on everything it sent arriving, however busy the machine.
        """
        self.changed = asyncio.Event()
        node = Node(SessionSettings(mode=self.join_mode, connect=(self.seed,),
                                    lease_ms=self.lease_ms),
                    name="observer", congestion="block")
        await node.open()
        self.node = node
        node.subscribe(self.keys.all_states, self._on_state)
        node.subscribe(f"{self.keys.prefix}/**/events", self._on_event)  # every sender's
        node.subscribe(self.keys.trajectory, self._on_trajectory)
        node.watch_liveliness(self.keys.prefix + "/**", self._on_alive)
        return node

    def _poke(self) -> None:
        if self.changed is not None:
            self.changed.set()

    def _on_state(self, key: str, payload: bytes, t: float) -> None:
        try:
            msg = decode(payload, State)
        except ValueError:
            return
        self.states.setdefault(msg.id, []).append(msg)
        self._poke()

    def _on_event(self, key: str, payload: bytes, t: float) -> None:
        try:
            self.events.append(decode(payload, Event))
        except ValueError:
            return
        self._poke()

    def _on_trajectory(self, key: str, payload: bytes, t: float) -> None:
        try:
            self.trajectories.append((t, decode(payload, TrajectoryMsg)))
        except ValueError:
            return
        self._poke()

    def _on_alive(self, key: str, alive: bool, t: float) -> None:
        self.alive[key] = alive
        self.alive_log.append((key, alive, t))
        self._poke()

    async def wait_for(self, cond: Callable[[], object], timeout: float, what: str) -> None:
        """Wait until ``cond()`` is truthy (re-checked on every message), or fail."""
        assert self.changed is not None
        deadline = time.monotonic() + timeout
        while not cond():
            left = deadline - time.monotonic()
            if left <= 0:
                logs = "\n".join(f"--- {n}\n{p.text()[-1500:]}" for n, p in self.procs.items())
                raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{logs}")
            self.changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.changed.wait(), timeout=min(left, 0.5))

    def changed_at(self, key: str, alive: bool, after: float) -> float | None:
        """Observer's detection time of a liveliness change of ``key`` after ``after``."""
        for k, a, t in self.alive_log:
            if k == key and a == alive and t >= after:
                return t
        return None

    def latest(self, rid: int) -> State | None:
        rows = self.states.get(rid)
        return rows[-1] if rows else None

    def events_of(self, what: str, robot: int | None = None) -> list[Event]:
        return [e for e in self.events if e.what == what and (robot is None or e.robot == robot)]

    def trajectory_started(self) -> bool:
        return any(e.what == "trajectory" for e in self.events)

    async def close(self) -> dict[str, int | None]:
        codes = self.stop_all()
        if self.node is not None:
            await self.node.close()
        return codes


SCRIPTS = REPO / "launch_scripts"


@dataclass
class ScriptFleet(FleetHarness):
    """A fleet started and driven through launch_scripts/ (start_fleet.sh, kill_agent.sh,
    restart_agent.sh, stop_fleet.sh), observed the same way."""

    start_args: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.run_dir = self.tmp / "runs" / "current"
        self.pids: dict[str, int] = {}

    def script(self, name: str, *args: str) -> subprocess.CompletedProcess[str]:
        env = dict(os.environ, RUN_DIR=str(self.run_dir))
        res = subprocess.run(["bash", str(SCRIPTS / name), *args], cwd=self.tmp, env=env,
                             capture_output=True, text=True, timeout=180)
        if res.returncode != 0:
            raise AssertionError(f"{name} {args} failed ({res.returncode}):\n{res.stdout}\n"
                                 f"{res.stderr}")
        return res

    def read_pids(self) -> None:
        """The fleet's endpoint and processes, from its pids.json."""
        rec = read_pids(self.run_dir)
        self.seed = rec.endpoint
        self.join_mode = "client" if rec.topology == "router" else "peer"
        self.pids = {name: e.pid for name, e in rec.procs.items()}

    async def start(self) -> None:
        """start_fleet.sh, then the observer on the fleet's seed endpoint."""
        self.script("start_fleet.sh", self.scenario_ref, "--runs-dir", str(self.tmp / "runs"),
                    *self.start_args)
        self.read_pids()
        await self.observe()

    def kill(self, who: str, sig: str = "KILL") -> float:
        """kill_agent.sh WHO SIG; returns the fault's wall-clock time from faults.jsonl."""
        self.script("kill_agent.sh", who, sig)
        return read_faults(self.run_dir)[-1].t

    def restart(self, who: str) -> None:
        self.script("restart_agent.sh", who)
        self.read_pids()

    def running_pids(self) -> dict[str, bool]:
        return {name: procs.alive(pid) for name, pid in self.pids.items()}

    def kill_leftovers(self) -> None:
        """Never leave a process behind: SIGKILL whatever of the fleet still runs."""
        procs.stop({n: p for n, p in self.pids.items() if procs.alive(p)}, grace=0.0)

    async def close(self) -> dict[str, int | None]:  # type: ignore[override]
        try:
            self.script("stop_fleet.sh")
        finally:
            self.kill_leftovers()
            if self.node is not None:
                await self.node.close()
        return {}


@dataclass
class RunFleet(ScriptFleet):
    """A fleet started by ``clusterspace run`` (in a child process of the test) and driven
    with the launch scripts on its run folder."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.run_log = self.tmp / "run.log"
        self.run: subprocess.Popen[bytes] | None = None

    async def start(self) -> None:
        """``clusterspace run`` with ``start_args``; wait for its pids.json; observe."""
        self.run = procs.start([sys.executable, "-m", "agents.cli", "run", self.scenario_ref,
                                "--runs-dir", str(self.tmp / "runs"), *self.start_args],
                               self.run_log, env={"PYTHONPATH": str(REPO)}, cwd=REPO)
        run = self.run

        def started() -> bool:  # pids.json is written once every process is started
            with contextlib.suppress(FileNotFoundError, ValueError):
                return "supervisor" in read_pids(self.run_dir).procs
            return False

        try:
            await until_async(started, 60, "pids.json", give_up=lambda: run.poll() is not None)
        except TimeoutError as exc:
            raise AssertionError(f"clusterspace run did not start its fleet ({exc}):\n"
                                 f"{self.run_log.read_text()}") from None
        self.read_pids()
        await self.observe()

    async def wait_run(self, timeout: float) -> int:
        """Wait for ``clusterspace run`` to exit; its status."""
        assert self.run is not None
        try:  # Popen.wait returns at its timeout, so the thread never outlives the test
            return await asyncio.to_thread(self.run.wait, timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"clusterspace run still running after {timeout} s:\n"
                                 f"{self.run_log.read_text()[-3000:]}") from None

    async def close(self) -> dict[str, int | None]:
        try:
            if self.run is not None:
                procs.stop({"run": self.run}, grace=150)
        finally:
            self.kill_leftovers()
            if self.node is not None:
                await self.node.close()
        return {}
