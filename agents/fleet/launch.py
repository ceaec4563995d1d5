"""Starting a fleet's processes from a plan, and stopping the ones a run started.

:func:`start_fleet` starts the router, supervisor, controller, stand-in robots, agents (forked
by :mod:`agents.fleet.spawner` in a large fleet) and viewer, and writes ``pids.json``. Both
``clusterspace run`` (in the foreground, :mod:`agents.fleet.run`) and ``clusterspace fleet
start`` (detached, behind ``launch_scripts/start_fleet.sh``) use it.

A secure fleet (``--secure [DIR]``) is always a router with clients over ``tls/``: when no
keys folder is given, :func:`start_fleet` issues throw-away keys into the run folder
(``keys/``), writes the router's configuration with the access rules in force to
``access.json5`` (:data:`transport.security.ACCESS_FILE`) and starts the router with it.
"""

from __future__ import annotations

import socket
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from agents.core import procs
from agents.fleet.plan import (
    ENDPOINT_RE,
    KEYS_DIR,
    PENDING_KEYS,
    FleetError,
    Plan,
    TopologyChoice,
    plan_fleet,
)
from agents.fleet.spawner import FORK_THRESHOLD, Spawner, SpawnError
from agents.runs.markers import READY, mark_stopping
from agents.runs.rundir import (
    FleetRecord,
    ProcEntry,
    RunDirError,
    log_path,
    new_run_dir,
    point_current,
    read_pids,
    write_pids,
)
from agents.scenario.spec import Scenario
from transport.config import SessionSettings
from transport.security import ACCESS_FILE, router_config, tls_files, write_router_config

__all__ = [
    "AGENT_NICE",
    "ROUTER_WAIT",
    "STAGGER_GAP",
    "STAGGER_WAVE",
    "SUPERVISOR_GRACE",
    "SUPERVISOR_WAIT",
    "Fleet",
    "start_background",
    "start_fleet",
    "stop_fleet",
]


#: Longest wait (s) for a fleet's router to accept connections before the rest starts.
ROUTER_WAIT = 20.0

#: Niceness of the agents of a fleet with a router (a large one). The router forwards every
#: state and the supervisor records every one: on a machine the fleet saturates, fair
#: scheduling gave each of them the share of one agent among hundreds, the router's queues
#: stalled, links closed and the fleet went dark (issue 27, BENCHMARKS.md). Below them, the
#: agents take what the two leave. It is not enough on a saturated machine (chain:200 at 20 Hz
#: held once at 10 and went dark the next time; chain:250 at 19 went dark with the router
#: 0.8% busy, blocked on agents too starved to read their sockets): a fleet the machine cannot
#: hold runs at a rate it holds unless told otherwise (agents.fleet.capacity).
AGENT_NICE = 10

#: Longest wait (s) for the supervisor of a fleet with a router to listen before its agents
#: start; it then starts them anyway, with a warning.
SUPERVISOR_WAIT = 30.0

#: The agents of a fleet with a router start in waves of this many, STAGGER_GAP s apart.
#: Started at once, 200 of them outran the supervisor's own start-up on two cores: it had
#: not declared its subscriptions when they all declared theirs, and never caught up (issue
#: 27, BENCHMARKS.md).
STAGGER_WAVE = 25
STAGGER_GAP = 0.5

#: The supervisor also closes the recording and writes the report (reference run, plots).
SUPERVISOR_GRACE = 120.0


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
    m = ENDPOINT_RE.match(endpoint)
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


def _wait_supervisor(run_dir: Path, proc: procs.Child, timeout: float) -> None:
    """Wait until the supervisor listens (:func:`agents.runs.markers.mark_ready`), exits or
    ``timeout`` s pass; say so on stderr in the last two cases."""
    deadline = time.monotonic() + timeout
    while not (run_dir / READY).exists():
        if proc.poll() is not None or time.monotonic() > deadline:
            why = "exited" if proc.poll() is not None else f"did not listen within {timeout:g} s"
            print(f"warning: the supervisor {why}; starting the agents anyway (see "
                  f"{log_path(run_dir, 'supervisor')})", file=sys.stderr)
            return
        time.sleep(0.05)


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
        if plan.router is not None:
            _wait_supervisor(run_dir, fleet.children["supervisor"], SUPERVISOR_WAIT)
        for i, rid in enumerate(sc.ids):  # stand-in ROS 2 robots first: their agents wait
            if sc.base_of(i).standin:
                from agents.bases.standin import standin_command

                spawn(f"ros2sim{rid}", [*_cli(), *standin_command(ref, rid),
                                        *plan.member.to_argv()])
        for k, rid in enumerate(sc.ids):
            if plan.router is not None and k and k % STAGGER_WAVE == 0:
                time.sleep(STAGGER_GAP)
            cmd = [*_cli(), "agent", "--scenario", ref, "--id", str(rid), *plan.member.to_argv()]
            if control_mode:
                cmd += ["--control", control_mode]
            if plan.router is not None:
                cmd += ["--nice", str(AGENT_NICE)]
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
               tick: Callable[[], None] | None = None,
               run_dir: Path | None = None) -> dict[str, procs.Exit]:
    """Stop a fleet in order: agents and controller, then the supervisor (which closes the
    recording and writes the report, so it gets :data:`SUPERVISOR_GRACE`), the routers last
    (``router``, or one per host: ``routerA``, ...).

    Parameters
    ----------
    handles : mapping of str to Popen or int
        The processes by name.
    grace : float
        Grace of the agents, the controller and the router.
    tick : callable, optional
        Called while waiting (see :func:`agents.core.procs.stop`).
    run_dir : Path, optional
        The fleet's run folder: the stop is marked there first
        (:func:`agents.runs.markers.mark_stopping`), so the report ends where it began.

    Returns
    -------
    dict of str to Exit
        How each process ended.
    """
    if run_dir is not None:
        mark_stopping(run_dir)
    routers = {k: h for k, h in handles.items() if k.startswith("router")}
    rest = {k: h for k, h in handles.items() if k not in routers and k != "supervisor"}
    out = procs.stop(rest, grace, tick=tick)
    if "supervisor" in handles:
        out.update(procs.stop({"supervisor": handles["supervisor"]}, SUPERVISOR_GRACE,
                              tick=tick))
    out.update(procs.stop(routers, grace, tick=tick))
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
