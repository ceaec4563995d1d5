"""The measures of ``bench/propagation.py`` on one finished chain run, and their predictions.

:func:`measure` reads a run folder (the recording, clock-corrected onto the supervisor's
grid as the report does) and gives, for every depth, the lag behind the root with its 95%
interval (:func:`agents.runs.lag.motion_lag`) and the amplitude of the spacing error at the
trajectory's frequency; :func:`predict` gives the same from the linearised follower law
(:mod:`cluster.hopresponse`) and :func:`cluster.sensing.hop_lag`; :func:`fit_slope` and
:func:`fit_ratio` fit the per-hop lag and the per-hop amplitude ratio with their intervals.

Each robot is measured on its own settled window: from ``20 s`` plus the lag predicted at
its depth plus three standard deviations of the chain's start-up transient (the cascade of
``k`` first-order loops spreads the start by ``sqrt(k) / kp``) to the end of the run, so a
deep robot's window holds motion that is settled along the whole chain above it. Its lag
behind the root is measured against the root's signal shifted by the predicted lag (in
whole samples), so that the estimator only looks for the small remainder and the window
need not be three times the lag (:class:`agents.runs.lag.LagEstimate` ``short``).
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.runs.lag import motion_lag
from agents.runs.metrics import GRID_HZ, clock_offsets, clock_shift, resample, time_grid
from agents.runs.runrecord import load_run
from agents.scenario.spec import Scenario
from cluster.hopresponse import chain_response, linearised_hop
from cluster.leadfollower import LeadFollower
from cluster.sensing import hop_lag
from cluster.simulator import simulate
from cluster.trajectory import SineTrajectory

__all__ = ["Measured", "Predicted", "fit_ratio", "fit_slope", "measure", "predict",
           "simulated_amplitudes"]

FloatArray = NDArray[np.float64]
#: Seconds of settled motion every robot's window must keep (two of the sine's periods).
MIN_WINDOW_S = 40.0
#: Where the settled part starts at the root (s), as in the report.
SETTLE_S = 20.0


@dataclass
class Predicted:
    """The predictions for one chain: per depth 0..N."""

    omega: float
    hop_lag_s: float | None  # cluster.sensing.hop_lag: the documented per-hop lag
    model_hop_lag_s: float  # the linearised law's phase lag per hop (with the age given)
    age_s: float  # the sensing age put in the model
    lag_s: list[float]  # the model's lag behind the root per depth
    error_amp: list[float]  # the model's spacing-error amplitude per depth (0 at the root)
    ratio: float  # the model's per-hop amplitude ratio (geometric mean over the chain)
    settle_s: list[float]  # where each depth's window starts


@dataclass
class Measured:
    """One run's measures per depth (index = depth; None where not measured)."""

    lag_s: list[float | None] = field(default_factory=list)
    lag_ci: list[tuple[float, float] | None] = field(default_factory=list)
    error_amp: list[float | None] = field(default_factory=list)
    window_s: list[float] = field(default_factory=list)
    age_s: float = math.nan
    root_amp: float = math.nan
    notes: list[str] = field(default_factory=list)


def _sine(sc: Scenario) -> SineTrajectory:
    if not isinstance(sc.trajectory, SineTrajectory):
        raise ValueError(f"{sc.source}: the propagation bench runs the sine trajectory")
    return sc.trajectory


def predict(sc: Scenario, age: float, duration: float) -> Predicted:
    """The linearised law's lags and error amplitudes along ``sc``'s chain, with the sensing
    age ``age`` (s) and the root moving as the trajectory does."""
    traj = _sine(sc)
    d = sc.definition
    if not isinstance(d, LeadFollower):
        raise ValueError(f"{sc.source}: not a lead-follower chain")
    omega = 2 * math.pi / traj.period
    depth = int(max(d.depths))
    shape = sc.shape.at(0.0)[0]
    g = linearised_hop(omega, sc.gains, d=float(shape[f"d{sc.ids[1]}"]),
                       psi=float(shape[f"psi{sc.ids[1]}"]), tau=sc.limits.tau,
                       feedforward=sc.knowledge.feedforward, age=age,
                       speed=(traj.speed, 0.0), period=1.0 / sc.rate)
    xs, errs = chain_response(g, (0j, complex(traj.amplitude)), depth)
    phases = np.unwrap([cmath.phase(x[1]) for x in xs])
    lags = [float(-(p - phases[0]) / omega) for p in phases]
    amps = [0.0] + [float(abs(e[1])) for e in errs]
    ratio = (amps[-1] / amps[1]) ** (1 / (depth - 1)) if depth > 1 else math.nan
    # the start-up transient: the slowest pole of the loop, spread over sqrt(k) hops
    kp, ki = sc.gains.kp, sc.gains.ki
    slow = (kp - math.sqrt(max(kp * kp - 4 * ki, 0.0))) / 2 if ki > 0 else kp
    t_c = 1.0 / slow if sc.knowledge.feedforward == "none" else 1.0
    settle = [SETTLE_S + max(lags[k], 0.0) + 3 * math.sqrt(k) * t_c for k in range(depth + 1)]
    return Predicted(omega=omega, hop_lag_s=hop_lag(sc.knowledge, kp, omega, 1.0 / sc.rate),
                     model_hop_lag_s=lags[1], age_s=age, lag_s=lags, error_amp=amps,
                     ratio=ratio, settle_s=settle)


def _sine_fit(t: FloatArray, y: FloatArray, omega: float) -> complex:
    """The phasor of ``y`` at ``omega`` (least squares on cos, sin and a constant)."""
    a = np.column_stack([np.cos(omega * t), np.sin(omega * t), np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return complex(coef[0], -coef[1])


def _grid(run_dir: Path, sc: Scenario) -> tuple[FloatArray, FloatArray, NDArray[np.bool_],
                                                 dict[str, Any]]:
    """The run's time grid (s from the trajectory start), the robots' y on it and where each
    was present, and the record's stats."""
    data = load_run(run_dir, sc)
    clocks = clock_offsets(data.events)
    t0 = data.t0 if data.t0 is not None else 0.0
    end = max((rows[-1]["t"] - clock_shift(clocks, rid) for rid, rows in data.states.items()
               if rows), default=t0)
    grid = time_grid(t0, end, GRID_HZ)
    y = np.zeros((grid.size, sc.n))
    present = np.zeros((grid.size, sc.n), dtype=bool)
    for j, rid in enumerate(sc.ids):
        rows = data.states.get(rid, [])
        shift = clock_shift(clocks, rid)
        poses, ok = resample([r["t"] - shift for r in rows],
                             np.array([r["pose"] for r in rows]).reshape(-1, 3), grid)
        y[:, j], present[:, j] = poses[:, 1], ok
    return grid - t0, y, present, {"complete": data.complete}


def measure(run_dir: Path, sc: Scenario, pred: Predicted, report: dict[str, Any]) -> Measured:
    """Lag behind the root and spacing-error amplitude per depth, on each depth's window."""
    d = sc.definition
    assert isinstance(d, LeadFollower)
    rel, y, present, info = _grid(run_dir, sc)
    out = Measured()
    if not info["complete"]:
        out.notes.append("the recording is incomplete")
    order = sorted(range(sc.n), key=lambda j: int(d.depths[j]))
    root = order[0]
    hops = [float(r["hop_latency_ms"]["p50"]) / 1000.0 for r in report.get("robots", [])
            if r.get("depth", 0) > 0 and r.get("hop_latency_ms", {}).get("p50") is not None]
    out.age_s = float(np.median(hops)) if hops else math.nan
    end = float(rel[-1]) if rel.size else 0.0
    for k, j in enumerate(order):
        start = pred.settle_s[k]
        out.window_s.append(end - start)
        if k == 0:
            late = present[:, j] & (rel >= SETTLE_S)
            out.root_amp = abs(_sine_fit(rel[late], y[late, j], pred.omega))
            out.lag_s.append(0.0)
            out.lag_ci.append((0.0, 0.0))
            out.error_amp.append(0.0)
            continue
        if end - start < MIN_WINDOW_S:
            out.notes.append(f"depth {k}: window {end - start:.0f} s < {MIN_WINDOW_S:.0f} s, "
                             "not measured")
            out.lag_s.append(None)
            out.lag_ci.append(None)
            out.error_amp.append(None)
            continue
        shift = round(pred.lag_s[k] * GRID_HZ)
        idx = np.nonzero((rel >= start) & present[:, j])[0]
        idx = idx[idx - shift >= 0]
        idx = idx[present[idx - shift, root]]
        est = motion_lag(y[idx - shift, root], y[idx, j], GRID_HZ, max_lag=5.0)
        if est is None or est.at_edge:
            out.notes.append(f"depth {k}: no lag estimate")
            out.lag_s.append(None)
            out.lag_ci.append(None)
        else:
            out.lag_s.append(shift / GRID_HZ + est.lag_s)
            out.lag_ci.append((shift / GRID_HZ + est.ci_low_s, shift / GRID_HZ + est.ci_high_s))
        li = order[k - 1]
        both = (rel >= start) & present[:, j] & present[:, li]
        out.error_amp.append(abs(_sine_fit(rel[both], y[both, li] - y[both, j], pred.omega)))
    return out


def simulated_amplitudes(sc: Scenario, settle: list[float], duration: float,
                         omega: float) -> list[float | None]:
    """The spacing-error amplitude (m) per depth of the same chain in the reference simulator
    (the nonlinear law, no transport, the scenario's sensing), each depth on the window the
    run's measure uses (from ``settle[k]`` to ``duration``); None where that is shorter than
    :data:`MIN_WINDOW_S`."""
    d = sc.definition
    if not isinstance(d, LeadFollower):
        raise ValueError(f"{sc.source}: not a lead-follower chain")
    res = simulate(d, sc.trajectory, sc.shape, sc.initial, duration=duration, model=sc.model,
                   gains=sc.gains, limits=sc.limits, lookahead=sc.lookahead, mode="auto",
                   control_period=1.0 / sc.rate, knowledge=sc.knowledge)
    order = sorted(range(sc.n), key=lambda j: int(d.depths[j]))
    t, y = res.t, res.poses[:, :, 1]
    out: list[float | None] = [0.0]
    for k in range(1, len(order)):
        ok = t >= settle[k]
        if duration - settle[k] < MIN_WINDOW_S:
            out.append(None)
            continue
        out.append(abs(_sine_fit(t[ok], y[ok, order[k - 1]] - y[ok, order[k]], omega)))
    return out


def fit_slope(depths: list[int], lags: list[float], ci: list[tuple[float, float]],
              ) -> tuple[float, float, float]:
    """Weighted least-squares slope (s per hop) of lag against depth with an intercept, and
    its 95% interval: weights from each lag's interval, the covariance scaled by the reduced
    chi-square when that exceeds 1 (the lags of one chain are correlated along it, so the
    interval treats them as more independent than they are)."""
    x = np.asarray(depths, dtype=np.float64)
    yv = np.asarray(lags, dtype=np.float64)
    sd = np.array([max((hi - lo) / 3.92, 1e-4) for lo, hi in ci])
    w = 1.0 / sd**2
    a = np.column_stack([x, np.ones_like(x)])
    aw = a * np.sqrt(w)[:, None]
    coef, *_ = np.linalg.lstsq(aw, yv * np.sqrt(w), rcond=None)
    cov = np.linalg.inv(aw.T @ aw)
    resid = (yv - a @ coef) * np.sqrt(w)
    dof = max(x.size - 2, 1)
    cov *= max(1.0, float(resid @ resid) / dof)
    half = 1.96 * math.sqrt(cov[0, 0])
    return float(coef[0]), float(coef[0] - half), float(coef[0] + half)


def fit_ratio(depths: list[int], amps: list[float]) -> tuple[float, float, float]:
    """Per-hop amplitude ratio: ``exp`` of the least-squares slope of ``log`` amplitude
    against depth, and its 95% interval (from the residuals)."""
    x = np.asarray(depths, dtype=np.float64)
    yv = np.log(np.asarray(amps, dtype=np.float64))
    a = np.column_stack([x, np.ones_like(x)])
    coef, *_ = np.linalg.lstsq(a, yv, rcond=None)
    resid = yv - a @ coef
    dof = max(x.size - 2, 1)
    cov = np.linalg.inv(a.T @ a) * float(resid @ resid) / dof
    half = 1.96 * math.sqrt(cov[0, 0])
    return (float(math.exp(coef[0])), float(math.exp(coef[0] - half)),
            float(math.exp(coef[0] + half)))
