"""The run report, built from a run folder's recording (so it can be rebuilt at any time).

``write_report(run_dir)`` reads ``recording.mcap`` (complete or cut short by a kill) and
``faults.jsonl`` (kills made with ``launch_scripts/kill_agent.sh``), runs the reference
simulator on the same scenario with zero delay, and writes ``report.json``, ``report.md`` and
PNG plots. Per robot it reports depth and leader, information age (send time minus the root's
origin time, which the provenance chain carries), the latency each hop adds, the motion lag
behind its leader (cross-correlation of paths), formation error RMS/max, message counts, and
the fleet's events with detection times.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.plots import snapshot_links
from agents.recording import read_metadata, read_recording, recording_complete
from agents.scenario import Scenario, ScenarioError, parse_scenario_text, resolve_scenario
from cluster.exceptions import SpecificationError
from cluster.formation import effective_tree
from cluster.leadfollower import LeadFollower
from cluster.simulator import simulate

__all__ = ["RunData", "build_report", "clock_offsets", "load_run", "write_report"]

FloatArray = NDArray[np.float64]

#: Uniform grid (Hz) on which paths are resampled for errors and lag.
GRID_HZ = 20.0
#: Robots silent for longer than this (s) count as absent at a grid time.
ABSENT_AFTER = 0.5
#: Final formation errors of run and reference may differ by at most this (m).
REFERENCE_TOLERANCE = 0.05


@dataclass
class RunData:
    """Everything a report needs, read from a run folder."""

    scenario: Scenario
    t0: float | None
    states: dict[int, list[dict[str, Any]]] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    liveliness: list[dict[str, Any]] = field(default_factory=list)
    supervisor: list[dict[str, Any]] = field(default_factory=list)
    faults: list[dict[str, Any]] = field(default_factory=list)
    rejected: Counter[str] = field(default_factory=Counter)
    complete: bool = True
    end: float = 0.0


def _recordings(run_dir: Path) -> list[Path]:
    from agents.supervisor import recordings

    return recordings(run_dir)


def _scenario_from_metadata(run_dir: Path) -> Scenario:
    files = _recordings(run_dir)
    meta = read_metadata(files[0]).get("scenario", {}) if files else {}
    text, ref = meta.get("toml", ""), meta.get("ref", "")
    if text:
        return parse_scenario_text(text, meta.get("source", str(run_dir)))
    if ref:
        return resolve_scenario(ref.removeprefix("generated:"))
    raise ScenarioError(f"{run_dir}: the recording names no scenario")


def load_run(run_dir: Path, scenario: Scenario | None = None) -> RunData:
    """Read a run folder's recording (tolerates a recording cut short by a kill)."""
    files = _recordings(Path(run_dir))
    if not files:
        raise FileNotFoundError(f"{run_dir}: no recording.mcap")
    sc = scenario or _scenario_from_metadata(Path(run_dir))
    data = RunData(scenario=sc, t0=None, complete=all(recording_complete(f) for f in files))
    prefix = f"clusterspace/{sc.fleet}/"
    messages = (m for f in files for m in read_recording(f))
    for m in messages:
        data.end = max(data.end, m.log_time)
        d = m.data
        if m.topic.startswith(prefix + "robot/") and m.topic.endswith("/state"):
            rec = dict(d)
            rec["recv"] = m.log_time
            data.states.setdefault(int(d["id"]), []).append(rec)
        elif m.topic == prefix + "trajectory":
            if data.t0 is None or int(d.get("rev", 0)) == 1:
                data.t0 = float(d["t0"]) if data.t0 is None else min(data.t0, float(d["t0"]))
        elif m.topic == prefix + "events":
            ev = dict(d)
            ev["recv"] = m.log_time
            data.events.append(ev)
        elif m.topic == "liveliness":
            data.liveliness.append(dict(d))
        elif m.topic == "supervisor":
            data.supervisor.append(dict(d))
        elif m.topic == "rejected":
            data.rejected[str(d.get("reason"))] += 1
    faults = Path(run_dir) / "faults.jsonl"
    if faults.exists():
        for line in faults.read_text(encoding="utf-8").splitlines():
            line = line.strip()
            if line:
                try:
                    data.faults.append(json.loads(line))
                except json.JSONDecodeError:
                    continue
    return data


def clock_offsets(data: RunData) -> dict[int, dict[str, float]]:
    """Each robot's clock offset from the supervisor's, NTP-style, from ping/pong events.

    For a probe sent at t1 (supervisor clock), received at t2 and answered at t3 (robot
    clock) and recorded at t4 (supervisor clock): offset = ((t2 - t1) + (t3 - t4)) / 2,
    round trip = (t4 - t1) - (t3 - t2). The estimate is the median offset of the quarter of
    probes with the shortest round trips (the least queued ones).
    """
    samples: dict[int, list[tuple[float, float]]] = {}
    for ev in data.events:
        if ev.get("what") != "pong" or ev.get("robot") is None:
            continue
        det = ev.get("detail", {})
        try:
            t1, t2, t3 = float(det["t1"]), float(det["t2"]), float(det["t3"])
        except (KeyError, TypeError, ValueError):
            continue
        t4 = float(ev["recv"])
        samples.setdefault(int(ev["robot"]), []).append(
            ((t4 - t1) - (t3 - t2), ((t2 - t1) + (t3 - t4)) / 2.0))
    out: dict[int, dict[str, float]] = {}
    for rid, rows in samples.items():
        rows.sort()
        best = rows[: max(1, len(rows) // 4)]
        out[rid] = {"offset_ms": float(np.median([o for _, o in best])) * 1000.0,
                    "rtt_ms": float(np.median([r for r, _ in best])) * 1000.0,
                    "probes": float(len(rows))}
    return out


def _pct(values: list[float], q: float) -> float | None:
    return None if not values else float(np.percentile(values, q))


def _grid(data: RunData) -> FloatArray:
    t0 = data.t0 if data.t0 is not None else min(
        (s[0]["t"] for s in data.states.values() if s), default=0.0)
    end = max((s[-1]["t"] for s in data.states.values() if s), default=t0)
    return np.arange(t0, end, 1.0 / GRID_HZ)


def _resample(rows: list[dict[str, Any]], grid: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Poses on the grid (held from the latest state) and where the robot was present."""
    if not rows:
        return np.zeros((grid.size, 3)), np.zeros(grid.size, dtype=bool)
    t = np.array([r["t"] for r in rows])
    order = np.argsort(t, kind="stable")
    t = t[order]
    P = np.array([rows[k]["pose"] for k in order])
    idx = np.searchsorted(t, grid, side="right") - 1
    ok = idx >= 0
    idx = np.clip(idx, 0, t.size - 1)
    present = ok & (grid - t[idx] <= ABSENT_AFTER)
    # linear interpolation of x, y between samples
    nxt = np.clip(idx + 1, 0, t.size - 1)
    span = np.where(t[nxt] > t[idx], t[nxt] - t[idx], 1.0)
    w = np.clip((grid - t[idx]) / span, 0.0, 1.0)[:, None]
    out = P[idx].copy()
    out[:, :2] = P[idx, :2] * (1 - w) + P[nxt, :2] * w
    return out, present


def _lag(lead: FloatArray, follow: FloatArray, max_lag: float = 3.0,
         step: float = 0.005) -> float | None:
    """Delay (s) of ``follow`` behind ``lead``, both sampled at GRID_HZ.

    The shift that best aligns the two mean-removed paths (least squares over their overlap,
    the same optimum as the normalised cross-correlation's peak), searched every ``step`` s
    with linear interpolation and refined by a parabola through the best three shifts.
    """
    if lead.size < GRID_HZ * 5 or follow.size != lead.size:
        return None
    if np.std(lead) < 1e-6 or np.std(follow) < 1e-6:
        return None
    t = np.arange(lead.size) / GRID_HZ
    shifts = np.arange(-max_lag, max_lag + step / 2, step)
    cost = np.full(shifts.size, np.inf)
    for k, tau in enumerate(shifts):
        ts = t - tau
        ok = (ts >= 0) & (ts <= t[-1])
        if ok.sum() < GRID_HZ * 3:
            continue
        a = np.interp(ts[ok], t, lead)
        b = follow[ok]
        cost[k] = float(np.mean(((a - a.mean()) - (b - b.mean())) ** 2))
    k = int(np.argmin(cost))
    if not np.isfinite(cost[k]):
        return None
    if 0 < k < shifts.size - 1 and np.isfinite(cost[k - 1]) and np.isfinite(cost[k + 1]):
        c0, c1, c2 = cost[k - 1], cost[k], cost[k + 1]
        den = c0 - 2 * c1 + c2
        if den > 0:
            return float(shifts[k] + 0.5 * step * (c0 - c2) / den)
    return float(shifts[k])


def _formation_series(sc: Scenario, poses: FloatArray, present: NDArray[np.bool_],
                      shape_at: Any) -> FloatArray:
    """Per-robot formation error (T, n) on the grid; NaN where a robot is absent."""
    T, n = present.shape
    err = np.full((T, n), np.nan)
    d = sc.definition
    for k in range(T):
        live = [j for j in range(n) if present[k, j]]
        if not live:
            continue
        shape = shape_at(k)
        try:
            if isinstance(d, LeadFollower):
                for j, e in effective_tree(d, shape, live).errors(poses[k]).items():
                    err[k, j] = e
            elif len(live) == n:
                err[k] = d.formation_error(poses[k].reshape(-1), shape)
        except SpecificationError:
            continue
    return err


def _final(err: FloatArray, t: FloatArray, start: float) -> float | None:
    mask = t >= start
    if not mask.any():
        return None
    worst = np.nanmax(np.where(np.isnan(err[mask]), -np.inf, err[mask]), axis=1)
    worst = worst[np.isfinite(worst)]
    return None if worst.size == 0 else float(np.sqrt(np.mean(worst**2)))


def build_report(data: RunData, *, with_reference: bool = True) -> dict[str, Any]:
    """Compute the report's numbers (the content of ``report.json``)."""
    sc = data.scenario
    d = sc.definition
    n = sc.n
    grid = _grid(data)
    t0 = float(grid[0]) if grid.size else (data.t0 or 0.0)
    rel = grid - t0
    poses = np.zeros((grid.size, n, 3))
    present = np.zeros((grid.size, n), dtype=bool)
    for j, rid in enumerate(sc.ids):
        poses[:, j], present[:, j] = _resample(data.states.get(rid, []), grid)

    def shape_at(k: int) -> dict[str, float]:
        return sc.shape.at(float(rel[k]))[0]

    err = _formation_series(sc, poses, present, shape_at) if grid.size else np.zeros((0, n))
    clocks = clock_offsets(data)

    def corrected(rid: int, t: float) -> float:
        """A robot's timestamp on the supervisor's clock."""
        return t - clocks.get(rid, {}).get("offset_ms", 0.0) / 1000.0

    root_id = sc.ids[d.root] if isinstance(d, LeadFollower) else None
    by_seq: dict[tuple[int, int], float] = {}
    for rid, rows in data.states.items():
        for r in rows:
            by_seq[(rid, int(r["seq"]))] = corrected(rid, float(r["t"]))
    stats: dict[int, dict[str, Any]] = {}
    for ev in data.events:
        if ev.get("what") == "stats" and ev.get("robot") is not None:
            stats[int(ev["robot"])] = ev.get("detail", {})
    depths = d.depths if isinstance(d, LeadFollower) else np.zeros(n, dtype=int)
    ran = float(rel[-1]) if rel.size else 0.0
    transient = _transient(min(sc.duration, ran) if ran > 0 else sc.duration)
    robots = []
    for j, rid in enumerate(sc.ids):
        rows = [r for r in data.states.get(rid, []) if data.t0 is None or r["t"] >= data.t0]
        ages, hops = [], []
        leaders: Counter[int] = Counter()
        for r in rows:
            src = r.get("src")
            if not src:
                if r.get("role") == "leader":
                    ages.append(0.0)  # the root's state is its own origin
                continue
            leaders[int(src["leader"])] += 1
            t_me = corrected(rid, float(r["t"]))
            origin_clock = root_id if root_id is not None else int(src["leader"])
            ages.append((t_me - corrected(origin_clock, float(src["origin"]))) * 1000.0)
            lt = by_seq.get((int(src["leader"]), int(src["leader_seq"])))
            if lt is not None:
                hops.append((t_me - lt) * 1000.0)
        orig_leader = None
        if isinstance(d, LeadFollower) and d.leader_of(j) is not None:
            orig_leader = sc.ids[int(d.parents[j])]
        leader = leaders.most_common(1)[0][0] if leaders else orig_leader
        lag = None
        if grid.size and leader is not None and leader in sc.ids:
            li = sc.ids.index(leader)
            both = present[:, j] & present[:, li] & (rel >= transient)
            if both.sum() > GRID_HZ * 5:
                lag = _lag(poses[both, li, 1], poses[both, j, 1])
        elif grid.size and (leader is None):
            ref_y = np.array([sc.trajectory.sample(float(t))[0][1] for t in rel])
            ok = present[:, j] & (rel >= transient)
            if ok.sum() > GRID_HZ * 5:
                lag = _lag(ref_y[ok], poses[ok, j, 1])
        root_lag = None
        if grid.size and isinstance(d, LeadFollower):
            ri = d.root
            both = present[:, j] & present[:, ri] & (rel >= transient)
            if j == ri:
                root_lag = 0.0
            elif both.sum() > GRID_HZ * 5:
                root_lag = _lag(poses[both, ri, 1], poses[both, j, 1])
        e = err[:, j] if grid.size else np.zeros(0)
        settled = e[(rel >= transient) & ~np.isnan(e)] if grid.size else e
        st = stats.get(rid, {})
        robots.append({
            "id": rid, "depth": int(depths[j]), "leader": leader,
            "role": st.get("role", ""),
            "info_age_ms": {"p50": _pct(ages, 50), "p95": _pct(ages, 95), "p99": _pct(ages, 99)},
            "hop_latency_ms": {"p50": _pct(hops, 50), "p99": _pct(hops, 99)},
            "motion_lag_s": lag, "motion_lag_behind_root_s": root_lag,
            "formation_error_m": {
                "rms": float(np.sqrt(np.mean(settled**2))) if settled.size else None,
                "max": float(settled.max()) if settled.size else None},
            "messages": {"published": len(data.states.get(rid, [])),
                         "sent": st.get("sent"), "received": st.get("received"),
                         "rejected": st.get("rejected", 0),
                         "rejected_by_reason": st.get("rejected_by_reason", {}),
                         "dropped_by_link": st.get("dropped_link", 0)},
        })
    report: dict[str, Any] = {
        "scenario": sc.name, "source": sc.source, "fleet": sc.fleet,
        "definition": type(d).__name__, "robots_n": n, "model": sc.model,
        "control_mode": sc.control_mode, "rate_hz": sc.rate, "duration_s": sc.duration,
        "t0": data.t0, "recorded_s": float(rel[-1]) if rel.size else 0.0,
        "recording_complete": data.complete, "transient_s": transient,
        "robots": robots, "events": _events(data, sc),
        "rejected_at_supervisor": dict(data.rejected),
        "clock_offsets": {str(k): v for k, v in sorted(clocks.items())},
        "link": _link(data),
    }
    run_final = _final(err, rel, max(transient, 0.8 * float(rel[-1]))) if rel.size else None
    report["final_formation_error_m"] = run_final
    report["series"] = {"t": rel.tolist(), "error_max": [
        None if np.all(np.isnan(row)) else float(np.nanmax(row)) for row in err]}
    if with_reference:
        report["reference"] = _reference(sc, run_final, float(rel[-1]) if rel.size else 0.0)
    return report


def _link(data: RunData) -> dict[str, Any]:
    for ev in data.events:
        if ev.get("what") == "started":
            det = ev.get("detail", {})
            if det.get("link_delay") or det.get("link_loss"):
                return {"delay_s": det.get("link_delay"), "loss": det.get("link_loss")}
    return {"delay_s": 0.0, "loss": 0.0}


def _events(data: RunData, sc: Scenario) -> list[dict[str, Any]]:
    t0 = data.t0 or 0.0
    out: list[dict[str, Any]] = []
    ends = [float(e["detail"].get("t", 0.0)) for e in data.supervisor
            if e.get("what") in ("finished", "stopped")]
    end = min(ends) if ends else float("inf")
    kills = sorted(data.faults, key=lambda f: f.get("t", 0.0))
    for f in kills:
        out.append({"t": f.get("t", 0.0) - t0, "kind": f"fault:{f.get('signal', '?')}",
                    "robot": f.get("robot"), "detection_ms": None, "detail": f})
    for lv in data.liveliness:
        rid = lv.get("robot")
        kind = "alive" if lv.get("alive") else "lost"
        det = None
        if kind == "lost":
            prior = [f for f in kills if f.get("robot") == rid and f.get("t", 0) <= lv["t"]]
            if prior and prior[-1].get("signal") in ("KILL", "STOP", "TERM", "INT"):
                det = (lv["t"] - prior[-1]["t"]) * 1000.0
        if data.t0 is not None and lv["t"] < data.t0 and kind == "alive":
            continue  # start-up
        if lv["t"] >= end:
            continue  # the fleet being stopped at the end of the run
        out.append({"t": lv["t"] - t0, "kind": kind, "robot": rid, "detection_ms": det,
                    "detail": {"key": lv.get("key")}})
    for ev in data.events:
        what = ev.get("what")
        if what in ("stats", "started", "trajectory", "shape", "pong"):
            continue
        det = ev.get("detail", {})
        out.append({"t": ev.get("t", 0.0) - t0, "kind": what, "robot": ev.get("robot"),
                    "detection_ms": det.get("detect_ms"), "detail": det})
    out.sort(key=lambda e: e["t"])
    return out


def _transient(duration: float) -> float:
    """Start (s) of the settled part of a run of this length."""
    return min(20.0, 0.3 * duration)


def _reference(sc: Scenario, run_final: float | None, recorded: float) -> dict[str, Any]:
    duration = max(min(sc.duration, recorded), 1.0)
    res = simulate(sc.definition, sc.trajectory, sc.shape, sc.initial, duration=duration,
                   model=sc.model, gains=sc.gains, limits=sc.limits, lookahead=sc.lookahead,
                   mode="centralized" if sc.centralized else "auto",
                   control_period=1.0 / sc.rate)
    transient = _transient(duration)
    sim_final = _final(res.error, res.t, max(transient, 0.8 * duration))
    diff = None if run_final is None or sim_final is None else abs(run_final - sim_final)
    return {"final_error_sim_m": sim_final, "final_error_run_m": run_final,
            "difference_m": diff, "tolerance_m": REFERENCE_TOLERANCE,
            "within_tolerance": diff is not None and diff <= REFERENCE_TOLERANCE,
            "sim": {"t": res.t.tolist(), "poses": res.poses.tolist(),
                    "error_max": res.error.max(axis=1).tolist()}}


def _fmt(v: Any, scale: float = 1.0, digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v * scale:.{digits}f}"


def _markdown(rep: dict[str, Any]) -> str:
    lines = [f"# Run report: {rep['scenario']}", "",
             f"- definition: {rep['definition']}, {rep['robots_n']} robots ({rep['model']}), "
             f"control {rep['control_mode']} at {rep['rate_hz']:g} Hz",
             f"- recorded {rep['recorded_s']:.1f} s of {rep['duration_s']:g} s"
             f"{'' if rep['recording_complete'] else ' (recording cut short: read up to the cut)'}",
             f"- injected link impairment: delay {rep['link']['delay_s'] or 0:g} s, "
             f"loss {rep['link']['loss'] or 0:g}", ""]
    ref = rep.get("reference")
    if ref:
        ok = "PASS" if ref["within_tolerance"] else "FAIL"
        lines += ["## Against the reference simulator (zero delay)", "",
                  f"Final formation error (RMS of the worst robot over the last 20% of the run): "
                  f"run {_fmt(ref['final_error_run_m'], 100, 2)} cm, reference "
                  f"{_fmt(ref['final_error_sim_m'], 100, 2)} cm, difference "
                  f"{_fmt(ref['difference_m'], 100, 2)} cm (tolerance "
                  f"{ref['tolerance_m'] * 100:g} cm): **{ok}**", ""]
    lines += ["## Robots", "",
              "| id | depth | leader | info age p50 / p95 / p99 (ms) | hop p50 / p99 (ms) "
              "| motion lag behind leader / root (s) | formation error RMS / max (cm) "
              "| published | received | rejected |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rep["robots"]:
        a, h, e, m = r["info_age_ms"], r["hop_latency_ms"], r["formation_error_m"], r["messages"]
        lines.append(
            f"| {r['id']} | {r['depth']} | {r['leader'] if r['leader'] is not None else '-'} "
            f"| {_fmt(a['p50'])} / {_fmt(a['p95'])} / {_fmt(a['p99'])} "
            f"| {_fmt(h['p50'])} / {_fmt(h['p99'])} | {_fmt(r['motion_lag_s'], 1, 3)} / "
            f"{_fmt(r['motion_lag_behind_root_s'], 1, 3)} "
            f"| {_fmt(e['rms'], 100, 2)} / {_fmt(e['max'], 100, 2)} | {m['published']} "
            f"| {m['received'] if m['received'] is not None else '-'} | {m['rejected']} |")
    hops = [r["hop_latency_ms"]["p50"] for r in rep["robots"]
            if r["hop_latency_ms"]["p50"] is not None]
    if hops:
        period = 1000.0 / rep["rate_hz"]
        if rep["control_mode"] == "periodic":
            expect = (f"periodic control at {rep['rate_hz']:g} Hz: a follower uses its "
                      f"leader's newest state at its own next tick, so a hop adds between 0 and "
                      f"one period ({period:.0f} ms), {period / 2:.0f} ms on average over "
                      "random phases (each pair of processes keeps one phase for the run)")
        else:
            expect = ("event-driven control: a follower steps as soon as its leader's state "
                      "arrives, so a hop adds transport and compute time only")
        lines += ["", f"Expected per hop with {expect}. Measured per-hop p50: "
                  f"{min(hops):.1f} to {max(hops):.1f} ms across followers."]
    lines += ["", "Information age: a state's send time minus the root's origin time carried by "
              "its provenance. Hop: its send time minus the send time of the leader state it "
              "used. Motion lag: delay of the robot's y(t) behind its leader's (the root's: "
              "behind the reference), by cross-correlation after the transient.", ""]
    evs = [e for e in rep["events"]]
    lines += ["## Timeline of faults and recovery", ""]
    if not evs:
        lines.append("No faults or repairs.")
    else:
        lines += ["| t (s) | event | robot | detection (ms) | detail |", "|---|---|---|---|---|"]
        for e in evs:
            det = {k: v for k, v in e["detail"].items() if k not in ("key", "alive")}
            who = e["robot"] if e["robot"] is not None else "-"
            lines.append(f"| {e['t']:.2f} | {e['kind']} | {who} | {_fmt(e['detection_ms'])} "
                         f"| {json.dumps(det, default=str)[:120]} |")
    if rep["clock_offsets"]:
        offs = rep["clock_offsets"].values()
        worst = max(abs(v["offset_ms"]) for v in offs)
        rtt = max(v["rtt_ms"] for v in offs)
        lines += ["", f"Clocks: every robot's offset from the supervisor's clock was estimated "
                  f"NTP-style from ping/pong probes and removed from the latencies above; the "
                  f"largest offset was {worst:.3f} ms (round trips up to {rtt:.2f} ms)."]
    if rep["rejected_at_supervisor"]:
        lines += ["", f"Messages the supervisor could not decode: {rep['rejected_at_supervisor']}"]
    lines += ["", "Plots: `paths.png` (run solid, reference dashed), `error.png`, `lag.png`.", ""]
    return "\n".join(lines)


def _plots(run_dir: Path, rep: dict[str, Any], data: RunData) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # plotting is an optional extra
        return
    sc = data.scenario
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ref = rep.get("reference", {}).get("sim")
    fig, ax = plt.subplots(figsize=(10, 4.5))
    t0 = data.t0 or 0.0
    for j, rid in enumerate(sc.ids):
        rows = data.states.get(rid, [])
        if rows:
            P = np.array([r["pose"] for r in rows if r["t"] >= t0] or [[0, 0, 0]])
            ax.plot(P[:, 0], P[:, 1], color=colors[j % len(colors)], lw=1.2,
                    label=f"robot {rid}")
        if ref:
            S = np.array(ref["poses"])[:, j]
            ax.plot(S[:, 0], S[:, 1], color=colors[j % len(colors)], lw=0.8, ls="--")
    grid = _grid(data)
    for ts in np.arange(0.0, grid.size / GRID_HZ, 10.0):
        pts = []
        for rid in sc.ids:
            rows = data.states.get(rid, [])
            k = np.searchsorted([r["t"] for r in rows], t0 + ts)
            if rows and k < len(rows):
                pts.append(rows[k]["pose"][:2])
        if len(pts) == sc.n:
            P = np.array(pts)
            for a, b in snapshot_links(sc):
                ax.plot(P[[a, b], 0], P[[a, b], 1], color="0.5", lw=0.6, marker="o", ms=3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{sc.name}: paths (run solid, reference dashed), snapshots every 10 s")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(run_dir / "paths.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    s = rep["series"]
    ax.plot(s["t"], [np.nan if v is None else v * 100 for v in s["error_max"]], label="run")
    if ref:
        ax.plot(ref["t"], np.array(ref["error_max"]) * 100, ls="--", label="reference")
    for e in rep["events"]:
        if e["kind"] in ("lost", "alive") or str(e["kind"]).startswith("fault"):
            ax.axvline(e["t"], color="r" if e["kind"] != "alive" else "g", lw=0.6, alpha=0.6)
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("worst formation error (cm)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(run_dir / "error.png", dpi=110)
    plt.close(fig)

    fig, ax1 = plt.subplots(figsize=(6, 3.5))
    depth = [r["depth"] for r in rep["robots"]]
    age = [r["info_age_ms"]["p50"] or 0.0 for r in rep["robots"]]
    lag = [r["motion_lag_s"] if r["motion_lag_s"] is not None else np.nan for r in rep["robots"]]
    ax1.plot(depth, age, "o-", label="information age p50 (ms)")
    ax1.set_xlabel("depth in leader tree")
    ax1.set_ylabel("age p50 (ms)")
    ax2 = ax1.twinx()
    ax2.plot(depth, lag, "s--", color="C1", label="motion lag (s)")
    ax2.set_ylabel("motion lag behind leader (s)")
    fig.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(run_dir / "lag.png", dpi=110)
    plt.close(fig)


def write_report(run_dir: Path, scenario: Scenario | None = None) -> dict[str, Any]:
    """Build the report of a run folder and write report.json, report.md and plots."""
    run_dir = Path(run_dir)
    data = load_run(run_dir, scenario)
    rep = build_report(data)
    slim = {k: v for k, v in rep.items() if k != "series"}
    if "reference" in slim:
        slim["reference"] = {k: v for k, v in slim["reference"].items() if k != "sim"}
    (run_dir / "report.json").write_text(json.dumps(slim, indent=2, default=str) + "\n",
                                         encoding="utf-8")
    (run_dir / "report.md").write_text(_markdown(rep), encoding="utf-8")
    _plots(run_dir, rep, data)
    return slim

