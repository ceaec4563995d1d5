"""The single-robot fast path (cluster/single.py) equals the numpy fleet path within 1e-12:
plants of both models, the leader law and the follower law in both bearing frames, with and
without limits and integral action, over thousands of random configurations; and a settled
plant's one-step integration equals the sub-stepped one."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cluster.control import Gains, VelocityLimits
from cluster.law import FollowerBlocks, LeaderBlock
from cluster.leadfollower import LeadFollower
from cluster.robots import DifferentialDriveRobots, HolonomicRobots
from cluster.single import (
    DiffDrivePlant,
    FollowerLaw,
    HolonomicPlant,
    LeaderLaw,
    advance,
    make_plant,
)

TOL = 1e-12
CASES = 2000


def random_limits(rng: np.random.Generator) -> VelocityLimits:
    return VelocityLimits(v_max=float(rng.uniform(0.2, 2.0)), w_max=float(rng.uniform(0.5, 4)),
                          a_max=float(rng.uniform(0.5, 5)), alpha_max=float(rng.uniform(1, 10)),
                          tau=float(rng.choice([0.0, rng.uniform(0.01, 0.3)])))


def random_pose(rng: np.random.Generator) -> tuple[float, float, float]:
    return (float(rng.uniform(-20, 20)), float(rng.uniform(-20, 20)),
            float(rng.uniform(-np.pi, np.pi)))


def close(a: object, b: object) -> bool:
    return bool(np.allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float),
                            rtol=TOL, atol=TOL))


@pytest.mark.parametrize("model", ["holonomic", "diffdrive"])
def test_plant_steps_equal_the_numpy_robots(model):
    rng = np.random.default_rng(11 if model == "holonomic" else 12)
    for case in range(CASES):
        lim = random_limits(rng)
        pose = random_pose(rng)
        L = float(rng.uniform(0.05, 0.5))
        ref = (HolonomicRobots(np.array([pose]), lim) if model == "holonomic"
               else DifferentialDriveRobots(np.array([pose]), lim, L))
        fast = make_plant(model, pose, lim, L)  # type: ignore[arg-type]
        for _ in range(4):  # a few steps, so the velocity state is exercised too
            u = tuple(float(v) for v in rng.normal(0, 1.5, 3))
            dt = float(rng.uniform(1e-4, 0.1))
            ref.step(np.array([u]), dt)
            fast.step(u, dt)  # type: ignore[arg-type]
            assert close(fast.pose, ref.pose[0]), (case, fast.pose, ref.pose[0])
            assert close(fast.velocity, ref.velocity[0]), (case, fast.velocity, ref.velocity[0])


def test_holonomic_plant_with_a_limit_binding_matches():
    lim = VelocityLimits(v_max=0.5, a_max=1.0, tau=0.0)
    ref = HolonomicRobots(np.zeros((1, 3)), lim)
    fast = HolonomicPlant((0.0, 0.0, 0.0), lim)
    for _ in range(50):
        ref.step(np.array([[3.0, -2.0, 9.0]]), 0.02)
        fast.step((3.0, -2.0, 9.0), 0.02)
        assert close(fast.pose, ref.pose[0]) and close(fast.velocity, ref.velocity[0])
    assert abs(np.hypot(*fast.velocity[:2]) - 0.5) < 1e-12  # the speed limit did bind


@pytest.mark.parametrize("model", ["holonomic", "diffdrive"])
def test_settled_plant_takes_one_exact_step(model):
    rng = np.random.default_rng(3)
    lim = VelocityLimits(tau=0.05)
    for _ in range(200):
        pose = random_pose(rng)
        one = make_plant(model, pose, lim, 0.2)  # type: ignore[arg-type]
        many = make_plant(model, pose, lim, 0.2)  # type: ignore[arg-type]
        # settle both on a straight-line command (diffdrive: along its heading, no turning)
        th = one.pose[2]
        speed = float(rng.uniform(0.1, 0.9))
        u = ((speed * np.cos(th), speed * np.sin(th), 0.0) if model == "diffdrive"
             else (float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-0.5, 0.5)), 0.0))
        for p in (one, many):
            for _ in range(400):
                p.step(u, 0.01)  # type: ignore[arg-type]
        assert one.settled(u)  # type: ignore[arg-type]
        assert advance(one, u, 0.05, 0.01) == 1  # type: ignore[arg-type]
        for _ in range(5):
            many.step(u, 0.01)  # type: ignore[arg-type]
        assert close(one.pose, many.pose) and close(one.velocity, many.velocity)


def test_unsettled_plant_is_sub_stepped():
    p = HolonomicPlant((0.0, 0.0, 0.0), VelocityLimits())
    assert not p.settled((1.0, 0.0, 0.0))
    assert advance(p, (1.0, 0.0, 0.0), 0.05, 0.01) == 5
    assert advance(p, (1.0, 0.0, 0.0), 0.0, 0.01) == 0


@pytest.mark.parametrize("ki", [0.0, 0.7])
@pytest.mark.parametrize("limited", [False, True])
def test_leader_law_equals_leader_block(ki, limited):
    rng = np.random.default_rng(21)
    for case in range(CASES // 4):
        g = Gains(kp=float(rng.uniform(0.1, 3)), ki=ki, i_limit=float(rng.uniform(0.1, 2)))
        lim = random_limits(rng) if limited else None
        turn = bool(rng.integers(0, 2))
        ref_block, fast = (LeaderBlock(g, lim, controls_heading=turn),
                           LeaderLaw(g, lim, controls_heading=turn))
        for _ in range(4):
            pose, ref = random_pose(rng), random_pose(rng)
            rate = tuple(float(v) for v in rng.normal(0, 1, 3))
            dt = float(rng.uniform(1e-3, 0.1))
            want = ref_block.command(np.array(pose), np.array(ref), np.array(rate), dt)
            got = fast.command(pose, ref, rate, dt)  # type: ignore[arg-type]
            assert close(got, want), (case, got, want)


@pytest.mark.parametrize("bearing", ["global", "body"])
@pytest.mark.parametrize("ki", [0.0, 0.5])
@pytest.mark.parametrize("limited", [False, True])
@pytest.mark.parametrize("feedforward,direction", [
    ("leader_velocity", "leader_to_follower"), ("none", "leader_to_follower"),
    ("estimated", "follower_to_leader"), ("none", "follower_to_leader")])
def test_follower_law_equals_follower_blocks(bearing, ki, limited, feedforward, direction):
    rng = np.random.default_rng(31)
    lf = LeadFollower.chain(2, bearing=bearing, psi_direction=direction)
    body = bearing == "body"
    # the default mode on 500 configurations per combination, the other modes on 125
    default = (feedforward, direction) == ("leader_velocity", "leader_to_follower")
    for case in range(CASES // 4 if default else CASES // 16):
        g = Gains(kp=float(rng.uniform(0.1, 3)), ki=ki, i_limit=float(rng.uniform(0.1, 2)))
        lim = random_limits(rng) if limited else None
        turn = bool(rng.integers(0, 2))
        blocks = FollowerBlocks(lf, [1], g, lim, controls_heading=turn, feedforward=feedforward)
        fast = FollowerLaw(g, lim, body=body, controls_heading=turn, psi0=lf.psi0,
                           feedforward=feedforward)
        lab = lf.labels[1]
        for _ in range(4):
            d = float(rng.uniform(0.3, 6))
            psi, phi = (float(v) for v in rng.uniform(-4, 4, 2))
            rates = tuple(float(v) for v in rng.normal(0, 0.3, 3))
            ref, ref_rate = random_pose(rng), tuple(float(v) for v in rng.normal(0, 1, 3))
            shape = {f"d{lab}": d, f"psi{lab}": psi, f"phi{lab}": phi}
            shape_rate = {f"d{lab}": rates[0], f"psi{lab}": rates[1], f"phi{lab}": rates[2]}
            c_des, cd_des = blocks.targets(shape, shape_rate, np.array(ref), np.array(ref_rate))
            fc, fcd = fast.targets(d, psi, phi, rates, ref[2], ref_rate[2])  # type: ignore[arg-type]
            assert close(fc, c_des[0]) and close(fcd, cd_des[0]), case
            own, lead = random_pose(rng), random_pose(rng)
            if np.hypot(own[0] - lead[0], own[1] - lead[1]) < 0.1:
                continue
            lvel = tuple(float(v) for v in rng.normal(0, 1, 3))
            dt = float(rng.uniform(1e-3, 0.1))
            want = blocks.command(np.array([own]), np.array([lead]), np.array([lvel]), c_des,
                                  cd_des, dt)[0]
            got = fast.command(own, lead, lvel, fc, fcd, dt)  # type: ignore[arg-type]
            assert close(got, want), (case, got, want)
            if feedforward == "none" and ki == 0:  # the leader's velocity plays no part
                zero = blocks.command(np.array([own]), np.array([lead]), np.zeros((1, 3)),
                                      c_des, cd_des, dt)[0]
                assert close(zero, want), (case, zero, want)


def test_plants_refuse_bad_input():
    with pytest.raises(ValueError, match="finite"):
        HolonomicPlant((0.0, float("nan"), 0.0), VelocityLimits())
    with pytest.raises(ValueError, match="lookahead"):
        DiffDrivePlant((0.0, 0.0, 0.0), VelocityLimits(), 0.0)
    with pytest.raises(ValueError, match="model"):
        make_plant("tank", (0.0, 0.0, 0.0), VelocityLimits())  # type: ignore[arg-type]


def _same_pose(a: object, b: object) -> bool:
    """Poses equal within TOL, the heading compared on the circle (a sum wrapped once and
    one wrapped every sub-step may sit on either side of +-pi)."""
    pa, pb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    dth = (pa[2] - pb[2] + np.pi) % (2 * np.pi) - np.pi
    return close(pa[:2], pb[:2]) and abs(dth) <= TOL


def test_closed_form_advance_equals_the_sub_stepped_numpy_robot():
    """A holonomic robot advanced over a control period takes its sub-steps at once in
    closed form when no limit binds (HolonomicPlant.steps), and the result is the numpy
    robot's, sub-stepped as the agents always did, over thousands of random cases; both
    branches (closed form and sub-steps) are exercised."""
    rng = np.random.default_rng(41)
    taken = {1: 0, 5: 0}
    for case in range(CASES):
        lim = random_limits(rng)
        pose = random_pose(rng)
        ref = HolonomicRobots(np.array([pose]), lim)
        fast = HolonomicPlant(pose, lim)
        for _ in range(6):
            # small commands near the current velocity (the limits mostly do not bind) and
            # large ones (they do)
            scale = float(rng.choice([0.05, 0.3, 3.0]))
            u = tuple(float(v) for v in np.array(fast.velocity) + rng.normal(0, scale, 3))
            n = advance(fast, u, 0.05, 0.01)  # type: ignore[arg-type]
            for _ in range(5):
                ref.step(np.array([u]), 0.01)
            taken[n] = taken.get(n, 0) + 1
            assert _same_pose(fast.pose, ref.pose[0]), (case, fast.pose, ref.pose[0])
            assert close(fast.velocity, ref.velocity[0]), (case, fast.velocity, ref.velocity[0])
    assert taken[1] > CASES and taken[5] > CASES  # both branches ran often


def test_closed_form_steps_refuse_when_a_limit_would_bind():
    lim = VelocityLimits(v_max=1.0, a_max=1.0, tau=0.05)
    p = HolonomicPlant((0.0, 0.0, 0.0), lim)
    before = (p.pose, p.velocity)
    assert not p.steps((2.0, 0.0, 0.0), 0.01, 5)  # above v_max
    assert not p.steps((0.9, 0.0, 0.0), 0.01, 5)  # first step's change > a_max h
    assert (p.pose, p.velocity) == before  # nothing changed
    assert p.steps((0.001, 0.0, 0.0), 0.01, 5)
    assert p.velocity[0] > 0


# ------------------------------------------------------------------ anti-windup
@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), v_max=st.floats(0.05, 3.0), steps=st.integers(2, 12))
def test_the_integral_holds_after_a_scaled_command_on_both_paths(seed, v_max, steps):
    """A follower whose last command was scaled down (its limits, or the slowing near a
    singularity) does not integrate its error at the next step; otherwise it does. The
    numpy blocks and the float law agree step by step."""
    rng = np.random.default_rng(seed)
    lf = LeadFollower.chain(2)
    g = Gains(kp=1.0, ki=0.8, i_limit=50.0)
    lim = VelocityLimits(v_max=v_max, w_max=2.0, a_max=1.0, alpha_max=1.0)
    blocks = FollowerBlocks(lf, [1], g, lim)
    fast = FollowerLaw(g, lim, psi0=lf.psi0)
    lab = lf.labels[1]
    shape = {f"d{lab}": 2.0, f"psi{lab}": 1.0, f"phi{lab}": 0.0}
    rates = {f"d{lab}": 0.0, f"psi{lab}": 0.0, f"phi{lab}": 0.0}
    c_des, cd_des = blocks.targets(shape, rates, np.zeros(3), np.zeros(3))
    fc, fcd = fast.targets(2.0, 1.0, 0.0, (0.0, 0.0, 0.0), 0.0, 0.0)
    scaled_before = False
    for _ in range(steps):
        # the follower anywhere from at its leader (a singularity: slowed) to far off
        own = (float(rng.uniform(-0.02, 0.02)) if rng.random() < 0.3
               else float(rng.uniform(-6, 6)), float(rng.uniform(-6, 6)), 0.0)
        before = list(fast._pi.integral)
        want = blocks.command(np.array([own]), np.zeros((1, 3)), np.zeros((1, 3)), c_des,
                              cd_des, 0.05)[0]
        got = fast.command(own, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), fc, fcd, 0.05)
        assert close(got, want)
        assert close(fast._pi.integral, blocks.controller.integral)
        if scaled_before:
            assert fast._pi.integral == before  # held
        else:
            assert fast._pi.integral != before  # integrated
        # scaled down: slowed near the singularity, or a limit binds (the speed or the turn
        # rate at its bound)
        scaled_before = (fast.scale < 1.0 or math.hypot(got[0], got[1]) >= v_max * (1 - 1e-12)
                         or abs(got[2]) >= lim.w_max * (1 - 1e-12))
    assert fast._pi.hold == scaled_before == bool(blocks.controller.hold[0])


def test_a_saturated_leader_stops_winding_up():
    """Held 40 m off its reference with a 0.1 m/s limit, a leader's integral stops after the
    first step: without the hold it would reach its 5 m s clamp in 5 s."""
    g = Gains(kp=1.0, ki=1.0, i_limit=5.0)
    lim = VelocityLimits(v_max=0.1, w_max=1.0, a_max=1.0, alpha_max=1.0)
    law, block = LeaderLaw(g, lim), LeaderBlock(g, lim)
    for _ in range(200):  # 10 s at 20 Hz, the robot never getting closer
        law.command((0.0, 0.0, 0.0), (40.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.05)
        block.command(np.zeros(3), np.array([40.0, 0.0, 0.0]), np.zeros(3), 0.05)
    assert law._pi.integral[0] == pytest.approx(40.0 * 0.05)  # the first step only
    assert block.controller.integral[0] == pytest.approx(40.0 * 0.05)
    # 2 m past the reference the integral's push is cancelled: the command is not scaled, so
    # the next step integrates again
    law.command((42.0, 0.0, 0.0), (40.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.05)
    assert law._pi.integral[0] == pytest.approx(2.0) and not law._pi.hold
    law.command((42.0, 0.0, 0.0), (40.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.05)
    assert law._pi.integral[0] == pytest.approx(2.0 - 2.0 * 0.05)
