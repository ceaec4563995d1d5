"""How a fleet of N agent processes at 20 Hz behaves on this machine: CPU, memory, delivery,
information age and start-up time, for a peer mesh and for clients of one router.

Run from the repository root::

    .venv/bin/python bench/scale.py                         # N = 10, 25, 50, 100; about 6 minutes
    .venv/bin/python bench/scale.py --sizes 10,25 --window 10
    .venv/bin/python bench/scale.py --topologies router --sizes 100 --keep-logs /tmp/scale

For each N (sizes in order, the two topologies side by side):

- **peer**: ``agent --scenario chain:N --connect SEED`` for every robot; the seed is the
  observer in this process (a Zenoh peer listening on a loopback port), gossip forms the mesh.
- **router**: ``python -m agents.cli router --listen tcp/127.0.0.1:PORT``, the agents and the
  observer are ``--mode client`` connected to it.

``chain:N`` (``--scenario``; ``potential`` also works) means robot k follows robot k-1: every
agent subscribes to one other state stream and to the fleet's liveliness tokens. Agents run in
periodic mode at ``--rate`` Hz. Once every token is seen, the observer publishes the scenario's
trajectory once a second (as a supervisor would), so the leader moves. No supervisor runs (its
MCAP recording of every message would dominate the load).

Measured, per configuration:

- start-up: from the spawn of the last process until the observer has seen all N liveliness
  tokens, and until it has seen a first state of every robot;
- over a ``--window`` s window (after ``--settle`` s): CPU share = sum of the processes' CPU
  time (``/proc/<pid>/stat``) / (wall time x cores), for the agents, the router and this
  observer process, and the whole machine's busy share from ``/proc/stat`` (other work on a
  shared VM shows up there);
- RSS per agent (``VmRSS``, median and max) and PSS (``Pss`` from ``smaps_rollup``: shared
  library pages split between the processes that map them) at the end of the window;
- share of states delivered to the observer (distinct sequence numbers received against the
  span of sequence numbers of each robot in the window) and the achieved publish rate;
- delivery latency (observer receive time - ``State.t``), per-hop information age (a
  follower's ``State.t`` - send time of the leader state it used, from ``State.src``) and the
  age at the end of the chain (``State.t - src.origin`` of robot N), p50/p99 in ms.

Every process is stopped on every exit path (SIGTERM, then SIGKILL for those still running after
``--stop-timeout``); stragglers and non-zero exit codes are printed. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import zenoh

from agents.scenario import resolve_scenario
from bench._common import (
    ProcGroup,
    agent_cli,
    cpu_seconds,
    exit_on_signals,
    fmt,
    free_port,
    machine_cpu,
    percentile,
    print_machine,
    rss_mb,
    table,
    wait_port,
)
from transport.codec import State, Trajectory, decode, encode
from transport.config import SessionSettings, build_config
from transport.keys import FleetKeys

TOPOLOGIES = ("peer", "router")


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
    """Everything measured in one configuration."""

    n: int
    topology: str
    t_tokens: float = math.nan  # s from the last spawn until all N tokens were seen
    t_states: float = math.nan  # s from the last spawn until a state of every robot was seen
    tokens_seen: int = 0
    cpu_agents: float = math.nan  # share of all cores, 0..1
    cpu_router: float = math.nan
    cpu_observer: float = math.nan
    machine_busy: float = math.nan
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
    notes: list[str] = field(default_factory=list)
    stragglers: list[str] = field(default_factory=list)
    bad_exits: dict[str, int] = field(default_factory=dict)
    elapsed: float = 0.0
    phases: dict[str, float] = field(default_factory=dict)  # seconds spent in each phase
    silent_ids: list[int] = field(default_factory=list)

    @property
    def share(self) -> float:
        return self.delivered / self.expected if self.expected else math.nan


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


def run_config(n: int, topology: str, args: argparse.Namespace, logs: Path) -> Outcome:
    """Start N agents (and a router), measure, stop everything."""
    t_begin = time.monotonic()
    out = Outcome(n, topology)
    ref = f"{args.scenario}:{n}"
    sc = resolve_scenario(ref)
    keys = FleetKeys(sc.fleet)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    lease = ["--lease-ms", str(args.lease_ms)]
    observer: Observer | None = None
    with ProcGroup(logs / f"{topology}{n}") as group:
        try:
            router = None
            if topology == "router":
                router = group.spawn("router", [*agent_cli(), "router", "--listen", endpoint,
                                                *lease])
                if not wait_port(port, 20.0):
                    out.notes.append("router never listened")
                    return out
                settings = SessionSettings(mode="client", connect=(endpoint,),
                                           lease_ms=args.lease_ms)
                mode_args = ["--mode", "client", "--connect", endpoint]
            else:
                settings = SessionSettings(listen=(endpoint,), lease_ms=args.lease_ms)
                mode_args = ["--connect", endpoint]
            observer = Observer(settings, keys)
            agents = []
            for rid in sc.ids:
                agents.append(group.spawn(f"agent{rid}", [
                    *agent_cli(), "agent", "--scenario", ref, "--id", str(rid),
                    "--control", "periodic", "--rate", str(args.rate), *mode_args, *lease]))
            t_last = agents[-1].started
            out.phases["spawn"] = time.monotonic() - t_begin
            t_phase = time.monotonic()
            # ---- start-up: all tokens, and a first state of every robot
            seen: set[int] = set()
            scanned = 0
            deadline = time.time() + args.start_timeout + 0.3 * n
            while time.time() < deadline:
                with observer.lock:
                    n_tok = len(observer.alive_first)
                    if n_tok >= n and math.isnan(out.t_tokens):
                        out.t_tokens = max(observer.alive_first.values()) - t_last
                samples = observer.samples
                for t_recv, payload in samples[scanned:len(samples)]:
                    try:
                        s = decode(payload, State)
                    except ValueError:
                        continue
                    if s.id not in seen:
                        seen.add(s.id)
                        if len(seen) == n:
                            out.t_states = t_recv - t_last
                scanned = len(samples)
                if not math.isnan(out.t_tokens) and not math.isnan(out.t_states):
                    break
                if len(group.alive()) < len(group.procs):
                    out.notes.append(f"{len(group.procs) - len(group.alive())} processes exited "
                                     "during start-up")
                    break
                time.sleep(0.1)
            out.tokens_seen = len(observer.alive_first)
            out.phases["start-up"] = time.monotonic() - t_phase
            window_s = args.window
            if math.isnan(out.t_tokens) or math.isnan(out.t_states):
                window_s = min(args.window, 5.0)
                out.notes.append(f"start-up incomplete after {time.time() - t_last:.0f} s: "
                                 f"{out.tokens_seen}/{n} tokens, states of {len(seen)}/{n}; "
                                 f"measured over {window_s:g} s only")
            # ---- the trajectory, once a second from now on (a supervisor's job)
            t0_traj = time.time() + 0.5
            traj = encode(Trajectory(rev=1, t0=t0_traj, spec=sc.trajectory.to_spec()))
            stop_pub = threading.Event()

            def announce(obs: Observer = observer) -> None:
                while not stop_pub.is_set():
                    with contextlib.suppress(Exception):
                        obs.pub.put(traj)
                    stop_pub.wait(1.0)

            announcer = threading.Thread(target=announce, daemon=True)
            announcer.start()
            try:
                time.sleep(args.settle)
                # ---- measurement window
                pids = {p.name: p.pid for p in group.procs}
                pids["observer"] = os.getpid()
                # each reading carries its own time: under overload, reading /proc for 100
                # processes takes a while, and a shared wall time would overcount
                cpu0 = {k: (time.monotonic(), cpu_seconds(p)) for k, p in pids.items()}
                m0 = machine_cpu()
                w0 = time.time()
                first_index = len(observer.samples)
                time.sleep(window_s)
                w1 = time.time()
                m1 = machine_cpu()
                cpu1 = {k: (time.monotonic(), cpu_seconds(p)) for k, p in pids.items()}
                for p in agents:
                    r, q, th = rss_mb(p.pid), pss_mb(p.pid), threads_of(p.pid)
                    if th is not None:
                        out.threads.append(th)
                    if r is not None:
                        out.rss.append(r)
                    if q is not None:
                        out.pss.append(q)
                if router is not None:
                    out.router_rss = rss_mb(router.pid) or math.nan
            finally:
                stop_pub.set()
                announcer.join(timeout=2.0)
            cores = os.cpu_count() or 1

            def used(names: list[str]) -> float:
                tot = 0.0
                for k in names:
                    (ta, a), (tb, b) = cpu0[k], cpu1[k]
                    if a is not None and b is not None and tb > ta:
                        tot += (b - a) / (tb - ta)
                return tot / cores

            out.cpu_agents = used([p.name for p in agents])
            if router is not None:
                out.cpu_router = used(["router"])
            out.cpu_observer = used(["observer"])
            out.machine_busy = (m1[0] - m0[0]) / max(m1[1] - m0[1], 1e-9)
            window = list(observer.samples[first_index:])
        finally:
            if observer is not None:
                t_phase = time.monotonic()
                observer.close()
                out.phases["observer close"] = time.monotonic() - t_phase
            t_phase = time.monotonic()
            group.stop_all(timeout=args.stop_timeout)
            out.phases["stop"] = time.monotonic() - t_phase
            out.stragglers = list(group.stragglers)
            out.bad_exits = group.bad_exits()
    analyse(out, sc.ids, window, w0, w1)
    out.elapsed = time.monotonic() - t_begin
    return out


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
        ts = [s.t for s in rows]
        if hi > lo and max(ts) > min(ts):
            out.rates.append((hi - lo) / (max(ts) - min(ts)))
        if rid == root:
            continue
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


def _ints(text: str) -> list[int]:
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        msg = f"expected comma-separated integers, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not vals or min(vals) < 2:
        raise argparse.ArgumentTypeError(f"expected integers >= 2, got {text!r}")
    return vals


def _topologies(text: str) -> list[str]:
    vals = [x.strip() for x in text.split(",") if x.strip()]
    bad = [v for v in vals if v not in TOPOLOGIES]
    if not vals or bad:
        raise argparse.ArgumentTypeError(f"topologies are {', '.join(TOPOLOGIES)}; got {text!r}")
    return vals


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


def summary_line(o: Outcome) -> str:
    s = (f"  {o.topology:6s} N={o.n:3d}: tokens {fmt(o.t_tokens)} s, states {fmt(o.t_states)} s; "
         f"CPU agents {fmt(o.cpu_agents * 100, 0)}% (machine {fmt(o.machine_busy * 100, 0)}%); "
         f"delivered {o.delivered}/{o.expected}; hop age p99 {fmt(percentile(o.hop_age, 99), 1)} "
         f"ms; {o.elapsed:.0f} s ("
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


def print_tables(results: list[Outcome], args: argparse.Namespace) -> None:
    print(f"\nResources and start-up ({args.scenario}:N, periodic {args.rate:g} Hz, window "
          f"{args.window:g} s; CPU in % of all {os.cpu_count()} cores):\n")
    rows = []
    for o in results:
        rows.append([str(o.n), o.topology, fmt(o.cpu_agents * 100, 1),
                     fmt(o.cpu_router * 100, 1), fmt(o.cpu_observer * 100, 1),
                     fmt(o.machine_busy * 100, 0),
                     str(round(_median([float(t) for t in o.threads]))) if o.threads else "-",
                     fmt(_median(o.rss), 1),
                     fmt(max(o.rss) if o.rss else math.nan, 1), fmt(_median(o.pss), 1),
                     fmt(o.router_rss, 1), fmt(o.t_tokens, 2), fmt(o.t_states, 2)])
    print(table(["N", "topology", "CPU agents %", "router %", "observer %", "machine %",
                 "threads p50", "RSS p50 MB", "RSS max MB", "PSS p50 MB", "router RSS MB",
                 "all tokens s", "all states s"], rows))
    print("\nDelivery and information age (ms; hop = follower State.t - send time of the "
          "leader state it used; tail = State.t - src.origin of robot N):\n")
    rows = []
    for o in results:
        rows.append([str(o.n), o.topology, f"{o.delivered}/{o.expected}",
                     fmt(o.share * 100, 2) if o.expected else "-",
                     fmt(_median(o.rates), 1), fmt(min(o.rates) if o.rates else math.nan, 1),
                     fmt(percentile(o.latency, 50), 2), fmt(percentile(o.latency, 99), 2),
                     fmt(percentile(o.hop_age, 50), 1), fmt(percentile(o.hop_age, 99), 1),
                     fmt(percentile(o.tail_age, 50), 0), fmt(percentile(o.tail_age, 99), 0),
                     str(o.silent + 0), f"{o.stale}/{o.followers}"])
    print(table(["N", "topology", "delivered", "share %", "rate p50 Hz", "rate min Hz",
                 "latency p50", "latency p99", "hop age p50", "hop age p99", "tail age p50",
                 "tail age p99", "silent robots", "no-provenance"], rows))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=_ints, default=[10, 25, 50, 100],
                    help="fleet sizes N (default 10,25,50,100)")
    ap.add_argument("--topologies", type=_topologies, default=list(TOPOLOGIES),
                    help="peer,router (default both)")
    ap.add_argument("--scenario", choices=["chain", "potential"], default="chain",
                    help="generated scenario kind (default chain)")
    ap.add_argument("--rate", type=float, default=20.0, help="control rate, Hz (default 20)")
    ap.add_argument("--window", type=float, default=15.0,
                    help="measurement window per configuration, s (default 15)")
    ap.add_argument("--settle", type=float, default=2.0,
                    help="seconds between start-up and the window (default 2)")
    ap.add_argument("--start-timeout", type=float, default=15.0,
                    help="start-up wait is this plus 0.3 s per agent (default 15)")
    ap.add_argument("--stop-timeout", type=float, default=10.0,
                    help="seconds given to the processes to exit on SIGTERM (default 10)")
    ap.add_argument("--lease-ms", type=int, default=500, help="zenoh link lease (default 500)")
    ap.add_argument("--keep-logs", type=Path, default=None,
                    help="keep process logs in this folder (default: a temporary folder)")
    args = ap.parse_args()
    exit_on_signals()
    print_machine()
    t_start = time.monotonic()
    logs = args.keep_logs or Path(tempfile.mkdtemp(prefix="scale-"))
    logs.mkdir(parents=True, exist_ok=True)
    results: list[Outcome] = []
    try:
        for n in args.sizes:
            for topology in args.topologies:
                o = run_config(n, topology, args, logs)
                print(summary_line(o), flush=True)
                results.append(o)
    finally:
        if args.keep_logs is None:
            shutil.rmtree(logs, ignore_errors=True)
    print_tables(results, args)
    print(f"\ntotal time {time.monotonic() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
