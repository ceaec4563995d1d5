"""``clusterspace simulate``: a scenario in the reference simulator (zero delay), its plot and
its worst settled formation error."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from agents.core.flags import scenario_arg
from agents.runs.metrics import settled_start
from agents.runs.plots import plot_reference
from agents.scenario.catalog import resolve_scenario
from cluster.simulator import simulate

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """The ``clusterspace simulate`` subcommand."""
    p = sub.add_parser("simulate", help="reference simulator (zero delay): plots and errors")
    scenario_arg(p, positional=True)
    p.add_argument("--out", type=Path, default=Path("runs/reference"))
    p.add_argument("--model", choices=["holonomic", "diffdrive"])
    p.add_argument("--duration", type=float)
    p.set_defaults(run=run)


def run(ns: argparse.Namespace) -> int:
    """Simulate the scenario, plot it and print its worst settled formation error."""
    sc = resolve_scenario(ns.scenario)
    model = ns.model or sc.model
    duration = ns.duration or sc.duration
    res = simulate(sc.definition, sc.trajectory, sc.shape, sc.initial, duration=duration,
                   model=model, gains=sc.gains, limits=sc.limits, lookahead=sc.lookahead,
                   mode="centralized" if sc.centralized else "auto",
                   control_period=1.0 / sc.rate, knowledge=sc.knowledge)
    ns.out.mkdir(parents=True, exist_ok=True)
    png = plot_reference(res, sc, ns.out / f"{sc.name}-{model}.png")
    after = settled_start(duration)
    print(f"{sc.name} ({model}): worst formation error after {after:g} s: "
          f"{res.settled_error(after) * 100:.2f} cm; plot: {png}")
    return 0
