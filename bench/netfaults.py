"""Network faults across three hosts, measured: a chain across three network namespaces with
one host partitioned, then 20% packet loss on another host's link, then that host's router
killed and restarted, with a third host's clock 0.25 s ahead; and a potential-field star whose
centre is cut off. Everything through ``clusterspace hosts`` (agents/fleet/drill.py).

For each fault it prints the detection time (first lost token of an affected robot), the time
to repair (first ``repair`` or ``rewired`` event of another robot), the time until the cut-off
robots' states arrive again after the fault ended, the time to rejoin (last ``rejoined``),
the peak and final formation error, the states missing from the recording, and the packets the
nftables rule dropped; and the clock-offset estimates of the shifted host.

    .venv/bin/python bench/netfaults.py [--runs-dir DIR]     # about 1.5 min; needs root
    .venv/bin/python bench/netfaults.py --again CHAIN_RUN STAR_RUN   # measure them again
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.fleet.drill import run_drill
from agents.fleet.faultspec import parse_clock, parse_fault
from agents.runs.faults import measure
from agents.runs.rundir import read_faults
from agents.scenario.catalog import resolve_scenario

CHAIN = ("chain:6", ["partition:C@3+4", "loss:B:20@15+5", "router:B@22+1"], ["C=+0.25"], 31.0)
STAR = ("potential_star", ["partition:B@3+3"], [], 14.0)


def _s(v: Any, unit: str = "s") -> str:
    if v is None:
        return "-"
    return f"{v * 1000:.0f} ms" if unit == "ms" else f"{v:.2f} s" if unit == "s" else \
        f"{v * 100:.1f} cm"


def again(run_dir: Path) -> tuple[Path, dict[str, Any]]:
    """A drill's numbers measured again from its run folder (its recording)."""
    d = json.loads((run_dir / "drill.json").read_text())
    d["faults"] = measure(run_dir, d["applied"], d["t_end"])
    return run_dir, d


def drill(ref: str, faults: list[str], clock: list[str], duration: float,
          runs: Path) -> tuple[Path, dict[str, Any]]:
    sc = resolve_scenario(ref)
    code, run_dir = run_drill(ref, sc, runs, duration=duration,
                              faults=[parse_fault(f) for f in faults],
                              clock=dict(parse_clock(c) for c in clock), quiet=True)
    if code != 0:
        raise SystemExit(f"{ref}: the drill failed ({code}); see {run_dir}")
    return run_dir, json.loads((run_dir / "drill.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs-dir", type=Path)
    ap.add_argument("--again", type=Path, nargs=2, metavar=("CHAIN_RUN", "STAR_RUN"),
                    help="measure two earlier drills' run folders again instead of running")
    ns = ap.parse_args()
    runs = ns.runs_dir or Path(tempfile.mkdtemp(prefix="netfaults-"))
    rows = []
    for name, (ref, faults, clock, duration) in (("chain:6", CHAIN), ("potential_star", STAR)):
        run_dir, d = (again(ns.again[0 if name == "chain:6" else 1]) if ns.again
                      else drill(ref, faults, clock, duration, runs))
        heals = {(f.host, round(f.t, 3)): f.detail for f in read_faults(run_dir)
                 if f.signal == "HEAL"}
        for f in d["faults"]:
            if f["kind"] == "none":
                rows.append((name, "none (2 s before the first fault)", "-", "-", "-", "-",
                             _s(f["peak_error_m"], "cm"), "-", "-", "-"))
                continue
            what = {"partition": f"partition {f['host']} {f['length']:g} s",
                    "loss": f"loss {f['value']:g}% on {f['host']}",
                    "router": f"router {f['host']} killed, restarted after {f['length']:g} s"
                    }[f["kind"]]
            dropped = next((v.split("(")[1].split()[0] for (h, t), v in heals.items()
                            if h == f["host"] and abs(t - f.get("t_end", 0)) < 0.01), "-")
            rows.append((name, what, _s(f["detect_s"], "ms"), _s(f["repair_s"], "ms"),
                         _s(f["resume_s"]), _s(f["rejoin_s"]), _s(f["peak_error_m"], "cm"),
                         _s(f["final_error_m"], "cm"), str(f["lost_states"]), dropped))
        rep = json.loads((run_dir / "report.json").read_text())
        if d.get("clock"):
            offs = {k: round(v["offset_ms"], 2) for k, v in rep["clock_offsets"].items()}
            print(f"{name}: clock shift {d['clock']}, estimated offsets (ms) {offs}")
            hop = {r["id"]: round(r["hop_latency_ms"]["p50"], 1) for r in rep["robots"]
                   if (r.get("hop_latency_ms") or {}).get("p50") is not None}
            print(f"{name}: hop latency p50 (ms, offsets removed) {hop}")
        print(f"{name}: run folder {run_dir}")
    head = ("fleet", "fault", "detection", "repair", "states again", "rejoin",
            "peak error", "final error", "states lost", "packets dropped")
    print()
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
