"""The run report, built from a run's record (so it can be rebuilt at any time).

``write_report(run_dir)`` loads the run folder (:func:`agents.runs.runrecord.load_run`), builds
the report's numbers (:func:`build_report`, with :mod:`agents.runs.metrics`), runs the reference
simulator on the same scenario with zero delay, and writes ``report.json`` (documented by
``docs/report.schema.json``), ``report.md`` (:mod:`agents.runs.markdown`) and PNG plots
(:mod:`agents.runs.plots`). Per robot it reports depth and leader, information age (send time
minus the root's origin time, which the provenance chain carries), the latency each hop
adds, the motion lag behind its leader (the shift and gain that best fit its path to its
leader's, :mod:`agents.runs.lag`, with the range searched, whether the best shift lay at its
edge, a 95% interval, the window and whether it is too short for the lag), its lag budget
(:mod:`agents.runs.budget`: transport, compute, sensing and the control law's phase lag
beside the measured lag), formation error RMS/max, message counts, and the fleet's events
with detection times.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.runs.budget import add_reference, lag_budgets
from agents.runs.faulttable import drill_timeline
from agents.runs.lag import LagEstimate, motion_lag
from agents.runs.markdown import render_markdown
from agents.runs.markers import stop_requested
from agents.runs.metrics import (
    GRID_HZ,
    ClockOffset,
    clock_offsets,
    clock_shift,
    final_error,
    formation_error_series,
    percentile,
    published_count,
    rates_held,
    resample,
    settled_start,
    time_grid,
)
from agents.runs.plots import plot_run
from agents.runs.runrecord import RunRecord, StateRow, load_run
from agents.scenario.spec import Scenario
from cluster.leadfollower import LeadFollower
from cluster.sensing import hop_lag
from cluster.simulator import SimResult, simulate
from cluster.trajectory import SineTrajectory
from transport.security import ACCESS_FILE

__all__ = ["REFERENCE_TOLERANCE", "build_report", "load_run", "write_report"]

#: Final formation errors of run and reference may differ by at most this (m).
REFERENCE_TOLERANCE = 0.05
#: The reference's followers sample off their leader's stamps, as the agents do (any phase
#: but 0 gives the same sensing age, cluster.sensing.hop_lag): this share of a period.
_REFERENCE_CLOCK_OFFSET = 0.0137
#: Fewest seconds of common presence for a motion lag to be estimated.
_LAG_MIN_S = 5.0

FloatArray = NDArray[np.float64]


def _grid(data: RunRecord, clocks: Mapping[int, ClockOffset]) -> FloatArray:
    """The report's time grid (s, supervisor clock), at GRID_HZ: from t0 to the last state,
    or to the fleet's stop request (agents.runs.markers) if that came first."""
    t0 = data.t0 if data.t0 is not None else min(
        (s[0]["t"] - clock_shift(clocks, rid) for rid, s in data.states.items() if s),
        default=0.0)
    end = max((s[-1]["t"] - clock_shift(clocks, rid) for rid, s in data.states.items() if s),
              default=t0)
    stop = stop_requested(data.files[0].parent if data.files else None)
    return time_grid(t0, end if stop is None or stop <= t0 else min(end, stop), GRID_HZ)


def _resample_rows(rows: list[StateRow], grid: FloatArray,
                   shift: float) -> tuple[FloatArray, NDArray[np.bool_]]:
    """A robot's recorded poses on the grid (its times less ``shift``, on the supervisor's
    clock), and where it was present."""
    return resample([r["t"] - shift for r in rows],
                    np.array([r["pose"] for r in rows]).reshape(-1, 3), grid)


def _lag_fields(est: LagEstimate | None, prefix: str) -> dict[str, Any]:
    """A robot's motion-lag keys of ``report.json`` from an estimate: the lag, its 95%
    interval, the window it was measured on and why that is too short (or None)."""
    return {f"{prefix}_s": None if est is None else est.lag_s,
            f"{prefix}_range_s": None if est is None else est.range_s,
            f"{prefix}_at_edge": False if est is None else est.at_edge,
            f"{prefix}_ci_s": None if est is None else [est.ci_low_s, est.ci_high_s],
            f"{prefix}_window_s": None if est is None else est.window_s,
            f"{prefix}_short": None if est is None else est.short}


def first_order_hop(sc: Scenario) -> float | None:
    """The motion lag (s) one hop adds by the first-order formula
    (:func:`cluster.sensing.hop_lag`) for a distributed lead-follower scenario on a sine
    trajectory with a proportional law (``ki = 0``); None when it does not apply."""
    traj = sc.trajectory
    if (not isinstance(sc.definition, LeadFollower) or sc.centralized or sc.gains.ki > 0
            or not isinstance(traj, SineTrajectory)):
        return None
    return hop_lag(sc.knowledge, sc.gains.kp, 2.0 * np.pi / traj.period, 1.0 / sc.rate)


def _knowledge(sc: Scenario) -> dict[str, Any]:
    """The report's ``follower_knowledge``: the scenario's [follower] and [sensing]."""
    k = sc.knowledge
    direction = (sc.definition.psi_direction if isinstance(sc.definition, LeadFollower)
                 else None)
    return {"feedforward": k.feedforward, "sensing_rate_hz": k.rate,
            "sensing_delay_s": k.delay, "sensing_noise_m": k.noise, "sensing_seed": k.seed,
            "psi_direction": direction, "first_order_hop_lag_s": first_order_hop(sc)}


def build_report(data: RunRecord, *, with_reference: bool = True) -> dict[str, Any]:
    """Compute the report's numbers.

    Parameters
    ----------
    data : RunRecord
        The run.
    with_reference : bool
        Also run the reference simulator (zero delay) and compare final errors.

    Returns
    -------
    dict
        The content of ``report.json`` (see ``docs/report.schema.json``), plus ``series``
        (the worst formation error on the grid, of the robots heard from and, in
        ``error_all``, only where every robot is) and, with the reference, its ``sim``
        (time, poses and worst error), which :func:`write_report` leaves out of the file.
    """
    sc = data.scenario
    d = sc.definition
    n = sc.n
    clocks = clock_offsets(data.events)
    grid = _grid(data, clocks)
    t0 = float(grid[0]) if grid.size else (data.t0 or 0.0)
    rel = grid - t0
    poses = np.zeros((grid.size, n, 3))
    present = np.zeros((grid.size, n), dtype=bool)
    for j, rid in enumerate(sc.ids):
        poses[:, j], present[:, j] = _resample_rows(data.states.get(rid, []), grid,
                                                    clock_shift(clocks, rid))

    def shape_at(k: int) -> dict[str, float]:
        return sc.shape.at(float(rel[k]))[0]

    err = (formation_error_series(d, poses, present, shape_at) if grid.size
           else np.zeros((0, n)))

    def corrected(rid: int, t: float) -> float:
        """A robot's timestamp on the supervisor's clock."""
        return t - clock_shift(clocks, rid)

    root_id = sc.ids[d.root] if isinstance(d, LeadFollower) else None
    by_seq: dict[tuple[int, int], float] = {}
    for rid, rows in data.states.items():
        for r in rows:
            by_seq[(rid, int(r["seq"]))] = corrected(rid, float(r["t"]))
    stats: dict[int, dict[str, Any]] = {}
    for ev in data.events:
        who = ev.get("robot")
        if ev.get("what") == "stats" and who is not None:
            stats[int(who)] = ev.get("detail", {})
    depths = d.depths if isinstance(d, LeadFollower) else np.zeros(n, dtype=int)
    ran = float(rel[-1]) if rel.size else 0.0
    transient = settled_start(min(sc.duration, ran) if ran > 0 else sc.duration)
    min_samples = GRID_HZ * _LAG_MIN_S
    hop = first_order_hop(sc)
    robots = []
    for j, rid in enumerate(sc.ids):
        rows = [r for r in data.states.get(rid, [])
                if data.t0 is None or corrected(rid, r["t"]) >= data.t0]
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
        lag: LagEstimate | None = None
        if grid.size and leader is not None and leader in sc.ids:
            li = sc.ids.index(leader)
            both = present[:, j] & present[:, li] & (rel >= transient)
            if both.sum() > min_samples:
                lag = motion_lag(poses[both, li, 1], poses[both, j, 1], GRID_HZ)
        elif grid.size and (leader is None):
            ref_y = np.array([sc.trajectory.sample(float(t))[0][1] for t in rel])
            ok = present[:, j] & (rel >= transient)
            if ok.sum() > min_samples:
                lag = motion_lag(ref_y[ok], poses[ok, j, 1], GRID_HZ)
        root_lag: LagEstimate | None = None
        root_lag_s: float | None = None
        if grid.size and isinstance(d, LeadFollower):
            ri = d.root
            both = present[:, j] & present[:, ri] & (rel >= transient)
            if j == ri:
                root_lag_s = 0.0
            elif both.sum() > min_samples:
                root_lag = motion_lag(poses[both, ri, 1], poses[both, j, 1], GRID_HZ)
                root_lag_s = None if root_lag is None else root_lag.lag_s
        e = err[:, j] if grid.size else np.zeros(0)
        settled = e[(rel >= transient) & ~np.isnan(e)] if grid.size else e
        st = stats.get(rid, {})
        robots.append({
            "id": rid, "depth": int(depths[j]), "leader": leader,
            "role": st.get("role", ""),
            "info_age_ms": {"p50": percentile(ages, 50), "p95": percentile(ages, 95),
                            "p99": percentile(ages, 99)},
            "hop_latency_ms": {"p50": percentile(hops, 50), "p99": percentile(hops, 99)},
            **_lag_fields(lag, "motion_lag"),
            **_lag_fields(root_lag, "motion_lag_behind_root"),
            "motion_lag_behind_root_s": root_lag_s,
            "motion_lag_first_order_s": (None if hop is None or depths[j] == 0 else hop),
            "motion_lag_behind_root_first_order_s": (None if hop is None
                                                     else hop * int(depths[j])),
            "motion_lag_behind_root_reference_s": None,
            "formation_error_m": {
                "rms": float(np.sqrt(np.mean(settled**2))) if settled.size else None,
                "max": float(settled.max()) if settled.size else None},
            "messages": {"published": published_count(data.states.get(rid, [])),
                         "recorded": len(data.states.get(rid, [])),
                         "stale_on_key": data.stale_states.get(rid, 0),
                         "sent": st.get("sent"), "received": st.get("received"),
                         "rejected": st.get("rejected", 0),
                         "rejected_by_reason": st.get("rejected_by_reason", {}),
                         "dropped_by_link": st.get("dropped_link", 0)},
            **_odometry(st),
        })
    for entry, budget in zip(robots, lag_budgets(data, clocks, robots, t0 + transient),
                             strict=True):
        entry["lag_budget"] = budget  # (agents.runs.budget)
    report: dict[str, Any] = {
        "scenario": sc.name, "source": sc.source, "fleet": sc.fleet,
        "definition": type(d).__name__, "robots_n": n, "model": sc.model,
        "control_mode": sc.control_mode, "rate_hz": sc.rate, **rates_held(data.states, sc.rate),
        "duration_s": sc.duration,
        "t0": data.t0, "recorded_s": float(rel[-1]) if rel.size else 0.0,
        "recording_complete": data.complete, "transient_s": transient,
        "robots": robots, "events": _events(data),
        "rejected_at_supervisor": dict(data.rejected),
        "clock_offsets": {str(k): v for k, v in sorted(clocks.items())},
        "link": _link(data),
        "agent_control": _agent_control(data),
        "access_rules": _access_rules(data.files[0].parent if data.files else None),
        "follower_knowledge": _knowledge(sc),
    }
    drilled = drill_timeline(data.files[0].parent if data.files else None, data.t0)
    if drilled is not None:
        report["fault_timeline"] = drilled
    run_final = (final_error(err, rel, max(transient, 0.8 * float(rel[-1]))) if rel.size
                 else None)
    report["final_formation_error_m"] = run_final
    report["series"] = {"t0": t0, "t": rel.tolist(), "error_max": [
        None if np.all(np.isnan(row)) else float(np.nanmax(row)) for row in err],
        # the worst error when every robot is heard from (None while one is not)
        "error_all": [None if np.any(np.isnan(row)) else float(np.max(row)) for row in err]}
    if with_reference:
        # a fleet that ran slower is held to the reference at the rate it held
        held = report["rate_held_hz"] if report["ran_slower"] else None
        report["reference"] = _reference(sc, run_final, float(rel[-1]) if rel.size else 0.0,
                                         held)
        root_lags = report["reference"].pop("root_lags")
        for entry, lag_s in zip(robots, root_lags, strict=True):
            entry["motion_lag_behind_root_reference_s"] = lag_s
        add_reference(robots)
    return report


def _agent_control(data: RunRecord) -> dict[str, list[str]]:
    """How the agents ran, from their ``started`` events: control modes and the timing of
    periodic followers (``locked`` or ``free``)."""
    modes: set[str] = set()
    timings: set[str] = set()
    for ev in data.events:
        if ev.get("what") == "started" and ev.get("robot") is not None:
            det = ev.get("detail", {})
            if isinstance(det.get("mode"), str):
                modes.add(det["mode"])
            if isinstance(det.get("timing"), str):
                timings.add(det["timing"])
    return {"mode": sorted(modes), "timing": sorted(timings)}


def _access_rules(run_dir: Path | None) -> list[dict[str, Any]] | None:
    """The access rules a secure fleet's router enforced (``access.json5`` in the run
    folder: default deny, then these allow rules), or None for a plain fleet."""
    if run_dir is None or not (run_dir / ACCESS_FILE).is_file():
        return None
    text = (run_dir / ACCESS_FILE).read_text(encoding="utf-8")
    acl = json.loads("\n".join(ln for ln in text.splitlines()
                               if not ln.lstrip().startswith("//"))).get("access_control", {})
    rules = {r["id"]: r for r in acl.get("rules", [])}
    subjects = {sub["id"]: sub for sub in acl.get("subjects", [])}
    out: list[dict[str, Any]] = []
    for pol in acl.get("policies", []):
        who = sorted({cn for sid in pol.get("subjects", [])
                      for cn in subjects.get(sid, {}).get("cert_common_names", [])})
        for rid in pol.get("rules", []):
            r = rules.get(rid, {})
            out.append({"identities": who, "permission": r.get("permission", ""),
                        "flows": list(r.get("flows", [])),
                        "messages": list(r.get("messages", [])),
                        "key_exprs": list(r.get("key_exprs", []))})
    return out


def _odometry(st: dict[str, Any]) -> dict[str, Any]:
    """A ROS 2 robot's odometry counters from its last stats event (agents/bases/ros2.py)."""
    if st.get("base") != "ros2":
        return {}
    keys = ("odom_received", "odom_late", "odom_rejected", "odom_stale", "odom_max_gap_s",
            "brakes_sent")
    return {"odometry": {k.removeprefix("odom_"): st.get(k) for k in keys}}


def _link(data: RunRecord) -> dict[str, Any]:
    """The link impairment the fleet was started with (the first ``started`` event's)."""
    for ev in data.events:
        if ev.get("what") == "started":
            det = ev.get("detail", {})
            if det.get("link_delay") or det.get("link_loss"):
                return {"delay_s": det.get("link_delay"), "loss": det.get("link_loss")}
    return {"delay_s": 0.0, "loss": 0.0}


def _events(data: RunRecord) -> list[dict[str, Any]]:
    """The timeline: faults, liveliness changes during the run and the fleet's events."""
    t0 = data.t0 or 0.0
    out: list[dict[str, Any]] = []
    ends = [float(e["detail"].get("t", 0.0)) for e in data.supervisor
            if e.get("what") in ("finished", "stopped")]
    end = min(ends) if ends else float("inf")
    kills = sorted(data.faults, key=lambda f: f.get("t", 0.0))
    for f in kills:
        # a network fault (multi-host drill) says first what it was and where
        keys = ("detail", "host", "process", "pid", "t")
        shown: dict[str, Any] = {k: f[k] for k in keys if k in f} if f.get("host") else f
        out.append({"t": f.get("t", 0.0) - t0, "kind": f"fault:{f.get('signal', '?')}",
                    "robot": f.get("robot"), "detection_ms": None, "detail": shown})
    for lv in data.liveliness:
        rid = lv.get("robot")
        kind = "alive" if lv.get("alive") else "lost"
        det = None
        if kind == "lost":
            prior = [f for f in kills if f.get("robot") == rid and f.get("t", 0) <= lv["t"]]
            if prior and prior[-1].get("signal") in ("KILL", "STOP", "TERM", "INT",
                                                         "PARTITION"):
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


def _reference(sc: Scenario, run_final: float | None, recorded: float,
               rate: float | None = None) -> dict[str, Any]:
    """The reference simulator's final error on the same scenario (at ``rate`` Hz if given,
    else the scenario's), against the run's."""
    duration = max(min(sc.duration, recorded), 1.0)
    res = simulate(sc.definition, sc.trajectory, sc.shape, sc.initial, duration=duration,
                   model=sc.model, gains=sc.gains, limits=sc.limits, lookahead=sc.lookahead,
                   mode="centralized" if sc.centralized else "auto",
                   control_period=1.0 / (rate or sc.rate), knowledge=sc.knowledge,
                   clock_offset=_REFERENCE_CLOCK_OFFSET)
    transient = settled_start(duration)
    sim_final = final_error(res.error, res.t, max(transient, 0.8 * duration))
    root_lags = _root_lags(sc, res, transient)
    diff = None if run_final is None or sim_final is None else abs(run_final - sim_final)
    return {"final_error_sim_m": sim_final, "final_error_run_m": run_final,
            "difference_m": diff, "tolerance_m": REFERENCE_TOLERANCE,
            "within_tolerance": diff is not None and diff <= REFERENCE_TOLERANCE,
            "rate_hz": rate or sc.rate,
            "sim": {"t": res.t.tolist(), "poses": res.poses.tolist(),
                    "error_max": res.error.max(axis=1).tolist()},
            "root_lags": root_lags}


def _root_lags(sc: Scenario, res: SimResult, transient: float) -> list[float | None]:
    """Each robot's motion lag (s) behind the root in the reference simulator, after the
    transient (0 for the root; None for other definitions or when not estimated)."""
    d = sc.definition
    if not isinstance(d, LeadFollower) or res.t.size < 2:
        return [None] * sc.n
    late = res.t >= transient
    y = res.poses[late][:, :, 1]
    hz = 1.0 / float(res.t[1] - res.t[0])
    out: list[float | None] = []
    for j in range(sc.n):
        est = None if j == d.root else motion_lag(y[:, d.root], y[:, j], hz)
        out.append(0.0 if j == d.root else (None if est is None else est.lag_s))
    return out


def write_report(run_dir: Path, scenario: Scenario | None = None) -> dict[str, Any]:
    """Build the report of a run folder and write report.json, report.md and plots.

    Parameters
    ----------
    run_dir : Path
        The run folder (with its recording).
    scenario : Scenario, optional
        The run's scenario; default the one the recording names.

    Returns
    -------
    dict
        What was written to ``report.json``.
    """
    run_dir = Path(run_dir)
    data = load_run(run_dir, scenario)
    rep = build_report(data)
    slim = {k: v for k, v in rep.items() if k != "series"}
    if "reference" in slim:
        slim["reference"] = {k: v for k, v in slim["reference"].items() if k != "sim"}
    (run_dir / "report.json").write_text(json.dumps(slim, indent=2, default=str) + "\n",
                                         encoding="utf-8")
    (run_dir / "report.md").write_text(render_markdown(rep), encoding="utf-8")
    plot_run(run_dir, rep, data)
    return slim
