"""What a secure fleet costs: a router enforcing the scenario's access rules with every client
on mutual TLS, against the same router and clients over plain TCP, measured side by side in
one run.

Run from the repository root::

    .venv/bin/python bench/secure.py                     # N = 3 and 50, event and periodic
    .venv/bin/python bench/secure.py --sizes 3 --window 4
    .venv/bin/python bench/secure.py --fleets plain,tls,secure --keep-logs /tmp/sec

For each N (``--sizes``, default 3,50), each control mode (``--modes``, default event,periodic)
and each fleet (``--fleets``; plain first, back to back):

- **plain**: ``clusterspace router --listen tcp/127.0.0.1:PORT`` and ``chain:N`` agents as its
  clients over ``tcp/`` (the session flags :func:`agents.fleet.control.plan_fleet` gives a
  ``--router`` fleet);
- **secure**: the same router command over ``tls/127.0.0.1:PORT`` with the configuration
  ``clusterspace run --secure`` gives it (:func:`transport.security.router_config` with
  :func:`agents.fleet.certs.scenario_access`: mutual TLS, the scenario's access rules, default deny)
  and the agents as its clients over ``tls/``, each showing its own ``robot<ID>`` certificate
  (keys issued once per N with :func:`agents.fleet.certs.issue_fleet`, not timed);
- **tls** (not run by default): mutual TLS as in ``secure`` but no access control, which
  splits the cost between encryption and the rules.

Every agent runs ``agent --scenario chain:N --id K --control MODE --rate R`` (periodic mode is
the agents' default, phase-locked). An observer in this process (:class:`bench.harness.Observer`,
a bare Zenoh session) subscribes to every state and watches the liveliness tokens; in the
secure fleets it shows the ``observer`` certificate (read-only). The trajectory is published
once a second from a second session in this process showing the ``supervisor`` certificate
(the observer may not put), so the leader moves; no supervisor process runs.

Measured, per configuration:

- start-up: seconds from the spawn of the last agent until the observer has seen all N
  liveliness tokens, and until it has seen a state of every robot;
- over a ``--window`` s window after ``--settle`` s: per-hop latency from the states'
  provenance (a follower's ``State.t`` - the send time of the leader state it used, matched
  by ``src.leader`` and ``src.leader_seq``; every follower pooled), the observer's receive
  latency, CPU per agent (% of one core, and ms per published state) and of the router and
  the observer from ``/proc/<pid>/stat``, the machine's busy share from ``/proc/stat``, and
  the share of states delivered to the observer (distinct sequence numbers against each
  robot's span in the window). Window analysis is :func:`bench.harness.analyse`.

Each figure is a median (or percentile) from one run of each configuration; the VMs are
shared, so small ratios (within about 10 %) are noise. CPU times come in clock ticks (10 ms):
an agent at 2 % of a core uses 20 ticks in a 10 s window, so one tick is 5 % of its figure.
Progress goes to stderr, one Markdown table per N to stdout with secure/plain (and tls/plain)
ratios. Every process is stopped on every exit path.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import zenoh

from agents.fleet.certs import issue_fleet, scenario_access
from agents.fleet.plan import plan_fleet
from agents.scenario.catalog import resolve_scenario
from bench import cli
from bench._common import (
    ProcGroup,
    agent_cli,
    fmt,
    maximum,
    median,
    percentile,
    table,
    wait_port,
)
from bench.harness import Announcer, CpuWindow, Observer, Outcome, analyse, wait_startup
from transport.config import SessionSettings, build_config, free_port
from transport.keys import FleetKeys
from transport.security import router_config, tls_files, write_router_config

FLEETS = ("plain", "tls", "secure")
MODES = ("event", "periodic")


@dataclass
class Run:
    """One configuration: a fleet kind, a control mode, N; the window analysis in ``o``."""

    fleet: str
    mode: str
    o: Outcome
    window_s: float = math.nan
    agent_pct: list[float] = field(default_factory=list)  # % of one core, per agent
    router_pct: float = math.nan
    observer_pct: float = math.nan
    elapsed: float = 0.0

    @property
    def n(self) -> int:
        return self.o.n


# ------------------------------------------------------------------------------ one run
def _router_files(fleet: str, sc: Any, keys_dir: Path | None, endpoint: str,
                  logs: Path) -> Path | None:
    """The router's configuration file of ``fleet`` (None for plain)."""
    if fleet == "plain":
        return None
    assert keys_dir is not None
    acl = scenario_access(sc) if fleet == "secure" else {"enabled": False}
    conf = router_config(acl, tls_files(keys_dir, "router"), [endpoint])
    return write_router_config(logs / f"router-{fleet}{sc.n}.json5", conf)


def run_config(n: int, fleet: str, mode: str, keys_dir: Path | None,
               args: argparse.Namespace, logs: Path) -> Run:
    """Start a router and N agents of ``fleet`` in ``mode``, measure, stop everything."""
    t_begin = time.monotonic()
    ref = f"chain:{n}"
    sc = resolve_scenario(ref)
    keys = FleetKeys(sc.fleet)
    run = Run(fleet, mode, Outcome(n, "router", fleet))
    out = run.o
    port = free_port()
    proto = "tcp" if fleet == "plain" else "tls"
    endpoint = f"{proto}/127.0.0.1:{port}"
    secure = keys_dir if fleet != "plain" else None
    # the flags `clusterspace run --router` / `--secure` give its router and its members
    plan = plan_fleet(n, SessionSettings(mode="router" if secure else "peer", listen=(endpoint,),
                                         lease_ms=args.lease_ms, secure=secure), "router")
    assert plan.router is not None
    router_settings = replace(plan.router, config_file=_router_files(
        fleet, sc, keys_dir, endpoint, logs))
    member = plan.member
    watch = replace(member, identity="observer") if secure else member
    announce_as = replace(member, identity="supervisor") if secure else member
    observer: Observer | None = None
    pub_session: Any = None
    window: list[tuple[float, bytes]] = []
    w0 = w1 = 0.0
    with ProcGroup(logs / f"{fleet}-{mode}{n}") as group:
        try:
            router = group.spawn("router", [*agent_cli(), "router", *router_settings.to_argv()])
            if not wait_port(port, 20.0):
                out.notes.append("router never listened")
                return run
            observer = Observer(watch, keys)
            pub_session = zenoh.open(build_config(announce_as))
            traj_pub = pub_session.declare_publisher(keys.trajectory)
            agents: dict[int, Any] = {}
            for rid in sc.ids:
                agents[rid] = group.spawn(f"agent{rid}", [
                    *agent_cli(), "agent", "--scenario", ref, "--id", str(rid), "--control",
                    mode, "--rate", str(args.rate), *member.to_argv()])
            t_last = max(p.started for p in agents.values())
            seen = wait_startup(run.o, observer, group, t_last, args.start_timeout + 0.3 * n)
            window_s = args.window
            if math.isnan(out.t_tokens) or math.isnan(out.t_states):
                window_s = min(args.window, 4.0)
                out.notes.append(f"start-up incomplete after {time.time() - t_last:.0f} s: "
                                 f"{out.tokens_seen}/{n} tokens, states of {len(seen)}/{n}; "
                                 f"measured over {window_s:g} s only")
            announcer = Announcer(traj_pub, sc.trajectory.to_spec())
            announcer.start()
            try:
                time.sleep(args.settle)
                pids = {p.name: p.pid for p in group.procs}
                pids["observer"] = os.getpid()
                cpu = CpuWindow(pids)
                cpu.begin()
                w0 = time.time()
                first = len(observer.samples)
                time.sleep(window_s)
                w1 = time.time()
                cpu.end()
                window = list(observer.samples[first:])
            finally:
                announcer.stop()
            share = cpu.share
            run.window_s = w1 - w0
            for rid, p in agents.items():
                s = share(p.name)
                if not math.isnan(s):
                    run.agent_pct.append(s * 100.0)
                    out.cpu_s[rid] = s * (w1 - w0)
            run.router_pct = share(router.name) * 100.0
            run.observer_pct = share("observer") * 100.0
            cores = os.cpu_count() or 1
            out.cpu_fleet = sum(run.agent_pct) / 100.0 / cores
            out.machine_busy = cpu.machine_busy
        finally:
            if pub_session is not None:
                with contextlib.suppress(Exception):
                    pub_session.close()
            if observer is not None:
                observer.close()
            group.stop_all(timeout=args.stop_timeout)
            out.stragglers = list(group.stragglers)
            out.bad_exits = group.bad_exits()
    if w1 > w0:
        analyse(out, sc.ids, window, w0, w1)
    run.elapsed = time.monotonic() - t_begin
    return run


# --------------------------------------------------------------------------------- printing
def progress_line(r: Run) -> str:
    o = r.o
    s = (f"  {r.fleet:6s} {r.mode:8s} N={o.n:3d}: tokens {fmt(o.t_tokens)} s, states "
         f"{fmt(o.t_states)} s; hop p50 {fmt(percentile(o.hop_age, 50))} ms p99 "
         f"{fmt(percentile(o.hop_age, 99))} ms; agent CPU p50 {fmt(median(r.agent_pct), 1)}%, "
         f"router {fmt(r.router_pct, 1)}%; delivered {o.delivered}/{o.expected}; machine "
         f"{fmt(o.machine_busy * 100, 0)}%; {r.elapsed:.0f} s")
    return "\n    ".join([s, *cli.problems(o.notes, o.stragglers, o.bad_exits, o.silent_ids)])


#: rows of a table: label, value of a run, digits, show the ratio to plain
ROWS: list[tuple[str, Callable[[Run], float], int, bool]] = [
    ("hop latency p50, ms", lambda r: percentile(r.o.hop_age, 50), 2, True),
    ("hop latency p99, ms", lambda r: percentile(r.o.hop_age, 99), 2, True),
    ("observer latency p50, ms", lambda r: percentile(r.o.latency, 50), 2, True),
    ("observer latency p99, ms", lambda r: percentile(r.o.latency, 99), 2, True),
    ("CPU per agent p50, % of a core", lambda r: median(r.agent_pct), 2, True),
    ("CPU per agent max, % of a core", lambda r: maximum(r.agent_pct), 2, True),
    ("CPU per published state p50, ms", lambda r: median(r.o.ms_per_step), 3, True),
    ("CPU all agents, % of all cores", lambda r: r.o.cpu_fleet * 100, 1, True),
    ("CPU router, % of a core", lambda r: r.router_pct, 1, True),
    ("CPU observer, % of a core", lambda r: r.observer_pct, 1, False),
    ("machine busy, %", lambda r: r.o.machine_busy * 100, 0, False),
    ("all tokens after last spawn, s", lambda r: r.o.t_tokens, 2, True),
    ("all states after last spawn, s", lambda r: r.o.t_states, 2, True),
    ("delivered, %", lambda r: r.o.share * 100, 2, False),
    ("rate p50, Hz", lambda r: median(r.o.rates), 2, False),
]

COUNTS: list[tuple[str, Callable[[Run], str]]] = [
    ("states delivered / published", lambda r: f"{r.o.delivered}/{r.o.expected}"),
    ("hop samples", lambda r: str(len(r.o.hop_age))),
    ("robots silent in the window", lambda r: f"{r.o.silent}/{r.n}"),
    ("tokens seen", lambda r: f"{r.o.tokens_seen}/{r.n}"),
    ("SIGKILLed / non-zero exit", lambda r: f"{len(r.o.stragglers)}/{len(r.o.bad_exits)}"),
]


def side_by_side(runs: dict[tuple[str, str], Run], modes: list[str], fleets: list[str]) -> str:
    """One table for one N: a row per measure; per mode a column per fleet and the ratios
    of every other fleet to plain."""
    others = [f for f in fleets if f != "plain"] if "plain" in fleets else []
    header = ["measure"]
    for m in modes:
        header += [f"{m} {f}" for f in fleets] + [f"{m} {f}/plain" for f in others]
    rows: list[list[str]] = []
    for label, get, digits, show_ratio in ROWS:
        row = [label]
        for m in modes:
            vals = {f: get(runs[(m, f)]) if (m, f) in runs else math.nan for f in fleets}
            row += [fmt(vals[f], digits) for f in fleets]
            for f in others:
                a, b = vals[f], vals["plain"]
                ok = show_ratio and math.isfinite(a) and math.isfinite(b) and b > 0
                row.append(fmt(a / b, 2) if ok else "")
        if any(c not in ("-", "") for c in row[1:]):
            rows.append(row)
    for label, text in COUNTS:
        row = [label]
        for m in modes:
            row += [text(runs[(m, f)]) if (m, f) in runs else "-" for f in fleets]
            row += [""] * len(others)
        rows.append(row)
    return table(header, rows)


def print_tables(results: list[Run], args: argparse.Namespace) -> None:
    print(f"\nchain:N, {args.rate:g} Hz, one router, agents its clients; lease "
          f"{args.lease_ms} ms; window {args.window:g} s after {args.settle:g} s; "
          f"{os.cpu_count()} cores")
    for n in args.sizes:
        runs = {(r.mode, r.fleet): r for r in results if r.n == n}
        if not runs:
            continue
        print(f"\nN = {n}:\n")
        print(side_by_side(runs, args.modes, args.fleets))
    kinds = {"plain": "plain = tcp/ without access control",
             "tls": "tls = mutual TLS without access rules",
             "secure": "secure = tls/ with mutual TLS and the scenario's access rules "
                       "(default deny)"}
    print("\n" + "; ".join(kinds[f] for f in args.fleets) + ". "
          "hop latency = follower State.t - send time of the leader state it used "
          "(src.leader_seq), every follower pooled; observer latency = receive time - "
          "State.t; CPU per published state = an agent's CPU time in the window / the states "
          "it published in it. One run each.")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=cli.ints(2), default=[3, 50],
                    help="fleet sizes N, chain:N (default 3,50)")
    ap.add_argument("--fleets", type=cli.choices(FLEETS, "fleets"), default=["plain", "secure"],
                    help="plain,tls,secure (default plain,secure); tls = mutual TLS without "
                    "access rules")
    ap.add_argument("--modes", type=cli.choices(MODES, "modes"), default=list(MODES),
                    help="agents' control modes (default event,periodic)")
    cli.add_rate(ap)
    cli.add_window(ap, 10.0, settle=3.0)
    cli.add_start_timeout(ap)
    cli.add_stop_timeout(ap)
    cli.add_lease(ap)
    cli.add_keep_logs(ap, "process logs, keys and router configurations")
    args = ap.parse_args()
    args.fleets = [f for f in FLEETS if f in args.fleets]  # plain first, then tls, secure
    results: list[Run] = []
    with cli.study(args.keep_logs, "secure-") as logs:
        for n in args.sizes:
            keys_dir = None
            if any(f != "plain" for f in args.fleets):
                keys_dir = logs / f"keys{n}"
                issue_fleet(resolve_scenario(f"chain:{n}"), keys_dir, force=True)
            results += cli.run_each(
                [(f"{fleet} {mode} N={n} ...",
                  partial(run_config, n, fleet, mode, keys_dir, args, logs))
                 for mode in args.modes for fleet in args.fleets], progress_line)
        print_tables(results, args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
