"""Insider-proof fleets (issue 26): one robot's stolen certificate can neither end a run nor
skew a clock, and on a plain fleet an anonymous peer cannot end a run either.

Real processes over real Zenoh on loopback: ``clusterspace run`` (with ``--secure``: a router
with the generated rules, real TLS), attacked by a node of the test. The forgeries go to every
events key of the fleet, the old shared ``events`` key, the clock and the attacker's own state
key, written out here as strings, so the same test runs against the code before the per-sender
keys (and failed there: see the commit message).
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from dataclasses import dataclass

import msgpack
import pytest

from agents.runs.recording import read_recording
from agents.runs.topics import REJECTED_TOPIC
from tests.fleet import REPO, RunFleet
from tests.report_schema import check_report_file
from transport.bridge import Node
from transport.codec import decode, encode
from transport.config import SessionSettings
from transport.messages import Event

pytestmark = [pytest.mark.integration, pytest.mark.timeout(200)]

#: Seconds of trajectory each attacked run lasts.
DURATION = 14.0
#: Claimed clock lead of the forged pongs (s): the issue's attack.
SKEW = 5.0
#: Pace of the forged pongs (Hz).
RATE = 1000


def _targets(prefix: str, ids: list[int], own: int | None) -> list[str]:
    """Every key an attacker could try: each events key (and the old shared one), the clock,
    and its own state key."""
    return [f"{prefix}/events", f"{prefix}/supervisor/events", f"{prefix}/controller/events",
            *(f"{prefix}/robot/{r}/events" for r in ids), f"{prefix}/clock",
            *([f"{prefix}/robot/{own}/state"] if own is not None else [])]


@dataclass
class Attacker:
    """A node of the test that forges events and answers the supervisor's pings."""

    node: Node
    prefix: str
    pings: list[float]

    @classmethod
    async def open(cls, settings: SessionSettings, prefix: str) -> Attacker:
        node = Node(settings, name="attacker", congestion="block")
        await node.open()
        me = cls(node, prefix, [])

        def on_ping(key: str, payload: bytes, t: float) -> None:
            try:
                ev = decode(payload, Event)
            except ValueError:
                return
            if ev.what == "ping" and isinstance(ev.detail.get("t1"), float):
                me.pings.append(float(ev.detail["t1"]))

        node.subscribe(f"{prefix}/clock", on_ping)
        return me

    def forge(self, keys: list[str], what: str, robot: int | None, detail: dict) -> int:
        payload = encode(Event(t=time.time(), what=what, robot=robot, detail=detail))
        for key in keys:
            self.node.publish(key, payload)
        return len(keys)


def _pong(t1: float) -> dict[str, float]:
    """A pong claiming the robot's clock is SKEW s ahead and the round trip ~0."""
    now = time.time()
    return {"t1": t1, "t2": now + SKEW, "t3": now + SKEW}


async def _flood(a: Attacker, keys: list[str], names: list[int | None], own: int | None,
                 until: float) -> int:
    """Forged pongs at RATE Hz until ``until``: each names a robot in turn, answers the latest
    ping seen (or a made-up one), on every key in turn. In its own name the attacker answers
    only pings it made up or long past: a robot vouches for its own clock (README)."""
    sent, k, t_start = 0, 0, time.time()
    while time.time() < until:
        for _ in range(RATE // 100):
            robot = names[k % len(names)]
            real = a.pings[-1] if a.pings else time.time()
            t1 = real if robot != own else real - 100.0
            a.forge([keys[k % len(keys)]], "pong", robot, _pong(t1))
            k += 1
            sent += 1
        await asyncio.sleep(max(0.0, t_start + sent / RATE - time.time()))  # pacing
    return sent


def _probes_ok(rep: dict, ids: list[int]) -> None:
    """Every robot's clock offset is within its real round trip of the truth (0: one
    machine), and no robot has more probes than pings were sent."""
    pings = DURATION / 2 + 4
    for rid in ids:
        off = rep["clock_offsets"][str(rid)]
        assert abs(off["offset_ms"]) <= max(off["rtt_ms"], 0.5), (rid, off)
        assert off["probes"] <= pings, (rid, off)


async def _attacked_run(h: RunFleet, settings: SessionSettings, own: int | None,
                        name_robots: list[int | None]) -> tuple[dict, float, int]:
    """Attack the started run for its whole duration, wait for its end; (report, seconds
    the run went on after the trajectory start, forgeries sent)."""
    await h.wait_for(h.running, 60, "the trajectory to reach every agent")
    t0 = h.trajectories[-1][1].t0
    a = await Attacker.open(settings, h.keys.prefix)
    keys = _targets(h.keys.prefix, list(h.sc.ids), own)
    try:
        sent = 0
        for robot in name_robots:  # finished, in every name, on every key
            sent += a.forge(keys, "finished", robot, {"duration": 0.1})
        # an event in another robot's name on every key
        sent += a.forge(keys, "stats", h.sc.ids[0], {"rejected": 12345, "final": False})
        sent += await _flood(a, keys, name_robots, own, t0 + DURATION - 1.0)
        # finished once more near the end, then see the run go on to its full duration
        for robot in name_robots:
            sent += a.forge(keys, "finished", robot, {"duration": 0.1})
        code = await h.wait_run(120)
        ended = time.time() - t0
    finally:
        await a.node.close()
    assert code == 0, h.run_log.read_text()[-3000:]
    log = h.run_log.read_text()
    assert "finished: the supervisor's finished event" in log, log[-2000:]
    return check_report_file(h.run_dir), ended, sent


def _rejected_on(run_dir, key: str, reason: str) -> int:
    return sum(1 for m in read_recording(run_dir / "recording.mcap")
               if m.topic == REJECTED_TOPIC and m.data["key"] == key
               and m.data["reason"] == reason)


async def test_a_robots_certificate_can_neither_end_the_run_nor_skew_a_clock(tmp_path):
    from tests.test_security import SecureRunFleet

    h = SecureRunFleet("chain:3", tmp_path, start_args=["--secure", "--duration",
                                                        str(DURATION)])
    own = 3
    seen: list[tuple[str, bytes]] = []
    try:
        await h.start()
        assert h.node is not None  # the observer's identity: a third party following the run
        h.node.subscribe(h.keys.everything, lambda k, p, t: seen.append((k, p)))
        settings = SessionSettings(mode="client", connect=(h.seed,),
                                   secure=h.run_dir.resolve() / "keys", identity=f"robot{own}")
        rep, ended, sent = await _attacked_run(h, settings, own, [None, 1, 2, 3])
    finally:
        await h.close()
    assert ended >= DURATION, ended  # no forged finished ended it early
    assert sent > DURATION * RATE * 0.5
    _probes_ok(rep, list(h.sc.ids))
    # the event in robot 1's name on robot 3's own key: rejected and counted
    assert _rejected_on(h.run_dir, f"{h.keys.prefix}/robot/3/events", "id_mismatch") >= 1
    assert rep["rejected_at_supervisor"].get("id_mismatch", 0) >= 1
    r1 = next(r for r in rep["robots"] if r["id"] == 1)
    assert r1["messages"]["rejected"] != 12345
    _readme_decodes(seen, h.keys.prefix, f"{h.keys.prefix}/robot/{own}/events")


def _readme_decodes(seen: list[tuple[str, bytes]], prefix: str, attacker: str) -> None:
    """What README's "Messages and key expressions" tells a raw client: every payload is a
    msgpack map with ``v`` 1 and a kind ``k``; an event is its key's sender's, and one whose
    ``robot`` is not the key's is a forgery (here only on the attacker's own key)."""
    kinds: dict[str, int] = {}
    for key, payload in seen:
        msg = msgpack.unpackb(payload, raw=False)
        assert isinstance(msg, dict) and msg["v"] == 1, (key, msg)
        kinds[msg["k"]] = kinds.get(msg["k"], 0) + 1
        parts = key[len(prefix) + 1:].split("/")
        if parts[-1] != "events":
            continue
        owner = int(parts[1]) if parts[0] == "robot" else None
        if msg["robot"] != owner:
            assert key == attacker, (key, msg)
    assert {"state", "event", "traj"} <= set(kinds), kinds


async def test_on_a_plain_fleet_a_finished_off_the_supervisors_key_does_not_end_the_run(
        tmp_path):
    h = RunFleet("chain:2", tmp_path, start_args=["--duration", str(DURATION / 2)])
    try:
        await h.start()
        await h.wait_for(h.running, 60, "the trajectory to reach every agent")
        t0 = h.trajectories[-1][1].t0
        a = await Attacker.open(SessionSettings(mode="client", connect=(h.seed,)),
                                h.keys.prefix)
        p = h.keys.prefix
        keys = [k for k in _targets(p, list(h.sc.ids), None) if k != f"{p}/supervisor/events"]
        try:
            for robot in (None, 1, 2):
                for key in keys:
                    rid = key.split("/")[-2]
                    a.forge([key], "finished", int(rid) if rid.isdigit() else robot,
                            {"duration": 0.1})
            code = await h.wait_run(90)
            ended = time.time() - t0
        finally:
            await a.node.close()
    finally:
        await h.close()
    assert code == 0
    assert ended >= DURATION / 2, (ended, h.run_log.read_text()[-2000:])
    assert "finished: the supervisor's finished event" in h.run_log.read_text()


def test_a_secure_router_without_rules_is_refused(tmp_path):
    keys = tmp_path / "keys"
    res = subprocess.run([sys.executable, "-m", "agents.cli", "keys", "chain:2", "--out",
                          str(keys)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    plain = tmp_path / "plain.json5"
    plain.write_text('// a comment that says access_control\n{ mode: "router", }\n')
    off = tmp_path / "off.json5"
    off.write_text(json.dumps({"access_control": {"enabled": False,
                                                  "default_permission": "deny"}}))
    for extra, why in (([], "no --config file"), (["--config", str(plain)], "not enabled"),
                       (["--config", str(off)], "not enabled")):
        res = subprocess.run([sys.executable, "-m", "agents.cli", "router", "--secure",
                              str(keys), "--listen", "tls/127.0.0.1:0", *extra], cwd=REPO,
                             capture_output=True, text=True, timeout=30)
        assert res.returncode == 2, (extra, res.stdout, res.stderr)
        assert why in res.stderr and "--allow-any-certificate" in res.stderr, res.stderr
