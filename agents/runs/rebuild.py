"""``clusterspace report``: rebuild a run's report from its recording."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from agents.runs.report import write_report
from agents.runs.rundir import REPORT_MD

__all__ = ["add_parser", "run"]


def add_parser(sub: Any) -> None:
    """The ``clusterspace report`` subcommand."""
    p = sub.add_parser("report", help="rebuild a run's report from its recording")
    p.add_argument("run_dir", type=Path)
    p.set_defaults(run=run)


def run(ns: argparse.Namespace) -> int:
    """Write ``report.md`` and ``report.json`` of the run folder again."""
    rep = write_report(ns.run_dir)
    print(f"report written to {ns.run_dir / REPORT_MD} "
          f"({len(rep['robots'])} robots, {len(rep['events'])} events)")
    return 0
