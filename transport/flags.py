"""The Zenoh session's command-line flags, shared by every clusterspace command.

:func:`add_session_args` adds them to a parser, :func:`settings_from_args` turns the parsed
namespace into a validated :class:`~transport.config.SessionSettings` (an error names the
flag). :meth:`~transport.config.SessionSettings.to_argv` gives them back for a child process.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from transport.config import (
    DEFAULT_LEASE_MS,
    LEASE_MAX_MS,
    LEASE_MIN_MS,
    MODES,
    SessionSettings,
)
from transport.exceptions import ConfigError

__all__ = ["add_session_args", "settings_from_args"]


def _lease_arg(text: str) -> int:
    """Parse ``--lease-ms`` (range checked later, by SessionSettings)."""
    try:
        return int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


def add_session_args(parser: argparse.ArgumentParser) -> None:
    """Add the Zenoh session flags to ``parser``.

    The flags are ``--connect ENDPOINT`` and ``--listen ENDPOINT`` (both repeatable),
    ``--no-listen``, ``--mode {peer,client,router}`` (default peer, client with
    ``--secure``), ``--config FILE`` (a Zenoh JSON5 file), ``--lease-ms MS``, ``--multicast``,
    ``--secure DIR`` (a keys folder: mutual TLS through the fleet's router) and
    ``--identity NAME`` (whose certificate of DIR to show; each command has its own default).

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The parser to extend; its namespace then feeds :func:`settings_from_args`.
    """
    group = parser.add_argument_group("zenoh session")
    group.add_argument(
        "--connect",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    group.add_argument(
        "--listen",
        metavar="ENDPOINT",
        action="append",
        default=None,
        help="endpoint to listen on (repeatable; default tcp/127.0.0.1:0 for peers and "
        "routers, none for clients)",
    )
    group.add_argument(
        "--no-listen",
        action="store_true",
        default=False,
        help="listen on no endpoint at all",
    )
    group.add_argument("--mode", choices=MODES, default=None,
                       help="zenoh mode (default: peer; client with --secure)")
    group.add_argument(
        "--config",
        metavar="FILE",
        type=Path,
        default=None,
        help="zenoh JSON5 configuration file to start from",
    )
    group.add_argument(
        "--lease-ms",
        metavar="MS",
        type=_lease_arg,
        default=DEFAULT_LEASE_MS,
        help=f"link lease in ms, {LEASE_MIN_MS}..{LEASE_MAX_MS} (default {DEFAULT_LEASE_MS})",
    )
    group.add_argument(
        "--multicast",
        action="store_true",
        default=False,
        help="enable multicast scouting (off by default)",
    )
    group.add_argument(
        "--secure",
        metavar="DIR",
        type=Path,
        default=None,
        help="keys folder (clusterspace keys): mutual TLS over tls/ endpoints, through a "
        "router that enforces the fleet's access rules (run, fleet start: without DIR, "
        "throw-away keys are issued into the run folder)",
    )
    group.add_argument(
        "--identity",
        metavar="NAME",
        default=None,
        help="with --secure: whose certificate to show (robot<ID>, controller, supervisor, "
        "router, observer, operator; default: the command's own)",
    )


def settings_from_args(ns: argparse.Namespace) -> SessionSettings:
    """Build validated settings from a namespace parsed with :func:`add_session_args`.

    Parameters
    ----------
    ns : argparse.Namespace
        The parsed arguments.

    Returns
    -------
    SessionSettings
        The settings.

    Raises
    ------
    ConfigError
        If a value is invalid; the message names the flag.
    """
    listen = getattr(ns, "listen", None)
    no_listen = bool(getattr(ns, "no_listen", False))
    if no_listen and listen:
        raise ConfigError("--no-listen: cannot be combined with --listen")
    secure = getattr(ns, "secure", None)
    kwargs: dict[str, Any] = {
        "mode": getattr(ns, "mode", None) or ("client" if secure is not None else "peer"),
        "connect": tuple(getattr(ns, "connect", None) or ()),
        "config_file": getattr(ns, "config", None),
        "lease_ms": getattr(ns, "lease_ms", DEFAULT_LEASE_MS),
        "multicast": bool(getattr(ns, "multicast", False)),
        "secure": secure,
        "identity": getattr(ns, "identity", None),
    }
    if no_listen:
        kwargs["listen"] = ()
    elif listen:
        kwargs["listen"] = tuple(listen)
    try:
        return SessionSettings(**kwargs)
    except ConfigError as exc:
        field_name, _, rest = str(exc).partition(": ")
        flag = _FLAGS.get(field_name, field_name)
        raise ConfigError(f"{flag}: {rest}") from None


# SessionSettings field -> command-line flag, for error messages.
_FLAGS = {
    "mode": "--mode",
    "connect": "--connect",
    "listen": "--listen",
    "config_file": "--config",
    "lease_ms": "--lease-ms",
    "multicast": "--multicast",
    "secure": "--secure",
    "identity": "--identity",
}
