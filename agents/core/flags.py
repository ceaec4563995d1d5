"""Command-line flags that several ``clusterspace`` commands take, each defined once here, and
the session settings of one process built from them."""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import TYPE_CHECKING

from transport.config import SessionSettings
from transport.flags import settings_from_args

if TYPE_CHECKING:
    from agents.scenario.spec import Scenario

__all__ = ["control_arg", "own_settings", "port", "rate_arg", "scenario_arg",
           "with_scenario_security"]

_SCENARIO_HELP = ("scenario: a .toml file, a shipped name (paper_chain, ...) or "
                  "chain:N/star:N/potential:N")


def scenario_arg(p: argparse.ArgumentParser, positional: bool = False) -> None:
    """The scenario: a positional ``scenario``, or ``--scenario`` (required)."""
    if positional:
        p.add_argument("scenario", help=_SCENARIO_HELP)
    else:
        p.add_argument("--scenario", required=True, help=_SCENARIO_HELP)


def control_arg(p: argparse.ArgumentParser) -> None:
    """``--control periodic|event``: the agents' control mode (default: the scenario's)."""
    p.add_argument("--control", choices=["periodic", "event"],
                   help="agents' control mode (default: the scenario's)")


def rate_arg(p: argparse.ArgumentParser) -> None:
    """``--rate HZ``: the control rate (default: the scenario's)."""
    p.add_argument("--rate", type=float, help="control rate (Hz; default: the scenario's)")


def port(text: str) -> int:
    """An argparse type: a TCP port number 0..65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port in 0..65535, got {value}")
    return value


def with_scenario_security(ns: argparse.Namespace, sc: Scenario) -> None:
    """Take ``[security] dir`` of the scenario, unless ``--secure`` was given."""
    if getattr(ns, "secure", None) is None and sc.security_dir is not None:
        ns.secure = sc.security_dir


def own_settings(ns: argparse.Namespace, identity: str, sc: Scenario | None = None,
                 ) -> SessionSettings:
    """One process's session settings; a secure session shows ``identity``'s certificate
    unless ``--identity`` names another."""
    if sc is not None:
        with_scenario_security(ns, sc)
    settings = settings_from_args(ns)
    if settings.secure is not None and settings.identity is None:
        settings = replace(settings, identity=identity)
    return settings
