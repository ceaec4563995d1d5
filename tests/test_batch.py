"""``Node.subscribe(batch=...)``: samples wait on the Zenoh thread and a timer of the event loop
delivers them, each key's newest ``BATCH_DEPTH`` in order, with their receive times, on the
loop thread holding the node's lock (real Zenoh sessions on loopback)."""

from __future__ import annotations

import threading
import time

import pytest

from tests.waiting import until_async
from transport import FleetKeys, Node, SessionSettings
from transport.callbacks import BATCH_DEPTH
from transport.codec import decode, encode
from transport.exceptions import ConfigError
from transport.messages import State

TIMEOUT = 10.0
BATCH = 0.2


def _state(rid: int, seq: int) -> bytes:
    return encode(State(rid, seq, time.time(), (float(seq), 0.0, 0.0), (0.0, 0.0, 0.0)))


class _Calls:
    """What a handler saw: (key, seq, receive time, delivery time, thread, lock held)."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.rows: list[tuple[str, int, float, float, int, bool]] = []

    def __call__(self, key: str, payload: bytes, t_recv: float) -> None:
        owned = self.node.lock._is_owned()  # type: ignore[attr-defined]
        self.rows.append((key, decode(payload, State).seq, t_recv, time.monotonic(),
                          threading.get_ident(), owned))

    def seqs(self, key: str) -> list[int]:
        return [r[1] for r in self.rows if r[0] == key]

    def rounds(self) -> list[list[tuple[str, int, float, float, int, bool]]]:
        """The deliveries grouped by timer round (rounds are BATCH apart, a round's
        deliveries back to back: a gap of half a batch splits them)."""
        out: list[list[tuple[str, int, float, float, int, bool]]] = []
        for row in self.rows:
            if out and row[3] - out[-1][-1][3] < BATCH / 2:
                out[-1].append(row)
            else:
                out.append([row])
        return out


async def test_a_batch_delivers_every_sample_of_each_key_in_order_on_the_loop() -> None:
    keys = FleetKeys("batch")
    per_key = BATCH_DEPTH  # a burst no key's share of which can overflow a batch
    async with Node(SessionSettings(), name="local") as node:
        calls = _Calls(node)
        node.subscribe(keys.all_states, calls, batch=BATCH)
        before = time.time()
        for seq in range(per_key):
            for rid in (1, 2, 3):
                node.publish(keys.state(rid), _state(rid, seq))
        await until_async(lambda: len(calls.rows) == 3 * per_key, TIMEOUT,
                          "every sample delivered")
        for rid in (1, 2, 3):
            assert calls.seqs(keys.state(rid)) == list(range(per_key))
        loop_thread = threading.get_ident()
        assert all(r[4] == loop_thread and r[5] for r in calls.rows)  # on the loop, locked
        assert all(before <= r[2] <= time.time() for r in calls.rows)  # receive times
        assert node.stats.coalesced == 0
        assert node.stats.received == node.stats.delivered == 3 * per_key


async def test_a_flood_on_one_key_costs_at_most_batch_depth_deliveries_a_round() -> None:
    keys = FleetKeys("batchflood")
    n = 300
    async with Node(SessionSettings(), name="local") as node:
        calls = _Calls(node)
        node.subscribe(keys.state(1), calls, batch=BATCH)
        for seq in range(n):
            node.publish(keys.state(1), _state(1, seq))
        await until_async(lambda: bool(calls.rows) and calls.rows[-1][1] == n - 1, TIMEOUT,
                          "the newest sample delivered")
        seqs = calls.seqs(keys.state(1))
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # in order, once each
        assert all(len(r) <= BATCH_DEPTH for r in calls.rounds())
        assert len(seqs) < n  # (a burst of 300 cannot fit: some were dropped, and counted)
        assert node.stats.received == n == node.stats.delivered + node.stats.coalesced


async def test_latest_only_batches_keep_the_newest_per_key() -> None:
    keys = FleetKeys("batchlatest")
    n = 50
    async with Node(SessionSettings(), name="local") as node:
        calls = _Calls(node)
        node.subscribe(keys.all_states, calls, batch=BATCH, latest_only=True)
        for seq in range(n):
            node.publish(keys.state(1), _state(1, seq))
            node.publish(keys.state(2), _state(2, seq))
        await until_async(lambda: [r[1] for r in calls.rows[-2:]] == [n - 1, n - 1], TIMEOUT,
                          "the newest of both keys delivered")
        for round_ in calls.rounds():
            assert len(round_) == len({r[0] for r in round_})  # one per key and round
        assert node.stats.received == 2 * n == node.stats.delivered + node.stats.coalesced


async def test_an_unsubscribed_batch_delivers_nothing_more() -> None:
    keys = FleetKeys("batchunsub")
    async with Node(SessionSettings(), name="local") as node:
        calls = _Calls(node)
        node.subscribe(keys.state(1), calls, batch=BATCH)
        node.publish(keys.state(1), _state(1, 0))
        await until_async(lambda: len(calls.rows) == 1, TIMEOUT, "the first sample")
        assert node.unsubscribe(keys.state(1))
        # a second batch on the key: sample 2 is sent once it delivered sample 1, so it is
        # delivered a whole period or more after sample 1 came, by when the first batch's
        # timer, had it gone on, would have delivered sample 1 too
        later = _Calls(node)
        node.subscribe(keys.state(1), later, batch=BATCH)
        node.publish(keys.state(1), _state(1, 1))
        await until_async(lambda: len(later.rows) == 1, TIMEOUT, "sample 1, to the second")
        node.publish(keys.state(1), _state(1, 2))
        await until_async(lambda: len(later.rows) == 2, TIMEOUT, "sample 2, to the second")
        assert [r[1] for r in calls.rows] == [0]


async def test_flush_delivers_what_waits_at_once() -> None:
    keys = FleetKeys("batchflush")
    async with Node(SessionSettings(), name="local") as node:
        calls = _Calls(node)
        node.subscribe(keys.state(1), calls, batch=10.0)  # (its timer will not fire here)
        node.publish(keys.state(1), _state(1, 0))
        await until_async(lambda: node.stats.received == 1, TIMEOUT, "the sample to arrive")
        assert calls.rows == []
        node.flush()
        assert [r[1] for r in calls.rows] == [0]
        node.flush()  # nothing more waits
        assert len(calls.rows) == 1


@pytest.mark.parametrize("bad", [0.0, -1.0, 11.0, True, "0.1", float("nan")])
async def test_a_bad_batch_is_refused_naming_it(bad: object) -> None:
    async with Node(SessionSettings(), name="local") as node:
        with pytest.raises(ConfigError, match="batch"):
            node.subscribe("x/y", lambda k, p, t: None, batch=bad)  # type: ignore[arg-type]


async def test_batch_and_direct_exclude_each_other() -> None:
    async with Node(SessionSettings(), name="local") as node:
        with pytest.raises(ConfigError, match="batch and direct"):
            node.subscribe("x/y", lambda k, p, t: None, batch=0.1, direct=True)


async def test_first_sees_every_sample_on_zenohs_thread_before_its_batch() -> None:
    """``first``: one Zenoh callback runs a direct handler on every sample (even those a flood
    drops from the batch), then the sample waits for its batch as without it. (A sample this
    session publishes itself is handed over on the publishing thread.)"""
    keys = FleetKeys("batchfirst")
    n = 3 * BATCH_DEPTH
    async with Node(SessionSettings(), name="local") as node:
        calls, firsts = _Calls(node), _Calls(node)
        node.subscribe(keys.state(1), calls, batch=BATCH, first=firsts)
        for seq in range(n):
            node.publish(keys.state(1), _state(1, seq))
        await until_async(lambda: len(firsts.rows) == n and calls.rows, TIMEOUT,
                          "every sample seen first, and a batch delivered")
        await until_async(lambda: node.stats.coalesced + len(calls.rows) == n, TIMEOUT,
                          "every sample delivered or coalesced")
        assert firsts.seqs(keys.state(1)) == list(range(n))  # every one, in order
        assert all(r[5] for r in firsts.rows)  # holding the node's lock
        assert all(r[4] == threading.get_ident() for r in calls.rows)  # the batch: on the loop
        assert calls.seqs(keys.state(1)) == sorted(calls.seqs(keys.state(1)))
        # each first call came before its sample's batch delivery
        first_at = {r[1]: r[3] for r in firsts.rows}
        assert all(first_at[r[1]] <= r[3] for r in calls.rows)
        assert node.stats.received == n  # counted once


async def test_first_needs_a_batch() -> None:
    async with Node(SessionSettings(), name="local") as node:
        with pytest.raises(ConfigError, match="first needs batch"):
            node.subscribe("x/y", lambda k, p, t: None, first=lambda k, p, t: None)
