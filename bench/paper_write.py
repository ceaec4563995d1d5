"""docs/results.md from the paper benchmark's measures (``bench/paper.py`` runs them).

:func:`provenance` records what the page was generated from (commit, a dirty tree, the
machine, the date) before the runs; :func:`page` writes the tables, each cell over the
seeds as ``median [min, max]``.
"""

from __future__ import annotations

import math
import platform
import statistics
import subprocess
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agents.runs.metrics import settled_start
from bench._common import fmt, machine_info, table
from bench.paper_measure import agree, spread

if TYPE_CHECKING:
    from bench.paper import Plan

__all__ = ["page", "provenance"]


def _git(repo: Path, *args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True,
                              check=True).stdout.rstrip("\n")
    except (OSError, subprocess.CalledProcessError):
        return ""


def provenance(repo: Path, outputs: Sequence[Path]) -> dict[str, str]:
    """The commit (``git rev-parse HEAD``), the files changed against it (the page's own
    outputs left out), the machine and the date, at the start of a generation."""
    mine = [str(p.relative_to(repo)) for p in outputs]
    changed = [ln[3:] for ln in _git(repo, "status", "--porcelain").splitlines()
               if not any(ln[3:].startswith(m) for m in mine)]
    info = machine_info()
    return {"commit": _git(repo, "rev-parse", "HEAD") or "unknown",
            "subject": _git(repo, "log", "-1", "--format=%s")[:100],
            "dirty": ", ".join(changed), "host": platform.node(),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "machine": f"{info['nproc']} x {info['cpu']}, Linux {info['kernel']}, "
                       f"Python {info['python']}, {info['zenoh']}",
            "load": info["loadavg"]}


def _ci(xs: Sequence[list[float] | None]) -> str:
    """The widest 95% interval of a few, as ``[low, high]``."""
    cis = [c for c in xs if c and None not in c]
    if not cis:
        return "-"
    lo, hi = max(cis, key=lambda c: c[1] - c[0])
    return f"[{lo:.3f}, {hi:.3f}]"


def _by_robot(per_seed: Sequence[Sequence[dict[str, Any]]]) -> dict[int, list[dict[str, Any]]]:
    out: dict[int, list[dict[str, Any]]] = {}
    for lags in per_seed:
        for r in lags:
            out.setdefault(r["id"], []).append(r)
    return out


def _lag_rows(name: str, row: dict[str, Any]) -> list[list[str]]:
    cases = [(row["ff"], [s["lags"] for s in row["seeds"]]), *row["other_ff"].items()]
    body = []
    for ff, per_seed in cases:
        for rid, rs in _by_robot(per_seed).items():
            first = next((r["first_order"] for r in rs if r["first_order"] is not None), None)
            ref = next((r["reference"] for r in rs if r["reference"] is not None), None)
            body.append([f"{name} ({row['figure']})", ff, str(rid), str(rs[0]["depth"]),
                         str(len(rs)),
                         spread([r["lag"] for r in rs], 3) + ("*" if any(r["flag"] for r in rs)
                                                               else ""),
                         _ci([r["ci"] for r in rs]), spread([r["root"] for r in rs], 3),
                         _ci([r["root_ci"] for r in rs]),
                         fmt(first, 3) if first is not None else "-",
                         fmt(ref, 3) if ref is not None else "-",
                         spread([r["window"] for r in rs], 1)])
    return body


def _compare(name: str, row: dict[str, Any], plan: Plan) -> tuple[list[str], bool]:
    long_ = [s["lags"] for s in row["seeds"]]
    body, met = [], bool(row["short"])
    for seed, short, full in zip(plan.seeds, row["short"], long_, strict=False):
        by = {r["id"]: r for r in full}
        for r in short:
            f = by.get(r["id"])
            if f is None:
                continue
            diff, close, overlap = agree(r, f)
            met = met and close and overlap
            body.append([str(seed), str(r["id"]), f"{fmt(r['lag'], 3)} {_ci([r['ci']])}",
                         fmt(r["window"], 1), f"{fmt(f['lag'], 3)} {_ci([f['ci']])}",
                         fmt(f["window"], 1), fmt(100 * diff, 2),
                         "yes" if overlap else "no"])
    hdr = ["seed", "robot", f"{plan.short_s:.0f} s run: lag [95% CI] (s)", "window (s)",
           f"{plan.lag_s:.0f} s run: lag [95% CI] (s)", "window (s)", "difference (%)",
           "intervals overlap"]
    return [f"### {name}: {plan.short_s:.0f} s against {plan.lag_s:.0f} s runs", "",
            f"Per-hop lag behind the leader from `clusterspace run {name} --duration "
            f"{plan.short_s:g}` and `--duration {plan.lag_s:g}`, the same seeds (seed 0 is the "
            "shipped file itself). The claim of issue 25: within 3 % of each other, with "
            "overlapping intervals.", "", table(hdr, body) if body else "(not run)", "",
            f"**{'Met' if met else 'Not met'}**: "
            + ("every hop's two lags are within 3 % and their intervals overlap." if met else
               "at least one hop differs by more than 3 % or its intervals do not overlap "
               "(rows above)."), ""], met


def _header(quick: bool, plan: Plan, prov: dict[str, str], elapsed: float) -> list[str]:
    dirty = (f" The working tree differed from that commit in: {prov['dirty']}."
             if prov["dirty"] else " The working tree was clean (the page's own outputs aside).")
    seeds = ", ".join(map(str, plan.seeds))
    settled = plan.lag_s - settled_start(plan.lag_s)
    return [
        "# The paper's experiments, measured", "",
        f"Generated by `bench/paper.py{' --quick' if quick else ''}` from commit "
        f"`{prov['commit']}` ({prov['subject']}).{dirty} Date {prov['date']}; machine "
        f"`{prov['host']}`: {prov['machine']}. Run through `/work/shared/tools/one-at-a-time` "
        f"(a lock: no other heavy job ran beside it; load average at the start "
        f"{prov['load']}), {elapsed / 60:.1f} min of machine time in all."
        + (" **A `--quick` run: short runs, one seed, a smoke test, not results.**"
           if quick else ""), "",
        "Every number comes from real distributed runs (`clusterspace run`: one process per "
        "robot, Zenoh on loopback) on the paper's sine (period 20 s), except the "
        "potential-field laws (reference simulator). The report measures over the settled "
        "part of a run, from min(20 s, 30 % of its length): lead-follower runs last "
        f"{plan.lag_s:.0f} s, so their lags come from {settled:.0f} s of settled motion "
        f"({settled / 20:.1f} periods); the other experiments, whose motion lag is not "
        f"measured, run {plan.base_s:.0f} s; event-mode runs {plan.event_s:.0f} s; kill drills "
        f"{plan.kill_s:.0f} s.", "",
        f"**Seeds.** Every cell is over seeds {seeds}: cells show `median [min, max]` over "
        "them. The seed is `robots.seed`, the seed of the perturbed start (each robot moved by "
        "up to `robots.perturbation` = 0.2 m); `clusterspace run` has no flag for it, so "
        "`bench/paper.py` writes a copy of the shipped scenario with `[robots] seed = k` into "
        "its scratch folder (beside the run folders) and runs that; seed 0 is the shipped "
        "file itself. `[sensing] seed` seeds only the sensing noise, which no shipped paper "
        "scenario has, so it is left alone. Beyond the start, runs differ by the processes' "
        "timing (sampling phase, scheduling).", ""]


def page(quick: bool, plan: Plan, rows: dict[str, dict[str, Any]],
         law_rows: dict[str, list[dict[str, float]]], prov: dict[str, str], elapsed: float,
         figures: Path, failed: dict[str, str]) -> str:
    """docs/results.md."""
    lines = _header(quick, plan, prov, elapsed)
    lines += [f"**{name} failed** and is missing from the tables: {why}" for name, why
              in failed.items()] + ([""] if failed else [])
    lines += ["## The experiments and the paper's figures", "",
              "`*_faithful`: as the paper ran them (position-only followers, leader sensed at "
              "10 Hz, 0.3 s old); the others feed the leader's published velocity forward.", ""]
    body = [[name, r["figure"], r["definition"], str(r["n"]), r["ff"] or "-",
             f"{r['dur']:.0f} s x {len(r['seeds'])}"] for name, r in rows.items()]
    lines += [table(["experiment", "reproduces", "definition", "robots", "feed-forward",
                     "runs"], body), ""]
    lines += ["## Cost of the control: sparsity, subscriptions, traffic, CPU", "",
              "*By construction* (not measured): the Jacobian's density and the subscriptions "
              "(the robot-state keys a process subscribes to, read off the Jacobian's sparsity, "
              "which is how the agents choose them; every process also subscribes to "
              "trajectory, shape, clock and liveliness). *Measured*: messages and msgpack "
              "payload bytes per second over the settled part (the processes' stats events; "
              "sent + received at the busiest process; Zenoh's framing not counted; the "
              "message rate follows from the 20 Hz control rate, so it varies little), and CPU "
              "per control step (user + system CPU from `/proc` over control steps; robots "
              "pooled over the seeds, the controller per step of the whole fleet).", ""]
    body = []
    for name, r in rows.items():
        ts = [s["traffic"] for s in r["seeds"]]
        t = ts[0]
        lo, hi = t["subs_robot"]
        body.append([name, str(r["n"]), fmt(t["density"], 3),
                     ("0 (commands only)" if t["central"]
                      else (str(lo) if lo == hi else f"{lo}-{hi}")),
                     f"{t['subs_busiest']}" + (" (controller)" if t["central"] else ""),
                     spread([x["msgs_total"] for x in ts], 0),
                     spread([x["bytes_total"] / 1000 for x in ts], 1), str(t["busiest"]),
                     spread([x["msgs_busiest"] for x in ts], 0),
                     spread([c for x in ts for c in x["cpu_step_ms"]], 3),
                     spread([x["cpu_controller_ms"] for x in ts], 3)])
    lines += [table(["experiment", "n", "J density (constr.)", "subs/robot (constr.)",
                     "subs busiest (constr.)", "msgs/s total", "kB/s total", "busiest",
                     "msgs/s busiest", "CPU/step robot (ms)", "CPU/step controller (ms)"],
                    body), ""]
    lines += ["## Information age per hop, formation error", "",
              "Time each hop adds (ms: the follower's state send time minus that of the leader "
              "state it was computed from, clock offsets removed): per run the median of the "
              "followers' p50 and the largest p99, then over the seeds. The `*_faithful` ages "
              "include the 0.3 s sensing age they are built with. Event mode "
              f"({plan.event_s:.0f} s runs) for {', '.join(plan.event)} only (budget); "
              "centralized members apply the controller's commands and have no hops. "
              "Formation error (cm) over the settled part: RMS over the robots of each robot's "
              "RMS, and the largest max.", ""]
    body = []
    for name, r in rows.items():
        hp, he = [s["hops"] for s in r["seeds"]], r["event"]
        fe = [s["formation"] for s in r["seeds"]]
        body.append([name, *(spread([h[k] for h in hs], 1) for hs in (hp, he) for k in (0, 1)),
                     spread([f[0] for f in fe], 2), spread([f[1] for f in fe], 2)])
    lines += [table(["experiment", "hop p50 periodic", "hop p99 periodic", "hop p50 event",
                     "hop p99 event", "error RMS (cm)", "error max (cm)"], body), ""]
    lines += _lag_section(rows, plan)
    met = None
    if plan.compare in rows:
        part, met = _compare(plan.compare, rows[plan.compare], plan)
        lines += part
    lines += _kill_section(rows, plan)
    lines += _law_section(law_rows)
    lines += ["## Figures", "",
              "Each experiment's paths with formation snapshots every 10 s (the paper's style: "
              "run solid, reference simulator dashed) and its lag plot, from its seed-0 run "
              "(periodic, no link delay):", ""]
    for name in rows:
        for png in ("paths.png", "lag.png"):
            if (figures / f"{name}-{png}").exists():
                lines.append(f"- {name}: [results/{name}-{png}](results/{name}-{png})")
    lines += ["", "## Not measured here", "",
              "To fit the budget (about 35 min of machine time) this page leaves out what the "
              "previous one had at one run per cell: motion lag at 50 and 200 ms of link delay, "
              "event mode for "
              "the experiments not named above, the other feed-forward for the experiments "
              f"other than {', '.join(plan.other_ff)}, and kill drills of the others (a "
              "`*_faithful` variant shares its experiment's tree and repair, paper_chain_ros2 "
              "paper_chain's; in paper_star robot 2 is a leaf (robot 3 follows robot 1), no one "
              "follows it; virtual_structure halts as paper_centralized_line does).", ""]
    if met is not None:
        print(f"{plan.compare} short vs long: {'met' if met else 'NOT met'}", flush=True)
    return "\n".join(lines)


def _lag_section(rows: dict[str, dict[str, Any]], plan: Plan) -> list[str]:
    lines = ["## Motion lag along the tree", "",
             "The shift of each follower's y(t) behind its leader's and behind the root's that "
             "fits best with a gain (agents/runs/lag.py: the peak of the normalised "
             "cross-correlation, `follow ~ g lead(t - tau) + c`), over the settled part; "
             "`median [min, max]` over the seeds, and the widest of the seeds' 95% intervals "
             "(moving-block bootstrap, widened by twice the shift's drift across the window). "
             "`*`: a seed's estimate was at the edge of the searched "
             "range or its window too short. *Predicted* (not measured): the first-order value "
             "per hop (`atan(omega/kp)/omega` + the sensing age as the agents sample, "
             "cluster/sensing.py) and the reference simulator's lag behind the root. "
             "`leader_velocity`: followers feed their leader's published velocity forward; "
             "`none`: the paper's position-only follower (the other one written as `[follower] "
             "feedforward` into a copy of the scenario). No link delay.", ""]
    body = [b for name, r in rows.items() if r["lf"] for b in _lag_rows(name, r)]
    hdr = ["experiment", "feed-forward", "robot", "depth", "seeds",
           "behind leader (s)", "95% CI", "behind root (s)", "95% CI",
           "first-order/hop (pred.)", "reference behind root (pred.)", "window (s)"]
    return [*lines, table(hdr, body) if body else "(no lead-follower experiment ran)", ""]


def _kill_section(rows: dict[str, dict[str, Any]], plan: Plan) -> list[str]:
    lines = ["## Robot 2 killed", "",
             f"SIGKILL of robot 2, {plan.kill_at:.0f} s (+0.37 s per seed) after the "
             f"trajectory start, runs of {plan.kill_s:.0f} s. Detection: kill to the "
             "supervisor seeing the liveliness token vanish. Survivors go on when the slowest "
             "survivor keeps moving after detection (speed, m/s); their error is the largest "
             "over their states from 3 s after detection (lead-follower: their blocks in the "
             "repaired tree; potential fields: the edges between survivors; centralized: "
             "undefined, the cluster variables need every robot, and the controller halts the "
             "fleet).", ""]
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
    hdr = ["experiment", "seeds", "detection (ms)", "survivors go on", "slowest survivor (m/s)",
           "survivors' error after (cm)"]
    return [*lines, table(hdr, body) if body else "(no kill drill ran)", ""]


def _law_section(law_rows: dict[str, list[dict[str, float]]]) -> list[str]:
    n = max((len(v) for v in law_rows.values()), default=0)
    lines = ["## Potential-field laws on Fig. 11's tree", "",
             "Reference simulator (holonomic robots, 20 Hz, xi = 1), Fig. 11's tree (d12, d13, "
             f"the goal on robot 1), trajectory at rest, from {n} seeded perturbed starts (each "
             "robot moved by up to 0.6 m): the norm of the edge and goal errors. `robot`: "
             "today's robot-space gradient; its slowest mode is the smallest eigenvalue of "
             "J J^T, *computed* from the Jacobian, not run. `cluster`: the paper's cluster-space "
             "gradient through J^-1 (`[definition] gradient = \"cluster\"`); its slowest mode "
             "is 1 *by construction* (every cluster variable converges at xi). *Measured*: the "
             "decay rate fitted to log(error) below 5 % of the start, and the times to 1/e, "
             "1 % and 0.01 %.", ""]
    body = []
    for law, rs in law_rows.items():
        mode = statistics.median(r["mode"] for r in rs)
        body.append([law, fmt(mode, 3) + (" (by construction)" if law == "cluster"
                                          else " (computed)"),
                     *(spread([r[k] for r in rs if not math.isnan(r[k])], 3 if k == "rate" else 2)
                       for k in ("rate", "e", "1%", "0.01%"))])
    hdr = ["law", "slowest mode (1/s)", "measured decay rate (1/s)", "to 1/e (s)", "to 1 % (s)",
           "to 0.01 % (s)"]
    return [*lines, table(hdr, body), ""]
