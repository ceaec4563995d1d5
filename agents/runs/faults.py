"""What each network fault of a drill did to a finished run: detection, repair, return and
the formation error around it, read from the run's record on the supervisor's clock."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from agents.runs.faulttable import drill_timeline
from agents.runs.markdown import render_markdown
from agents.runs.metrics import clock_offsets, clock_shift
from agents.runs.report import build_report
from agents.runs.runrecord import load_run

__all__ = ["FORMED_HOLD", "FORMED_M", "HOLD_WINDOW", "LOST_MARGIN", "add_fault_timeline",
           "formed_after", "measure"]


#: States lost are counted from this long (s) before a fault began (the last ones before it).
LOST_MARGIN = 0.5


#: Before the first fault, the formation is judged over this many seconds (s).
HOLD_WINDOW = 2.0

#: "Back in formation": every robot heard from within this distance of its slot (m) ...
FORMED_M = 0.10
#: ... and staying so for this long (s), or until the next fault.
FORMED_HOLD = 1.0


def formed_after(ts: np.ndarray, err: np.ndarray, t1: float, until: float) -> float | None:
    """Seconds after ``t1`` from which the worst formation error ``err`` (at times ``ts``)
    stays below :data:`FORMED_M` for :data:`FORMED_HOLD` s (or up to ``until``); None if it
    never does before ``until``. A sample with no robot heard from (NaN) is not formed."""
    idx = np.flatnonzero((ts >= t1) & (ts < until))
    ok = np.isfinite(err[idx]) & (err[idx] < FORMED_M)
    for j, k in enumerate(idx):
        if not ok[j]:
            continue
        end = min(ts[k] + FORMED_HOLD, until)
        later = (ts[idx] >= ts[k]) & (ts[idx] <= end)
        if ok[later].all() and ts[idx][later][-1] >= end - 0.2:
            return float(ts[k] - t1)
    return None


def measure(run_dir: Path, applied: list[dict[str, Any]], t_end: float) -> list[dict[str, Any]]:
    """What each fault did, from the run's recording (the supervisor's clock).

    The first entry (``kind`` "none") is the fleet before any fault: its ``peak_error_m``
    over the :data:`HOLD_WINDOW` s before the first fault. Then, per fault: ``detect_s``
    (first loss of an affected robot's token after the fault began), ``repair_s`` (first
    ``repair`` or ``rewired`` event of another robot), ``resume_s`` (after the fault ended,
    until every affected robot's states are received again), ``rejoin_s`` (the last
    ``rejoined`` event of an affected robot), ``token_back_s`` (after the fault ended, until
    every affected robot's liveliness token is seen again; None if it was never lost),
    ``formed_s`` (after the fault ended, until every robot is heard from and back within
    :data:`FORMED_M` of its slot, :func:`formed_after`), ``peak_error_m`` (worst formation
    error of the robots heard from, until the next fault), ``final_error_m`` (its median
    over the last second before the next fault or the end) and ``lost_states`` (states
    missing from the recording from :data:`LOST_MARGIN` s before the fault's start to 1 s
    after its end: sequence gaps, all robots).
    Robot times are read on the supervisor's clock, with the estimated offsets (as the
    report reads them).
    """
    data = load_run(run_dir)
    # (the report reads robot times on the supervisor's clock: a host whose clock is shifted
    # does not look out of place by its shift times its speed)
    rep = build_report(data, with_reference=False)
    ser = rep["series"]
    ts = np.asarray(ser["t"], dtype=np.float64) + float(ser["t0"])
    err = np.array([np.nan if e is None else e for e in ser["error_max"]], dtype=np.float64)
    err_all = np.array([np.nan if e is None else e for e in ser["error_all"]],
                       dtype=np.float64)
    clocks = clock_offsets(data.events)
    recv = {rid: [(float(r["t"]) - clock_shift(clocks, rid), int(r["seq"])) for r in rows]
            for rid, rows in data.states.items()}
    first = float(applied[0]["t_start"]) if applied else t_end
    hold = (ts >= first - HOLD_WINDOW) & (ts < first)
    out: list[dict[str, Any]] = [{
        "kind": "none", "t_start": first - HOLD_WINDOW, "t_end": first, "robots": [],
        "peak_error_m": float(np.nanmax(err[hold])) if np.any(np.isfinite(err[hold]))
        else None}]
    for k, d in enumerate(applied):
        t0, t1 = float(d["t_start"]), float(d.get("t_end", t_end))
        nxt = float(applied[k + 1]["t_start"]) if k + 1 < len(applied) else t_end
        cut = set(d["robots"])
        lost = [float(lv["t"]) for lv in data.liveliness if lv.get("robot") in cut
                and not lv["alive"] and t0 <= float(lv["t"]) <= t1 + 1.0]
        repairs = [float(e["recv"]) for e in data.events if e["what"] in ("repair", "rewired")
                   and e.get("robot") not in cut and t0 <= float(e["recv"]) <= t1 + 1.0]
        rejoins = [float(e["recv"]) for e in data.events if e["what"] == "rejoined"
                   and e.get("robot") in cut and t1 <= float(e["recv"]) < nxt]
        tokens = []
        for rid in cut:
            if any(lv.get("robot") == rid and not lv["alive"] and t0 <= float(lv["t"]) <= t1
                   for lv in data.liveliness):
                seen = [float(lv["t"]) for lv in data.liveliness if lv.get("robot") == rid
                        and lv["alive"] and t1 < float(lv["t"]) < nxt]
                tokens.append(min(seen) - t1 if seen else math.inf)
        back = []
        for rid in cut:
            after = [float(r["recv"]) for r in data.states.get(rid, [])
                     if float(r["recv"]) > t1 + 1e-3]
            back.append(after[0] - t1 if after else math.inf)
        win = (ts >= t0) & (ts < nxt)
        fin = (ts >= nxt - 1.0) & (ts < nxt)
        gaps = 0
        for got in recv.values():
            seqs = sorted(q for t, q in got if t0 - LOST_MARGIN <= t <= t1 + 1.0)
            if len(seqs) > 1:
                gaps += (seqs[-1] - seqs[0] + 1) - len(set(seqs))
        out.append({**d,
                    "detect_s": min(lost) - t0 if lost else None,
                    "repair_s": min(repairs) - t0 if repairs else None,
                    "resume_s": max(back) if back and math.isfinite(max(back)) else None,
                    "rejoin_s": max(rejoins) - t1 if rejoins else None,
                    "token_back_s": max(tokens) if tokens and math.isfinite(max(tokens))
                    else None,
                    "formed_s": formed_after(ts, err_all, t1, nxt),
                    "peak_error_m": float(np.nanmax(err[win])) if np.any(np.isfinite(err[win]))
                    else None,
                    "final_error_m": float(np.nanmedian(err[fin]))
                    if np.any(np.isfinite(err[fin])) else None,
                    "lost_states": int(gaps)})
    return out


def add_fault_timeline(run_dir: Path) -> bool:
    """Put the drill's fault timeline (``drill.json``, :mod:`agents.runs.faulttable`) into
    the run's ``report.json`` and ``report.md``, which the supervisor wrote before the drill
    had measured its faults. False (nothing written) when there is no report or no drill.
    """
    path = Path(run_dir) / "report.json"
    if not path.is_file():
        return False
    rep = json.loads(path.read_text(encoding="utf-8"))
    rows = drill_timeline(Path(run_dir), rep.get("t0"))
    if rows is None:
        return False
    rep["fault_timeline"] = rows
    path.write_text(json.dumps(rep, indent=2, default=str) + "\n", encoding="utf-8")
    (Path(run_dir) / "report.md").write_text(render_markdown(rep), encoding="utf-8")
    return True
