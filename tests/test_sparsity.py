"""Tests of the sparsity of every definition's Jacobians and the dependencies derived from it.

A robot agent subscribes to exactly the robots its controller block depends on, and that set is
derived from the nonzero pattern of ``J`` (``ClusterDefinition.dependencies``), never written by
hand. These tests pin the derived sets down by hand for each family, check ``is_distributed``,
and check the block forms the paper draws: eqs. (14)-(15) for lead-follower stars, the
ancestor-path fill-in of the global ``J^-1`` of chains, and the constant incidence form (19) of
vector potential fields.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cluster.base import ClusterDefinition
from cluster.leadfollower import LeadFollower
from cluster.lfkin import lf_local_inverse
from cluster.potential import PotentialField
from cluster.structure import VirtualStructure
from cluster.triangle import TriangleCentroid

PATH5 = [(0, 1), (1, 2), (2, 3), (3, 4)]
TREE7 = [-1, 0, 0, 1, 1, 4, 2]  # robot 0 leads 1 and 2, 1 leads 3 and 4, 4 leads 5, 2 leads 6


def ancestors(parents: list[int], i: int) -> set[int]:
    out: set[int] = set()
    while parents[i] >= 0:
        i = parents[i]
        out.add(i)
    return out


def everyone(n: int) -> dict[int, frozenset[int]]:
    return {i: frozenset(range(n)) for i in range(n)}


def leader_and_self(parents: list[int]) -> dict[int, frozenset[int]]:
    return {i: frozenset({i} | ({p} if p >= 0 else set())) for i, p in enumerate(parents)}


def graph_neighbours(n: int, edges: list[tuple[int, int]]) -> dict[int, frozenset[int]]:
    out = {i: {i} for i in range(n)}
    for a, b in edges:
        out[a].add(b)
        out[b].add(a)
    return {i: frozenset(s) for i, s in out.items()}


DEPENDENCY_TABLE: list[tuple[str, Callable[[], ClusterDefinition], dict[int, frozenset[int]],
                             bool]] = [
    # name, definition, expected dependencies by robot index, is_distributed
    ("triangle", lambda: TriangleCentroid(), everyone(3), False),
    ("triangle-offset", lambda: TriangleCentroid(heading_offset=np.pi), everyone(3), False),
    ("chain2", lambda: LeadFollower.chain(2), leader_and_self([-1, 0]), True),
    ("chain6-global", lambda: LeadFollower.chain(6), leader_and_self([-1, 0, 1, 2, 3, 4]), True),
    ("chain6-body", lambda: LeadFollower.chain(6, bearing="body"),
     leader_and_self([-1, 0, 1, 2, 3, 4]), True),
    ("star6-global", lambda: LeadFollower.star(6), leader_and_self([-1, 0, 0, 0, 0, 0]), True),
    ("star6-body", lambda: LeadFollower.star(6, bearing="body"),
     leader_and_self([-1, 0, 0, 0, 0, 0]), True),
    ("tree7-body", lambda: LeadFollower(TREE7, bearing="body"), leader_and_self(TREE7), True),
    ("tree-root-last", lambda: LeadFollower([3, 3, 1, -1]), leader_and_self([3, 3, 1, -1]),
     True),
    ("pf-paper-triangle", lambda: PotentialField(3, [(0, 1), (0, 2)], [(0, 0)]),
     graph_neighbours(3, [(0, 1), (0, 2)]), True),
    ("pf-path5-vector", lambda: PotentialField(5, PATH5, [(0, 0)]),
     graph_neighbours(5, PATH5), True),
    ("pf-path5-goals-on-ends", lambda: PotentialField(5, PATH5, [(0, 0), (4, 0)]),
     graph_neighbours(5, PATH5), True),
    ("pf-path5-distance", lambda: PotentialField(5, PATH5, [(0, 0)], metric="distance"),
     graph_neighbours(5, PATH5), True),
    ("pf-both-directions", lambda: PotentialField(4, [(0, 1), (1, 0), (2, 3), (1, 2)], [(0, 0)]),
     graph_neighbours(4, [(0, 1), (2, 3), (1, 2)]), True),
    ("pf-complete4", lambda: PotentialField(4, [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]),
     everyone(4), False),
    ("vs2", lambda: VirtualStructure([(0, 0), (1, 0)]), everyone(2), False),
    ("vs3", lambda: VirtualStructure([(0, 1), (-1, -1), (1, -1)]), everyone(3), False),
    ("vs5", lambda: VirtualStructure([(0, 0), (2, 0), (2, 1), (0, 1.5), (1, 3)]), everyone(5),
     False),
]


@pytest.mark.parametrize(("make", "expected", "distributed"),
                         [pytest.param(m, e, d, id=name) for name, m, e, d in DEPENDENCY_TABLE])
def test_dependencies_and_is_distributed(
    make: Callable[[], ClusterDefinition], expected: dict[int, frozenset[int]], distributed: bool
) -> None:
    D = make()
    assert D.dependencies() == expected
    assert D.is_distributed() is distributed


@pytest.mark.parametrize(("make", "expected"),
                         [pytest.param(m, e, id=name) for name, m, e, _ in DEPENDENCY_TABLE])
def test_dependencies_do_not_depend_on_the_sampled_configurations(
    make: Callable[[], ClusterDefinition], expected: dict[int, frozenset[int]]
) -> None:
    D = make()
    for seed in (1, 2, 3):
        assert D.dependencies(D.sparsity(samples=3, seed=seed)) == expected


@st.composite
def lead_follower_trees(draw: st.DrawFn) -> LeadFollower:
    """A lead-follower cluster over a random tree (any robot the root, any shape), either
    bearing frame and either psi direction (the default labels and ``min_distance``: the
    sampled rule draws leader distances from [0.5, 5] m)."""
    n = draw(st.integers(1, 12))
    order = draw(st.permutations(range(n)))
    parents = [-1] * n
    for k in range(1, n):  # each robot after the first leads from one placed before it
        parents[order[k]] = order[draw(st.integers(0, k - 1))]
    return LeadFollower(parents, bearing=draw(st.sampled_from(["global", "body"])),
                        psi_direction=draw(st.sampled_from(["leader_to_follower",
                                                            "follower_to_leader"])))


@settings(max_examples=60, deadline=None)
@given(lead_follower_trees(), st.integers(0, 2**31))
def test_lead_follower_closed_form_dependencies_equal_the_sampled_rule(
    D: LeadFollower, seed: int
) -> None:
    # an agent uses the closed form (no Jacobians sampled at start-up); the base class derives
    # the same sets from the nonzero pattern of sampled Jacobians
    assert D.dependencies() == D.dependencies(D.sparsity(samples=3, seed=seed))
    assert D.dependencies() == leader_and_self([int(p) for p in D.parents])


def test_potential_field_dependencies_match_its_neighbour_sets() -> None:
    D = PotentialField(5, PATH5, [(0, 0), (4, 0)])
    deps = D.dependencies()
    for i in range(5):
        assert deps[i] == D.neighbours(i) | {i}


@pytest.mark.parametrize("make", [lambda: TriangleCentroid(), lambda: LeadFollower(TREE7),
                                  lambda: PotentialField(5, PATH5, [(0, 0)]),
                                  lambda: VirtualStructure([(0, 1), (-1, -1), (1, -1)])],
                         ids=["triangle", "tree", "pf", "vs"])
def test_row_groups_partition_the_cluster_vector(make: Callable[[], ClusterDefinition]) -> None:
    D = make()
    rows = [r for g in D.row_groups() for r in g]
    assert sorted(rows) == list(range(D.m))
    for i in range(D.n):
        assert set(D.block_rows(i)) <= set(range(D.m))


def test_centralized_definitions_are_dense_and_lead_follower_density_falls_as_1_over_n() -> None:
    tri = TriangleCentroid().sparsity()
    assert tri.block_pattern().all()  # every group of variables touches every robot
    assert tri.inverse_block_pattern().all()
    dens = [LeadFollower.chain(n).sparsity().density() for n in (3, 6, 12, 24)]
    assert all(a > b for a, b in itertools.pairwise(dens))
    assert dens[-1] < 0.1 < tri.density()


# ------------------------------------------------------------------------ eqs. (14), (15)
@pytest.mark.parametrize("bearing", ["global", "body"])
def test_star_jacobian_has_the_block_form_of_eq_14(bearing: str) -> None:
    n = 5
    D = LeadFollower.star(n, bearing=bearing)
    sp = D.sparsity()
    expected = np.zeros((n, n), dtype=bool)
    expected[:, 0] = True  # every row group touches the leader ...
    expected[np.arange(n), np.arange(n)] = True  # ... and its own robot, nothing else
    np.testing.assert_array_equal(sp.block_pattern(), expected)
    r = D.random_configuration(np.random.default_rng(0))
    J = D.jacobian(r)
    np.testing.assert_array_equal(J[0:3, 0:3], np.eye(3))  # the leader's block is I
    for i in range(1, n):
        A, B = J[3 * i : 3 * i + 3, 0:3], J[3 * i : 3 * i + 3, 3 * i : 3 * i + 3]
        np.testing.assert_allclose(A[:2, :2], -B[:2, :2], atol=1e-15)  # relative position
        assert B[2, 2] == 1.0 and A[2, 2] == 0.0  # phi_i = th_i
        assert A[1, 2] == (-1.0 if bearing == "body" else 0.0)


@pytest.mark.parametrize("bearing", ["global", "body"])
def test_star_inverse_jacobian_has_the_block_form_of_eq_15(bearing: str) -> None:
    """Follower i's rows of J^-1 touch only the root's block and its own block."""
    n = 5
    D = LeadFollower.star(n, bearing=bearing)
    sp = D.sparsity()
    expected = np.zeros((n, n), dtype=bool)
    expected[:, 0] = True
    expected[np.arange(n), np.arange(n)] = True
    np.testing.assert_array_equal(sp.inverse_block_pattern(), expected)
    c = D.kin(D.random_configuration(np.random.default_rng(1)))
    Ji = D.inverse_jacobian(c)
    for i in range(1, n):
        lead = Ji[3 * i : 3 * i + 3, 0:3]
        # eq. (15)'s "I": the follower moves with the leader's position; its heading phi_i is
        # its own variable, so that entry is 0, and a body-frame bearing adds the swing term
        np.testing.assert_array_equal(lead[:2, :2], np.eye(2))
        assert lead[2, 2] == 0.0
        assert (lead[:2, 2] != 0).all() == (bearing == "body")


def test_chain_inverse_jacobian_is_dense_along_the_ancestor_path() -> None:
    """The global J^-1 of a chain is block lower-triangular and full below the diagonal:
    moving robot k's variables moves every robot behind it. A follower therefore does not
    use its rows of the global J^-1; its local block ``dr_i = M_i dr_l + C_i dc_i`` needs only
    its leader's velocity, which already carries the whole ancestor path's motion. That is the
    distributed form (checked here as the recursion the global matrix satisfies)."""
    n = 6
    for bearing in ("global", "body"):
        D = LeadFollower.chain(n, bearing=bearing)
        pattern = D.sparsity().inverse_block_pattern()
        np.testing.assert_array_equal(pattern, np.tril(np.ones((n, n), dtype=bool)))
        c = D.kin(D.random_configuration(np.random.default_rng(2)))
        Ji = D.inverse_jacobian(c)
        cb = c.reshape(n, 3)
        M, C = lf_local_inverse(cb[1:], cb[:-1, 2], D.body)
        for i in range(1, n):
            local = M[i - 1] @ Ji[3 * (i - 1) : 3 * i]
            local[:, 3 * i : 3 * i + 3] += C[i - 1]
            np.testing.assert_allclose(Ji[3 * i : 3 * i + 3], local, atol=1e-12)


def test_tree_inverse_jacobian_follows_each_robots_ancestors() -> None:
    D = LeadFollower(TREE7)
    pattern = D.sparsity().inverse_block_pattern()
    for i in range(7):
        expected = ancestors(TREE7, i) | {i}
        assert set(np.flatnonzero(pattern[i]).tolist()) == expected


# ------------------------------------------------------------------------------- eq. (19)
def test_vector_potential_jacobian_is_the_constant_incidence_form_of_eq_19() -> None:
    edges = [(0, 1), (0, 2), (1, 2)]
    D = PotentialField(3, edges, [(0, 0)])
    rng = np.random.default_rng(3)
    J = D.jacobian(D.random_configuration(rng))
    incidence = np.array([[-1, 1, 0], [-1, 0, 1], [0, -1, 1], [-1, 0, 0]], dtype=float)
    pos_cols = [3 * i + k for i in range(3) for k in (0, 1)]
    np.testing.assert_array_equal(J[: 2 * 4][:, pos_cols], np.kron(incidence, np.eye(2)))
    np.testing.assert_array_equal(J[: 2 * 4][:, 2::3], 0.0)  # edges do not see headings
    np.testing.assert_array_equal(J[8:, 2::3], np.eye(3))  # headings
    for _ in range(5):
        r = D.random_configuration(rng)
        np.testing.assert_array_equal(D.jacobian(r), J)
        np.testing.assert_array_equal(D.inverse_jacobian(D.kin(r)),
                                      D.inverse_jacobian(D.kin(D.random_configuration(rng))))


def test_potential_block_rows_are_the_edges_touching_the_robot() -> None:
    D = PotentialField(5, PATH5, [(0, 0), (4, 0)])
    for i in range(5):
        rows = D.block_rows(i)
        names = {D.names[r] for r in rows}
        touching = {f"{a + 1}_{b + 1}" for a, b in PATH5 if i in (a, b)}
        expected = {f"{ax}{s}" for s in touching for ax in "xy"} | {f"phi{i + 1}"}
        expected |= {f"g{ax}{i + 1}_0" for ax in "xy"} if i in (0, 4) else set()
        assert names == expected
