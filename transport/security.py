"""Zenoh security settings of a secure fleet: mutual TLS files and the router's access control.

A secure fleet (``--secure DIR``) is one Zenoh router plus clients, every link
``tls/HOST:PORT`` with mutual TLS (each process shows its own certificate, signed by the
fleet's CA), scouting off. The certificate's common name (CN) is the process's identity
(:func:`robot_identity`, :data:`FIXED_IDENTITIES`), and the router enforces
``access_control`` rules by ``cert_common_names`` with default deny. Peer-to-peer links would
bypass the router's rules, so a secure session is never a peer.

This module is pure: it names the identities (:func:`robot_identity`, :func:`base_identity`)
and the files of an identity in DIR (:func:`tls_files`), builds the ``transport/link/tls``
table (:func:`tls_config`) and writes the router's JSON5 configuration
(:func:`write_router_config`, checked back by :func:`config_has_rules`). What each identity may
do, and Zenoh's ``access_control`` object, are in :mod:`transport.access`. Certificates are
issued by :mod:`agents.fleet.certs`.

Zenoh (1.10) checks each message against the rules whose key expression *includes* the
message's: a subscription to ``robot/*/state`` needs a rule on ``robot/*/state`` (or wider),
a rule on ``robot/1/state`` allows only that key. Messages filtered: ``put`` (ingress: from
the identity into the router; egress: from the router to the identity), ``declare_subscriber``,
``liveliness_token``, ``declare_liveliness_subscriber`` and ``liveliness_query``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal, get_args

from transport.exceptions import ConfigError

__all__ = [
    "ACCESS_FILE",
    "CA_CERT",
    "CA_KEY",
    "FIXED_IDENTITIES",
    "TLS_MODES",
    "FixedIdentity",
    "KeysError",
    "TlsFiles",
    "TlsMode",
    "base_identity",
    "check_identity",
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


def base_identity(rid: int) -> str:
    """The identity of robot ``rid``'s ROS 2 base, ``base<ID>`` (a stand-in, or a real robot's
    rmw_zenoh session): it may only take its ``cmd_vel``, publish its odometry and declare
    its graph tokens (:func:`transport.access.fleet_grants`). Raises ConfigError for an
    invalid ``rid``."""
    return "base" + robot_identity(rid).removeprefix("robot")


def check_identity(identity: object) -> str:
    """Check that ``identity`` is ``robot<ID>``, ``base<ID>`` or one of
    :data:`FIXED_IDENTITIES`.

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
        for prefix in ("robot", "base"):
            digits = identity.removeprefix(prefix)
            if digits != identity and digits.isascii() and digits.isdigit() and (
                    digits == "0" or not digits.startswith("0")):
                return identity
    raise ConfigError(f"identity: expected robot<ID>, base<ID> or one of "
                      f"{list(FIXED_IDENTITIES)}, got {identity!r}")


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
        ``robot<ID>``, ``base<ID>`` or one of :data:`FIXED_IDENTITIES`.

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


def router_config(acl: Mapping[str, Any], files: TlsFiles | None = None,
                  listen: Sequence[str] = ()) -> dict[str, Any]:
    """The router's Zenoh configuration: router mode, scouting off, the rules, and (when
    ``files`` are given) its TLS files and listen endpoints.

    Parameters
    ----------
    acl : mapping
        From :func:`transport.access.access_control`.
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
