"""The chains bench/hop_latency.py measures: a bare Zenoh relay chain and a chain of agents.

:func:`run_bare` runs K+1 plain zenoh-python relays (``bench/_relay.py``, no project code);
:func:`run_agents` a ``chain:{K+1}`` fleet of agents with a supervisor and an observer node,
in event mode or a periodic-mode :class:`Variant`. Each returns a :class:`Result`: per-hop
and tail ages in ms, samples, the machine's busy share in the window. :func:`supported` keeps
the variants whose flags ``agent --help`` lists; :func:`parse_variants` is their option type.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import re
import shlex
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from agents.fleet.spawner import FORK_THRESHOLD, Spawner
from bench._common import REPO, Busy, ProcGroup, agent_cli, percentile
from transport.config import free_port
from transport.messages import Provenance, State

__all__ = [
    "OBSERVER_BATCH",
    "PAYLOAD_BYTES",
    "PERIODIC_VARIANTS",
    "RELAY",
    "Result",
    "Variant",
    "agent_help",
    "parse_variants",
    "recorded_states",
    "run_agents",
    "run_bare",
    "supported",
]

RELAY = Path(__file__).resolve().parent / "_relay.py"
#: Size of the bare relay payload: an encoded follower State is about 156 bytes.
PAYLOAD_BYTES = 156
#: Known periodic-mode variants: name -> extra agent flags.
PERIODIC_VARIANTS: dict[str, list[str]] = {"free": ["--free-run"], "locked": ["--phase-lock"]}
#: The observer takes the agents' states in batches, every this many seconds
#: (``Node.subscribe(batch=...)``), as the supervisor records them
OBSERVER_BATCH = 0.05


@dataclass
class Result:
    """Per-hop samples (ms) of one configuration."""

    what: str
    hops: int
    per_hop: list[float] = field(default_factory=list)
    tail_age: list[float] = field(default_factory=list)  # end to end, ms
    direct: list[float] = field(default_factory=list)
    direct_by_robot: dict[int, list[float]] = field(default_factory=dict)
    samples: int = 0
    expected: int = 0
    busy: float = float("nan")  # machine CPU busy share in the window, 0..1
    note: str = ""
    bad_exits: dict[str, int] = field(default_factory=dict)
    stragglers: list[str] = field(default_factory=list)

    def p(self, q: float, direct: bool = False) -> float:
        return percentile(self.direct if direct else self.per_hop, q)


@dataclass(frozen=True)
class Variant:
    """A periodic-mode variant: a name and the agent flags it adds."""

    name: str
    flags: tuple[str, ...]


# ------------------------------------------------------------------------------ bare relay
async def run_bare(K: int, args: argparse.Namespace, logs: Path) -> Result:
    """K+1 plain zenoh-python processes relaying one 20 Hz stream."""
    res = Result("bare", K)
    port = free_port()
    seed = f"tcp/127.0.0.1:{port}"
    prefix = f"bench/relay/{uuid.uuid4().hex[:8]}"
    out = logs / f"bare{K}.txt"
    out.unlink(missing_ok=True)
    with ProcGroup(logs / f"bare{K}") as group:
        for k in range(K, -1, -1):  # subscribers first, the publisher last
            group.spawn(f"relay{k}", [sys.executable, str(RELAY), "--index", str(k),
                                      "--hops", str(K), "--seed", seed, "--prefix", prefix,
                                      "--rate", str(args.rate), "--size", str(PAYLOAD_BYTES),
                                      "--lease-ms", str(args.lease_ms), "--out", str(out)])
        deadline = time.monotonic() + args.start_timeout
        while time.monotonic() < deadline and (not out.exists() or out.stat().st_size == 0):
            if len(group.alive()) < K + 1:
                break
            await asyncio.sleep(0.05)
        if not out.exists() or out.stat().st_size == 0:
            res.note = "relay chain never delivered"
            _tell_logs(group)
            return res
        await asyncio.sleep(args.warmup)
        t0, t1 = await _window(res, args.window)
        group.stop_all()
        res.bad_exits, res.stragglers = group.bad_exits(), list(group.stragglers)
    for ln in out.read_text().splitlines():
        parts = ln.split()
        if len(parts) == 3 and t0 <= float(parts[0]) <= t1:
            res.tail_age.append(float(parts[1]) * 1000.0)
            res.per_hop.append(float(parts[1]) * 1000.0 / K)
    res.samples = len(res.per_hop)
    res.expected = round(args.window * args.rate)
    return res


async def _window(res: Result, seconds: float) -> tuple[float, float]:
    """Wait ``seconds``; fill ``res.busy`` with the machine's busy share meanwhile. Returns
    the window's (start, end) wall times."""
    busy = Busy()
    busy.start()
    t0 = time.time()
    await asyncio.sleep(seconds)
    t1 = time.time()
    res.busy = busy.stop()
    return t0, t1


def _tell_logs(group: ProcGroup) -> None:
    for p in group.procs:
        text = p.tail(600).strip()
        if text:
            print(f"  --- {p.name} log:\n{text}", file=sys.stderr)


# ---------------------------------------------------------------------------- agent chain
async def run_agents(K: int, mode: str, variant: Variant | None, args: argparse.Namespace,
                     logs: Path) -> Result:
    """A chain:{K+1} fleet of agents, a supervisor and an observer node."""
    from transport.bridge import Node
    from transport.codec import decode
    from transport.config import SessionSettings
    from transport.keys import FleetKeys
    from transport.messages import Event

    label = mode if variant is None else f"{mode}-{variant.name}"
    extra = list(variant.flags) if variant is not None else []
    res = Result(f"agents-{label}", K)
    n = K + 1
    ref = f"chain:{n}"
    keys = FleetKeys(f"chain{n}")
    port = free_port()
    seed = f"tcp/127.0.0.1:{port}"
    tail_id = n  # chain:N has ids 1..N, robot 1 the root, robot N the last follower
    sent_at: dict[tuple[int, int], float] = {}
    states: list[tuple[float, State]] = []  # (receive time, state)
    started: set[int] = set()
    lease = ["--lease-ms", str(args.lease_ms)]
    t0 = t1 = 0.0

    def on_state(key: str, payload: bytes, t_recv: float) -> None:
        try:
            s = decode(payload, State)
        except ValueError:
            return
        sent_at[(s.id, s.seq)] = s.t
        states.append((t_recv, s))

    def on_event(key: str, payload: bytes, t_recv: float) -> None:
        with contextlib.suppress(ValueError):
            ev = decode(payload, Event)
            if ev.what == "trajectory" and ev.robot is not None:
                started.add(ev.robot)

    node: Node | None = None
    with ProcGroup(logs / f"agents-{label}{K}") as group:
        try:
            if args.supervisor:
                group.spawn("supervisor", [*agent_cli(), "supervisor", "--scenario", ref,
                                           "--run-dir", str(logs / f"run-{label}{K}"),
                                           "--listen", seed, "--duration", "0",
                                           "--adopt-wait", "0.2", "--lead-in", "0.5",
                                           "--no-report", *lease])
                settings = SessionSettings(connect=(seed,), lease_ms=args.lease_ms)
            else:
                settings = SessionSettings(listen=(seed,), lease_ms=args.lease_ms)
            node = Node(settings, name="observer")
            await node.open()
            # "tail": only the last robot's states, as the bare chain's last relay records
            # only its stream (every other hop then has one subscriber, the next robot);
            # "none": the tail's until the chain delivers, then nothing (the window's states
            # are read from the supervisor's recording afterwards).
            # In batches, as the supervisor records: a wake-up of this process per state
            # would come at the moment the state's follower needs the machine
            watched = keys.all_states if args.observer == "all" else keys.state(tail_id)
            node.subscribe(watched, on_state, batch=OBSERVER_BATCH)
            for key in keys.event_keys:
                node.subscribe(key, on_event)
            if args.spawn == "fork" or (args.spawn == "auto" and n > FORK_THRESHOLD):
                # as clusterspace run starts a fleet this large
                group.spawner = Spawner(group.log_dir / "spawner.log", cwd=REPO)
            try:
                for rid in range(n, 0, -1):
                    group.spawn(f"agent{rid}", [*agent_cli(), "agent", "--scenario", ref,
                                                "--id", str(rid), "--connect", seed,
                                                "--control", mode, "--rate", str(args.rate),
                                                *lease, *extra])
            finally:
                if group.spawner is not None:
                    group.spawner.close()  # the agents run on
                    group.spawner = None

            def ready() -> bool:
                tail = [s for _, s in states[-4 * n:] if s.id == tail_id and s.src is not None]
                return bool(tail) and (not args.supervisor or len(started) == n)

            deadline = time.monotonic() + args.start_timeout
            while not ready() and time.monotonic() < deadline:
                if len(group.alive()) < len(group.procs):
                    break
                await asyncio.sleep(0.05)
            if not ready():
                res.note = (f"chain never delivered (trajectory started on {len(started)}/{n}, "
                            f"{len(group.alive())}/{len(group.procs)} processes running)")
                _tell_logs(group)
                return res
            if not args.supervisor:  # the observer starts the trajectory, as a supervisor
                from agents.scenario.catalog import resolve_scenario
                from transport.codec import encode
                from transport.messages import TrajectoryMsg

                spec = resolve_scenario(ref).trajectory.to_spec()
                traj = encode(TrajectoryMsg(rev=1, t0=time.time() + 0.2, spec=spec))
                for _ in range(2):  # (again, for an agent that missed the first)
                    node.publish(keys.trajectory, traj)
                    await asyncio.sleep(0.5)
            if args.observer == "none":  # off the chain's data path from here on
                node.unsubscribe(watched)
                states.clear()
            await asyncio.sleep(args.warmup if mode == "event" else args.periodic_warmup)
            t0, t1 = await _window(res, args.window)
            await asyncio.sleep(2 * OBSERVER_BATCH)  # the window's last batch is delivered
            if node.stats.coalesced:
                res.note = f"the observer dropped {node.stats.coalesced} states (batch full)"
        finally:
            if node is not None:
                node.close_sync()
            group.stop_all()
            res.bad_exits, res.stragglers = group.bad_exits(), list(group.stragglers)
    if args.observer == "none":
        states = recorded_states(logs / f"run-{label}{K}", ref)
        for _, s in states:
            sent_at[(s.id, s.seq)] = s.t
        if not states:
            res.note = "the supervisor's recording holds no state"
    window = [s for tr, s in states if t0 <= tr <= t1]
    for s in window:
        if s.src is None:
            continue
        if s.id == tail_id:
            res.tail_age.append((s.t - s.src.origin) * 1000.0)
            res.per_hop.append((s.t - s.src.origin) * 1000.0 / K)
        lt = sent_at.get((s.src.leader, s.src.leader_seq))
        if lt is not None:
            res.direct.append((s.t - lt) * 1000.0)
            res.direct_by_robot.setdefault(s.id, []).append((s.t - lt) * 1000.0)
    res.samples = len(res.per_hop)
    res.expected = round(args.window * args.rate)
    return res


def recorded_states(run_dir: Path, ref: str) -> list[tuple[float, State]]:
    """The states the supervisor of scenario ``ref`` recorded in ``run_dir``, each with its
    arrival time at the supervisor (:func:`agents.runs.runrecord.load_run`; none if it recorded
    nothing)."""
    from agents.runs.runrecord import load_run
    from agents.scenario.catalog import resolve_scenario

    try:
        data = load_run(run_dir, resolve_scenario(ref))
    except FileNotFoundError:
        return []
    return [(r["recv"], State(id=r["id"], seq=r["seq"], t=r["t"],
                              pose=(r["pose"][0], r["pose"][1], r["pose"][2]),
                              vel=(r["vel"][0], r["vel"][1], r["vel"][2]), role=r["role"],
                              src=None if (p := r["src"]) is None
                              else Provenance(p["leader"], p["leader_seq"], p["origin"])))
            for rows in data.states.values() for r in rows]


# ----------------------------------------------------------------------------- variants
def agent_help() -> str:
    """The text of ``agent --help`` (empty if it fails)."""
    try:
        res = subprocess.run([*agent_cli(), "agent", "--help"], cwd=REPO, capture_output=True,
                             text=True, timeout=60)
    except subprocess.TimeoutExpired:
        return ""
    return res.stdout if res.returncode == 0 else ""


def supported(variants: list[Variant]) -> tuple[list[Variant], list[str]]:
    """The variants whose flags ``agent --help`` lists, and a note for each one skipped."""
    def name(flag: str) -> str:
        return flag.split("=", 1)[0]

    flags = {f for v in variants for f in v.flags if f.startswith("--")}
    if not flags:
        return variants, []
    text = agent_help()
    if not text:
        return [], ["`agent --help` failed: periodic variants not run"]
    keep, notes = [], []
    for v in variants:
        missing = [name(f) for f in v.flags if f.startswith("--")
                   and re.search(rf"(?<![\w-]){re.escape(name(f))}(?![\w-])", text) is None]
        if missing:
            notes.append(f"periodic variant {v.name!r} skipped: `agent --help` lists no "
                         f"{', '.join(missing)}")
        else:
            keep.append(v)
    return keep, notes


def parse_variants(text: str) -> list[Variant]:
    """Comma-separated periodic variants: a known name, or ``NAME=AGENT-FLAGS``."""
    out: list[Variant] = []
    for part in (x.strip() for x in text.split(",")):
        if not part:
            continue
        name, eq, flags = part.partition("=")
        name = name.strip()
        if not name.isidentifier():
            raise argparse.ArgumentTypeError(f"bad periodic variant name {name!r}")
        if eq:
            out.append(Variant(name, tuple(shlex.split(flags))))
        elif name in PERIODIC_VARIANTS:
            out.append(Variant(name, tuple(PERIODIC_VARIANTS[name])))
        else:
            raise argparse.ArgumentTypeError(
                f"unknown periodic variant {name!r}: use {', '.join(PERIODIC_VARIANTS)} or "
                "NAME=AGENT-FLAGS")
    if len({v.name for v in out}) != len(out):
        raise argparse.ArgumentTypeError(f"periodic variant names repeat in {text!r}")
    return out
