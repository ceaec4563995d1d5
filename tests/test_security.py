"""Secure fleets with real processes, real Zenoh on loopback and real TLS: a router process
(``clusterspace router --secure``) enforcing the rules ``clusterspace keys`` generated, and
clients holding certificates issued by :mod:`agents.fleet.certs`.

Every "nothing arrives" check is closed by a marker: a message the same receiver *may* get,
sent after the forbidden ones, waited for; and a control router without the rules shows the
same probes do see the forbidden messages when nothing stops them.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import zenoh

from agents.core import procs
from agents.fleet.certs import issue_fleet, scenario_access
from agents.scenario.catalog import resolve_scenario, scenario_names
from tests.fleet import REPO, RunFleet
from tests.test_faults import NORTH, detect, pair_error, repair_time, settle, steady
from tests.waiting import until
from transport.bridge import Node
from transport.config import SessionSettings, build_config, free_port
from transport.exceptions import TransportError
from transport.keys import FleetKeys
from transport.security import ACCESS_FILE, router_config, tls_files

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

SC = resolve_scenario("chain:3")
KEYS = FleetKeys(SC.fleet)
#: Rounds of markers a "nothing forbidden arrives" probe waits for.
MARKERS = 5


@pytest.fixture(scope="module")
def keys_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The chain:3 fleet's keys and rules, as ``clusterspace keys`` writes them."""
    out = tmp_path_factory.mktemp("keys")
    res = subprocess.run([sys.executable, "-m", "agents.cli", "keys", "chain:3", "--out",
                          str(out)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="module")
def other_ca(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Keys of the same fleet from another CA."""
    out = tmp_path_factory.mktemp("other")
    issue_fleet(SC, out)
    return out


def _start_router(keys_dir: Path, log: Path, rules: bool) -> tuple[subprocess.Popen[bytes], str]:
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "agents.cli", "router", "--secure", str(keys_dir),
           "--listen", endpoint]
    cmd += ["--config", str(keys_dir / ACCESS_FILE)] if rules else ["--allow-any-certificate"]
    proc = procs.start(cmd, log, cwd=REPO)
    def listening() -> bool:
        with socket.socket() as s:
            s.settimeout(0.2)
            return s.connect_ex(("127.0.0.1", port)) == 0

    try:
        until(listening, 30, f"the router to listen on {endpoint}",
              give_up=lambda: proc.poll() is not None)
    except TimeoutError as exc:
        procs.stop({"router": proc}, grace=1.0)
        raise AssertionError(f"router did not come up ({exc}):\n{log.read_text()}") from None
    return proc, endpoint


@pytest.fixture(scope="module")
def router(keys_dir: Path) -> Iterator[str]:
    """A router enforcing chain:3's rules; yields its endpoint."""
    proc, endpoint = _start_router(keys_dir, keys_dir / "router.log", rules=True)
    try:
        yield endpoint
    finally:
        procs.stop({"router": proc}, grace=5.0)


@pytest.fixture
def open_router(keys_dir: Path, tmp_path: Path) -> Iterator[str]:
    """Control: a router with the same TLS but no access rules."""
    proc, endpoint = _start_router(keys_dir, tmp_path / "router.log", rules=False)  # on purpose
    try:
        yield endpoint
    finally:
        procs.stop({"router": proc}, grace=5.0)


def _settings(endpoint: str, keys_dir: Path, identity: str) -> SessionSettings:
    return SessionSettings(mode="client", connect=(endpoint,), secure=keys_dir,
                           identity=identity)


@dataclass
class Inbox:
    """What a node received, and a way to wait on it."""

    got: list[tuple[str, bytes]] = field(default_factory=list)
    alive: list[tuple[str, bool]] = field(default_factory=list)
    changed: asyncio.Event = field(default_factory=asyncio.Event)

    def on_data(self, key: str, payload: bytes, t: float) -> None:
        self.got.append((key, payload))
        self.changed.set()

    def on_alive(self, key: str, alive: bool, t: float) -> None:
        self.alive.append((key, alive))
        self.changed.set()

    def payloads(self, key: str | None = None) -> list[bytes]:
        return [p for k, p in self.got if key is None or k == key]

    async def until(self, cond: Callable[[], bool], what: str, poke: Callable[[], None],
                    timeout: float = 15.0) -> None:
        """Call ``poke`` (send a marker) until ``cond()``; fail after ``timeout``."""
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}; got {self.got[-5:]}")
            poke()
            self.changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.changed.wait(), 0.2)


@pytest.fixture
async def nodes(router: str, keys_dir: Path) -> AsyncIterator[Callable[[str], Node]]:
    """Open secure nodes by identity on the rule-enforcing router; all closed at the end."""
    opened: list[Node] = []

    async def make(identity: str) -> Node:
        node = Node(_settings(router, keys_dir, identity), name=identity, congestion="block")
        await node.open()
        opened.append(node)
        return node

    try:
        yield make  # type: ignore[misc]
    finally:
        for node in opened:
            await node.close()


# ------------------------------------------------------------------------ authentication
def _raw_open_fails(config: zenoh.Config) -> bool:
    config.insert_json5("connect/timeout_ms", "3000")
    try:
        session = zenoh.open(config)
    except Exception:
        return True
    session.close()
    return False


def test_valid_certificate_connects_but_none_or_foreign_does_not(router, keys_dir, other_ca):
    own = build_config(_settings(router, keys_dir, "robot1"))
    assert not _raw_open_fails(own)  # the positive control: the same config with its cert
    # no client certificate (trusts the router, presents nothing)
    bare = build_config(_settings(router, keys_dir, "robot1"))
    for key in ("connect_certificate", "connect_private_key"):
        bare.insert_json5(f"transport/link/tls/{key}", "null")
    assert _raw_open_fails(bare)
    # a certificate of another CA (still trusting the fleet's router)
    foreign = build_config(_settings(router, other_ca, "robot1"))
    foreign.insert_json5("transport/link/tls/root_ca_certificate",
                         json.dumps(str(keys_dir / "ca.pem")))
    assert _raw_open_fails(foreign)
    # plain TCP to the TLS port
    plain = build_config(SessionSettings(mode="client",
                                         connect=(router.replace("tls/", "tcp/"),)))
    assert _raw_open_fails(plain)


async def test_node_with_foreign_keys_cannot_open(router, other_ca):
    node = Node(_settings(router, other_ca, "robot1"), name="foreign")
    with pytest.raises(TransportError):
        await node.open()
    await node.close()


# ---------------------------------------------------------------------------- the rules
async def _forgery_probe(make: Callable[[str], object]
                         ) -> tuple[Inbox, Inbox, Callable[[], None]]:
    """robot 2 puts on robot 1's state and on command, trajectory, shape, clock, inject
    keys; robot 1 then sends its own state; repeated until robot 3 (subscribed to
    robot/1/state) and the supervisor (subscribed to everything) both got it
    :data:`MARKERS` times (so the forgeries of several rounds were sent after both
    subscriptions were in place)."""
    r1, r2, r3, sup = [await make(i)  # type: ignore[misc]
                       for i in ("robot1", "robot2", "robot3", "supervisor")]
    follower, everything = Inbox(), Inbox()
    r3.subscribe(KEYS.state(1), follower.on_data)
    sup.subscribe(KEYS.everything, everything.on_data)
    forged = {KEYS.state(1): b"forged-state", KEYS.cmd(1): b"forged-cmd",
              KEYS.cmd(3): b"forged-cmd", KEYS.trajectory: b"forged-trajectory",
              KEYS.shape: b"forged-shape", KEYS.clock: b"forged-clock",
              KEYS.inject: b"forged-inject"}

    def poke() -> None:
        for key, payload in forged.items():
            r2.publish(key, payload)
        r1.publish(KEYS.state(1), b"genuine")

    def count(inbox: Inbox) -> int:
        return inbox.payloads().count(b"genuine")

    await follower.until(lambda: count(follower) >= MARKERS, "robot 1's state at 3", poke)
    await everything.until(lambda: count(everything) >= MARKERS,
                           "robot 1's state at the supervisor", poke)
    return follower, everything, poke


async def test_robot_cannot_forge_states_commands_trajectory_or_shape(nodes):
    follower, everything, _ = await _forgery_probe(nodes)
    assert set(follower.payloads()) == {b"genuine"}
    assert {k for k, _ in everything.got} == {KEYS.state(1)}
    assert set(everything.payloads()) == {b"genuine"}


async def test_control_without_rules_forgeries_arrive(open_router, keys_dir):
    """The probe above does see forgeries when the router has no rules."""
    opened: list[Node] = []

    async def make(identity: str) -> Node:
        node = Node(_settings(open_router, keys_dir, identity), name=identity,
                    congestion="block")
        await node.open()
        opened.append(node)
        return node

    try:
        follower, everything, poke = await _forgery_probe(make)
        await follower.until(lambda: b"forged-state" in follower.payloads(),
                             "the forged state at robot 3", poke)
        forged = {KEYS.cmd(1), KEYS.trajectory, KEYS.shape, KEYS.clock, KEYS.inject}
        await everything.until(lambda: forged <= {k for k, _ in everything.got},
                               "the forgeries at the supervisor", poke)
    finally:
        for node in opened:
            await node.close()


async def test_observer_puts_nothing_operator_only_inject(nodes):
    obs, op, r1, sup = [await nodes(i) for i in ("observer", "operator", "robot1", "supervisor")]
    inbox = Inbox()
    sup.subscribe(KEYS.everything, inbox.on_data)
    targets = (KEYS.state(1), KEYS.robot_events(1), KEYS.controller_events,
               KEYS.supervisor_events, KEYS.trajectory, KEYS.shape, KEYS.inject,
               KEYS.cmd(1), KEYS.clock)

    def poke() -> None:
        for key in targets:
            obs.publish(key, b"observer")
            if key != KEYS.inject:
                op.publish(key, b"operator")
        op.publish(KEYS.inject, b"operator-inject")
        r1.publish(KEYS.state(1), b"marker")

    await inbox.until(lambda: inbox.payloads().count(b"marker") >= MARKERS
                      and b"operator-inject" in inbox.payloads(), "marker and inject", poke)
    assert b"observer" not in inbox.payloads()
    assert set(inbox.payloads()) == {b"marker", b"operator-inject"}


async def test_robot_receives_only_what_it_may(nodes):
    r1, r3, sup = [await nodes(i) for i in ("robot1", "robot3", "supervisor")]
    root = Inbox()
    r1.subscribe(KEYS.state(3), root.on_data)  # the root may not receive robot 3's state
    r1.subscribe(KEYS.trajectory, root.on_data)  # ... but may receive the trajectory

    def poke() -> None:
        r3.publish(KEYS.state(3), b"state3")
        sup.publish(KEYS.trajectory, b"marker")

    await root.until(lambda: root.payloads().count(b"marker") >= MARKERS,
                     "the trajectory at robot 1", poke)
    assert root.payloads(KEYS.state(3)) == []


async def test_token_under_another_identity_is_not_seen(nodes):
    r2, sup = [await nodes(i) for i in ("robot2", "supervisor")]
    inbox = Inbox()
    sup.watch_liveliness(KEYS.everything, inbox.on_alive)
    r2.declare_token(KEYS.alive(1))  # robot 1's token, declared by robot 2
    r2.declare_token(KEYS.supervisor_alive)
    r2.declare_token(KEYS.alive(2))  # its own: the marker
    await inbox.until(lambda: (KEYS.alive(2), True) in inbox.alive, "robot 2's token",
                      lambda: None)
    assert {k for k, _ in inbox.alive} == {KEYS.alive(2)}


# ------------------------------------------------------------------------- a whole fleet
@dataclass
class SecureRunFleet(RunFleet):
    """``clusterspace run --secure`` observed by a node with the run's observer certificate."""

    async def observe(self) -> Node:
        self.changed = asyncio.Event()
        node = Node(_settings(self.seed, self.run_dir.resolve() / "keys", "observer"),
                    name="observer", congestion="block")
        await node.open()
        self.node = node
        node.subscribe(self.keys.all_states, self._on_state)
        node.subscribe(f"{self.keys.prefix}/**/events", self._on_event)  # every sender's
        node.subscribe(self.keys.trajectory, self._on_trajectory)
        node.watch_liveliness(self.keys.prefix + "/**", self._on_alive)
        return node


@pytest.mark.slow
async def test_secure_chain_holds_and_repairs_after_kill(tmp_path):
    h = SecureRunFleet("chain:3", tmp_path, start_args=["--secure", "--duration", "60"])
    try:
        await h.start()
        rec_rules = json.loads((h.run_dir / ACCESS_FILE).read_text().split("\n", 1)[1])
        assert rec_rules["access_control"]["default_permission"] == "deny"
        assert h.join_mode == "client" and h.seed.startswith("tls/")
        await settle(h)
        started = [e for e in h.events_of("started", 3)]
        assert started and started[0].detail["depends_on"] == [2]  # robot 1 not subscribed
        t0 = time.time()
        s2 = await steady(h, 3, t0, 2.0, 1.0)
        assert pair_error(h, 2, 1, 1.5, NORTH, since=s2) < 0.05
        assert pair_error(h, 3, 2, 1.5, NORTH, since=s2) < 0.05
        t_kill = h.kill("2", "KILL")
        await detect(h, 2, t_kill, "KILL")
        await h.wait_for(lambda: repair_time(h, 3, 1, t_kill) is not None, 5,
                         "robot 3 to follow robot 1")
        t_rep = repair_time(h, 3, 1, t_kill)
        assert t_rep is not None
        start = await steady(h, 3, t_rep, 5.0, 1.0)
        # 3 holds 3.0 m north of robot 1: it receives robot 1's states through the router
        assert pair_error(h, 3, 1, 3.0, NORTH, since=start) < 0.05
        assert not math.isnan(start)
    finally:
        await h.close()


# ------------------------------------------------------------------------ configurations
@pytest.mark.parametrize("ref", [*scenario_names(), "chain:5", "star:4", "potential:4"])
def test_router_config_of_every_scenario_parses(ref, keys_dir):
    sc = resolve_scenario(ref)
    conf = router_config(scenario_access(sc), tls_files(keys_dir, "router"),
                         ["tls/127.0.0.1:7447"])
    zenoh.Config.from_json5(json.dumps(conf))
    conf["access_control"]["rules"][0]["no_such_key"] = 1  # the check does reject mistakes
    with pytest.raises(Exception):  # noqa: B017 - zenoh raises its own ZError
        zenoh.Config.from_json5(json.dumps(conf))
