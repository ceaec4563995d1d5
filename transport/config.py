"""Zenoh session settings: their validation and the ``zenoh.Config`` they build.

Every clusterspace process takes the same session flags (:mod:`transport.flags`), turns
them into a validated :class:`SessionSettings` and opens its session from
:func:`build_config`. A parent process hands its flags on to the children it
starts with :meth:`SessionSettings.to_argv`.

The embedded default is a Zenoh *peer* that listens on a free loopback port, with multicast
scouting off: peers find each other through the ``--connect`` endpoints they are given (one
seed is enough) and gossip scouting, which stays on, turns that into a full mesh. Connection
attempts to a seed that is not up yet are retried in the background (peer and router) so the
start order of the processes does not matter; a client waits for its router at most
:data:`CLIENT_CONNECT_TIMEOUT_MS` and then fails.

``--secure DIR`` makes a *secure* session (:mod:`transport.security`): a client (or the
router) on ``tls/`` endpoints only, with mutual TLS using the certificate of its identity
from DIR, and no scouting at all (multicast and gossip off), so that every message goes
through the router, which enforces the fleet's access rules.
"""

from __future__ import annotations

import json
import os
import random
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal, get_args

import zenoh

from cluster.options import check_option
from transport.exceptions import ConfigError
from transport.security import TlsMode, check_identity, tls_config, tls_files

__all__ = [
    "CLIENT_CONNECT_TIMEOUT_MS",
    "CONNECT_RETRY",
    "DEFAULT_LEASE_MS",
    "DEFAULT_LISTEN",
    "DEFAULT_SECURE_LISTEN",
    "LEASE_MAX_MS",
    "LEASE_MIN_MS",
    "MODES",
    "ROUTER_RUNTIME",
    "SMALL_RUNTIME",
    "Mode",
    "SessionSettings",
    "build_config",
    "free_port",
    "use_router_runtime",
    "use_small_runtime",
    "validate_endpoint",
]

#: Zenoh's thread pools for a small process (a robot agent), as ``ZENOH_RUNTIME``: two worker
#: threads for the application pool and one for the network pool, with the accept, receive and
#: transmit work handed over to the application pool (measured in BENCHMARKS.md). Receiving
#: and sending share that pool: a handler that waits (for ``Node.lock``, say) holds up one of
#: its threads, which is why a handler must never block for long and why a put under the lock
#: must not use ``congestion="block"`` (no agent does).
#:
#: Two threads, not one, because closing a link can block a thread for seconds: Zenoh sets
#: ``SO_LINGER`` (10 s) on its TCP links, and on Linux ``close`` then waits, even on a
#: non-blocking socket, until the peer has acknowledged what is still queued. A link whose
#: lease expired during a partition still holds unacknowledged data, so closing it blocks
#: until its next retransmission after the heal (with the kernel's default 200 ms minimum
#: retransmission timeout, backed off through the cut, about 2.5 s later) is answered. On a
#: single thread that stalled the new link's handshake, and the robot was heard again only
#: then; with a second thread the new link goes on while the old one closes.
SMALL_RUNTIME: Final = ("(app: (worker_threads: 2), net: (worker_threads: 1), "
                        "acc: (handover: app), rx: (handover: app), tx: (handover: app))")


#: Zenoh's thread pools for a router, as ``ZENOH_RUNTIME``: Zenoh's defaults but eight
#: receive threads instead of two. A router closes the link of every client whose lease
#: expired, and each close blocks a receive thread while the link still holds unacknowledged
#: data (Zenoh's ``SO_LINGER``, see :data:`SMALL_RUNTIME`): a partition that cuts off two
#: clients at once blocked both default threads and with them all the router's traffic, the
#: uncut robots' too, until the heal. Eight threads ride out seven links closing at once.
ROUTER_RUNTIME: Final = "(rx: (worker_threads: 8))"


def use_small_runtime() -> bool:
    """Size Zenoh's thread pools for a small process (:data:`SMALL_RUNTIME`), unless
    ``ZENOH_RUNTIME`` is set already (the user's choice stands). Zenoh reads it when the
    process's first session opens, so this must come before that: later it has no effect on
    this process (only on the processes it starts). True if it set it."""
    return _use_runtime(SMALL_RUNTIME)


def use_router_runtime() -> bool:
    """Size Zenoh's thread pools for a router (:data:`ROUTER_RUNTIME`), as
    :func:`use_small_runtime` does for a small process. True if it set it."""
    return _use_runtime(ROUTER_RUNTIME)


def _use_runtime(spec: str) -> bool:
    if "ZENOH_RUNTIME" in os.environ:
        return False
    os.environ["ZENOH_RUNTIME"] = spec
    return True


#: A Zenoh session mode.
Mode = Literal["peer", "client", "router"]

#: The Zenoh modes a session may run in (the values of :data:`Mode`).
MODES: Final[tuple[Mode, ...]] = get_args(Mode)

#: The default listen endpoint of peers and routers: a free port on loopback.
DEFAULT_LISTEN: tuple[str, ...] = ("tcp/127.0.0.1:0",)

#: Default link lease in milliseconds. A hung (not dead) process is noticed after about this
#: long; a killed one is noticed at once, because its sockets close.
DEFAULT_LEASE_MS = 500

#: Lease bounds accepted by :class:`SessionSettings`, in milliseconds.
LEASE_MIN_MS = 100
LEASE_MAX_MS = 60_000

#: How long a client's ``zenoh.open`` waits for one of its ``connect`` endpoints (then fails).
CLIENT_CONNECT_TIMEOUT_MS = 10_000

#: Retry schedule for ``connect`` endpoints that are not reachable yet: first retry after
#: 100 ms, then 1.5 times longer each time, at most every 1 s (Zenoh's own default starts at
#: 1 s and backs off to 4 s, which makes a late seed cost seconds).
CONNECT_RETRY: dict[str, float] = {
    "period_init_ms": 100,
    "period_max_ms": 1000,
    "period_increase_factor": 1.5,
}

# <proto>/<host>:<port>[?<metadata>][#<config>], host a name, an IPv4 address or [IPv6].
#: The default listen endpoint of a secure router: a free port on loopback, over TLS.
DEFAULT_SECURE_LISTEN: tuple[str, ...] = ("tls/127.0.0.1:0",)

_ENDPOINT_RE = re.compile(
    r"(?P<proto>[a-z][a-z0-9+-]*)/"
    r"(?P<host>\[[0-9A-Fa-f:.%A-Za-z]+\]|[A-Za-z0-9_.-]+)"
    r":(?P<port>[0-9]{1,5})"
    r"(?:\?[^#\s]*)?(?:#\S*)?"
)


class _DefaultListen(tuple[str, ...]):
    """Marker type for "no listen endpoints given": resolved per mode by SessionSettings."""

    __slots__ = ()


_LISTEN_UNSET = _DefaultListen(DEFAULT_LISTEN)


def validate_endpoint(endpoint: object, what: str) -> str:
    """Check that ``endpoint`` looks like a Zenoh locator ``proto/host:port``.

    Parameters
    ----------
    endpoint : object
        The candidate, for example ``"tcp/127.0.0.1:7447"``. Zenoh metadata (``?...``) and
        per-endpoint configuration (``#...``) suffixes are allowed.
    what : str
        The name of the field or flag it came from, used in the error message.

    Returns
    -------
    str
        ``endpoint``, unchanged.

    Raises
    ------
    ConfigError
        If it is not a string of that form or the port is above 65535.
    """
    if not isinstance(endpoint, str):
        raise ConfigError(f"{what}: endpoint must be a string, got {endpoint!r}")
    match = _ENDPOINT_RE.fullmatch(endpoint)
    if match is None:
        raise ConfigError(
            f"{what}: endpoint {endpoint!r} does not look like proto/host:port "
            "(for example tcp/127.0.0.1:7447)"
        )
    if int(match.group("port")) > 65535:
        raise ConfigError(f"{what}: port of endpoint {endpoint!r} is above 65535")
    return endpoint


@dataclass(frozen=True)
class SessionSettings:
    """Validated settings of one Zenoh session.

    Parameters
    ----------
    mode : {"peer", "client", "router"}, default "peer"
        Zenoh mode.
    connect : tuple of str, default ()
        Endpoints to connect to (seeds, routers), each ``proto/host:port``.
    listen : tuple of str, optional
        Endpoints to listen on. Defaults to ``("tcp/127.0.0.1:0",)`` (a free loopback port)
        for peers and routers and to ``()`` for clients.
    config_file : pathlib.Path or None, default None
        A Zenoh JSON5 configuration file to start from. The settings above override the
        matching keys of the file; the file supplies everything else.
    lease_ms : int, default 500
        Link lease (``transport/link/tx/lease``), 100 to 60000 ms.
    multicast : bool, default False
        Enable multicast scouting (off by default: the processes are connected explicitly).
    secure : pathlib.Path or None, default None
        A keys folder (``clusterspace keys``): the session is secure. It must then be a
        client or the router, every endpoint ``tls/...``, multicast off; a router's default
        listen endpoint is ``tls/127.0.0.1:0``.
    identity : str or None, default None
        Whose certificate a secure session shows (``robot<ID>``, ``controller``,
        ``supervisor``, ``router``, ``observer``, ``operator``); each command sets its own
        when None, and :func:`build_config` takes the read-only ``observer`` for a secure
        session that still names none.

    Raises
    ------
    ConfigError
        If a field is invalid; the message names the field.
    """

    mode: Mode = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = field(default=_LISTEN_UNSET)
    config_file: Path | None = None
    lease_ms: int = DEFAULT_LEASE_MS
    multicast: bool = False
    secure: Path | None = None
    identity: str | None = None

    def __post_init__(self) -> None:
        """Validate every field and resolve the mode-dependent listen default."""
        check_option("mode", self.mode, MODES, ConfigError)
        for name in ("connect", "listen"):
            value = getattr(self, name)
            if isinstance(value, str) or not isinstance(value, (tuple, list)):
                raise ConfigError(f"{name}: must be a tuple of endpoints, got {value!r}")
            for endpoint in value:
                validate_endpoint(endpoint, name)
        if self.secure is not None:
            if not isinstance(self.secure, (str, Path)):
                raise ConfigError(f"secure: must be a path to a keys folder, got {self.secure!r}")
            object.__setattr__(self, "secure", Path(self.secure).resolve())
        if self.identity is not None:
            check_identity(self.identity)
        if isinstance(self.listen, _DefaultListen):
            default = DEFAULT_SECURE_LISTEN if self.secure is not None else DEFAULT_LISTEN
            resolved: tuple[str, ...] = () if self.mode == "client" else default
            object.__setattr__(self, "listen", resolved)
        else:
            object.__setattr__(self, "listen", tuple(self.listen))
        object.__setattr__(self, "connect", tuple(self.connect))
        if self.config_file is not None:
            if not isinstance(self.config_file, (str, Path)):
                raise ConfigError(f"config_file: must be a path, got {self.config_file!r}")
            object.__setattr__(self, "config_file", Path(self.config_file))
        if isinstance(self.lease_ms, bool) or not isinstance(self.lease_ms, int):
            raise ConfigError(f"lease_ms: must be an integer, got {self.lease_ms!r}")
        if not LEASE_MIN_MS <= self.lease_ms <= LEASE_MAX_MS:
            raise ConfigError(
                f"lease_ms: must be within {LEASE_MIN_MS}..{LEASE_MAX_MS}, got {self.lease_ms}"
            )
        if not isinstance(self.multicast, bool):
            raise ConfigError(f"multicast: must be a bool, got {self.multicast!r}")
        if self.secure is not None:
            self._check_secure()

    def _check_secure(self) -> None:
        """A secure session: client or router, TLS endpoints only, no multicast scouting."""
        if self.mode == "peer":
            raise ConfigError("secure: a secure session is a client of the fleet's router (or "
                              "the router), not a peer: peer links would bypass the router's "
                              "access rules; use --mode client --connect tls/HOST:PORT")
        if self.multicast:
            raise ConfigError("secure: cannot be combined with multicast scouting")
        for name in ("connect", "listen"):
            for endpoint in getattr(self, name):
                if not endpoint.startswith("tls/"):
                    raise ConfigError(f"secure: {name} endpoint {endpoint!r} is not tls/HOST:PORT")

    def to_argv(self) -> list[str]:
        """Give these settings back as command-line flags, for a child process.

        Returns
        -------
        list of str
            Flags that :func:`add_session_args` parses back into equal settings. Note that a
            fixed ``--listen`` port is handed on too: a parent that listens on a fixed port
            usually wants its children to ``--connect`` to it instead (use
            :func:`dataclasses.replace` first).
        """
        argv = ["--mode", self.mode]
        for endpoint in self.connect:
            argv += ["--connect", endpoint]
        if not self.listen:
            argv.append("--no-listen")
        for endpoint in self.listen:
            argv += ["--listen", endpoint]
        if self.config_file is not None:
            argv += ["--config", str(self.config_file)]
        argv += ["--lease-ms", str(self.lease_ms)]
        if self.multicast:
            argv.append("--multicast")
        if self.secure is not None:
            argv += ["--secure", str(self.secure)]
        if self.identity is not None:
            argv += ["--identity", self.identity]
        return argv


def _insert(config: zenoh.Config, key: str, value: Any) -> None:
    """Insert one JSON value into a Zenoh config, turning Zenoh's error into ConfigError."""
    try:
        config.insert_json5(key, json.dumps(value))
    except Exception as exc:  # zenoh.ZError; anything else is also a bad value
        raise ConfigError(f"zenoh config key {key!r}: cannot set {value!r}: {exc}") from exc


def _unset(config: zenoh.Config, key: str) -> bool:
    """Whether ``key`` is absent (null) in ``config``."""
    try:
        return json.loads(config.get_json(key)) is None
    except Exception:
        return True


def build_config(settings: SessionSettings) -> zenoh.Config:
    """Build the ``zenoh.Config`` for ``settings``.

    Starts from ``settings.config_file`` when given (else Zenoh's defaults) and sets:

    - ``mode``, ``connect/endpoints``, ``listen/endpoints`` from the settings;
    - ``scouting/multicast/enabled`` to ``settings.multicast`` (gossip scouting stays on, so
      peers that each know one seed form a full mesh);
    - ``transport/link/tx/lease`` to ``settings.lease_ms``;
    - for a secure session, ``transport/link/tls/*`` from :func:`transport.security.tls_config`
      (the CA, its identity's certificate and key, ``enable_mtls``, ``verify_name_on_connect``)
      and ``scouting/gossip/enabled`` false;
    - unless the file sets them: ``connect/retry`` to :data:`CONNECT_RETRY`, and
      ``connect/timeout_ms`` / ``connect/exit_on_failure`` to ``-1`` / ``false`` for peers and
      routers (a missing seed is retried in the background, ``zenoh.open`` does not block) and
      to :data:`CLIENT_CONNECT_TIMEOUT_MS` / ``true`` for clients (open waits for the router,
      then fails with an error instead of hanging).

    Parameters
    ----------
    settings : SessionSettings
        The session settings.

    Returns
    -------
    zenoh.Config
        A fresh configuration, ready for ``zenoh.open``.

    Raises
    ------
    ConfigError
        If the file cannot be read, Zenoh refuses a value (the message names the key), or a
        secure session misses one of its TLS files.
    """
    files = None
    if settings.secure is not None:
        # least privilege: a session that names no identity is the read-only observer
        files = tls_files(settings.secure, settings.identity or "observer")
    if settings.config_file is not None:
        try:
            config = zenoh.Config.from_file(str(settings.config_file))
        except Exception as exc:
            raise ConfigError(
                f"--config: cannot load zenoh config {str(settings.config_file)!r}: {exc}"
            ) from exc
    else:
        config = zenoh.Config()
    _insert(config, "mode", settings.mode)
    _insert(config, "connect/endpoints", list(settings.connect))
    _insert(config, "listen/endpoints", list(settings.listen))
    _insert(config, "scouting/multicast/enabled", settings.multicast)
    _insert(config, "scouting/gossip/enabled", files is None)
    if files is not None:
        side: TlsMode = "router" if settings.mode == "router" else "client"
        for key, value in tls_config(files, side).items():
            _insert(config, f"transport/link/tls/{key}", value)
    _insert(config, "transport/link/tx/lease", settings.lease_ms)
    client = settings.mode == "client"
    if _unset(config, "connect/retry"):
        _insert(config, "connect/retry", CONNECT_RETRY)
    if _unset(config, "connect/timeout_ms"):
        _insert(config, "connect/timeout_ms", CLIENT_CONNECT_TIMEOUT_MS if client else -1)
    if _unset(config, "connect/exit_on_failure"):
        _insert(config, "connect/exit_on_failure", client)
    return config


def free_port(host: str = "127.0.0.1") -> int:
    """Find a TCP port that is free right now on ``host``, outside the ephemeral range.

    The port is picked at random below the kernel's ephemeral range
    (``/proc/sys/net/ipv4/ip_local_port_range``, 32768-60999 by default), so the ports the
    kernel hands out for ``:0`` listeners and outgoing connections can never take it between
    this call and the moment a process binds it (a session listening on ``:0`` once got the
    port just chosen for a fleet's seed).

    Parameters
    ----------
    host : str, default "127.0.0.1"
        Address to bind.

    Returns
    -------
    int
        A port number that was free when checked (good enough for tests and local launches).

    Raises
    ------
    OSError
        If no free port was found.
    """
    low = _ephemeral_low()
    rng = random.Random()
    for _ in range(200):
        port = rng.randrange(max(1024, low - 12000), low)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            try:
                sock.bind((host, port))
            except OSError:
                continue
        return port
    raise OSError(f"no free TCP port found on {host} below {low}")


def _ephemeral_low() -> int:
    """The first port of the kernel's ephemeral range (32768 where it cannot be read)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range", encoding="ascii") as fh:
            return max(2048, int(fh.read().split()[0]))
    except (OSError, ValueError, IndexError):
        return 32768
