"""The paper's experiments, reproduced as distributed runs and measured: writes docs/results.md.

One command runs every shipped paper experiment (``agents/scenario/shipped/paper_*.toml`` and
``virtual_structure.toml``, the ``*_faithful`` variants included when they exist) as real
fleets (``clusterspace run``: one OS process per robot over Zenoh on loopback), and writes a
table per measure with the numbers each run's ``report.json``, recording, stats events and
``/proc`` gave:

- Jacobian density, and state subscriptions per robot and at the busiest process (from the
  Jacobian's sparsity: exactly the keys the agents subscribe to);
- messages and payload bytes per second, in total and at the busiest process (stats events,
  payload sizes from re-encoding the recorded states);
- CPU per control step per robot and at the centralized controller (``/proc``);
- information age per hop p50/p99 in periodic and in event mode;
- motion lag behind the leader and behind the root at link delay 0, 50 and 200 ms, with and
  without feed-forward (``[follower] feedforward = "none"`` in a copy of the scenario, when
  the scenario loader knows the option; otherwise the column says so);
- formation error RMS and max;
- robot 2 killed, over several seeds: detection time, whether the survivors go on, their error
  afterwards;
- the two potential-field laws (``gradient = "robot" | "cluster"``) on Fig. 11's tree, in the
  reference simulator: settling times and the slowest decay rate.

It also copies each experiment's path plot (formation snapshots, as the paper draws them) and
lag plot to ``docs/results/``. Run it alone on the machine:

    /work/shared/tools/one-at-a-time .venv/bin/python bench/paper.py [--quick] [--seeds 5]
"""

from __future__ import annotations

import argparse
import json
import math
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
from bench._common import cpu_seconds, exit_on_signals, fmt, machine_info, table
from bench.paper_measure import KILLED, Run, drill, formation, hops, lags, laws, spread, traffic
from cluster.leadfollower import LeadFollower

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "docs" / "results.md"
FIGURES = REPO / "docs" / "results"
DELAYS_MS = (0, 50, 200)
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
                    raise RuntimeError(f"{v.name}: clusterspace run still runs "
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


# ----------------------------------------------------------------------------------- main
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs, one seed")
    ap.add_argument("--seeds", type=int, default=5, help="kill drills per experiment")
    ap.add_argument("--duration", type=float, default=15.0, help="seconds of motion per run")
    ap.add_argument("--only", default="", help="comma-separated experiments (default all)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    exit_on_signals()
    seeds = 1 if args.quick else args.seeds
    dur = 12.0 if args.quick else args.duration
    kill_dur, kill_at = (8.0, 3.0)
    names = [n for n in experiments() if not args.only or n in args.only.split(",")]
    started = time.monotonic()
    info = machine_info()
    rows: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="paper-bench-") as tmpname:
        tmp = Path(tmpname)
        runs_dir = tmp / "runs"
        runs_dir.mkdir()
        FIGURES.mkdir(parents=True, exist_ok=True)
        for name in names:
            print(f"== {name}", flush=True)
            base = variant(name, tmp, [], "base")
            assert base is not None
            sc = base.sc
            lf = isinstance(sc.definition, LeadFollower)
            row: dict[str, Any] = {"n": sc.n, "definition": type(sc.definition).__name__}
            r0 = run(base, runs_dir, duration=dur)
            row["traffic"] = traffic(sc, r0)
            row["hops_periodic"] = hops(r0.report)
            row["formation"] = formation(r0.report)
            row["lag"] = {("default", 0): lags(r0.report)}
            for png in ("paths.png", "lag.png"):
                if (r0.run_dir / png).exists():
                    shutil.copy(r0.run_dir / png, FIGURES / f"{name}-{png}")
            distributed = sc.definition.is_distributed()
            if distributed:
                r_ev = run(base, runs_dir, duration=dur, control="event")
                row["hops_event"] = hops(r_ev.report)
            if lf:
                for ff in FEEDFORWARD:
                    v = variant(name, tmp, [("follower", "feedforward", f'"{ff}"')], ff)
                    for delay in DELAYS_MS:
                        if v is None and ff == "leader_velocity":
                            # a loader without the option: every follower feeds its leader's
                            # velocity forward, as the first run did
                            v, row["lag"][(ff, 0)] = base, row["lag"][("default", 0)]
                        if (ff, delay) in row["lag"]:
                            continue
                        if v is None:
                            row["lag"][(ff, delay)] = "n/a (not supported)"
                            continue
                        rr = run(v, runs_dir, duration=dur, delay_ms=delay)
                        row["lag"][(ff, delay)] = lags(rr.report)
            kills = []
            # a faithful variant has its experiment's tree and repair: its drills are those
            for seed in range(0 if name.endswith("_faithful") else seeds):
                v = variant(name, tmp, [("robots", "seed", str(100 + seed))], f"seed{seed}")
                if v is None:
                    continue
                rk = run(v, runs_dir, duration=kill_dur, kill_at=kill_at + 0.37 * seed)
                kills.append(drill(v.sc, rk))
            row["kills"] = kills
            rows[name] = row
            print(f"   done after {time.monotonic() - started:.0f} s", flush=True)
    law_rows = laws()
    elapsed = time.monotonic() - started
    write(args, rows, law_rows, info, elapsed, dur, kill_dur, kill_at, seeds)


def write(args: argparse.Namespace, rows: dict[str, dict[str, Any]], law_rows: list[list[str]],
          info: dict[str, str], elapsed: float, dur: float, kill_dur: float, kill_at: float,
          seeds: int) -> None:
    cmd = "bench/paper.py" + (" --quick" if args.quick else "") + (
        f" --seeds {args.seeds}" if not args.quick and args.seeds != 5 else "")
    lines = [
        "# The paper's experiments, measured",
        "",
        f"Written by `{cmd}` on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
        f"run alone on the machine through `one-at-a-time`: {info['nproc']} x {info['cpu']}, "
        f"Python {info['python']}, {info['zenoh']}. Every number comes from real distributed "
        "runs (`clusterspace run`: one process per robot, Zenoh on loopback), "
        f"{dur:.0f} s of motion each on the paper's sine, {elapsed / 60:.1f} min in all. "
        f"Each experiment ran once per configuration ({seeds} seeded kill drill(s) each)"
        + (": a `--quick` run, short and with one seed, so read the numbers as a smoke test, "
           "not as the project's results" if args.quick else "") + ".",
        "",
        "This is the project's answer to the paper's sections VII-VIII; `python bench/paper.py` "
        "regenerates it (about 20 minutes; `--quick` about 5).",
        "",
        "## Cost of the control: sparsity, subscriptions, traffic, CPU",
        "",
        "Subscriptions count the robot-state keys a process subscribes to (every process also "
        "subscribes to trajectory, shape, clock and liveliness); they follow from the Jacobian's "
        "sparsity, which is how the agents choose them. Messages and bytes are per second over "
        "the settled part of the run, from the processes' stats events (sent + received at the "
        "busiest process); bytes are msgpack payloads (Zenoh's framing not counted). CPU per "
        "step is the process's user + system CPU (`/proc`) divided by its control steps: "
        "robots as median [min, max], the controller per step of the whole fleet.",
        "",
    ]
    hdr = ["experiment", "n", "J density", "subs/robot", "subs busiest", "msgs/s total",
           "kB/s total", "busiest", "msgs/s busiest", "kB/s busiest", "CPU/step robot (ms)",
           "CPU/step controller (ms)"]
    body = []
    for name, r in rows.items():
        t = r["traffic"]
        lo, hi = t["subs_robot"]
        body.append([name, str(r["n"]), fmt(t["density"], 3),
                     ("0 (commands only)" if t["central"]
                      else (str(lo) if lo == hi else f"{lo}-{hi}")),
                     f"{t['subs_busiest']}" + (" (controller)" if t["central"] else ""),
                     fmt(t["msgs_total"], 0), fmt(t["bytes_total"] / 1000, 1), str(t["busiest"]),
                     fmt(t["msgs_busiest"], 0), fmt(t["bytes_busiest"] / 1000, 1),
                     spread(t["cpu_step_ms"], 3), fmt(t["cpu_controller_ms"], 3)])
    lines += [table(hdr, body), ""]
    lines += ["## Information age per hop, formation error", "",
              "Time each hop adds (ms, follower state send time minus the leader state's it was "
              "computed from, clock offsets removed): median of the followers' p50 and the "
              "largest p99; event mode only for distributed fleets (centralized members apply "
              "the controller's commands). Formation error (cm) over the settled part: RMS over "
              "the robots of each robot's RMS, and the largest max.", ""]
    hdr = ["experiment", "hop p50 periodic", "hop p99 periodic", "hop p50 event", "hop p99 event",
           "error RMS (cm)", "error max (cm)"]
    body = []
    for name, r in rows.items():
        hp = r["hops_periodic"]
        he = r.get("hops_event", (math.nan, math.nan))
        fe = r["formation"]
        body.append([name, fmt(hp[0], 1), fmt(hp[1], 1), fmt(he[0], 1), fmt(he[1], 1),
                     fmt(fe[0], 2), fmt(fe[1], 2)])
    lines += [table(hdr, body), ""]
    lines += ["## Motion lag along the tree", "",
              "Per follower `id: behind its leader / behind the root` (s), the time shift that "
              "best aligns its y(t) path with theirs (`*`: at the edge of the searched range). "
              "`leader_velocity`: followers feed their leader's published velocity forward; "
              "`none`: the paper's position-only follower. Each is run by writing `[follower] "
              "feedforward = ...` into a copy of the scenario (`n/a` when this build's scenario "
              "loader does not know that option; without it every follower feeds the leader's "
              "velocity forward). Lead-follower experiments only.",
              ""]
    hdr = ["experiment", "feed-forward", *(f"link delay {d} ms" for d in DELAYS_MS)]
    body = []
    for name, r in rows.items():
        if not any(k[0] == "none" for k in r["lag"]):
            continue
        for ff in FEEDFORWARD:
            body.append([name, ff, *(r["lag"].get((ff, d), "-") for d in DELAYS_MS)])
    lines += [table(hdr, body) if body else "(no lead-follower experiment ran)", ""]
    lines += ["## Robot 2 killed", "",
              f"SIGKILL of robot 2, {kill_at:.0f} s (+0.37 s per seed) after the trajectory "
              f"start, runs of {kill_dur:.0f} s; seeds vary the initial perturbation. Detection: "
              "kill to the supervisor seeing the liveliness token vanish. Survivors go on when "
              "the slowest survivor keeps moving after detection (speed, m/s); their error is "
              "the largest over their states from 3 s after detection (lead-follower: their "
              "blocks in the repaired tree; potential fields: the edges between survivors; "
              "centralized: undefined, the cluster variables need every robot, and the "
              "controller halts the fleet). Median [min, max] over the seeds. The `*_faithful` "
              "variants share their experiment's tree and repair and are not drilled again.",
              ""]
    hdr = ["experiment", "seeds", "detection (ms)", "survivors go on", "slowest survivor (m/s)",
           "survivors' error after (cm)"]
    body = []
    for name, r in rows.items():
        ks = r["kills"]
        if not ks:
            continue
        go = sum(1 for k in ks if k["speed"] > 0.05)
        errs = [k["err_cm"] for k in ks if k["err_cm"] is not None]
        body.append([name, str(len(ks)), spread([k["detect_ms"] for k in ks], 1),
                     f"{go}/{len(ks)}", spread([k["speed"] for k in ks], 3),
                     spread(errs, 2) if errs else "undefined (centralized)"])
    lines += [table(hdr, body), ""]
    lines += ["## Potential-field laws on Fig. 11's tree", "",
              "Reference simulator (holonomic robots, 20 Hz, xi = 1), Fig. 11's tree "
              "(d12, d13, the goal on robot 1) from the same perturbed start, trajectory at rest: "
              "the norm of the edge and goal errors. `robot`: today's robot-space gradient "
              "(slowest mode: the smallest eigenvalue of J J^T); `cluster`: the paper's "
              "cluster-space gradient through J^-1 (`[definition] gradient = \"cluster\"`). "
              "Decay rate fitted to log(error) below 5 % of the start.", ""]
    lines += [table(["law", "slowest mode (1/s)", "measured decay rate (1/s)", "to 1/e (s)",
                     "to 1 % (s)", "to 0.01 % (s)"], law_rows), ""]
    lines += ["## Figures", "",
              "Each experiment's paths with formation snapshots every 10 s (the paper's style: "
              "run solid, reference simulator dashed) and its lag plot, from the first run "
              "(periodic, no link delay):", ""]
    for name in rows:
        for png in ("paths.png", "lag.png"):
            if (FIGURES / f"{name}-{png}").exists():
                lines.append(f"- {name}: [results/{name}-{png}](results/{name}-{png})")
    lines.append("")
    args.out.write_text("\n".join(lines))
    print(f"wrote {args.out} after {elapsed:.0f} s", flush=True)


if __name__ == "__main__":
    main()
