"""Starting a fleet's processes, and driving a running fleet: kill or restart one, stop it.

:func:`plan_fleet` chooses the topology (an embedded peer mesh seeded by the supervisor, or a
Zenoh router with every process its client: above :data:`ROUTER_THRESHOLD` robots, or when
asked) and the session flags of each process; :func:`start_fleet` starts the processes and
writes ``pids.json``. Both ``clusterspace run`` (in the foreground, :mod:`agents.fleet.run`) and
``clusterspace fleet start`` (detached, behind ``launch_scripts/start_fleet.sh``) use them.

 A secure fleet (``--secure [DIR]``) is always a router with clients over ``tls/``: when no
keys folder is given, :func:`start_fleet` issues throw-away keys into the run folder
(``keys/``), and it writes the router's configuration with the access rules in force to
``access.json5`` (:data:`transport.security.ACCESS_FILE`) and starts the router with it.

:func:`kill_process`, :func:`restart_process` and :func:`stop_background` (behind
``kill_agent.sh``, ``restart_agent.sh`` and ``stop_fleet.sh``) work on any run folder, however
its fleet was started; kills and restarts are logged in ``faults.jsonl``.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from agents.core import procs
from agents.fleet.spawner import FORK_THRESHOLD, Spawner, SpawnError
from agents.fleet.topology import ROUTER_THRESHOLD
from agents.runs.rundir import (
    Fault,
    FleetRecord,
    ProcEntry,
    RunDirError,
    Topology,
    append_fault,
    log_path,
    new_run_dir,
    point_current,
    process_name,
    read_pids,
    robot_of,
    write_pids,
)
from agents.scenario.spec import Scenario
from transport.config import DEFAULT_LISTEN, DEFAULT_SECURE_LISTEN, SessionSettings, free_port
from transport.exceptions import ConfigError
from transport.security import ACCESS_FILE, router_config, tls_files, write_router_config

__all__ = [
    "KEYS_DIR",
    "PENDING_KEYS",
    "ROUTER_THRESHOLD",
    "ROUTER_WAIT",
    "SIGNALS",
    "SUPERVISOR_GRACE",
    "Fleet",
    "FleetError",
    "Plan",
    "TopologyChoice",
    "kill_process",
    "plan_fleet",
    "restart_process",
    "start_background",
    "start_fleet",
    "stop_background",
    "stop_fleet",
]


#: Longest wait (s) for a fleet's router to accept connections before the rest starts.
ROUTER_WAIT = 20.0

#: The supervisor also closes the recording and writes the report (reference run, plots).
SUPERVISOR_GRACE = 120.0

#: Signals kill_agent.sh accepts.
SIGNALS: dict[str, signal.Signals] = {
    "KILL": signal.SIGKILL, "STOP": signal.SIGSTOP, "TERM": signal.SIGTERM,
    "CONT": signal.SIGCONT, "INT": signal.SIGINT}

#: Placeholder keys folder of a secure fleet whose throw-away keys :func:`start_fleet` issues
#: into the run folder (``--secure`` without DIR); never a real folder.
PENDING_KEYS = Path("/nonexistent/clusterspace-pending-keys")

#: Folder of a run's throw-away keys, inside the run folder.
KEYS_DIR = "keys"

#: What the user asked for: ``"auto"`` (router above :data:`ROUTER_THRESHOLD` robots),
#: ``"peer"`` (``--peer``: always the mesh) or ``"router"`` (``--router``).
TopologyChoice = Literal["auto", "peer", "router"]


class FleetError(RuntimeError):
    """A fleet cannot be started or driven (a process is missing, not running, ...)."""


# ------------------------------------------------------------------------------------ plan
@dataclass
class Plan:
    """How a fleet's processes connect.

    Attributes
    ----------
    topology : {"peer", "router"}
        The topology.
    reason : str
        Why it was chosen, for the user.
    endpoint : str
        The endpoint other processes join through.
    join : list of str
        Session flags that join the fleet (``--connect ENDPOINT``, plus ``--mode client``
        for a router).
    seed : SessionSettings
        The supervisor's settings (in a mesh it listens on ``endpoint``).
    member : SessionSettings
        The controller's and agents' settings.
    router : SessionSettings or None
        Settings of the router process to start, or None (mesh, or a router of the user's).

    A secure plan whose keys are :data:`PENDING_KEYS` gets its real keys folder from
    :func:`start_fleet` (the settings above are replaced in place).
    """

    topology: Topology
    reason: str
    endpoint: str
    join: list[str]
    seed: SessionSettings
    member: SessionSettings
    router: SessionSettings | None = None


_PORT_RE = re.compile(r"^(?P<head>[a-z][a-z0-9+-]*/(?P<host>\[[^\]]+\]|[^:/?#]+)):(?P<port>\d+)"
                      r"(?P<tail>.*)$")


def _concrete(endpoint: str) -> str:
    """``endpoint`` with port 0 replaced by a port that is free now on its host."""
    m = _PORT_RE.match(endpoint)
    if m is None or int(m["port"]) != 0:
        return endpoint
    host = m["host"].strip("[]")
    port = free_port("" if host in ("0.0.0.0", "::") else host)
    return f"{m['head']}:{port}{m['tail']}"


def _local(endpoint: str) -> str:
    """An endpoint local processes can connect to (a wildcard host becomes loopback)."""
    return (endpoint.replace("/0.0.0.0:", "/127.0.0.1:", 1)
            .replace("/[::]:", "/[::1]:", 1))


def plan_fleet(n: int, settings: SessionSettings, choice: TopologyChoice = "auto") -> Plan:
    """Choose the topology of an ``n``-robot fleet and each process's session settings.

    Parameters
    ----------
    n : int
        Number of robots.
    settings : SessionSettings
        The user's session flags. ``--mode peer`` (default): ``--listen`` is the supervisor's
        seed (or the router's endpoint), a free loopback port by default; ``--connect``
        endpoints are added to every process. ``--mode client --connect ENDPOINT``: every
        process is a client of that (the user's) router. ``--config``, ``--lease-ms`` and
        ``--multicast`` go to every process.
    choice : {"auto", "peer", "router"}, default "auto"
        ``"auto"`` starts a router above :data:`ROUTER_THRESHOLD` robots.

    Returns
    -------
    Plan
        The plan.

    Secure settings (``settings.secure``) always give a router: ``mode="router"`` (its
    ``listen`` endpoints, ``tls/127.0.0.1:0`` by default) starts one, ``mode="client"``
    joins the user's.

    Raises
    ------
    ConfigError
        For contradictory flags (``--mode router``, ``--mode client`` without ``--connect``
        or with ``--peer``, ``--secure`` with ``--peer``).
    """
    if settings.secure is not None:
        if choice == "peer":
            raise ConfigError("--peer: a secure fleet is a router and its clients (peer links "
                              "would bypass the router's access rules)")
        if settings.mode == "router":
            listen = tuple(_concrete(e) for e in settings.listen) or (
                _concrete(DEFAULT_SECURE_LISTEN[0]),)
            endpoint = _local(listen[0])
            router = replace(settings, listen=listen, identity=None)
            client = replace(settings, mode="client", connect=(endpoint,), listen=(),
                             identity=None)
            return Plan("router", "--secure: every process is a client of a router that "
                        "enforces the fleet's access rules", endpoint,
                        ["--mode", "client", "--connect", endpoint], client, client, router)
    if settings.mode == "router":
        raise ConfigError("--mode router: a fleet's processes are peers or clients; "
                          "use --router to start a router for them")
    if settings.mode == "client":
        if not settings.connect:
            raise ConfigError("--mode client: needs --connect ENDPOINT (the router to join)")
        if choice == "peer":
            raise ConfigError("--peer: cannot be combined with --mode client")
        client = replace(settings, listen=())
        endpoint = settings.connect[0]
        return Plan("router", f"--mode client: every process is a client of the router at "
                    f"{', '.join(settings.connect)}", endpoint,
                    ["--mode", "client", *(a for c in settings.connect for a in ("--connect", c))],
                    client, client)
    listen = tuple(_concrete(e) for e in settings.listen) or (_concrete(DEFAULT_LISTEN[0]),)
    endpoint = _local(listen[0])
    if choice == "router":
        topology: Topology = "router"
        reason = "--router given"
    elif choice == "peer":
        topology, reason = "peer", "--peer given"
    elif n > ROUTER_THRESHOLD:
        topology = "router"
        reason = (f"{n} robots > {ROUTER_THRESHOLD}: one router is much cheaper than a full "
                  "mesh of peers; --peer forces the mesh")
    else:
        topology = "peer"
        reason = f"{n} robots <= {ROUTER_THRESHOLD}; --router starts a router"
    if topology == "router":
        router = replace(settings, mode="router", listen=listen)
        client = replace(settings, mode="client", connect=(endpoint,), listen=())
        return Plan("router", reason, endpoint, ["--mode", "client", "--connect", endpoint],
                    client, client, router)
    seed = replace(settings, listen=listen)
    member = replace(settings, connect=(endpoint, *settings.connect), listen=DEFAULT_LISTEN)
    return Plan("peer", reason, endpoint, ["--connect", endpoint], seed, member)


# ----------------------------------------------------------------------------------- start
def _cli() -> list[str]:
    return [sys.executable, "-m", "agents.cli"]


@dataclass
class Fleet:
    """The processes :func:`start_fleet` started.

    Attributes
    ----------
    run_dir : pathlib.Path
        The run folder.
    record : FleetRecord
        What was written to ``pids.json``.
    children : dict of str to procs.Child
        The processes by name, in start order (a :class:`subprocess.Popen`, or an agent
        forked by :mod:`agents.fleet.spawner`).
    spawn_reason : str
        How the agents were started, and why.
    """

    run_dir: Path
    record: FleetRecord
    children: dict[str, procs.Child] = field(default_factory=dict)
    #: how the agents were started, and why (forked from the fork server or one by one)
    spawn_reason: str = "agents started one by one"

    def handles(self) -> dict[str, procs.Handle]:
        """Every process of the fleet now, from ``pids.json``: a child where the pid is still
        the one we started, else the pid (a process restarted by ``restart_agent.sh``)."""
        try:
            record = read_pids(self.run_dir)
        except RunDirError:
            record = self.record
        out: dict[str, procs.Handle] = {}
        for name, entry in record.procs.items():
            child = self.children.get(name)
            out[name] = child if child is not None and child.pid == entry.pid else entry.pid
        return out


def _wait_listening(endpoint: str, proc: procs.Child, timeout: float) -> bool:
    m = _PORT_RE.match(endpoint)
    if m is None or not m["head"].startswith(("tcp/", "tls/")):  # TLS: probe its TCP port
        return True  # nothing to probe; clients retry anyway
    host, port = m["host"].strip("[]"), int(m["port"])
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return True
        time.sleep(0.05)
    return False


def start_fleet(ref: str, sc: Scenario, run_dir: Path, plan: Plan, *, detached: bool,
                duration: float | None = None, control_mode: str | None = None,
                agent_args: list[str] | None = None, view_port: int | None = None) -> Fleet:
    """Start the router (if the plan has one), the supervisor, the controller (if the
    definition needs one), a stand-in ROS 2 robot (``ros2sim<ID>``) for every robot whose
    base says ``standin = true``, one agent per robot and, with ``view_port``, the Foxglove
    viewer (``clusterspace view``, process ``viewer``); write ``pids.json``; return at once.

    Parameters
    ----------
    ref : str
        Scenario reference handed to every process.
    sc : Scenario
        The scenario.
    run_dir : pathlib.Path
        The run folder (from :func:`agents.runs.rundir.new_run_dir`).
    plan : Plan
        From :func:`plan_fleet`.
    detached : bool
        Start the processes in their own sessions (a background fleet).
    duration : float, optional
        The supervisor's ``--duration`` (0: until stopped).
    control_mode : str, optional
        The agents' ``--control``.
    agent_args : list of str, optional
        More agent flags (link impairment).
    view_port : int, optional
        Start the viewer on this WebSocket port (0: any free port, see its log).

    Returns
    -------
    Fleet
        The started processes.

    Raises
    ------
    FleetError
        If the router does not come up (it is stopped again).
    """
    run_dir = Path(run_dir).resolve()  # command lines that work from any folder (restarts)
    if plan.member.secure is not None and any(b.standin for b in sc.bases):
        raise FleetError("stand-in ROS 2 robots (standin = true in [bases]) do not run in a "
                         "secure fleet: they have no certificate")
    _secure_plan(sc, run_dir, plan)
    if ref.endswith(".toml") and Path(ref).is_file():
        ref = str(Path(ref).resolve())
    record = FleetRecord(scenario=ref, fleet=sc.fleet, topology=plan.topology,
                         topology_reason=plan.reason, endpoint=plan.endpoint, join=plan.join,
                         started=time.time(), detached=detached)
    fleet = Fleet(run_dir=run_dir, record=record)
    spawner: Spawner | None = None
    if sc.n > FORK_THRESHOLD:
        try:
            spawner = Spawner(log_path(run_dir, "spawner"))
            fleet.spawn_reason = (f"agents forked from one process that imported their code "
                                  f"({sc.n} robots > {FORK_THRESHOLD})")
        except (SpawnError, OSError) as exc:
            fleet.spawn_reason = f"agents started one by one (no fork server: {exc})"

    def spawn(name: str, cmd: list[str], own_session: bool = detached) -> None:
        log = log_path(run_dir, name)
        cli = _cli()
        child: procs.Child | None = None
        if spawner is not None and cmd[len(cli):len(cli) + 1] == ["agent"]:
            try:
                child = spawner.start(cmd[len(cli):], log, session=own_session)
            except SpawnError as exc:  # (it says why) this one starts on its own instead
                if "on their own, first" not in fleet.spawn_reason:  # (said once)
                    fleet.spawn_reason += f"; some started on their own, first {name}: {exc}"
        fleet.children[name] = child or procs.start(cmd, log, detached=own_session)
        # the command line is the exec one even for a forked agent: a restart execs it
        record.procs[name] = ProcEntry(pid=fleet.children[name].pid, cmd=cmd,
                                       log=str(log.relative_to(run_dir)))

    try:
        if plan.router is not None:
            # its own session even under `run`: a Ctrl-C must not take it down before the others
            spawn("router", [*_cli(), "router", *plan.router.to_argv()], own_session=True)
            write_pids(run_dir, record)
            if not _wait_listening(plan.endpoint, fleet.children["router"], ROUTER_WAIT):
                procs.stop({"router": fleet.children["router"]})
                raise FleetError(f"the router did not come up on {plan.endpoint} within "
                                 f"{ROUTER_WAIT:g} s; see {log_path(run_dir, 'router')}")
        cmd = [*_cli(), "supervisor", "--scenario", ref, "--run-dir", str(run_dir),
               *plan.seed.to_argv()]
        if duration is not None:
            cmd += ["--duration", str(duration)]
        spawn("supervisor", cmd)
        if sc.centralized:
            spawn("controller", [*_cli(), "controller", "--scenario", ref, *plan.member.to_argv()])
        for i, rid in enumerate(sc.ids):  # stand-in ROS 2 robots first: their agents wait
            if sc.base_of(i).standin:
                from agents.bases.standin import standin_command

                spawn(f"ros2sim{rid}", [*_cli(), *standin_command(ref, rid),
                                        *plan.member.to_argv()])
        for rid in sc.ids:
            cmd = [*_cli(), "agent", "--scenario", ref, "--id", str(rid), *plan.member.to_argv()]
            if control_mode:
                cmd += ["--control", control_mode]
            spawn(f"agent{rid}", [*cmd, *(agent_args or [])])
        if view_port is not None:
            spawn("viewer", [*_cli(), "view", ref, *plan.join, "--port", str(view_port)])
        write_pids(run_dir, record)
    except BaseException:  # Ctrl-C or a failed start half-way: stop what was started
        procs.stop(dict(reversed(fleet.children.items())), grace=1.0)
        raise
    finally:
        if spawner is not None:
            spawner.close()  # the agents it forked run on
    return fleet


def _secure_plan(sc: Scenario, run_dir: Path, plan: Plan) -> None:
    """For a secure plan: issue throw-away keys into ``run_dir/keys`` if it has none yet,
    and give its router the configuration with the access rules (``access.json5``)."""
    if plan.member.secure is None:
        return
    from agents.fleet.certs import issue_fleet, scenario_access

    keys = plan.member.secure
    if keys == PENDING_KEYS:
        keys = run_dir / KEYS_DIR
        issue_fleet(sc, keys)
        plan.seed = replace(plan.seed, secure=keys)
        plan.member = replace(plan.member, secure=keys)
        if plan.router is not None:
            plan.router = replace(plan.router, secure=keys)
    if "--secure" not in plan.join:
        plan.join = [*plan.join, "--secure", str(keys)]
    if plan.router is not None:
        conf = router_config(scenario_access(sc), tls_files(keys, "router"), plan.router.listen)
        path = write_router_config(run_dir / ACCESS_FILE, conf)
        plan.router = replace(plan.router, config_file=path)


def stop_fleet(handles: Mapping[str, procs.Handle], *, grace: float = procs.STOP_GRACE,
               tick: Callable[[], None] | None = None) -> dict[str, procs.Exit]:
    """Stop a fleet in order: agents and controller, then the supervisor (which closes the
    recording and writes the report, so it gets :data:`SUPERVISOR_GRACE`), the router last.

    Parameters
    ----------
    handles : mapping of str to Popen or int
        The processes by name.
    grace : float
        Grace of the agents, the controller and the router.
    tick : callable, optional
        Called while waiting (see :func:`agents.core.procs.stop`).

    Returns
    -------
    dict of str to Exit
        How each process ended.
    """
    last = ("supervisor", "router")
    out = procs.stop({k: h for k, h in handles.items() if k not in last}, grace, tick=tick)
    if "supervisor" in handles:
        out.update(procs.stop({"supervisor": handles["supervisor"]}, SUPERVISOR_GRACE,
                              tick=tick))
    if "router" in handles:
        out.update(procs.stop({"router": handles["router"]}, grace, tick=tick))
    return out


def start_background(ref: str, sc: Scenario, runs_dir: Path, *, control_mode: str | None = None,
                     agent_args: list[str] | None = None,
                     settings: SessionSettings | None = None,
                     topology: TopologyChoice = "auto", view_port: int | None = None) -> Path:
    """Start a fleet detached (``fleet start``, ``start_fleet.sh``); return its run folder,
    which ``runs/current`` then points at. The supervisor runs until stopped; ``view_port``
    also starts the viewer (see :func:`start_fleet`)."""
    plan = plan_fleet(sc.n, settings or SessionSettings(lease_ms=sc.lease_ms), topology)
    run_dir = new_run_dir(runs_dir, sc.name)
    start_fleet(ref, sc, run_dir, plan, detached=True, duration=0.0, control_mode=control_mode,
                agent_args=agent_args, view_port=view_port)
    point_current(runs_dir, run_dir)
    return run_dir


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
    return stop_fleet({name: e.pid for name, e in record.procs.items()}, grace=timeout)
