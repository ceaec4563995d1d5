"""The paper's experiments, reproduced as distributed runs and measured: writes docs/results.md.

One command runs every shipped paper experiment (``agents/scenario/shipped/paper_*.toml`` and
``virtual_structure.toml``, the ``*_faithful`` variants included) as real fleets
(``clusterspace run``: one OS process per robot over Zenoh on loopback), each over several
seeds of its perturbed start (:class:`Plan`: 3 seeds; lead-follower runs 60 s, so that their
motion lags come from two 20 s periods of settled motion), and writes a table per measure,
every cell ``median [min, max]`` over the seeds, from each run's ``report.json``, recording,
stats events and ``/proc``:

- the paper figure each experiment reproduces (its scenario's description);
- Jacobian density and state subscriptions (by construction, from the Jacobian's sparsity),
  messages and payload bytes per second, CPU per control step;
- information age per hop p50/p99 in periodic and (for some) event mode, formation error;
- motion lag behind the leader and behind the root with the report's 95% intervals, with the
  shipped feed-forward and (for some) the other one (``[follower] feedforward`` in a copy);
- paper_chain_faithful's per-hop lags from 15 s runs against its 60 s runs (issue 25: within
  3 %, intervals overlapping);
- robot 2 killed: detection time, whether the survivors go on, their error afterwards;
- the two potential-field laws (``gradient = "robot" | "cluster"``) on Fig. 11's tree, in the
  reference simulator.

The page names the commit, the machine and the date (bench/paper_write.py). It also copies
each experiment's path and lag plots to ``docs/results/``. Run it alone on the machine
(about 37 minutes; ``--quick``: short runs, one seed, a smoke test):

    /work/shared/tools/one-at-a-time .venv/bin/python bench/paper.py [--quick] [--only NAMES]
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.fleet.control import kill_process
from agents.runs.rundir import read_pids
from agents.runs.runrecord import load_run
from agents.scenario.catalog import SCENARIO_DIR, load_scenario
from agents.scenario.errors import ScenarioError
from agents.scenario.spec import Scenario
from bench._common import cpu_seconds, exit_on_signals
from bench.paper_measure import KILLED, Run, drill, formation, hops, lags, laws, traffic
from bench.paper_write import page, provenance
from cluster.leadfollower import LeadFollower

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "results.md"
FIGURES = REPO / "docs" / "results"
#: The follower feed-forward options the motion-lag table compares.
FEEDFORWARD = ("leader_velocity", "none")


# ------------------------------------------------------------------------------ scenarios
def experiments() -> list[str]:
    """The paper's experiments that ship (the faithful variants when they exist)."""
    names = sorted(p.stem for p in SCENARIO_DIR.glob("paper_*.toml"))
    if (SCENARIO_DIR / "virtual_structure.toml").exists():
        names.append("virtual_structure")
    return names


def _set_key(text: str, table_name: str, key: str, value: str) -> str:
    """``text`` with ``key = value`` in ``[table_name]`` (replaced, added, or a new table)."""
    head = re.search(rf"^\[{re.escape(table_name)}\]\s*$", text, re.M)
    if head is None:
        return f"{text.rstrip()}\n\n[{table_name}]\n{key} = {value}\n"
    start = head.end()
    nxt = re.search(r"^\[", text[start:], re.M)
    end = start + nxt.start() if nxt else len(text)
    body = text[start:end]
    line = re.compile(rf"^{re.escape(key)}\s*=.*$", re.M)
    body = line.sub(f"{key} = {value}", body) if line.search(body) else f"\n{key} = {value}{body}"
    return text[:start] + body + text[end:]


@dataclass
class Variant:
    """A scenario file to run: the shipped one, or an edited copy."""

    path: Path
    sc: Scenario


def variant(name: str, tmp: Path, edits: Sequence[tuple[str, str, str]],
            tag: str) -> Variant | None:
    """The scenario ``name`` with ``edits`` (table, key, TOML value); None when the loader
    refuses the edit (an option this branch does not know)."""
    src = SCENARIO_DIR / f"{name}.toml"
    text = src.read_text()
    for tab, key, val in edits:
        text = _set_key(text, tab, key, val)
    path = tmp / f"{name}-{tag}.toml" if edits else src
    if edits:
        path.write_text(text)
    try:
        return Variant(path, load_scenario(path))
    except ScenarioError as exc:
        if edits:
            print(f"  [{name}] {tag}: not supported here ({exc})", flush=True)
            return None
        raise


# ----------------------------------------------------------------------------------- runs
def _t0(run_dir: Path) -> float | None:
    log = run_dir / "logs" / "supervisor.log"
    try:
        text = log.read_text(errors="replace")
    except OSError:
        return None
    m = re.search(r"trajectory_start (\{.*\})", text)
    return float(json.loads(m.group(1))["t0"]) if m else None


#: How long past its duration a run may take (start-up, report) before the bench gives up.
RUN_SLACK = 120.0


def run(v: Variant, runs_dir: Path, *, duration: float, control: str = "periodic",
        delay_ms: int = 0, kill_at: float | None = None) -> Run:
    """``clusterspace run`` of a variant; samples every process's CPU; kills robot 2
    ``kill_at`` s after the trajectory start if asked."""
    argv = [sys.executable, "-m", "agents.cli", "run", str(v.path), "--duration", str(duration),
            "--control", control, "--runs-dir", str(runs_dir), "--quiet"]
    if delay_ms:
        argv += ["--link-delay", f"{delay_ms}ms"]
    started = time.monotonic()
    log = runs_dir / "run-stdout.log"
    with log.open("w") as out:
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, cwd=REPO)
        run_dir: Path | None = None
        cpu: dict[str, list[tuple[float, float]]] = {}
        pids: dict[str, int] = {}
        kill_t: float | None = None
        t0: float | None = None
        try:
            while proc.poll() is None:
                if run_dir is None:
                    m = re.search(r"\[run\] run folder: (\S+)", log.read_text(errors="replace"))
                    if m:
                        run_dir = Path(m.group(1))
                        run_dir = run_dir if run_dir.is_absolute() else REPO / run_dir
                if time.monotonic() - started > duration + RUN_SLACK:
                    raise RuntimeError(f"{v.path.stem}: clusterspace run still runs "
                                       f"{RUN_SLACK:g} s after its duration; see {log}")
                if run_dir is not None and t0 is None:  # until every process is started
                    try:
                        pids = {n: e.pid for n, e in read_pids(run_dir).procs.items()}
                    except Exception:
                        pids = {}
                if run_dir is not None and t0 is None:
                    t0 = _t0(run_dir)
                now = time.time()
                for name, pid in pids.items():
                    c = cpu_seconds(pid)
                    if c is not None:
                        cpu.setdefault(name, []).append((now, c))
                if (kill_at is not None and kill_t is None and t0 is not None and run_dir
                        and now >= t0 + kill_at):
                    kill_t = kill_process(run_dir, str(KILLED), "KILL").t
                time.sleep(0.25)
        finally:
            if proc.poll() is None:
                proc.terminate()
                proc.wait(30)
    if run_dir is None or not (run_dir / "report.json").exists():
        raise RuntimeError(f"{v.path.name}: no report (see {log}):\n{log.read_text()[-2000:]}")
    report = json.loads((run_dir / "report.json").read_text())
    data = load_run(run_dir, v.sc)
    return Run(run_dir, report, data, cpu, kill_t, time.monotonic() - started)


# ----------------------------------------------------------------------------------- plan
@dataclass(frozen=True)
class Plan:
    """What one generation runs: durations (s of motion), seeds, and which experiments get
    the event-mode runs, the other feed-forward and the kill drills (the machine-time budget
    does not fit every combination at 3 seeds and 60 s)."""

    seeds: tuple[int, ...] = (0, 1, 2)
    lag_s: float = 60.0  # lead-follower runs: two 20 s periods after the 20 s transient
    base_s: float = 25.0  # the other experiments (no motion lag measured)
    event_s: float = 15.0
    short_s: float = 15.0  # paper_chain_faithful's short runs, against its 60 s ones
    kill_s: float = 8.0
    kill_at: float = 3.0
    event: tuple[str, ...] = ("paper_chain", "paper_star", "paper_potential_triangle")
    other_ff: tuple[str, ...] = ("paper_chain", "paper_chain_faithful")
    kills: tuple[str, ...] = ("paper_centralized_line", "paper_chain", "paper_potential_triangle")
    compare: str = "paper_chain_faithful"


QUICK = Plan(seeds=(0,), lag_s=20.0, base_s=12.0, event_s=8.0, short_s=8.0,
             event=("paper_chain",), other_ff=("paper_chain",), kills=("paper_chain",))


def seeded(name: str, tmp: Path, seed: int,
           edits: Sequence[tuple[str, str, str]] = (), tag: str = "") -> Variant | None:
    """``name`` with ``robots.seed = seed`` (the seed of its perturbed start; the CLI has no
    flag for it) and ``edits``: the shipped file itself for seed 0 without edits (0 is the
    loader's default seed)."""
    if seed:
        edits = [*edits, ("robots", "seed", str(seed))]
    return variant(name, tmp, edits, f"{tag}seed{seed}")


def figure(name: str) -> str:
    """The paper figure (or section) a shipped scenario's description says it reproduces."""
    desc = load_scenario(SCENARIO_DIR / f"{name}.toml").description or ""
    m = re.match(r"(Fig\. \d+|Section [IVX]+)", desc)
    return m.group(1) if m else "-"


# ----------------------------------------------------------------------------------- main
def experiment(name: str, plan: Plan, tmp: Path, runs_dir: Path) -> dict[str, Any]:
    """Every run of one experiment, measured."""
    base = seeded(name, tmp, 0)
    assert base is not None
    sc = base.sc
    lf = isinstance(sc.definition, LeadFollower)
    dur = plan.lag_s if lf else plan.base_s
    row: dict[str, Any] = {"n": sc.n, "figure": figure(name), "lf": lf, "dur": dur,
                           "definition": type(sc.definition).__name__,
                           "ff": sc.knowledge.feedforward if lf else None, "seeds": [], "event": [],
                           "other_ff": {}, "short": [], "kills": []}
    for seed in plan.seeds:
        v = seeded(name, tmp, seed)
        assert v is not None
        r = run(v, runs_dir, duration=dur)
        row["seeds"].append({"traffic": traffic(v.sc, r), "hops": hops(r.report),
                             "formation": formation(r.report), "lags": lags(r.report)})
        if seed == plan.seeds[0]:
            for png in ("paths.png", "lag.png"):
                if (r.run_dir / png).exists():
                    shutil.copy(r.run_dir / png, FIGURES / f"{name}-{png}")
        if name in plan.event and sc.definition.is_distributed():
            row["event"].append(hops(run(v, runs_dir, duration=plan.event_s,
                                         control="event").report))
        if name == plan.compare:
            row["short"].append(lags(run(v, runs_dir, duration=plan.short_s).report))
        if lf and name in plan.other_ff:
            ff = next(f for f in FEEDFORWARD if f != sc.knowledge.feedforward)
            vf = seeded(name, tmp, seed, [("follower", "feedforward", f'"{ff}"')], ff)
            if vf is not None:
                row["other_ff"].setdefault(ff, []).append(
                    lags(run(vf, runs_dir, duration=dur).report))
        if name in plan.kills:
            rk = run(v, runs_dir, duration=plan.kill_s, kill_at=plan.kill_at + 0.37 * seed)
            row["kills"].append(drill(v.sc, rk))
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs, one seed (a smoke test)")
    ap.add_argument("--only", default="", help="comma-separated experiments (default all)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    exit_on_signals()
    plan = QUICK if args.quick else Plan()
    names = [n for n in experiments() if not args.only or n in args.only.split(",")]
    started = time.monotonic()
    prov = provenance(REPO, (OUT, FIGURES))
    rows: dict[str, dict[str, Any]] = {}
    failed: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="paper-bench-") as tmpname:
        tmp = Path(tmpname)
        runs_dir = tmp / "runs"
        runs_dir.mkdir()
        FIGURES.mkdir(parents=True, exist_ok=True)
        for name in names:
            print(f"== {name}", flush=True)
            try:
                rows[name] = experiment(name, plan, tmp, runs_dir)
            except RuntimeError as exc:  # a run that failed: say so on the page, go on
                failed[name] = str(exc).splitlines()[0]
                print(f"   FAILED: {exc}", flush=True)
            print(f"   done after {time.monotonic() - started:.0f} s", flush=True)
    law_rows = laws(plan.seeds)
    elapsed = time.monotonic() - started
    args.out.write_text(page(args.quick, plan, rows, law_rows, prov, elapsed, FIGURES, failed))
    print(f"wrote {args.out} after {elapsed:.0f} s", flush=True)


if __name__ == "__main__":
    main()
