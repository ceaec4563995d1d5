"""Command-line flags that several ``clusterspace`` commands take, each defined once here, and
the session settings of one process built from them."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

from agents.scenario.errors import ScenarioError
from agents.scenario.overrides import parse_assignment, with_assignments
from transport.config import SessionSettings
from transport.flags import settings_from_args

if TYPE_CHECKING:
    from agents.scenario.spec import Scenario

__all__ = ["SCENARIO_SHORTHANDS", "control_arg", "own_settings", "port", "rate_arg", "scenario_arg",
           "with_scenario_security"]

_SCENARIO_HELP = ("scenario: a .toml file, a shipped name (paper_chain, ...) or "
                  "chain:N/star:N/potential:N, optionally with ?key=value&... overrides")

#: The shorthand override flags: flag, the scenario key it sets, its help.
SCENARIO_SHORTHANDS: tuple[tuple[str, str, str], ...] = (
    ("--feedforward", "follower.feedforward",
     "followers' feed-forward: leader_velocity | none | estimated ([follower] feedforward)"),
    ("--sensing-rate", "sensing.rate", "Hz a follower samples its leader ([sensing] rate)"),
    ("--sensing-delay", "sensing.delay", "age (s) of what a follower senses ([sensing] delay)"),
    ("--sensing-noise", "sensing.noise", "m of noise on sensed x, y ([sensing] noise)"),
)


class _ScenarioRef(argparse.Action):
    """The scenario reference; the overrides given so far are folded into it."""

    def __call__(self, parser: argparse.ArgumentParser, ns: argparse.Namespace,
                 values: str | Sequence[Any] | None, option_string: str | None = None) -> None:
        ns.scenario_base = str(values)
        _fold(ns)


class _ScenarioSet(argparse.Action):
    """One override, ``--set KEY=VALUE`` or a shorthand (``const`` is its key)."""

    def __call__(self, parser: argparse.ArgumentParser, ns: argparse.Namespace,
                 values: str | Sequence[Any] | None, option_string: str | None = None) -> None:
        text = str(values) if self.const is None else f"{self.const}={values}"
        try:
            key, value = parse_assignment(text, option_string or "--set")
        except ScenarioError as exc:
            parser.error(str(exc))  # exit status 2
        ns.scenario_sets = [*(getattr(ns, "scenario_sets", None) or []), (key, value)]
        _fold(ns)


def _fold(ns: argparse.Namespace) -> None:
    base = getattr(ns, "scenario_base", None)
    if base is not None:
        ns.scenario = with_assignments(base, getattr(ns, "scenario_sets", None) or [])


def scenario_arg(p: argparse.ArgumentParser, positional: bool = False) -> None:
    """The scenario: a positional ``scenario``, or ``--scenario`` (required), and its
    overrides ``--set KEY=VALUE`` and :data:`SCENARIO_SHORTHANDS`, folded into the reference
    ``ns.scenario`` as ``REF?key=value&...`` (:mod:`agents.scenario.overrides`): every
    process the command starts gets that one reference, and resolves the same scenario."""
    if positional:
        p.add_argument("scenario", action=_ScenarioRef, help=_SCENARIO_HELP)
    else:
        p.add_argument("--scenario", required=True, action=_ScenarioRef, help=_SCENARIO_HELP)
    g = p.add_argument_group("scenario overrides (validated as the file is; docs/scenarios.md)")
    g.add_argument("--set", action=_ScenarioSet, metavar="KEY=VALUE", dest="scenario_sets",
                   default=[], help="set one scenario key, e.g. --set gains.ki=0.1 --set "
                   "duration=80 (repeatable; a TOML value, or plain text)")
    for flag, key, text in SCENARIO_SHORTHANDS:
        g.add_argument(flag, action=_ScenarioSet, const=key, dest="scenario_sets",
                       metavar="VALUE", help=f"{text}; --set {key}=VALUE")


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
