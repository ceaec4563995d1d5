"""The fault timeline of a drill's report (agents.runs.faulttable) and when the fleet is back
in formation after a heal (agents.runs.faults.formed_after), on made-up measurements; the
multi-host drills of tests/test_hosts.py check it on real runs."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from agents.runs.faults import FORMED_HOLD, FORMED_M, formed_after
from agents.runs.faulttable import drill_timeline, render_fault_timeline, timeline_rows
from tests.report_schema import report_errors

T0 = 1000.0
MEASURED = [
    {"kind": "none", "t_start": 1001.0, "t_end": 1003.0, "robots": [], "peak_error_m": 0.02},
    {"kind": "partition", "host": "B", "at": 3.0, "length": 4.0, "value": 0.0,
     "t_start": 1003.0, "t_end": 1007.0, "robots": [2], "detect_s": 0.47, "repair_s": 0.52,
     "resume_s": 0.55, "rejoin_s": 0.9, "token_back_s": 0.53, "formed_s": 3.6,
     "peak_error_m": 0.31, "final_error_m": 0.01, "lost_states": 80},
    {"kind": "loss", "host": "C", "at": 15.0, "length": 5.0, "value": 20.0,
     "t_start": 1015.0, "t_end": 1020.0, "robots": [3], "detect_s": None, "repair_s": None,
     "resume_s": 0.05, "rejoin_s": None, "token_back_s": None, "formed_s": math.inf,
     "peak_error_m": 0.04, "final_error_m": 0.02, "lost_states": 3},
]


def test_rows_give_each_fault_from_t0_and_leave_out_the_fleet_before_any():
    rows = timeline_rows(MEASURED, T0)
    assert [r["fault"] for r in rows] == ["partition B", "loss 20% on C"]
    b = rows[0]
    assert (b["robots"], b["cut_t"], b["heal_t"]) == ([2], 3.0, 7.0)
    assert (b["detect_s"], b["repair_s"], b["resume_s"], b["formed_s"]) == (0.47, 0.52, 0.55,
                                                                           3.6)
    # not measured (or never reached) is None, not a number
    assert rows[1]["detect_s"] is None and rows[1]["formed_s"] is None


def test_the_table_has_a_line_per_fault_with_its_times():
    lines = render_fault_timeline(timeline_rows(MEASURED, T0))
    assert lines[0] == "## Fault timeline"
    table = [ln for ln in lines if ln.startswith("| partition") or ln.startswith("| loss")]
    assert len(table) == 2
    cells = [c.strip() for c in table[0].strip("|").split("|")]
    assert cells == ["partition B", "2", "3.00", "0.47", "0.52", "7.00", "0.55", "0.90",
                     "3.60", "31.0", "80"]
    assert "| - |" in table[1]
    assert render_fault_timeline([])[-1] == "No network faults."


def test_rows_conform_to_the_report_schema_and_bad_ones_do_not():
    rows = timeline_rows(MEASURED, T0)
    rep = {"fault_timeline": rows}
    errors = [e for e in report_errors(rep) if "fault_timeline" in e]
    assert not errors, errors
    bad = {"fault_timeline": [{**rows[0], "detect_s": -1.0}]}
    assert any("fault_timeline[0].detect_s" in e for e in report_errors(bad))


def test_a_run_folder_gives_its_drill_timeline(tmp_path: Path):
    assert drill_timeline(tmp_path, T0) is None  # no drill.json: no drill
    (tmp_path / "drill.json").write_text(json.dumps({"faults": MEASURED}))
    rows = drill_timeline(tmp_path, T0)
    assert rows is not None and [r["fault"] for r in rows] == ["partition B", "loss 20% on C"]
    (tmp_path / "drill.json").write_text("{not json")
    assert drill_timeline(tmp_path, T0) is None


def test_formed_after_waits_until_the_error_stays_under_10_cm():
    ts = np.arange(0.0, 10.0, 0.05)
    err = np.full(ts.size, 0.3)
    err[ts >= 2.0] = 0.05  # under 10 cm from 2 s on ...
    err[(ts >= 2.5) & (ts < 2.6)] = 0.2  # ... but out again briefly at 2.5 s
    err[ts < 1.0] = np.nan  # a robot not heard from: not formed, whatever the others do
    assert FORMED_M == 0.10 and FORMED_HOLD == 1.0
    got = formed_after(ts, err, 0.5, 10.0)
    assert got is not None and abs(got - 2.1) < 1e-6
    assert formed_after(ts, np.full(ts.size, np.nan), 0.5, 10.0) is None
    assert formed_after(ts, np.full(ts.size, 0.5), 0.5, 10.0) is None
    # formed shortly before the next fault counts (the hold is cut at that fault)
    late = np.where(ts >= 9.5, 0.01, 0.5)
    got = formed_after(ts, late, 0.5, 9.9)
    assert got is not None and abs(got - 9.0) < 1e-6
