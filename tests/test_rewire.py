"""The potential-field re-wiring rule (:func:`cluster.rewire.rewire`), as pure logic, over
random graphs, random formations and random sets of lost robots:

- nothing of a lost robot stays (no edge, no goal term), and no lost robot is nothing but lost;
- a survivors' graph that is still rigid keeps exactly its own edges;
- the designed formation still satisfies every edge and goal term (the shape is kept), so the
  potential of the re-wired graph is zero there;
- every connected group of survivors has a goal term (the goal is kept);
- the result is rigid whenever the lost robots' neighbours can make it rigid, and it adds no
  edge when they cannot;
- nothing lost: the graph is the designed one.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cluster.exceptions import SpecificationError
from cluster.rewire import is_rigid, rewire


@st.composite
def graphs(draw: st.DrawFn) -> tuple[int, list[tuple[int, int]], np.ndarray, set[int], str]:
    n = draw(st.integers(2, 8))
    pairs = list(itertools.combinations(range(n), 2))
    chosen = draw(st.lists(st.sampled_from(pairs), min_size=1, max_size=len(pairs),
                           unique=True))
    edges = [(a, b) if draw(st.booleans()) else (b, a) for a, b in chosen]
    seed = draw(st.integers(0, 2**32 - 1))
    P = np.random.default_rng(seed).uniform(-3.0, 3.0, size=(n, 2))
    lost = set(draw(st.lists(st.integers(0, n - 1), max_size=n - 1, unique=True)))
    metric = draw(st.sampled_from(["vector", "distance"]))
    return n, edges, P, lost, metric


def _des(P: np.ndarray, pairs: list[tuple[int, int]], metric: str) -> np.ndarray:
    d = np.array([P[b] - P[a] for a, b in pairs]).reshape(-1, 2)
    return d if metric == "vector" else np.hypot(d[:, 0], d[:, 1])


def _components(nodes: list[int], edges: tuple[tuple[int, int], ...]) -> list[set[int]]:
    comps: list[set[int]] = []
    for v in nodes:
        comps.append({v})
    for a, b in edges:
        ca = next(c for c in comps if a in c)
        cb = next(c for c in comps if b in c)
        if ca is not cb:
            ca |= cb
            comps.remove(cb)
    return comps


@settings(max_examples=300, deadline=None)
@given(graphs())
def test_rewire_rule(g: tuple[int, list[tuple[int, int]], np.ndarray, set[int], str]) -> None:
    n, edges, P, lost, metric = g
    V = np.array([[0.5, -0.25]])
    goals = [(0, 0)]
    gd = np.array([V[0] - P[0]]) if metric == "vector" else np.array([np.hypot(*(V[0] - P[0]))])
    r = rewire(n, edges, _des(P, edges, metric), goals, gd, lost, metric=metric,  # type: ignore[arg-type]
               positions=P, leaders=V)
    live = [i for i in range(n) if i not in lost]
    # nothing of a lost robot stays
    assert all(a not in lost and b not in lost for a, b in r.edges)
    assert all(i not in lost for i, _ in r.goals)
    # the survivors' own edges all stay, in order, before any added one
    own = [(a, b) for a, b in edges if a not in lost and b not in lost]
    assert list(r.edges[:len(own)]) == own
    assert set(r.edges[len(own):]) == set(r.added)
    if is_rigid(live, own, metric):  # type: ignore[arg-type]
        assert r.added == () and r.rigid
    # the designed formation satisfies every edge and goal term: the shape is kept
    for (a, b), des in zip(r.edges, r.edge_des, strict=True):
        d = P[b] - P[a]
        got = (d[0], d[1]) if metric == "vector" else (float(np.hypot(*d)),)
        assert np.allclose(got, des, atol=1e-9)
    for (i, v), des in zip(r.goals, r.goal_des, strict=True):
        d = V[v] - P[i]
        got = (d[0], d[1]) if metric == "vector" else (float(np.hypot(*d)),)
        assert np.allclose(got, des, atol=1e-9)
    # every group of survivors keeps a goal
    for comp in _components(live, r.edges):
        assert any(i in comp for i, _ in r.goals)
    # rigid whenever the neighbours' pairs can make it so; no edge added otherwise
    nbrs = sorted({x for a, b in edges for x in (a, b) if (a in lost) != (b in lost)} - lost)
    best = own + [p for p in itertools.combinations(nbrs, 2)]
    can = is_rigid(live, best, metric)  # type: ignore[arg-type]
    assert r.rigid == can or is_rigid(live, own, metric)  # type: ignore[arg-type]
    if not r.rigid:
        assert r.added == ()
    assert r.rigid == is_rigid(live, r.edges, metric)  # type: ignore[arg-type]
    # only pairs of the lost robots' neighbours are added
    assert all(a in nbrs and b in nbrs for a, b in r.added)


@settings(max_examples=100, deadline=None)
@given(graphs())
def test_nothing_lost_is_the_design(g: tuple[int, list[tuple[int, int]], np.ndarray, set[int],
                                             str]) -> None:
    n, edges, P, _, metric = g
    V = np.zeros((1, 2))
    gd = np.zeros((1, 2)) if metric == "vector" else np.zeros(1)
    r = rewire(n, edges, _des(P, edges, metric), [(0, 0)], gd, set(), metric=metric,  # type: ignore[arg-type]
               positions=P, leaders=V)
    assert list(r.edges) == [tuple(e) for e in edges] and r.added == ()
    assert r.goals[0] == (0, 0)


def test_star_centre_lost_rewires_its_leaves() -> None:
    """The paper's triangle d12, d13 (vectors) loses robot 1, which holds the goal: robots 2
    and 3 get the edge 2 -> 3 with the offset the shape implies, and 2 takes the goal."""
    P = np.array([[0.0, 0.0], [-1.0, -1.5], [1.0, -1.5]])
    edges = [(0, 1), (0, 2)]
    r = rewire(3, edges, _des(P, edges, "vector"), [(0, 0)], np.zeros((1, 2)), {0},
               positions=P, leaders=np.zeros((1, 2)))
    assert r.edges == ((1, 2),) and r.added == ((1, 2),) and r.rigid
    assert np.allclose(r.edge_des[0], (2.0, 0.0))
    assert r.goals == ((1, 0),) and np.allclose(r.goal_des[0], (1.0, 1.5))


def test_without_positions_only_drops() -> None:
    """Distance potentials give no realization: the lost robot's edges are dropped, its goal
    goes to its nearest survivor with its own desired value."""
    edges = [(0, 1), (0, 2)]
    r = rewire(3, edges, [2.0, 2.0], [(0, 0)], [0.0], {0}, metric="distance")
    assert r.edges == () and r.added == () and not r.rigid
    assert r.goals[0] == (1, 0)
    assert {i for i, _ in r.goals} == {1, 2}  # robot 3 is a group of its own: a goal too


def test_bad_input_is_refused() -> None:
    with pytest.raises(SpecificationError, match="lost robot index 5"):
        rewire(3, [(0, 1)], [[1.0, 0.0]], [(0, 0)], [[0.0, 0.0]], {5})
    with pytest.raises(SpecificationError, match="metric"):
        rewire(3, [(0, 1)], [[1.0, 0.0]], [(0, 0)], [[0.0, 0.0]], set(),
               metric="manhattan")  # type: ignore[arg-type]
    with pytest.raises(SpecificationError, match="leaders"):
        rewire(2, [(0, 1)], [[1.0, 0.0]], [(0, 0)], [[0.0, 0.0]], set(),
               positions=np.zeros((2, 2)))
