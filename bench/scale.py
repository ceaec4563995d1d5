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
The fleets are :mod:`bench.fleetrun`'s, the measuring :mod:`bench.harness`'s.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable
from functools import partial
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agents.fleet.spawner import FORK_THRESHOLD
from bench import cli
from bench._common import (
    fmt,
    maximum,
    median,
    minimum,
    percentile,
    table,
)
from bench.fleetrun import FLEETS, TOPOLOGIES, check_runtime, run_config, run_together
from bench.harness import EXIT_GRACE_S, Outcome


def _secs(x: float) -> str:
    return "never" if x == math.inf else fmt(x, 2)


def progress_line(o: Outcome) -> str:
    s = (f"  {o.fleet:6s} {o.topology:6s} N={o.n:3d}: tokens {fmt(o.t_tokens)} s, states "
         f"{fmt(o.t_states)} s; CPU {fmt(o.cpu_fleet * 100, 0)}% (machine "
         f"{fmt(o.machine_busy * 100, 0)}%); delivered {o.delivered}/{o.expected}; exit max "
         f"{_secs(o.exit_max)} s; {o.elapsed:.0f} s ("
         + ", ".join(f"{k} {v:.0f} s" for k, v in o.phases.items()) + ")")
    return "\n    ".join([s, *cli.problems(o.notes, o.stragglers, o.bad_exits, o.silent_ids)])


#: rows of the side-by-side table: label, value of an outcome, digits, show agents/bare ratio
ROWS: list[tuple[str, Callable[[Outcome], float], int, bool]] = [
    ("CPU fleet, % of all cores", lambda o: o.cpu_fleet * 100, 1, True),
    ("CPU per process per step p50, ms", lambda o: median(o.ms_per_step), 3, True),
    ("CPU per process per step max, ms", lambda o: maximum(o.ms_per_step), 3, True),
    ("CPU router, %", lambda o: o.cpu_router * 100, 1, True),
    ("CPU observer, %", lambda o: o.cpu_observer * 100, 1, False),
    ("machine busy, %", lambda o: o.machine_busy * 100, 0, False),
    ("of which host steal, %", lambda o: o.steal * 100, 1, False),
    ("threads per process p50", lambda o: median([float(t) for t in o.threads]), 0, True),
    ("RSS per process p50, MB", lambda o: median(o.rss), 1, True),
    ("RSS per process max, MB", lambda o: maximum(o.rss), 1, True),
    ("PSS per process p50, MB", lambda o: median(o.pss), 1, True),
    ("PSS per process max, MB", lambda o: maximum(o.pss), 1, True),
    ("router RSS, MB", lambda o: o.router_rss, 1, True),
    ("delivered, %", lambda o: o.share * 100, 2, False),
    ("rate p50, Hz", lambda o: median(o.rates), 2, False),
    ("rate min, Hz", lambda o: minimum(o.rates), 2, False),
    ("latency p50, ms", lambda o: percentile(o.latency, 50), 2, True),
    ("latency p99, ms", lambda o: percentile(o.latency, 99), 2, True),
    ("hop age p50, ms", lambda o: percentile(o.hop_age, 50), 1, False),
    ("hop age p99, ms", lambda o: percentile(o.hop_age, 99), 1, False),
    ("tail age p50, ms", lambda o: percentile(o.tail_age, 50), 0, False),
    ("tail age p99, ms", lambda o: percentile(o.tail_age, 99), 0, False),
    ("all tokens after last spawn, s", lambda o: o.t_tokens, 2, True),
    ("all states after last spawn, s", lambda o: o.t_states, 2, True),
    ("exit after SIGTERM p50, s", lambda o: median(o.exit_s), 2, True),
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
    counts: list[tuple[str, Callable[[Outcome], str]]] = [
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


def targets(results: list[Outcome]) -> list[str]:
    """The aims of issue #8, each with met / not met (or why it was not measured)."""
    by = {(o.fleet, o.topology, o.n): o for o in results}
    lines: list[str] = []
    # 1. CPU at N = 50
    pairs = [(by[("agents", t, 50)], by[("bare", t, 50)]) for t in TOPOLOGIES
             if ("agents", t, 50) in by and ("bare", t, 50) in by]
    for ag, ba in pairs:
        r = ag.cpu_fleet / ba.cpu_fleet if ba.cpu_fleet > 0 else math.nan
        lines.append(f"N = 50 {ag.topology}: agents' CPU {fmt(ag.cpu_fleet * 100, 1)}% <= 1.25 x "
                     f"bare {fmt(ba.cpu_fleet * 100, 1)}% (ratio {fmt(r, 2)}): "
                     f"{cli.verdict(r <= 1.25)}")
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
                     f"{cli.verdict(share >= 99.9)}"
                     + also(lambda o: f"{fmt(o.share * 100, 2)}%"))
        rmin = minimum(a.rates) if not a.silent else 0.0
        lines.append(f"N = 100 router: every robot >= 19.5 Hz (min {fmt(rmin, 2)} Hz, "
                     f"{a.silent} silent): {cli.verdict(rmin >= 19.5)}"
                     + also(lambda o: f"min {fmt(minimum(o.rates), 2)} Hz"))
        p99 = percentile(a.latency, 99)
        lines.append(f"N = 100 router: latency p99 {fmt(p99, 2)} ms < 50 ms: "
                     f"{cli.verdict(p99 < 50)}"
                     + also(lambda o: f"{fmt(percentile(o.latency, 99), 2)} ms"))
        tt = a.t_tokens if a.tokens_seen >= a.n else math.inf
        lines.append(f"N = 100 router: every token within 10 s of the last spawn "
                     f"({a.tokens_seen}/{a.n} tokens, all after {_secs(tt)} s): "
                     f"{cli.verdict(tt <= 10.0)}"
                     + also(lambda o: f"{_secs(o.t_tokens)} s"))
        pss, rss = maximum(a.pss), maximum(a.rss)
        lines.append(f"N = 100 router: PSS per agent <= 20 MB (max {fmt(pss, 1)}, p50 "
                     f"{fmt(median(a.pss), 1)}): {cli.verdict(pss <= 20)}"
                     + also(lambda o: f"max {fmt(maximum(o.pss), 1)} MB"))
        lines.append(f"N = 100 router: RSS per agent <= 45 MB (max {fmt(rss, 1)}, p50 "
                     f"{fmt(median(a.rss), 1)}): {cli.verdict(rss <= 45)}"
                     + also(lambda o: f"max {fmt(maximum(o.rss), 1)} MB"))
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
                     f"{cli.verdict(late == 0 and late_routers == 0)}{bare_note}")
    return lines


def print_tables(results: list[Outcome], args: argparse.Namespace) -> None:
    rt = f"; ZENOH_RUNTIME={args.zenoh_runtime}" if args.zenoh_runtime else ""
    if args.agents_runtime:
        rt += f"; the agents' ZENOH_RUNTIME={args.agents_runtime}"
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
    cli.print_aims(targets(results))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=cli.ints(2), default=[10, 50, 100],
                    help="fleet sizes N (default 10,50,100; 150,200 work too)")
    ap.add_argument("--topologies", type=cli.choices(TOPOLOGIES, "topologies"),
                    default=list(TOPOLOGIES), help="peer,router (default both)")
    ap.add_argument("--fleets", type=cli.choices(FLEETS, "fleets"), default=list(FLEETS),
                    help="agents,bare (default both)")
    ap.add_argument("--scenario", choices=["chain", "potential"], default="chain",
                    help="generated scenario kind (default chain)")
    cli.add_rate(ap)
    ap.add_argument("--agent-args", default="",
                    help="extra agent flags, e.g. '--control event' or '--free-run'")
    cli.add_window(ap, 15.0, settle=2.0)
    ap.add_argument("--steady-max", type=cli.nonneg, default=10.0,
                    help="after --settle, wait up to this many seconds more until the "
                         "chain's tail has caught up with its root (default 10; 0: no wait)")
    cli.add_start_timeout(ap)
    cli.add_stop_timeout(ap, at_least=EXIT_GRACE_S)
    cli.add_lease(ap)
    ap.add_argument("--zenoh-runtime", default="", metavar="RON",
                    help="ZENOH_RUNTIME for every process of both fleets (the agents "
                    "otherwise set their own, transport.config.SMALL_RUNTIME; '()' is Zenoh's "
                    "default), e.g. "
                    "'(app: (worker_threads: 1), tx: (max_blocking_threads: 1))'")
    ap.add_argument("--agents-runtime", default="", metavar="RON",
                    help="ZENOH_RUNTIME for the agents only (the bare fleet and the routers "
                    "keep theirs), e.g. an older transport.config.SMALL_RUNTIME to compare")
    cli.add_spawn(ap, FORK_THRESHOLD)
    cli.add_keep_logs(ap)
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
    if args.agents_runtime:
        err = check_runtime(args.agents_runtime)
        if err is not None:
            ap.error(f"--agents-runtime {args.agents_runtime!r} does not work: {err}")
    if args.zenoh_runtime:
        err = check_runtime(args.zenoh_runtime)
        if err is not None:
            ap.error(f"--zenoh-runtime {args.zenoh_runtime!r} does not work: {err}")
    if args.scenario == "potential" and "bare" in args.fleets:
        print("note: bare robots of a potential field subscribe to the same neighbours but "
              "send no provenance", file=sys.stderr)
    results: list[Outcome] = []
    with cli.study(args.keep_logs, "scale-") as logs:
        for n in args.sizes:
            if args.together:
                cli.progress(f"bare and agents together, router N={n} ...")
                for o in run_together(n, args, logs):
                    cli.progress(progress_line(o))
                    results.append(o)
                continue
            results += cli.run_each(
                [(f"{fleet} {topology} N={n} ...",
                  partial(run_config, n, topology, fleet, args, logs))
                 for topology in args.topologies
                 for fleet in sorted(args.fleets, key=lambda f: f != "bare")], progress_line)
        print_tables(results, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
