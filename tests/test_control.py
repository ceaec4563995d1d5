"""Tests of the control layer: gains and limits, controllers, block laws, robots, trajectories.

Covers ``cluster.control`` (Gains, VelocityLimits, ClusterController, scale_to_limits,
centralized_command, follower_command), the block laws of ``cluster.law`` (a follower block
reproduces the centralized command; a potential-field robot needs only its neighbours),
``cluster.robots`` (limits, look-ahead tracking) and ``cluster.trajectory`` (rates, specs,
shape ramps).
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from cluster.angles import wrap
from cluster.control import (
    ClusterController,
    Gains,
    VelocityLimits,
    centralized_command,
    follower_blocks,
    follower_command,
    scale_to_limits,
)
from cluster.exceptions import SpecificationError
from cluster.gradient import field_velocity
from cluster.law import CentralizedLaw, FollowerBlocks, LeaderBlock, PotentialBlock, make_law
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField
from cluster.robots import DifferentialDriveRobots, HolonomicRobots, Robots, make_robots
from cluster.structure import VirtualStructure
from cluster.trajectory import (
    CircleTrajectory,
    LineTrajectory,
    ShapeRamp,
    ShapeSchedule,
    SineTrajectory,
    StillTrajectory,
    Trajectory,
    WaypointTrajectory,
    trajectory_from_spec,
)
from cluster.triangle import TriangleCentroid

PI = np.pi


# ---------------------------------------------------------------------- gains and limits
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"kp": -1.0}, "gains.kp"), ({"ki": float("nan")}, "gains.ki"),
     ({"i_limit": float("inf")}, "gains.i_limit"), ({"kp": True}, "gains.kp"),
     ({"kp": "1"}, "gains.kp")],
)
def test_gains_refuse_bad_values(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(SpecificationError, match=match):
        Gains(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"v_max": 0.0}, "limits.v_max must be > 0"), ({"w_max": -1.0}, "limits.w_max"),
     ({"a_max": float("nan")}, "limits.a_max must be a finite"),
     ({"alpha_max": False}, "limits.alpha_max"), ({"tau": -0.1}, "limits.tau must be > 0"),
     ({"v_max": None}, "limits.v_max")],
)
def test_velocity_limits_refuse_bad_values(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(SpecificationError, match=match):
        VelocityLimits(**kwargs)


def test_tau_zero_is_an_instant_response_and_allowed() -> None:
    assert VelocityLimits(tau=0).tau == 0


@pytest.mark.parametrize(
    ("cls", "values", "unknown"),
    [(Gains, {"kp": 1.0, "kd": 0.5}, "['kd']"),
     (Gains, {"Kp": 1.0}, "['Kp']"),
     (VelocityLimits, {"v_max": 1.0, "vmax": 2.0, "accel": 1.0}, "['accel', 'vmax']")],
)
def test_from_mapping_refuses_unknown_keys_naming_them(
    cls: type[Gains] | type[VelocityLimits], values: dict[str, float], unknown: str
) -> None:
    with pytest.raises(SpecificationError, match=re.escape(f"unknown key(s) {unknown}")):
        cls.from_mapping(values, where="scenario.gains")


def test_from_mapping_builds_the_same_object_as_the_constructor() -> None:
    assert Gains.from_mapping({"kp": 2.0, "ki": 0.1}) == Gains(kp=2.0, ki=0.1)
    assert VelocityLimits.from_mapping({"tau": 0}) == VelocityLimits(tau=0)


# ---------------------------------------------------------------------------- controller
@pytest.mark.parametrize(
    ("c", "c_des", "expected"),
    [(3.0, -3.0, 2 * PI - 6.0), (-3.0, 3.0, 6.0 - 2 * PI), (PI - 0.1, -PI + 0.1, 0.2),
     (0.1, -0.1, -0.2), (-PI + 0.05, PI - 0.05, -0.1), (0.0, PI, PI)],
)
def test_controller_takes_the_short_way_across_pi(c: float, c_des: float,
                                                  expected: float) -> None:
    ctl = ClusterController(np.array([False, True]), Gains(kp=2.0))
    out = ctl.rate([c, c], [c_des, c_des], [0.5, 0.25], dt=0.05)
    assert out[0] == pytest.approx(0.5 + 2.0 * (c_des - c))  # a distance is not wrapped
    assert out[1] == pytest.approx(0.25 + 2.0 * expected)
    assert abs(expected) <= PI


def test_integral_clamps_at_its_limit_both_ways_and_resets() -> None:
    ctl = ClusterController(np.array([False, False]), Gains(kp=1.0, ki=0.5, i_limit=0.3))
    for _ in range(100):
        out = ctl.rate([0.0, 0.0], [1.0, -2.0], [0.0, 0.0], dt=0.1)
    np.testing.assert_allclose(ctl.integral, [0.3, -0.3])
    np.testing.assert_allclose(out, [1.0 + 0.5 * 0.3, -2.0 - 0.5 * 0.3])
    out = ctl.rate([0.0, 0.0], [-0.1, 0.0], [0.0, 0.0], dt=0.1)  # unwinds from the clamp
    np.testing.assert_allclose(ctl.integral, [0.29, -0.3])
    ctl.reset()
    np.testing.assert_array_equal(ctl.integral, 0.0)


def test_integral_accumulates_error_times_dt_below_the_clamp() -> None:
    ctl = ClusterController(np.array([True]), Gains(kp=0.0, ki=2.0, i_limit=10.0))
    for _ in range(4):
        out = ctl.rate([3.1], [-3.1], [0.0], dt=0.5)  # wrapped error 2 pi - 6.2
    e = 2 * PI - 6.2
    assert ctl.integral[0] == pytest.approx(4 * 0.5 * e)
    assert out[0] == pytest.approx(2.0 * 4 * 0.5 * e)


# -------------------------------------------------------------------------- limit scaling
def test_scale_to_limits_keeps_direction_and_ratio_between_robots() -> None:
    lim = VelocityLimits(v_max=1.0, w_max=2.0)
    rng = np.random.default_rng(0)
    for _ in range(200):
        cmd = rng.normal(0, 3, (4, 3))
        out, f = scale_to_limits(cmd, lim)
        assert 0 < f <= 1
        np.testing.assert_allclose(out, f * cmd)  # one common factor: directions, ratios kept
        speed = np.hypot(out[:, 0], out[:, 1])
        assert speed.max() <= 1.0 + 1e-12 and np.abs(out[:, 2]).max() <= 2.0 + 1e-12
        # and the factor is the largest that works: one limit is met with equality
        assert max(speed.max() / 1.0, np.abs(out[:, 2]).max() / 2.0) == pytest.approx(1.0)


@pytest.mark.parametrize("cmd", [np.zeros((3, 3)), np.array([[0.5, 0.5, 1.0], [0.1, 0, -2.0]])])
def test_scale_to_limits_leaves_commands_within_limits_alone(cmd: np.ndarray) -> None:
    out, f = scale_to_limits(cmd, VelocityLimits(v_max=1.0, w_max=2.0))
    assert f == 1.0
    np.testing.assert_array_equal(out, cmd)


def test_scale_to_limits_can_leave_out_turn_rates_the_robots_do_not_track() -> None:
    lim = VelocityLimits(v_max=1.0, w_max=2.0)
    cmd = np.array([[0.5, 0.0, 10.0], [0.2, 0.1, -4.0]])
    assert scale_to_limits(cmd, lim)[1] == pytest.approx(0.2)
    out, f = scale_to_limits(cmd, lim, turn=False)
    assert f == 1.0
    np.testing.assert_array_equal(out, cmd)
    out, f = scale_to_limits(2 * cmd, lim, turn=False)  # the speed limit still holds
    assert f == pytest.approx(1.0) and np.hypot(*out[:, :2].T).max() <= 1.0
    out, f = scale_to_limits(4 * cmd, lim, turn=False)
    assert f == pytest.approx(0.5)


def test_laws_for_robots_without_heading_control_are_not_throttled_by_heading_errors() -> None:
    """Differential-drive robots ignore heading commands: a heading error they cannot correct
    (here the paper's line facing backwards) must not scale down the whole formation."""
    D = TriangleCentroid(heading_offset=PI)
    shape = {"p": 2.0, "q": 4.0, "beta": 0.0}
    ref, ref_rate = np.array([0.0, 0.0, 0.0]), np.array([0.3, 0.3, 0.0])
    c_des, _ = D.desired(ref, ref_rate, shape)
    poses = D.invkin(c_des).reshape(3, 3)
    poses[:, 2] = 0.0  # facing forward, pi away from the desired headings
    lim = VelocityLimits()
    args = (poses, np.zeros_like(poses), ref, ref_rate, shape, {}, 0.05)
    throttled = make_law(D, Gains(), lim).command(*args)
    free = make_law(D, Gains(), lim, controls_heading=False).command(*args)
    np.testing.assert_allclose(free[:, :2], np.tile(ref_rate[:2], (3, 1)), atol=1e-12)
    assert np.hypot(*throttled[0, :2]) < 0.8 * np.hypot(*free[0, :2])
    lf = LeadFollower.star(3)
    lf_shape = {"d2": 2.0, "psi2": PI / 2, "d3": 4.0, "psi3": PI / 2, "phi2": PI, "phi3": PI}
    c_des, _ = lf.desired(ref, ref_rate, lf_shape)
    lf_poses = lf.invkin(c_des).reshape(3, 3)
    lf_poses[:, 2] = [PI, 0.0, 0.0]
    args = (lf_poses, np.tile(ref_rate, (3, 1)), ref, ref_rate, lf_shape, {}, 0.05)
    for law in (make_law(lf, Gains(), lim, controls_heading=False),
                make_law(lf, Gains(), lim, mode="centralized", controls_heading=False)):
        np.testing.assert_allclose(law.command(*args)[:, :2], np.tile(ref_rate[:2], (3, 1)),
                                   atol=1e-12)


# ---------------------------------------------------------------- centralized vs. blocks
@pytest.mark.parametrize(
    "make",
    [lambda: LeadFollower.chain(5), lambda: LeadFollower.chain(5, bearing="body"),
     lambda: LeadFollower.star(4, bearing="body"),
     lambda: LeadFollower([2, 2, -1, 0, 3, 1], bearing="body")],
    ids=["chain-global", "chain-body", "star-body", "tree-body"],
)
def test_follower_command_equals_rows_of_the_centralized_inverse_jacobian(
    make: Callable[[], LeadFollower]
) -> None:
    """Same law, whole cluster vs one block: with its leader's velocity equal to the leader's
    commanded velocity, a follower's local mapping gives its rows of ``J^-1(c) cdot``."""
    D = make()
    rng = np.random.default_rng(4)
    for _ in range(50):
        r = D.random_configuration(rng)
        c = D.kin(r)
        cdot = rng.normal(0, 1, D.m)
        rdot = (D.inverse_jacobian(c) @ cdot).reshape(D.n, 3)
        P = r.reshape(D.n, 3)
        fol = np.flatnonzero(D.parents >= 0)
        par = D.parents[fol]
        blocks = follower_command(P[fol], P[par], rdot[par], cdot.reshape(D.n, 3)[fol], D.body)
        np.testing.assert_allclose(blocks, rdot[fol], atol=1e-12)
        np.testing.assert_allclose(follower_blocks(P[fol], P[par], D.body),
                                   c.reshape(D.n, 3)[fol], atol=1e-12)
        for i in fol:  # one robot at a time, as an agent runs it
            p = int(D.parents[i])
            one = follower_command(P[i], P[p], rdot[p], cdot.reshape(D.n, 3)[i], D.body)
            np.testing.assert_allclose(one[0], rdot[i], atol=1e-12)


@pytest.mark.parametrize("bearing", ["global", "body"])
def test_distributed_blocks_reproduce_the_centralized_law(bearing: str) -> None:
    """LeaderBlock and FollowerBlocks (controller included) against CentralizedLaw."""
    D = LeadFollower.chain(4, bearing=bearing)
    shape = {"d2": 2.0, "psi2": PI / 2, "d3": 1.5, "psi3": 2.5, "d4": 3.0, "psi4": -3.0,
             "phi3": 0.4}
    rate = {"d3": 0.1, "psi4": -0.2}
    gains = Gains(kp=1.3)
    rng = np.random.default_rng(5)
    for _ in range(30):
        poses = D.random_configuration(rng).reshape(D.n, 3)
        ref, ref_rate = rng.normal(0, 3, 3), rng.normal(0, 0.5, 3)
        central = CentralizedLaw(D, gains, None).command(poses, np.zeros_like(poses), ref,
                                                         ref_rate, shape, rate, 0.05)
        lead = LeaderBlock(gains, None).command(poses[0], ref, ref_rate, 0.05)
        np.testing.assert_allclose(lead, central[0], atol=1e-12)
        for i in range(1, D.n):
            block = FollowerBlocks(D, [i], gains, None)
            c_des, cd_des = block.targets(shape, rate, ref, ref_rate)
            u = block.command(poses[[i]], poses[[i - 1]], central[[i - 1]], c_des, cd_des, 0.05)
            np.testing.assert_allclose(u[0], central[i], atol=1e-12)


@pytest.mark.parametrize(
    "make",
    [lambda: TriangleCentroid(heading_offset=1.0),
     lambda: VirtualStructure([(0, 0), (2, 0), (1, 2)]), lambda: LeadFollower.star(3)],
    ids=["triangle", "vs", "lf"],
)
def test_centralized_command_is_inverse_jacobian_times_controller_rate(
    make: Callable[[], TriangleCentroid | VirtualStructure | LeadFollower]
) -> None:
    D = make()
    rng = np.random.default_rng(6)
    r = D.random_configuration(rng)
    c_des = D.kin(D.random_configuration(rng))
    cd_des = rng.normal(0, 1, D.m)
    ctl = ClusterController(D.angular, Gains(kp=0.7))
    c = D.kin(r)
    expected = D.inverse_jacobian(c) @ (cd_des + 0.7 * D.error(c_des, c))
    out = centralized_command(D, r, c_des, cd_des, ctl, 0.05)
    np.testing.assert_allclose(out.reshape(-1), expected, atol=1e-12)
    lim = VelocityLimits(v_max=0.1, w_max=0.1)
    scaled = centralized_command(D, r, c_des, cd_des, ctl, 0.05, lim)
    np.testing.assert_allclose(scaled, scale_to_limits(out, lim)[0], atol=1e-12)


def test_centralized_paths_refuse_potential_fields() -> None:
    D = PotentialField(2, [(0, 1)])
    with pytest.raises(SpecificationError, match=r"field_velocity"):
        centralized_command(D, np.zeros(6), np.zeros(D.m), np.zeros(D.m),
                            ClusterController(D.angular), 0.05)
    with pytest.raises(SpecificationError, match="gradient law"):
        make_law(D, mode="centralized")
    with pytest.raises(SpecificationError, match="cannot run distributed"):
        make_law(TriangleCentroid(), mode="distributed")
    with pytest.raises(SpecificationError, match="mode must be one of"):
        make_law(TriangleCentroid(), mode="both")


# ------------------------------------------------------------------- potential field block
RING6 = [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 0)]


def ring_shape(D: PotentialField) -> dict[str, float]:
    """A hexagon of radius 2 (consistent), the goal on robot 1, headings offset."""
    ang = 2 * PI * np.arange(6) / 6
    pts = 2.0 * np.column_stack([np.cos(ang), np.sin(ang)])
    shape: dict[str, float] = {}
    for i, j in RING6:
        d = pts[j] - pts[i]
        if D.metric == "vector":
            shape[f"x{i + 1}_{j + 1}"], shape[f"y{i + 1}_{j + 1}"] = d
        else:
            shape[f"d{i + 1}_{j + 1}"] = float(np.hypot(*d))
    if D.metric == "vector":
        shape["gx1_0"], shape["gy1_0"] = -pts[0]
    else:
        shape["g1_0"] = 2.0
    shape["phi3"] = 0.5
    return shape


@pytest.mark.parametrize(
    "make",
    [lambda: PotentialField(6, RING6, [(0, 0)]),
     lambda: PotentialField(6, RING6, [(0, 0)], metric="distance", repulsion_radius=3.0,
                            repulsion_gain=0.2, xi=0.7, xi_goal=1.5, heading_gain=2.0)],
    ids=["vector", "distance-repulsion"],
)
def test_potential_velocity_of_one_robot_needs_only_its_neighbours(
    make: Callable[[], PotentialField]
) -> None:
    D = make()
    shape = ring_shape(D)
    rng = np.random.default_rng(7)
    for _ in range(20):
        r = D.random_configuration(rng)
        ref, ref_rate = rng.normal(0, 2, 3), rng.normal(0, 0.3, 3)
        everyone = field_velocity(D, r, ref, ref_rate, shape)
        assert everyone.shape == (6, 3)
        for i in range(6):
            one = field_velocity(D, r, ref, ref_rate, shape, robots=[i])
            np.testing.assert_allclose(one[0], everyone[i], atol=1e-12)
            garbage = r.reshape(6, 3).copy()
            others = [k for k in range(6) if k not in D.neighbours(i) | {i}]
            assert others  # in a ring of 6, three robots are not neighbours
            garbage[others] = rng.normal(0, 1e3, (len(others), 3))
            blind = field_velocity(D, garbage.reshape(-1), ref, ref_rate, shape, robots=[i])
            np.testing.assert_array_equal(blind, one)
        block = PotentialBlock(D, [2, 4], None).command(r.reshape(6, 3), np.zeros((6, 3)), ref,
                                                        ref_rate, shape, {}, 0.05)
        np.testing.assert_allclose(block[[2, 4]], everyone[[2, 4]], atol=1e-12)
        np.testing.assert_array_equal(block[[0, 1, 3, 5]], 0.0)


def test_potential_velocity_is_the_negative_gradient_plus_feed_forward() -> None:
    D = PotentialField(3, [(0, 1), (0, 2)], [(0, 0)], xi=0.8, xi_goal=1.7)
    shape = {"x1_2": -1.0, "y1_2": -1.5, "x1_3": 1.0, "y1_3": -1.5, "gx1_0": 0.0, "gy1_0": 0.0}
    rng = np.random.default_rng(8)
    ref, ref_rate = np.array([1.0, 2.0, 0.0]), np.array([0.3, 0.2, 0.0])

    def potential(pos: np.ndarray) -> float:
        P = pos.reshape(3, 2)
        u = 0.5 * 0.8 * np.sum((P[1] - P[0] - [-1.0, -1.5]) ** 2)
        u += 0.5 * 0.8 * np.sum((P[2] - P[0] - [1.0, -1.5]) ** 2)
        return float(u + 0.5 * 1.7 * np.sum((ref[:2] - P[0]) ** 2))

    r = D.random_configuration(rng)
    pos = r.reshape(3, 3)[:, :2].reshape(-1)
    h = 1e-6
    grad = np.array([(potential(pos + h * e) - potential(pos - h * e)) / (2 * h)
                     for e in np.eye(6)])
    v = field_velocity(D, r, ref, ref_rate, shape)
    np.testing.assert_allclose(v[:, :2].reshape(-1), -grad + np.tile(ref_rate[:2], 3), atol=1e-6)


# ------------------------------------------------------------------------------- robots
ROBOT_MODELS = ["holonomic", "diffdrive"]


def forward_speed(robots: Robots) -> np.ndarray:
    pose, vel = robots.pose, robots.velocity
    return np.asarray(np.cos(pose[:, 2]) * vel[:, 0] + np.sin(pose[:, 2]) * vel[:, 1])


@pytest.mark.parametrize("model", ROBOT_MODELS)
@pytest.mark.parametrize("tau", [0.0, 0.05])
def test_robots_respect_speed_and_acceleration_limits(model: str, tau: float) -> None:
    lim = VelocityLimits(v_max=0.8, w_max=1.5, a_max=1.2, alpha_max=4.0, tau=tau)
    rng = np.random.default_rng(9)
    robots = make_robots(model, rng.normal(0, 2, (5, 3)), lim)
    dt = 0.01
    prev_v = forward_speed(robots) if model == "diffdrive" else robots.velocity[:, :2]
    prev_w = robots.velocity[:, 2]
    hit_v = hit_a = False
    cmd = np.zeros((5, 3))
    for k in range(1500):
        if k % 150 == 0:  # hold large commands long enough to saturate, then change them
            cmd = rng.normal(0, 5, (5, 3)) if k % 300 == 0 else np.zeros((5, 3))
        robots.step(cmd, dt)
        vel = robots.velocity
        w = vel[:, 2]
        if model == "holonomic":
            v = vel[:, :2]
            speed = np.hypot(v[:, 0], v[:, 1])
            dv = np.hypot(*(v - prev_v).T)
        else:
            v = forward_speed(robots)
            speed, dv = np.abs(v), np.abs(v - prev_v)
        assert speed.max() <= lim.v_max + 1e-12
        assert np.abs(w).max() <= lim.w_max + 1e-12
        assert dv.max() <= lim.a_max * dt + 1e-12
        assert np.abs(w - prev_w).max() <= lim.alpha_max * dt + 1e-12
        hit_v |= bool(speed.max() > lim.v_max - 1e-9)
        hit_a |= bool(dv.max() > lim.a_max * dt - 1e-9)
        prev_v, prev_w = v, w
    assert hit_v and hit_a  # the commands were large enough to reach both limits


def test_holonomic_robots_with_tau_zero_track_commands_exactly() -> None:
    robots = HolonomicRobots(np.array([[0.0, 0.0, 3.0]]),
                             VelocityLimits(v_max=10, a_max=1e3, alpha_max=1e3, tau=0))
    assert robots.controls_heading
    robots.step([[0.5, -0.2, 0.4]], 0.1)
    np.testing.assert_allclose(robots.velocity, [[0.5, -0.2, 0.4]])
    np.testing.assert_allclose(robots.pose, [[0.05, -0.02, wrap(3.04)]], atol=1e-15)
    assert -PI < robots.pose[0, 2] <= PI


@pytest.mark.parametrize("heading", [0.0, 1.0, -2.5, PI])
def test_diffdrive_lookahead_point_tracks_a_commanded_point_velocity(heading: float) -> None:
    robots = DifferentialDriveRobots(np.array([[1.0, 2.0, heading]]), VelocityLimits(),
                                     lookahead=0.25)
    assert not robots.controls_heading
    np.testing.assert_allclose(robots.pose, [[1.0, 2.0, wrap(heading)]], atol=1e-15)
    dt = 0.01
    u = np.array([[0.3, -0.2, 5.0]])  # the heading command is ignored
    robots.step(u, dt)
    assert np.hypot(*(robots.velocity[0, :2] - u[0, :2])) > 0.05  # lags at first
    for _ in range(800):
        robots.step(u, dt)
    np.testing.assert_allclose(robots.velocity[0, :2], u[0, :2], atol=1e-4)
    start = robots.pose[0, :2]
    for _ in range(100):
        robots.step(u, dt)
    np.testing.assert_allclose((robots.pose[0, :2] - start) / 1.0, u[0, :2], atol=1e-3)
    # a slowly turning command is tracked too, within the lag
    worst = 0.0
    for k in range(3000):
        t = k * dt
        cmd = 0.3 * np.array([[np.cos(0.2 * t), np.sin(0.2 * t), 0.0]])
        robots.step(cmd, dt)
        if t > 10.0:
            worst = max(worst, float(np.hypot(*(robots.velocity[0, :2] - cmd[0, :2]))))
    assert worst < 5e-3


def test_robot_models_refuse_bad_input() -> None:
    with pytest.raises(SpecificationError, match="robot model must be one of"):
        make_robots("tracked", np.zeros((1, 3)))
    with pytest.raises(SpecificationError, match="lookahead must be > 0"):
        DifferentialDriveRobots(np.zeros((1, 3)), lookahead=0.0)
    with pytest.raises(SpecificationError, match="finite"):
        HolonomicRobots(np.array([[0.0, np.nan, 0.0]]))


# --------------------------------------------------------------------------- trajectories
TRAJECTORIES: list[tuple[str, Callable[[], Trajectory]]] = [
    ("sine-default", lambda: SineTrajectory()),
    ("sine-tangent", lambda: SineTrajectory(x0=1, y0=-2, speed=0.5, amplitude=2, period=15,
                                            heading=None)),
    ("line", lambda: LineTrajectory(x0=1, direction=2.0, speed=0.4, heading=0.3)),
    ("line-tangent", lambda: LineTrajectory(direction=-2.5, speed=0.2, heading=None)),
    ("circle-tangent", lambda: CircleTrajectory(cx=1, cy=1, radius=2, period=30, phase=1)),
    ("circle-clockwise-fixed", lambda: CircleTrajectory(radius=4, period=-40, heading=1.0)),
    ("waypoints", lambda: WaypointTrajectory([[0, 0], [3, 0], [3, 4], [-1, 4]], speed=0.5)),
    ("waypoints-fixed", lambda: WaypointTrajectory([[0, 0], [2, 2]], speed=0.3, heading=-1.0)),
    ("still", lambda: StillTrajectory(x0=2, y0=3, heading=PI)),
]
TRAJ_PARAMS = [pytest.param(m, id=name) for name, m in TRAJECTORIES]


@pytest.mark.parametrize("make", TRAJ_PARAMS)
def test_trajectory_rates_agree_with_central_differences(make: Callable[[], Trajectory]) -> None:
    traj = make()
    h = 1e-5
    corners = {6.0, 16.0, 24.0}  # waypoint corners (3 m and 8 m at 0.5 m/s) and the end
    for t in np.linspace(0.1, 40.0, 157):
        if any(abs(t - c) < 0.01 for c in corners):
            continue
        ref, rate = traj.sample(float(t))
        a, _ = traj.sample(float(t) + h)
        b, _ = traj.sample(float(t) - h)
        num = np.array([*(a[:2] - b[:2]), float(wrap(a[2] - b[2]))]) / (2 * h)
        np.testing.assert_allclose(rate, num, atol=1e-6, err_msg=f"t={t}")
        assert -PI < ref[2] <= PI


@pytest.mark.parametrize("make", TRAJ_PARAMS)
def test_trajectory_holds_its_start_at_rest_before_time_zero(
    make: Callable[[], Trajectory]
) -> None:
    traj = make()
    ref0, _ = traj.sample(0.0)
    ref, rate = traj.sample(-3.0)
    np.testing.assert_allclose(ref, ref0, atol=1e-12)
    np.testing.assert_array_equal(rate, 0.0)


@pytest.mark.parametrize("make", TRAJ_PARAMS)
def test_trajectory_spec_round_trip(make: Callable[[], Trajectory]) -> None:
    traj = make()
    spec = traj.to_spec()
    back = trajectory_from_spec(spec)
    assert type(back) is type(traj)
    assert back.to_spec() == spec
    for t in (0.0, 1.3, 7.7, 33.0):
        for x, y in zip(traj.sample(t), back.sample(t), strict=True):
            np.testing.assert_array_equal(x, y)


def test_every_trajectory_type_is_in_the_table() -> None:
    kinds = {make().kind for _, make in TRAJECTORIES}
    assert kinds == {"sine", "line", "circle", "waypoints", "still"}
    assert trajectory_from_spec({"type": "sine"}).to_spec() == SineTrajectory().to_spec()


@pytest.mark.parametrize(
    ("spec", "match"),
    [({"type": "sine", "amplitud": 1.0}, r"unknown key\(s\) \['amplitud'\] for a sine"),
     ({"type": "line", "speed": 0.3, "radius": 2.0}, r"\['radius'\]"),
     ({"type": "spiral"}, "'type' must be one of .* got 'spiral'"),
     ({"speed": 0.3}, "'type' must be one of .* got None"),
     ({"type": "line", "speed": "fast"}, "'speed' must be a finite number, got 'fast'"),
     ({"type": "line", "speed": True}, "'speed' must be a finite number"),
     ({"type": "circle", "radius": float("nan")}, "'radius' must be a finite number"),
     ({"type": "circle", "radius": 0.0}, "radius must be > 0"),
     ({"type": "sine", "period": 0}, "period must be > 0"),
     ({"type": "sine", "heading": "north"}, "'heading' must be a number or 'tangent'"),
     ({"type": "waypoints"}, "missing required key 'points'"),
     ({"type": "waypoints", "points": [[0, 0]]}, "at least two"),
     ({"type": "waypoints", "points": [[0, 0], [0, 0]]}, "consecutive points must differ"),
     ([("type", "sine")], "expected a table/mapping")],
)
def test_bad_trajectory_specs_are_refused_naming_the_problem(spec: Any, match: str) -> None:
    with pytest.raises(SpecificationError, match=match):
        trajectory_from_spec(spec, where="scenario.trajectory")


# ------------------------------------------------------------------------------ shape ramps
def test_shape_ramp_is_continuous_with_continuous_rate() -> None:
    ramp = ShapeRamp("d2", 2.0, 4.0, start=5.0, duration=10.0)
    eps = 1e-9
    for edge, value in ((5.0, 2.0), (15.0, 4.0)):
        for t in (edge - eps, edge, edge + eps):
            v, rate = ramp.at(t)
            assert v == pytest.approx(value, abs=1e-12)
            assert rate == pytest.approx(0.0, abs=1e-6)  # C1: the rate starts and ends at 0
    h = 1e-6
    values = [ramp.at(float(t))[0] for t in np.linspace(0, 20, 2001)]
    assert max(abs(b - a) for a, b in itertools.pairwise(values)) < 0.004
    for t in np.linspace(5.01, 14.99, 50):
        num = (ramp.at(t + h)[0] - ramp.at(t - h)[0]) / (2 * h)
        assert ramp.at(t)[1] == pytest.approx(num, abs=1e-6)
    assert ramp.at(10.0) == (pytest.approx(3.0), pytest.approx(0.3))  # peak rate 1.5 x mean


def test_shape_ramp_of_zero_duration_is_a_step_and_bad_ramps_are_refused() -> None:
    step = ShapeRamp("p", 1.0, 3.0, start=2.0, duration=0.0)
    assert step.at(1.999) == (1.0, 0.0) and step.at(2.0) == (3.0, 0.0)
    with pytest.raises(SpecificationError, match="duration must be >= 0"):
        ShapeRamp("p", 1.0, 3.0, start=2.0, duration=-1.0)
    with pytest.raises(SpecificationError, match="end_value must be finite"):
        ShapeRamp("p", 1.0, float("nan"), start=2.0, duration=1.0)


def test_shape_schedule_applies_ramps_in_order() -> None:
    sched = ShapeSchedule({"d2": 2.0, "psi2": 1.0},
                          (ShapeRamp("d2", 2.0, 3.0, 0.0, 4.0),
                           ShapeRamp("d2", 3.0, 1.0, 10.0, 2.0),
                           ShapeRamp("q", 4.0, 5.0, 20.0, 1.0)))
    assert sched.at(-1.0)[0] == {"d2": 2.0, "psi2": 1.0, "q": 4.0}
    assert sched.at(7.0) == ({"d2": 3.0, "psi2": 1.0, "q": 4.0}, {"d2": 0.0, "q": 0.0})
    values, rates = sched.at(11.0)
    assert values["d2"] == pytest.approx(2.0) and rates["d2"] == pytest.approx(-1.5)
    assert sched.final() == {"d2": 1.0, "psi2": 1.0, "q": 5.0}
