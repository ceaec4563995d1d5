"""Tests of the potential-field laws: each robot's own virtual-leader feed-forward, and the
paper's cluster-space gradient (``gradient = "cluster"``) beside the robot-space one.

Mostly in the reference simulator or on the pure maths; one integration test runs the
cluster-space law in a real fleet of agents.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.scenario.catalog import load_scenario
from agents.scenario.errors import ScenarioError
from cluster.gradient import field_velocity
from cluster.potential import PotentialField
from cluster.simulator import simulate
from cluster.trajectory import CircleTrajectory, ShapeSchedule, StillTrajectory
from tests.fleet import REPO, FleetHarness

LEADERS = [(0.0, 0.0), (-1.0, -1.5), (1.0, -1.5)]
FIG11 = {"x1_2": -1.0, "y1_2": -1.5, "x1_3": 1.0, "y1_3": -1.5, "gx1_0": 0.0, "gy1_0": 0.0}


def circle_with_three_leaders() -> tuple[PotentialField, dict[str, float]]:
    """The README's recipe for turning: distance potentials and one virtual leader each."""
    D = PotentialField(3, [(0, 1), (1, 2), (2, 0)], [(0, 0), (1, 1), (2, 2)], leaders=LEADERS,
                       metric="distance")
    P = np.array(LEADERS)
    shape = {f"d{i + 1}_{j + 1}": float(np.hypot(*(P[j] - P[i])))
             for i, j in [(0, 1), (1, 2), (2, 0)]}
    shape.update({f"g{k + 1}_{k}": 0.01 for k in range(3)})
    return D, shape


def test_circle_with_three_virtual_leaders_ends_within_3_cm_of_them() -> None:
    """Each robot is fed its own leader's velocity (it was the mean of all three: 12 cm)."""
    D, shape = circle_with_three_leaders()
    traj = CircleTrajectory(radius=3.0, period=60.0, heading=None)
    ref, _ = traj.sample(0.0)
    V = D.leader_points(ref)
    initial = np.column_stack([V + 0.05, np.full(3, ref[2])])
    res = simulate(D, traj, ShapeSchedule(shape), initial, duration=60.0)
    far = np.hypot(*(res.poses[-1, :, :2] - D.leader_points(res.ref[-1])).T)
    assert far.max() < 0.03, far
    assert res.settled_error(30.0) < 0.01


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2)), min_size=3, max_size=3),
       st.lists(st.integers(0, 2), min_size=1, max_size=3, unique=True))
def test_feed_forward_is_each_robots_own_leaders_velocity(
    rates: list[tuple[float, float]], goaled: list[int]
) -> None:
    D = PotentialField(3, [(0, 1), (1, 2)], [(i, i) for i in goaled], leaders=LEADERS,
                       metric="distance")
    Vd = np.array(rates)
    ff = D.feed_forward(Vd)
    for i in range(3):
        want = Vd[i] if i in goaled else Vd.mean(axis=0)
        np.testing.assert_allclose(ff[i], want, atol=1e-12)


def fig11(gradient: str) -> PotentialField:
    return PotentialField(3, [(0, 1), (0, 2)], [(0, 0)], gradient=gradient)  # type: ignore[arg-type]


def test_cluster_gradient_makes_every_cluster_variable_obey_cdot_equals_the_force() -> None:
    """The paper's law: J rdot = xi (c_des - c) - (the leaders' motion), on every row."""
    D = PotentialField(3, [(0, 1), (0, 2)], [(0, 0)], xi=0.8, xi_goal=1.7, gradient="cluster")
    rng = np.random.default_rng(3)
    ref, ref_rate = np.array([1.0, 2.0, 0.4]), np.array([0.3, 0.2, 0.1])
    for _ in range(50):
        r = D.random_configuration(rng)
        u = field_velocity(D, r, ref, ref_rate, FIG11)
        V, Vd = D.leader_points(ref), D.leader_rates(ref, ref_rate)
        c = D.kin(r, V)
        c_des, _ = D.desired(ref, ref_rate, FIG11)
        rdot = np.column_stack([u[:, :2], np.zeros(3)]).reshape(-1)
        cdot = D.jacobian(r, V) @ rdot
        cdot[4:6] += Vd[0]  # the goal variable v - p1 moves with the leader
        gain = np.array([0.8] * 4 + [1.7] * 2)
        np.testing.assert_allclose(cdot[:6], gain * (c_des[:6] - c[:6]), atol=1e-12)


@pytest.mark.parametrize("metric", ["vector", "distance"])
def test_both_laws_converge_and_the_cluster_gradient_has_no_slow_mode(metric: str) -> None:
    """From a perturbed start both laws settle (Fig. 11's tree, and the over-defined distance
    triangle). On the tree, at 8 s the robot-space gradient's slowest mode (0.268 against 1)
    still holds error that the cluster-space law has shed."""
    errors = {}
    for gradient in ("robot", "cluster"):
        if metric == "vector":
            D, shape = fig11(gradient), FIG11
        else:
            D, shape = circle_with_three_leaders()
            D = PotentialField(3, D.edges.tolist(), D.goals.tolist(), leaders=LEADERS,
                               metric="distance", gradient=gradient)
        traj = StillTrajectory()
        ref, _ = traj.sample(0.0)
        V = D.leader_points(ref)
        start = (np.array(LEADERS) if metric == "distance"
                 else D.invkin(D.desired(ref, np.zeros(3), shape)[0], V).reshape(3, 3)[:, :2])
        start = start + np.array([[0.5, 0.3], [-0.4, 0.6], [0.3, -0.5]])
        initial = np.column_stack([start, np.zeros(3)])
        res = simulate(D, traj, ShapeSchedule(shape), initial, duration=30.0)
        total = []
        for k in (np.searchsorted(res.t, 8.0), len(res.t) - 1):
            c, c_des = D.kin(res.poses[k].reshape(-1), V), D.desired(ref, np.zeros(3), shape)[0]
            total.append(float(np.abs(D.error(c_des, c)[: D.m - D.n]).max()))
        assert total[1] < 1e-3, (gradient, total)
        errors[gradient] = total[0]
    if metric == "vector":
        assert errors["cluster"] < 0.2 * errors["robot"], errors


def test_cluster_gradient_dependencies_follow_the_rows_of_the_inverse() -> None:
    # chain 1 - 2 - 3 with the goal on robot 1: robot 3's position is goal + d12 + d23
    robot = PotentialField(3, [(0, 1), (1, 2)], [(0, 0)])
    paper = PotentialField(3, [(0, 1), (1, 2)], [(0, 0)], gradient="cluster")
    assert robot.dependencies() == {0: {0, 1}, 1: {0, 1, 2}, 2: {1, 2}}
    assert paper.dependencies() == {0: {0}, 1: {0, 1}, 2: {0, 1, 2}}


def test_scenario_option_gradient_is_validated(tmp_path: Path) -> None:
    text = (REPO / "agents/scenario/shipped/paper_potential_triangle.toml").read_text()
    good = tmp_path / "paper.toml"
    good.write_text(text.replace('metric = "vector"', 'metric = "vector"\ngradient = "cluster"'))
    sc = load_scenario(good)
    assert isinstance(sc.definition, PotentialField) and sc.definition.gradient == "cluster"
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('metric = "vector"', 'metric = "vector"\ngradient = "paper"'))
    with pytest.raises(ScenarioError, match=r"bad\.toml: definition\.gradient must be one of "
                       r"robot, cluster, got 'paper'"):
        load_scenario(bad)


CHAIN_CLUSTER = """
name = "potential_chain_cluster"
duration = 60.0

[definition]
type = "potential_field"
edges = [[1, 2], [2, 3]]
goals = [[1, 0]]
gradient = "cluster"

[robots]
ids = [1, 2, 3]

[shape]
x1_2 = 0.0
y1_2 = -1.5
x2_3 = 0.0
y2_3 = -1.5
gx1_0 = 0.0
gy1_0 = 0.0
"""


@pytest.mark.integration
@pytest.mark.timeout(120)
async def test_agents_run_the_cluster_gradient_with_the_dependencies_of_its_inverse(
    tmp_path: Path,
) -> None:
    """Robot 3 of a 1 - 2 - 3 chain needs robots 1 and 2 under the paper's law (its position
    is goal + d12 + d23): it subscribes to both, and the fleet holds its shape on the sine."""
    path = tmp_path / "chain.toml"
    path.write_text(CHAIN_CLUSTER)
    h = FleetHarness(str(path), tmp_path)
    try:
        await h.start()
        await h.wait_for(h.running, 45, "the trajectory to reach all three agents")
        await h.wait_for(lambda: all(h.events_of("stats", r) for r in (1, 3)), 10,
                         "stats of robots 1 and 3")
        assert h.events_of("stats", 3)[-1].detail["depends_on"] == [1, 2]
        assert h.events_of("stats", 1)[-1].detail["depends_on"] == []
        t_run = time.time()

        def travelled() -> float:
            rows = [s for s in h.states.get(1, []) if s.t >= t_run]
            return 0.0 if len(rows) < 2 else math.hypot(rows[-1].pose[0] - rows[0].pose[0],
                                                        rows[-1].pose[1] - rows[0].pose[1])

        await h.wait_for(lambda: travelled() >= 2.0, 30, "robot 1 to travel 2 m")
        worst = 0.0
        for s in h.states.get(3, [])[-20:]:
            lead = min(h.states[2], key=lambda x: abs(x.t - s.t))
            worst = max(worst, math.hypot(s.pose[0] - lead.pose[0], s.pose[1] - lead.pose[1] + 1.5))
        assert worst < 0.05, worst
    finally:
        codes = await h.close()
    assert all(c == 0 for c in codes.values()), codes
