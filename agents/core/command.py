"""How a ``clusterspace`` command is made: a module with ``add_parser`` and ``run``, and the
entry point that parses the arguments, runs the command and turns a usage error into exit 2.

Every command module has ``add_parser(subparsers)``, which adds its subcommand and sets
``run`` as its default, and ``run(args) -> int``. :func:`main_of` builds one parser of the
``add_parser`` functions it is given: :mod:`agents.cli` gives it every command's; a forked
agent (:mod:`agents.robot.main`) gives it only its own.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any

from agents.core.errors import UsageError
from cluster.exceptions import SpecificationError
from transport.exceptions import ConfigError
from transport.security import KeysError

__all__ = ["EXIT_USAGE", "USAGE_ERRORS", "AddParser", "build_parser", "main_of"]

#: Exit status of a bad scenario, flag or run folder.
EXIT_USAGE = 2

#: What a command raises for bad input: the message names the file, key or flag
#: (:class:`~agents.scenario.errors.ScenarioError` is a SpecificationError,
#: :class:`~agents.runs.rundir.RunDirError` a UsageError).
USAGE_ERRORS: tuple[type[Exception], ...] = (SpecificationError, ConfigError, KeysError,
                                             UsageError, FileNotFoundError)


#: A command module's ``add_parser``: adds its subcommand(s) to ``ArgumentParser.add_subparsers()``.
AddParser = Callable[[Any], None]


def build_parser(commands: Sequence[AddParser], prog: str = "clusterspace",
                 description: str | None = None) -> argparse.ArgumentParser:
    """One parser with the subcommands ``commands`` add, in their order."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    sub = ap.add_subparsers(dest="command", required=True)
    for add in commands:
        add(sub)
    return ap


def main_of(commands: Sequence[AddParser], argv: Sequence[str],
            rewrite: Callable[[list[str]], list[str]] | None = None,
            description: str | None = None) -> int:
    """Parse ``argv`` with the commands of ``modules`` and run the one named.

    Parameters
    ----------
    commands : sequence of AddParser
        The command modules' ``add_parser`` functions.
    argv : sequence of str
        The arguments, without the program name.
    rewrite : callable, optional
        Applied to ``argv`` before parsing (the fleet commands' bare ``--secure``).
    description : str, optional
        The parser's description.

    Returns
    -------
    int
        The command's exit status; :data:`EXIT_USAGE` after a usage error, printed as
        ``clusterspace COMMAND: message`` on stderr.
    """
    args = list(argv) if rewrite is None else rewrite(list(argv))
    ns = build_parser(commands, description=description).parse_args(args)
    run: Callable[[argparse.Namespace], int] = ns.run
    try:
        return run(ns)
    except USAGE_ERRORS as exc:
        print(f"clusterspace {ns.command}: {exc}", file=sys.stderr)
        return EXIT_USAGE
