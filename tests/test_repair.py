"""The repair rule and the rejoin state machine, as pure logic.

- :func:`cluster.formation.effective_tree`, over random trees, random sets of lost robots and
  both bearing frames, keeps every survivor's target position unchanged, and gives a tree
  (both bearing directions too);
- :class:`agents.robot.repair.Membership` tracks lost, returning and rejoined robots and caches the
  tree until the members or the shape change;
- :class:`agents.robot.repair.Rejoin` goes placing -> holding -> joined, and only after holding its
  place for the whole hold time.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.robot.repair import REJOIN_HOLD, REJOIN_TOLERANCE, Membership, Rejoin
from cluster.formation import effective_tree, formation_poses
from cluster.leadfollower import LeadFollower


@st.composite
def fleets(draw: st.DrawFn) -> tuple[LeadFollower, dict[str, float], set[int]]:
    n = draw(st.integers(2, 12))
    order = draw(st.permutations(range(n)))  # order[0] is the root
    parents = [-1] * n
    for k in range(1, n):
        parents[order[k]] = order[draw(st.integers(0, k - 1))]
    bearing = draw(st.sampled_from(["global", "body"]))
    direction = draw(st.sampled_from(["leader_to_follower", "follower_to_leader"]))
    lf = LeadFollower(parents, bearing=bearing, psi_direction=direction)
    shape: dict[str, float] = {}
    for i, lab in enumerate(lf.labels):
        if i == lf.root:
            continue
        shape[f"d{lab}"] = draw(st.floats(0.5, 5.0))
        shape[f"psi{lab}"] = draw(st.floats(-math.pi, math.pi))
        shape[f"phi{lab}"] = draw(st.floats(-math.pi, math.pi))
    lost = draw(st.sets(st.integers(0, n - 1), max_size=n - 1))
    return lf, shape, lost


@settings(max_examples=300, deadline=None)
@given(fleets())
def test_effective_tree_keeps_every_survivor_in_its_place(fleet):
    lf, shape, lost = fleet
    live = set(range(lf.n)) - lost
    tree = effective_tree(lf, shape, live)
    assert set(tree.parents) == live
    roots = [i for i, p in tree.parents.items() if p is None]
    assert roots == [tree.root]
    for i in live:  # every survivor reaches the root through survivors: a tree, no cycle
        seen, j = set(), i
        while tree.parents[j] is not None:
            assert j not in seen
            seen.add(j)
            j = tree.parents[j]  # type: ignore[assignment]
            assert j in live
    # where the original formation puts each survivor (reference at the origin, heading 0)
    P = formation_poses(lf, np.zeros(3), shape)
    for i, lead in tree.parents.items():
        if lead is None:
            continue
        slot = tree.slot(i, P[lead])
        assert np.allclose(slot, P[i, :2], atol=1e-9), (i, lead, slot, P[i, :2])


def test_effective_tree_promotes_the_shallowest_smallest_id():
    lf = LeadFollower([-1, 0, 0, 1])  # 0 -> {1, 2}, 1 -> 3
    shape = {"d2": 1.0, "psi2": 0.0, "phi2": 0.0, "d3": 1.0, "psi3": 1.0, "phi3": 0.0,
             "d4": 1.0, "psi4": 2.0, "phi4": 0.0}
    tree = effective_tree(lf, shape, {1, 2, 3})
    assert tree.root == 1 and tree.parents == {1: None, 2: 1, 3: 1}


def test_membership_tracks_loss_return_and_rejoin():
    lf = LeadFollower.chain(4)
    shape = {f"{k}{i}": v for i in (2, 3, 4) for k, v in (("d", 1.5), ("psi", 1.0), ("phi", 0))}
    m = Membership(lf, me=3)
    t1 = m.tree(shape, 1)
    assert t1.leader_of(3) == 2 and m.tree(shape, 1) is t1  # cached
    m.lost(2)
    assert m.tree(shape, 1).leader_of(3) == 1
    assert m.heard(2, rejoining=False) is False  # not alive: ignored
    m.appeared(2)  # back, but must rejoin first
    assert 2 in m.pending and m.tree(shape, 1).leader_of(3) == 1
    assert m.heard(2, rejoining=True) is False  # still rejoining: nothing changes
    assert m.heard(2, rejoining=False) is True  # in its place again
    assert m.tree(shape, 1).leader_of(3) == 2
    now = m.tree(shape, 1)
    t2 = m.tree(shape, 2)
    assert t2 is not now  # a new shape version rebuilds, with the same members
    assert t2 is m.tree(shape, 2)  # and is cached again
    m.lost(2)
    t3 = m.tree(shape, 2)
    assert t3 is not t2 and t3.leader_of(3) == 1  # a membership change rebuilds too


@settings(max_examples=200, deadline=None)
@given(events=st.lists(st.tuples(st.sampled_from(["appeared", "lost", "heard"]),
                                 st.integers(0, 4)), max_size=30))
def test_the_tree_is_rebuilt_only_when_the_members_change(events):
    """A fleet starting up announces every token to every robot: tokens of robots already
    counted alive (and losses of robots already lost) must not rebuild the tree."""
    lf = LeadFollower.chain(5)
    shape = {f"{k}{i}": v for i in range(2, 6) for k, v in (("d", 1.5), ("psi", 1.0), ("phi", 0))}
    m = Membership(lf, me=4)
    tree = m.tree(shape, 1)
    for what, j in events:
        before = m.members
        if what == "heard":
            m.heard(j, rejoining=j % 2 == 0)
        else:
            getattr(m, what)(j)
        now = m.tree(shape, 1)
        if m.members == before:
            assert now is tree, (what, j)
        # and the cached tree is always the one the members give
        fresh = effective_tree(lf, shape, m.members)
        assert [now.leader_of(i) for i in m.members] == [fresh.leader_of(i) for i in m.members]
        tree = now


def test_membership_marks_a_live_robot_that_turns_rejoining():
    lf = LeadFollower.chain(3)
    m = Membership(lf, me=2)
    assert m.heard(1, rejoining=True) is True  # e.g. it was hung and resumed
    assert 1 in m.pending and 1 not in m.members
    m.appeared(0)  # never lost: not pending
    assert 0 in m.members


def test_rejoin_that_is_not_active_is_a_member():
    r = Rejoin(active=False)
    assert not r.rejoining and r.update(0.0, (0.0, 0.0), (5.0, 5.0)) is None


def test_rejoin_places_once_then_holds_then_joins():
    r = Rejoin(active=True)
    assert r.phase == "placing" and r.update(0.0, (9.0, 9.0), None) is None  # slot unknown
    assert r.update(0.0, (9.0, 9.0), (1.0, 1.0)) == "place"
    assert r.phase == "holding"
    t = 0.1
    assert r.update(t, (1.0, 1.0), (1.0, 1.0)) is None  # the hold starts
    assert r.update(t + REJOIN_HOLD / 2, (1.0, 1.0 + REJOIN_TOLERANCE / 2), (1.0, 1.0)) is None
    # leaving the tolerance restarts the hold
    assert r.update(t + REJOIN_HOLD * 0.9, (1.0, 1.0 + 2 * REJOIN_TOLERANCE), (1.0, 1.0)) is None
    assert r.update(t + REJOIN_HOLD * 1.1, (1.0, 1.0), (1.0, 1.0)) is None
    assert r.rejoining
    assert r.update(t + REJOIN_HOLD * 2.2, (1.0, 1.0), (1.0, 1.0)) == "joined"
    assert not r.rejoining and r.error == 0.0


def test_resumed_robot_holds_without_being_placed():
    r = Rejoin(active=False)
    r.resumed()
    assert r.phase == "holding"
    assert r.update(0.0, (0.0, 0.0), (0.0, 0.0)) is None
    assert r.update(REJOIN_HOLD, (0.0, 0.0), (0.0, 0.0)) == "joined"


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 0.5), st.floats(0.0, 0.2)), min_size=1, max_size=60))
def test_rejoin_joins_only_after_a_full_hold_within_tolerance(steps):
    """Property: whenever it joins, the error stayed within tolerance for >= hold seconds."""
    r = Rejoin(active=False)
    r.resumed()
    t, inside_since = 0.0, None
    for dt, err in steps:
        t += dt
        inside = err <= REJOIN_TOLERANCE
        inside_since = (inside_since if inside_since is not None else t) if inside else None
        out = r.update(t, (err, 0.0), (0.0, 0.0))
        if out == "joined":
            assert inside_since is not None and t - inside_since >= REJOIN_HOLD - 1e-12
            break
