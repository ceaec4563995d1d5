"""ShapeState: ramps from the values in force to the new ones, refusal of unreachable or
unknown shapes, and the step cache (``current``), which must always equal ``values``."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.core.shaping import ShapeState
from cluster.exceptions import SpecificationError
from cluster.leadfollower import LeadFollower
from cluster.trajectory import ShapeRamp, ShapeSchedule
from transport.messages import Shape

BASE = {"d2": 1.5, "psi2": math.pi / 2, "phi2": 0.0}


def state(ramps: tuple[ShapeRamp, ...] = ()) -> ShapeState:
    s = ShapeState(LeadFollower.chain(2), ShapeSchedule(dict(BASE), ramps))
    s.anchor(100.0)
    return s


def test_a_ramp_goes_smoothly_from_the_values_in_force_to_the_new_ones():
    s = state()
    assert s.apply(Shape(rev=1, t=110.0, values={"d2": 3.5}, ramp=2.0))
    assert s.values(109.0)["d2"] == 1.5
    assert s.values(111.0)["d2"] == pytest.approx(2.5)  # half-way of a smoothstep
    assert s.rates(111.0)["d2"] == pytest.approx(1.5)  # its peak rate 1.5 * 2 m / 2 s
    assert s.values(112.5)["d2"] == 3.5 and s.rates(112.5).get("d2", 0.0) == 0.0
    # a second change ramps from where the first one is when it is sent
    assert s.apply(Shape(rev=2, t=111.0, values={"d2": 1.0}, ramp=1.0))
    assert s.values(111.0)["d2"] == pytest.approx(2.5)
    assert s.values(112.0)["d2"] == pytest.approx(1.0)


def test_old_unknown_and_unreachable_shapes_are_refused_and_the_last_good_one_stays():
    s = state()
    assert s.apply(Shape(rev=3, t=101.0, values={"d2": 2.0}, ramp=0.0))
    assert not s.apply(Shape(rev=3, t=102.0, values={"d2": 9.0}, ramp=0.0))  # not newer
    with pytest.raises(SpecificationError, match="unknown shape variable"):
        s.apply(Shape(rev=4, t=102.0, values={"d9": 1.0}, ramp=0.0))
    with pytest.raises(SpecificationError):
        s.apply(Shape(rev=5, t=102.0, values={"d2": -1.0}, ramp=1.0))
    assert s.rev == 3 and s.values(200.0)["d2"] == 2.0


def test_current_reuses_its_values_between_ramps_and_versions_each_change():
    s = state((ShapeRamp("d2", 1.5, 3.0, 10.0, 2.0),))
    v1, _, k1 = s.current(101.0)
    v2, _, k2 = s.current(105.0)
    assert v1 is v2 and k1 == k2  # steady: no rebuild
    inside = [s.current(110.0 + 0.1 * i) for i in range(1, 20)]
    assert len({k for _, _, k in inside}) == len(inside)  # every ramp step is a new version
    after, _, k3 = s.current(115.0)
    assert after["d2"] == 3.0 and k3 > k2
    assert s.current(120.0)[0] is after


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-5, 30), st.floats(0, 5), st.floats(0.5, 4)),
                max_size=4),
       st.lists(st.floats(-10, 50), min_size=1, max_size=40))
def test_current_always_equals_values(ramps, times):
    s = state(tuple(ShapeRamp("d2", 1.5, end, start, dur) for start, dur, end in ramps))
    for t in sorted(times) + times:  # forwards, then jumping around
        values, rates, _ = s.current(100.0 + t)
        assert values == s.values(100.0 + t) and rates == s.rates(100.0 + t)
