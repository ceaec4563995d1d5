"""How a fleet is laid out before it starts: the topology (a peer mesh seeded by the
supervisor, or a Zenoh router with every process its client) and each process's session flags.

:func:`plan_fleet` chooses a router above :data:`ROUTER_THRESHOLD` robots, for a secure fleet,
or when asked. A secure fleet started without a keys folder gets :data:`PENDING_KEYS`, and its
throw-away keys are issued into the run folder when it starts (:mod:`agents.fleet.launch`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from agents.runs.rundir import (
    Topology,
)
from transport.config import DEFAULT_LISTEN, DEFAULT_SECURE_LISTEN, SessionSettings, free_port
from transport.exceptions import ConfigError

__all__ = [
    "ENDPOINT_RE",
    "KEYS_DIR",
    "PENDING_KEYS",
    "ROUTER_THRESHOLD",
    "FleetError",
    "Plan",
    "TopologyChoice",
    "plan_fleet",
]

#: Above this many robots a fleet runs through a Zenoh router instead of a full peer mesh:
#: a mesh's keep-alives grow with the square of the number of peers, and BENCHMARKS.md
#: measured a router much cheaper from about 25 agents on.
ROUTER_THRESHOLD = 25


#: Placeholder keys folder of a secure fleet whose throw-away keys :func:`start_fleet` issues
#: into the run folder (``--secure`` without DIR); never a real folder.
PENDING_KEYS = Path("/nonexistent/clusterspace-pending-keys")

#: Folder of a run's throw-away keys, inside the run folder.
KEYS_DIR = "keys"


#: What the user asked for: ``"auto"`` (router above :data:`ROUTER_THRESHOLD` robots),
#: ``"peer"`` (``--peer``: always the mesh) or ``"router"`` (``--router``).
TopologyChoice = Literal["auto", "peer", "router"]


class FleetError(RuntimeError):
    """A fleet cannot be started or driven (a process is missing, not running, ...)."""


# ------------------------------------------------------------------------------------ plan
@dataclass
class Plan:
    """How a fleet's processes connect.

    Attributes
    ----------
    topology : {"peer", "router"}
        The topology.
    reason : str
        Why it was chosen, for the user.
    endpoint : str
        The endpoint other processes join through.
    join : list of str
        Session flags that join the fleet (``--connect ENDPOINT``, plus ``--mode client``
        for a router).
    seed : SessionSettings
        The supervisor's settings (in a mesh it listens on ``endpoint``).
    member : SessionSettings
        The controller's and agents' settings.
    router : SessionSettings or None
        Settings of the router process to start, or None (mesh, or a router of the user's).

    A secure plan whose keys are :data:`PENDING_KEYS` gets its real keys folder from
    :func:`start_fleet` (the settings above are replaced in place).
    """

    topology: Topology
    reason: str
    endpoint: str
    join: list[str]
    seed: SessionSettings
    member: SessionSettings
    router: SessionSettings | None = None


#: An endpoint with an explicit port: ``tcp/HOST:PORT`` (IPv6 hosts in brackets).
ENDPOINT_RE = re.compile(r"^(?P<head>[a-z][a-z0-9+-]*/(?P<host>\[[^\]]+\]|[^:/?#]+)):(?P<port>\d+)"
                      r"(?P<tail>.*)$")


def _concrete(endpoint: str) -> str:
    """``endpoint`` with port 0 replaced by a port that is free now on its host."""
    m = ENDPOINT_RE.match(endpoint)
    if m is None or int(m["port"]) != 0:
        return endpoint
    host = m["host"].strip("[]")
    port = free_port("" if host in ("0.0.0.0", "::") else host)
    return f"{m['head']}:{port}{m['tail']}"


def _local(endpoint: str) -> str:
    """An endpoint local processes can connect to (a wildcard host becomes loopback)."""
    return (endpoint.replace("/0.0.0.0:", "/127.0.0.1:", 1)
            .replace("/[::]:", "/[::1]:", 1))


def plan_fleet(n: int, settings: SessionSettings, choice: TopologyChoice = "auto") -> Plan:
    """Choose the topology of an ``n``-robot fleet and each process's session settings.

    Parameters
    ----------
    n : int
        Number of robots.
    settings : SessionSettings
        The user's session flags. ``--mode peer`` (default): ``--listen`` is the supervisor's
        seed (or the router's endpoint), a free loopback port by default; ``--connect``
        endpoints are added to every process. ``--mode client --connect ENDPOINT``: every
        process is a client of that (the user's) router. ``--config``, ``--lease-ms`` and
        ``--multicast`` go to every process.
    choice : {"auto", "peer", "router"}, default "auto"
        ``"auto"`` starts a router above :data:`ROUTER_THRESHOLD` robots.

    Returns
    -------
    Plan
        The plan.

    Secure settings (``settings.secure``) always give a router: ``mode="router"`` (its
    ``listen`` endpoints, ``tls/127.0.0.1:0`` by default) starts one, ``mode="client"``
    joins the user's.

    Raises
    ------
    ConfigError
        For contradictory flags (``--mode router``, ``--mode client`` without ``--connect``
        or with ``--peer``, ``--secure`` with ``--peer``).
    """
    if settings.secure is not None:
        if choice == "peer":
            raise ConfigError("--peer: a secure fleet is a router and its clients (peer links "
                              "would bypass the router's access rules)")
        if settings.mode == "router":
            listen = tuple(_concrete(e) for e in settings.listen) or (
                _concrete(DEFAULT_SECURE_LISTEN[0]),)
            endpoint = _local(listen[0])
            router = replace(settings, listen=listen, identity=None)
            client = replace(settings, mode="client", connect=(endpoint,), listen=(),
                             identity=None)
            return Plan("router", "--secure: every process is a client of a router that "
                        "enforces the fleet's access rules", endpoint,
                        ["--mode", "client", "--connect", endpoint], client, client, router)
    if settings.mode == "router":
        raise ConfigError("--mode router: a fleet's processes are peers or clients; "
                          "use --router to start a router for them")
    if settings.mode == "client":
        if not settings.connect:
            raise ConfigError("--mode client: needs --connect ENDPOINT (the router to join)")
        if choice == "peer":
            raise ConfigError("--peer: cannot be combined with --mode client")
        client = replace(settings, listen=())
        endpoint = settings.connect[0]
        return Plan("router", f"--mode client: every process is a client of the router at "
                    f"{', '.join(settings.connect)}", endpoint,
                    ["--mode", "client", *(a for c in settings.connect for a in ("--connect", c))],
                    client, client)
    listen = tuple(_concrete(e) for e in settings.listen) or (_concrete(DEFAULT_LISTEN[0]),)
    endpoint = _local(listen[0])
    if choice == "router":
        topology: Topology = "router"
        reason = "--router given"
    elif choice == "peer":
        topology, reason = "peer", "--peer given"
    elif n > ROUTER_THRESHOLD:
        topology = "router"
        reason = (f"{n} robots > {ROUTER_THRESHOLD}: one router is much cheaper than a full "
                  "mesh of peers; --peer forces the mesh")
    else:
        topology = "peer"
        reason = f"{n} robots <= {ROUTER_THRESHOLD}; --router starts a router"
    if topology == "router":
        router = replace(settings, mode="router", listen=listen)
        client = replace(settings, mode="client", connect=(endpoint,), listen=())
        return Plan("router", reason, endpoint, ["--mode", "client", "--connect", endpoint],
                    client, client, router)
    seed = replace(settings, listen=listen)
    member = replace(settings, connect=(endpoint, *settings.connect), listen=DEFAULT_LISTEN)
    return Plan("peer", reason, endpoint, ["--connect", endpoint], seed, member)
