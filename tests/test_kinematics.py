"""Tests of every cluster definition's kinematics: round trips, analytic Jacobians, inverses.

Every definition and option of ``cluster/`` is held to docs/conventions.md on 1000 seeded random
configurations each: ``INVKIN(KIN(r)) == r`` and ``KIN(INVKIN(c)) == c`` to 1e-9 (angles
compared wrapped), ``J @ J^-1 == I`` (square definitions), ``J^-1 @ J == I`` (over-defined
potential fields), ``J @ J^+ == I`` (distance metric, which has no inverse and says so), and
the analytic ``J`` and ``J^-1`` against central differences of ``KIN`` and ``INVKIN``.

The derivative checks use central differences along a random direction on all 1000
configurations (two evaluations instead of ``6n``, which keeps the file fast) and the full
central-difference matrices of ``tests.numerics.central_difference`` on the first
``FULL_FD_CONFIGS`` of them.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from cluster.angles import wrap
from cluster.base import ClusterDefinition
from cluster.exceptions import NotInvertibleError
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField
from cluster.structure import VirtualStructure
from cluster.triangle import TriangleCentroid
from tests.numerics import central_difference, wrapped_diff

FloatArray = NDArray[np.float64]

CONFIGS = 1000
FULL_FD_CONFIGS = 25
ROUND_TRIP_TOL = 1e-9
IDENTITY_TOL = 1e-9
FD_RTOL = 1e-6
FD_STEP = 1e-6


PAPER = "follower_to_leader"


def random_tree(n: int, seed: int, root: int) -> list[int]:
    """A random leader tree on n robots whose root is index ``root`` (labels shuffled)."""
    rng = np.random.default_rng(seed)
    order = [root, *rng.permutation([i for i in range(n) if i != root]).tolist()]
    parents = [-1] * n
    for k in range(1, n):
        parents[order[k]] = order[int(rng.integers(0, k))]
    return parents


@dataclass(frozen=True)
class Case:
    """One row of the definition table."""

    name: str
    make: Callable[[], ClusterDefinition]
    invertible: bool = True
    square: bool = True
    leaders: tuple[tuple[float, float], ...] | None = field(default=None)


PI = np.pi
CASES = [
    # --- the centroid triangle (section III), several heading offsets
    Case("triangle-offset0", lambda: TriangleCentroid()),
    Case("triangle-offset-pi", lambda: TriangleCentroid(heading_offset=PI)),
    Case("triangle-offset-pi/2", lambda: TriangleCentroid(heading_offset=PI / 2)),
    Case("triangle-offset-2.5", lambda: TriangleCentroid(heading_offset=-2.5, labels=(7, 3, 9))),
    # --- lead-follower (section IV): star, chain, general trees; global and body bearings
    Case("star2-global", lambda: LeadFollower.star(2)),
    Case("star3-body", lambda: LeadFollower.star(3, bearing="body")),
    Case("star7-global", lambda: LeadFollower.star(7)),
    Case("star12-body", lambda: LeadFollower.star(12, bearing="body")),
    Case("chain2-body", lambda: LeadFollower.chain(2, bearing="body")),
    Case("chain3-global", lambda: LeadFollower.chain(3)),
    Case("chain8-body", lambda: LeadFollower.chain(8, bearing="body")),
    Case("chain12-global", lambda: LeadFollower.chain(12)),
    Case("tree5-global", lambda: LeadFollower([-1, 0, 0, 1, 1])),
    Case("tree9-root4-body", lambda: LeadFollower(random_tree(9, 1, root=4), bearing="body")),
    Case("tree12-root7-global", lambda: LeadFollower(random_tree(12, 2, root=7))),
    Case("tree12-root0-body", lambda: LeadFollower(random_tree(12, 3, root=0), bearing="body")),
    # the paper's bearing direction (eq. 11: from the follower to its leader)
    Case("star3-global-paper", lambda: LeadFollower.star(3, psi_direction=PAPER)),
    Case("chain8-body-paper", lambda: LeadFollower.chain(8, bearing="body", psi_direction=PAPER)),
    Case("tree12-root7-global-paper",
         lambda: LeadFollower(random_tree(12, 2, root=7), psi_direction=PAPER)),
    # --- potential fields (section V)
    Case("pf-vector-minimal", lambda: PotentialField(3, [(0, 1), (0, 2)], [(0, 0)])),
    Case(
        "pf-vector-cycle-goals",
        lambda: PotentialField(4, [(0, 1), (1, 2), (2, 0), (2, 3), (3, 2)], [(0, 0), (3, 0)]),
        square=False,
    ),
    Case(
        "pf-vector-virtual-leaders",
        lambda: PotentialField(
            3, [(0, 1), (1, 2), (2, 0)], [(0, 0), (1, 1), (2, 2)],
            leaders=[(0.0, 0.0), (1.0, -1.0), (-1.0, -1.0)],
        ),
        square=False,
        leaders=((3.0, -2.0), (4.5, 1.0), (-6.0, 0.5)),
    ),
    Case(
        "pf-distance",
        lambda: PotentialField(3, [(0, 1), (1, 2), (2, 0)], [(0, 0)], metric="distance"),
        invertible=False, square=False,
    ),
    Case(
        "pf-distance-virtual-leaders",
        lambda: PotentialField(
            4, [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)], [(0, 0), (1, 1)],
            leaders=[(0.0, 0.0), (2.0, 0.0)], metric="distance", repulsion_radius=0.5,
            repulsion_gain=0.1,
        ),
        invertible=False, square=False,
    ),
    # --- virtual structures (section VI)
    Case("vs2", lambda: VirtualStructure([(0.0, 0.0), (2.0, 0.0)])),
    Case("vs3", lambda: VirtualStructure([(0.0, 1.0), (-1.0, -1.0), (1.0, -1.0)])),
    Case(
        "vs5",
        lambda: VirtualStructure([(0, 0), (2, 0), (2, 1), (0, 1.5), (1, 3)], heading_offset=0.4),
    ),
]
CASE_IDS = [c.name for c in CASES]
BY_NAME = {c.name: c for c in CASES}


@functools.cache
def definition(name: str) -> ClusterDefinition:
    return BY_NAME[name].make()


def kin_fn(case: Case) -> Callable[[FloatArray], FloatArray]:
    D = definition(case.name)
    if case.leaders is not None:
        assert isinstance(D, PotentialField)
        V = np.array(case.leaders)
        return lambda r: D.kin(r, V)
    return D.kin


def invkin_fn(case: Case) -> Callable[[FloatArray], FloatArray]:
    D = definition(case.name)
    if case.leaders is not None:
        assert isinstance(D, PotentialField)
        V = np.array(case.leaders)
        return lambda c: D.invkin(c, V)
    return D.invkin


def jac_fn(case: Case) -> Callable[[FloatArray], FloatArray]:
    D = definition(case.name)
    if case.leaders is not None:
        assert isinstance(D, PotentialField)
        V = np.array(case.leaders)
        return lambda r: D.jacobian(r, V)
    return D.jacobian


@functools.cache
def samples(name: str) -> tuple[FloatArray, FloatArray]:
    """(R, C): CONFIGS seeded random configurations and their cluster vectors."""
    case = BY_NAME[name]
    D = definition(name)
    rng = np.random.default_rng(sum(map(ord, name)))
    R = np.array([D.random_configuration(rng) for _ in range(CONFIGS)])
    kin = kin_fn(case)
    C = np.array([kin(r) for r in R])
    return R, C


def robot_angular(n: int) -> NDArray[np.bool_]:
    return np.tile(np.array([False, False, True]), n)


def assert_in_half_open(angles: FloatArray) -> None:
    assert np.all(angles > -PI) and np.all(angles <= PI), angles


def test_definition_table_covers_every_class_and_option() -> None:
    """The table below exercises every definition class, bearing, metric and tree shape."""
    defs = [definition(c.name) for c in CASES]
    assert {type(d) for d in defs} == {
        TriangleCentroid, LeadFollower, PotentialField, VirtualStructure,
    }
    lfs = [d for d in defs if isinstance(d, LeadFollower)]
    assert {d.bearing for d in lfs} == {"global", "body"}
    assert {(d.bearing, d.psi_direction) for d in lfs} >= {
        ("global", "follower_to_leader"), ("body", "follower_to_leader")}
    assert {d.n for d in lfs} >= {2, 3, 12}
    assert any(d.root != 0 for d in lfs)
    assert any(int(d.depths.max()) > 1 and np.bincount(d.parents[d.parents >= 0]).max() > 1
               for d in lfs)  # a general tree, neither star nor chain
    pfs = [d for d in defs if isinstance(d, PotentialField)]
    assert {d.metric for d in pfs} == {"vector", "distance"}
    assert any(d.m > 3 * d.n for d in pfs if d.metric == "vector")  # over-defined
    assert {d.n for d in defs if isinstance(d, VirtualStructure)} == {2, 3, 5}


@pytest.mark.parametrize("name", CASE_IDS)
def test_kin_output_shape_and_wrapped_angles(name: str) -> None:
    D = definition(name)
    _, C = samples(name)
    assert C.shape == (CONFIGS, D.m) and len(D.names) == D.m == len(set(D.names))
    assert np.all(np.isfinite(C))
    assert_in_half_open(C[:, D.angular])


@pytest.mark.parametrize("name", CASE_IDS)
def test_round_trip_invkin_of_kin(name: str) -> None:
    case = BY_NAME[name]
    D = definition(name)
    R, C = samples(name)
    invkin = invkin_fn(case)
    if not case.invertible:
        with pytest.raises(NotInvertibleError):
            invkin(C[0])
        return
    ang = robot_angular(D.n)
    worst = 0.0
    for r, c in zip(R, C, strict=True):
        r2 = invkin(c)
        assert_in_half_open(r2[ang])
        worst = max(worst, float(np.abs(wrapped_diff(r2, r, ang)).max()))
    assert worst < ROUND_TRIP_TOL


@pytest.mark.parametrize("name", [c.name for c in CASES if c.invertible])
def test_round_trip_kin_of_invkin(name: str) -> None:
    """Starting from cluster space: perturbed cluster vectors (not just KIN's outputs) come back.

    Square definitions are bijections, so any cluster vector near a valid one is valid; for
    over-defined potential fields c must be consistent, so only KIN's own outputs are used."""
    case = BY_NAME[name]
    D = definition(name)
    _, C = samples(name)
    kin, invkin = kin_fn(case), invkin_fn(case)
    rng = np.random.default_rng(7)
    worst = 0.0
    for c in C:
        c0 = c.copy()
        if case.square and not isinstance(D, PotentialField):
            free = D.angular & ~D.shape_mask  # headings: any value is valid
            c0[free] = rng.uniform(-PI, PI, int(free.sum()))
        c2 = kin(invkin(c0))
        worst = max(worst, float(np.abs(wrapped_diff(c2, c0, D.angular)).max()))
    assert worst < ROUND_TRIP_TOL


def fd_excess(num: FloatArray, ana: FloatArray, scale: float) -> float:
    """Largest |num - ana| in units of the tolerance (<= 1 passes): relative FD_RTOL, with an
    absolute floor of FD_RTOL times the matrix's largest entry (for entries that are ~0)."""
    tol = FD_RTOL * (np.abs(ana) + scale)
    return float((np.abs(num - ana) / tol).max())


@pytest.mark.parametrize("name", CASE_IDS)
def test_jacobian_matches_central_differences_of_kin(name: str) -> None:
    case = BY_NAME[name]
    D = definition(name)
    R, _ = samples(name)
    kin, jac = kin_fn(case), jac_fn(case)
    rng = np.random.default_rng(11)
    excess = np.zeros(len(R))
    for k, r in enumerate(R):
        J = jac(r)
        assert J.shape == (D.m, 3 * D.n)
        scale = max(1.0, float(np.abs(J).max()))
        v = rng.normal(size=r.size)
        num = wrapped_diff(kin(r + FD_STEP * v), kin(r - FD_STEP * v), D.angular) / (2 * FD_STEP)
        excess[k] = fd_excess(num, J @ v, scale * float(np.abs(v).sum()))
        if k < FULL_FD_CONFIGS:
            Jn = central_difference(kin, r, D.angular, FD_STEP)
            excess[k] = max(excess[k], fd_excess(Jn, J, scale))
    worst = int(np.argmax(excess))
    assert excess[worst] <= 1.0, f"config {worst}: {excess[worst]:.3g} x tolerance"


@pytest.mark.parametrize("name", CASE_IDS)
def test_inverse_jacobian_matches_central_differences_of_invkin(name: str) -> None:
    case = BY_NAME[name]
    D = definition(name)
    _, C = samples(name)
    if not case.invertible:
        with pytest.raises(NotInvertibleError):
            D.inverse_jacobian(C[0])
        return
    invkin = invkin_fn(case)
    ang = robot_angular(D.n)
    rng = np.random.default_rng(13)
    excess = np.zeros(len(C))
    for k, c in enumerate(C):
        Ji = D.inverse_jacobian(c)
        assert Ji.shape == (3 * D.n, D.m)
        scale = max(1.0, float(np.abs(Ji).max()))
        v = rng.normal(size=c.size)
        num = wrapped_diff(invkin(c + FD_STEP * v), invkin(c - FD_STEP * v), ang) / (2 * FD_STEP)
        excess[k] = fd_excess(num, Ji @ v, scale * float(np.abs(v).sum()))
        if k < FULL_FD_CONFIGS:
            Jin = central_difference(invkin, c, ang, FD_STEP)
            excess[k] = max(excess[k], fd_excess(Jin, Ji, scale))
    worst = int(np.argmax(excess))
    assert excess[worst] <= 1.0, f"config {worst}: {excess[worst]:.3g} x tolerance"


@pytest.mark.parametrize("name", CASE_IDS)
def test_jacobian_times_inverse_is_identity(name: str) -> None:
    """Square: J J^-1 = I (and J^-1 J = I). Over-defined vector fields: J^-1 J = I (J^-1 is a
    left inverse). Distance metric: J J^+ = I with the pseudo-inverse (J has full row rank)."""
    case = BY_NAME[name]
    D = definition(name)
    R, C = samples(name)
    jac = jac_fn(case)
    worst = 0.0
    for r, c in zip(R, C, strict=True):
        J = jac(r)
        if not case.invertible:
            assert isinstance(D, PotentialField)
            V = None if case.leaders is None else np.array(case.leaders)
            prod = J @ D.pseudo_inverse_jacobian(r, V)
            worst = max(worst, float(np.abs(prod - np.eye(D.m)).max()))
            continue
        Ji = D.inverse_jacobian(c)
        left = Ji @ J
        worst = max(worst, float(np.abs(left - np.eye(3 * D.n)).max()))
        if case.square:
            assert D.m == 3 * D.n
            worst = max(worst, float(np.abs(J @ Ji - np.eye(D.m)).max()))
    assert worst < IDENTITY_TOL


def test_over_defined_field_has_no_right_inverse() -> None:
    """Over-defined: J J^-1 is a projection onto consistent cluster velocities, not I."""
    D = definition("pf-vector-cycle-goals")
    R, C = samples("pf-vector-cycle-goals")
    P = D.jacobian(R[0]) @ D.inverse_jacobian(C[0])
    np.testing.assert_allclose(P @ P, P, atol=1e-12)
    assert np.linalg.matrix_rank(P) == 3 * D.n < D.m


# ------------------------------------------------------------------------ triangle specifics
def published_half_angle_invkin(c: FloatArray) -> FloatArray:
    """The seed's inverse, which splits beta into two equal halves about the centroid ray."""
    xc, yc, thc, p1, p2, p3, p, q, beta = c
    rho = np.sqrt(p * p + q * q + 2 * p * q * np.cos(beta))
    alpha = thc - PI / 2
    r1 = np.array([xc, yc]) + rho / 3 * np.array([-np.sin(thc), np.cos(thc)])
    r2 = r1 + p * np.array([np.cos(alpha - beta / 2), np.sin(alpha - beta / 2)])
    r3 = r1 + q * np.array([np.cos(alpha + beta / 2), np.sin(alpha + beta / 2)])
    return np.array([*r1, thc + p1, *r2, thc + p2, *r3, thc + p3])


@pytest.mark.parametrize(
    ("p", "q", "beta"),
    [(3.0, 5.0, PI / 3), (5.0, 3.0, PI / 3), (3.0, 5.0, -PI / 3), (2.0, 4.0, 0.0),
     (1.0, 7.0, 2.5), (0.3, 9.0, -3.0), (4.0, 4.0, 1.0)],
)
def test_triangle_inverse_is_exact_for_unequal_sides(p: float, q: float, beta: float) -> None:
    D = TriangleCentroid()
    c = np.array([1.5, -2.0, 0.7, 0.1, -0.2, 0.3, p, q, beta])
    r = D.invkin(c)
    np.testing.assert_allclose(wrapped_diff(D.kin(r), c, D.angular), 0.0, atol=1e-12)
    pos = r.reshape(3, 3)[:, :2]
    assert np.hypot(*(pos[1] - pos[0])) == pytest.approx(p, abs=1e-12)
    assert np.hypot(*(pos[2] - pos[0])) == pytest.approx(q, abs=1e-12)
    np.testing.assert_allclose(pos.mean(axis=0), c[:2], atol=1e-12)
    published = published_half_angle_invkin(c).reshape(3, 3)[:, :2]
    miss = float(np.abs(np.hypot(*(published - pos).T)).max())
    if p == q or beta == 0.0:
        assert miss < 1e-12  # the half split is right exactly when p == q (or beta == 0)
    else:
        assert miss > 0.1  # the published form is off by tenths of a metre


def test_triangle_published_split_fails_where_ours_does_not() -> None:
    """docs/conventions.md: for p=3, q=5, beta=pi/3 the published round trip is off by ~0.3 m."""
    D = TriangleCentroid()
    c = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 5.0, PI / 3])
    published_err = np.abs(wrapped_diff(D.kin(published_half_angle_invkin(c)), c, D.angular))
    assert published_err[:2].max() > 0.2  # its centroid is not where it was asked to be
    ours = np.abs(wrapped_diff(D.kin(D.invkin(c)), c, D.angular))
    assert ours.max() < 1e-12


def mirror(r: FloatArray) -> FloatArray:
    """Reflect poses across the y axis (x -> -x, heading th -> pi - th)."""
    P = r.reshape(-1, 3).copy()
    P[:, 0] = -P[:, 0]
    P[:, 2] = wrap(PI - P[:, 2])
    return P.reshape(-1)


def test_mirror_image_triangles_have_opposite_beta() -> None:
    D = TriangleCentroid()
    R, C = samples("triangle-offset0")
    for r, c in zip(R[:300], C[:300], strict=True):
        cm = D.kin(mirror(r))
        assert cm[8] == pytest.approx(-c[8], abs=1e-12)
        assert cm[6:8] == pytest.approx(c[6:8], abs=1e-12)
        # the unsigned (published arccos) angle would be the same for both: ours tells them
        # apart, so each comes back as itself
        np.testing.assert_allclose(wrapped_diff(D.invkin(cm), mirror(r), robot_angular(3)),
                                   0.0, atol=1e-9)


@settings(max_examples=150, deadline=None)
@given(
    xc=st.floats(-50, 50), yc=st.floats(-50, 50), thc=st.floats(-PI, PI),
    p=st.floats(0.05, 30), q=st.floats(0.05, 30), beta=st.floats(-PI, PI),
    phis=st.tuples(st.floats(-PI, PI), st.floats(-PI, PI), st.floats(-PI, PI)),
)
def test_triangle_any_shape_round_trips(
    xc: float, yc: float, thc: float, p: float, q: float, beta: float,
    phis: tuple[float, float, float],
) -> None:
    rho = np.sqrt(max(p * p + q * q + 2 * p * q * np.cos(beta), 0.0))
    if rho < 1e-3 * max(p, q):
        return  # robot 1 (near) the centroid: singular, see test_singular.py
    D = TriangleCentroid()
    c = np.array([xc, yc, thc, *phis, p, q, beta])
    c[D.angular] = wrap(c[D.angular])
    # the shape (p, q, beta) and pose are all recovered; the tolerance is relative to the
    # conditioning of the heading (1 / rho)
    err = wrapped_diff(D.kin(D.invkin(c)), c, D.angular)
    assert np.abs(err).max() < 1e-9 * (1 + 30 / rho)


# ------------------------------------------------------------------------------ wrapping
@pytest.mark.parametrize(
    "angle",
    [PI, -PI, np.nextafter(PI, 4.0), np.nextafter(-PI, -4.0), np.nextafter(PI, 0.0), 3 * PI,
     -3 * PI, 2 * PI, 0.0, -0.0, 1e-300, 7 * PI + 1e-15, -1e6, 1e6],
)
def test_wrap_lands_in_half_open_interval(angle: float) -> None:
    w = float(wrap(angle))
    assert -PI < w <= PI
    assert np.cos(w) == pytest.approx(np.cos(angle), abs=1e-9)
    assert np.sin(w) == pytest.approx(np.sin(angle), abs=1e-9)


def test_wrap_keeps_shape_and_interval_on_arrays() -> None:
    a = np.random.default_rng(0).uniform(-100, 100, (50, 4))
    a[0, :] = [PI, -PI, np.nextafter(PI, 4.0), np.nextafter(-PI, -4.0)]
    w = wrap(a)
    assert w.shape == a.shape
    assert_in_half_open(w)
    np.testing.assert_allclose(np.exp(1j * w), np.exp(1j * a), atol=1e-9)


def test_heading_just_past_pi_comes_out_wrapped() -> None:
    """A heading a rounding error beyond pi must not leave KIN as -pi."""
    D = LeadFollower.star(2)
    r = np.array([0.0, 0.0, np.nextafter(PI, 4.0), 1.0, 0.0, np.nextafter(PI, 4.0)])
    c = D.kin(r)
    assert_in_half_open(c[D.angular])


def test_paper_bearing_direction_is_the_papers_eq_11_and_agrees_with_eqs_12_13() -> None:
    """``psi_direction="follower_to_leader"``: psi = atan2(y_l - y_i, x_l - x_i) (eq. 11) on
    random configurations; where the paper's printed inverse (eqs. 12-13, ``x_i = x_l + d cos
    psi``, ``y_i = y_l - d sin psi``) is consistent with it, at psi = +-pi/2, invkin is that
    inverse: a follower at psi = pi/2 sits south of its leader (ours: north)."""
    rng = np.random.default_rng(11)
    paper = LeadFollower.chain(4, psi_direction="follower_to_leader")
    ours = LeadFollower.chain(4)
    for _ in range(500):
        r = paper.random_configuration(rng).reshape(4, 3)
        c = paper.kin(r.reshape(-1)).reshape(4, 3)
        for i in range(1, 4):
            want = np.arctan2(r[i - 1, 1] - r[i, 1], r[i - 1, 0] - r[i, 0])
            assert abs(wrap(c[i, 1] - want)) < 1e-12
            assert abs(wrap(c[i, 1] - ours.kin(r.reshape(-1))[3 * i + 1] - np.pi)) < 1e-12
    for psi in (np.pi / 2, -np.pi / 2):
        d = float(rng.uniform(0.5, 4.0))
        c = np.array([1.0, 2.0, 0.3, d, psi, 0.0, d, psi, 0.0, d, psi, 0.0])
        r = paper.invkin(c).reshape(4, 3)
        for i in range(1, 4):
            x_l, y_l = r[i - 1, :2]
            np.testing.assert_allclose(r[i, :2], [x_l + d * np.cos(psi), y_l - d * np.sin(psi)],
                                       atol=1e-12)
    south = paper.invkin(np.array([0.0, 0.0, 0.0] + [2.0, np.pi / 2, 0.0] * 3)).reshape(4, 3)
    assert south[1, 1] == pytest.approx(-2.0) and south[2, 1] == pytest.approx(-4.0)
