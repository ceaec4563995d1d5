"""The flags of the commands that start a whole fleet (``run`` and ``fleet start``), each
defined once, and the session settings of the fleet they start."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agents.core.flags import control_arg, port, scenario_arg, with_scenario_security
from agents.fleet.capacity import estimate, fleet_lease
from agents.fleet.plan import PENDING_KEYS, ROUTER_THRESHOLD
from agents.robot.link import add_link_args
from agents.scenario.catalog import resolve_scenario
from agents.scenario.overrides import with_assignments
from agents.scenario.spec import Scenario
from agents.views.foxglove import DEFAULT_PORT
from transport.config import SessionSettings
from transport.flags import add_session_args, settings_from_args

__all__ = ["fleet_args", "fleet_rate", "fleet_scenario", "fleet_settings", "secure_argv",
           "view_port"]

def fleet_args(p: argparse.ArgumentParser) -> None:
    """The scenario, control, link, topology, session and viewer flags of a whole fleet."""
    scenario_arg(p, positional=True)
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders go")
    control_arg(p)
    p.add_argument("--rate", type=fleet_rate, default=None, metavar="HZ|auto",
                   help="every robot's control rate; auto (the default): the scenario's if "
                        "this machine holds it, else one it holds, with a warning")
    add_link_args(p)
    top = p.add_mutually_exclusive_group()
    top.add_argument("--router", dest="topology", action="store_const", const="router",
                     help="start a Zenoh router and make every process its client (the "
                          f"default above {ROUTER_THRESHOLD} robots)")
    top.add_argument("--peer", dest="topology", action="store_const", const="peer",
                     help="embedded peer mesh seeded by the supervisor, however many robots")
    p.set_defaults(topology="auto")
    add_session_args(p)
    p.add_argument("--secure-keys", dest="secure", action="store_const", const=PENDING_KEYS,
                   help=argparse.SUPPRESS)
    p.set_defaults(lease_ms=None)  # None: the scenario's lease
    p.add_argument("--view", action="store_true",
                   help="also start the Foxglove viewer (clusterspace view), stopped with the "
                        "fleet")
    p.add_argument("--view-port", type=port, default=None, metavar="PORT",
                   help=f"the viewer's WebSocket port (default {DEFAULT_PORT}; implies "
                        "--view)")


def secure_argv(argv: list[str]) -> list[str]:
    """``--secure`` without a DIR on a fleet command becomes ``--secure-keys``: throw-away
    keys issued into the run folder."""
    out = list(argv)
    if out[:1] != ["run"] and out[:2] != ["fleet", "start"]:
        return out
    for k, arg in enumerate(out):
        if arg == "--secure" and (k + 1 == len(out) or out[k + 1].startswith("-")):
            out[k] = "--secure-keys"
    return out


def view_port(ns: argparse.Namespace) -> int | None:
    """The viewer port of ``--view``/``--view-port``, or None for no viewer."""
    if ns.view_port is not None:
        return int(ns.view_port)
    return DEFAULT_PORT if ns.view else None


def fleet_rate(text: str) -> float | str:
    """An argparse type: a rate in Hz (> 0) or ``auto``."""
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a rate in Hz or auto, got {text!r}") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a rate > 0 Hz, got {text!r}")
    return value


def fleet_scenario(ns: argparse.Namespace) -> Scenario:
    """The scenario of a whole fleet, at the rate it runs at (folded into ``ns.scenario`` as
    ``control.rate``, so every process resolves it): ``--rate HZ``, or by default (``--rate
    auto``) the scenario's if this machine holds it, else one it holds
    (:mod:`agents.fleet.capacity`). Before the fleet starts, says so on stderr."""
    sc = resolve_scenario(ns.scenario)
    asked = getattr(ns, "rate", None)
    cap = estimate()
    if asked is None or asked == "auto":
        rate = cap.auto_rate(sc.n, sc.rate)
        warning = cap.warning(sc.n, sc.rate)
        if asked == "auto" and warning is None:
            print(f"rate auto: {rate:g} Hz for {sc.n} robots (this machine, {cap.cores} "
                  f"cores, holds about {cap.rate(sc.n):.1f} Hz)", file=sys.stderr)
    else:
        rate = float(asked)
        warning = cap.warning(sc.n, rate, insisted=True)
    if warning:
        print(warning, file=sys.stderr)
    if rate != sc.rate:
        ns.scenario = with_assignments(ns.scenario, [("control.rate", f"{rate:g}")])
        sc = resolve_scenario(ns.scenario)
    return sc


def fleet_settings(ns: argparse.Namespace, sc: Scenario) -> SessionSettings:
    """The settings every process of the fleet starts from: the scenario's lease (at least
    :func:`agents.fleet.capacity.fleet_lease`'s for its size) and security unless the flags
    say otherwise; a secure fleet is a router's."""
    if ns.lease_ms is None:
        ns.lease_ms = fleet_lease(sc.n, sc.lease_ms)
    with_scenario_security(ns, sc)
    if ns.secure is not None and ns.mode is None:
        ns.mode = "client" if ns.connect else "router"  # router: the one the fleet starts
    return settings_from_args(ns)
