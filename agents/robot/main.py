"""``clusterspace agent``: one robot agent's command, and its entry point in a forked agent.

The fork server (:mod:`agents.fleet.spawner`) imports this module, not the whole command line,
and calls :func:`main` in each forked agent.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import Any

from agents.core.command import main_of
from agents.core.flags import control_arg, own_settings, rate_arg, scenario_arg
from agents.core.service import run_service
from agents.robot.agent import RobotAgent
from agents.robot.link import add_link_args, link_from_args
from agents.scenario.catalog import resolve_scenario
from transport.config import use_small_runtime
from transport.flags import add_session_args
from transport.security import robot_identity

__all__ = ["add_parser", "main", "run"]


def add_parser(sub: Any) -> None:
    """The ``clusterspace agent`` subcommand."""
    p = sub.add_parser("agent", help="run one robot agent")
    scenario_arg(p)
    p.add_argument("--id", type=int, required=True, help="robot id")
    control_arg(p)
    rate_arg(p)
    add_link_args(p)
    p.add_argument("--rejoin", action="store_true",
                   help="restarted into a running fleet: take its place, then rejoin")
    timing = p.add_mutually_exclusive_group()
    timing.add_argument("--phase-lock", dest="timing", action="store_const", const="locked",
                        help="periodic followers tick just after their leader's state is due "
                             "(the default)")
    timing.add_argument("--free-run", dest="timing", action="store_const", const="free",
                        help="periodic followers run their own free-running loop")
    p.add_argument("--nice", type=_niceness, default=0, metavar="N",
                   help="run at this niceness (0..19, default 0): a large fleet's launcher "
                        "starts its agents below the router and the supervisor, which serve "
                        "them all")
    p.set_defaults(timing="locked", run=run)
    add_session_args(p)


def _niceness(text: str) -> int:
    """An argparse type: a niceness 0..19."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a niceness 0..19, got {text!r}") from None
    if not 0 <= value <= 19:
        raise argparse.ArgumentTypeError(f"expected a niceness 0..19, got {value}")
    return value


def run(ns: argparse.Namespace) -> int:
    """Run robot ``--id`` of the scenario until it is stopped."""
    if ns.nice:
        os.nice(ns.nice)  # before any thread starts: Zenoh's threads inherit it
    sc = resolve_scenario(ns.scenario)
    sc.index_of(ns.id)
    settings = own_settings(ns, robot_identity(ns.id) if ns.id >= 0 else "observer", sc)
    link = link_from_args(ns)
    use_small_runtime()  # a robot is a small process (before its session opens)
    return run_service(RobotAgent(sc, ns.id, settings, control_mode=ns.control, rate=ns.rate,
                                  link=link, rejoin=ns.rejoin, timing=ns.timing),
                       fast_exit=True)


def main(argv: Sequence[str] | None = None) -> int:
    """The agent's entry point: ``agent ...`` arguments only."""
    return main_of([add_parser], sys.argv[1:] if argv is None else argv)
