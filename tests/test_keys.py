"""Identities and rules without a network: certificates issued by :mod:`agents.fleet.certs`, the
state sets the repair rule may need, the grants and ``access_control`` object of
:mod:`transport.security`, secure session settings and ``[security]`` in scenarios."""

from __future__ import annotations

import argparse
import ipaddress
import itertools
import json
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from agents.fleet.certs import KeysError, issue_fleet, issue_robot, robot_sources, scenario_access
from agents.robot.agent import RobotAgent
from agents.robot.potential import PotentialMember
from agents.scenario.catalog import parse_scenario_text, resolve_scenario
from cluster.formation import effective_tree
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField
from tests.fleet import REPO
from transport.access import access_control, fleet_grants
from transport.config import SessionSettings, build_config
from transport.exceptions import ConfigError
from transport.flags import add_session_args, settings_from_args
from transport.keys import FleetKeys
from transport.security import check_identity

SC = resolve_scenario("chain:3")


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def _cn(cert: x509.Certificate) -> str:
    return str(cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value)


# --------------------------------------------------------------------------- certificates
def test_issue_fleet_writes_one_signed_certificate_per_identity(tmp_path):
    issue_fleet(SC, tmp_path / "k")
    d = tmp_path / "k"
    ca = _cert(d / "ca.pem")
    names = ["robot1", "robot2", "robot3", "controller", "supervisor", "router", "observer",
             "operator"]
    for name in names:
        cert = _cert(d / f"{name}.pem")
        assert _cn(cert) == name
        cert.verify_directly_issued_by(ca)
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert ipaddress.ip_address("127.0.0.1") in san.get_values_for_type(x509.IPAddress)
        assert "localhost" in san.get_values_for_type(x509.DNSName)
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert ExtendedKeyUsageOID.CLIENT_AUTH in eku and ExtendedKeyUsageOID.SERVER_AUTH in eku
        assert stat.S_IMODE((d / f"{name}.key").stat().st_mode) == 0o600
    assert stat.S_IMODE((d / "ca.key").stat().st_mode) == 0o600
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    assert sorted(p.name for p in d.iterdir()) == sorted(
        ["ca.pem", "ca.key", *(f"{n}{e}" for n in names for e in (".pem", ".key"))])


def test_nothing_is_overwritten_without_force(tmp_path):
    issue_fleet(SC, tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    with pytest.raises(KeysError, match=r"ca\.pem exists"):
        issue_fleet(SC, tmp_path)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    with pytest.raises(KeysError, match=r"robot2\.pem exists"):
        issue_robot(tmp_path, 2, SC.fleet)
    issue_fleet(SC, tmp_path, force=True)
    assert (tmp_path / "ca.pem").read_bytes() != before["ca.pem"]


def test_issue_robot_uses_the_existing_ca(tmp_path):
    issue_fleet(SC, tmp_path)
    issue_robot(tmp_path, 7, SC.fleet)
    cert = _cert(tmp_path / "robot7.pem")
    assert _cn(cert) == "robot7"
    cert.verify_directly_issued_by(_cert(tmp_path / "ca.pem"))
    assert stat.S_IMODE((tmp_path / "robot7.key").stat().st_mode) == 0o600
    with pytest.raises(KeysError, match="cannot read the fleet CA"):
        issue_robot(tmp_path / "empty", 7, SC.fleet)


def test_router_hosts_become_sans(tmp_path):
    issue_fleet(SC, tmp_path, router_hosts=["10.1.2.3", "base.example"])
    san = _cert(tmp_path / "router.pem").extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert ipaddress.ip_address("10.1.2.3") in san.get_values_for_type(x509.IPAddress)
    assert "base.example" in san.get_values_for_type(x509.DNSName)
    robot = _cert(tmp_path / "robot1.pem").extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert "base.example" not in robot.get_values_for_type(x509.DNSName)


def test_cli_keys_refuses_to_overwrite_with_status_2(tmp_path):
    cmd = [sys.executable, "-m", "agents.cli", "keys", "chain:3", "--out", str(tmp_path)]
    first = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert first.returncode == 0, first.stderr
    again = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert again.returncode == 2
    assert str(tmp_path) in again.stderr and "exists" in again.stderr
    forced = subprocess.run([*cmd, "--force"], cwd=REPO, capture_output=True, text=True,
                            timeout=60)
    assert forced.returncode == 0, forced.stderr
    robot = subprocess.run([*cmd, "--robot", "9"], cwd=REPO, capture_output=True, text=True,
                           timeout=60)
    assert robot.returncode == 0 and (tmp_path / "robot9.pem").is_file(), robot.stderr
    assert "not in" in robot.stderr  # robot 9 is not in chain:3: the rules grant it nothing


# ------------------------------------------------------------------ the repair rule's needs
@pytest.mark.parametrize("ref", ["chain:4", "star:4", "paper_chain", "paper_star"])
def test_robot_sources_cover_every_leader_the_repair_rule_can_pick(ref):
    sc = resolve_scenario(ref)
    d = sc.definition
    assert isinstance(d, LeadFollower)
    sources = robot_sources(sc)
    shape = sc.shape.at(0.0)[0]
    n = d.n
    for k in range(1, n + 1):
        for alive in itertools.combinations(range(n), k):
            tree = effective_tree(d, shape, alive)
            for i in alive:
                lead = tree.leader_of(i)
                if lead is not None:
                    assert sc.ids[lead] in sources[sc.ids[i]], (ref, alive, i, lead)


@pytest.mark.parametrize("ref", ["potential:4", "paper_potential_triangle", "potential_star"])
def test_robot_sources_cover_every_neighbour_re_wiring_can_give(ref):
    sc = resolve_scenario(ref)
    assert isinstance(sc.definition, PotentialField)
    sources = robot_sources(sc)
    n = sc.n
    for i in range(n):
        agent = RobotAgent(sc, sc.ids[i], SessionSettings())  # (no node: events go nowhere)
        role = agent.role
        assert isinstance(role, PotentialMember)
        others = [j for j in range(n) if j != i]
        for k in range(1, n - 1):
            for lost in itertools.combinations(others, k):
                for j in role.rewired(frozenset(lost), time.time()):
                    assert sc.ids[j] in sources[sc.ids[i]], (ref, lost, i, j)


def test_robot_sources_of_a_chain_are_its_ancestors_and_of_others_their_needs():
    assert robot_sources(SC) == {1: frozenset(), 2: {1}, 3: {1, 2}}
    pot = resolve_scenario("potential:3")  # (re-wiring may give any survivor: all)
    assert robot_sources(pot) == {1: {2, 3}, 2: {1, 3}, 3: {1, 2}}
    central = resolve_scenario("paper_centralized_line")
    assert central.centralized
    assert all(not s for s in robot_sources(central).values())


# ---------------------------------------------------------------------------------- rules
def _rules_of(acl: dict, identity: str) -> dict[str, dict]:
    return {r["id"].split("/", 1)[1]: r for r in acl["rules"]
            if r["id"].startswith(identity + "/")}


def test_access_control_rights_per_identity():
    keys = FleetKeys(SC.fleet)
    acl = scenario_access(SC)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    ids = [r["id"] for r in acl["rules"]]
    assert len(ids) == len(set(ids))
    r2 = _rules_of(acl, "robot2")
    assert r2["put"]["key_exprs"] == [keys.state(2), keys.robot_events(2)]
    assert r2["put"]["flows"] == ["ingress"] and r2["put"]["messages"] == ["put"]
    assert r2["token"]["key_exprs"] == [keys.alive(2)]
    assert keys.state(1) in r2["subscribe"]["key_exprs"]
    assert keys.state(3) not in r2["subscribe"]["key_exprs"]
    puts = {i: _rules_of(acl, i).get("put", {}).get("key_exprs", [])
            for i in ("robot1", "robot2", "robot3", "supervisor", "observer", "operator")}
    assert [i for i, k in puts.items() if keys.trajectory in k] == ["supervisor"]
    assert [i for i, k in puts.items() if keys.inject in k] == ["operator"]
    assert puts["observer"] == []
    assert "controller" not in {s["id"] for s in acl["subjects"]}  # chain:3 is distributed
    central = scenario_access(resolve_scenario("paper_centralized_line"))
    ckeys = FleetKeys(resolve_scenario("paper_centralized_line").fleet)
    ctrl = _rules_of(central, "controller")
    assert all(k.endswith("/cmd") or k == ckeys.controller_events
               for k in ctrl["put"]["key_exprs"])
    assert ctrl["subscribe"]["key_exprs"][0] == ckeys.all_states
    for subject in acl["subjects"]:
        assert subject["cert_common_names"] == [subject["id"]]


def test_grants_are_checked():
    keys = FleetKeys("f")
    with pytest.raises(ConfigError, match="not in the fleet"):
        fleet_grants(keys, {1: [2]}, commands=False)
    g = fleet_grants(keys, {1: []}, commands=False)
    with pytest.raises(ConfigError, match="granted twice"):
        access_control([g[0], g[0]], keys)
    for bad in ("robot", "robot01", "root", "robot-1", 3):
        with pytest.raises(ConfigError):
            check_identity(bad)


# ------------------------------------------------------------------------------- settings
def _parse(argv: list[str]) -> SessionSettings:
    p = argparse.ArgumentParser()
    add_session_args(p)
    return settings_from_args(p.parse_args(argv))


def test_secure_settings(tmp_path):
    s = _parse(["--secure", str(tmp_path), "--connect", "tls/127.0.0.1:7447"])
    assert s.mode == "client" and s.secure == tmp_path.resolve()
    assert _parse(s.to_argv()) == s
    with pytest.raises(ConfigError, match=r"--secure: .*not a peer"):
        _parse(["--secure", str(tmp_path), "--mode", "peer"])
    with pytest.raises(ConfigError, match="not tls"):
        _parse(["--secure", str(tmp_path), "--connect", "tcp/127.0.0.1:7447"])
    with pytest.raises(ConfigError, match="multicast"):
        _parse(["--secure", str(tmp_path), "--multicast", "--connect", "tls/127.0.0.1:1"])
    router = SessionSettings(mode="router", secure=tmp_path)
    assert router.listen == ("tls/127.0.0.1:0",)
    assert _parse([]).secure is None


def test_build_config_of_a_secure_session(tmp_path):
    issue_fleet(SC, tmp_path)
    s = SessionSettings(mode="client", connect=("tls/127.0.0.1:7447",), secure=tmp_path,
                        identity="robot2")
    conf = build_config(s)

    def get(key: str) -> object:
        return json.loads(conf.get_json(key))

    assert get("transport/link/tls/connect_certificate") == str(tmp_path / "robot2.pem")
    assert get("transport/link/tls/connect_private_key") == str(tmp_path / "robot2.key")
    assert get("transport/link/tls/root_ca_certificate") == str(tmp_path / "ca.pem")
    assert get("transport/link/tls/enable_mtls") is True
    assert get("scouting/gossip/enabled") is False
    assert get("scouting/multicast/enabled") is False
    r = build_config(SessionSettings(mode="router", secure=tmp_path, identity="router"))
    assert json.loads(r.get_json("transport/link/tls/listen_certificate")) == str(
        tmp_path / "router.pem")
    # no identity: the read-only observer
    o = build_config(SessionSettings(mode="client", connect=("tls/127.0.0.1:1",),
                                     secure=tmp_path))
    assert json.loads(o.get_json("transport/link/tls/connect_certificate")).endswith(
        "observer.pem")
    (tmp_path / "robot3.key").unlink()
    with pytest.raises(ConfigError, match=r"robot3\.key is missing"):
        build_config(SessionSettings(mode="client", connect=("tls/127.0.0.1:1",),
                                     secure=tmp_path, identity="robot3"))


def test_scenario_security_dir_is_relative_to_the_file(tmp_path):
    text = (REPO / "agents" / "scenario" / "shipped" / "paper_chain.toml").read_text()
    sc = parse_scenario_text(text + '\n[security]\ndir = "keys"\n', str(tmp_path / "s.toml"))
    assert sc.security_dir == (tmp_path / "keys").resolve()
    assert resolve_scenario("paper_chain").security_dir is None
    with pytest.raises(ValueError, match="security"):
        parse_scenario_text(text + '\n[security]\nfolder = "keys"\n', "x.toml")


def test_ros2_bases_get_exactly_their_cmd_vel_odometry_and_graph_tokens():
    from agents.fleet.certs import fleet_identities, ros2_bases

    sc = resolve_scenario("paper_chain_ros2")
    keys = FleetKeys(sc.fleet)
    assert [i for i in fleet_identities(sc) if i.startswith("base")] == ["base1", "base2",
                                                                          "base3"]
    base = ros2_bases(sc)[2]
    assert base.cmd_vel.startswith("0/robot2/cmd_vel/geometry_msgs::msg::dds_::Twist_/")
    assert base.odom.startswith("0/robot2/odom/nav_msgs::msg::dds_::Odometry_/")
    acl = scenario_access(sc)
    b2 = _rules_of(acl, "base2")
    assert set(b2) == {"put", "put-matching", "subscribe", "receive", "token"}
    assert b2["put"]["key_exprs"] == [base.odom]
    assert b2["put-matching"]["key_exprs"] == [base.odom]  # nothing of the fleet's
    assert b2["subscribe"]["key_exprs"] == b2["receive"]["key_exprs"] == [base.cmd_vel]
    assert all(t.startswith("@ros2_lv/0/*/*/*/") and "/%robot2/" in t
               for t in b2["token"]["key_exprs"])
    r2 = _rules_of(acl, "robot2")
    assert base.cmd_vel in r2["put"]["key_exprs"] and base.odom in r2["subscribe"]["key_exprs"]
    assert base.cmd_vel in r2["put-matching"]["key_exprs"]
    assert keys.everything in r2["put-matching"]["key_exprs"]
    assert set(b2["token"]["key_exprs"]).isdisjoint({base.odom, base.cmd_vel})
    assert not any(base.cmd_vel in _rules_of(acl, f"robot{r}").get("put", {}).get(
        "key_exprs", []) for r in (1, 3))


def test_clock_probes_count_once_per_sender_for_an_outstanding_ping():
    from agents.core.probes import PROBE_TIMEOUT, ProbeBook

    book = ProbeBook()
    book.sent(100.0, 100.0)
    assert book.answer("robot/2/events", 100.0, 100.01) == ""
    assert book.answer("robot/2/events", 100.0, 100.02) == "answered"
    assert book.answer("robot/3/events", 100.0, 100.02) == ""
    assert book.answer("robot/2/events", 99.0, 100.02) == "unknown ping"
    assert book.answer("robot/2/events", "100.0", 100.02) == "unknown ping"
    book.sent(102.0, 102.0)
    assert book.answer("robot/2/events", 102.0, 102.0 + PROBE_TIMEOUT + 0.01) == "late"
    assert (book.accepted, book.refused) == (2, 4)


def test_rules_problem_loads_the_configuration(tmp_path):
    from transport.access import rules_problem
    from transport.security import router_config

    good = tmp_path / "access.json5"
    good.write_text("// rules\n" + json.dumps(router_config(scenario_access(SC))))
    assert rules_problem(good) == ""
    said = tmp_path / "said.json5"
    said.write_text('// access_control: { enabled: true }\n{ mode: "router", }\n')
    assert "not enabled" in rules_problem(said)
    allow = tmp_path / "allow.json5"
    allow.write_text('{ access_control: { enabled: true, default_permission: "allow", }, }')
    assert "default_permission" in rules_problem(allow)
    assert "does not load" in rules_problem(tmp_path / "missing.json5")
    assert rules_problem(None) == "no --config file"
