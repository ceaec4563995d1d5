"""The ordering rule of states and commands (agents/core/ordering.py): restarts and sequence jumps
are ordinary, reordered and duplicated messages are dropped, and no single forged message can
hide the real sender for longer than its next message sent after the forgery arrived."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from agents.core.ordering import FUTURE_TOLERANCE, newer, too_far_ahead

PERIOD = 0.05
times = st.floats(0.0, 1e4)
latency = st.floats(0.0, 0.05)
skew = st.floats(-5.0, FUTURE_TOLERANCE * 0.9)  # the sender's clock minus the receiver's


@settings(max_examples=500, deadline=None)
@given(times, st.lists(latency, min_size=2, max_size=50), skew)
def test_an_in_order_stream_is_always_taken(start, lats, offset):
    kept = None
    recv = -1.0
    for k, lat in enumerate(lats):
        sent = start + k * PERIOD  # true time
        # in-order transport (TCP): a message never arrives before the one sent before it
        t, recv = sent + offset, max(recv, sent + lat)
        assert not too_far_ahead(t, recv)
        if kept is not None:
            assert newer(t, recv, *kept)
        kept = (t, recv)


@settings(max_examples=500, deadline=None)
@given(times, latency, st.floats(-1e9, 1e9), latency, skew)
def test_one_forged_message_shadows_the_sender_at_most_until_its_next_message(
        start, lat_f, forged_t, lat_g, offset):
    recv_f = start + lat_f  # the forged message arrives (any t, any seq)
    if too_far_ahead(forged_t, recv_f):
        return  # rejected outright
    kept = (forged_t, recv_f)
    # the real sender's messages sent after the forgery arrived, one a period
    first = next(k for k in range(1, 10**6)
                 if newer(recv_f + k * PERIOD + offset, recv_f + k * PERIOD + lat_g, *kept))
    # taken at once when the clocks agree to within a period; a sender whose clock is behind
    # by b is shadowed at most b longer
    assert (first - 1) * PERIOD <= max(0.0, -offset) + 1e-9, (first, offset)


@given(times, st.floats(FUTURE_TOLERANCE + 1e-6, 1e12))
def test_a_send_time_far_ahead_is_rejected(recv, ahead):
    assert too_far_ahead(recv + ahead, recv)


@given(times, latency, st.floats(0.001, 100))
def test_a_reordered_or_duplicated_message_is_dropped(t, lat, gap):
    kept = (t, t + lat)
    assert not newer(t, t + lat + 0.001, *kept)  # the same message again, later
    assert not newer(t - gap, t + lat + 0.01, *kept)  # an older one, late


def test_a_restart_with_sequence_numbers_back_to_one_is_taken():
    # the rule never looks at seq: a restarted sender's states are newer by time
    assert newer(100.05, 100.051, 100.0, 100.001)
