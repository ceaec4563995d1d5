"""Per-hop latency of a chain of clusterspace agents against a bare Zenoh relay chain, measured
side by side in one run.

Run from the repository root::

    .venv/bin/python bench/hop_latency.py                    # K = 1, 2, 4, 8; about 4 minutes
    .venv/bin/python bench/hop_latency.py --hops 1,4 --window 8   # shorter
    .venv/bin/python bench/hop_latency.py --no-periodic --keep-logs /tmp/hops

For each number of hops K, one after the other (bare K, agents K, bare K+1, ...):

(a) **bare relay**: K+1 processes of pure zenoh-python (bench/_relay.py, no project code).
    Process 0 publishes a timestamped payload of the size of a follower's State message at
    20 Hz on ``r/0``; process k subscribes ``r/(k-1)`` and republishes on ``r/k`` from inside
    the Zenoh callback; process K records receive time minus origin time. Per hop = that / K.
(b) **agents, event mode**: ``agent --scenario chain:{K+1} --control event`` for every robot,
    plus a supervisor that starts the (sine) trajectory, so the leader moves. An observer node
    in this process subscribes to every state. Per hop = information age of the last robot's
    states (``State.t - State.src.origin``) / K; "direct" per hop = a follower's ``State.t``
    minus the send time of the leader state it used (``src.leader``, ``src.leader_seq``),
    pooled over the K followers.

Then the same agent chain in **periodic** mode (20 Hz) for K = 2 and 4 (``--periodic-hops``),
where each hop should add about half a control period (25 ms) on average.

All processes are Zenoh peers on 127.0.0.1 with multicast scouting off; everyone connects to
one seed (relay process 0, or the supervisor) and gossip forms the mesh. The first
``--warmup`` seconds after the chain delivers are dropped, then ``--window`` seconds are kept.
The machine's CPU load in each window is printed too (these VMs are shared and noisy).
Nothing is asserted: the script prints medians, 99th percentiles and ratios.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import shutil
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._common import (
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

RELAY = Path(__file__).resolve().parent / "_relay.py"
#: Size of the bare relay payload: an encoded follower State is about 156 bytes.
PAYLOAD_BYTES = 156


@dataclass
class Result:
    """Per-hop samples (ms) of one configuration."""

    what: str
    hops: int
    per_hop: list[float] = field(default_factory=list)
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
                                      "--out", str(out)])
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
async def run_agents(K: int, mode: str, args: argparse.Namespace, logs: Path) -> Result:
    """A chain:{K+1} fleet of agents, a supervisor and an observer node."""
    from transport.bridge import Node
    from transport.codec import Event, State, decode
    from transport.config import SessionSettings
    from transport.keys import FleetKeys

    res = Result(f"agents-{mode}", K)
    n = K + 1
    ref = f"chain:{n}"
    keys = FleetKeys(f"chain{n}")
    port = free_port()
    seed = f"tcp/127.0.0.1:{port}"
    tail_id = n  # chain:N has ids 1..N, robot 1 the root, robot N the last follower
    sent_at: dict[tuple[int, int], float] = {}
    states: list[tuple[float, State]] = []  # (receive time, state)
    started: set[int] = set()
    lease = ["--lease-ms", "500"]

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
    with ProcGroup(logs / f"agents-{mode}{K}") as group:
        try:
            if args.supervisor:
                group.spawn("supervisor", [*agent_cli(), "supervisor", "--scenario", ref,
                                           "--run-dir", str(logs / f"run-{mode}{K}"),
                                           "--listen", seed, "--duration", "0",
                                           "--adopt-wait", "0.2", "--lead-in", "0.5",
                                           "--no-report", *lease])
                settings = SessionSettings(connect=(seed,), lease_ms=500)
            else:
                settings = SessionSettings(listen=(seed,), lease_ms=500)
            node = Node(settings, name="observer")
            await node.open()
            node.subscribe(keys.all_states, on_state)
            node.subscribe(keys.events, on_event)
            for rid in range(n, 0, -1):
                group.spawn(f"agent{rid}", [*agent_cli(), "agent", "--scenario", ref,
                                            "--id", str(rid), "--connect", seed,
                                            "--control", mode, "--rate", str(args.rate),
                                            *lease])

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
            await asyncio.sleep(args.warmup)
            busy = Busy()
            busy.start()
            t0 = time.time()
            await asyncio.sleep(args.window)
            t1 = time.time()
            res.busy = busy.stop()
        finally:
            if node is not None:
                node.close_sync()
            group.stop_all()
            res.bad_exits, res.stragglers = group.bad_exits(), list(group.stragglers)
    window = [s for tr, s in states if t0 <= tr <= t1]
    for s in window:
        if s.src is None:
            continue
        if s.id == tail_id:
            res.per_hop.append((s.t - s.src.origin) * 1000.0 / K)
        lt = sent_at.get((s.src.leader, s.src.leader_seq))
        if lt is not None:
            res.direct.append((s.t - lt) * 1000.0)
            res.direct_by_robot.setdefault(s.id, []).append((s.t - lt) * 1000.0)
    res.samples = len(res.per_hop)
    res.expected = round(args.window * args.rate)
    return res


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


def _status(r: Result) -> str:
    extra = ""
    if r.note:
        extra += f" NOTE: {r.note}"
    if r.stragglers:
        extra += f" did not exit on SIGTERM (killed): {', '.join(r.stragglers)}"
    elif r.bad_exits:
        extra += f" exit codes: {r.bad_exits}"
    return (f"  {r.what:16s} K={r.hops}: {r.samples}/{r.expected} samples, per hop p50 "
            f"{fmt(r.p(50), 3)} ms p99 {fmt(r.p(99), 3)} ms, machine busy "
            f"{fmt(r.busy * 100, 0)}%{extra}")


async def amain(args: argparse.Namespace, logs: Path) -> None:
    pairs: list[tuple[Result, Result]] = []
    for K in args.hops:
        bare = await run_bare(K, args, logs)
        print(_status(bare), flush=True)
        agents = await run_agents(K, "event", args, logs)
        print(_status(agents), flush=True)
        pairs.append((bare, agents))
    periodic: list[Result] = []
    for K in args.periodic_hops:
        r = await run_agents(K, "periodic", args, logs)
        print(_status(r), flush=True)
        periodic.append(r)

    print("\nEvent-driven agent chain against a bare Zenoh relay chain (per hop, ms):\n")
    rows = []
    for bare, ag in pairs:
        ratio = ag.p(50) / bare.p(50) if bare.p(50) > 0 else float("nan")
        rows.append([str(bare.hops), fmt(bare.p(50), 3), fmt(bare.p(99), 3),
                     fmt(ag.p(50), 3), fmt(ag.p(99), 3), fmt(ratio, 1),
                     fmt(ag.p(50, True), 3), fmt(ag.p(99, True), 3),
                     f"{bare.samples}/{ag.samples}",
                     f"{fmt(bare.busy * 100, 0)}/{fmt(ag.busy * 100, 0)}"])
    print(table(["K", "bare p50", "bare p99", "agent p50", "agent p99", "ratio p50",
                 "direct p50", "direct p99", "samples b/a", "busy % b/a"], rows))
    if periodic:
        half = 500.0 / args.rate
        print(f"\nPeriodic agent chain at {args.rate:g} Hz (per hop, ms; half a period is "
              f"{half:.1f} ms):\n")
        rows = [[str(r.hops), fmt(r.p(50), 2), fmt(r.p(99), 2), fmt(r.p(50, True), 2),
                 fmt(r.p(99, True), 2), fmt(r.p(50) / half, 2),
                 " ".join(fmt(percentile(v, 50), 1) for _, v in sorted(r.direct_by_robot.items())),
                 str(r.samples), fmt(r.busy * 100, 0)] for r in periodic]
        print(table(["K", "age/K p50", "age/K p99", "direct p50", "direct p99",
                     "age/K p50 / half period", "direct p50 of each follower", "samples",
                     "busy %"], rows))
        print("\n(each follower's loop runs at a fixed phase to its leader's, so its wait is "
              "one draw from [0, period) that holds for the whole run: only the mean over many "
              "hops or runs is half a period)")
    print("\nper hop = end-to-end (bare: receive - origin at the last relay; agents: State.t - "
          "src.origin of the last robot) / K; direct = follower State.t - send time of the "
          "leader state it used, all followers pooled; busy = whole-machine CPU in the window.")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hops", type=_ints, default=[1, 2, 4, 8], help="K values (default 1,2,4,8)")
    ap.add_argument("--periodic-hops", type=_ints, default=[2, 4],
                    help="K values of the periodic-mode chain (default 2,4)")
    ap.add_argument("--no-periodic", action="store_true", help="skip the periodic-mode chain")
    ap.add_argument("--window", type=float, default=20.0,
                    help="measurement window per configuration, s (default 20)")
    ap.add_argument("--warmup", type=float, default=1.5,
                    help="seconds dropped after the chain first delivers (default 1.5)")
    ap.add_argument("--rate", type=float, default=20.0, help="publish/control rate, Hz")
    ap.add_argument("--start-timeout", type=float, default=40.0,
                    help="longest wait for a chain to start delivering, s")
    ap.add_argument("--no-supervisor", dest="supervisor", action="store_false",
                    help="run the agent chains without a supervisor (the leader holds still)")
    ap.add_argument("--keep-logs", type=Path, default=None,
                    help="keep process logs in this folder (default: a temporary folder)")
    args = ap.parse_args()
    if args.no_periodic:
        args.periodic_hops = []
    exit_on_signals()
    print_machine()
    t_start = time.monotonic()
    logs = args.keep_logs or Path(tempfile.mkdtemp(prefix="hop_latency-"))
    logs.mkdir(parents=True, exist_ok=True)
    try:
        asyncio.run(amain(args, logs))
    finally:
        if args.keep_logs is None:
            shutil.rmtree(logs, ignore_errors=True)
    print(f"\ntotal time {time.monotonic() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
