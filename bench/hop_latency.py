"""Per-hop latency of a chain of clusterspace agents against a bare Zenoh relay chain, measured
side by side in one run, in event mode and in each periodic-mode variant, and the age at the
tail of a long chain in every mode.

Run from the repository root::

    .venv/bin/python bench/hop_latency.py                    # defaults below; about 5 minutes
    .venv/bin/python bench/hop_latency.py --hops 1,4 --window 5 --periodic-hops 2 --tail-robots 0
    .venv/bin/python bench/hop_latency.py --periodic-modes free --keep-logs /tmp/hops

In this order:

(a) for each number of hops K (``--hops``, default 1,4,8), back to back:
    **bare relay**: K+1 processes of pure zenoh-python (bench/_relay.py, no project code).
    Process 0 publishes a timestamped payload of the size of a follower's State message at
    20 Hz on ``r/0``; process k subscribes ``r/(k-1)`` and republishes on ``r/k`` from inside
    the Zenoh callback; process K records receive time minus origin time. Per hop = that / K.
    **agents, event mode**: ``agent --scenario chain:{K+1} --control event`` for every robot,
    plus a supervisor, which starts the (sine) trajectory, so the leader moves, and records
    every state with its arrival time. An observer node in this process watches the last robot
    until the chain delivers, then lets go, and the window's states are read from the
    supervisor's recording afterwards (``--observer``, below). Per hop = information age of
    the last robot's states (``State.t - State.src.origin``) / K; "direct" per hop = a
    follower's ``State.t`` minus the send time of the leader state it used (``src.leader``,
    ``src.leader_seq``), pooled over the K followers.
(b) the same agent chain in **periodic** mode at 20 Hz for each ``--periodic-hops`` K (default
    4) and each ``--periodic-modes`` variant: ``free`` runs ``--free-run`` loops, ``locked``
    adds ``--phase-lock`` to every agent's command line (a follower stepping right after its
    leader's state arrives), ``NAME=ARGS`` any other agent flags. A variant whose flags
    ``agent --help`` does not list is skipped with a note.
(c) a chain of ``--tail-robots`` robots (default 20; 0 skips it): the bare relay, event mode and
    every periodic variant, each reporting the age at the tail (end to end, ms).

The aims of issue #8 are printed with "met" / "not met": an event-mode hop p50 at most 2x the
bare relay's at each K, and a periodic hop p50 (age / K) of at most 5 ms at 20 Hz (which needs
phase locking; ``free`` is not expected to meet it).

How many processes receive each state matters on two cores: in the bare chain a hop's stream
has one subscriber (the next relay), while an agent's state has the two it has in a real run,
its follower and the supervisor (``--observer none``, the default). ``--observer all`` adds
the observer on every state, taking them in batches every 50 ms as the supervisor does (the
default until 2026-12-21: BENCHMARKS.md's earlier tables). ``--no-supervisor --observer
tail`` gives the agent chain the bare chain's fan-out: the observer starts the trajectory
itself and subscribes to the last robot only (no "direct" column then). BENCHMARKS.md
quotes them.

All processes are Zenoh peers on 127.0.0.1 with multicast scouting off and the same lease;
everyone connects to one seed (relay process 0, or the supervisor) and gossip forms the mesh.
The first ``--warmup`` seconds after the chain delivers (``--periodic-warmup`` in periodic
mode, where a phase lock may need a few periods to settle) are dropped, then ``--window``
seconds are kept. The machine's CPU load in each window is printed too (these VMs are shared
and noisy). Progress goes to stderr, the tables to stdout.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agents.fleet.spawner import FORK_THRESHOLD, Spawner
from bench._common import (
    REPO,
    ProcGroup,
    agent_cli,
    exit_on_signals,
    fmt,
    free_port,
    machine_cpu,
    percentile,
    print_machine,
    table,
)
from transport.messages import Provenance, State

RELAY = Path(__file__).resolve().parent / "_relay.py"
#: Size of the bare relay payload: an encoded follower State is about 156 bytes.
PAYLOAD_BYTES = 156
#: Known periodic-mode variants: name -> extra agent flags.
PERIODIC_VARIANTS: dict[str, list[str]] = {"free": ["--free-run"], "locked": ["--phase-lock"]}
#: Aims of issue #8.
EVENT_RATIO_AIM = 2.0
#: The observer takes the agents' states in batches, every this many seconds
#: (``Node.subscribe(batch=...)``), as the supervisor records them
OBSERVER_BATCH = 0.05
PERIODIC_HOP_AIM_MS = 5.0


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


class Busy:
    """Machine-wide CPU busy share between :meth:`start` and :meth:`stop`."""

    def start(self) -> None:
        self.b0, self.t0 = machine_cpu()

    def stop(self) -> float:
        b1, t1 = machine_cpu()
        return (b1 - self.b0) / max(t1 - self.t0, 1e-9)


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
        busy = Busy()
        busy.start()
        t0 = time.time()
        await asyncio.sleep(args.window)
        t1 = time.time()
        res.busy = busy.stop()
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
            node.subscribe(keys.events, on_event)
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
            busy = Busy()
            busy.start()
            t0 = time.time()
            await asyncio.sleep(args.window)
            t1 = time.time()
            res.busy = busy.stop()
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


# ------------------------------------------------------------------------------------ main
def _ints(text: str) -> list[int]:
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        msg = f"expected comma-separated integers, got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"expected integers >= 1, got {text!r}")
    return vals


def _variants(text: str) -> list[Variant]:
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


def _tail(text: str) -> int:
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v != 0 and v < 2:
        raise argparse.ArgumentTypeError(f"expected 0 (skip) or at least 2 robots, got {v}")
    return v


def _lease(text: str) -> int:
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 100 <= v <= 60_000:
        raise argparse.ArgumentTypeError(f"lease must be within 100..60000 ms, got {v}")
    return v


def _status(r: Result) -> str:
    extra = ""
    if r.note:
        extra += f" NOTE: {r.note}"
    if r.stragglers:
        extra += f" did not exit on SIGTERM (killed): {', '.join(r.stragglers)}"
    elif r.bad_exits:
        extra += f" exit codes: {r.bad_exits}"
    return (f"  {r.what:22s} K={r.hops}: {r.samples}/{r.expected} samples, per hop p50 "
            f"{fmt(r.p(50), 3)} ms p99 {fmt(r.p(99), 3)} ms, machine busy "
            f"{fmt(r.busy * 100, 0)}%{extra}")


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 and not math.isnan(a) else math.nan


def _verdict(ok: bool) -> str:
    return "met" if ok else "not met"


async def run_all(args: argparse.Namespace, logs: Path, variants: list[Variant]
                  ) -> tuple[list[tuple[Result, Result]], list[tuple[Variant, Result]],
                             list[Result]]:
    """Every configuration in order, with a progress line on stderr after each."""
    total = (2 * len(args.hops) + len(variants) * len(args.periodic_hops)
             + (2 + len(variants) if args.tail_robots else 0))
    done = 0

    def report(r: Result) -> None:
        nonlocal done
        done += 1
        print(f"[{done}/{total}]" + _status(r), file=sys.stderr, flush=True)

    pairs: list[tuple[Result, Result]] = []
    for K in args.hops:
        bare = await run_bare(K, args, logs)
        report(bare)
        agents = await run_agents(K, "event", None, args, logs)
        report(agents)
        pairs.append((bare, agents))
    periodic: list[tuple[Variant, Result]] = []
    for v in variants:
        for K in args.periodic_hops:
            r = await run_agents(K, "periodic", v, args, logs)
            report(r)
            periodic.append((v, r))
    tails: list[Result] = []
    if args.tail_robots:
        K = args.tail_robots - 1
        r = await run_bare(K, args, logs)
        report(r)
        tails.append(r)
        r = await run_agents(K, "event", None, args, logs)
        report(r)
        tails.append(r)
        for v in variants:
            r = await run_agents(K, "periodic", v, args, logs)
            report(r)
            tails.append(r)
    return pairs, periodic, tails


def print_tables(args: argparse.Namespace, pairs: list[tuple[Result, Result]],
                 periodic: list[tuple[Variant, Result]], tails: list[Result],
                 notes: list[str]) -> None:
    print(f"\nEvent-driven agent chain against a bare Zenoh relay chain (per hop, ms; lease "
          f"{args.lease_ms} ms, window {args.window:g} s):\n")
    rows = []
    for bare, ag in pairs:
        rows.append([str(bare.hops), fmt(bare.p(50), 3), fmt(bare.p(99), 3),
                     fmt(ag.p(50), 3), fmt(ag.p(99), 3), fmt(_ratio(ag.p(50), bare.p(50)), 2),
                     fmt(ag.p(50, True), 3), fmt(ag.p(99, True), 3),
                     f"{bare.samples}/{ag.samples}",
                     f"{fmt(bare.busy * 100, 0)}/{fmt(ag.busy * 100, 0)}"])
    print(table(["K", "bare p50", "bare p99", "agent p50", "agent p99", "ratio p50",
                 "direct p50", "direct p99", "samples b/a", "busy % b/a"], rows))
    half = 500.0 / args.rate
    if periodic:
        print(f"\nPeriodic agent chain at {args.rate:g} Hz (per hop, ms; half a period is "
              f"{half:.1f} ms):\n")
        rows = [[v.name, " ".join(v.flags) or "-", str(r.hops), fmt(r.p(50), 2),
                 fmt(r.p(99), 2), fmt(r.p(50, True), 2), fmt(r.p(99, True), 2),
                 fmt(r.p(50) / half, 2),
                 " ".join(fmt(percentile(x, 50), 1) for _, x in sorted(r.direct_by_robot.items())),
                 f"{r.samples}/{r.expected}", fmt(r.busy * 100, 0)] for v, r in periodic]
        print(table(["variant", "agent flags", "K", "age/K p50", "age/K p99", "direct p50",
                     "direct p99", "age/K p50 / half period", "direct p50 of each follower",
                     "samples", "busy %"], rows))
        print("\n(free-running loops keep a fixed phase to their leader's, so each follower's "
              "wait is one draw from [0, period) that holds for the whole run: only the mean "
              "over many hops or runs is half a period)")
    if tails:
        print(f"\nAge at the tail of a chain of {args.tail_robots} robots ({args.tail_robots - 1} "
              "hops; ms, end to end):\n")
        base = tails[0].p(50)  # the bare relay runs first
        rows = [[r.what, fmt(percentile(r.tail_age, 50), 1), fmt(percentile(r.tail_age, 99), 1),
                 fmt(r.p(50), 2), fmt(_ratio(r.p(50), base), 1), f"{r.samples}/{r.expected}",
                 fmt(r.busy * 100, 0), r.note or ""] for r in tails]
        print(table(["chain", "tail age p50", "tail age p99", "per hop p50",
                     "per hop p50 / bare", "samples", "busy %", "note"], rows))
    print("\nper hop = end-to-end (bare: receive - origin at the last relay; agents: State.t - "
          "src.origin of the last robot) / K; direct = follower State.t - send time of the "
          "leader state it used, all followers pooled; busy = whole-machine CPU in the window.")
    print("\nAims (issue #8):\n")
    sup = ("with a supervisor recording every state" if args.supervisor
           else "without a supervisor")
    obs = {"all": "every robot", "tail": "the last robot only",
           "none": "no robot in the window (states read from the supervisor's recording)"
           }[args.observer]
    print(f"(agent chains {sup}; the observer subscribed to {obs})\n")
    for bare, ag in pairs:
        ratio = _ratio(ag.p(50), bare.p(50))
        print(f"- K = {ag.hops}: event-mode hop p50 {fmt(ag.p(50), 3)} ms <= "
              f"{EVENT_RATIO_AIM:g} x bare {fmt(bare.p(50), 3)} ms (ratio {fmt(ratio, 2)}): "
              f"{_verdict(ratio <= EVENT_RATIO_AIM)}")
    tail_periodic = [r for r in tails if r.what.startswith("agents-periodic")]
    for r in [r for _, r in periodic] + tail_periodic:
        p50 = r.p(50)
        where = " (tail chain)" if r in tail_periodic else ""
        print(f"- {r.what[len('agents-'):]}, K = {r.hops}{where}: hop p50 (age/K) {fmt(p50, 2)} "
              f"ms <= {PERIODIC_HOP_AIM_MS:g} ms at {args.rate:g} Hz: "
              f"{_verdict(p50 <= PERIODIC_HOP_AIM_MS)}")
    if not periodic:
        print("- periodic hop p50 <= 5 ms: not measured (no periodic variant ran)")
    for note in notes:
        print(f"- NOTE: {note}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hops", type=_ints, default=[1, 4, 8],
                    help="K values of the event-mode and bare chains (default 1,4,8)")
    ap.add_argument("--periodic-hops", type=_ints, default=[4],
                    help="K values of the periodic-mode chains (default 4)")
    ap.add_argument("--periodic-modes", type=_variants,
                    default=_variants("free,locked"),
                    help="periodic variants: free (--free-run), locked (--phase-lock), or "
                    "NAME=AGENT-FLAGS; comma-separated (default free,locked)")
    ap.add_argument("--no-periodic", action="store_true",
                    help="skip the periodic-mode chains (also in the tail chain)")
    ap.add_argument("--tail-robots", type=_tail, default=20,
                    help="robots in the long chain whose tail age is measured in every mode "
                    "(default 20; 0 skips it)")
    ap.add_argument("--window", type=_positive, default=15.0,
                    help="measurement window per configuration, s (default 15)")
    ap.add_argument("--warmup", type=_nonneg, default=1.5,
                    help="seconds dropped after the chain first delivers (default 1.5)")
    ap.add_argument("--periodic-warmup", type=_nonneg, default=3.0,
                    help="the same in periodic mode, where a phase lock may need to settle "
                    "(default 3)")
    ap.add_argument("--rate", type=_positive, default=20.0, help="publish/control rate, Hz")
    ap.add_argument("--lease-ms", type=_lease, default=500,
                    help="zenoh link lease of every process, 100..60000 (default 500)")
    ap.add_argument("--start-timeout", type=_positive, default=40.0,
                    help="longest wait for a chain to start delivering, s")
    ap.add_argument("--no-supervisor", dest="supervisor", action="store_false",
                    help="run the agent chains without a supervisor (the observer starts the "
                    "trajectory; nothing records every state)")
    ap.add_argument("--observer", choices=["all", "tail", "none"], default="none",
                    help="the observer subscribes to every robot's states (all), to the last "
                    "robot's only (tail: each other state then has one subscriber besides "
                    "the supervisor, its follower), or to none once the chain delivers "
                    "(none: the window's states are read from the supervisor's recording "
                    "afterwards, so each state has the receivers it has in a real run, its "
                    "follower and the supervisor; needs the supervisor) (default none)")
    ap.add_argument("--spawn", choices=["auto", "fork", "exec"], default="auto",
                    help="how agents start: forked by the fork server (agents/fleet/spawner.py), "
                    f"exec'd one by one, or auto: forked above {FORK_THRESHOLD} robots, as "
                    "clusterspace run does (default auto)")
    ap.add_argument("--keep-logs", type=Path, default=None,
                    help="keep process logs in this folder (default: a temporary folder)")
    args = ap.parse_args()
    if args.observer == "none" and not args.supervisor:
        ap.error("--observer none (the default) reads the states from the supervisor's "
                 "recording: with --no-supervisor, choose --observer all or tail")
    if args.no_periodic:
        args.periodic_hops, args.periodic_modes = [], []
    exit_on_signals()
    print_machine()
    variants, notes = supported(args.periodic_modes) if args.periodic_modes else ([], [])
    for note in notes:
        print(f"note: {note}", file=sys.stderr, flush=True)
    t_start = time.monotonic()
    logs = args.keep_logs or Path(tempfile.mkdtemp(prefix="hop_latency-"))
    logs.mkdir(parents=True, exist_ok=True)
    try:
        pairs, periodic, tails = asyncio.run(run_all(args, logs, variants))
    finally:
        if args.keep_logs is None:
            shutil.rmtree(logs, ignore_errors=True)
    print_tables(args, pairs, periodic, tails, notes)
    print(f"\ntotal time {time.monotonic() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
