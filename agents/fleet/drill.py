"""A fleet across three hosts (network namespaces) with network faults injected while it runs:
``clusterspace hosts``.

:func:`run_drill` builds the hosts (:class:`agents.fleet.netns.Hosts`), starts one Zenoh router
per host, connected to each other (or one router on host A, ``--one-router``), the supervisor on
host A and the robots round robin over the hosts (robot index k on host ``HOSTS[k % 3]``, so
every edge of a chain crosses hosts), each process a client of its host's router. An observer in
the hub waits until every robot runs the trajectory; from then on the faults are applied on
schedule (:class:`~agents.fleet.faultspec.NetFault`): a host partitioned and healed, packet loss
on a host's link, a host's router killed and restarted. A host's clock can be shifted from its
processes' start (libfaketime, ``--clock B=+0.25``). Each fault is a line of ``faults.jsonl``,
so the report's timeline shows it. The observer also samples the fleet's formation error and
writes ``drill.json``: per fault its detection, repair and rejoin times, peak and final
formation error and the messages lost (bench/netfaults.py prints them).

Every exit path (the end of the run, an error, SIGINT or SIGTERM) stops the processes, the
supervisor writing its report, and removes the namespaces, links and nftables tables.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from agents.core import procs
from agents.fleet.faultspec import NetFault, check_overlaps, host_of, parse_clock, parse_fault
from agents.fleet.launch import stop_fleet
from agents.fleet.netns import HOSTS, RTO_MIN, Hosts, NetnsError, check_tools, host_address
from agents.runs.faults import add_fault_timeline, measure
from agents.runs.faulttable import DRILL_FILE as FAULTS_FILE
from agents.runs.rundir import (
    Fault,
    FleetRecord,
    ProcEntry,
    append_fault,
    log_path,
    new_run_dir,
    point_current,
    write_pids,
)
from agents.scenario.catalog import resolve_scenario
from agents.scenario.errors import ScenarioError
from agents.scenario.spec import Scenario
from transport.bridge import Node
from transport.codec import decode
from transport.config import SessionSettings
from transport.keys import FleetKeys
from transport.messages import Event

__all__ = ["DRILL_FILE", "ROUTER_PORT", "add_parser", "run", "run_drill"]

#: Port every host's router listens on (inside its namespace).
ROUTER_PORT = 7447
#: What the drill measured, in the run folder.
DRILL_FILE = FAULTS_FILE
#: How long the fleet may take to get going (s).
START_WAIT = 60.0


# ------------------------------------------------------------------------------ observer
@dataclass
class _Watch:
    """What the observer in the hub needs: which robots run the trajectory."""

    sc: Scenario
    running: set[int] = field(default_factory=set)

    def on_event(self, key: str, payload: bytes, t: float) -> None:
        try:
            ev = decode(payload, Event)
        except ValueError:
            return
        if ev.robot is not None and (ev.what == "trajectory" or (
                ev.what == "stats" and ev.detail.get("traj_rev"))):
            self.running.add(ev.robot)


# --------------------------------------------------------------------------------- drill
@dataclass
class _Fleet:
    hosts: Hosts
    run_dir: Path
    record: FleetRecord
    children: dict[str, Any] = field(default_factory=dict)
    cmds: dict[str, tuple[str, list[str]]] = field(default_factory=dict)  # name -> host, cmd
    clock: dict[str, float] = field(default_factory=dict)

    def spawn(self, name: str, host: str, args: list[str]) -> None:
        cmd = [*self.hosts.exec_prefix(host), sys.executable, "-m", "agents.cli", *args]
        log = log_path(self.run_dir, name)
        env = {"PYTHONPATH": str(Path(__file__).resolve().parents[2]),
               **self.hosts.env_for(self.clock, host)}
        child = procs.start(cmd, log, detached=True, env=env)
        self.children[name] = child
        self.cmds[name] = (host, args)
        self.record.procs[name] = ProcEntry(pid=child.pid, cmd=cmd,
                                            log=str(log.relative_to(self.run_dir)))
        write_pids(self.run_dir, self.record)

    def stop(self) -> dict[str, procs.Exit]:
        """Agents first, then the supervisor (it writes the report), the routers last."""
        return stop_fleet(self.children, grace=3.0, run_dir=self.run_dir)


def _router_args(host: str, one_router: bool, lease_ms: int) -> list[str]:
    args = ["router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}", "--lease-ms", str(lease_ms)]
    if not one_router and host != HOSTS[0]:  # a star of routers around host A's
        args += ["--connect", f"tcp/{host_address(HOSTS[0])}:{ROUTER_PORT}"]
    return args


def _client_args(host: str, one_router: bool, lease_ms: int) -> list[str]:
    router = host_address("A") if one_router else "127.0.0.1"
    return ["--mode", "client", "--connect", f"tcp/{router}:{ROUTER_PORT}",
            "--lease-ms", str(lease_ms)]


async def _wait_port(address: str, port: int, child: Any, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not procs.alive(child):
            raise NetnsError(f"the router at {address} exited at start")
        with contextlib.suppress(OSError):
            _, w = await asyncio.wait_for(asyncio.open_connection(address, port), 0.5)
            w.close()
            return
        await asyncio.sleep(0.05)
    raise NetnsError(f"the router at {address}:{port} did not come up within {timeout:g} s")


def _robots_on(sc: Scenario, host: str) -> list[int]:
    return [rid for k, rid in enumerate(sc.ids) if host_of(k) == host]


def _log_fault(f: _Fleet, kind: str, host: str, detail: str, robots: list[int],
               process: str | None = None, pid: int = 0) -> float:
    t = time.time()
    if process is not None or not robots:
        append_fault(f.run_dir, Fault(t=t, signal=kind, process=process or f"host{host}",  # type: ignore[arg-type]
                                      robot=None, pid=pid, host=host, detail=detail))
    for rid in robots if process is None else []:
        child = f.children.get(f"agent{rid}")
        append_fault(f.run_dir, Fault(t=t, signal=kind, process=f"agent{rid}",  # type: ignore[arg-type]
                                      robot=rid, pid=child.pid if child else 0, host=host,
                                      detail=detail))
    return t


def _apply(f: _Fleet, fault: NetFault, sc: Scenario, start: bool) -> float:
    """Inject (``start``) or undo a fault; log it; return its time."""
    h, robots = fault.host, _robots_on(sc, fault.host)
    if fault.kind == "partition":
        if start:
            f.hosts.partition(h)
            return _log_fault(f, "PARTITION", h, f"partition {fault.length:g} s", robots)
        n = f.hosts.heal(h)
        return _log_fault(f, "HEAL", h, f"partition healed ({n} packets dropped)", robots)
    if fault.kind == "loss":
        if start:
            f.hosts.loss(h, fault.value)
            return _log_fault(f, "LOSS", h, f"loss {fault.value:g}%", robots)
        n = f.hosts.heal(h)
        return _log_fault(f, "HEAL", h, f"loss ended ({n} packets dropped)", robots)
    name = f"router{h}"
    child = f.children.get(name)
    if start:
        if child is None:
            raise NetnsError(f"host {h} runs no router (--one-router runs one on A)")
        t = _log_fault(f, "KILL", h, "router killed", robots, process=name, pid=child.pid)
        child.kill()
        child.wait()
        return t
    host, args = f.cmds[name]
    f.spawn(name, host, args)
    return _log_fault(f, "RESTART", h, "router restarted", robots, process=name,
                      pid=f.children[name].pid)


async def _drill(f: _Fleet, sc: Scenario, faults: list[NetFault], duration: float,
                 lease_ms: int, one_router: bool, quiet: bool) -> dict[str, Any]:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    keys = FleetKeys(sc.fleet)
    watch = _Watch(sc)

    def say(line: str) -> None:
        if not quiet:
            print(f"[drill] {line}", flush=True)

    for h in (["A"] if one_router else list(HOSTS)):
        await _wait_port(host_address(h), ROUTER_PORT, f.children[f"router{h}"], 20.0)
    node = Node(SessionSettings(mode="client", connect=(
        f"tcp/{host_address('A')}:{ROUTER_PORT}",), lease_ms=lease_ms), name="drill")
    await node.open()
    try:
        node.subscribe(f"{keys.prefix}/**/events", watch.on_event)  # each sender's own key
        f.spawn("supervisor", "A", ["supervisor", "--scenario", f.record.scenario,
                                    "--run-dir", str(f.run_dir), "--duration", "0",
                                    *_client_args("A", one_router, lease_ms)])
        for k, rid in enumerate(sc.ids):
            h = host_of(k)
            f.spawn(f"agent{rid}", h, ["agent", "--scenario", f.record.scenario, "--id",
                                       str(rid), *_client_args(h, one_router, lease_ms)])
        say(f"{sc.n} robots on hosts " + ", ".join(
            f"{h}: {_robots_on(sc, h)}" for h in HOSTS))
        deadline = time.monotonic() + START_WAIT
        while len(watch.running) < sc.n:
            dead = [n for n, c in f.children.items() if not procs.alive(c)]
            if dead or time.monotonic() > deadline or stop.is_set():
                raise NetnsError(f"the fleet did not get going (running: "
                                 f"{sorted(watch.running)}; exited: {dead}); see "
                                 f"{f.run_dir / 'logs'}")
            await asyncio.sleep(0.05)
        t_run = time.time()
        say("fleet running; faults from now on")
        actions = sorted([(x.at, True, x) for x in faults] + [
            (x.at + x.length, False, x) for x in faults], key=lambda a: (a[0], a[1]))
        done: list[dict[str, Any]] = []
        end = t_run + max([duration, *(a[0] + 2.0 for a in actions)])
        for at, start, fault in actions:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), max(0.0, t_run + at - time.time()))
            if stop.is_set():
                break
            t = _apply(f, fault, sc, start)
            say(f"{'start' if start else 'end'} {fault.kind} on {fault.host}")
            if start:
                done.append({**asdict(fault), "t_start": t})
            else:
                next(d for d in done if d["kind"] == fault.kind and d["host"] == fault.host
                     and "t_end" not in d)["t_end"] = t
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), max(0.0, end - time.time()))
        return {"t_run": t_run, "t_end": time.time(), "interrupted": stop.is_set(),
                "applied": done}
    finally:
        await node.close()


def run_drill(ref: str, sc: Scenario, runs_dir: Path, *, duration: float,
              faults: list[NetFault], clock: Mapping[str, float] | None = None,
              one_router: bool = False, default_tcp: bool = False,
              quiet: bool = False) -> tuple[int, Path]:
    """Run a fleet across three hosts with ``faults``; return (exit status, run folder).

    Parameters
    ----------
    ref : str
        The scenario reference (file, name, ``chain:N``).
    sc : Scenario
    runs_dir : pathlib.Path
        Where the run folder is made.
    duration : float
        Seconds the fleet runs after it got going (at least until the last fault ended +2).
    faults : list of NetFault
    clock : mapping of str to float, optional
        Clock shift (s) of each host's processes.
    one_router : bool
        One router on host A instead of one per host.
    default_tcp : bool
        Leave the kernel's TCP settings as they are (no 10 ms ``rto_min`` on the hosts'
        routes, no linear retransmission timeouts), as on a LAN nobody tuned.
    quiet : bool
        No progress lines.

    Returns
    -------
    tuple of (int, pathlib.Path)
        0 when every process ran to the end and exited cleanly, 1 if one failed, 130 after
        SIGINT/SIGTERM; the run folder (``drill.json`` holds the measurements).

    Raises
    ------
    NetnsError
        If the hosts cannot be built (missing tool, no permission).
    """
    clock = dict(clock or {})
    check_overlaps(faults)
    check_tools(clock=bool(clock))
    if one_router and any(x.kind == "router" and x.host != "A" for x in faults):
        raise ScenarioError("--one-router: only host A runs a router (router:A@...)")
    if ref.endswith(".toml") and Path(ref).is_file():
        ref = str(Path(ref).resolve())
    lease_ms = sc.lease_ms
    run_dir = new_run_dir(Path(runs_dir), sc.name).resolve()
    point_current(Path(runs_dir), run_dir)
    record = FleetRecord(scenario=ref, fleet=sc.fleet, topology="router",
                         topology_reason="multi-host drill: " + (
                             "one router on host A" if one_router else "one router per host"),
                         endpoint=f"tcp/{host_address('A')}:{ROUTER_PORT}",
                         join=_client_args("A", True, lease_ms), started=time.time(),
                         detached=True)
    old_term = signal.getsignal(signal.SIGTERM)

    def interrupt(signum: int, frame: FrameType | None) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
    hosts = Hosts(rto_min=None if default_tcp else RTO_MIN, thin_linear_timeouts=not default_tcp)
    fleet = _Fleet(hosts, run_dir, record, clock=clock)
    code = 0
    result: dict[str, Any] = {}
    exits: dict[str, procs.Exit] = {}
    namespaces: list[str] = []
    tcp: dict[str, Any] = {}
    try:
        hosts.up()
        namespaces = list(hosts.namespaces())
        tcp = {h: hosts.tcp_settings(h) for h in HOSTS}
        for h, off in clock.items():
            _log_fault(fleet, "CLOCK", h, f"clock {off:+.3f} s", _robots_on(sc, h))
        for h in (["A"] if one_router else list(HOSTS)):
            fleet.spawn(f"router{h}", h, _router_args(h, one_router, lease_ms))
        hosts.enter("hub")  # the observer's session lives in the hub
        result = asyncio.run(_drill(fleet, sc, faults, duration, lease_ms, one_router, quiet))
        for d in result["applied"]:
            d["robots"] = _robots_on(sc, d["host"])
        if result.get("interrupted"):
            code = 130
    except KeyboardInterrupt:
        code = 130
    finally:
        # the cleanup runs to its end: a second Ctrl-C or SIGTERM while the fleet stops (with
        # its own grace periods) must not leave namespaces behind
        old_int = signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            exits = fleet.stop()
            hosts.leave()
        finally:
            hosts.down()
            signal.signal(signal.SIGTERM, old_term)
            signal.signal(signal.SIGINT, old_int)
    bad = {n: e for n, e in exits.items() if not e.ok and not n.startswith("router")}
    if bad and code == 0:
        code = 1
    result["exits"] = {n: {"outcome": e.outcome, "code": e.code} for n, e in exits.items()}
    result["hosts"] = {h: _robots_on(sc, h) for h in HOSTS}
    result["namespaces"] = namespaces
    result["tcp"] = tcp
    result["clock"] = clock
    if "applied" in result and (run_dir / "recording.mcap").exists():
        result["faults"] = measure(run_dir, result["applied"], result["t_end"])
    (run_dir / DRILL_FILE).write_text(json.dumps(result, indent=1, default=str) + "\n")
    if "faults" in result:
        add_fault_timeline(run_dir)  # the report's "Fault timeline"
    return code, run_dir


# ------------------------------------------------------------------------------------ CLI
def add_parser(sub: Any) -> None:
    """The ``clusterspace hosts`` subcommand."""
    p = sub.add_parser("hosts", help="run a fleet across three hosts (network namespaces) "
                       "with network faults")
    p.add_argument("scenario", help="scenario: a .toml file, a shipped name or chain:N/...")
    p.add_argument("--duration", type=float, default=20.0,
                   help="seconds to run once the fleet is going (default 20)")
    p.add_argument("--fault", action="append", default=[], type=_fault_arg,
                   help="KIND:HOST[:VALUE]@AT+LENGTH: partition:C@6+4, loss:B:20@4+6, "
                        "router:B@10+1 (repeatable)")
    p.add_argument("--clock", action="append", default=[], type=_clock_arg,
                   help="HOST=SECONDS: shift that host's clocks, e.g. C=+0.25 (repeatable)")
    p.add_argument("--one-router", action="store_true",
                   help="one router on host A that every process is a client of")
    p.add_argument("--default-tcp", action="store_true",
                   help="leave the kernel's TCP settings (no 10 ms rto_min on the routes, "
                        "no thin-stream linear timeouts)")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"))
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(run=run)


def _fault_arg(text: str) -> NetFault:
    try:
        return parse_fault(text)
    except ScenarioError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _clock_arg(text: str) -> tuple[str, float]:
    try:
        return parse_clock(text)
    except ScenarioError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def run(ns: argparse.Namespace) -> int:
    """Run ``clusterspace hosts``; print where the run folder is."""
    sc = resolve_scenario(ns.scenario)
    try:
        code, run_dir = run_drill(ns.scenario, sc, ns.runs_dir, duration=ns.duration,
                                  faults=list(ns.fault), clock=dict(ns.clock),
                                  one_router=ns.one_router, default_tcp=ns.default_tcp,
                                  quiet=ns.quiet)
    except NetnsError as exc:
        print(f"clusterspace hosts: {exc}", file=sys.stderr)
        return 1
    print(f"run folder: {run_dir}")
    return code
