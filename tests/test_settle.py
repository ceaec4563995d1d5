"""The rule by which bench/scale.py decides a chain has caught up before its window opens
(bench/fleetrun.py)."""

from __future__ import annotations

from hypothesis import assume, given
from hypothesis import strategies as st

from bench.fleetrun import STEADY_MS, STEADY_SHARE, settled

ages = st.floats(min_value=0.0, max_value=5000.0, allow_nan=False)


@given(st.lists(ages, max_size=1))
def test_one_slice_is_never_enough(medians):
    assert not settled(medians)


@given(st.lists(ages, min_size=1), ages, st.floats(min_value=0.0, max_value=1000.0))
def test_a_tail_age_that_does_not_fall_is_steady(head, before, rise):
    assert settled([*head, before, before + rise])


@given(st.lists(ages), ages, st.floats(min_value=1.001, max_value=9.9))
def test_a_tail_age_that_falls_by_more_than_the_tolerance_is_not(head, before, factor):
    drop = factor * max(STEADY_MS, STEADY_SHARE * before)
    assume(drop <= before)  # an age cannot fall below 0
    assert not settled([*head, before, before - drop])


def test_a_catch_up_seen_at_n50_settles_only_once_it_is_over():
    # median age of a 50-robot chain's tail per half second after start-up (ms)
    seen = [949.0, 754.0, 459.0, 250.0, 47.0, 45.0]
    steady = [settled(seen[:k]) for k in range(1, len(seen) + 1)]
    assert steady == [False, False, False, False, False, True]
