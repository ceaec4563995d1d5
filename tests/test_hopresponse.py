"""The linearised hop (cluster/hopresponse.py) against the reference simulator: the amplitude
of the spacing error from hop to hop, with and without feed-forward, with an integral gain
(which amplifies), and with a sensing age."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.scenario.catalog import resolve_scenario
from cluster.exceptions import SpecificationError
from cluster.hopresponse import (
    chain_response,
    error_gain,
    hop_response,
    linearised_hop,
    phase_lag,
)
from cluster.sensing import hop_lag
from cluster.simulator import simulate

OMEGA = 2 * math.pi / 20.0  # the paper's sine


def amplitude(t: np.ndarray, y: np.ndarray, omega: float) -> float:
    """Amplitude of ``y`` at ``omega``: least squares on cos, sin and a constant."""
    a = np.column_stack([np.cos(omega * t), np.sin(omega * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return float(math.hypot(coef[0], coef[1]))


def spacing_amplitudes(ref: str, duration: float, settle: float) -> tuple[list[float], float]:
    sc = resolve_scenario(ref)
    res = simulate(sc.definition, sc.trajectory, sc.shape, sc.initial, duration=duration,
                   gains=sc.gains, limits=sc.limits, mode="distributed",
                   knowledge=sc.knowledge, record_every=2)
    late = res.t >= settle
    y = res.poses[late, :, 1]
    t = res.t[late]
    root = amplitude(t, y[:, 0], OMEGA)
    return [amplitude(t, y[:, k - 1] - y[:, k], OMEGA) for k in range(1, sc.n)], root


def test_without_feedforward_the_lag_is_the_first_order_loop_s() -> None:
    g = hop_response(OMEGA, kp=1.0, feedforward=False)
    assert phase_lag(g, OMEGA) == pytest.approx(math.atan(OMEGA) / OMEGA)
    assert abs(g) == pytest.approx(1 / math.sqrt(1 + OMEGA**2))
    delayed = hop_response(OMEGA, kp=1.0, feedforward=False, age=0.3)
    assert phase_lag(delayed, OMEGA) == pytest.approx(math.atan(OMEGA) / OMEGA + 0.3)
    assert abs(hop_response(OMEGA, kp=1.0, feedforward=True)) == pytest.approx(1.0)


def test_an_integral_gain_amplifies_above_half_omega_squared() -> None:
    assert abs(hop_response(OMEGA, kp=1.0, ki=0.4 * OMEGA**2, feedforward=False)) < 1
    assert abs(hop_response(OMEGA, kp=1.0, ki=0.6 * OMEGA**2, feedforward=False)) > 1


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(SpecificationError, match="omega"):
        hop_response(0.0, kp=1.0)
    with pytest.raises(SpecificationError, match="kp"):
        hop_response(OMEGA, kp=-1.0)
    with pytest.raises(SpecificationError, match="pole"):
        hop_response(OMEGA, kp=0.0, ki=OMEGA**2, feedforward=False)
    with pytest.raises(SpecificationError, match="depth"):
        error_gain(1.0 + 0j, 0)


AMPLIFIES = "follower.feedforward=none&gains.ki=0.2&gains.i_limit=100&trajectory.amplitude=0.3"


@pytest.mark.parametrize("sets", [
    "follower.feedforward=none",  # trails across its bearing: the axes couple
    AMPLIFIES,  # the error grows along the chain (small, to stay linear)
    "sensing.delay=0.3",
    "follower.feedforward=none&trajectory.speed=0.0",
])
def test_the_law_linearised_about_its_steady_state_predicts_every_hop(sets: str) -> None:
    sc = resolve_scenario(f"chain:6?{sets}")
    amps, root = spacing_amplitudes(f"chain:6?{sets}", 100.0, 55.0)
    age = hop_lag(sc.knowledge, 1.0, OMEGA, 1 / sc.rate, aligned=True)
    age = 0.0 if age is None else age
    if sc.knowledge.feedforward == "none":
        age -= math.atan(OMEGA) / OMEGA
    g = linearised_hop(OMEGA, sc.gains, d=1.5, psi=math.pi / 2, tau=sc.limits.tau,
                       feedforward=sc.knowledge.feedforward, age=age,
                       speed=(float(sc.raw["trajectory"].get("speed", 0.3)), 0.0),
                       period=1 / sc.rate)
    _, errors = chain_response(g, (0j, root + 0j), sc.n - 1)
    for k, amp in enumerate(amps, start=1):
        assert amp == pytest.approx(abs(errors[k - 1][1]), rel=0.005), k
    grows = amps[-1] > amps[0]
    assert grows == (sc.gains.ki > 0 or sc.knowledge.feedforward != "none")
    if "speed=0.0" in sets:  # isotropic: the scalar hop on both axes (in continuous time)
        cont = linearised_hop(OMEGA, sc.gains, d=1.5, psi=math.pi / 2, tau=sc.limits.tau,
                              feedforward="none", speed=(0.0, 0.0))
        scalar = hop_response(OMEGA, kp=1.0, tau=sc.limits.tau, feedforward=False)
        assert cont[1, 1] == pytest.approx(scalar, abs=1e-6)
        assert abs(cont[0, 1]) < 1e-6
        assert abs(g[1, 1]) == pytest.approx(abs(scalar), rel=0.005)


def test_the_plant_over_one_period_is_its_exponential() -> None:
    from cluster.hopresponse import _expm

    tau, h = 0.05, 0.05
    m = np.array([[0.0, 1.0, 0.0], [0.0, -1 / tau, 1 / tau], [0.0, 0.0, 0.0]]) * h
    e = _expm(m)  # velocity after a held unit command: 1 - exp(-h / tau)
    assert e[1, 2] == pytest.approx(1 - math.exp(-h / tau), rel=1e-12)
    assert e[0, 2] == pytest.approx(h - tau * (1 - math.exp(-h / tau)), rel=1e-12)
    assert _expm(np.diag([0.3, -2.0])) == pytest.approx(np.diag(np.exp([0.3, -2.0])))
