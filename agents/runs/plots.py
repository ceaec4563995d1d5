"""The PNG plots: of reference-simulator runs, and of a run report.

:func:`plot_reference` draws what ``clusterspace simulate`` and the demo show for the
paper's experiments (paths with formation snapshots, formation error); :func:`plot_run`
draws a run report's ``paths.png``, ``error.png``, ``lag.png`` and ``budget.png``.
matplotlib (the ``plot`` extra) is imported inside the functions only, so importing this
module, or the report that uses it, does not import matplotlib.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from agents.runs.lagplots import plot_budget, plot_lag
from agents.runs.metrics import GRID_HZ, ClockOffset, clock_shift
from agents.scenario.spec import Scenario
from cluster.formation import formation_poses
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField
from cluster.simulator import SimResult

if TYPE_CHECKING:
    from agents.runs.runrecord import RunRecord

__all__ = ["plot_reference", "plot_run", "snapshot_links"]


def snapshot_links(sc: Scenario) -> list[tuple[int, int]]:
    """Robot index pairs drawn in formation snapshots: leader links of a lead-follower tree,
    the edges of a potential field's graph, the outline of the others."""
    d = sc.definition
    if isinstance(d, LeadFollower):
        return [(i, int(p)) for i, p in enumerate(d.parents) if p >= 0]
    if isinstance(d, PotentialField):
        return [(int(a), int(b)) for a, b in d.edges]
    return [(i, (i + 1) % d.n) for i in range(d.n)]


def _clocks(rep: Mapping[str, Any]) -> dict[int, ClockOffset]:
    """The report's clock offsets by robot id (report.json keys them by string)."""
    return {int(k): v for k, v in rep.get("clock_offsets", {}).items()}


def _lag_panel(ax: Any, d: LeadFollower, sc: Scenario, rep: Mapping[str, Any],
               data: RunRecord, colors: list[str]) -> None:
    """Every robot's y(t) less its place in the formation (relative to the root), so that
    the curves would coincide without lag; the lag behind the root in the legend."""
    place = formation_poses(d, np.zeros(3), sc.shape.base)
    t0 = data.t0 or 0.0
    clocks = _clocks(rep)
    for j, (rid, r) in enumerate(zip(sc.ids, rep["robots"], strict=True)):
        shift = clock_shift(clocks, rid)  # (its times on the supervisor's clock)
        rows = [row for row in data.states.get(rid, []) if row["t"] - shift >= t0]
        if not rows:
            continue
        t = np.array([row["t"] - shift - t0 for row in rows])
        y = np.array([row["pose"][1] for row in rows]) - (place[j, 1] - place[d.root, 1])
        lag = r["motion_lag_behind_root_s"]
        label = f"robot {rid} (depth {r['depth']})"
        if j != d.root and lag is not None:
            label += f": {lag:.2f} s behind the root"
            if r["motion_lag_behind_root_first_order_s"] is not None:
                label += f" (first-order {r['motion_lag_behind_root_first_order_s']:.2f} s)"
        ax.plot(t, y, color=colors[j % len(colors)], lw=1.2, label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("y - place in formation (m)")
    ax.set_title("lag along the tree: y(t) shifted onto the root's; a lag is a shift in time")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=min(3, sc.n), fontsize=8,
              frameon=False)


def plot_reference(res: SimResult, sc: Scenario, path: Path, snapshot_every: float = 10.0) -> Path:
    """Write a PNG of the robots' paths (with formation snapshots) and formation error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 7), height_ratios=[2, 1])
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ax.plot(res.ref[:, 0], res.ref[:, 1], color="0.7", lw=0.8, ls=":", label="reference")
    for j, rid in enumerate(sc.ids):
        ax.plot(res.poses[:, j, 0], res.poses[:, j, 1], color=colors[j % len(colors)], lw=1.2,
                label=f"robot {rid}")
    dt = float(res.t[1] - res.t[0]) if res.t.size > 1 else 1.0
    step = max(1, round(snapshot_every / dt))
    links = snapshot_links(sc)
    for k in range(0, res.t.size, step):
        P = res.poses[k, :, :2]
        for a, b in links:
            ax.plot(P[[a, b], 0], P[[a, b], 1], color="0.4", lw=0.6)
        ax.scatter(P[:, 0], P[:, 1], c=[colors[j % len(colors)] for j in range(sc.n)], s=14,
                   zorder=3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{sc.name} ({type(sc.definition).__name__}, {sc.model}): reference simulator")
    ax.legend(loc="upper left", fontsize=8, ncol=4)
    for j, rid in enumerate(sc.ids):
        ax2.plot(res.t, res.error[:, j] * 100, color=colors[j % len(colors)], label=f"robot {rid}")
    ax2.set_yscale("symlog", linthresh=0.1)
    ax2.set_xlabel("t (s)")
    ax2.set_ylabel("formation error (cm)")
    ax2.axhline(1.0, color="r", lw=0.6, ls="--")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(run_dir: Path, rep: Mapping[str, Any], data: RunRecord) -> list[Path]:
    """Write a run report's plots into ``run_dir``.

    ``paths.png``: the robots' paths (run solid, reference dashed) with formation snapshots
    every 10 s, as in the paper's Figs. 9-10 (a trailing follower's link to its leader leans
    back), and for lead-follower runs a second panel with every robot's y(t) less its place
    in the formation, where a lag is the curves' shift in time (annotated with the measured
    lag behind the root); ``error.png``: the worst formation error (cm) over time, with the
    faults and liveliness changes; ``lag.png`` and, for lead-follower runs, ``budget.png``
    (:mod:`agents.runs.lagplots`).

    Parameters
    ----------
    run_dir : Path
        Where the PNG files go.
    rep : mapping
        The report, with its ``series`` (and the reference's ``sim``, if any).
    data : RunRecord
        The run's record (for the paths).

    Returns
    -------
    list of Path
        The files written; none when matplotlib is not installed (the ``plot`` extra).
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # plotting is an optional extra
        return []
    sc = data.scenario
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    ref = rep.get("reference", {}).get("sim")
    lf = sc.definition if isinstance(sc.definition, LeadFollower) else None
    if lf is not None:
        fig, (ax, ay) = plt.subplots(2, 1, figsize=(10, 8), height_ratios=[1.2, 1])
    else:
        fig, ax = plt.subplots(figsize=(10, 4.5))
    t0 = data.t0 or 0.0
    clocks = _clocks(rep)
    for j, rid in enumerate(sc.ids):
        rows = data.states.get(rid, [])
        if rows:
            shift = clock_shift(clocks, rid)
            P = np.array([r["pose"] for r in rows if r["t"] - shift >= t0] or [[0, 0, 0]])
            ax.plot(P[:, 0], P[:, 1], color=colors[j % len(colors)], lw=1.2,
                    label=f"robot {rid}")
        if ref:
            S = np.array(ref["poses"])[:, j]
            ax.plot(S[:, 0], S[:, 1], color=colors[j % len(colors)], lw=0.8, ls="--")
    for ts in np.arange(0.0, len(rep["series"]["t"]) / GRID_HZ, 10.0):
        pts = []
        for rid in sc.ids:
            rows = data.states.get(rid, [])
            k = np.searchsorted([r["t"] for r in rows], t0 + ts + clock_shift(clocks, rid))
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
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    if lf is not None:
        _lag_panel(ay, lf, sc, rep, data, colors)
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

    out = [run_dir / "paths.png", run_dir / "error.png", plot_lag(plt, run_dir, rep)]
    budget = plot_budget(plt, run_dir, rep)
    return out if budget is None else [*out, budget]
