"""Tests of the reference simulator on the paper's experiments (Figs. 8-11) and a virtual structure.

Each experiment starts from a perturbed formation and follows the default SineTrajectory
(0.3 m/s in x, 1 m amplitude, 20 s period) for 60 s, with holonomic and with differential-drive
robots; after the transient (t >= 20 s) the formation error must stay under 1 cm and the
cluster's reference point must follow the trajectory. Lead-follower runs are also checked for
the paper's lag along a chain (distributed mode: a follower maps its leader's measured velocity,
one control step old) and for the distributed blocks reproducing the centralized law exactly
when they get the leader's current command instead.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import numpy as np
import pytest
from numpy.typing import NDArray

from agents.runs.lag import motion_lag
from agents.scenario.catalog import resolve_scenario
from agents.scenario.spec import Scenario
from cluster.base import ClusterDefinition
from cluster.control import Gains, VelocityLimits
from cluster.exceptions import SpecificationError
from cluster.law import FollowerBlocks, LeaderBlock
from cluster.leadfollower import LeadFollower
from cluster.lfkin import lf_order
from cluster.potential import PotentialField
from cluster.robots import HolonomicRobots
from cluster.sensing import Knowledge, hop_lag
from cluster.simulator import SimResult, simulate
from cluster.structure import VirtualStructure
from cluster.trajectory import ShapeSchedule, SineTrajectory
from cluster.triangle import TriangleCentroid

FloatArray = NDArray[np.float64]
PI = np.pi
DURATION = 60.0
SETTLED_AFTER = 20.0
FORMATION_TOL = 0.01  # m
TRACKING_TOL = 0.02  # m
CHAIN_SHAPE = {"d2": 2.0, "psi2": PI / 2, "d3": 2.0, "psi3": PI / 2}

EXPERIMENTS: dict[str, tuple[Callable[[], ClusterDefinition], dict[str, float]]] = {
    "fig8-centralized-line": (lambda: TriangleCentroid(heading_offset=PI),
                              {"p": 2.0, "q": 4.0, "beta": 0.0}),
    "fig9-star": (lambda: LeadFollower.star(3),
                  {"d2": 2.0, "psi2": PI / 2, "d3": 4.0, "psi3": PI / 2}),
    "fig10-chain": (lambda: LeadFollower.chain(3), CHAIN_SHAPE),
    "fig11-potential-triangle": (
        lambda: PotentialField(3, [(0, 1), (0, 2)], [(0, 0)]),
        {"x1_2": -1.0, "y1_2": -1.5, "x1_3": 1.0, "y1_3": -1.5, "gx1_0": 0.0, "gy1_0": 0.0},
    ),
    "virtual-structure": (lambda: VirtualStructure([(0, 1), (-1, -1), (1, -1)]), {}),
}
MODELS = ["holonomic", "diffdrive"]


def start_poses(D: ClusterDefinition, shape: dict[str, float], perturb: float,
                seed: int) -> FloatArray:
    """The desired formation at t = 0, with seeded position and heading perturbations."""
    ref, rate = SineTrajectory().sample(0.0)
    c_des, _ = D.desired(ref, rate, shape)
    r0 = (D.invkin(c_des, D.leader_points(ref)) if isinstance(D, PotentialField)
          else D.invkin(c_des))
    rng = np.random.default_rng(seed)
    noise = np.column_stack([rng.normal(0, perturb, (D.n, 2)), rng.normal(0, 0.2, D.n)])
    return np.asarray(r0.reshape(D.n, 3) + noise, dtype=np.float64)


@functools.cache
def run(name: str, model: str, mode: str = "auto", tau: float | None = None,
        perturb: float = 0.3) -> SimResult:
    make, shape = EXPERIMENTS[name]
    D = make()
    limits = VelocityLimits() if tau is None else VelocityLimits(tau=tau)
    return simulate(D, SineTrajectory(), ShapeSchedule(dict(shape)),
                    start_poses(D, shape, perturb, seed=len(name)), duration=DURATION,
                    model=model, mode=mode, limits=limits)


def reference_point(D: ClusterDefinition, res: SimResult) -> FloatArray:
    """Where the trajectory's reference should be: the leader, robot 1 on its goal, or the
    centroid (triangle and virtual structure)."""
    if isinstance(D, LeadFollower):
        return np.asarray(res.poses[:, D.root, :2])
    if isinstance(D, PotentialField):
        return np.asarray(res.poses[:, 0, :2])
    return np.asarray(res.poses[:, :, :2].mean(axis=1))


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_experiment_settles_to_the_formation_and_follows_the_sine(name: str, model: str) -> None:
    D = EXPERIMENTS[name][0]()
    res = run(name, model)
    assert res.t[-1] == pytest.approx(DURATION)
    assert res.error[0].max() > 0.05  # it did start out of formation
    settled = res.settled_error(SETTLED_AFTER)
    assert settled < FORMATION_TOL, f"formation error {settled:.4f} m after {SETTLED_AFTER} s"
    late = res.t >= SETTLED_AFTER
    track = np.hypot(*(reference_point(D, res) - res.ref[:, :2]).T)[late]
    assert track.max() < TRACKING_TOL, f"reference point {track.max():.3f} m off the trajectory"
    assert np.ptp(res.poses[late][:, :, 1], axis=0).min() > 1.9  # every robot weaves +-1 m
    assert np.all(np.isfinite(res.poses)) and np.all(np.isfinite(res.vels))


def path_lag(a: FloatArray, b: FloatArray, dt: float) -> float:
    """Delay (s) of path b behind path a from the peak of their cross-correlation, refined to
    sub-sample resolution by a parabola through the peak."""
    a, b = a - a.mean(), b - b.mean()
    xc = np.correlate(b, a, "full")
    k = int(np.argmax(xc))
    y0, y1, y2 = xc[k - 1], xc[k], xc[k + 1]
    frac = 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)
    return float((k - (a.size - 1) + frac) * dt)


def y_lags(res: SimResult, pairs: list[tuple[int, int]]) -> list[float]:
    late = res.t >= SETTLED_AFTER
    y = res.poses[late][:, :, 1]
    dt = float(res.t[1] - res.t[0])
    return [path_lag(y[:, i], y[:, j], dt) for i, j in pairs]


@pytest.mark.parametrize("tau", [0.0, 0.05])
def test_lag_grows_along_a_distributed_chain(tau: float) -> None:
    """Fig. 10: robot 3 trails robot 2, which trails robot 1, and the delays add up. In the
    distributed law a follower sees its leader's measured velocity, one control step old."""
    l12, l23, l13 = y_lags(run("fig10-chain", "holonomic", "distributed", tau),
                           [(0, 1), (1, 2), (0, 2)])
    assert l12 > 1e-3 and l23 > 1e-3
    assert l13 > 1.5 * max(l12, l23)
    assert l13 == pytest.approx(l12 + l23, rel=0.1)
    assert l13 < 0.1  # milliseconds, not a visible fraction of the 20 s period


def test_star_followers_lag_the_leader_together() -> None:
    """Fig. 9: both followers trail the leader by the same delay and move together."""
    l12, l13, l23 = y_lags(run("fig9-star", "holonomic", "distributed"),
                           [(0, 1), (0, 2), (1, 2)])
    assert l12 > 1e-3
    assert l13 == pytest.approx(l12, rel=0.05)
    assert abs(l23) < 0.1 * l12


def test_centralized_lead_follower_has_no_lag() -> None:
    lags = y_lags(run("fig10-chain", "holonomic", "centralized"), [(0, 1), (1, 2), (0, 2)])
    assert max(abs(x) for x in lags) < 1e-4


def run_blocks_with_current_leader_command(D: LeadFollower, shape: dict[str, float],
                                           initial: FloatArray, limits: VelocityLimits,
                                           gains: Gains, duration: float) -> FloatArray:
    """The distributed blocks (one per robot, as the agents run them), stepped leader first
    so that each follower maps its leader's command of this step; the simulator's loop
    otherwise."""
    traj, sched = SineTrajectory(), ShapeSchedule(dict(shape))
    robots = HolonomicRobots(initial, limits)
    leader = LeaderBlock(gains, limits)
    blocks = {i: FollowerBlocks(D, [i], gains, limits) for i in range(D.n) if i != D.root}
    period, substeps = 0.05, 5
    steps = round(duration / period)
    out = []
    for k in range(steps + 1):
        t = k * period
        ref, rate = traj.sample(t)
        values, rates = sched.at(t)
        pose = robots.pose
        out.append(pose)
        if k == steps:
            break
        cmd = np.zeros_like(pose)
        for i in lf_order(D.parents):
            if i == D.root:
                cmd[i] = leader.command(pose[i], ref, rate, period)
                continue
            p = int(D.parents[i])
            c_des, cd_des = blocks[i].targets(values, rates, ref, rate)
            cmd[i] = blocks[i].command(pose[[i]], pose[[p]], cmd[[p]], c_des, cd_des, period)[0]
        for _ in range(substeps):
            robots.step(cmd, period / substeps)
    return np.array(out)


@pytest.mark.parametrize("name", ["fig9-star", "fig10-chain"])
def test_distributed_blocks_given_the_leaders_command_match_the_centralized_run(
    name: str
) -> None:
    """Same law, whole cluster vs one block per robot: with the leader's current command
    (holonomic robots, tau = 0) the trajectories agree to rounding error."""
    make, shape = EXPERIMENTS[name]
    D = make()
    assert isinstance(D, LeadFollower)
    limits, gains, duration = VelocityLimits(tau=0), Gains(), 30.0
    initial = start_poses(D, shape, 0.2, seed=3)
    central = simulate(D, SineTrajectory(), ShapeSchedule(dict(shape)), initial,
                       duration=duration, mode="centralized", limits=limits, gains=gains)
    blocks = run_blocks_with_current_leader_command(D, shape, initial, limits, gains, duration)
    assert blocks.shape == central.poses.shape
    np.testing.assert_allclose(blocks, central.poses, atol=1e-6, rtol=0)
    # the simulator's distributed mode (leader velocity one step old) differs only by that lag
    dist = simulate(D, SineTrajectory(), ShapeSchedule(dict(shape)), initial,
                    duration=duration, mode="distributed", limits=limits, gains=gains)
    late = central.t >= SETTLED_AFTER
    assert np.abs(dist.poses[late] - central.poses[late])[:, :, :2].max() < 0.02


def test_recording_every_kth_step_subsamples_the_same_run() -> None:
    make, shape = EXPERIMENTS["fig10-chain"]
    D = make()
    initial = start_poses(D, shape, 0.3, seed=1)
    kw = {"duration": 5.0, "model": "diffdrive"}
    full = simulate(D, SineTrajectory(), ShapeSchedule(dict(shape)), initial, **kw)
    sub = simulate(D, SineTrajectory(), ShapeSchedule(dict(shape)), initial, record_every=4,
                   **kw)
    assert full.poses.shape == (101, 3, 3) and full.error.shape == (101, 3)
    np.testing.assert_array_equal(sub.t, full.t[::4])
    np.testing.assert_array_equal(sub.poses, full.poses[::4])
    np.testing.assert_array_equal(sub.ref, full.ref[::4])


def test_simulator_refuses_bad_runs() -> None:
    D = LeadFollower.chain(3)
    sched = ShapeSchedule(dict(CHAIN_SHAPE))
    with pytest.raises(SpecificationError, match="2 initial poses for a 3-robot cluster"):
        simulate(D, SineTrajectory(), sched, np.zeros((2, 3)), duration=1.0)
    with pytest.raises(SpecificationError, match="must be positive"):
        simulate(D, SineTrajectory(), sched, start_poses(D, CHAIN_SHAPE, 0.1, 0), duration=0.0)
    res = simulate(D, SineTrajectory(), sched, start_poses(D, CHAIN_SHAPE, 0.1, 0), duration=1.0)
    with pytest.raises(SpecificationError, match="no samples after t=5"):
        res.settled_error(5.0)


# ------------------------------------------------- follower knowledge: the paper's followers
def run_scenario(name: str, clock_offset: float = 0.0,
                 **knowledge: object) -> tuple[SimResult, Scenario]:
    """A shipped scenario in the reference simulator, its follower knowledge changed by
    ``knowledge`` (fields of :class:`Knowledge`), the followers' clock ``clock_offset`` s
    ahead of the simulated time (0: samples on the leader's stamps)."""
    sc = resolve_scenario(name)
    k = dataclasses.replace(sc.knowledge, **knowledge)  # type: ignore[arg-type]
    sc = sc.with_overrides(knowledge=k)
    return simulate(sc.definition, sc.trajectory, sc.shape, sc.initial, duration=sc.duration,
                    model=sc.model, gains=sc.gains, limits=sc.limits, lookahead=sc.lookahead,
                    control_period=1.0 / sc.rate, knowledge=k, clock_offset=clock_offset), sc


def lags(res: SimResult, pairs: list[tuple[int, int]]) -> list[float]:
    """Delays (s) of robot j's y(t) behind robot i's after the transient, by least squares
    over the shifted overlap (:func:`agents.runs.lag.motion_lag`, which the report uses: the
    plain cross-correlation of :func:`path_lag` is biased towards 0 for lags of seconds)."""
    late = res.t >= SETTLED_AFTER
    y = res.poses[late][:, :, 1]
    hz = 1.0 / float(res.t[1] - res.t[0])
    out = []
    for i, j in pairs:
        est = motion_lag(y[:, i], y[:, j], hz)
        assert est is not None and not est.at_edge
        out.append(est.lag_s)
    return out


def per_hop(sc: Scenario, aligned: bool = True) -> float:
    traj = sc.trajectory
    assert isinstance(traj, SineTrajectory)
    lag = hop_lag(sc.knowledge, sc.gains.kp, 2 * PI / traj.period, 1.0 / sc.rate,
                  aligned=aligned)
    assert lag is not None
    return lag


def test_faithful_chain_lag_grows_with_depth_as_the_first_order_loop_predicts() -> None:
    """Fig. 10 as the paper ran it: position-only followers, 10 Hz, 0.3 s old. Each hop trails
    its leader by about atan(omega/kp)/omega + age, and robot 3 trails robot 1 by two hops."""
    res, sc = run_scenario("paper_chain_faithful")
    assert sc.knowledge == Knowledge("none", 10.0, 0.3)
    l12, l23, l13 = lags(res, [(0, 1), (1, 2), (0, 2)])
    assert l12 > 0.5
    assert l13 > l12 + 0.5
    hop = per_hop(sc)
    assert hop == pytest.approx(1.294, abs=0.01)
    assert l12 == pytest.approx(hop, rel=0.05) and l23 == pytest.approx(hop, rel=0.05)
    assert l13 == pytest.approx(2 * hop, rel=0.05)
    assert res.settled_error(SETTLED_AFTER) < 1.0  # it keeps the formation, trailing
    # the paper's geometry: followers south of their leader at psi = pi/2
    y = res.poses[res.t >= SETTLED_AFTER][:, :, 1].mean(axis=0)
    assert y[1] == pytest.approx(y[0] - 2.0, abs=0.1) and y[2] == pytest.approx(y[1] - 2.0,
                                                                                abs=0.1)


def test_faithful_star_followers_lag_alike() -> None:
    res, sc = run_scenario("paper_star_faithful")
    l12, l13, l23 = lags(res, [(0, 1), (0, 2), (1, 2)])
    assert l12 > 0.5
    assert l13 == pytest.approx(l12, rel=0.05)
    assert abs(l23) < 0.05 * l12
    assert l12 == pytest.approx(per_hop(sc), rel=0.05)


@pytest.mark.parametrize("feedforward", ["leader_velocity", "estimated"])
def test_feedforward_leaves_only_the_sensing_age(feedforward: str) -> None:
    """With the leader's velocity fed forward (published or estimated from the sensed
    positions) the first-order lag cancels: each hop trails by the sensing age only."""
    res, sc = run_scenario("paper_chain_faithful", feedforward=feedforward)
    l12, l23 = lags(res, [(0, 1), (1, 2)])
    age = per_hop(sc)
    assert age == pytest.approx(0.325)
    assert l12 == pytest.approx(age, abs=0.03) and l23 == pytest.approx(age, abs=0.03)


@pytest.mark.parametrize(("rate", "clock_offset"), [(7.0, 0.0137), (10.0, 0.0311),
                                                   (13.0, 0.0423)])
def test_sampling_off_the_stamps_ages_as_the_unaligned_formula_says(
        rate: float, clock_offset: float) -> None:
    """The agents' sampling: their sample grid has any phase to the leader's stamps, and
    7 or 13 Hz do not divide the 20 Hz control rate. With feed-forward each hop trails by
    the unaligned sensing age, about a control period more than the aligned one."""
    res, sc = run_scenario("paper_chain_faithful", clock_offset, feedforward="leader_velocity",
                           rate=rate)
    age, aligned = per_hop(sc, aligned=False), per_hop(sc, aligned=True)
    for lag in lags(res, [(0, 1), (1, 2)]):
        assert lag == pytest.approx(age, abs=0.015)
        assert abs(lag - aligned) > 0.03


def test_without_feedforward_unaligned_sampling_adds_its_age_to_the_loop_s_lag() -> None:
    res, sc = run_scenario("paper_chain_faithful", 0.0311)  # no feed-forward, 10 Hz, 0.3 s
    hop = per_hop(sc, aligned=False)
    assert hop == pytest.approx(1.344, abs=0.001)
    l12, l23 = lags(res, [(0, 1), (1, 2)])
    assert l12 == pytest.approx(hop, rel=0.02) and l23 == pytest.approx(hop, rel=0.02)
    assert l12 > per_hop(sc, aligned=True) + 0.02


def test_the_default_shipped_chain_still_lags_by_milliseconds() -> None:
    res, sc = run_scenario("paper_chain")
    assert sc.knowledge.exact
    l12, l13 = lags(res, [(0, 1), (0, 2)])
    assert 0 < l12 < l13 < 0.1


def test_noisy_sensing_is_seeded() -> None:
    a, _ = run_scenario("paper_chain_faithful", noise=0.02, seed=5)
    b, _ = run_scenario("paper_chain_faithful", noise=0.02, seed=5)
    c, _ = run_scenario("paper_chain_faithful", noise=0.02, seed=6)
    np.testing.assert_array_equal(a.poses, b.poses)
    assert not np.array_equal(a.poses, c.poses)
    assert lags(a, [(0, 2)])[0] > 2.0  # the lag survives 2 cm of noise
