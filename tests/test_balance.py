"""One state out for one in (issue 27): a phase-locked follower's :class:`LeadBalance`. A
deadline step publishes and stands in for the leader state that did not come; the step on
that state when it comes publishes nothing. Down a chain no follower then adds its own
deadline steps to the ones it passes on."""

from __future__ import annotations

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from agents.robot.timing import BALANCE_BOUND, LeadBalance

news_lists = st.lists(st.integers(0, 4), max_size=300)


@given(news_lists)
def test_the_balance_stays_within_its_bound(news: list[int]) -> None:
    b = LeadBalance()
    for n in news:
        b.publish(n)
        assert -BALANCE_BOUND <= b.balance <= BALANCE_BOUND


@given(news_lists)
def test_a_step_without_a_leader_state_always_publishes(news: list[int]) -> None:
    b = LeadBalance()
    for n in news:
        assert b.publish(n) or n > 0


#: what a leader's state can do between two of the follower's steps: come on time (1), come
#: late (a deadline step without it, then the step on it: 0, 1), or come late together with
#: the next one (0, 2)
BLOCKS = {"on time": [1], "late": [0, 1], "late, merged": [0, 2]}


@given(st.lists(st.sampled_from(sorted(BLOCKS)), max_size=200))
def test_a_follower_publishes_one_state_for_each_of_its_leaders(blocks: list[str]) -> None:
    b = LeadBalance()
    out = took = 0
    for name in blocks:
        for n in BLOCKS[name]:
            out += b.publish(n)
            took += n
        assert out == took, (name, b.balance)  # (without the rule: one more per late state)


@given(st.lists(st.integers(0, 3), min_size=1, max_size=100))
def test_a_new_leader_owes_nothing(news: list[int]) -> None:
    b = LeadBalance()
    for n in news:
        b.publish(n)
    assume(b.balance != 0)
    b.reset()
    assert b.balance == 0 and b.publish(1)


def test_bad_news_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="news"):
        LeadBalance().publish(-1)
