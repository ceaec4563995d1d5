"""Tests of the watch on singularities (:mod:`cluster.conditioning`): the pure rules (speed
scaling, the follower block's condition number in closed form, the event watch, the refusal of
near-singular shapes), the laws that slow down, and a real fleet that starts a follower next to
its leader: it says so, slows, moves out, says it is clear, and refuses a near-singular shape.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.core.shaping import ShapeState
from agents.scenario.catalog import load_scenario
from agents.scenario.errors import ScenarioError
from cluster.conditioning import (
    CLEAR_FACTOR,
    COND_SLOW,
    COND_STOP,
    SPEED_FLOOR,
    ConditionWatch,
    check_shape_condition,
    follower_condition,
    speed_scale,
    watched_condition,
)
from cluster.control import ClusterController, Gains, VelocityLimits, centralized_command
from cluster.exceptions import SpecificationError
from cluster.law import CentralizedLaw, FollowerBlocks
from cluster.leadfollower import LeadFollower
from cluster.single import FollowerLaw
from cluster.trajectory import ShapeSchedule
from cluster.triangle import TriangleCentroid
from tests.fleet import REPO, FleetHarness
from transport.messages import Shape

conds = st.floats(1.0, 1e12, allow_nan=False)


# ---------------------------------------------------------------------------- pure rules
@settings(max_examples=500, deadline=None)
@given(conds, conds)
def test_speed_scale_is_one_then_falls_smoothly_to_the_floor(a: float, b: float) -> None:
    lo, hi = min(a, b), max(a, b)
    s_lo, s_hi = speed_scale(lo), speed_scale(hi)
    assert SPEED_FLOOR <= s_hi <= s_lo <= 1.0  # bounded, non-increasing
    if hi <= COND_SLOW:
        assert s_hi == 1.0
    if lo >= COND_STOP:
        assert s_lo == SPEED_FLOOR
    # continuous: a 1 % change of cond moves the scale by at most the smoothstep's slope
    slope = 1.5 * (1 - SPEED_FLOOR) / math.log(COND_STOP / COND_SLOW)
    assert abs(speed_scale(lo * 1.01) - s_lo) <= slope * math.log(1.01) + 1e-12


def test_speed_scale_counts_nan_and_inf_as_singular_and_refuses_bad_thresholds() -> None:
    assert speed_scale(math.nan) == SPEED_FLOOR and speed_scale(math.inf) == SPEED_FLOOR
    with pytest.raises(SpecificationError, match="slow < stop"):
        speed_scale(10.0, slow=1e5, stop=1e3)


@settings(max_examples=300, deadline=None)
@given(st.floats(1e-5, 1e4), st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi),
       st.booleans())
def test_follower_condition_is_the_condition_number_of_its_rows_of_j(
    d: float, psi: float, th: float, body: bool
) -> None:
    D = LeadFollower.chain(2, bearing="body" if body else "global")
    r = np.array([0.3, -0.2, th, 0.3 + d * math.cos(psi), -0.2 + d * math.sin(psi), 0.1])
    J = D.jacobian(r)[list(D.block_rows(1))]
    want = float(np.linalg.cond(J))
    assert follower_condition(d, body) == pytest.approx(want, rel=1e-6)
    assert watched_condition(D, r) == pytest.approx(max(1.0, want), rel=1e-6)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(conds, st.just(math.nan)), max_size=60))
def test_condition_watch_warns_once_per_episode(seq: list[float]) -> None:
    w = ConditionWatch()
    said = [(c, w.update(c)) for c in seq]
    events = [e for _, e in said if e is not None]
    # alternating, starting with a warning
    assert all(e == ("near_singular" if k % 2 == 0 else "singularity_clear")
               for k, e in enumerate(events))
    for c, e in said:
        if e == "near_singular":
            assert math.isnan(c) or c > COND_SLOW
        if e == "singularity_clear":
            assert c < CLEAR_FACTOR * COND_SLOW
    assert w.warned == (len(events) % 2 == 1)


# ---------------------------------------------------------------- near-singular shapes
@pytest.mark.parametrize(("make", "shape", "match"), [
    (TriangleCentroid, {"p": 1e-5, "q": 2.0, "beta": 1.0}, r"p=1e-05.*cond\(J\) = 3\.67e\+05"),
    (TriangleCentroid, {"p": 2.0, "q": 2.0, "beta": math.pi - 1e-2}, r"cond\(J\) = 4\.9e\+04"),
    (lambda: LeadFollower.chain(3), {"d2": 1e-5}, r"d2=1e-05.*cond\(J\) = 1\.41e\+05"),
])
def test_near_singular_shapes_are_refused_naming_values_and_condition(
    make: object, shape: dict[str, float], match: str
) -> None:
    D = make()  # type: ignore[operator]
    with pytest.raises(SpecificationError, match="ill-conditioned") as info:
        check_shape_condition(D, D.check_shape(shape))
    assert re.search(match, str(info.value)), str(info.value)
    # the paper's shapes pass
    check_shape_condition(D, D.check_shape({}))


def test_shape_messages_and_scenario_files_refuse_near_singular_shapes(tmp_path: Path) -> None:
    d = LeadFollower.chain(2)
    s = ShapeState(d, ShapeSchedule(d.check_shape({"d2": 1.5})))
    s.anchor(100.0)
    with pytest.raises(SpecificationError, match=r"shape rev 1: .*d2=1e-05.*ill-conditioned"):
        s.apply(Shape(rev=1, t=101.0, values={"d2": 1e-5}, ramp=2.0))
    assert s.rev == 0 and s.values(200.0)["d2"] == 1.5
    text = (REPO / "agents/scenario/shipped/paper_centralized_line.toml").read_text()
    bad = tmp_path / "line.toml"
    bad.write_text(re.sub(r"(?m)^p = .*$", "p = 0.00001", text))
    with pytest.raises(ScenarioError, match=r"line\.toml: \[shape\]: .*ill-conditioned"):
        load_scenario(bad)


# ------------------------------------------------------------------------- slowing down
def test_a_follower_next_to_its_leader_is_slowed_on_floats_and_in_numpy_alike() -> None:
    gains, limits = Gains(), VelocityLimits(v_max=50.0, w_max=50.0)
    own, leader, vel = (0.0, 1e-4, 0.0), (0.0, 0.0, 0.0), (0.3, 0.0, 0.0)
    c_des, cd_des = (1.0, math.pi / 2, 0.0), (0.0, 0.0, 0.0)
    law = FollowerLaw(gains, limits)
    u = law.command(own, leader, vel, c_des, cd_des, 0.05)
    assert law.condition == pytest.approx(math.sqrt(2) / 1e-4)
    assert law.scale == pytest.approx(speed_scale(law.condition)) and law.scale < 0.5
    free = FollowerLaw(gains, limits)
    far = free.command((0.0, 1.0, 0.0), leader, vel, c_des, cd_des, 0.05)
    assert free.scale == 1.0 and math.hypot(*far[:2]) > 0
    D = LeadFollower.chain(2)
    blocks = FollowerBlocks(D, [1], gains, limits)
    un = blocks.command(np.array([own]), np.array([leader]), np.array([vel]),
                        np.array([c_des]), np.array([cd_des]), 0.05)
    np.testing.assert_allclose(un[0], u, atol=1e-12)
    assert blocks.scale[0] == pytest.approx(law.scale)


def test_the_centralized_controller_slows_a_triangle_near_its_singularity() -> None:
    T = TriangleCentroid()
    law = CentralizedLaw(T, Gains(), None)
    shape = T.check_shape({"p": 2.0, "q": 4.0, "beta": 0.5})
    ref = np.array([0.0, 0.0, 0.0])
    near = np.array([[0.0, 0.0, 0.0], [1e-5, 0.0, 0.0], [0.0, 4.0, 0.0]])
    u = law.command(near, np.zeros((3, 3)), ref, np.zeros(3), shape, {}, 0.05)
    assert law.condition > COND_STOP and law.scale == SPEED_FLOOR
    plain = CentralizedLaw(T, Gains(), None)
    good = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    plain.command(good, np.zeros((3, 3)), ref, np.zeros(3), shape, {}, 0.05)
    assert plain.scale == 1.0
    # the same step unscaled (a fresh controller: no integral state), times the floor
    c_des, cd_des = T.desired(ref, np.zeros(3), shape)
    raw = centralized_command(T, near.reshape(-1), c_des, cd_des,
                              ClusterController(T.angular, Gains()), 0.05)
    assert np.abs(raw).max() > 0
    np.testing.assert_allclose(u, SPEED_FLOOR * raw, atol=1e-12)


# ----------------------------------------------------------------------- a real fleet
NEAR = """
name = "near_singular"
duration = 60.0

[definition]
type = "lead_follower"
parents = { "2" = 1 }

[robots]
ids = [1, 2]
initial = [[0.0, 0.0, 0.0], [0.0, 0.0005, 0.0]]

[shape]
d2 = 1.0
psi2 = 1.5707963267948966

[trajectory]
type = "still"
"""


@pytest.mark.integration
@pytest.mark.timeout(120)
async def test_a_fleet_near_a_singularity_says_so_slows_moves_out_and_refuses_such_shapes(
    tmp_path: Path,
) -> None:
    path = tmp_path / "near.toml"
    path.write_text(NEAR)
    h = FleetHarness(str(path), tmp_path)
    try:
        await h.start()
        await h.wait_for(lambda: h.events_of("near_singular", 2), 45,
                         "robot 2's near_singular event")
        warn = h.events_of("near_singular", 2)[0].detail
        assert warn["condition"] > COND_SLOW and warn["speed_scale"] < 1.0, warn
        assert warn["leader"] == 1 and warn["threshold"] == COND_SLOW

        def d2() -> float:
            a, b = h.latest(1), h.latest(2)
            if a is None or b is None:
                return 0.0
            return math.hypot(b.pose[0] - a.pose[0], b.pose[1] - a.pose[1])

        await h.wait_for(lambda: h.events_of("singularity_clear", 2), 30,
                         "robot 2's singularity_clear event")
        await h.wait_for(lambda: abs(d2() - 1.0) < 0.02, 30, "robot 2 to reach its slot")
        res = subprocess.run(
            [sys.executable, "-m", "agents.cli", "inject", "--scenario", str(path),
             "--connect", h.seed, "shape", "d2=0.00001"], cwd=REPO, capture_output=True,
            text=True, timeout=30)
        assert res.returncode == 2, res.stdout + res.stderr
        assert "ill-conditioned" in res.stdout + res.stderr, res.stdout + res.stderr
        assert len(h.events_of("near_singular", 2)) == 1
        assert abs(d2() - 1.0) < 0.02
    finally:
        codes = await h.close()
    assert all(c == 0 for c in codes.values()), codes
