"""The fault timeline of a drill's report: per network fault, when it was cut, detected,
repaired and healed, and how long the cut-off robots took to be heard again and to be back
in formation.

:func:`timeline_rows` turns what :func:`agents.runs.faults.measure` found (``drill.json``'s
``faults``) into the report's ``fault_timeline`` rows (times from the report's ``t0``);
:func:`render_fault_timeline` gives them as the markdown table of ``report.md``;
:func:`drill_timeline` reads them from a run folder's ``drill.json``, if it has one.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["DRILL_FILE", "drill_timeline", "render_fault_timeline", "timeline_rows"]

#: What a drill measured, in its run folder (agents.fleet.drill writes it).
DRILL_FILE = "drill.json"

_ROW_KEYS = ("detect_s", "repair_s", "token_back_s", "resume_s", "rejoin_s", "formed_s",
             "peak_error_m", "final_error_m")


def _what(f: Mapping[str, Any]) -> str:
    kind, host = f.get("kind"), f.get("host")
    if kind == "partition":
        return f"partition {host}"
    if kind == "loss":
        return f"loss {f.get('value', 0):g}% on {host}"
    if kind == "router":
        return f"router {host} killed"
    return f"{kind} {host}"


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def timeline_rows(faults: Sequence[Mapping[str, Any]], t0: float | None) -> list[dict[str, Any]]:
    """The report's ``fault_timeline``: one row per fault of ``faults``.

    Parameters
    ----------
    faults : sequence of mapping
        What :func:`agents.runs.faults.measure` returns (its first entry, the fleet before
        any fault, ``kind`` "none", is left out).
    t0 : float or None
        The report's ``t0`` (s since the epoch); the cut and heal times are given from it
        (from the epoch when None).

    Returns
    -------
    list of dict
        ``fault`` (what and where), ``robots`` (cut off), ``cut_t`` and ``heal_t`` (s from
        ``t0``), then from :func:`~agents.runs.faults.measure`: ``detect_s`` and
        ``repair_s`` (s after the cut), ``token_back_s``, ``resume_s`` (the return: states
        heard again), ``rejoin_s`` and ``formed_s`` (back within 10 cm of their slots; s
        after the heal), ``peak_error_m``, ``final_error_m`` and ``lost_states``. A number
        that was not measured is None.
    """
    base = t0 or 0.0
    rows = []
    for f in faults:
        if f.get("kind") == "none":
            continue
        start, end = _num(f.get("t_start")), _num(f.get("t_end"))
        rows.append({"fault": _what(f), "robots": [int(r) for r in f.get("robots", [])],
                     "cut_t": None if start is None else start - base,
                     "heal_t": None if end is None else end - base,
                     **{k: _num(f.get(k)) for k in _ROW_KEYS},
                     "lost_states": int(f.get("lost_states") or 0)})
    return rows


def drill_timeline(run_dir: Path | None, t0: float | None) -> list[dict[str, Any]] | None:
    """The fault timeline of the drill whose run folder is ``run_dir`` (from its
    ``drill.json``), or None when it is no drill's folder or the drill measured nothing."""
    if run_dir is None or not (Path(run_dir) / DRILL_FILE).is_file():
        return None
    try:
        d = json.loads((Path(run_dir) / DRILL_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    faults = d.get("faults") if isinstance(d, dict) else None
    return timeline_rows(faults, t0) if isinstance(faults, list) else None


def _s(v: Any, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def render_fault_timeline(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The "Fault timeline" section of ``report.md`` (markdown lines) for ``rows``
    (:func:`timeline_rows`)."""
    lines = ["## Fault timeline", "",
             "Per network fault of the drill: the cut, its detection (the first cut-off "
             "robot's token lost) and repair (the first repair around it), s after the cut; "
             "the heal, then the return (the cut-off robots' states heard again), their "
             "rejoin and the fleet back in formation (every robot within 10 cm of its slot "
             "for 1 s), s after the heal.", ""]
    if not rows:
        return [*lines, "No network faults."]
    lines += ["| fault | robots | cut (s) | detected | repaired | healed (s) | heard again "
              "| rejoined | in formation | peak error (cm) | states lost |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        peak = r.get("peak_error_m")
        lines.append(
            f"| {r['fault']} | {', '.join(map(str, r['robots'])) or '-'} | {_s(r['cut_t'])} "
            f"| {_s(r['detect_s'])} | {_s(r['repair_s'])} | {_s(r['heal_t'])} "
            f"| {_s(r['resume_s'])} | {_s(r['rejoin_s'])} | {_s(r['formed_s'])} "
            f"| {_s(None if peak is None else peak * 100.0, 1)} | {r['lost_states']} |")
    return lines
