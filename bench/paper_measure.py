"""The paper benchmark's measures of a finished run: traffic, hops, lags, error, kill drills.

:class:`Run` is one finished ``clusterspace run`` as ``bench/paper.py`` keeps it (folder,
report, recording, CPU samples); :func:`traffic`, :func:`hops`, :func:`lags`,
:func:`formation` and :func:`drill` turn it into the numbers of docs/results.md, :func:`laws`
runs the two potential-field laws in the reference simulator, :func:`spread` prints a few
numbers as ``median [min, max]``.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.runs.runrecord import RunRecord
from agents.scenario.spec import Scenario
from bench._common import fmt
from bench.robustness import travelled
from cluster.formation import effective_tree
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField
from cluster.simulator import simulate
from cluster.trajectory import ShapeSchedule, StillTrajectory
from transport.codec import encode, encode_state
from transport.messages import Command, Provenance, State

__all__ = [
    "KILLED",
    "Run",
    "agree",
    "drill",
    "formation",
    "hops",
    "lags",
    "laws",
    "spread",
    "survivor_error",
    "traffic",
]

#: The robot every kill drill kills.
KILLED = 2


@dataclass
class Run:
    """One finished run: its folder, report, record and CPU samples."""

    run_dir: Path
    report: dict[str, Any]
    data: RunRecord
    cpu: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    kill_t: float | None = None
    wall_s: float = 0.0


# ------------------------------------------------------------------------------- measures
def _state_bytes(data: RunRecord) -> float:
    """Mean wire size (bytes) of the recorded states, re-encoded."""
    sizes = []
    for rows in data.states.values():
        for s in rows[:: max(1, len(rows) // 50)]:
            src = s["src"]
            st = State(id=s["id"], seq=s["seq"], t=s["t"], pose=tuple(s["pose"]),  # type: ignore[arg-type]
                       vel=tuple(s["vel"]),  # type: ignore[arg-type]
                       src=None if src is None else Provenance(src["leader"], src["leader_seq"],
                                                               src["origin"]),
                       role=s["role"])
            sizes.append(len(encode_state(st)))
    return statistics.fmean(sizes) if sizes else math.nan


def _command_bytes() -> int:
    return len(encode(Command(id=3, seq=12345, t=time.time(), vel=(0.31, -0.12, 0.05),
                              origin=time.time())))


def _stats_rates(data: RunRecord, t_from: float) -> dict[str, tuple[float, float]]:
    """(sent/s, received/s) per process from its stats events after ``t_from`` (epoch)."""
    by: dict[str, list[tuple[float, float, float]]] = {}
    for e in data.events:
        if e["what"] != "stats" or e["t"] < t_from:
            continue
        name = "controller" if e["robot"] is None else f"agent{e['robot']}"
        d = e["detail"]
        by.setdefault(name, []).append((e["t"], float(d.get("sent", 0)),
                                        float(d.get("received", 0))))
    out = {}
    for name, rows in by.items():
        if len(rows) >= 2 and rows[-1][0] > rows[0][0]:
            dt = rows[-1][0] - rows[0][0]
            out[name] = ((rows[-1][1] - rows[0][1]) / dt, (rows[-1][2] - rows[0][2]) / dt)
    return out


def _cpu_window(samples: list[tuple[float, float]], t_from: float) -> tuple[float, float]:
    """(CPU seconds, wall seconds) between the first sample after ``t_from`` and the last."""
    xs = [s for s in samples if s[0] >= t_from]
    if len(xs) < 2:
        return math.nan, math.nan
    return xs[-1][1] - xs[0][1], xs[-1][0] - xs[0][0]


def traffic(sc: Scenario, r: Run) -> dict[str, Any]:
    """Subscriptions, messages, bytes and CPU of one run."""
    d = sc.definition
    deps = d.dependencies()
    central = not d.is_distributed()
    subs = [len(deps[i] - {i}) for i in range(d.n)]
    t0 = r.data.t0 or 0.0
    t_from = t0 + float(r.report.get("transient_s") or 0.0)
    rates = _stats_rates(r.data, t_from)
    sb, cb = _state_bytes(r.data), _command_bytes()
    msgs, byts = {}, {}
    for name, (sent, recv) in rates.items():
        size_out = cb if name == "controller" else sb
        size_in = sb
        msgs[name] = sent + recv
        byts[name] = sent * size_out + recv * size_in
    total_msgs = sum(s for s, _ in rates.values())
    total_bytes = sum(s * (cb if n == "controller" else sb) for n, (s, _) in rates.items())
    busiest = max(msgs, key=lambda n: msgs[n]) if msgs else None
    per_step = []
    for i, rid in enumerate(sc.ids):
        name = f"agent{rid}"
        cpu_s, _ = _cpu_window(r.cpu.get(name, []), t_from)
        sent = rates.get(name, (math.nan, 0.0))[0]
        _, wall = _cpu_window(r.cpu.get(name, []), t_from)
        if sent and sent > 0 and not math.isnan(cpu_s):
            per_step.append(cpu_s / (sent * wall) * 1000.0)
        del i
    ctl = math.nan
    if "controller" in r.cpu and "controller" in rates:
        cpu_s, wall = _cpu_window(r.cpu["controller"], t_from)
        steps = rates["controller"][0] / max(1, sc.n)  # one command per robot per step
        if steps > 0 and wall > 0:
            ctl = cpu_s / (steps * wall) * 1000.0
    return {
        "density": d.sparsity().density(), "central": central,
        "subs_robot": (min(subs), max(subs)) if not central else (0, 0),
        "subs_busiest": sc.n if central else max(subs),
        "msgs_total": total_msgs, "bytes_total": total_bytes,
        "busiest": busiest, "msgs_busiest": msgs.get(busiest, math.nan) if busiest else math.nan,
        "bytes_busiest": byts.get(busiest, math.nan) if busiest else math.nan,
        "cpu_step_ms": per_step, "cpu_controller_ms": ctl,
    }


def hops(rep: dict[str, Any]) -> tuple[float, float]:
    """Information age per hop (ms): median of the robots' p50, largest p99."""
    hop = [r["hop_latency_ms"] for r in rep["robots"]]
    p50 = [h["p50"] for h in hop if h["p50"] is not None]
    p99 = [h["p99"] for h in hop if h["p99"] is not None]
    return (statistics.median(p50) if p50 else math.nan, max(p99) if p99 else math.nan)


def lags(rep: dict[str, Any]) -> list[dict[str, Any]]:
    """Each follower's motion lag (s) from a report: behind its leader and behind the root,
    with the 95% intervals, the window, the flags and the first-order prediction."""
    out = []
    for r in rep["robots"]:
        if not r.get("depth"):
            continue
        out.append({"id": r["id"], "depth": r["depth"], "lag": r.get("motion_lag_s"),
                    "ci": r.get("motion_lag_ci_s"), "root": r.get("motion_lag_behind_root_s"),
                    "root_ci": r.get("motion_lag_behind_root_ci_s"),
                    "window": r.get("motion_lag_window_s"),
                    "flag": bool(r.get("motion_lag_at_edge") or r.get("motion_lag_short")
                                 or r.get("motion_lag_behind_root_at_edge")),
                    "first_order": r.get("motion_lag_first_order_s"),
                    "reference": r.get("motion_lag_behind_root_reference_s")})
    return out


def agree(a: dict[str, Any], b: dict[str, Any], rel: float = 0.03) -> tuple[float, bool, bool]:
    """Two estimates of one follower's lag behind its leader (:func:`lags` entries): their
    relative difference (of ``b``'s lag), whether it is within ``rel``, whether the two 95%
    intervals overlap."""
    la, lb = a.get("lag"), b.get("lag")
    if la is None or lb is None or not lb:
        return math.nan, False, False
    diff = abs(la - lb) / abs(lb)
    ca, cb = a.get("ci"), b.get("ci")
    overlap = bool(ca and cb and None not in (*ca, *cb) and ca[0] <= cb[1] and cb[0] <= ca[1])
    return diff, diff <= rel, overlap


def formation(rep: dict[str, Any]) -> tuple[float, float]:
    """Formation error over the robots (cm): RMS of their RMS, largest max."""
    fe = [r["formation_error_m"] for r in rep["robots"]]
    rms = [f["rms"] for f in fe if f["rms"] is not None]
    mx = [f["max"] for f in fe if f["max"] is not None]
    return (100 * math.sqrt(statistics.fmean([x * x for x in rms])) if rms else math.nan,
            100 * max(mx) if mx else math.nan)


def drill(sc: Scenario, r: Run) -> dict[str, Any]:
    """Detection (ms), survivors' travel after detection (m) and their error after (cm)."""
    data = r.data
    t_kill = r.kill_t if r.kill_t is not None else math.nan
    lost = [lv["t"] for lv in data.liveliness
            if lv.get("robot") == KILLED and not lv.get("alive") and lv["t"] >= t_kill]
    t_det = min(lost) if lost else math.nan
    survivors = [rid for rid in sc.ids if rid != KILLED]
    end = max((float(s["t"]) for rid in survivors for s in data.states.get(rid, [])[-1:]),
              default=t_det)
    span = max(1.0, end - t_det - 1.0)
    moved = min(travelled(data.states.get(rid, []), t_det + 1.0, t_det + 1.0 + span)  # type: ignore[arg-type]
                for rid in survivors)
    err = survivor_error(sc, data, t_det + 3.0)
    return {"detect_ms": (t_det - t_kill) * 1000.0, "moved_m": moved, "speed": moved / span,
            "err_cm": err * 100 if err is not None else None}


def survivor_error(sc: Scenario, data: RunRecord, after: float) -> float | None:
    """Survivors' largest formation error (m) over their states sent after ``after``: their
    blocks in the repaired tree (lead-follower) or the edges between survivors (potential
    fields); None for centralized clusters (their variables need every robot)."""
    d = sc.definition
    live = [i for i, rid in enumerate(sc.ids) if rid != KILLED]
    worst = 0.0
    tree = None
    offsets: dict[int, tuple[int, np.ndarray | None]] = {}
    if isinstance(d, LeadFollower):  # the repaired tree's slots (bearing direction, body)
        tree = effective_tree(d, sc.shape.base, live)
        for j in live:
            lead = tree.leader_of(j)
            if lead is not None:
                offsets[j] = (lead, None)
    elif isinstance(d, PotentialField) and d.metric == "vector":
        ed, _ = d.split_shape(sc.shape.base)
        for e, (a, b) in enumerate(d.edges.tolist()):
            if a in live and b in live:
                offsets[b] = (a, ed[e])
    else:
        return None
    for j, (lead, off) in offsets.items():
        mine, theirs = data.states.get(sc.ids[j], []), data.states.get(sc.ids[lead], [])
        lt = np.array([float(s["t"]) for s in theirs])
        for s in mine:
            ts = float(s["t"])
            k = int(np.searchsorted(lt, ts)) - 1
            if ts < after or k < 0:
                continue
            L = theirs[k]
            lead_now = np.array(L["pose"]) + np.array(L["vel"]) * (ts - float(L["t"]))
            if off is None:
                assert tree is not None
                target = tree.slot(j, lead_now)
            else:
                target = lead_now[:2] + off
            worst = max(worst, float(np.hypot(*(np.array(s["pose"][:2]) - target))))
    return worst


def laws(seeds: Sequence[int]) -> dict[str, list[dict[str, float]]]:
    """Both potential-field laws on Fig. 11's tree (simulator), from one perturbed start per
    seed (each robot moved by up to 0.6 m in x and y): per law and seed the slowest mode
    (1/s), the decay rate fitted to log(error) below 5 % of the start and the times to 1/e,
    1 % and 0.01 %."""
    shape = {"x1_2": -1.0, "y1_2": -1.5, "x1_3": 1.0, "y1_3": -1.5, "gx1_0": 0.0, "gy1_0": 0.0}
    rows: dict[str, list[dict[str, float]]] = {}
    for gradient, seed in ((g, k) for g in ("robot", "cluster") for k in seeds):
        D = PotentialField(3, [(0, 1), (0, 2)], [(0, 0)], gradient=gradient)  # type: ignore[arg-type]
        ref = np.zeros(3)
        V = D.leader_points(ref)
        c_des = D.desired(ref, np.zeros(3), shape)[0]
        P = D.invkin(c_des, V).reshape(3, 3)
        P[:, :2] += np.random.default_rng(seed).uniform(-0.6, 0.6, (3, 2))
        res = simulate(D, StillTrajectory(), ShapeSchedule(shape), P, duration=40.0,
                       control_period=0.05)
        err = np.array([np.linalg.norm(D.error(c_des, D.kin(p.reshape(-1), V))[: D.m - D.n])
                        for p in res.poses])
        e0 = err[0]

        def settle(frac: float, err: np.ndarray = err, e0: float = e0,
                   t: np.ndarray = res.t) -> float:
            k = np.flatnonzero(err > frac * e0)
            return float(t[min(k[-1] + 1, len(t) - 1)]) if k.size else 0.0

        win = (err < 0.05 * e0) & (err > 1e-9 * e0)
        rate = float(-np.polyfit(res.t[win], np.log(err[win]), 1)[0]) if win.sum() > 5 else math.nan
        J = D.jacobian(P.reshape(-1), V)[: D.m - D.n][:, np.r_[0:2, 3:5, 6:8]]
        modes = np.linalg.eigvalsh(J @ J.T) if gradient == "robot" else np.ones(D.m - D.n)
        rows.setdefault(gradient, []).append(
            {"mode": float(modes.min()), "rate": rate, "e": settle(1 / math.e),
             "1%": settle(0.01), "0.01%": settle(1e-4)})
    return rows


def spread(xs: Sequence[float], digits: int = 1) -> str:
    """``median [min, max]`` of a few numbers."""
    ys = [x for x in xs if x is not None and not math.isnan(x)]
    if not ys:
        return "-"
    if len(ys) == 1:
        return fmt(ys[0], digits)
    return f"{fmt(statistics.median(ys), digits)} [{fmt(min(ys), digits)}, {fmt(max(ys), digits)}]"
