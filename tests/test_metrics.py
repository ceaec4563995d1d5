"""Property tests of agents.runs.metrics: clock offsets injected on purpose, lags of known shifts,
formation errors against a direct computation, and the supervisor using the same errors."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.runs.lag import LAG_RANGE_FRACTION, motion_lag
from agents.runs.metrics import (
    GRID_HZ,
    clock_offsets,
    formation_error_series,
    formation_errors,
    ntp_samples,
)
from agents.scenario.catalog import resolve_scenario
from cluster.exceptions import SingularityError, SpecificationError

EPOCH = 1_754_000_000.0  # epoch times of 2025: a float resolves ~0.24 µs
#: Float error of NTP arithmetic on epoch times (s): a few resolutions of the inputs.
EPS = 2e-6
HZ = GRID_HZ

PROPS = settings(max_examples=60, deadline=None,
                 suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------- clock offsets
def _probes(theta: float, n: int, base: float, jitter: float, symmetric: bool,
            seed: int) -> tuple[list[dict[str, Any]], np.ndarray]:
    """Pong events of a robot whose clock is ``theta`` s ahead of the supervisor's.

    Returns the events and each probe's true round trip (s).
    """
    rng = np.random.default_rng(seed)
    t1 = EPOCH + 2.0 * np.arange(n) + rng.uniform(0, 0.5, n)
    d1 = base + jitter * rng.random(n)  # supervisor -> robot
    d2 = d1 if symmetric else base + jitter * rng.random(n)  # robot -> supervisor
    answer = rng.uniform(0, 0.005, n)
    t2 = t1 + d1 + theta  # robot clock
    t3 = t2 + answer  # robot clock
    t4 = t3 - theta + d2  # supervisor clock
    events = [{"t": float(c), "what": "pong", "robot": 7,
               "detail": {"t1": float(a), "t2": float(b), "t3": float(c)}, "recv": float(d)}
              for a, b, c, d in zip(t1, t2, t3, t4, strict=True)]
    return events, d1 + d2


offsets = st.builds(lambda sign, mag: sign * mag, st.sampled_from([-1.0, 1.0]),
                    st.floats(0.002, 5.0))


@PROPS
@given(theta=offsets, n=st.integers(1, 40), base=st.floats(1e-4, 0.05),
       jitter=st.floats(0.0, 0.05), symmetric=st.booleans(), seed=st.integers(0, 2**32 - 1))
def test_clock_offset_recovers_an_injected_offset_within_half_a_round_trip(
        theta: float, n: int, base: float, jitter: float, symmetric: bool, seed: int) -> None:
    events, rtt = _probes(theta, n, base, jitter, symmetric, seed)
    est = clock_offsets(events)[7]
    offset = est["offset_ms"] / 1000.0
    used = np.sort(rtt)[: max(1, n // 4)]
    bound = 0.0 if symmetric else float(used[-1]) / 2.0  # the docstring's bound
    assert abs(offset - theta) <= bound + EPS
    assert est["probes"] == n
    assert est["rtt_ms"] / 1000.0 == pytest.approx(float(np.median(used)), abs=EPS)
    # the documented sign: a robot clock ahead gives a positive offset
    if abs(theta) > bound + EPS:
        assert math.copysign(1.0, offset) == math.copysign(1.0, theta)


@PROPS
@given(theta=offsets, latency=st.floats(0.0, 0.2), jitter=st.floats(0.0, 0.02),
       seed=st.integers(0, 2**32 - 1))
def test_removing_the_offset_from_robot_timestamps_gives_the_true_latency(
        theta: float, latency: float, jitter: float, seed: int) -> None:
    events, rtt = _probes(theta, 16, 0.001, jitter, False, seed)
    offset = clock_offsets(events)[7]["offset_ms"] / 1000.0
    sent_true = EPOCH + 100.0
    stamp = sent_true + theta  # the robot stamps a state with its own clock
    recv = sent_true + latency  # the supervisor receives it on its clock
    measured = recv - (stamp - offset)
    bound = float(np.sort(rtt)[:4][-1]) / 2.0
    assert abs(measured - latency) <= bound + EPS
    # and without the correction the latency is off by the offset
    assert abs((recv - stamp) - (latency - theta)) <= EPS


@pytest.mark.parametrize("theta", [0.25, -0.25, 3.0, -3.0])
def test_offset_sign_convention_with_jittery_delays(theta: float) -> None:
    events, _ = _probes(theta, 20, 0.002, 0.01, False, 1)
    offset_ms = clock_offsets(events)[7]["offset_ms"]
    assert offset_ms == pytest.approx(theta * 1000.0, abs=6.0)
    assert (offset_ms > 0) == (theta > 0)


def test_ntp_samples_of_a_single_probe() -> None:
    # robot clock 2 s ahead; 10 ms out, 30 ms back, answered in 1 ms
    off, rtt = ntp_samples([100.0], [102.010], [102.011], [100.041])
    assert off[0] == pytest.approx(2.0 - 0.010, abs=1e-9)  # (d1 - d2) / 2 = -10 ms
    assert rtt[0] == pytest.approx(0.040, abs=1e-9)


def test_clock_offsets_skip_other_events_and_incomplete_pongs() -> None:
    events: list[dict[str, Any]] = [
        {"what": "stats", "robot": 1, "detail": {}, "recv": 1.0, "t": 1.0},
        {"what": "pong", "robot": None, "detail": {"t1": 0, "t2": 0, "t3": 0}, "recv": 1.0},
        {"what": "pong", "robot": 2, "detail": {"t1": 0.0}, "recv": 1.0, "t": 1.0},
    ]
    assert clock_offsets(events) == {}


# ---------------------------------------------------------------------------- motion lag
def _range(n: int, hz: float = HZ) -> float:
    return LAG_RANGE_FRACTION * (n - 1) / hz


@PROPS
@given(duration=st.floats(10.0, 60.0), frac=st.floats(-1.0, 1.0),
       period_factor=st.floats(2.2, 4.0), amp=st.floats(0.2, 5.0),
       phase=st.floats(0.0, 2 * math.pi), offsets_m=st.tuples(st.floats(-3, 3), st.floats(-3, 3)))
def test_lag_of_shifted_sines(duration: float, frac: float, period_factor: float, amp: float,
                              phase: float, offsets_m: tuple[float, float]) -> None:
    t = np.arange(int(duration * HZ)) / HZ
    R = _range(t.size)
    tau = frac * (R - 0.05)  # anywhere in the range, up to its edge
    period = period_factor * R  # longer than the range both ways: one best shift

    def y(s: np.ndarray) -> np.ndarray:
        return amp * np.sin(2 * np.pi * s / period + phase)

    est = motion_lag(y(t) + offsets_m[0], y(t - tau) + offsets_m[1])
    assert est is not None
    assert est.range_s == pytest.approx(R)
    assert abs(est.lag_s - tau) <= 1.0 / HZ
    assert not est.at_edge


def _smooth(seed: int, sigma: float, start: float, end: float) -> tuple[np.ndarray, np.ndarray]:
    """A random smooth signal: white noise at 200 Hz smoothed by a Gaussian of sigma s."""
    fine = 200.0
    rng = np.random.default_rng(seed)
    pad = 4 * sigma
    tf = np.arange(start - pad, end + pad, 1.0 / fine)
    k = np.arange(-pad, pad + 1.0 / fine, 1.0 / fine)
    kernel = np.exp(-0.5 * (k / sigma) ** 2)
    s = np.convolve(rng.standard_normal(tf.size), kernel / kernel.sum(), mode="same")
    return tf, s


@PROPS
@given(seed=st.integers(0, 2**32 - 1), duration=st.floats(15.0, 50.0),
       frac=st.floats(-1.0, 1.0), sigma=st.floats(0.3, 1.5))
def test_lag_of_shifted_random_smooth_signals(seed: int, duration: float, frac: float,
                                              sigma: float) -> None:
    t = np.arange(int(duration * HZ)) / HZ
    R = _range(t.size)
    tau = frac * (R - 0.05)
    tf, s = _smooth(seed, sigma, -R - 1.0, float(t[-1]) + 1.0)
    lead, follow = np.interp(t, tf, s), np.interp(t - tau, tf, s)
    est = motion_lag(lead, follow)
    assert est is not None
    assert abs(est.lag_s - tau) <= 1.0 / HZ
    assert not est.at_edge


@PROPS
@given(duration=st.floats(15.0, 50.0), beyond=st.floats(0.3, 5.0),
       sign=st.sampled_from([-1, 1]), phase=st.floats(0.0, 2 * math.pi))
def test_a_shift_beyond_the_range_is_flagged_at_the_edge(duration: float, beyond: float,
                                                         sign: int, phase: float) -> None:
    t = np.arange(int(duration * HZ)) / HZ
    R = _range(t.size)
    tau = sign * (R + beyond)
    period = 5.0 * (R + beyond)  # no shift of the range is closer to tau modulo the period

    def y(s: np.ndarray) -> np.ndarray:
        return np.sin(2 * np.pi * s / period + phase)

    est = motion_lag(y(t), y(t - tau))
    assert est is not None
    assert est.at_edge
    assert abs(est.lag_s) == pytest.approx(R, abs=1.0 / HZ)
    assert math.copysign(1.0, est.lag_s) == sign


@pytest.mark.parametrize("tau", [4.0, 6.0, -4.0, -6.0])
def test_lags_of_4_and_6_s_are_recovered_not_clipped(tau: float) -> None:
    # the signals of a 40 s run after its 12 s transient: 28 s, range +- 9.3 s
    t = np.arange(int(28 * HZ)) / HZ
    y = lambda s: 2.0 * np.sin(2 * np.pi * s / 30.0) + 0.5 * np.sin(2 * np.pi * s / 23.0)  # noqa: E731
    est = motion_lag(y(t), y(t - tau))
    assert est is not None and not est.at_edge
    assert est.lag_s == pytest.approx(tau, abs=0.01)
    # the former fixed +- 3 s range: now said, not silent
    clipped = motion_lag(y(t), y(t - tau), max_lag=3.0)
    assert clipped is not None and clipped.at_edge
    assert abs(clipped.lag_s) == pytest.approx(3.0, abs=0.01)


def test_lag_needs_five_seconds_of_moving_signals() -> None:
    t = np.arange(int(4.9 * HZ)) / HZ
    assert motion_lag(np.sin(t), np.sin(t)) is None
    t = np.arange(int(20 * HZ)) / HZ
    assert motion_lag(np.ones_like(t), np.sin(t)) is None
    assert motion_lag(np.sin(t), np.sin(t[:-1])) is None


# ---------------------------------------------------------------------- formation errors
CHAIN = resolve_scenario("paper_chain")  # 1 -> 2 -> 3, each 2 m south of its leader (paper)
VS = resolve_scenario("virtual_structure")


def _chain_direct(P: np.ndarray, live: list[int]) -> np.ndarray:
    """Chain errors computed by hand: distance from 2 m x depth gap south of the nearest live
    ancestor (or of the shallowest live robot, the new root, when none is)."""
    out = np.full(3, np.nan)
    if not live:
        return out
    root = min(live)  # depth = index along the chain
    for j in live:
        anc = [a for a in live if a < j]
        lead = max(anc) if anc else (None if j == root else root)
        if lead is None:
            out[j] = 0.0
            continue
        slot = P[lead, :2] - np.array([0.0, 2.0 * (j - lead)])
        out[j] = float(np.hypot(*(P[j, :2] - slot)))
    return out


coords = st.floats(-20.0, 20.0, allow_nan=False)
pose = st.tuples(coords, coords, st.floats(-math.pi, math.pi))


@PROPS
@given(rows=st.lists(st.tuples(st.tuples(pose, pose, pose),
                               st.tuples(st.booleans(), st.booleans(), st.booleans())),
                     min_size=1, max_size=6))
def test_chain_formation_error_series_matches_a_direct_computation(
        rows: list[tuple[tuple[Any, ...], tuple[bool, ...]]]) -> None:
    P = np.array([r[0] for r in rows], dtype=float)
    M = np.array([r[1] for r in rows], dtype=bool)
    err = formation_error_series(CHAIN.definition, P, M, lambda k: CHAIN.shape.base)
    assert err.shape == (len(rows), 3)
    for k in range(len(rows)):
        want = _chain_direct(P[k], np.flatnonzero(M[k]).tolist())
        np.testing.assert_allclose(err[k], want, rtol=0, atol=1e-9, equal_nan=True)


@PROPS
@given(rows=st.lists(st.tuples(st.tuples(pose, pose, pose, pose),
                               st.tuples(*[st.booleans()] * 4)), min_size=1, max_size=4))
def test_cluster_formation_error_needs_every_robot(
        rows: list[tuple[tuple[Any, ...], tuple[bool, ...]]]) -> None:
    d = VS.definition
    P = np.array([r[0] for r in rows], dtype=float)
    M = np.array([r[1] for r in rows], dtype=bool)
    err = formation_error_series(d, P, M, lambda k: VS.shape.base)
    for k in range(len(rows)):
        if not M[k].all():
            assert np.isnan(err[k]).all()
            continue
        try:
            want = d.formation_error(P[k].reshape(-1), VS.shape.base)
        except (SpecificationError, SingularityError):
            assert np.isnan(err[k]).all()
            continue
        np.testing.assert_allclose(err[k], want, rtol=0, atol=1e-12)


def test_poses_at_a_singularity_leave_the_error_undefined() -> None:
    err = formation_errors(VS.definition, np.zeros((4, 3)), VS.shape.base, range(4))
    assert np.isnan(err).all()


def test_supervisor_formation_error_is_the_reports(tmp_path: Path) -> None:
    from agents.supervisor import Supervisor
    from transport.config import SessionSettings
    from transport.messages import State

    sup = Supervisor(CHAIN, SessionSettings(), tmp_path, progress=None)
    assert sup.formation_error() is None  # nobody heard from
    P = np.array([[0.0, 0.0, 0.0], [0.5, -2.0, 0.0], [0.0, -5.0, 0.0]])
    for j in (0, 2):  # robot 2 (index 1) lost: 3 follows 1 at 4 m
        sup.watch.take_state(State(id=CHAIN.ids[j], seq=0, t=0.0, pose=tuple(P[j]),
                                   vel=(0.0, 0.0, 0.0)), 0.0)
    want = formation_errors(CHAIN.definition, P, CHAIN.shape.base, [0, 2])
    assert np.isnan(want[1]) and want[2] == pytest.approx(1.0)
    assert sup.formation_error() == pytest.approx(float(np.nanmax(want)))
