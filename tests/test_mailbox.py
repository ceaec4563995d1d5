"""The state mailbox's accounting (transport/mailbox.py, :class:`transport.mailbox.Mailbox`), as
a property over any interleaving of arrivals and takes: every sample is counted exactly once
(taken, or dropped for a newer one), takes come oldest first, and at most ``size`` wait. A
reader blocked in :meth:`~transport.mailbox.Mailbox.wait` is woken by the next sample and never
misses one. The pure part only; a real Zenoh session feeds mailboxes in
tests/test_fuzz_agent.py and the fleet tests."""

from __future__ import annotations

import itertools
import os
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.waiting import until
from transport.exceptions import ConfigError
from transport.mailbox import Mailbox
from transport.stats import NodeStats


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


def test_wait_returns_at_once_when_a_sample_waits_and_times_out_when_none_comes():
    box = Mailbox("k", NodeStats())
    box.keep("k", b"x", 0.0)
    assert box.wait(30.0)  # (would block 30 s if it did not look first)
    box.take()
    t = time.monotonic()
    assert not box.wait(0.05)
    assert time.monotonic() - t >= 0.045  # it waited its timeout, not less
    assert not box.wait(0.0) and not box.wait(-1.0)


def _blocked_reader(box: Mailbox) -> tuple[threading.Thread, list[bool]]:
    """A thread blocked in ``box.wait(60.0)``, and where its result goes."""
    box.wait(0.0)  # (makes the eventfd)
    got: list[bool] = []
    reader = threading.Thread(target=lambda: got.append(box.wait(60.0)))
    reader.start()
    until(lambda: box._armed, 10, "the reader blocks in wait()")
    return reader, got


def test_a_blocked_reader_is_woken_by_the_next_sample():
    box = Mailbox("k", NodeStats())
    reader, got = _blocked_reader(box)
    box.keep("k", b"x", 0.0)
    reader.join(30)  # woken by the sample, long before its 60 s timeout
    assert not reader.is_alive() and got == [True]


def test_wake_ends_a_blocked_wait_without_a_sample_and_not_the_next_one():
    box = Mailbox("k", NodeStats())
    reader, got = _blocked_reader(box)
    box.wake()
    reader.join(30)  # ended by the wake, long before its 60 s timeout
    assert not reader.is_alive() and got == [False]
    t = time.monotonic()
    assert not box.wait(0.05)  # the wake was for that wait only
    assert time.monotonic() - t >= 0.045


def test_a_wake_left_from_an_earlier_wait_does_not_end_the_next_one_early():
    box = Mailbox("k", NodeStats())
    assert not box.wait(0.0)
    os.eventfd_write(box._fd, 1)  # a sample's write that came after its reader timed out
    t = time.monotonic()
    assert not box.wait(0.05)
    assert time.monotonic() - t >= 0.045


def test_no_wake_up_is_lost_over_many_handovers():
    """Writer and reader race on every round; a lost wake-up would leave the reader blocked
    until its timeout, which is far longer than the whole test."""
    box = Mailbox("k", NodeStats(), 1)
    rounds = 2_000
    timeout = 60.0
    next_round = threading.Event()

    def feed() -> None:
        for i in range(rounds):
            next_round.wait(30)
            next_round.clear()
            if i % 3:
                os.sched_yield()  # (vary who gets there first)
            box.keep("k", b"x", float(i))

    writer = threading.Thread(target=feed, daemon=True)
    writer.start()
    for _ in range(rounds):
        next_round.set()
        t = time.monotonic()
        assert box.wait(timeout)
        assert time.monotonic() - t < timeout / 2
        assert len(box.take()) == 1
    writer.join(30)
    assert not writer.is_alive()
