"""The state mailbox's accounting (transport/bridge.py, :class:`transport.bridge.Mailbox`), as
a property over any interleaving of arrivals and takes: every sample is counted exactly once
(taken, or dropped for a newer one), takes come oldest first, and at most ``size`` wait. The
pure part only; a real Zenoh session feeds mailboxes in tests/test_fuzz_agent.py and the fleet
tests."""

from __future__ import annotations

import itertools
import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.bridge import Mailbox, NodeStats
from transport.exceptions import ConfigError


@settings(max_examples=300, deadline=None)
@given(size=st.integers(1, 8),
       ops=st.lists(st.one_of(st.just("take"), st.integers(1, 5)), max_size=60))
def test_every_sample_is_counted_once_and_takes_keep_the_order(size, ops):
    stats = NodeStats()
    box = Mailbox("k", stats, size)
    sent: list[int] = []
    taken: list[int] = []
    for op in ops:
        if op == "take":
            got = box.take()
            assert len(got) <= size
            taken.extend(int(p) for _, p, _ in got)
        else:
            for _ in range(op):
                n = len(sent)
                sent.append(n)
                box.keep("k", str(n).encode(), float(n))
    taken.extend(int(p) for _, p, _ in box.take())
    assert box.take() == []
    assert stats.received == len(sent)
    assert stats.delivered + stats.coalesced == len(sent)
    assert stats.delivered == len(taken)
    assert all(a < b for a, b in itertools.pairwise(taken))  # oldest first, none twice
    assert set(taken) <= set(sent)
    # what was dropped is older than everything kept with it
    if sent:
        assert taken[-1] == sent[-1]  # the newest sample is never the one dropped


def test_two_threads_lose_nothing():
    stats = NodeStats()
    box = Mailbox("k", stats, 4)
    n = 20_000
    taken = 0

    def feed() -> None:
        for i in range(n):
            box.keep("k", b"x", float(i))

    t = threading.Thread(target=feed)
    t.start()
    while t.is_alive():
        taken += len(box.take())
    t.join()
    taken += len(box.take())
    assert stats.received == n
    assert taken == stats.delivered
    assert stats.delivered + stats.coalesced == n


@pytest.mark.parametrize("size", [0, -1, 1.5, True])
def test_a_size_that_is_not_a_positive_int_is_refused(size):
    with pytest.raises(ConfigError, match="size must be an int >= 1"):
        Mailbox("k", NodeStats(), size)
