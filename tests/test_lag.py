"""The motion-lag estimator (agents.runs.lag) on seeded synthetic sines of the paper's 20 s period:
followers that attenuate (a first-order loop's gain and phase) or are purely delayed, lags of
0-6 s, windows of 0.4-3 periods, amplitude ratios 0.2-1, up to 1 cm of noise. Its bias, the
coverage of its 95% interval, and the rule that says when a window is too short."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from agents.runs.lag import CI_LEVEL, LagEstimate, motion_lag

HZ = 20.0
PERIOD = 20.0
W = 2 * math.pi / PERIOD
PROPS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def first_order(kp: float, delay: float) -> tuple[float, float]:
    """Gain and lag (s) of ``rdot = kp (y_l(t - delay) - r)`` on the sine."""
    return 1 / math.sqrt(1 + (W / kp) ** 2), math.atan(W / kp) / W + delay


def signals(window: float, lag: float, gain: float, noise: float, phase: float,
            offsets: tuple[float, float], seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A 1 m sine and its follower ``gain`` times as large, ``lag`` s behind, with white
    noise of ``noise`` m on both, sampled at 20 Hz over ``window`` s."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(window * HZ) + 1) / HZ
    lead = np.sin(W * t + phase) + offsets[0] + rng.normal(0, noise, t.size)
    follow = gain * np.sin(W * (t - lag) + phase) + offsets[1] + rng.normal(0, noise, t.size)
    return lead, follow


def tolerance(lag: float) -> float:
    """The bias allowed: 1% of the lag or 5 ms, whichever is larger."""
    return max(0.01 * abs(lag), 0.005)


def case(rng: np.random.Generator) -> tuple[float, float, float]:
    """A window (s), lag (s) and gain: half first-order followers, half pure delays; the
    window at least 3 x the lag (what the estimator asks, LagEstimate.short)."""
    while True:
        window = rng.uniform(0.4, 3.0) * PERIOD
        if rng.random() < 0.5:
            gain, lag = first_order(rng.uniform(W / math.sqrt(24), 5.0), rng.uniform(0, 1.5))
        else:
            gain, lag = rng.uniform(0.2, 1.0), rng.uniform(0.0, 6.0)
        if lag <= 6.0 and 3 * lag <= window - 0.2:
            return window, lag, gain


windows = st.floats(0.4 * PERIOD, 3 * PERIOD)
phases = st.floats(0.0, 2 * math.pi)
offsets = st.tuples(st.floats(-3, 3), st.floats(-3, 3))


@PROPS
@given(window=windows, kp=st.floats(W / math.sqrt(24), 5.0), delay=st.floats(0.0, 1.5),
       phase=phases, offsets=offsets)
def test_a_first_order_follower_s_lag_is_unbiased(window: float, kp: float, delay: float,
                                                  phase: float,
                                                  offsets: tuple[float, float]) -> None:
    gain, lag = first_order(kp, delay)  # gain 0.2-1 over these gains
    assume(lag <= 6.0 and 3 * lag <= window - 0.2)
    est = motion_lag(*signals(window, lag, gain, 0.0, phase, offsets, 0))
    assert est is not None and est.short is None and not est.at_edge
    assert abs(est.lag_s - lag) <= tolerance(lag), est
    assert est.ci_low_s <= lag <= est.ci_high_s
    assert est.gain == pytest.approx(gain, rel=1e-3)
    assert est.window_s == pytest.approx(round(window * HZ) / HZ)


@PROPS
@given(window=windows, lag=st.floats(0.0, 6.0), gain=st.floats(0.2, 1.0), phase=phases,
       offsets=offsets)
def test_a_pure_delay_is_unbiased_whatever_the_gain(window: float, lag: float, gain: float,
                                                    phase: float,
                                                    offsets: tuple[float, float]) -> None:
    assume(3 * lag <= window - 0.2)
    est = motion_lag(*signals(window, lag, gain, 0.0, phase, offsets, 0))
    assert est is not None and est.short is None
    assert abs(est.lag_s - lag) <= tolerance(lag), est


@pytest.mark.parametrize(("window", "lag"), [(10.5, 0.970), (10.5, 1.295), (10.5, 2.590),
                                             (25.0, 1.295), (60.0, 1.295)])
def test_the_issue_s_cases_read_their_true_lag(window: float, lag: float) -> None:
    """issue 25's table: a first-order follower (kp = 1), read 1.032 / 1.395 / 2.809 s on
    10.5 s windows by the gainless least squares."""
    gain = first_order(1.0, 0.0)[0]
    est = motion_lag(*signals(window, lag, gain, 0.0, 0.3, (0.0, -2.0), 0))
    assert est is not None and abs(est.lag_s - lag) <= tolerance(lag), est


def test_bias_and_coverage_over_200_noisy_cases() -> None:
    """200 seeded cases with 0-1 cm of noise: the mean error is within the bias allowed,
    and the 95% interval covers the true lag in 90-99% of them."""
    rng = np.random.default_rng(25)
    errors, covered, scaled = [], [], []
    for seed in range(200):
        window, lag, gain = case(rng)
        lead, follow = signals(window, lag, gain, rng.uniform(0.0, 0.01),
                               rng.uniform(0, 2 * math.pi), (0.0, 0.0), seed)
        est = motion_lag(lead, follow, seed=seed)
        assert est is not None and est.short is None, (window, lag, est)
        errors.append(est.lag_s - lag)
        scaled.append((est.lag_s - lag) / tolerance(lag))
        covered.append(est.ci_low_s <= lag <= est.ci_high_s)
    assert abs(float(np.mean(errors))) <= 0.005
    assert abs(float(np.mean(scaled))) <= 1.0  # the bias, in units of what is allowed
    assert 0.90 <= float(np.mean(covered)) <= 0.99, np.mean(covered)
    assert CI_LEVEL == 0.95


def test_a_sine_s_lag_is_the_smallest_of_its_period() -> None:
    """On 60 s of a 20 s sine, shifts 2.16 s and 2.16 - 20 s fit alike: the lag is 2.16."""
    est = motion_lag(*signals(54.6, 2.16, 0.88, 0.0, 0.0, (0.0, 0.0), 0))
    assert est is not None and est.lag_s == pytest.approx(2.16, abs=0.005)


@PROPS
@given(window=st.floats(8.0, 30.0), beyond=st.floats(0.1, 3.0), gain=st.floats(0.2, 1.0),
       phase=phases)
def test_a_window_shorter_than_3_lags_is_flagged(window: float, beyond: float, gain: float,
                                                 phase: float) -> None:
    lag = window / 3 + beyond
    assume(lag <= PERIOD / 2)  # within half a period: one best shift
    est = motion_lag(*signals(window, lag, gain, 0.0, phase, (0.0, 0.0), 0))
    assert est is not None and est.short is not None, est


@PROPS
@given(window=windows, lag=st.floats(0.0, 6.0), gain=st.floats(0.2, 1.0), phase=phases)
def test_a_window_of_3_lags_or_more_is_not(window: float, lag: float, gain: float,
                                            phase: float) -> None:
    assume(3 * lag <= window - 0.2)
    est = motion_lag(*signals(window, lag, gain, 0.0, phase, (0.0, 0.0), 0))
    assert est is not None and est.short is None


def test_the_interval_is_seeded_and_widens_with_noise() -> None:
    lead, follow = signals(20.0, 1.3, 0.7, 0.01, 0.0, (0.0, 0.0), 1)
    a: LagEstimate | None = motion_lag(lead, follow, seed=3)
    b = motion_lag(lead, follow, seed=3)
    c = motion_lag(lead, follow, seed=4)
    assert a is not None and b is not None and c is not None
    assert (a.ci_low_s, a.ci_high_s) == (b.ci_low_s, b.ci_high_s)
    assert a.lag_s == c.lag_s and (a.ci_low_s, a.ci_high_s) != (c.ci_low_s, c.ci_high_s)
    quiet = motion_lag(*signals(20.0, 1.3, 0.7, 0.001, 0.0, (0.0, 0.0), 1))
    assert quiet is not None
    assert quiet.ci_high_s - quiet.ci_low_s < a.ci_high_s - a.ci_low_s


def chain_from_rest(kp: float, delay: float, hops: int, duration: float,
                    start: float) -> tuple[np.ndarray, np.ndarray, float]:
    """A chain of ``hops`` first-order followers (``rdot = kp (y_l(t - delay) - r)``, Euler
    at 1 kHz) of a 1 m sine, every robot starting 0.2 m off the path: the last two robots'
    signals at 20 Hz from ``start`` s to ``duration`` s, and the steady-state lag of the
    last hop (the analytic one of :func:`first_order`)."""
    dt, sub = 0.001, round(1 / (HZ * 0.001))
    n = round(duration / dt) + 1
    t = np.arange(n) * dt
    y = np.zeros((hops + 1, n))
    y[0] = np.sin(W * t)
    d = round(delay / dt)
    for k in range(1, hops + 1):
        y[k, 0] = 0.2 * (-1) ** k
        for i in range(1, n):
            j = max(i - 1 - d, 0)
            y[k, i] = y[k, i - 1] + dt * kp * (y[k - 1, j] - y[k, i - 1])
    keep = slice(round(start / dt), None, sub)
    return y[hops - 1, keep], y[hops, keep], first_order(kp, delay)[1]


@pytest.mark.parametrize("kp,delay,hops", [(1.0, 0.35, 1), (1.0, 0.35, 2), (1.0, 0.35, 3),
                                            (0.8, 0.0, 2)])
@pytest.mark.parametrize("start,duration", [(4.5, 15.0), (8.0, 15.0), (18.0, 60.0)])
def test_behind_a_transient_the_interval_covers_the_steady_lag(
        kp: float, delay: float, hops: int, start: float, duration: float) -> None:
    """Robots that start 0.2 m off the path, measured from ``start`` (4.5 s: the report's
    settled start of a 15 s run), their transient still decaying in short windows: the shift
    the fit reads there is off the steady lag by up to 32 ms, several times what the
    residuals' bootstrap says. The drift term widens the interval to cover the steady lag;
    on 42 s from 18 s (a 60 s run) there is no drift and the interval is the bootstrap's."""
    lead, follow, steady = chain_from_rest(kp, delay, hops, duration, start)
    est = motion_lag(lead, follow)
    assert est is not None and est.short is None
    assert est.ci_low_s <= steady <= est.ci_high_s, (est, steady)
    if duration == 60.0:
        assert est.drift_s < 0.0005 and est.ci_high_s - est.ci_low_s < 0.004, est
    assert est.ci_high_s - est.ci_low_s < 0.1 * steady  # still an interval, not a shrug
