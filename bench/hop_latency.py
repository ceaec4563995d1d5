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
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agents.fleet.spawner import FORK_THRESHOLD
from bench import cli
from bench._common import fmt, percentile, table
from bench.chains import Result, Variant, parse_variants, run_agents, run_bare, supported

#: Aims of issue #8.
EVENT_RATIO_AIM = 2.0
PERIODIC_HOP_AIM_MS = 5.0


# ------------------------------------------------------------------------------------ main
def _tail(text: str) -> int:
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v != 0 and v < 2:
        raise argparse.ArgumentTypeError(f"expected 0 (skip) or at least 2 robots, got {v}")
    return v


def _status(r: Result) -> str:
    return " ".join([f"  {r.what:22s} K={r.hops}: {r.samples}/{r.expected} samples, per hop "
                     f"p50 {fmt(r.p(50), 3)} ms p99 {fmt(r.p(99), 3)} ms, machine busy "
                     f"{fmt(r.busy * 100, 0)}%",
                     *cli.problems([r.note] if r.note else [], r.stragglers, r.bad_exits)])


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 and not math.isnan(a) else math.nan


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
        cli.progress(f"[{done}/{total}]" + _status(r))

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
    sup = ("with a supervisor recording every state" if args.supervisor
           else "without a supervisor")
    obs = {"all": "every robot", "tail": "the last robot only",
           "none": "no robot in the window (states read from the supervisor's recording)"
           }[args.observer]
    aims: list[str] = []
    for bare, ag in pairs:
        ratio = _ratio(ag.p(50), bare.p(50))
        aims.append(f"K = {ag.hops}: event-mode hop p50 {fmt(ag.p(50), 3)} ms <= "
                    f"{EVENT_RATIO_AIM:g} x bare {fmt(bare.p(50), 3)} ms (ratio "
                    f"{fmt(ratio, 2)}): {cli.verdict(ratio <= EVENT_RATIO_AIM)}")
    tail_periodic = [r for r in tails if r.what.startswith("agents-periodic")]
    for r in [r for _, r in periodic] + tail_periodic:
        p50 = r.p(50)
        where = " (tail chain)" if r in tail_periodic else ""
        aims.append(f"{r.what[len('agents-'):]}, K = {r.hops}{where}: hop p50 (age/K) "
                    f"{fmt(p50, 2)} ms <= {PERIODIC_HOP_AIM_MS:g} ms at {args.rate:g} Hz: "
                    f"{cli.verdict(p50 <= PERIODIC_HOP_AIM_MS)}")
    if not periodic:
        aims.append("periodic hop p50 <= 5 ms: not measured (no periodic variant ran)")
    aims += [f"NOTE: {note}" for note in notes]
    cli.print_aims(aims, preface=f"(agent chains {sup}; the observer subscribed to {obs})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--hops", type=cli.ints(1), default=[1, 4, 8],
                    help="K values of the event-mode and bare chains (default 1,4,8)")
    ap.add_argument("--periodic-hops", type=cli.ints(1), default=[4],
                    help="K values of the periodic-mode chains (default 4)")
    ap.add_argument("--periodic-modes", type=parse_variants,
                    default=parse_variants("free,locked"),
                    help="periodic variants: free (--free-run), locked (--phase-lock), or "
                    "NAME=AGENT-FLAGS; comma-separated (default free,locked)")
    ap.add_argument("--no-periodic", action="store_true",
                    help="skip the periodic-mode chains (also in the tail chain)")
    ap.add_argument("--tail-robots", type=_tail, default=20,
                    help="robots in the long chain whose tail age is measured in every mode "
                    "(default 20; 0 skips it)")
    cli.add_window(ap, 15.0, settle=None)
    ap.add_argument("--warmup", type=cli.nonneg, default=1.5,
                    help="seconds dropped after the chain first delivers (default 1.5)")
    ap.add_argument("--periodic-warmup", type=cli.nonneg, default=3.0,
                    help="the same in periodic mode, where a phase lock may need to settle "
                    "(default 3)")
    cli.add_rate(ap)
    cli.add_lease(ap)
    ap.add_argument("--start-timeout", type=cli.positive, default=40.0,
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
    cli.add_spawn(ap, FORK_THRESHOLD)
    cli.add_keep_logs(ap)
    args = ap.parse_args()
    if args.observer == "none" and not args.supervisor:
        ap.error("--observer none (the default) reads the states from the supervisor's "
                 "recording: with --no-supervisor, choose --observer all or tail")
    if args.no_periodic:
        args.periodic_hops, args.periodic_modes = [], []
    with cli.study(args.keep_logs, "hop_latency-") as logs:
        variants, notes = supported(args.periodic_modes) if args.periodic_modes else ([], [])
        for note in notes:
            cli.progress(f"note: {note}")
        pairs, periodic, tails = asyncio.run(run_all(args, logs, variants))
        print_tables(args, pairs, periodic, tails, notes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
