"""The lag plots of a run report: ``lag.png`` (lag behind the root and per hop against depth,
with intervals and the predicted lines; information age on axes of its own) and
``budget.png`` (each hop's lag budget as stacked bars, per hop and summed behind the root,
beside the measured lag). Called by :func:`agents.runs.plots.plot_run` with matplotlib's
``pyplot`` already imported.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["BUDGET_PARTS", "path_parts", "plot_budget", "plot_lag"]

#: The budget's parts as stacked (``report.json`` key, label, colour), bottom first.
BUDGET_PARTS = (("transport_s", "transport", "C0"), ("compute_s", "compute", "C1"),
                ("sensing_s", "sensing and hold", "C2"),
                ("control_law_s", "control law (predicted)", "C3"))


def _err(r: Mapping[str, Any], key: str) -> tuple[float, float, float]:
    """A lag (s) and the distances to its interval's ends (NaN when unknown)."""
    v, ci = r.get(key + "_s"), r.get(key + "_ci_s")
    if v is None:
        return np.nan, 0.0, 0.0
    if ci is None:
        return float(v), 0.0, 0.0
    return float(v), max(float(v) - ci[0], 0.0), max(ci[1] - float(v), 0.0)


def _integer_depths(ax: Any, depths: Sequence[int]) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if depths:
        ax.set_xlim(min(depths) - 0.4, max(depths) + 0.4)


def _below(ax: Any) -> None:
    """The axes' legend under them, clear of the data."""
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, fontsize=8,
              frameon=False)


def plot_lag(plt: Any, run_dir: Path, rep: Mapping[str, Any]) -> Path:
    """Write ``lag.png``: lag behind the root, per-hop lag and information age by depth."""
    robots = sorted(rep["robots"], key=lambda r: (r["depth"], r["id"]))
    depth = [int(r["depth"]) for r in robots]
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(14, 4.6), layout="constrained")
    # behind the root: measured with its interval, reference, first-order line
    v, lo, hi = np.array([_err(r, "motion_lag_behind_root") for r in robots]).T.reshape(3, -1)
    a1.errorbar(depth, v, yerr=[lo, hi], fmt="o", capsize=4, color="C0", label="run (95% CI)")
    ref = [np.nan if r["motion_lag_behind_root_reference_s"] is None
           else r["motion_lag_behind_root_reference_s"] for r in robots]
    a1.plot(depth, ref, "x", ms=8, color="C2", label="reference simulator")
    hop = rep.get("follower_knowledge", {}).get("first_order_hop_lag_s")
    if hop is not None and depth:
        d = np.arange(0, max(depth) + 1)
        a1.plot(d, d * hop, "--", color="0.4", lw=1, label=f"first order: {hop:.3f} s x depth")
    a1.set_title("lag behind the root")
    a1.set_ylabel("motion lag (s)")
    # per hop: behind its leader (the root's: behind the reference)
    hop_rows = [r for r in robots if r["depth"] > 0]
    hd = [int(r["depth"]) for r in hop_rows]
    if hop_rows:
        v, lo, hi = np.array([_err(r, "motion_lag") for r in hop_rows]).T.reshape(3, -1)
        a2.errorbar(hd, v, yerr=[lo, hi], fmt="s", capsize=4, color="C1",
                    label="run (95% CI)")
        budget = [np.nan if not r.get("lag_budget") or r["lag_budget"]["sum_s"] is None
                  else r["lag_budget"]["sum_s"] for r in hop_rows]
        a2.plot(hd, budget, "_", ms=16, mew=2, color="C3", label="sum of the budget's parts")
        refhop = [np.nan if not r.get("lag_budget") or r["lag_budget"]["reference_hop_s"] is None
                  else r["lag_budget"]["reference_hop_s"] for r in hop_rows]
        a2.plot(hd, refhop, "x", ms=8, color="C2", label="reference simulator")
        if hop is not None:
            a2.axhline(hop, ls="--", color="0.4", lw=1, label=f"first order: {hop:.3f} s")
    a2.set_title("lag each hop adds (behind its leader)")
    a2.set_ylabel("motion lag (s)")
    # information age, on its own axes
    for q, mark in (("p50", "o-"), ("p95", "^:")):
        a3.plot(depth, [np.nan if r["info_age_ms"][q] is None else r["info_age_ms"][q]
                        for r in robots], mark, label=f"information age {q}")
    a3.set_title("information age (send time - root's origin)")
    a3.set_ylabel("age (ms)")
    for ax, dd in ((a1, depth), (a2, hd or [1]), (a3, depth)):
        _integer_depths(ax, dd)
        ax.set_xlabel("depth in leader tree")
        ax.grid(alpha=0.3)
        _below(ax)
    fig.savefig(run_dir / "lag.png", dpi=110)
    plt.close(fig)
    return run_dir / "lag.png"


def path_parts(robots: Sequence[Mapping[str, Any]], rid: int) -> dict[str, float] | None:
    """Each budget part (s) summed along the leaders from ``rid`` up to the root; None when
    a part on the way is unknown or the path does not reach the root."""
    by_id = {int(r["id"]): r for r in robots}
    total = {k: 0.0 for k, _, _ in BUDGET_PARTS}
    cur, seen = rid, set()
    while cur in by_id and cur not in seen:
        seen.add(cur)
        r = by_id[cur]
        b = r.get("lag_budget")
        if b is None:
            return total if int(r["depth"]) == 0 else None
        if any(b[k] is None for k in total):
            return None
        for k in total:
            total[k] += float(b[k])
        cur = int(r["leader"])
    return None


def plot_budget(plt: Any, run_dir: Path, rep: Mapping[str, Any]) -> Path | None:
    """Write ``budget.png``: each follower's lag budget as stacked bars, for its hop and
    summed behind the root, with the measured lag and its interval; None (no file) when no
    robot has a budget."""
    rows = sorted((r for r in rep["robots"] if r.get("lag_budget")),
                  key=lambda r: (r["depth"], r["id"]))
    if not rows:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), layout="constrained")
    x = np.arange(len(rows))
    names = [f"robot {r['id']}\n(depth {r['depth']})" for r in rows]
    for ax, behind_root in zip(axes, (False, True), strict=True):
        parts = [path_parts(rep["robots"], int(r["id"])) if behind_root
                 else r["lag_budget"] for r in rows]
        bottom = np.zeros(len(rows))
        for key, label, color in BUDGET_PARTS:
            h = np.array([np.nan if p is None or p[key] is None else float(p[key])
                          for p in parts])
            ax.bar(x, np.nan_to_num(h), 0.6, bottom=bottom, color=color, label=label)
            bottom += np.nan_to_num(h)
        key = "motion_lag_behind_root" if behind_root else "motion_lag"
        v, lo, hi = np.array([_err(r, key) for r in rows]).T.reshape(3, -1)
        ax.errorbar(x, v, yerr=[lo, hi], fmt="D", color="k", ms=5, capsize=5,
                    label="measured (95% CI)")
        for k, (top, p) in enumerate(zip(bottom, parts, strict=True)):
            text = "parts unknown" if p is None else f"sum {top:.3f} s"
            if np.isfinite(v[k]):
                text += f"\nmeasured {v[k]:.3f} s"
            ax.annotate(text, (x[k], np.nanmax([top, v[k] if np.isfinite(v[k]) else 0.0])),
                        xytext=(0, 6), textcoords="offset points", ha="center", fontsize=8)
        ax.set_xticks(x, names)
        ax.set_ylabel("lag (s)")
        ax.set_ylim(0, max(float(np.nanmax(np.append(bottom, v))) * 1.25, 1e-3))
        ax.set_title("behind the root: the hops' budgets summed" if behind_root
                     else "each hop's budget, behind its leader")
        ax.grid(axis="y", alpha=0.3)
        _below(ax)
    fig.savefig(run_dir / "budget.png", dpi=110)
    plt.close(fig)
    return run_dir / "budget.png"
