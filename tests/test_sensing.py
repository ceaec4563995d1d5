"""Property tests of cluster.sensing: sample and hold, delay, seeded noise, the finite-difference
estimate, the feed-forward choice and the first-order hop lag."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cluster.exceptions import SpecificationError
from cluster.sensing import Knowledge, LeaderSensor, feedforward_velocity, hop_lag

PROPS = settings(max_examples=60, deadline=None)
STEP = 0.05  # s between the leader states fed in


def feed(sensor: LeaderSensor[int], k: int, v: tuple[float, float] = (0.3, -0.2)) -> None:
    """Leader state number k: stamped k * STEP, moving at v (m/s) from the origin."""
    t = k * STEP
    sensor.observe(t, (v[0] * t, v[1] * t, 0.1 * t), (v[0], v[1], 0.1), k)


rates = st.one_of(st.none(), st.floats(1.0, 30.0))
delays = st.floats(0.0, 1.0)


@PROPS
@given(rate=rates, delay=delays, k_end=st.integers(40, 120))
def test_a_sample_is_the_newest_state_at_least_delay_old_at_its_sample_instant(
        rate: float | None, delay: float, k_end: int) -> None:
    sensor: LeaderSensor[int] = LeaderSensor(Knowledge(rate=rate, delay=delay), 1)
    for k in range(k_end + 1):
        feed(sensor, k)
        now = k * STEP
        got = sensor.sensed(now)
        instant = now if rate is None else math.floor(now * rate + 1e-9) / rate
        newest = math.floor((instant - delay) / STEP + 1e-9)
        if newest < 0:
            assert got is None
            continue
        assert got is not None
        assert got.tag == min(newest, k)
        assert got.t <= instant - delay + 1e-9  # at least `delay` old at its instant
        assert now - got.t >= delay - 1e-9


@PROPS
@given(rate=st.floats(1.0, 15.0), delay=delays, seed=st.integers(0, 2**16))
def test_samples_are_held_between_sample_instants(rate: float, delay: float, seed: int) -> None:
    sensor: LeaderSensor[int] = LeaderSensor(Knowledge(rate=rate, delay=delay, noise=0.05,
                                                       seed=seed), 2)
    held: dict[int, tuple[float, float, float] | None] = {}
    for k in range(160):
        feed(sensor, k)
        now = k * STEP
        got = sensor.sensed(now)
        instant = math.floor(now * rate + 1e-9)
        pose = None if got is None else got.pose
        if instant in held:
            assert pose == held[instant]  # the same sample (noise included) until the next
        held[instant] = pose
        assert sensor.sensed(now) is got  # asking again changes nothing


@PROPS
@given(vx=st.floats(-2, 2), vy=st.floats(-2, 2), rate=rates, delay=delays)
def test_finite_differences_recover_a_constant_velocity(vx: float, vy: float,
                                                       rate: float | None, delay: float) -> None:
    sensor: LeaderSensor[int] = LeaderSensor(Knowledge(feedforward="estimated", rate=rate,
                                                       delay=delay), 3)
    seen = 0
    for k in range(100):
        feed(sensor, k, (vx, vy))
        got = sensor.sensed(k * STEP)
        if got is None:
            continue
        seen += 1
        if seen > 2 and got.est_vel != (0.0, 0.0, 0.0):
            np.testing.assert_allclose(got.est_vel, (vx, vy, 0.1), atol=1e-9)
            assert feedforward_velocity("estimated", got) == got.est_vel
    assert seen > 0


@PROPS
@given(rate=rates, delay=delays)
def test_feedforward_picks_published_estimated_or_no_velocity(rate: float | None,
                                                               delay: float) -> None:
    sensor: LeaderSensor[int] = LeaderSensor(Knowledge(rate=rate, delay=delay), 4)
    for k in range(60):
        feed(sensor, k)
    got = sensor.sensed(60 * STEP)
    assert got is not None
    assert feedforward_velocity("leader_velocity", got) == (0.3, -0.2, 0.1)
    assert feedforward_velocity("none", got) == (0.0, 0.0, 0.0)
    assert feedforward_velocity("estimated", got) == got.est_vel


def test_noise_is_seeded_per_follower_and_has_the_given_spread() -> None:
    def readings(seed: int, follower: int) -> np.ndarray:
        sensor: LeaderSensor[int] = LeaderSensor(Knowledge(noise=0.1, seed=seed), follower)
        out = []
        for k in range(4000):
            sensor.observe(k * STEP, (1.0, 2.0, 0.0), (0.0, 0.0, 0.0), k)
            got = sensor.sensed(k * STEP)
            assert got is not None
            out.append(got.pose[:2])
        return np.array(out)

    a, b, c = readings(7, 1), readings(7, 1), readings(7, 2)
    np.testing.assert_array_equal(a, b)  # the same seed and follower: the same noise
    assert not np.allclose(a, c)  # another follower: other noise
    err = a - np.array([1.0, 2.0])
    assert np.abs(err.mean(axis=0)).max() < 0.01
    assert err.std(axis=0) == pytest.approx([0.1, 0.1], rel=0.05)


def test_exact_knowledge_is_every_state_as_received() -> None:
    assert Knowledge().exact
    assert not Knowledge(feedforward="none").exact and not Knowledge(rate=50.0).exact
    sensor: LeaderSensor[int] = LeaderSensor(Knowledge(), 1)
    for k in range(10):
        feed(sensor, k)
        got = sensor.sensed(k * STEP)
        t = k * STEP
        assert got is not None and got.tag == k and got.pose == (0.3 * t, -0.2 * t, 0.1 * t)
    sensor.reset()
    assert sensor.sensed(1.0) is None


@pytest.mark.parametrize("kw,match", [
    ({"feedforward": "psychic"}, "follower.feedforward"), ({"rate": 0.0}, "sensing.rate"),
    ({"rate": math.inf}, "sensing.rate"), ({"delay": -1.0}, "sensing.delay"),
    ({"noise": math.nan}, "sensing.noise"), ({"seed": -1}, "sensing.seed")])
def test_knowledge_refuses_bad_values(kw: dict[str, object], match: str) -> None:
    with pytest.raises(SpecificationError, match=match):
        Knowledge(**kw)  # type: ignore[arg-type]


@PROPS
@given(kp=st.floats(0.2, 5.0), period=st.floats(5.0, 60.0), delay=delays,
       rate=st.one_of(st.none(), st.floats(1.0, 40.0)))
def test_hop_lag_adds_the_loop_s_lag_without_feedforward(
        kp: float, period: float, delay: float, rate: float | None) -> None:
    w = 2 * math.pi / period
    none = hop_lag(Knowledge("none", rate, delay), kp, w, 0.05)
    fed = hop_lag(Knowledge("leader_velocity", rate, delay), kp, w, 0.05)
    assert none is not None and fed is not None
    assert 0 < none - fed < 1 / kp  # below the time constant, towards it at low frequency
    assert hop_lag(Knowledge("none"), 0.0, w, 0.05) is None


def measured_age(rate: float, delay: float, phase: float, h: float = 0.05,
                 steps: int = 3000) -> float:
    """Mean age (s) of what a LeaderSensor senses at control steps that fall on its
    leader's stamps ``phase + j h`` (on the sensor's clock, whose sample instants are
    ``k / rate``): the agents' sampling, phase-locked to their leader."""
    sensor: LeaderSensor[None] = LeaderSensor(Knowledge("leader_velocity", rate, delay), 1)
    ages = []
    for j in range(steps):
        t = phase + j * h
        sensor.observe(t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), None)
        got = sensor.sensed(t)
        if got is not None and j * h > delay + 2.0:
            ages.append(t - got.t)
    return float(np.mean(ages))


@settings(max_examples=30, deadline=None)
@given(rate=st.sampled_from([1.0, 3.0, 7.0, 9.0, 10.0, 13.0, 17.0, 20.0, 29.0, 40.0]),
       periods=st.integers(0, 20), phase=st.floats(0.002, 0.048))
def test_hop_lag_is_the_age_a_sensor_sampling_off_the_stamps_gives(
        rate: float, periods: int, phase: float) -> None:
    """The sensing age of unaligned sampling (any phase of the sample grid to the stamps,
    rates that do not divide the control rate) against the sensor the agents run."""
    delay = 0.05 * periods
    age = hop_lag(Knowledge("leader_velocity", rate, delay), 1.0, 0.3, 0.05)
    assert age is not None
    assert measured_age(rate, delay, phase) == pytest.approx(age, abs=0.001)


@pytest.mark.parametrize("rate", [1.0, 4.0, 5.0, 10.0, 20.0])
@pytest.mark.parametrize("periods", [0, 6])
def test_hop_lag_aligned_is_the_age_on_the_stamps(rate: float, periods: int) -> None:
    """Sample instants on the stamps (phase 0, 1/rate whole periods): one period younger."""
    delay = 0.05 * periods
    k = Knowledge("leader_velocity", rate, delay)
    age = hop_lag(k, 1.0, 0.3, 0.05, aligned=True)
    assert age is not None
    assert measured_age(rate, delay, 0.0) == pytest.approx(age, abs=0.001)
    unaligned = hop_lag(k, 1.0, 0.3, 0.05)
    assert unaligned == pytest.approx(age + 0.05)


def test_hop_lag_matches_a_simulated_first_order_follower() -> None:
    """The formula against a direct simulation of rdot = kp (y_l(t - a) - y) at 20 Hz, its
    samples taken on the leader's stamps (aligned)."""
    kp, w, h, delay, rate = 1.0, 2 * math.pi / 20, 0.05, 0.3, 10.0
    t = np.arange(0, 200, h)
    y = np.zeros_like(t)
    for k in range(1, t.size):
        sample = math.floor(t[k - 1] * rate + 1e-9) / rate - delay
        y[k] = y[k - 1] + h * kp * (math.sin(w * max(sample, 0.0)) - y[k - 1])
    late = t > 100
    # the phase of y against sin(w t), by least squares on sin and cos
    A = np.column_stack([np.sin(w * t[late]), np.cos(w * t[late])])
    s, c = np.linalg.lstsq(A, y[late], rcond=None)[0]
    lag = -math.atan2(c, s) / w
    want = hop_lag(Knowledge("none", rate, delay), kp, w, h, aligned=True)
    assert want is not None and lag == pytest.approx(want, abs=0.01)
