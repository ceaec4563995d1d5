"""How a fleet of N agent processes at 20 Hz behaves on this machine, next to a bare fleet of
plain zenoh-python processes doing the same Zenoh traffic: CPU, memory, delivery, information
age, start-up and shutdown, with the ratios agents / bare measured side by side in one run.

Run from the repository root::

    .venv/bin/python bench/scale.py                   # N = 10, 50, 100; peer and router; ~6 min
    .venv/bin/python bench/scale.py --sizes 10 --window 4 --topologies router
    .venv/bin/python bench/scale.py --sizes 100,150,200 --topologies router --keep-logs /tmp/s
    .venv/bin/python bench/scale.py --zenoh-runtime '(app: (worker_threads: 1))'
    .venv/bin/python bench/scale.py --sizes 50 --together     # one window for both fleets

For each N (sizes in order), each topology and each fleet (the bare fleet first, then the
agents, back to back; with ``--together`` both fleets run at the same time, each through its
own router, and are measured over one shared window, so that the machine's speed, which drifts
between two windows a minute apart, is the same for both):

- **peer**: every process ``--connect``s to the seed, which is the observer in this process
  (a Zenoh peer listening on a loopback port); gossip forms the mesh.
- **router**: a Zenoh router on a loopback port (``python -m agents.cli router`` for the
  agents, a plain zenoh-python router, ``bench/_bare.py --role router``, for the bare fleet);
  the fleet and the observer are clients of it.
- **agents**: ``agent --scenario chain:N --id K --control periodic --rate R`` for every robot:
  robot k follows robot k-1, subscribes to its state, the trajectory, shape and clock keys,
  declares a liveliness token and watches the fleet's tokens.
- **bare**: ``bench/_bare.py --role robot`` for every robot: no project code, the same keys,
  the same subscriptions and token, a State-sized msgpack payload (with the provenance of the
  leader state it heard last) at the same rate, a stats event every 2 s, the same lease and
  session configuration. It is the floor: what the Zenoh traffic alone costs.

Once every token is seen, the observer publishes the scenario's trajectory once a second (as a
supervisor would), so the leader agent moves. No supervisor runs (its MCAP recording of every
message would dominate the load). ``--zenoh-runtime`` sets ``ZENOH_RUNTIME`` (Zenoh's thread
pools, a RON string) for every process of both fleets and their routers, not for the observer.

Measured, per configuration:

- start-up: from the spawn of the last process until the observer has seen all N liveliness
  tokens, and until it has seen a first state of every robot;
- over a ``--window`` s window (after ``--settle`` s, and once the chain's tail has caught up
  with its root, at most ``--steady-max`` s more: :func:`settled`): CPU share = sum of the
  processes' CPU time (``/proc/<pid>/stat``) / (wall time x cores), for the fleet, its
  router and this observer process, and the whole machine's busy share from ``/proc/stat``
  (other work on a shared VM shows up there), with the host's steal time in it (the VM's
  CPUs ready to run while the host ran something else); CPU per control step = a process's
  CPU time / the states it published in the window (median over the fleet);
- threads, RSS (``VmRSS``) and PSS (``Pss`` from ``smaps_rollup``: shared library pages split
  between the processes that map them) per process at the end of the window;
- share of states delivered to the observer (distinct sequence numbers received against the
  span of sequence numbers of each robot in the window) and each robot's publish rate;
- delivery latency (observer receive time - ``State.t``), per-hop information age (a
  follower's ``State.t`` - send time of the leader state it used, from ``State.src``) and the
  age at the end of the chain (``State.t - src.origin`` of robot N), p50/p99 in ms;
- shutdown: SIGTERM to every fleet process at once (the router and the observer stay up), the
  time until each exits, and how many still run 2 s after it; then the router's own time.

Progress goes to stderr, the tables to stdout: one table per N and topology with the two
fleets side by side, then the aims of issue #8 with "met" / "not met". Every process is stopped
on every exit path (SIGTERM, then SIGKILL for those still running after ``--stop-timeout``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import zenoh

from agents.fleet.spawner import FORK_THRESHOLD, Spawner
from agents.scenario.catalog import resolve_scenario
from bench._common import (
    REPO,
    Proc,
    ProcGroup,
    agent_cli,
    cpu_seconds,
    exit_on_signals,
    fmt,
    free_port,
    machine_cpu,
    machine_steal,
    percentile,
    print_machine,
    rss_mb,
    table,
    wait_port,
)
from transport.codec import decode, encode
from transport.config import SessionSettings, build_config
from transport.keys import FleetKeys
from transport.messages import State, TrajectoryMsg

TOPOLOGIES = ("peer", "router")
FLEETS = ("agents", "bare")
BARE = Path(__file__).resolve().parent / "_bare.py"
#: "exits within this long of SIGTERM" (issue #8)
EXIT_GRACE_S = 2.0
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


def threads_of(pid: int) -> int | None:
    """Number of threads of ``pid``."""
    try:
        for ln in Path(f"/proc/{pid}/status").read_text().splitlines():
            if ln.startswith("Threads:"):
                return int(ln.split()[1])
    except OSError:
        return None
    return None


def pss_mb(pid: int) -> float | None:
    """Proportional set size of ``pid`` in MB, from ``/proc/<pid>/smaps_rollup``."""
    try:
        for ln in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if ln.startswith("Pss:"):
                return int(ln.split()[1]) / 1024.0
    except OSError:
        return None
    return None


@dataclass
class Outcome:
    """Everything measured in one configuration (one fleet, one topology, one N)."""

    n: int
    topology: str
    fleet: str
    t_tokens: float = math.nan  # s from the last spawn until all N tokens were seen
    t_states: float = math.nan  # s from the last spawn until a state of every robot was seen
    tokens_seen: int = 0
    cpu_fleet: float = math.nan  # share of all cores, 0..1
    cpu_router: float = math.nan
    cpu_observer: float = math.nan
    machine_busy: float = math.nan
    steal: float = math.nan
    cpu_s: dict[int, float] = field(default_factory=dict)  # robot id -> CPU s in the window
    steps: dict[int, int] = field(default_factory=dict)  # robot id -> states published
    rss: list[float] = field(default_factory=list)
    threads: list[int] = field(default_factory=list)
    pss: list[float] = field(default_factory=list)
    router_rss: float = math.nan
    delivered: int = 0
    expected: int = 0
    silent: int = 0  # robots without a state in the window
    rates: list[float] = field(default_factory=list)
    latency: list[float] = field(default_factory=list)
    hop_age: list[float] = field(default_factory=list)
    tail_age: list[float] = field(default_factory=list)
    stale: int = 0  # follower states in the window without provenance
    followers: int = 0
    #: follower states computed from the same leader state as the state before them, and
    #: leader states a follower's consecutive states stepped over
    repeats: int = 0
    skipped: int = 0
    exit_s: list[float] = field(default_factory=list)  # SIGTERM -> exit, fleet processes
    terminated: int = 0  # fleet processes sent SIGTERM
    alive_after_grace: int = 0  # of those, still running EXIT_GRACE_S after it
    router_exit_s: float = math.nan
    notes: list[str] = field(default_factory=list)
    stragglers: list[str] = field(default_factory=list)
    bad_exits: dict[str, int] = field(default_factory=dict)
    elapsed: float = 0.0
    phases: dict[str, float] = field(default_factory=dict)  # seconds spent in each phase
    silent_ids: list[int] = field(default_factory=list)

    @property
    def share(self) -> float:
        return self.delivered / self.expected if self.expected else math.nan

    @property
    def ms_per_step(self) -> list[float]:
        """CPU ms per published state, one value per process that published."""
        return [self.cpu_s[r] * 1000.0 / self.steps[r] for r in self.cpu_s
                if self.steps.get(r, 0) > 0]

    @property
    def exit_max(self) -> float:
        """Slowest exit after SIGTERM (inf when one never exited before the stop timeout)."""
        if not self.terminated:
            return math.nan
        return max(self.exit_s) if len(self.exit_s) == self.terminated else math.inf


class Observer:
    """A bare Zenoh session that records every state and the liveliness tokens, doing as
    little as possible in the callbacks (a receive time and the payload bytes)."""

    def __init__(self, settings: SessionSettings, keys: FleetKeys) -> None:
        self.keys = keys
        self.samples: list[tuple[float, bytes]] = []
        self.alive_first: dict[str, float] = {}
        self.alive_now: set[str] = set()
        self.lock = threading.Lock()
        self.session: Any = zenoh.open(build_config(settings))
        self.entities: list[Any] = []
        try:
            self.entities.append(self.session.declare_subscriber(keys.all_states, self._on_state))
            self.entities.append(self.session.liveliness().declare_subscriber(
                keys.all_alive, self._on_alive, history=True))
            self.pub = self.session.declare_publisher(keys.trajectory)
            self.entities.append(self.pub)
        except BaseException:
            self.close()
            raise

    def _on_state(self, sample: Any) -> None:
        self.samples.append((time.time(), sample.payload.to_bytes()))

    def _on_alive(self, sample: Any) -> None:
        now = time.time()
        key = str(sample.key_expr)
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.alive_now.discard(key)
            else:
                self.alive_now.add(key)
                self.alive_first.setdefault(key, now)

    def close(self) -> None:
        for e in self.entities:
            with contextlib.suppress(Exception):
                e.undeclare()
        self.entities.clear()
        with contextlib.suppress(Exception):
            self.session.close()


def wait_startup(out: Outcome, observer: Observer, group: ProcGroup, t_last: float,
                 timeout: float) -> set[int]:
    """Wait up to ``timeout`` s until ``observer`` has seen all ``out.n`` liveliness tokens
    and a state of every robot; fill ``out.t_tokens``, ``out.t_states`` (s after ``t_last``,
    the last spawn) and ``out.tokens_seen``, and note processes that exited meanwhile.

    Returns
    -------
    set of int
        The robots a state was seen from.
    """
    seen: set[int] = set()
    scanned = 0
    deadline = time.time() + timeout
    while time.time() < deadline:
        with observer.lock:
            if len(observer.alive_first) >= out.n and math.isnan(out.t_tokens):
                out.t_tokens = max(observer.alive_first.values()) - t_last
        samples = observer.samples
        end = len(samples)
        for t_recv, payload in samples[scanned:end]:
            try:
                s = decode(payload, State)
            except ValueError:
                continue
            if s.id not in seen:
                seen.add(s.id)
                if len(seen) == out.n:
                    out.t_states = t_recv - t_last
        scanned = end
        if not math.isnan(out.t_tokens) and not math.isnan(out.t_states):
            break
        if len(group.alive()) < len(group.procs):
            out.notes.append(f"{len(group.procs) - len(group.alive())} processes exited "
                             "during start-up")
            break
        time.sleep(0.1)
    out.tokens_seen = len(observer.alive_first)
    return seen


def sigterm_and_time(procs: list[Proc], limit: float) -> tuple[dict[str, float], int]:
    """SIGTERM every process of ``procs`` at once and poll until all exit or ``limit`` s pass.

    Returns the seconds from its SIGTERM to its exit for every process that exited, and the
    number still running :data:`EXIT_GRACE_S` after the SIGTERM. Nothing is killed here."""
    sent: dict[str, float] = {}
    for p in procs:
        if p.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.popen.send_signal(signal.SIGCONT)
                p.popen.send_signal(signal.SIGTERM)
        sent[p.name] = time.monotonic()
    t0 = time.monotonic()
    exited: dict[str, float] = {}
    pending = list(procs)
    alive_after: int | None = None
    while pending:
        now = time.monotonic()
        for p in list(pending):
            if p.popen.poll() is not None:
                exited[p.name] = now - sent[p.name]
                pending.remove(p)
        if alive_after is None and now - t0 >= EXIT_GRACE_S:
            alive_after = sum(1 for p in pending if now - sent[p.name] >= EXIT_GRACE_S)
        if not pending or now - t0 >= limit:
            break
        time.sleep(0.01)
    if alive_after is None:  # everything exited before the grace ran out
        alive_after = len(pending)
    return exited, alive_after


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
        self._stop_pub = threading.Event()
        self._announcer: threading.Thread | None = None
        self._cpu0: dict[str, tuple[float, float | None]] = {}
        self._m0: tuple[float, float] = (0.0, 0.0)
        self._s0: tuple[float, float] = (0.0, 0.0)
        self._first = 0
        self._scanned = 0  # observer samples looked at by tail_median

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
                    out.fleet, self.sc, self.ref, rid, follow, mode_args, args), env=self.env)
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
        traj = encode(TrajectoryMsg(rev=1, t0=time.time() + 0.5,
                                 spec=self.sc.trajectory.to_spec()))

        def loop(obs: Observer = self.observer) -> None:
            while not self._stop_pub.is_set():
                with contextlib.suppress(Exception):
                    obs.pub.put(traj)
                self._stop_pub.wait(1.0)

        self._announcer = threading.Thread(target=loop, daemon=True)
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
        # each reading carries its own time: under overload, reading /proc for 100
        # processes takes a while, and a shared wall time would overcount
        self._cpu0 = {k: (time.monotonic(), cpu_seconds(p)) for k, p in self._pids().items()}
        self._m0 = machine_cpu()
        self._s0 = machine_steal()
        self.w0 = time.time()
        self._first = len(self.observer.samples)

    def end(self) -> None:
        """Close the window: CPU shares, memory and threads, the states it received."""
        out = self.out
        if self.observer is None:
            return
        self.w1 = time.time()
        m1 = machine_cpu()
        s1 = machine_steal()
        cpu1 = {k: (time.monotonic(), cpu_seconds(p)) for k, p in self._pids().items()}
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
        self._stop_pub.set()
        if self._announcer is not None:
            self._announcer.join(timeout=2.0)
        cores = os.cpu_count() or 1
        cpu0 = self._cpu0

        def rate_of(name: str) -> float:
            (ta, a), (tb, b) = cpu0.get(name, (0.0, None)), cpu1.get(name, (0.0, None))
            if a is None or b is None or tb <= ta:
                return math.nan
            return (b - a) / (tb - ta)

        def used(names: list[str]) -> float:
            return sum(x for x in map(rate_of, names) if not math.isnan(x)) / cores

        out.cpu_fleet = used([p.name for p in fleet_procs])
        for rid, p in self.robots.items():
            r = rate_of(p.name)
            if not math.isnan(r):
                out.cpu_s[rid] = r * (self.w1 - self.w0)
        if self.router is not None:
            out.cpu_router = used(["router"])
        out.cpu_observer = used(["observer"])
        out.machine_busy = (m1[0] - self._m0[0]) / max(m1[1] - self._m0[1], 1e-9)
        out.steal = (s1[0] - self._s0[0]) / max(s1[1] - self._s0[1], 1e-9)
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
        self._stop_pub.set()
        if self._announcer is not None:
            self._announcer.join(timeout=2.0)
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


def analyse(out: Outcome, ids: tuple[int, ...] | list[int],
            window: list[tuple[float, bytes]], w0: float, w1: float) -> None:
    """Delivery, rates and ages from the states received in the window [w0, w1]."""
    states: list[tuple[float, State]] = []
    for t_recv, payload in window:
        if not w0 <= t_recv <= w1:
            continue
        try:
            states.append((t_recv, decode(payload, State)))
        except ValueError:
            continue
    sent_at = {(s.id, s.seq): s.t for _, s in states}
    by_robot: dict[int, list[State]] = {}
    for t_recv, s in states:
        by_robot.setdefault(s.id, []).append(s)
        out.latency.append((t_recv - s.t) * 1000.0)
    tail = max(ids)
    root = min(ids)
    for rid in ids:
        rows = by_robot.get(rid, [])
        if not rows:
            out.silent += 1
            out.silent_ids.append(rid)
            continue
        seqs = {s.seq for s in rows}
        lo, hi = min(seqs), max(seqs)
        out.expected += hi - lo + 1
        out.delivered += len(seqs)
        out.steps[rid] = hi - lo + 1
        ts = [s.t for s in rows]
        if hi > lo and max(ts) > min(ts):
            out.rates.append((hi - lo) / (max(ts) - min(ts)))
        if rid == root:
            continue
        _count_provenance(out, rows)
        for s in rows:
            out.followers += 1
            if s.src is None:
                out.stale += 1
                continue
            lt = sent_at.get((s.src.leader, s.src.leader_seq))
            if lt is not None:
                out.hop_age.append((s.t - lt) * 1000.0)
            if rid == tail:
                out.tail_age.append((s.t - s.src.origin) * 1000.0)


def _count_provenance(out: Outcome, rows: list[State]) -> None:
    """Add to ``out.repeats`` and ``out.skipped`` what one follower's consecutive states (by
    ``seq``) say of the leader states they were computed from: the same one again (a step
    without news: a deadline, or a free-running tick), or more than one newer (states merged
    into one step, or lost)."""
    prev: State | None = None
    for s in sorted(rows, key=lambda r: r.seq):
        if (prev is not None and s.seq == prev.seq + 1 and s.src is not None
                and prev.src is not None and s.src.leader == prev.src.leader):
            gap = s.src.leader_seq - prev.src.leader_seq
            if gap == 0:
                out.repeats += 1
            elif gap > 1:
                out.skipped += gap - 1
        prev = s


# --------------------------------------------------------------------------------- options
def _ints(text: str) -> list[int]:
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        msg = f"expected comma-separated integers, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not vals or min(vals) < 2:
        raise argparse.ArgumentTypeError(f"expected integers >= 2, got {text!r}")
    return vals


def _choices(allowed: tuple[str, ...], what: str) -> Callable[[str], list[str]]:
    def parse(text: str) -> list[str]:
        vals = [x.strip() for x in text.split(",") if x.strip()]
        bad = [v for v in vals if v not in allowed]
        if not vals or bad or len(set(vals)) != len(vals):
            raise argparse.ArgumentTypeError(
                f"{what} are a comma-separated subset of {','.join(allowed)}; got {text!r}")
        return vals
    return parse


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return v


def _nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def _lease(text: str) -> int:
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 100 <= v <= 60_000:
        raise argparse.ArgumentTypeError(f"lease must be within 100..60000 ms, got {v}")
    return v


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


# --------------------------------------------------------------------------------- printing
def _ranges(ids: list[int]) -> str:
    """1,2,3,7 -> '1-3, 7'."""
    parts: list[str] = []
    for i in sorted(ids):
        if parts and parts[-1].split("-")[-1] == str(i - 1):
            parts[-1] = f"{parts[-1].split('-')[0]}-{i}"
        else:
            parts.append(str(i))
    return ", ".join(parts)


def _median(xs: list[float]) -> float:
    return statistics.median(xs) if xs else math.nan


def _max(xs: list[float]) -> float:
    return max(xs) if xs else math.nan


def _min(xs: list[float]) -> float:
    return min(xs) if xs else math.nan


def _secs(x: float) -> str:
    return "never" if x == math.inf else fmt(x, 2)


def progress_line(o: Outcome) -> str:
    s = (f"  {o.fleet:6s} {o.topology:6s} N={o.n:3d}: tokens {fmt(o.t_tokens)} s, states "
         f"{fmt(o.t_states)} s; CPU {fmt(o.cpu_fleet * 100, 0)}% (machine "
         f"{fmt(o.machine_busy * 100, 0)}%); delivered {o.delivered}/{o.expected}; exit max "
         f"{_secs(o.exit_max)} s; {o.elapsed:.0f} s ("
         + ", ".join(f"{k} {v:.0f} s" for k, v in o.phases.items()) + ")")
    if o.silent_ids:
        s += f"\n    no state in the window from robots {_ranges(o.silent_ids)}"
    for note in o.notes:
        s += f"\n    NOTE: {note}"
    if o.stragglers:
        s += f"\n    did not exit within the stop timeout (SIGKILLed): {', '.join(o.stragglers)}"
    bad = {k: v for k, v in o.bad_exits.items() if k not in o.stragglers}
    if bad:
        s += f"\n    non-zero exit codes: {json.dumps(bad)}"
    return s


#: rows of the side-by-side table: label, value of an outcome, digits, show agents/bare ratio
ROWS: list[tuple[str, Callable[[Outcome], float], int, bool]] = [
    ("CPU fleet, % of all cores", lambda o: o.cpu_fleet * 100, 1, True),
    ("CPU per process per step p50, ms", lambda o: _median(o.ms_per_step), 3, True),
    ("CPU per process per step max, ms", lambda o: _max(o.ms_per_step), 3, True),
    ("CPU router, %", lambda o: o.cpu_router * 100, 1, True),
    ("CPU observer, %", lambda o: o.cpu_observer * 100, 1, False),
    ("machine busy, %", lambda o: o.machine_busy * 100, 0, False),
    ("of which host steal, %", lambda o: o.steal * 100, 1, False),
    ("threads per process p50", lambda o: _median([float(t) for t in o.threads]), 0, True),
    ("RSS per process p50, MB", lambda o: _median(o.rss), 1, True),
    ("RSS per process max, MB", lambda o: _max(o.rss), 1, True),
    ("PSS per process p50, MB", lambda o: _median(o.pss), 1, True),
    ("PSS per process max, MB", lambda o: _max(o.pss), 1, True),
    ("router RSS, MB", lambda o: o.router_rss, 1, True),
    ("delivered, %", lambda o: o.share * 100, 2, False),
    ("rate p50, Hz", lambda o: _median(o.rates), 2, False),
    ("rate min, Hz", lambda o: _min(o.rates), 2, False),
    ("latency p50, ms", lambda o: percentile(o.latency, 50), 2, True),
    ("latency p99, ms", lambda o: percentile(o.latency, 99), 2, True),
    ("hop age p50, ms", lambda o: percentile(o.hop_age, 50), 1, False),
    ("hop age p99, ms", lambda o: percentile(o.hop_age, 99), 1, False),
    ("tail age p50, ms", lambda o: percentile(o.tail_age, 50), 0, False),
    ("tail age p99, ms", lambda o: percentile(o.tail_age, 99), 0, False),
    ("all tokens after last spawn, s", lambda o: o.t_tokens, 2, True),
    ("all states after last spawn, s", lambda o: o.t_states, 2, True),
    ("exit after SIGTERM p50, s", lambda o: _median(o.exit_s), 2, True),
    ("exit after SIGTERM max, s", lambda o: o.exit_max, 2, True),
    ("router exit after SIGTERM, s", lambda o: o.router_exit_s, 2, False),
]


def _cell(x: float, digits: int) -> str:
    return "never" if x == math.inf else fmt(x, digits)


def side_by_side(group: dict[str, Outcome]) -> str:
    """One table: a row per measure, a column per fleet, and agents / bare."""
    fleets = [f for f in FLEETS if f in group]
    ratio = "agents" in group and "bare" in group
    header = ["measure", *fleets, *(["agents/bare"] if ratio else [])]
    rows: list[list[str]] = []
    for label, get, digits, show_ratio in ROWS:
        vals = {f: get(group[f]) for f in fleets}
        if all(math.isnan(v) for v in vals.values()):
            continue
        row = [label, *(_cell(vals[f], digits) for f in fleets)]
        if ratio:
            a, b = vals["agents"], vals["bare"]
            ok = show_ratio and math.isfinite(a) and math.isfinite(b) and b > 0
            row.append(fmt(a / b, 2) if ok else "")
        rows.append(row)
    counts = [
        ("states delivered / published", lambda o: f"{o.delivered}/{o.expected}"),
        ("robots silent in the window", lambda o: f"{o.silent}/{o.n}"),
        ("follower states without provenance", lambda o: f"{o.stale}/{o.followers}"),
        ("follower states from a leader state used before", lambda o: f"{o.repeats}/{o.followers}"),
        ("leader states a follower stepped over", lambda o: f"{o.skipped}"),
        ("tokens seen", lambda o: f"{o.tokens_seen}/{o.n}"),
        (f"running {EXIT_GRACE_S:g} s after SIGTERM",
         lambda o: f"{o.alive_after_grace}/{o.terminated}"),
        ("SIGKILLed / non-zero exit", lambda o: f"{len(o.stragglers)}/{len(o.bad_exits)}"),
    ]
    for label, text in counts:
        rows.append([label, *(text(group[f]) for f in fleets), *([""] if ratio else [])])
    return table(header, rows)


def _verdict(ok: bool) -> str:
    return "met" if ok else "not met"


def targets(results: list[Outcome]) -> list[str]:
    """The aims of issue #8, each with met / not met (or why it was not measured)."""
    by = {(o.fleet, o.topology, o.n): o for o in results}
    lines: list[str] = []
    # 1. CPU at N = 50
    pairs = [(by[("agents", t, 50)], by[("bare", t, 50)]) for t in TOPOLOGIES
             if ("agents", t, 50) in by and ("bare", t, 50) in by]
    for a, b in pairs:
        r = a.cpu_fleet / b.cpu_fleet if b.cpu_fleet > 0 else math.nan
        lines.append(f"N = 50 {a.topology}: agents' CPU {fmt(a.cpu_fleet * 100, 1)}% <= 1.25 x "
                     f"bare {fmt(b.cpu_fleet * 100, 1)}% (ratio {fmt(r, 2)}): "
                     f"{_verdict(r <= 1.25)}")
    if not pairs:
        lines.append("N = 50 CPU <= 1.25 x bare: not measured (needs both fleets at N = 50)")
    # 2. N = 100 through the router
    a = by.get(("agents", "router", 100))
    b = by.get(("bare", "router", 100))
    if a is None:
        lines.append("N = 100 router aims: not measured (needs agents, router, N = 100)")
    else:
        def also(get: Callable[[Outcome], str]) -> str:
            return f" (bare: {get(b)})" if b is not None else ""

        share = a.share * 100 if a.expected else 0.0
        lines.append(f"N = 100 router: {fmt(share, 2)}% delivered >= 99.9%: "
                     f"{_verdict(share >= 99.9)}"
                     + also(lambda o: f"{fmt(o.share * 100, 2)}%"))
        rmin = _min(a.rates) if not a.silent else 0.0
        lines.append(f"N = 100 router: every robot >= 19.5 Hz (min {fmt(rmin, 2)} Hz, "
                     f"{a.silent} silent): {_verdict(rmin >= 19.5)}"
                     + also(lambda o: f"min {fmt(_min(o.rates), 2)} Hz"))
        p99 = percentile(a.latency, 99)
        lines.append(f"N = 100 router: latency p99 {fmt(p99, 2)} ms < 50 ms: "
                     f"{_verdict(p99 < 50)}"
                     + also(lambda o: f"{fmt(percentile(o.latency, 99), 2)} ms"))
        tt = a.t_tokens if a.tokens_seen >= a.n else math.inf
        lines.append(f"N = 100 router: every token within 10 s of the last spawn "
                     f"({a.tokens_seen}/{a.n} tokens, all after {_secs(tt)} s): "
                     f"{_verdict(tt <= 10.0)}"
                     + also(lambda o: f"{_secs(o.t_tokens)} s"))
        pss, rss = _max(a.pss), _max(a.rss)
        lines.append(f"N = 100 router: PSS per agent <= 20 MB (max {fmt(pss, 1)}, p50 "
                     f"{fmt(_median(a.pss), 1)}): {_verdict(pss <= 20)}"
                     + also(lambda o: f"max {fmt(_max(o.pss), 1)} MB"))
        lines.append(f"N = 100 router: RSS per agent <= 45 MB (max {fmt(rss, 1)}, p50 "
                     f"{fmt(_median(a.rss), 1)}): {_verdict(rss <= 45)}"
                     + also(lambda o: f"max {fmt(_max(o.rss), 1)} MB"))
    # 3. shutdown, every agent run
    agent_runs = [o for o in results if o.fleet == "agents"]
    bare_runs = [o for o in results if o.fleet == "bare"]
    bare_note = ""
    if bare_runs:
        bare_note = (f" (bare: {sum(o.alive_after_grace for o in bare_runs)}/"
                     f"{sum(o.terminated for o in bare_runs)} still running)")
    if agent_runs:
        late = sum(o.alive_after_grace for o in agent_runs)
        total = sum(o.terminated for o in agent_runs)
        routers = [o for o in agent_runs if o.topology == "router"]
        late_routers = sum(1 for o in routers if not o.router_exit_s <= EXIT_GRACE_S)
        worst = max((o.exit_max for o in agent_runs if o.terminated), default=math.nan)
        lines.append(f"every agent and router exits within {EXIT_GRACE_S:g} s of SIGTERM "
                     f"(agents still running after it: {late}/{total}, routers: "
                     f"{late_routers}/{len(routers)}; slowest agent {_secs(worst)} s): "
                     f"{_verdict(late == 0 and late_routers == 0)}{bare_note}")
    return lines


def print_tables(results: list[Outcome], args: argparse.Namespace) -> None:
    rt = f"; ZENOH_RUNTIME={args.zenoh_runtime}" if args.zenoh_runtime else ""
    print(f"\n{args.scenario}:N, periodic {args.rate:g} Hz, lease {args.lease_ms} ms, window "
          f"{args.window:g} s after {args.settle:g} s and the chain's catch-up (at most "
          f"{args.steady_max:g} s more); CPU in % of all {os.cpu_count()} cores"
          f"{rt}")
    groups: dict[tuple[int, str], dict[str, Outcome]] = {}
    for o in results:
        groups.setdefault((o.n, o.topology), {})[o.fleet] = o
    for (n, topology), group in groups.items():
        print(f"\nN = {n}, {topology}:\n")
        print(side_by_side(group))
    print("\nper step = a process's CPU time in the window / the states it published in it; "
          "latency = observer receive time - State.t; hop age = follower State.t - send time "
          "of the leader state it used; tail age = State.t - src.origin of robot N.")
    print("\nAims (issue #8):\n")
    for line in targets(results):
        print(f"- {line}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=_ints, default=[10, 50, 100],
                    help="fleet sizes N (default 10,50,100; 150,200 work too)")
    ap.add_argument("--topologies", type=_choices(TOPOLOGIES, "topologies"),
                    default=list(TOPOLOGIES), help="peer,router (default both)")
    ap.add_argument("--fleets", type=_choices(FLEETS, "fleets"), default=list(FLEETS),
                    help="agents,bare (default both)")
    ap.add_argument("--scenario", choices=["chain", "potential"], default="chain",
                    help="generated scenario kind (default chain)")
    ap.add_argument("--rate", type=_positive, default=20.0,
                    help="control / publish rate, Hz (default 20)")
    ap.add_argument("--agent-args", default="",
                    help="extra agent flags, e.g. '--control event' or '--free-run'")
    ap.add_argument("--window", type=_positive, default=15.0,
                    help="measurement window per configuration, s (default 15)")
    ap.add_argument("--settle", type=_nonneg, default=2.0,
                    help="seconds between start-up and the window (default 2)")
    ap.add_argument("--steady-max", type=_nonneg, default=10.0,
                    help="after --settle, wait up to this many seconds more until the "
                         "chain's tail has caught up with its root (default 10; 0: no wait)")
    ap.add_argument("--start-timeout", type=_positive, default=15.0,
                    help="start-up wait is this plus 0.3 s per robot (default 15)")
    ap.add_argument("--stop-timeout", type=_positive, default=10.0,
                    help=f"seconds given to the processes to exit on SIGTERM before SIGKILL "
                    f"(default 10, at least {EXIT_GRACE_S:g})")
    ap.add_argument("--lease-ms", type=_lease, default=500,
                    help="zenoh link lease of every process, 100..60000 (default 500)")
    ap.add_argument("--zenoh-runtime", default="", metavar="RON",
                    help="ZENOH_RUNTIME for every process of both fleets (the agents "
                    "otherwise set their own, transport.config.SMALL_RUNTIME; '()' is Zenoh's "
                    "default), e.g. "
                    "'(app: (worker_threads: 1), tx: (max_blocking_threads: 1))'")
    ap.add_argument("--spawn", choices=["auto", "fork", "exec"], default="auto",
                    help="how agents start: forked by the fork server (agents/fleet/spawner.py), "
                    f"exec'd one by one, or auto: forked above {FORK_THRESHOLD} robots, as "
                    "clusterspace run does (default auto)")
    ap.add_argument("--keep-logs", type=Path, default=None,
                    help="keep process logs in this folder (default: a temporary folder)")
    ap.add_argument("--together", action="store_true",
                    help="run the bare fleet and the agents at the same time, each through "
                    "its own router, and measure both over one window (router topology, both "
                    "fleets)")
    args = ap.parse_args()
    if args.together:
        if set(args.fleets) != set(FLEETS):
            ap.error("--together runs both fleets: leave out --fleets")
        if args.topologies not in (list(TOPOLOGIES), ["router"]):
            ap.error("--together runs the router topology only (each fleet its own router)")
        args.topologies = ["router"]
    if args.stop_timeout < EXIT_GRACE_S:
        ap.error(f"--stop-timeout must be at least {EXIT_GRACE_S:g} s")
    if args.zenoh_runtime:
        err = check_runtime(args.zenoh_runtime)
        if err is not None:
            ap.error(f"--zenoh-runtime {args.zenoh_runtime!r} does not work: {err}")
    if args.scenario == "potential" and "bare" in args.fleets:
        print("note: bare robots of a potential field subscribe to the same neighbours but "
              "send no provenance", file=sys.stderr)
    exit_on_signals()
    print_machine()
    t_start = time.monotonic()
    logs = args.keep_logs or Path(tempfile.mkdtemp(prefix="scale-"))
    logs.mkdir(parents=True, exist_ok=True)
    results: list[Outcome] = []
    try:
        for n in args.sizes:
            if args.together:
                print(f"bare and agents together, router N={n} ...", file=sys.stderr,
                      flush=True)
                for o in run_together(n, args, logs):
                    print(progress_line(o), file=sys.stderr, flush=True)
                    results.append(o)
                continue
            for topology in args.topologies:
                for fleet in sorted(args.fleets, key=lambda f: f != "bare"):
                    print(f"{fleet} {topology} N={n} ...", file=sys.stderr, flush=True)
                    o = run_config(n, topology, fleet, args, logs)
                    print(progress_line(o), file=sys.stderr, flush=True)
                    results.append(o)
    finally:
        if args.keep_logs is None:
            shutil.rmtree(logs, ignore_errors=True)
    print_tables(results, args)
    print(f"\ntotal time {time.monotonic() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
