"""The ``clusterspace`` command line: the table of its commands.

Each command is a module with ``add_parser(subparsers)`` and ``run(args) -> int``
(:mod:`agents.core.command`). Every command that talks to a fleet takes the same Zenoh flags
(``--connect``, ``--listen``, ``--mode``, ``--config``, ``--lease-ms``, ``--secure DIR``). Bad
scenarios and bad arguments exit with status 2 and a message naming the file, key or flag.

A secure session (``--secure DIR``, or ``[security] dir`` in the scenario) shows the
certificate of its command's identity: ``agent`` is ``robot<ID>``, ``controller``,
``supervisor`` and ``router`` are themselves, ``inject`` is the ``operator`` (who may put on
``inject`` only, for the supervisor to check) and anything else that only reads (``run``
following its fleet) is the read-only ``observer``. ``--identity`` overrides it.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from agents import controller, supervisor
from agents.bases import standin
from agents.core.command import AddParser, build_parser, main_of
from agents.fleet import certs, control, drill, inject, router
from agents.fleet import run as run_cmd
from agents.fleet.flags import secure_argv
from agents.robot import main as agent_cmd
from agents.runs import rebuild, reference
from agents.scenario import catalog
from agents.views import foxglove, top

__all__ = ["COMMANDS", "main", "parser"]

#: Every command's ``add_parser``, in the order ``clusterspace --help`` lists them.
COMMANDS: tuple[AddParser, ...] = (
    run_cmd.add_parser,         # run: a whole fleet on this machine, then its report
    agent_cmd.add_parser,       # agent: one robot agent
    standin.add_parser,         # ros2-sim-robot: a stand-in ROS 2 robot
    controller.add_parser,      # controller: the centralized cluster controller
    supervisor.add_parser,      # supervisor: trajectory, recording, report
    inject.add_parser,          # inject: change a running fleet's trajectory or shape
    rebuild.add_parser,         # report: rebuild a run's report
    reference.add_parser,       # simulate: the reference simulator
    router.add_parser,          # router: a Zenoh router
    certs.add_parser,           # keys: a fleet's CA and certificates
    catalog.add_parser,         # scenarios: list and check the shipped scenarios
    drill.add_parser,           # hosts: a fleet on three namespace hosts, with faults
    foxglove.add_parser,        # view: serve a running fleet to Foxglove
    top.add_parser,             # top: a running fleet in the terminal
    control.add_parser,         # fleet start|kill|restart|stop: a background fleet
)

_DESCRIPTION = ("clusterspace: cluster space control of multi-robot formations, run as "
                "distributed agents over Zenoh")


def parser() -> argparse.ArgumentParser:
    """The argument parser of every command (for documentation and tests)."""
    return build_parser(COMMANDS, description=_DESCRIPTION)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``clusterspace`` command."""
    return main_of(COMMANDS, sys.argv[1:] if argv is None else argv, rewrite=secure_argv,
                   description=_DESCRIPTION)


if __name__ == "__main__":
    sys.exit(main())
