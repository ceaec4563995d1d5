"""Tests of singular configurations and bad input: clear errors naming the problem, never NaN.

Near a singularity every definition either returns finite values (and reports a large but
finite condition number) or raises :class:`SingularityError`, a ``ValueError`` carrying a
finite or infinite ``condition``; exactly at it, it raises. Specifications that cannot be met
(shapes, leader trees, potential-field graphs, vector lengths, NaN) raise
:class:`SpecificationError` naming what is wrong.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

import numpy as np
import pytest
from numpy.typing import NDArray

from cluster.base import ClusterDefinition
from cluster.exceptions import NotInvertibleError, SingularityError, SpecificationError
from cluster.leadfollower import LeadFollower
from cluster.lfkin import lf_blocks, validate_parents
from cluster.potential import PotentialField
from cluster.structure import VirtualStructure
from cluster.triangle import TriangleCentroid

FloatArray = NDArray[np.float64]
PI = np.pi
EPSILONS = [1e-1, 1e-3, 1e-5, 1e-6, 1e-7, 1e-9, 1e-12, 1e-15, 0.0]

EQUILATERAL = [(math.cos(a), math.sin(a)) for a in PI / 2 + 2 * PI / 3 * np.arange(3)]


def poses(*rows: tuple[float, float, float]) -> FloatArray:
    return np.array(rows, dtype=np.float64).reshape(-1)


# Each path maps eps >= 0 to a robot-space vector that is singular at eps = 0.
PATHS: list[tuple[str, Callable[[], ClusterDefinition], Callable[[float], FloatArray]]] = [
    ("triangle-p-to-0", lambda: TriangleCentroid(),
     lambda e: poses((1, 2, 0.3), (1 + e, 2 - e, 0), (4, -1, 1))),
    ("triangle-q-to-0", lambda: TriangleCentroid(),
     lambda e: poses((1, 2, 0.3), (-3, 0, 0), (1 - e, 2, 1))),
    ("triangle-robot1-at-centroid", lambda: TriangleCentroid(),
     lambda e: poses((0, 0, 0), (2, 1, 0), (-2, -1 + e, 0))),
    ("follower-on-leader-global", lambda: LeadFollower.chain(3),
     lambda e: poses((0, 0, 0), (2, 0, 0), (2 + e, e, 1))),
    ("follower-on-leader-body", lambda: LeadFollower.star(3, bearing="body"),
     lambda e: poses((1, 1, 2), (1 - e, 1, 0), (3, 3, 1))),
    ("distance-potential-coincident", lambda: PotentialField(
        3, [(0, 1), (1, 2), (2, 0)], [(0, 0)], metric="distance"),
     lambda e: poses((3, 1, 0), (3, 1 + e, 0), (5, 5, 0))),
    ("distance-potential-on-leader", lambda: PotentialField(
        2, [(0, 1)], [(0, 0)], metric="distance"),
     lambda e: poses((e, 0, 0), (2, 2, 0))),
    ("vs-all-coincide", lambda: VirtualStructure([(0, 0), (1, 0), (0, 1)]),
     lambda e: poses((1, 1, 0), (1 + e, 1, 0), (1, 1 + e, 0))),
    # the mirror image of an equilateral structure: every rotation fits it equally well
    ("vs-mirror-equilateral", lambda: VirtualStructure(EQUILATERAL),
     lambda e: poses(*[(x, (2 * e - 1) * y, 0.0) for x, y in EQUILATERAL])),
]


def finite_or_singular(f: Callable[[], FloatArray | float]) -> bool:
    """True if f returned finite values, False if it raised SingularityError; fails on NaN."""
    try:
        out = np.asarray(f(), dtype=np.float64)
    except SingularityError as err:
        assert isinstance(err.condition, float)
        assert not math.isnan(err.condition) and err.condition > 0
        assert f"(condition number {err.condition:.3g})" in str(err)  # the one it carries
        return False
    assert np.all(np.isfinite(out)), out
    return True


@pytest.mark.parametrize(("make", "path"),
                         [pytest.param(m, p, id=name) for name, m, p in PATHS])
def test_approaching_a_singularity_never_gives_nan(
    make: Callable[[], ClusterDefinition], path: Callable[[float], FloatArray]
) -> None:
    D = make()
    far = path(EPSILONS[0])  # well away from the singularity: everything is finite
    assert finite_or_singular(lambda: D.jacobian(far))
    assert finite_or_singular(lambda: D.condition(far))
    assert finite_or_singular(lambda: D.kin(far))
    for eps in EPSILONS:
        r = path(eps)
        finite_or_singular(lambda r=r: D.jacobian(r))  # type: ignore[misc]
        finite_or_singular(lambda r=r: D.condition(r))  # type: ignore[misc]
        if finite_or_singular(lambda r=r: D.kin(r)):  # type: ignore[misc]
            c = D.kin(r)
            if not isinstance(D, PotentialField):
                finite_or_singular(lambda c=c: D.invkin(c))  # type: ignore[misc]
                finite_or_singular(lambda c=c: D.inverse_jacobian(c))  # type: ignore[misc]
    with pytest.raises(SingularityError) as info:
        D.jacobian(path(0.0))
    assert info.value.condition > 1e6 or math.isinf(info.value.condition)


@pytest.mark.parametrize(("make", "path"),
                         [pytest.param(m, p, id=name) for name, m, p in PATHS
                          if not name.startswith("distance-potential")])
def test_condition_number_grows_toward_the_singularity(
    make: Callable[[], ClusterDefinition], path: Callable[[float], FloatArray]
) -> None:
    """The reported condition number warns before the error. (Distance potentials are left
    out: their J holds unit vectors, well conditioned up to the point where the direction is
    undefined, so only the error at coincidence warns there.)"""
    D = make()
    far, near = D.condition(path(1e-1)), D.condition(path(1e-4))
    assert math.isfinite(far) and math.isfinite(near)
    assert near > 10 * far


@pytest.mark.parametrize(
    "r",
    [poses((0, 0, 0), (0, 0, 0), (1, 1, 0)), poses((0, 0, 0), (1, 1, 0), (0, 0, 0)),
     poses((0, 0, 0), (1, 2, 0), (-1, -2, 0)), poses((5, 5, 1), (5, 5, 2), (5, 5, 3))],
    ids=["p=0", "q=0", "robot1-at-centroid", "all-coincide"],
)
def test_triangle_singular_configurations_raise_in_kin_and_jacobian(r: FloatArray) -> None:
    D = TriangleCentroid()
    for f in (D.kin, D.jacobian):
        with pytest.raises(SingularityError, match="robot 1 must be apart") as info:
            f(r)
        assert info.value.condition > 1.0


@pytest.mark.parametrize(
    ("p", "q", "beta", "what"),
    [(0.0, 3.0, 0.5, "p"), (1e-9, 3.0, 0.5, "p"), (2.0, 0.0, 1.0, "q"), (-1.0, 2.0, 0.0, "p"),
     (2.0, 2.0, PI, "rho"), (3.0, 3.0, -PI, "rho")],
)
def test_triangle_singular_cluster_vectors_raise_in_invkin(
    p: float, q: float, beta: float, what: str
) -> None:
    D = TriangleCentroid()
    c = np.array([0, 0, 0.4, 0, 0, 0, p, q, beta])
    for f in (D.invkin, D.inverse_jacobian):
        with pytest.raises(SingularityError, match=f"{what} below"):
            f(c)


def test_follower_on_its_leader_raises_everywhere() -> None:
    D = LeadFollower.chain(3)
    r = poses((0, 0, 0), (2, 0, 0), (2, 0, 1))
    for f in (D.kin, D.jacobian):
        with pytest.raises(SingularityError, match=r"follower index 2 .* from its leader 1"):
            f(r)
    with pytest.raises(SingularityError, match="bearing is undefined"):
        lf_blocks(r.reshape(3, 3), D.parents)
    c = np.array([0, 0, 0, 2, 0, 0, 0.0, 1.0, 0])
    for f in (D.invkin, D.inverse_jacobian):
        with pytest.raises(SingularityError, match="follower 3 has distance d=0"):
            f(c)
    c[6] = -1.0  # a negative distance is no better
    with pytest.raises(SingularityError, match="follower 3"):
        D.invkin(c)


def test_distance_potential_coincident_robots_raise_in_jacobian_and_pseudo_inverse() -> None:
    D = PotentialField(3, [(0, 1), (1, 2), (2, 0)], [(0, 0)], metric="distance")
    r = poses((1, 1, 0), (1, 1, 0), (4, 0, 0))
    for f in (D.jacobian, D.pseudo_inverse_jacobian):
        with pytest.raises(SingularityError, match="robots 1 and 2 coincide"):
            f(r)
    with pytest.raises(SingularityError, match="robot 1 sits on its virtual leader"):
        D.jacobian(poses((0, 0, 0), (1, 1, 0), (4, 0, 0)))


def test_virtual_structure_degenerate_fit_and_folded_shape_raise() -> None:
    D = VirtualStructure(EQUILATERAL)
    mirrored = poses(*[(x, -y, 0.0) for x, y in EQUILATERAL])
    for f in (D.kin, D.jacobian):
        with pytest.raises(SingularityError, match="no unique rotation"):
            f(mirrored)
    # sigma that turns the structure inside out: the fit would flip it round
    c = np.zeros(D.m)
    c[3:6] = -3.0 * D.basis.T @ np.asarray(D.points).reshape(-1)
    assert float(np.sum((D.points + (D.basis @ c[3:6]).reshape(3, 2)) * D.points)) <= 0
    for f in (D.invkin, D.inverse_jacobian):
        with pytest.raises(SingularityError, match="turn it around"):
            f(c)


# ------------------------------------------------------------------------ shape refusals
SHAPE_REFUSALS: list[tuple[str, Callable[[], ClusterDefinition], dict[str, float], str]] = [
    ("triangle-negative-p", lambda: TriangleCentroid(), {"p": -1.0}, r"p=-1\.0"),
    ("triangle-p-zero", lambda: TriangleCentroid(), {"p": 0.0, "q": 2.0}, "must be > 0"),
    ("triangle-q-zero", lambda: TriangleCentroid(), {"q": 0.0}, r"q=0\.0"),
    ("triangle-rho-zero", lambda: TriangleCentroid(), {"p": 2.0, "q": 2.0, "beta": PI},
     "robot 1 on the centroid"),
    ("triangle-rho-nearly-zero", lambda: TriangleCentroid(),
     {"p": 2.0, "q": 2.0 + 1e-5, "beta": PI}, "centroid"),
    ("triangle-unknown", lambda: TriangleCentroid(), {"p": 2.0, "gamma": 1.0}, "'gamma'"),
    ("triangle-nan", lambda: TriangleCentroid(), {"beta": float("nan")}, "beta must be finite"),
    ("lf-negative-d", lambda: LeadFollower.star(3), {"d2": -1.0}, "d2=-1.0"),
    ("lf-zero-d", lambda: LeadFollower.chain(3), {"d3": 0.0}, "d3=0.0"),
    ("lf-unknown", lambda: LeadFollower.chain(3), {"d4": 1.0}, "'d4'"),
    ("lf-root-has-no-shape", lambda: LeadFollower.chain(3), {"d1": 1.0}, "'d1'"),
    ("lf-nan", lambda: LeadFollower.chain(3), {"psi2": float("inf")}, "psi2 must be finite"),
    ("pf-unknown", lambda: PotentialField(2, [(0, 1)]),
     {"x1_2": 1.0, "y1_2": 0.0, "gx1_0": 0.0, "gy1_0": 0.0, "x2_1": 1.0}, "'x2_1'"),
    ("pf-missing", lambda: PotentialField(2, [(0, 1)]), {"x1_2": 1.0, "y1_2": 0.0},
     r"missing \['gx1_0', 'gy1_0'\]"),
    ("pf-nan", lambda: PotentialField(2, [(0, 1)]),
     {"x1_2": float("nan"), "y1_2": 0.0, "gx1_0": 0.0, "gy1_0": 0.0}, "x1_2 must be finite"),
    ("pf-distance-negative", lambda: PotentialField(2, [(0, 1)], metric="distance"),
     {"d1_2": -2.0, "g1_0": 1.0}, r"> 0: \['d1_2'\]"),
    ("pf-distance-zero-goal", lambda: PotentialField(2, [(0, 1)], metric="distance"),
     {"d1_2": 2.0, "g1_0": 0.0}, "'g1_0'"),
    ("vs-unknown", lambda: VirtualStructure([(0, 0), (1, 0)]), {"sigma0": 0.1}, "'sigma0'"),
    ("vs-nan", lambda: VirtualStructure([(0, 0), (1, 0)]), {"phi1": float("nan")},
     "phi1 must be finite"),
]


@pytest.mark.parametrize(("make", "shape", "match"),
                         [pytest.param(m, s, x, id=name) for name, m, s, x in SHAPE_REFUSALS])
def test_check_shape_refuses(
    make: Callable[[], ClusterDefinition], shape: dict[str, float], match: str
) -> None:
    D = make()
    with pytest.raises(SpecificationError, match=match):
        D.check_shape(shape)
    with pytest.raises(SpecificationError, match=match):  # desired() validates the same way
        D.desired(np.zeros(3), np.zeros(3), shape)


def test_inconsistent_cycle_names_every_edge_of_the_cycle_and_only_those() -> None:
    # robots 1-2-3 form a cycle whose vectors do not sum to zero; 3-4 is a consistent spur
    D = PotentialField(4, [(0, 1), (1, 2), (2, 0), (2, 3)], [(0, 0)])
    shape = {"x1_2": 1.0, "y1_2": 0.0, "x2_3": 0.0, "y2_3": 1.0, "x3_1": -1.0, "y3_1": -0.5,
             "x3_4": 2.0, "y3_4": 2.0, "gx1_0": 0.0, "gy1_0": 0.0}
    with pytest.raises(SpecificationError, match="inconsistent over-defined") as info:
        D.check_shape(shape)
    msg = str(info.value)
    assert all(name in msg for name in ("d1_2", "d2_3", "d3_1"))
    assert "d3_4" not in msg and "goal" not in msg
    shape["y3_1"] = -1.0  # closes the cycle: accepted
    assert D.check_shape(shape)["y3_1"] == -1.0


def test_both_directions_of_an_edge_must_agree() -> None:
    D = PotentialField(3, [(0, 1), (1, 0), (1, 2)], [(0, 0)])
    shape = {"x1_2": 1.0, "y1_2": 0.0, "x2_1": -1.2, "y2_1": 0.0, "x2_3": 0.0, "y2_3": 1.0,
             "gx1_0": 0.0, "gy1_0": 0.0}
    with pytest.raises(SpecificationError, match=r"disagree .*: d1_2, d2_1$"):
        D.check_shape(shape)
    shape["x2_1"] = -1.0
    D.check_shape(shape)


def test_two_goals_must_agree_with_the_edge_between_their_robots() -> None:
    D = PotentialField(2, [(0, 1)], [(0, 0), (1, 0)])
    shape = {"x1_2": 2.0, "y1_2": 0.0, "gx1_0": 0.0, "gy1_0": 0.0, "gx2_0": -1.0, "gy2_0": 0.0}
    with pytest.raises(SpecificationError, match="goal 2_0"):
        D.check_shape(shape)
    shape["gx2_0"] = -2.0
    D.check_shape(shape)


@pytest.mark.parametrize(
    ("n", "edges", "goals", "missing"),
    [(4, [(0, 1), (2, 3)], [(0, 0)], "[3, 4]"), (3, [(0, 1)], [(1, 0)], "[3]"),
     (2, [], [(0, 0)], "[2]"), (3, [(0, 1), (1, 2)], [], "[1, 2, 3]")],
)
def test_vector_field_refuses_robot_groups_without_a_goal(
    n: int, edges: list[tuple[int, int]], goals: list[tuple[int, int]], missing: str
) -> None:
    with pytest.raises(SpecificationError, match=re.escape(f"robots {missing} are not tied")):
        PotentialField(n, edges, goals)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"edges": [(0, 0)]}, r"edges\[0\] = \(0, 0\)"), ({"edges": [(0, 5)]}, r"edges\[0\]"),
     ({"edges": [(0, 1), (0, 1)]}, "duplicate entries in edges"),
     ({"edges": [(0, 1)], "goals": [(0, 3)]}, r"goals\[0\] = \(0, 3\)"),
     ({"edges": [(0, 1)], "metric": "cosine"}, "metric must be one of"),
     ({"edges": [(0, 1)], "xi": -1.0}, "xi must be >= 0"),
     ({"edges": [(0, 1)], "leaders": [(0.0, 0.0, 1.0)]}, "leaders must be")],
)
def test_potential_field_constructor_refusals(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(SpecificationError, match=match):
        PotentialField(3, **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("parents", "match"),
    [([-1, -1, 0], r"exactly one robot must have no leader \(-1\), got \[0, 1\]"),
     ([1, 0], r"exactly one robot .* got \[\]"),
     ([-1, 2, 1], r"robots \[1, 2\] are in a leader cycle"),
     ([-1, 0, 3, 4, 2], r"robots \[2, 3, 4\] are in a leader cycle"),
     ([-1, 1], "robot index 1 has invalid leader 1"),
     ([-1, 0, 5], "robot index 2 has invalid leader 5"),
     ([-1, -3], "exactly one robot|invalid leader -3"),
     ([], "parents is empty")],
    ids=["two-roots", "no-root", "cycle", "cycle-of-3", "self-leader", "out-of-range",
         "negative", "empty"],
)
def test_bad_leader_trees_are_refused(parents: list[int], match: str) -> None:
    with pytest.raises(SpecificationError, match=match):
        validate_parents(parents)
    with pytest.raises(SpecificationError, match=match):
        LeadFollower(parents)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"bearing": "relative"}, "bearing must be one of"), ({"min_distance": 0.0}, "min_distance"),
     ({"labels": [1, 1, 2]}, "distinct robot ids")],
)
def test_lead_follower_option_refusals(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(SpecificationError, match=match):
        LeadFollower([-1, 0, 0], **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("make", "match"),
    [(lambda: TriangleCentroid(heading_offset=float("nan")), "heading_offset must be finite"),
     (lambda: TriangleCentroid(min_distance=-1.0), "min_distance must be > 0"),
     (lambda: VirtualStructure([(0, 0)]), "at least two"),
     (lambda: VirtualStructure([(1, 1), (1, 1), (1, 1)]), "all points coincide"),
     (lambda: VirtualStructure([(0, 0), (float("inf"), 0)]), "points must be finite")],
    ids=["triangle-offset-nan", "triangle-min-distance", "vs-one-point", "vs-coincident",
         "vs-inf"],
)
def test_definition_constructor_refusals(make: Callable[[], object], match: str) -> None:
    with pytest.raises(SpecificationError, match=match):
        make()


# ---------------------------------------------------------------- vector lengths and NaN
DEFINITIONS: list[tuple[str, Callable[[], ClusterDefinition]]] = [
    ("triangle", lambda: TriangleCentroid()),
    ("chain", lambda: LeadFollower.chain(4)),
    ("star-body", lambda: LeadFollower.star(3, bearing="body")),
    ("pf-vector", lambda: PotentialField(3, [(0, 1), (0, 2)], [(0, 0)])),
    ("pf-distance", lambda: PotentialField(3, [(0, 1), (0, 2)], [(0, 0)], metric="distance")),
    ("vs", lambda: VirtualStructure([(0, 1), (-1, -1), (1, -1)])),
]
DEF_PARAMS = [pytest.param(m, id=name) for name, m in DEFINITIONS]


@pytest.mark.parametrize("make", DEF_PARAMS)
def test_wrong_robot_vector_lengths_are_refused(make: Callable[[], ClusterDefinition]) -> None:
    D = make()
    r = D.random_configuration(np.random.default_rng(0))
    for bad in (r[:-1], np.append(r, 0.0), r[:3], np.zeros(0)):
        for f in (D.kin, D.jacobian, D.condition):
            with pytest.raises(SpecificationError, match=f"expected {3 * D.n} values"):
                f(bad)
    assert D.kin(r.reshape(D.n, 3)).shape == (D.m,)  # the (n, 3) pose-array view is fine


@pytest.mark.parametrize("make", DEF_PARAMS)
def test_non_finite_robot_vectors_are_refused_naming_the_robot(
    make: Callable[[], ClusterDefinition]
) -> None:
    D = make()
    r = D.random_configuration(np.random.default_rng(1))
    for k in range(3 * D.n):
        for v in (np.nan, np.inf, -np.inf):
            bad = r.copy()
            bad[k] = v
            for f in (D.kin, D.jacobian):
                with pytest.raises(SpecificationError,
                                   match=f"non-finite value at index {k} \\(robot {k // 3}\\)"):
                    f(bad)


@pytest.mark.parametrize("make", DEF_PARAMS)
def test_wrong_or_non_finite_cluster_vectors_are_refused_naming_the_variable(
    make: Callable[[], ClusterDefinition]
) -> None:
    D = make()
    c = D.kin(D.random_configuration(np.random.default_rng(2)))
    if isinstance(D, PotentialField) and D.metric == "distance":
        for f in (D.invkin, D.inverse_jacobian):  # no inverse at all, whatever c holds
            with pytest.raises(NotInvertibleError, match="metric='distance'"):
                f(np.full(D.m, np.nan))
        return
    for f in (D.invkin, D.inverse_jacobian):
        for bad in (c[:-1], np.append(c, 1.0)):
            with pytest.raises(SpecificationError, match=f"c must have {D.m} values"):
                f(bad)
        for k, name in enumerate(D.names):
            bad = c.copy()
            bad[k] = np.nan
            with pytest.raises(SpecificationError, match=f"'{name}' \\(index {k}\\)"):
                f(bad)


def test_non_finite_virtual_leader_positions_are_refused() -> None:
    D = PotentialField(2, [(0, 1)], [(0, 0)])
    r = D.random_configuration(np.random.default_rng(3))
    with pytest.raises(SpecificationError, match="virtual-leader positions must be finite"):
        D.kin(r, [[np.nan, 0.0]])
    with pytest.raises(SpecificationError, match="expected 1 leader positions"):
        D.kin(r, [[0.0, 0.0], [1.0, 1.0]])
