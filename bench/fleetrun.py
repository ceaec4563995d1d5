"""The scale study's fleets: N agents or N bare zenoh-python robots, started and measured.

:class:`FleetRun` runs one fleet of one configuration (N, peer or router topology, agents or
bare) in phases, so that two fleets can share one measurement window; :func:`run_config` runs
one alone, :func:`run_together` both at once. The window opens once the chain's tail has caught
up with its root (:func:`settled`, :func:`wait_steady`). The measuring itself is
:mod:`bench.harness`'s.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agents.fleet.spawner import FORK_THRESHOLD, Spawner
from agents.scenario.catalog import resolve_scenario
from bench._common import REPO, Proc, ProcGroup, agent_cli, pss_mb, rss_mb, threads_of, wait_port
from bench.harness import (
    Announcer,
    CpuWindow,
    Observer,
    Outcome,
    analyse,
    sigterm_and_time,
    wait_startup,
)
from transport.codec import decode
from transport.config import SessionSettings, free_port
from transport.keys import FleetKeys
from transport.messages import State

__all__ = [
    "BARE",
    "FLEETS",
    "STEADY_MS",
    "STEADY_SHARE",
    "STEADY_SLICE",
    "TOPOLOGIES",
    "FleetRun",
    "check_runtime",
    "fleet_argv",
    "run_config",
    "run_together",
    "settled",
    "wait_steady",
]

TOPOLOGIES = ("peer", "router")
FLEETS = ("agents", "bare")
BARE = Path(__file__).resolve().parent / "_bare.py"
#: After ``--settle``, the window waits until the chain's tail has caught up with its root:
#: the median age of the tail's states (``State.t - src.origin``) over one slice of this many
#: seconds has stopped falling (:func:`settled`). Start-up leaves a chain of agents up to a
#: second behind, and while it catches up every follower publishes faster than its leader
#: (still one state per leader state): a window over that would count the catch-up as
#: extra states and extra CPU.
STEADY_SLICE = 0.5
#: "stopped falling": by at most this share of the slice before, or :data:`STEADY_MS`
STEADY_SHARE = 0.1
STEADY_MS = 10.0


def settled(medians: list[float], share: float = STEADY_SHARE,
            floor_ms: float = STEADY_MS) -> bool:
    """Whether a chain's tail has caught up with its root, given the median age (ms) of its
    states in consecutive slices, oldest first: the last is below the one before by at most
    ``max(floor_ms, share x that one)``. Not before two slices."""
    if len(medians) < 2:
        return False
    before, last = medians[-2], medians[-1]
    return before - last <= max(floor_ms, share * before)


def fleet_argv(fleet: str, sc: Any, ref: str, rid: int, follow: list[int],
               mode_args: list[str], args: argparse.Namespace) -> list[str]:
    """The command line of robot ``rid`` of ``fleet``."""
    lease = ["--lease-ms", str(args.lease_ms)]
    if fleet == "agents":
        return [*agent_cli(), "agent", "--scenario", ref, "--id", str(rid), "--control",
                "periodic", "--rate", str(args.rate), *mode_args, *lease,
                *args.agent_args.split()]
    keys = FleetKeys(sc.fleet)
    return [sys.executable, str(BARE), "--role", "robot", "--prefix", keys.prefix,
            "--id", str(rid), *[a for f in follow for a in ("--follow", str(f))],
            "--rate", str(args.rate), *mode_args, *lease]


class FleetRun:
    """One fleet of one configuration, run in phases, so that two fleets can share one
    measurement window (``--together``): :meth:`start` (router, observer, robots, start-up),
    :meth:`announce` (the trajectory, once a second), :meth:`begin` and :meth:`end` (the
    window), :meth:`stop` (timed shutdown) and :meth:`close` (whatever is left, always)."""

    def __init__(self, n: int, topology: str, fleet: str, args: argparse.Namespace,
                 logs: Path) -> None:
        self.t_begin = time.monotonic()
        self.out = Outcome(n, topology, fleet)
        self.args = args
        self.ref = f"{args.scenario}:{n}"
        self.sc = resolve_scenario(self.ref)
        self.keys = FleetKeys(self.sc.fleet)
        self.env = {"ZENOH_RUNTIME": args.zenoh_runtime} if args.zenoh_runtime else None
        self.group = ProcGroup(logs / f"{fleet}-{topology}{n}")
        self.observer: Observer | None = None
        self.router: Proc | None = None
        self.robots: dict[int, Proc] = {}
        self.window_s = args.window
        self.samples: list[tuple[float, bytes]] = []
        self.w0 = self.w1 = 0.0
        self._announcer: Announcer | None = None
        self._cpu: CpuWindow | None = None
        self._first = 0
        self._scanned = 0  # observer samples looked at by tail_median

    def _robot_env(self, fleet: str) -> dict[str, str] | None:
        """A robot's environment additions: ``--zenoh-runtime``, or for an agent
        ``--agents-runtime`` (its pools only; the bare fleet and the routers keep theirs)."""
        mine = getattr(self.args, "agents_runtime", "")
        if fleet == "agents" and mine:
            return {"ZENOH_RUNTIME": mine}
        return self.env

    @property
    def ready(self) -> bool:
        """Whether the fleet started far enough to be measured."""
        return self.observer is not None and bool(self.robots)

    def start(self) -> None:
        """Start the router (router topology), the observer and every robot, then wait until
        every token and a first state of every robot are seen (or the start-up times out)."""
        args, out, n, group = self.args, self.out, self.out.n, self.group
        port = free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        lease = ["--lease-ms", str(args.lease_ms)]
        if out.topology == "router":
            argv = ([*agent_cli(), "router", "--listen", endpoint] if out.fleet == "agents" else
                    [sys.executable, str(BARE), "--role", "router", "--listen", endpoint])
            self.router = group.spawn("router", [*argv, *lease], env=self.env)
            if not wait_port(port, 20.0):
                out.notes.append("router never listened")
                return
            settings = SessionSettings(mode="client", connect=(endpoint,),
                                       lease_ms=args.lease_ms)
            mode_args = ["--mode", "client", "--connect", endpoint]
        else:
            settings = SessionSettings(listen=(endpoint,), lease_ms=args.lease_ms)
            mode_args = ["--connect", endpoint]
        deps = self.sc.definition.dependencies()
        self.observer = observer = Observer(settings, self.keys)
        if out.fleet == "agents" and (args.spawn == "fork"
                                      or (args.spawn == "auto" and n > FORK_THRESHOLD)):
            # as clusterspace run and start_fleet.sh start a fleet this large
            group.spawner = Spawner(group.log_dir / "spawner.log", cwd=REPO)
            out.notes.append("agents forked by the fork server (agents/fleet/spawner.py)")
        try:
            for i, rid in enumerate(self.sc.ids):
                follow = [self.sc.ids[j] for j in sorted(deps[i] - {i})]
                self.robots[rid] = group.spawn(f"{out.fleet}{rid}", fleet_argv(
                    out.fleet, self.sc, self.ref, rid, follow, mode_args, args),
                    env=self._robot_env(out.fleet))
        finally:
            if group.spawner is not None:
                group.spawner.close()  # the agents run on
                group.spawner = None
        t_last = list(self.robots.values())[-1].started
        out.phases["spawn"] = time.monotonic() - self.t_begin
        t_phase = time.monotonic()
        # ---- start-up: all tokens, and a first state of every robot
        seen = wait_startup(out, observer, group, t_last, args.start_timeout + 0.3 * n)
        out.phases["start-up"] = time.monotonic() - t_phase
        if math.isnan(out.t_tokens) or math.isnan(out.t_states):
            self.window_s = min(args.window, 5.0)
            out.notes.append(f"start-up incomplete after {time.time() - t_last:.0f} s: "
                             f"{out.tokens_seen}/{n} tokens, states of {len(seen)}/{n}; "
                             f"measured over {self.window_s:g} s only")

    def announce(self) -> None:
        """Publish the scenario's trajectory once a second from now on (a supervisor's job)."""
        if self.observer is None:
            return
        self._announcer = Announcer(self.observer.pub, self.sc.trajectory.to_spec())
        self._announcer.start()

    def tail_median(self) -> float | None:
        """The median age (ms) of the chain tail's states that arrived since the last call
        (None: none with provenance)."""
        if self.observer is None:
            return None
        samples = self.observer.samples
        end, tail = len(samples), max(self.sc.ids)
        ages = []
        for _, payload in samples[self._scanned:end]:
            try:
                st = decode(payload, State)
            except ValueError:
                continue
            if st.id == tail and st.src is not None:
                ages.append((st.t - st.src.origin) * 1000.0)
        self._scanned = end
        return statistics.median(ages) if ages else None

    def _pids(self) -> dict[str, int]:
        pids = {p.name: p.pid for p in self.group.procs}
        pids["observer"] = os.getpid()
        return pids

    def begin(self) -> None:
        """Open the measurement window: CPU readings, machine counters, first sample."""
        if self.observer is None:
            return
        self._cpu = CpuWindow(self._pids())
        self._cpu.begin()
        self.w0 = time.time()
        self._first = len(self.observer.samples)

    def end(self) -> None:
        """Close the window: CPU shares, memory and threads, the states it received."""
        out = self.out
        if self.observer is None or self._cpu is None:
            return
        self.w1 = time.time()
        cpu = self._cpu
        cpu.end()
        fleet_procs = list(self.robots.values())
        for p in fleet_procs:
            r, q, th = rss_mb(p.pid), pss_mb(p.pid), threads_of(p.pid)
            if th is not None:
                out.threads.append(th)
            if r is not None:
                out.rss.append(r)
            if q is not None:
                out.pss.append(q)
        if self.router is not None:
            out.router_rss = rss_mb(self.router.pid) or math.nan
        if self._announcer is not None:
            self._announcer.stop()
        out.cpu_fleet = cpu.used([p.name for p in fleet_procs])
        for rid, p in self.robots.items():
            r = cpu.share(p.name)
            if not math.isnan(r):
                out.cpu_s[rid] = r * (self.w1 - self.w0)
        if self.router is not None:
            out.cpu_router = cpu.used(["router"])
        out.cpu_observer = cpu.used(["observer"])
        out.machine_busy = cpu.machine_busy
        out.steal = cpu.steal
        self.samples = list(self.observer.samples[self._first:])

    def stop(self) -> None:
        """SIGTERM the fleet (its router and the observer stay up) and time the exits, then
        the router's."""
        out = self.out
        t_phase = time.monotonic()
        fleet_procs = list(self.robots.values())
        exited, out.alive_after_grace = sigterm_and_time(fleet_procs, self.args.stop_timeout)
        out.terminated = len(fleet_procs)
        out.exit_s = sorted(exited.values())
        if self.router is not None:
            r_exit, _ = sigterm_and_time([self.router], self.args.stop_timeout)
            out.router_exit_s = r_exit.get("router", math.inf)
        out.phases["stop"] = time.monotonic() - t_phase

    def close(self) -> Outcome:
        """Stop whatever still runs (on every exit path), then analyse the window."""
        out = self.out
        if self._announcer is not None:
            self._announcer.stop()
        try:
            if self.group.spawner is not None:  # start() was cut short while spawning
                self.group.spawner.close()
                self.group.spawner = None
            if self.observer is not None:
                t_phase = time.monotonic()
                self.observer.close()
                out.phases["observer close"] = time.monotonic() - t_phase
        finally:
            # the fleet and the router had their --stop-timeout in stop() (unless something
            # failed before): kill what is left at once
            self.group.stop_all(timeout=1.0 if out.terminated else self.args.stop_timeout)
            out.stragglers = list(self.group.stragglers)
            out.bad_exits = self.group.bad_exits()
        analyse(out, self.sc.ids, self.samples, self.w0, self.w1)
        out.elapsed = time.monotonic() - self.t_begin
        return out


def wait_steady(runs: list[FleetRun], limit: float) -> None:
    """Wait up to ``limit`` s until the chain of every run has caught up (:func:`settled`,
    slices of :data:`STEADY_SLICE` s); record the wait in each outcome's phases, and a note
    for a chain still catching up when the wait ends. A fleet that is not a chain
    (``--scenario potential``) is not waited for; a chain whose tail sent no state with
    provenance in a slice is not steady yet."""
    t0 = time.monotonic()
    medians: dict[int, list[float]] = {i: [] for i in range(len(runs))}
    for run in runs:
        run.tail_median()  # (start the slices now)
    pending = {i for i, run in enumerate(runs) if run.args.scenario == "chain"}
    while pending and time.monotonic() - t0 < limit:
        time.sleep(STEADY_SLICE)
        for i in sorted(pending):
            m = runs[i].tail_median()
            if m is None:
                continue
            medians[i].append(m)
            if settled(medians[i]):
                pending.discard(i)
    waited = time.monotonic() - t0
    for i, run in enumerate(runs):
        run.out.phases["steady"] = waited
        if i in pending:
            ages = " -> ".join(f"{m:.0f}" for m in medians[i][-4:])
            run.out.notes.append(
                f"the chain's tail was still catching up after {waited:.1f} s more "
                f"(median age per {STEADY_SLICE:g} s, ms: {ages}): its rates and CPU "
                "include the catch-up")


def run_config(n: int, topology: str, fleet: str, args: argparse.Namespace,
               logs: Path) -> Outcome:
    """Start N robots of ``fleet`` (and a router), measure, stop everything."""
    run = FleetRun(n, topology, fleet, args, logs)
    try:
        run.start()
        if run.ready:
            run.announce()
            time.sleep(args.settle)
            wait_steady([run], args.steady_max)
            run.begin()
            time.sleep(run.window_s)
            run.end()
            run.stop()
    finally:
        out = run.close()
    return out


def run_together(n: int, args: argparse.Namespace, logs: Path) -> list[Outcome]:
    """Both fleets at once, each through its own router, measured over the same window: the
    machine's speed, which drifts between two windows run one after the other, is then the
    same for both. The bare fleet starts first; both are stopped one after the other."""
    runs = [FleetRun(n, "router", fleet, args, logs) for fleet in ("bare", "agents")]
    try:
        for run in runs:
            run.start()
        live = [run for run in runs if run.ready]
        if len(live) == len(runs):
            for run in live:
                run.announce()
            time.sleep(args.settle)
            wait_steady(live, args.steady_max)
            for run in live:
                run.begin()
            time.sleep(min(run.window_s for run in live))
            for run in live:
                run.end()
            for run in live:
                run.stop()
        else:
            for run in live:
                run.out.notes.append("not measured: the other fleet did not start")
    finally:
        outs: list[Outcome] = []
        try:
            if all(run.w1 > 0 for run in runs):
                short = min(run.window_s for run in runs)
                for run in runs:
                    run.out.notes.append(
                        f"measured in one {short:g} s window with the other fleet "
                        "(--together); 'CPU observer' is this process's, both observers'")
        finally:
            def closer(r: FleetRun) -> Callable[[], None]:
                return lambda: outs.append(r.close())

            with contextlib.ExitStack() as stack:  # every run is closed, even if one fails
                for run in runs:
                    stack.callback(closer(run))
    outs.sort(key=lambda o: o.fleet != "bare")
    return outs


def check_runtime(spec: str) -> str | None:
    """Open and close one Zenoh session with ``ZENOH_RUNTIME=spec``; the error, or None."""
    try:
        res = subprocess.run([sys.executable, str(BARE), "--role", "check"], cwd=REPO,
                             env=dict(os.environ, ZENOH_RUNTIME=spec), capture_output=True,
                             text=True, timeout=30)
    except subprocess.TimeoutExpired:
        return "a session with it did not open and close within 30 s"
    if res.returncode != 0:
        return (res.stdout + res.stderr).strip()[-600:] or f"exit code {res.returncode}"
    return None
