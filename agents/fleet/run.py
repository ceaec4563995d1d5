"""``clusterspace run``: start a whole fleet on this machine, follow it, stop it, report.

It starts the fleet with :func:`agents.fleet.launch.start_fleet` (a peer mesh seeded by the
supervisor, or a Zenoh router with every process its client above
:data:`agents.fleet.plan.ROUTER_THRESHOLD` robots), prints the topology and the endpoint other
processes can join, then follows the fleet through a read-only Zenoh client of its own (opened
only after every child is started):

- the run is finished when the supervisor publishes a ``finished`` event, or when the
  trajectory it publishes (its ``t0``) is ``duration`` seconds old, which is the supervisor's
  own criterion (today's supervisor only records and prints its ``finished`` note, it does not
  publish it); ``run`` then waits, at most :data:`FINISH_NOTE_WAIT`, until the supervisor's log
  shows that note, so the recording marks the end before the agents go;
- a process that exits is reported at once; one ended by ``kill_agent.sh`` (logged in
  ``faults.jsonl``) is a drill, not a failure, and a supervisor killed that way may be
  restarted with ``restart_agent.sh`` while ``run`` goes on;
- when the supervisor exits on its own (``stop_fleet.sh``, a crash), the run is over.

Meanwhile it relays the supervisor's log (one progress line a second) and the agents' repair,
rejoin and watchdog events. At the end it stops the agents and the controller, then the
supervisor (which closes the recording and writes the report), then the router, and exits
non-zero if any process failed.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import FrameType
from typing import IO, Any

from agents.core import procs
from agents.fleet.flags import fleet_args, fleet_scenario, fleet_settings, view_port
from agents.fleet.launch import Fleet, start_fleet, stop_fleet
from agents.fleet.plan import FleetError, Plan, TopologyChoice, plan_fleet
from agents.robot.link import link_argv
from agents.runs.rundir import (
    REPORT_MD,
    RunDirError,
    log_path,
    new_run_dir,
    point_current,
    read_faults,
)
from agents.scenario.spec import Scenario
from agents.views.session import open_node
from transport.bridge import Node
from transport.codec import decode
from transport.config import SessionSettings
from transport.events import decode_event
from transport.exceptions import MessageError, TransportError
from transport.keys import FleetKeys
from transport.messages import TrajectoryMsg

__all__ = ["FINISH_NOTE_WAIT", "RunProgress", "add_parser", "run", "run_fleet", "viewer_line"]

#: Longest wait (s), once the run is over by the clock, for the supervisor to note it.
FINISH_NOTE_WAIT = 3.0

#: How long ``run`` tries to open its session on the fleet's endpoint while the supervisor
#: runs (a client's single attempt waits 10 s; a loaded machine can start slower).
FOLLOW_OPEN_WAIT = 60.0

#: Pause between two attempts to open that session (s).
FOLLOW_RETRY = 0.5

#: Agent and controller events relayed to the terminal.
_RELAYED = ("repair", "rejoined", "watchdog", "refused", "controller_halt",
            "controller_resume", "inject_accepted", "inject_refused")

#: Signals after which a process's end counts as a drill (logged in faults.jsonl).
_KILLS = {"KILL": -signal.SIGKILL, "TERM": -signal.SIGTERM, "INT": -signal.SIGINT}


class _Tail:
    """The new complete lines of a growing log file."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.pos = 0
        self.rest = b""

    def lines(self) -> list[str]:
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.pos)
                data = fh.read()
        except OSError:
            return []
        self.pos += len(data)
        *done, self.rest = (self.rest + data).split(b"\n")
        return [ln.decode(errors="replace") for ln in done]


@dataclass
class RunProgress:
    """What ``run`` knows about its fleet while it runs.

    Attributes
    ----------
    fleet : Fleet
        The processes.
    duration : float
        Seconds after the trajectory start at which the run is finished (0: never).
    out : text stream
        Where ``[run]`` lines and relayed lines go.
    quiet : bool
        Print only failures and the end.
    """

    fleet: Fleet
    duration: float
    out: IO[str]
    quiet: bool = False
    t0: float | None = None
    finished: str = ""
    noted: bool = False  # the supervisor's log shows its finished note
    alive: set[str] = field(default_factory=set)
    failed: dict[str, int] = field(default_factory=dict)
    reported: set[int] = field(default_factory=set)

    def __post_init__(self) -> None:
        self.keys = FleetKeys(self.fleet.record.fleet)
        self.tail = _Tail(log_path(self.fleet.run_dir, "supervisor"))

    def say(self, line: str, *, always: bool = False) -> None:
        """Print a ``[run]`` line (in quiet mode only when ``always``)."""
        if always or not self.quiet:
            self.out.write(f"[run] {line}\n")
            self.out.flush()

    def relay(self) -> None:
        """Relay the supervisor's new log lines (quiet: only the report's)."""
        for line in self.tail.lines():
            if "] finished {" in line:
                self.noted = True
            if not self.quiet or "report" in line:
                self.out.write(line + "\n")
        self.out.flush()

    # ------------------------------------------------------------------- zenoh handlers
    def on_trajectory(self, key: str, payload: bytes, t: float) -> None:
        try:
            msg = decode(payload, TrajectoryMsg)
        except MessageError:
            return
        self.t0 = msg.t0  # the newest: an injected trajectory restarts the clock, as it does
        # for the supervisor

    def on_event(self, key: str, payload: bytes, t: float) -> None:
        try:  # the sender is the key's: `finished` counts only from the supervisor's
            ev, sender = decode_event(self.keys, key, payload)
        except MessageError:
            return
        if ev.what == "finished" and sender.kind == "supervisor" and not self.finished:
            self.finished = "the supervisor's finished event"
        elif ev.what in _RELAYED:
            who = f"robot {ev.robot}" if ev.robot is not None else "controller"
            self.say(f"{who} {ev.what} {json.dumps(ev.detail, default=str)}")

    def on_alive(self, key: str, alive: bool, t: float) -> None:
        if alive:
            self.alive.add(key)
        else:
            self.alive.discard(key)

    # ------------------------------------------------------------------------- checks
    def clock_done(self, grace: float = 0.0) -> bool:
        """Whether the trajectory is ``duration`` (plus ``grace``) s old."""
        return (self.duration > 0 and self.t0 is not None
                and time.time() >= self.t0 + self.duration + grace)

    def check_exits(self, final: bool = False) -> str:
        """Report processes that ended; return why the run is over, or ``""``.

        A process ended by a signal logged in ``faults.jsonl`` is a drill. The run is over
        when the current supervisor is gone and that was not a drill. ``final``: after the
        fleet was stopped, say nothing about clean exits.
        """
        try:
            faults = read_faults(self.fleet.run_dir)
        except RunDirError:
            faults = []
        drills = {(f.pid, _KILLS[f.signal]) for f in faults if f.signal in _KILLS}
        killed_pids = {f.pid for f in faults if f.signal in _KILLS}
        handles = self.fleet.handles()
        for name, child in self.fleet.children.items():
            code = child.poll()
            if code is None or child.pid in self.reported:
                continue
            self.reported.add(child.pid)
            if (child.pid, code) in drills or (code == 0 and child.pid in killed_pids):
                self.say(f"{name} (pid {child.pid}) ended by kill_agent.sh (status {code})")
            elif code != 0:
                self.failed[name] = code
                self.say(f"{name} exited unexpectedly (status {code}); see "
                         f"{log_path(self.fleet.run_dir, name)}", always=True)
            elif not final:
                self.say(f"{name} exited (status 0)")
        sup = handles.get("supervisor")
        if sup is not None and not procs.alive(sup):
            pid = sup if isinstance(sup, int) else sup.pid
            if pid in killed_pids:
                return ""  # a drill: restart_agent.sh supervisor may bring it back
            return "the supervisor exited"
        return ""


async def _follow(f: RunProgress, watch: SessionSettings, stop: asyncio.Event) -> str:
    """Follow the fleet until it is finished, its supervisor exits or ``stop`` is set.

    The session is a client of the fleet's endpoint, which a slow machine may open late (the
    supervisor seeds a peer fleet): opening is retried (:func:`agents.views.session.open_node`)
    for :data:`FOLLOW_OPEN_WAIT` s while the supervisor runs.
    """
    def supervisor_runs() -> bool:
        sup = f.fleet.handles().get("supervisor")
        return sup is not None and procs.alive(sup)

    def retrying(exc: TransportError) -> None:
        f.say(f"the fleet's endpoint is not open yet ({exc}); trying again")

    try:
        node = await open_node(watch, stop, name="run", open_wait=FOLLOW_OPEN_WAIT,
                               retry=FOLLOW_RETRY, keep_trying=supervisor_runs,
                               on_retry=retrying)
    except TransportError as exc:
        f.say(f"cannot follow the fleet: {exc}", always=True)
        return "error"
    if node is None:
        return "interrupted"
    try:
        return await _watch(f, node, stop)
    except TransportError as exc:
        f.say(f"lost the fleet: {exc}", always=True)
        return "error"
    finally:
        await node.close()


async def _watch(f: RunProgress, node: Node, stop: asyncio.Event) -> str:
    """The body of :func:`_follow` on an open session."""
    node.subscribe(f.keys.trajectory, f.on_trajectory)
    for key in f.keys.event_keys:
        node.subscribe(key, f.on_event)
    node.watch_liveliness(f.keys.everything, f.on_alive)
    last_check = last_note = 0.0
    while not stop.is_set():
        f.relay()
        # the supervisor's finished event ends the run; the trajectory clock only when
        # the supervisor is gone or silent for a few seconds past the end
        grace = 0.0 if f.keys.supervisor_alive not in f.alive else FINISH_NOTE_WAIT
        if f.finished or f.clock_done(grace):
            why = f.finished or f"the trajectory is {f.duration:g} s old"
            f.say(f"finished: {why}", always=True)
            f.noted = f.noted or bool(f.finished)  # the event comes with the note
            # the supervisor notes the end in its recording on its next tick (so the
            # report tells the shutdown from faults): give it that tick
            deadline = time.monotonic() + FINISH_NOTE_WAIT
            while not f.noted and time.monotonic() < deadline and not stop.is_set():
                await asyncio.sleep(0.1)
                f.relay()
            return "finished"
        if time.monotonic() - last_check >= 0.5:
            last_check = time.monotonic()
            why = f.check_exits()
            if why:
                f.say(why, always=True)
                return "supervisor"
            lonely = f.keys.supervisor_alive not in f.alive and f.t0 is not None
            if lonely and time.monotonic() - last_note >= 1.0:
                last_note = time.monotonic()
                robots = sum(1 for k in f.alive if f.keys.robot_id_from_key(k) is not None)
                f.say(f"no supervisor; {robots} robots alive")
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), timeout=0.25)
    return "interrupted"


def viewer_line(port: int, run_dir: Path) -> str:
    """Where a viewer started with the fleet serves (printed by ``run`` and ``fleet start``)."""
    where = f"ws://127.0.0.1:{port}" if port else "the port in its log"
    return (f"viewer: Foxglove WebSocket at {where} (open docs/foxglove-layout.json); "
            f"log {log_path(run_dir, 'viewer')}")


def _watch_settings(plan: Plan) -> SessionSettings:
    """A client of the fleet's endpoint (a peer accepts clients too): no extra mesh peer."""
    return replace(plan.member, mode="client", connect=(plan.endpoint,), listen=())


def run_fleet(ref: str, sc: Scenario, runs_dir: Path, *, duration: float | None = None,
              control_mode: str | None = None, agent_args: list[str] | None = None,
              settings: SessionSettings | None = None, topology: TopologyChoice = "auto",
              quiet: bool = False, out: IO[str] = sys.stdout,
              view_port: int | None = None) -> tuple[int, Path]:
    """Run a scenario end to end.

    Parameters
    ----------
    ref : str
        Scenario reference handed to the processes.
    sc : Scenario
        The scenario.
    runs_dir : pathlib.Path
        Parent of the run folder; ``<runs_dir>/current`` is pointed at it.
    duration : float, optional
        Seconds after the trajectory start (default the scenario's; 0: until Ctrl-C or
        ``stop_fleet.sh``).
    control_mode : str, optional
        The agents' control mode.
    agent_args : list of str, optional
        More agent flags.
    settings : SessionSettings, optional
        The user's session flags (see :func:`agents.fleet.plan.plan_fleet`).
    topology : {"auto", "peer", "router"}
        The topology choice.
    quiet : bool
        Print only failures and the end.
    out : text stream
        Where to print.
    view_port : int, optional
        Also start the Foxglove viewer on this port (stopped with the fleet).

    Returns
    -------
    tuple of (int, pathlib.Path)
        Exit status (0 when every process ended cleanly, 130 after Ctrl-C) and run folder.

    Raises
    ------
    ConfigError
        For contradictory session flags.
    FleetError
        If the router does not come up.
    """
    plan = plan_fleet(sc.n, settings or SessionSettings(lease_ms=sc.lease_ms), topology)
    run_dir = new_run_dir(runs_dir, sc.name)
    point_current(runs_dir, run_dir)
    kind = "Zenoh router, every process its client" if plan.topology == "router" else \
        "peer mesh seeded by the supervisor"
    out.write(f"[run] topology: {kind} ({plan.reason})\n"
              f"[run] join this fleet with: {' '.join(plan.join)}\n"
              f"[run] run folder: {run_dir}\n")
    out.flush()
    length = sc.duration if duration is None else float(duration)
    try:
        fleet = start_fleet(ref, sc, run_dir, plan, detached=False, duration=duration,
                            control_mode=control_mode, agent_args=agent_args,
                            view_port=view_port)
    except KeyboardInterrupt:  # start_fleet stopped what it had started
        out.write("[run] interrupted while starting the fleet\n")
        return 130, run_dir
    out.write(f"[run] processes: {fleet.spawn_reason}\n")
    out.flush()
    if view_port is not None:
        out.write(f"[run] {viewer_line(view_port, run_dir)}\n")
        out.flush()
    f = RunProgress(fleet, length, out, quiet)
    interrupted = False
    why = "error"

    async def main() -> str:
        nonlocal interrupted
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()

        def on_signal() -> None:
            nonlocal interrupted
            interrupted = True
            stop.set()

        sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
        for sig in sigs:
            loop.add_signal_handler(sig, on_signal)
        try:
            return await _follow(f, _watch_settings(plan), stop)
        finally:
            for sig in sigs:
                loop.remove_signal_handler(sig)

    def hard_stop(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    old = {s: signal.signal(s, hard_stop) for s in (signal.SIGTERM, signal.SIGHUP)}
    exits: dict[str, procs.Exit] = {}
    try:
        try:
            why = asyncio.run(main())
        except KeyboardInterrupt:
            interrupted = True
        finally:  # whatever happened, the fleet is stopped
            f.say("interrupted: stopping the fleet" if interrupted else "stopping the fleet",
                  always=interrupted)
            try:
                exits = stop_fleet(fleet.handles(), tick=f.relay, run_dir=fleet.run_dir)
            except KeyboardInterrupt:  # a second Ctrl-C: no more patience
                interrupted = True
                exits = procs.stop(fleet.handles(), grace=0.0)
        f.relay()
        f.check_exits(final=True)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    killed = [k for k, e in exits.items() if e.outcome == "killed"]
    if killed:
        f.say(f"killed after the grace period: {', '.join(killed)}", always=True)
    if f.failed:
        f.say(f"processes that did not exit cleanly: {f.failed}", always=True)
    report = run_dir / REPORT_MD
    if report.exists():
        f.say(f"report: {report}", always=True)
    f.say(f"run folder: {run_dir}", always=True)
    if interrupted:
        return 130, run_dir
    failed = bool(killed or f.failed) or why == "error"
    return (1 if failed else 0), run_dir


def add_parser(sub: Any) -> None:
    """The ``clusterspace run`` subcommand."""
    p = sub.add_parser("run", help="run a whole fleet on this machine and write its report")
    fleet_args(p)
    p.add_argument("--duration", type=float, help="seconds after the trajectory start")
    p.add_argument("--quiet", action="store_true", help="print only the end of the run")
    p.set_defaults(run=run)


def run(ns: argparse.Namespace) -> int:
    """Run the scenario's fleet to its end, then print where its report is."""
    sc = fleet_scenario(ns)
    agent_args = link_argv(ns)
    try:
        code, _ = run_fleet(ns.scenario, sc, ns.runs_dir, duration=ns.duration,
                            control_mode=ns.control, agent_args=agent_args,
                            settings=fleet_settings(ns, sc), topology=ns.topology,
                            quiet=ns.quiet, view_port=view_port(ns))
    except FleetError as exc:
        print(f"clusterspace run: {exc}", file=sys.stderr)
        return 1
    return code
