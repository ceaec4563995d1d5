"""Zenoh security settings of a secure fleet: mutual TLS files and the router's access control.

A secure fleet (``--secure DIR``) is one Zenoh router plus clients, every link
``tls/HOST:PORT`` with mutual TLS (each process shows its own certificate, signed by the
fleet's CA), scouting off. The certificate's common name (CN) is the process's identity
(:func:`robot_identity`, :data:`FIXED_IDENTITIES`), and the router enforces
``access_control`` rules by ``cert_common_names`` with default deny. Peer-to-peer links would
bypass the router's rules, so a secure session is never a peer.

This module is pure: it names the files of an identity in DIR (:func:`tls_files`), builds the
``transport/link/tls`` table (:func:`tls_config`), turns what each identity may do
(:class:`Grant`, :func:`fleet_grants`) into Zenoh's ``access_control`` object
(:func:`access_control`) and writes the router's JSON5 configuration
(:func:`write_router_config`). Certificates are issued by :mod:`agents.fleet.certs`.

Zenoh (1.10) checks each message against the rules whose key expression *includes* the
message's: a subscription to ``robot/*/state`` needs a rule on ``robot/*/state`` (or wider),
a rule on ``robot/1/state`` allows only that key. Messages filtered: ``put`` (ingress: from
the identity into the router; egress: from the router to the identity), ``declare_subscriber``,
``liveliness_token``, ``declare_liveliness_subscriber`` and ``liveliness_query``.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal, get_args

from transport.exceptions import ConfigError
from transport.keys import FleetKeys

__all__ = [
    "ACCESS_FILE",
    "CA_CERT",
    "CA_KEY",
    "FIXED_IDENTITIES",
    "TLS_MODES",
    "FixedIdentity",
    "Grant",
    "KeysError",
    "TlsFiles",
    "TlsMode",
    "access_control",
    "check_identity",
    "fleet_grants",
    "robot_identity",
    "router_config",
    "tls_config",
    "tls_files",
    "write_router_config",
]


class KeysError(ValueError):
    """Keys cannot be issued: a file exists (and no ``force``), the CA is missing, ..."""

#: File of the fleet CA's certificate in a keys folder.
CA_CERT: Final = "ca.pem"
#: File of the fleet CA's private key (needed only to issue more certificates).
CA_KEY: Final = "ca.key"
#: Name of the router's generated configuration in a run folder (TLS + the rules in force).
ACCESS_FILE: Final = "access.json5"

#: Identities that are not robots: the centralized controller, the supervisor, the router,
#: a read-only observer (viewers, ``clusterspace run`` following its fleet, third parties) and
#: the operator (``clusterspace inject``: the observer's rights plus putting on ``inject``).
FixedIdentity = Literal["controller", "supervisor", "router", "observer", "operator"]
#: Allowed values of :data:`FixedIdentity`.
FIXED_IDENTITIES: Final[tuple[FixedIdentity, ...]] = get_args(FixedIdentity)

#: Which side of TLS links a session uses: ``"client"`` connects, ``"router"`` listens.
TlsMode = Literal["client", "router"]
#: Allowed values of :data:`TlsMode`.
TLS_MODES: Final[tuple[TlsMode, ...]] = get_args(TlsMode)


def robot_identity(rid: int) -> str:
    """The identity (certificate CN) of robot ``rid``: ``robot<ID>``.

    Parameters
    ----------
    rid : int
        Robot id, >= 0.

    Returns
    -------
    str
        For example ``"robot2"``.

    Raises
    ------
    ConfigError
        If ``rid`` is not an int >= 0.
    """
    if isinstance(rid, bool) or not isinstance(rid, int) or rid < 0:
        raise ConfigError(f"identity: robot id must be an int >= 0, got {rid!r}")
    return f"robot{rid}"


def check_identity(identity: object) -> str:
    """Check that ``identity`` is ``robot<ID>`` or one of :data:`FIXED_IDENTITIES`.

    Parameters
    ----------
    identity : object
        The candidate.

    Returns
    -------
    str
        ``identity``, unchanged.

    Raises
    ------
    ConfigError
        If it is neither.
    """
    if isinstance(identity, str):
        if identity in FIXED_IDENTITIES:
            return identity
        digits = identity.removeprefix("robot")
        if digits != identity and digits.isascii() and digits.isdigit() and (
                digits == "0" or not digits.startswith("0")):
            return identity
    raise ConfigError(f"identity: expected robot<ID> or one of {list(FIXED_IDENTITIES)}, "
                      f"got {identity!r}")


@dataclass(frozen=True)
class TlsFiles:
    """The TLS files of one identity in a keys folder.

    Attributes
    ----------
    ca : pathlib.Path
        The fleet CA's certificate (what the peer's certificate must be signed by).
    cert, key : pathlib.Path
        The identity's certificate and private key.
    """

    ca: Path
    cert: Path
    key: Path


def tls_files(directory: Path, identity: str) -> TlsFiles:
    """The files of ``identity`` in ``directory``: ``ca.pem``, ``<identity>.pem``,
    ``<identity>.key``.

    Parameters
    ----------
    directory : pathlib.Path
        A keys folder written by ``clusterspace keys``.
    identity : str
        ``robot<ID>`` or one of :data:`FIXED_IDENTITIES`.

    Returns
    -------
    TlsFiles
        Absolute paths.

    Raises
    ------
    ConfigError
        If the identity is invalid or a file is missing (the message names the file).
    """
    check_identity(identity)
    d = Path(directory).resolve()
    files = TlsFiles(d / CA_CERT, d / f"{identity}.pem", d / f"{identity}.key")
    for path in (files.ca, files.cert, files.key):
        if not path.is_file():
            raise ConfigError(f"--secure: {path} is missing (issue it with "
                              f"`clusterspace keys SCENARIO --out {d}`)")
    return files


def tls_config(files: TlsFiles, mode: TlsMode) -> dict[str, Any]:
    """The ``transport/link/tls`` table of a session with mutual TLS.

    Parameters
    ----------
    files : TlsFiles
        The session's own certificate and key, and the CA.
    mode : {"client", "router"}
        A router presents its certificate on the listening side, a client on the connecting
        side. Both set ``enable_mtls`` (the client must too, or it sends no certificate) and
        verify the router's name against its certificate's SANs.

    Returns
    -------
    dict
        Keys ``root_ca_certificate``, ``enable_mtls``, ``verify_name_on_connect`` and
        ``listen_private_key``/``listen_certificate`` or
        ``connect_private_key``/``connect_certificate``.
    """
    mode = _tls_mode(mode)
    side = "listen" if mode == "router" else "connect"
    return {
        "root_ca_certificate": str(files.ca),
        "enable_mtls": True,
        "verify_name_on_connect": True,
        f"{side}_private_key": str(files.key),
        f"{side}_certificate": str(files.cert),
    }


def _tls_mode(mode: object) -> TlsMode:
    if mode not in TLS_MODES:
        raise ConfigError(f"mode: a secure session is one of {list(TLS_MODES)}, got {mode!r}")
    return mode


@dataclass(frozen=True)
class Grant:
    """What one identity may do on the fleet's keys (everything else is denied).

    Attributes
    ----------
    identity : str
        Certificate common name.
    put : tuple of str
        Key expressions it may put on.
    subscribe : tuple of str
        Key expressions it may subscribe to (and receive puts on).
    token : tuple of str
        Key expressions it may declare a liveliness token on.
    watch : tuple of str
        Key expressions whose liveliness it may watch (subscribe and query).
    """

    identity: str
    put: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    token: tuple[str, ...] = ()
    watch: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        """Check the identity and make every field a tuple of distinct strings."""
        check_identity(self.identity)
        for name in ("put", "subscribe", "token", "watch"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(k, str) and k for k in value):
                raise ConfigError(f"grant {self.identity}: {name}: expected key expressions, "
                                  f"got {value!r}")
            object.__setattr__(self, name, tuple(dict.fromkeys(value)))


def fleet_grants(keys: FleetKeys, robot_states: Mapping[int, Iterable[int]], *,
                 commands: bool) -> list[Grant]:
    """The grants of every identity of a fleet.

    - ``robot<ID>`` puts its own state and events, declares only its own token, subscribes
      to the states in ``robot_states[ID]``, the trajectory, shape and clock (and its own
      commands when ``commands``), watches the fleet's liveliness;
    - ``controller`` (only when ``commands``) puts each robot's commands and events,
      subscribes to every state, the trajectory, shape and clock;
    - ``supervisor`` puts trajectory, shape, clock and events, subscribes to everything;
    - ``observer`` subscribes to everything and puts nothing, declares no token;
    - ``operator`` is the observer plus putting on ``inject`` (the supervisor checks it).

    The router gets no grant: it relays, it does not publish.

    Parameters
    ----------
    keys : FleetKeys
        The fleet's keys.
    robot_states : mapping of int to iterable of int
        For each robot id, the robot ids whose states it may receive.
    commands : bool
        Whether a centralized controller commands the robots.

    Returns
    -------
    list of Grant
        Robots in id order, then controller, supervisor, observer, operator.

    Raises
    ------
    ConfigError
        If a robot id is invalid or a robot may receive a state of a robot not in the fleet.
    """
    ids = sorted(robot_states)
    fleet_alive = (keys.all_alive, keys.controller_alive, keys.supervisor_alive)
    common = (keys.trajectory, keys.shape, keys.clock)
    grants = []
    for rid in ids:
        sources = sorted(set(robot_states[rid]) - {rid})
        unknown = [s for s in sources if s not in robot_states]
        if unknown:
            raise ConfigError(f"robot {rid}: may receive states of robots {unknown} that are "
                              "not in the fleet")
        grants.append(Grant(
            robot_identity(rid),
            put=(keys.state(rid), keys.events),
            subscribe=(*(keys.state(s) for s in sources), *common,
                       *((keys.cmd(rid),) if commands else ())),
            token=(keys.alive(rid),), watch=fleet_alive))
    if commands:
        grants.append(Grant("controller", put=(*(keys.cmd(r) for r in ids), keys.events),
                            subscribe=(keys.all_states, *common),
                            token=(keys.controller_alive,), watch=fleet_alive))
    grants.append(Grant("supervisor", put=(keys.trajectory, keys.shape, keys.clock, keys.events),
                        subscribe=(keys.everything,), token=(keys.supervisor_alive,),
                        watch=(keys.everything,)))
    grants.append(Grant("observer", subscribe=(keys.everything,), watch=(keys.everything,)))
    grants.append(Grant("operator", put=(keys.inject,), subscribe=(keys.everything,),
                        watch=(keys.everything,)))
    return grants


def _rule(rid: str, messages: Sequence[str], flows: Sequence[str],
          key_exprs: Sequence[str]) -> dict[str, Any]:
    return {"id": rid, "permission": "allow", "messages": list(messages), "flows": list(flows),
            "key_exprs": list(key_exprs)}


def access_control(grants: Sequence[Grant], keys: FleetKeys) -> dict[str, Any]:
    """Zenoh's ``access_control`` object for ``grants``, default deny.

    Each grant becomes one subject (``cert_common_names: [identity]``) and up to six allow
    rules, one per (messages, flow) pair, so that no right leaks into another:

    ``<id>/put``
        ``put`` ingress on ``put`` (the identity publishes);
    ``<id>/put-matching``
        ``declare_subscriber`` egress on the whole fleet, ``clusterspace/<fleet>/**``, for
        identities that put: Zenoh's writer-side filtering drops a client's puts when it has
        heard of no matching subscriber, and a wildcard subscriber (the supervisor's ``**``)
        is only announced through a rule that includes its key expression. Measured with
        zenoh 1.10.2: with this rule on the put keys only, robot 3 of ``chain:3``, which only
        the supervisor subscribes to, published nothing. It reveals which key expressions are
        subscribed to, nothing else;
    ``<id>/subscribe``
        ``declare_subscriber`` ingress on ``subscribe``;
    ``<id>/receive``
        ``put`` egress on ``subscribe`` (the router delivers to it);
    ``<id>/token``
        ``liveliness_token`` ingress on ``token``;
    ``<id>/watch``
        ``declare_liveliness_subscriber`` and ``liveliness_query`` ingress, and
        ``liveliness_token`` egress, on ``watch``.

    Parameters
    ----------
    grants : sequence of Grant
        What each identity may do; identities must be distinct.
    keys : FleetKeys
        The fleet's keys (for the ``put-matching`` rules).
    Returns
    -------
    dict
        ``{"enabled": True, "default_permission": "deny", "rules": [...], "subjects": [...],
        "policies": [...]}``.

    Raises
    ------
    ConfigError
        If two grants have the same identity.
    """
    seen: set[str] = set()
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for g in grants:
        if g.identity in seen:
            raise ConfigError(f"access_control: identity {g.identity!r} granted twice")
        seen.add(g.identity)
        own: list[dict[str, Any]] = []
        if g.put:
            own.append(_rule(f"{g.identity}/put", ["put"], ["ingress"], g.put))
            own.append(_rule(f"{g.identity}/put-matching", ["declare_subscriber"], ["egress"],
                             [keys.everything]))
        if g.subscribe:
            own.append(_rule(f"{g.identity}/subscribe", ["declare_subscriber"], ["ingress"],
                             g.subscribe))
            own.append(_rule(f"{g.identity}/receive", ["put"], ["egress"], g.subscribe))
        if g.token:
            own.append(_rule(f"{g.identity}/token", ["liveliness_token"], ["ingress"], g.token))
        if g.watch:
            own.append(_rule(f"{g.identity}/watch",
                             ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"],
                             g.watch))
            own.append(_rule(f"{g.identity}/watch-tokens", ["liveliness_token"], ["egress"],
                             g.watch))
        if not own:
            continue
        rules += own
        subjects.append({"id": g.identity, "cert_common_names": [g.identity]})
        policies.append({"id": g.identity, "rules": [r["id"] for r in own],
                         "subjects": [g.identity]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def router_config(acl: Mapping[str, Any], files: TlsFiles | None = None,
                  listen: Sequence[str] = ()) -> dict[str, Any]:
    """The router's Zenoh configuration: router mode, scouting off, the rules, and (when
    ``files`` are given) its TLS files and listen endpoints.

    Parameters
    ----------
    acl : mapping
        From :func:`access_control`.
    files : TlsFiles, optional
        The router's own TLS files.
    listen : sequence of str, default ()
        Listen endpoints (``tls/HOST:PORT``).

    Returns
    -------
    dict
        A configuration ``zenoh.Config.from_json5`` accepts (tests check it does).
    """
    conf: dict[str, Any] = {
        "mode": "router",
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "access_control": dict(acl),
    }
    if listen:
        conf["listen"] = {"endpoints": list(listen)}
    if files is not None:
        conf["transport"] = {"link": {"tls": tls_config(files, "router")}}
    return conf


def write_router_config(path: Path, conf: Mapping[str, Any]) -> Path:
    """Write ``conf`` (from :func:`router_config`) as a JSON5 file (plain JSON is JSON5).

    Parameters
    ----------
    path : pathlib.Path
        Where to write, for example ``<run folder>/access.json5``.
    conf : mapping
        The configuration.

    Returns
    -------
    pathlib.Path
        ``path``.
    """
    path = Path(path)
    path.write_text("// clusterspace: the router's configuration and the access rules in "
                    "force (default deny)\n" + json.dumps(conf, indent=2) + "\n",
                    encoding="utf-8")
    return path
