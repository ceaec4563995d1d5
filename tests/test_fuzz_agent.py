"""Thousands of malformed messages thrown at a running agent: none crashes or steers it, and
every one is counted (rejected, or superseded by a newer sample before it was looked at)."""

from __future__ import annotations

import math
import random
import time

import msgpack
import pytest

from tests.fleet import FleetHarness
from transport.codec import encode
from transport.messages import SCHEMA_VERSION, State, TrajectoryMsg

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


def valid_state(rid: int, seq: int) -> dict[str, object]:
    return {"v": SCHEMA_VERSION, "k": "state", "id": rid, "seq": seq, "t": time.time(),
            "pose": [1.0, 2.0, 0.0], "vel": [0.0, 0.0, 0.0], "src": None, "role": "leader"}


def malformed(rng: random.Random, n: int) -> list[tuple[str, bytes]]:
    """(category, payload) pairs for robot 1's state key, all of which must be refused."""
    out: list[tuple[str, bytes]] = []
    base = msgpack.packb(valid_state(1, 1))
    makers = {
        "random bytes": lambda k: bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64))),
        "truncated": lambda k: base[: rng.randint(0, len(base) - 1)],
        "bit flip": lambda k: _flip(rng, base),
        "wrong version": lambda k: msgpack.packb({**valid_state(1, k),
                                                  "v": rng.choice([0, 2, 99])}),
        "wrong type": lambda k: msgpack.packb({**valid_state(1, k), "pose": "here"}),
        "bool as number": lambda k: msgpack.packb({**valid_state(1, k), "seq": True}),
        "nan pose": lambda k: msgpack.packb({**valid_state(1, k), "pose": [math.nan, 0.0, 0.0]}),
        "inf velocity": lambda k: msgpack.packb({**valid_state(1, k),
                                                 "vel": [0.0, math.inf, 0.0]}),
        "short vector": lambda k: msgpack.packb({**valid_state(1, k), "pose": [1.0, 2.0]}),
        "impersonation": lambda k: msgpack.packb(valid_state(3, k)),
        "other kind": lambda k: encode(TrajectoryMsg(rev=k, t0=time.time(), spec={"type": "sine"})),
        "not a map": lambda k: msgpack.packb([1, 2, 3]),
        "extra field": lambda k: msgpack.packb({**valid_state(1, k), "evil": 1}),
        "oversized": lambda k: msgpack.packb({**valid_state(1, k), "role": "x" * 70000}),
    }
    names = list(makers)
    for k in range(n):
        name = names[k % len(names)]
        out.append((name, makers[name](k + 2)))
    return out


def _flip(rng: random.Random, data: bytes) -> bytes:
    """Flip bits until the payload is no longer a valid state (most flips break it)."""
    from transport.codec import decode

    b = bytearray(data)
    for _ in range(50):
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
        try:
            decode(bytes(b), State)
        except ValueError:
            return bytes(b)
    return b"\xc1"  # never-valid msgpack byte


async def test_agent_survives_and_counts_thousands_of_malformed_messages(tmp_path):
    # a long lease: a loaded machine must not drop a link (and the samples on it) mid-flood,
    # since the counts below are exact; liveliness is not what this test is about
    h = FleetHarness("chain:3", tmp_path, lease_ms=10_000)
    payloads = malformed(random.Random(1234), 2800)
    try:
        h.start_supervisor()
        await h.observe()
        await h.wait_for(lambda: h.alive.get(h.keys.supervisor_alive), 20, "the supervisor")
        h.start_agent(2)  # robot 2 follows robot 1, which is absent: only our bytes arrive
        await h.wait_for(lambda: h.events_of("stats", 2), 20, "robot 2's first stats")
        still = h.latest(2)
        assert still is not None
        rev_before = h.events_of("stats", 2)[-1].detail["traj_rev"]
        node = h.node
        assert node is not None
        key = h.keys.state(1)
        # the peers gossip their way to a direct link: until the agent has counted a probe of
        # ours, what we send may have no route to it (and may be lost). So probe until one is
        # counted, then count from the agent's next report on: a baseline.
        probes = 0

        def accounted() -> int:
            ev = h.events_of("stats", 2)
            return int(ev[-1].detail["rejected"] + ev[-1].detail["superseded"]) if ev else 0

        while True:
            node.publish(key, b"\xc1")  # never-valid msgpack
            probes += 1
            try:  # (a stats event comes every 2 s)
                await h.wait_for(lambda: accounted() > 0, 2.5, "robot 2 to count a probe")
                break
            except AssertionError:
                if probes >= 12:  # 30 s
                    raise
        n_stats = len(h.events_of("stats", 2))
        await h.wait_for(lambda: len(h.events_of("stats", 2)) > n_stats, 5, "a fresh report")
        baseline = accounted()
        started = time.monotonic()
        # the observer's puts block instead of dropping when Zenoh's queue is full, so every
        # payload reaches the agent however loaded the machine is, and the counts are exact
        # bursts of 1..20, each followed by one control period of robot 2 (its next state),
        # so the agent empties its mailbox between bursts: every sample is looked at, and
        # only a backlog beyond the mailbox's size would be counted as superseded
        rng = random.Random(99)
        k = 0
        while k < len(payloads):
            for _, payload in payloads[k : k + rng.randint(1, 20)]:
                node.publish(key, payload)
                k += 1
            seq = h.latest(2).seq  # type: ignore[union-attr]
            await h.wait_for(lambda s=seq: h.latest(2).seq > s, 5, "robot 2's next state")
        # bad trajectories and shapes straight on the fleet's keys (bypassing the supervisor)
        node.publish(h.keys.trajectory, encode(TrajectoryMsg(rev=50, t0=time.time(),
                                                          spec={"type": "spiral"})))
        node.publish(h.keys.trajectory, b"\x93\x01\x02")
        sent = len(payloads) + 2

        def counted() -> bool:
            ev = h.events_of("stats", 2)
            if not ev:
                return False
            d = ev[-1].detail
            return d["rejected"] + d["superseded"] - baseline >= sent

        await h.wait_for(counted, 30, f"robot 2 to account for all {sent} bad messages")
        elapsed = time.monotonic() - started
        d = h.events_of("stats", 2)[-1].detail
        assert d["rejected"] + d["superseded"] - baseline == sent, (baseline, d)
        assert d["rejected"] > 200, d  # (at least the newest of every burst was looked at)
        reasons = d["rejected_by_reason"]
        for reason in ("msgpack", "version", "type", "non_finite", "id_mismatch", "too_large",
                       "not_a_map", "kind"):
            assert reasons.get(reason, 0) > 0, (reason, reasons)
        # not steered: robot 2 has no valid leader state, so it has not moved
        now = h.latest(2)
        assert now is not None and now.seq > still.seq
        assert math.hypot(now.pose[0] - still.pose[0], now.pose[1] - still.pose[1]) < 1e-6
        assert d["traj_rev"] == rev_before  # the bad trajectories were not taken
        assert h.procs["agent2"].popen.poll() is None
        # rate-limited logging: at most one line a second, not one per drop
        warnings = [ln for ln in h.procs["agent2"].text().splitlines() if "dropped message" in ln]
        assert 0 < len(warnings) <= elapsed + 2, (len(warnings), elapsed)
    finally:
        codes = await h.close()
    assert codes.get("agent2") == 0, codes
