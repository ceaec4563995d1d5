"""Partition heals as on a LAN nobody tuned, measured: ``paper_chain`` across three network
namespace hosts with one Zenoh router on host A (every process its client), the kernel's
default TCP settings (``--default-tcp``), and host B (the middle robot) and host C (the last
one) cut off in turn for 4 s each, through ``clusterspace hosts`` (agents/fleet/drill.py).

For every heal it prints how long until the cut-off robot's liveliness token is seen again,
until its states are received again, and until every robot is back within 10 cm of its slot
(:func:`agents.runs.faults.formed_after`); then their distributions and how many heals meet
the targets (heard within 1.0 s, in formation within 5 s).

    .venv/bin/python bench/heal.py [--heals 10] [--tuned] [--runs-dir DIR]   # ~4.5 min, root
    .venv/bin/python bench/heal.py --again RUN_DIR          # measure a drill's folder again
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
from agents.fleet.faultspec import NetFault
from agents.runs.faults import measure
from agents.scenario.catalog import resolve_scenario

#: Cut length and the period between cuts (s).
CUT, PERIOD = 4.0, 12.0
#: The targets: heard again within this long after a heal, in formation within this long.
HEARD_S, FORMED_S = 1.0, 5.0


def faults(heals: int) -> list[NetFault]:
    """``heals`` cuts of B and ``heals`` of C, alternated, one every :data:`PERIOD` s."""
    return [NetFault("partition", "BC"[k % 2], 3.0 + k * PERIOD, CUT) for k in range(2 * heals)]


def _q(xs: list[float]) -> str:
    if not xs:
        return "-"
    s = sorted(xs)
    return (f"min {s[0]:.2f}, median {s[len(s) // 2]:.2f}, max {s[-1]:.2f} s "
            f"({len(s)} heals)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--heals", type=int, default=10, help="heals of B and of C (default 10)")
    ap.add_argument("--tuned", action="store_true", help="keep the harness's 10 ms rto_min")
    ap.add_argument("--runs-dir", type=Path)
    ap.add_argument("--again", type=Path, metavar="RUN_DIR")
    ns = ap.parse_args()
    if ns.again:
        run_dir = ns.again
        d: dict[str, Any] = json.loads((run_dir / "drill.json").read_text())
        d["faults"] = measure(run_dir, d["applied"], d["t_end"])
    else:
        runs = ns.runs_dir or Path(tempfile.mkdtemp(prefix="heal-"))
        fs = faults(ns.heals)
        code, run_dir = run_drill("paper_chain", resolve_scenario("paper_chain"), runs,
                                  duration=fs[-1].at + PERIOD, faults=fs, one_router=True,
                                  default_tcp=not ns.tuned, quiet=True)
        if code != 0:
            raise SystemExit(f"the drill failed ({code}); see {run_dir}")
        d = json.loads((run_dir / "drill.json").read_text())
    print(f"run folder: {run_dir}")
    print("| heal | host | token back | states again | in formation (10 cm) |")
    print("|---|---|---|---|---|")
    rows = [f for f in d["faults"] if f["kind"] == "partition"]
    for k, f in enumerate(rows, 1):
        cells = [f"{f[x]:.2f} s" if f.get(x) is not None else "never"
                 for x in ("token_back_s", "resume_s", "formed_s")]
        print(f"| {k} | {f['host']} | " + " | ".join(cells) + " |")
    for host in "BC":
        mine = [f for f in rows if f["host"] == host]
        for x, what in (("token_back_s", "token back"), ("resume_s", "states again"),
                        ("formed_s", "in formation")):
            print(f"{host} {what}: {_q([f[x] for f in mine if f.get(x) is not None])}")
    heard = sum(1 for f in rows if f.get("resume_s") is not None and f["resume_s"] <= HEARD_S)
    formed = sum(1 for f in rows if f.get("formed_s") is not None and f["formed_s"] <= FORMED_S)
    print(f"heard again within {HEARD_S:g} s: {heard} of {len(rows)} heals; "
          f"in formation within {FORMED_S:g} s: {formed} of {len(rows)}")


if __name__ == "__main__":
    main()
