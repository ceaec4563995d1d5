"""A fleet's identities: certificates issued with ``cryptography``, and what each may do.

``clusterspace keys SCENARIO --out DIR`` (:func:`issue_fleet`) writes into DIR a fleet CA
(``ca.pem``, ``ca.key``) and one certificate and private key per identity, the identity being
the certificate's common name: ``robot<ID>`` for each robot of the scenario, ``base<ID>`` for
each ROS 2 robot's base (its stand-in or its own rmw_zenoh session), ``controller``,
``supervisor``, ``router``, ``observer`` (read-only) and ``operator`` (``clusterspace inject``).
Private keys are mode 0600; nothing is overwritten without ``force``. :func:`issue_robot`
adds a certificate for one more robot id from the CA already in DIR.

Every leaf certificate carries the SANs ``localhost``, ``127.0.0.1`` and ``::1`` (Zenoh's TLS,
rustls, checks the router's certificate against the host of the ``tls/HOST:PORT`` endpoint:
an IP address needs an IP SAN), plus any ``router_hosts`` given for a router on another
machine, and both the server and client extended key usages.

:func:`robot_sources` and :func:`scenario_access` derive the router's access rules from the
scenario: which states each robot may receive under the repair rule of
:func:`cluster.formation.effective_tree`.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from agents.core.flags import scenario_arg
from agents.scenario.catalog import resolve_scenario
from agents.scenario.spec import Scenario
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField
from transport.access import RosBase, access_control, fleet_grants, ros2_base
from transport.keys import FleetKeys
from transport.security import (
    ACCESS_FILE,
    CA_CERT,
    CA_KEY,
    FIXED_IDENTITIES,
    KeysError,
    base_identity,
    check_identity,
    robot_identity,
    router_config,
    write_router_config,
)

__all__ = [
    "DEFAULT_DAYS",
    "KeysError",
    "add_parser",
    "fleet_identities",
    "issue_fleet",
    "issue_robot",
    "robot_sources",
    "ros2_bases",
    "run",
    "scenario_access",
]

#: Default validity of issued certificates, in days.
DEFAULT_DAYS = 365

_LOOPBACK_NAMES = ("localhost",)
_LOOPBACK_IPS = ("127.0.0.1", "::1")


def fleet_identities(sc: Scenario) -> list[str]:
    """Every identity of ``sc``'s fleet: its robots, its ROS 2 robots' bases (``base<ID>``),
    then the fixed identities."""
    return [*(robot_identity(r) for r in sc.ids),
            *(base_identity(r) for r in sorted(ros2_bases(sc))), *FIXED_IDENTITIES]


def ros2_bases(sc: Scenario) -> dict[int, RosBase]:
    """The ROS 2 keys of each ROS 2 robot of ``sc`` (``[bases]`` with ``base = "ros2"``)."""
    out = {}
    for i, rid in enumerate(sc.ids):
        b = sc.base_of(i)
        if b.is_ros2:
            out[rid] = ros2_base(b.key_format, b.domain_id, b.namespace, b.cmd_vel, b.odom,
                                 b.bridge_prefix)
    return out


# ------------------------------------------------------------------------------ issuing
def _name(cn: str, fleet: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, f"clusterspace {fleet}"),
                      x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _write(path: Path, data: bytes, mode: int) -> None:
    """Write ``data`` to ``path`` with permissions ``mode`` from the start (never wider)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _check_free(paths: Iterable[Path], force: bool) -> None:
    taken = [p for p in paths if p.exists()]
    if taken and not force:
        raise KeysError(f"{taken[0]} exists" + (f" (and {len(taken) - 1} more)"
                                                if len(taken) > 1 else "")
                        + "; nothing was written (use --force to replace)")


def _sans(router_hosts: Sequence[str]) -> x509.SubjectAlternativeName:
    names: list[x509.GeneralName] = []
    for host in (*_LOOPBACK_NAMES, *_LOOPBACK_IPS, *router_hosts):
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(list(dict.fromkeys(names)))


def _leaf(cn: str, fleet: str, ca_cert: x509.Certificate, ca_key: ec.EllipticCurvePrivateKey,
          days: int, router_hosts: Sequence[str]) -> tuple[bytes, bytes]:
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    not_after = min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc)
    cert = (x509.CertificateBuilder()
            .subject_name(_name(cn, fleet)).issuer_name(ca_cert.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                  ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .add_extension(_sans(router_hosts if cn == "router" else ()), critical=False)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(
                ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return cert.public_bytes(serialization.Encoding.PEM), _pem_key(key)


def _new_ca(fleet: str, days: int) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    name = _name(f"clusterspace {fleet} CA", fleet)
    cert = (x509.CertificateBuilder()
            .subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5))
            .not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False,
                                         key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False,
                                         decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()),
                           critical=False)
            .sign(key, hashes.SHA256()))
    return cert, key


def _check_days(days: object) -> int:
    if isinstance(days, bool) or not isinstance(days, int) or not 1 <= days <= 36500:
        raise KeysError(f"--days: expected an integer 1..36500, got {days!r}")
    return days


def issue_fleet(sc: Scenario, out: Path, *, force: bool = False, days: int = DEFAULT_DAYS,
                router_hosts: Sequence[str] = ()) -> list[Path]:
    """Issue a new fleet CA and every identity's certificate into ``out``.

    Parameters
    ----------
    sc : Scenario
        The fleet (its robot ids and name).
    out : pathlib.Path
        The keys folder (created, mode 0700, if missing).
    force : bool, default False
        Replace existing files; without it nothing is written when one exists.
    days : int, default 365
        Validity (the CA's too).
    router_hosts : sequence of str, default ()
        More host names or addresses the router is reached at (SANs of its certificate).

    Returns
    -------
    list of pathlib.Path
        The files written.

    Raises
    ------
    KeysError
        If a file exists and not ``force``, or ``days`` is invalid.
    """
    days = _check_days(days)
    out = Path(out)
    identities = fleet_identities(sc)
    targets = [out / CA_CERT, out / CA_KEY,
               *(out / f"{i}{ext}" for i in identities for ext in (".pem", ".key"))]
    _check_free(targets, force)
    out.mkdir(parents=True, exist_ok=True, mode=0o700)
    ca_cert, ca_key = _new_ca(sc.fleet, days)
    _write(out / CA_KEY, _pem_key(ca_key), 0o600)
    _write(out / CA_CERT, ca_cert.public_bytes(serialization.Encoding.PEM), 0o644)
    for ident in identities:
        cert, key = _leaf(ident, sc.fleet, ca_cert, ca_key, days, router_hosts)
        _write(out / f"{ident}.key", key, 0o600)
        _write(out / f"{ident}.pem", cert, 0o644)
    return targets


def issue_robot(out: Path, rid: int, fleet: str, *, force: bool = False,
                days: int = DEFAULT_DAYS, base: bool = False) -> list[Path]:
    """Issue a certificate for robot ``rid`` from the CA already in ``out``.

    Parameters
    ----------
    out : pathlib.Path
        A keys folder holding ``ca.pem`` and ``ca.key``.
    rid : int
        The robot id (its certificate's CN is ``robot<rid>``).
    fleet : str
        Fleet name (the certificate's organization).
    force, days
        As for :func:`issue_fleet`.
    base : bool, default False
        Issue the certificate of the robot's ROS 2 base (``base<rid>``) instead.

    Returns
    -------
    list of pathlib.Path
        The two files written.

    Raises
    ------
    KeysError
        If the CA is missing or unreadable, or the files exist and not ``force``.
    """
    days = _check_days(days)
    out = Path(out)
    ident = check_identity(base_identity(rid) if base else robot_identity(rid))
    try:
        ca_cert = x509.load_pem_x509_certificate((out / CA_CERT).read_bytes())
        ca_key = serialization.load_pem_private_key((out / CA_KEY).read_bytes(), None)
    except (OSError, ValueError) as exc:
        raise KeysError(f"{out}: cannot read the fleet CA ({CA_CERT}, {CA_KEY}): {exc}") from None
    if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
        raise KeysError(f"{out / CA_KEY}: not an EC private key")
    targets = [out / f"{ident}.pem", out / f"{ident}.key"]
    _check_free(targets, force)
    cert, key = _leaf(ident, fleet, ca_cert, ca_key, days, ())
    _write(targets[1], key, 0o600)
    _write(targets[0], cert, 0o644)
    return targets


# ------------------------------------------------------------------------- access rules
def robot_sources(sc: Scenario) -> dict[int, frozenset[int]]:
    """For each robot id, the robot ids whose states it may need to receive.

    - centralized fleet: none (a member gets its own commands);
    - lead-follower tree: under the repair rule (:func:`cluster.formation.effective_tree`) a
      follower follows its nearest live ancestor, or, when every ancestor is lost, the new
      root: the live robot of least depth, ties to the smallest id. So robot ``i`` may need
      every robot ``j`` with ``(depth j, id j) < (depth i, id i)``: its ancestors and every
      robot that can become the root while ``i`` lives;
    - potential fields: every other robot. Re-wiring around lost robots
      (:mod:`cluster.rewire`) can add an edge between any two survivors that had a
      neighbour each, and with the cluster-space gradient a robot's rows of ``J^-1`` then
      reach along the new graph, while the router's rules are fixed when it starts;
    - other distributed definitions: the dependency sets of the definition
      (:meth:`cluster.base.ClusterDefinition.dependencies`), its neighbours.

    Parameters
    ----------
    sc : Scenario
        The scenario.

    Returns
    -------
    dict of int to frozenset of int
        Robot id to robot ids (never itself).
    """
    ids = sc.ids
    if sc.centralized:
        return {r: frozenset() for r in ids}
    d = sc.definition
    if isinstance(d, LeadFollower):
        depth = [int(x) for x in d.depths]
        rank = {i: (depth[i], ids[i]) for i in range(len(ids))}
        return {ids[i]: frozenset(ids[j] for j in range(len(ids)) if rank[j] < rank[i])
                for i in range(len(ids))}
    if isinstance(d, PotentialField):
        return {r: frozenset(ids) - {r} for r in ids}
    deps = d.dependencies()
    return {ids[i]: frozenset(ids[j] for j in deps[i] if j != i) for i in range(len(ids))}


def scenario_access(sc: Scenario) -> dict[str, Any]:
    """The router's ``access_control`` object for ``sc`` (default deny); see
    :func:`transport.security.fleet_grants` for what each identity may do."""
    keys = FleetKeys(sc.fleet)
    return access_control(fleet_grants(keys, robot_sources(sc), commands=sc.centralized,
                                       ros2=ros2_bases(sc)), keys)


def add_parser(sub: Any) -> None:
    """The ``clusterspace keys`` subcommand."""
    p = sub.add_parser("keys", help="issue a fleet's CA and certificates (for --secure)")
    scenario_arg(p, positional=True)
    p.add_argument("--out", type=Path, required=True, help="keys folder to write")
    p.add_argument("--force", action="store_true", help="replace existing files")
    p.add_argument("--robot", type=int, action="append", metavar="ID",
                   help="issue only a certificate for robot ID from the CA in --out "
                        "(repeatable)")
    p.add_argument("--rules", action="store_true",
                   help="write only the router's configuration with the scenario's access "
                        "rules (access.json5; replaced, it holds no secret)")
    p.add_argument("--days", type=int, default=365, help="validity in days (default 365)")
    p.add_argument("--router-host", action="append", default=[], metavar="HOST",
                   help="another name or address the router is reached at (a SAN of its "
                        "certificate; localhost, 127.0.0.1 and ::1 always are)")
    p.set_defaults(run=run)


def run(ns: argparse.Namespace) -> int:
    """Issue the fleet's CA and certificates, one robot's certificate, or only the rules."""
    sc = resolve_scenario(ns.scenario)
    rules = ns.out / ACCESS_FILE
    if ns.rules:
        write_router_config(rules, router_config(scenario_access(sc)))
        print(f"access rules of {sc.name} written to {rules}")
        return 0
    if ns.robot:
        written = []
        for rid in ns.robot:
            written += issue_robot(ns.out, rid, sc.fleet, force=ns.force, days=ns.days)
            if rid in ros2_bases(sc):  # and its ROS 2 base's
                written += issue_robot(ns.out, rid, sc.fleet, force=ns.force, days=ns.days,
                                       base=True)
            if rid not in sc.ids:
                print(f"note: robot {rid} is not in {sc.source}'s robots.ids: the router's "
                      "rules grant it nothing until the scenario lists it", file=sys.stderr)
        print(f"issued {', '.join(str(p) for p in written)}; regenerate the router's rules "
              f"with `clusterspace keys {ns.scenario} --out {ns.out} --rules`")
        return 0
    if rules.exists() and not ns.force:
        raise KeysError(f"{rules} exists; nothing was written (use --force to replace)")
    written = issue_fleet(sc, ns.out, force=ns.force, days=ns.days,
                          router_hosts=ns.router_host)
    write_router_config(rules, router_config(scenario_access(sc)))
    print(f"fleet CA and {len(written) // 2 - 1} identities written to {ns.out}; router "
          f"rules in {rules}")
    return 0
