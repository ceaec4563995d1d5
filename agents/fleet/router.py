"""``clusterspace router``: a Zenoh router for fleets across machines, run as a service, with
Zenoh's pools sized for a router (:data:`transport.config.ROUTER_RUNTIME`)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from typing import Any

from agents.core.flags import own_settings
from agents.core.service import Service, run_service
from transport.access import rules_problem
from transport.bridge import Node
from transport.config import SessionSettings, use_router_runtime
from transport.flags import add_session_args

__all__ = ["Router", "add_parser", "run"]


class Router(Service):
    """A Zenoh router that runs until it is stopped."""

    name = "router"

    def __init__(self, settings: SessionSettings) -> None:
        super().__init__()
        self.settings = replace(settings, mode="router")

    async def main(self) -> None:
        async with Node(self.settings, name="router") as node:
            print(f"zenoh router {node.zid} listening on {list(self.settings.listen)}",
                  flush=True)
            await self.wait_stopped()


def add_parser(sub: Any) -> None:
    """The ``clusterspace router`` subcommand."""
    p = sub.add_parser("router", help="run a Zenoh router for fleets across machines")
    add_session_args(p)
    p.add_argument("--allow-any-certificate", action="store_true",
                   help="with --secure but no access rules: let any certificate of the CA put "
                        "and subscribe anything (without it such a router is refused)")
    p.set_defaults(run=run)


def run(ns: argparse.Namespace) -> int:
    """Run the router until it is stopped."""
    if ns.mode is None and ns.secure is not None:
        ns.mode = "router"
    settings = own_settings(ns, "router")
    problem = rules_problem(settings.config_file) if settings.secure is not None else ""
    if problem and not ns.allow_any_certificate:
        print(f"clusterspace router: --secure without access rules ({problem}): give --config "
              "DIR/access.json5 from `clusterspace keys`, or --allow-any-certificate to let "
              "any certificate of the CA put and subscribe anything", file=sys.stderr)
        return 2
    if problem:
        print(f"clusterspace router: warning: --allow-any-certificate ({problem}): any "
              "certificate of the CA may put and subscribe anything", file=sys.stderr)
    use_router_runtime()  # before the session opens (agents.robot.main does the same)
    return run_service(Router(settings))
