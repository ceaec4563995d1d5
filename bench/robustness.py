"""The paper's robustness claim, measured: kill one robot of a lead-follower chain and of the
centralized three-robot line mid-run, and compare what the survivors do.

For each drill it starts a real fleet in the background (the same code as
``launch_scripts/start_fleet.sh``), SIGKILLs one robot after ``--before`` seconds of motion,
lets the fleet run ``--after`` seconds more, stops it, and reads the recording: how fast the loss
was detected, how far the survivors travelled in the seconds before and after the kill, and
the survivors' formation error from 5 s after detection (lead-follower, with the repaired tree).

    .venv/bin/python bench/robustness.py [--before 8] [--after 10]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.fleet.control import kill_process, stop_background
from agents.fleet.launch import start_background
from agents.runs.report import load_run
from agents.scenario.catalog import resolve_scenario
from cluster.formation import effective_tree
from cluster.leadfollower import LeadFollower

__all__ = ["STARTUP", "drill", "main", "travelled"]

#: Seconds for the fleet to start and take the trajectory.
STARTUP = 5.0


def travelled(rows: list[dict[str, object]], t0: float, t1: float) -> float:
    """Path length (m) of a robot's recorded states with send times in [t0, t1]."""
    P = np.array([r["pose"][:2] for r in rows if t0 <= float(r["t"]) <= t1])  # type: ignore[index]
    if len(P) < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(P, axis=0).T)))


def drill(ref: str, victim: int, runs: Path, before: float, after: float) -> dict[str, object]:
    sc = resolve_scenario(ref)
    run_dir = start_background(ref, sc, runs)
    try:
        time.sleep(STARTUP + before)
        fault = kill_process(run_dir, str(victim), "KILL")
        time.sleep(after)
    finally:
        stop_background(run_dir)
    t_kill = float(fault["t"])
    data = load_run(run_dir, sc)
    lost = [lv["t"] for lv in data.liveliness
            if lv.get("robot") == victim and not lv.get("alive") and lv["t"] >= t_kill]
    t_det = min(lost) if lost else math.nan
    survivors = [r for r in sc.ids if r != victim]
    span = min(before, after) - 1.0
    out: dict[str, object] = {
        "scenario": ref, "victim": victim, "detection_ms": (t_det - t_kill) * 1000.0,
        "travel_before_m": {r: travelled(data.states.get(r, []), t_kill - span, t_kill)
                            for r in survivors},
        "travel_after_m": {r: travelled(data.states.get(r, []), t_det + 1.0, t_det + 1.0 + span)
                           for r in survivors},
        "events": sorted({str(e.get("what")) for e in data.events
                          if e.get("what") not in ("stats", "pong", "started", "trajectory")}),
    }
    d = sc.definition
    if isinstance(d, LeadFollower):
        live = [sc.ids.index(r) for r in survivors]
        tree = effective_tree(d, sc.shape.base, live)
        worst = 0.0
        for j in live:
            lead = tree.leader_of(j)
            if lead is None:
                continue
            mine = data.states.get(sc.ids[j], [])
            theirs = data.states.get(sc.ids[lead], [])
            lt = np.array([float(s["t"]) for s in theirs])
            for s in mine:
                ts = float(s["t"])
                if ts < t_det + 5.0:
                    continue
                k = int(np.searchsorted(lt, ts)) - 1
                if k < 0:
                    continue
                L = theirs[k]
                # the repaired tree's slot next to the leader where it is now
                target = tree.slot(j, np.array(L["pose"]) + np.array(L["vel"])
                                   * (ts - float(L["t"])))
                worst = max(worst, float(np.hypot(*(np.array(s["pose"][:2]) - target))))
        out["survivor_formation_error_m"] = worst
    else:
        out["survivor_formation_error_m"] = None  # the cluster variables need every robot
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", type=float, default=8.0, help="seconds of motion before the kill")
    ap.add_argument("--after", type=float, default=10.0, help="seconds after the kill")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [drill("paper_chain", 2, Path(tmp), args.before, args.after),
                drill("paper_centralized_line", 2, Path(tmp), args.before, args.after)]
    print("| fleet | killed | detection (ms) | survivors' travel before / after the kill (m) "
          "| survivors' formation error from 5 s after detection | events |")
    print("|---|---|---:|---|---|---|")
    for r in rows:
        before, after = r["travel_before_m"], r["travel_after_m"]
        assert isinstance(before, dict) and isinstance(after, dict)
        travel = ", ".join(f"robot {k}: {before[k]:.2f} / {after[k]:.2f}" for k in before)
        err = r["survivor_formation_error_m"]
        err_s = "undefined (needs every robot)" if err is None else f"{float(err) * 100:.1f} cm"
        print(f"| {r['scenario']} | robot {r['victim']} | {float(r['detection_ms']):.1f} "  # type: ignore[arg-type]
              f"| {travel} | {err_s} | {', '.join(r['events'])} |")  # type: ignore[arg-type]


if __name__ == "__main__":
    main()
