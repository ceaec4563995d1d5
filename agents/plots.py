"""Plots of reference-simulator runs (paths with formation snapshots, formation error).

Run reports draw their own plots (:mod:`agents.report`); this module draws what
``clusterspace simulate`` and the demo show for the paper's experiments.
"""

from __future__ import annotations

from pathlib import Path

from agents.scenario import Scenario
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField
from cluster.simulator import SimResult

__all__ = ["plot_reference", "snapshot_links"]


def snapshot_links(sc: Scenario) -> list[tuple[int, int]]:
    """Robot index pairs drawn in formation snapshots: leader links of a lead-follower tree,
    the edges of a potential field's graph, the outline of the others."""
    d = sc.definition
    if isinstance(d, LeadFollower):
        return [(i, int(p)) for i, p in enumerate(d.parents) if p >= 0]
    if isinstance(d, PotentialField):
        return [(int(a), int(b)) for a, b in d.edges]
    return [(i, (i + 1) % d.n) for i in range(d.n)]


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
