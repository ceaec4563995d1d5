"""The motion-lag estimator of the run report: the delay of one path behind another, with its
confidence interval and a flag when the window is too short for the lag.

:func:`motion_lag` fits ``follow(t) ~ g lead(t - tau) + c`` by least squares over the overlap
of the two signals, the gain ``g`` and offset ``c`` with the shift ``tau``. For a fixed shift
the fit's residual is ``(1 - r^2)`` times the follower's variance over the overlap, ``r`` the
Pearson correlation of the shifted lead and the follower there, so the best shift maximises
that real normalised cross-correlation (with ``g > 0``: a follower is not the mirror image of
its leader). A follower that attenuates (``g < 1``, as a first-order loop does) is fitted
exactly, where the squared difference of the signals without a gain is not, and is biased
on short windows.

The interval comes from a moving-block bootstrap of the fit's residuals through the
linearised fit (Gauss-Newton about the estimate): each replicate puts resampled blocks of
the residuals back on the fitted signal and reads the shift the linearised least squares
gives for them. Blocks keep the residuals' correlation in time (a formation's slow error),
the linearisation keeps it cheap (one dot product per replicate), and the generator is
seeded, so a report reads the same every time it is built. The bootstrap takes the residuals
as stationary; a start-up transient still decaying in the window is not, so the interval is
widened by how far the shift moves between fits on the window's first and last two thirds
(:func:`_drift`, :data:`DRIFT_WIDEN`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "BLOCK_S",
    "BOOTSTRAP_N",
    "CI_LEVEL",
    "DRIFT_PART",
    "DRIFT_WIDEN",
    "LAG_RANGE_FRACTION",
    "MIN_OVERLAP_S",
    "MIN_SIGNAL_S",
    "REPEAT_R",
    "RIVAL_R",
    "SLOPE_S",
    "LagEstimate",
    "motion_lag",
]

FloatArray = NDArray[np.float64]

#: The lag search covers +- this fraction of the signals' duration.
LAG_RANGE_FRACTION = 1.0 / 3.0
#: Fewest seconds of overlap a shift must leave for its fit to count.
MIN_OVERLAP_S = 3.0
#: Fewest seconds of signal the lag estimator works on.
MIN_SIGNAL_S = 5.0
#: A lead signal repeats itself (it is periodic) at a shift where its correlation with
#: itself comes back to this, after falling below 0.
REPEAT_R = 0.9
#: Shifts a whole period of the lead apart whose correlations are within this of each other
#: fit alike: the smallest is taken (the lag of a periodic motion is known modulo its
#: period only).
RIVAL_R = 0.05
#: Bootstrap replicates of the interval.
BOOTSTRAP_N = 400
#: Shortest block (s) of the moving-block bootstrap (longer on long windows: ``N^(1/3)``
#: samples when that is more).
BLOCK_S = 1.0
#: Half-span (s) of the central differences that give the lead's slope.
SLOPE_S = 0.25
#: Most Gauss-Newton steps of the refinement.
_GN_STEPS = 4
#: The fraction of the window each of the two part fits of the drift term uses.
DRIFT_PART = 2.0 / 3.0
#: The drift widens the interval by this many times itself, in quadrature. The parts are
#: biased by a transient too, less than the whole window, so the drift is only part of the
#: whole window's bias: 0.6-0.7 of it for first-order chains started off their path
#: (tests/test_lag.py). On stationary signals the interval then covers the true lag in 98%
#: of the seeded noisy cases, against 94% from the bootstrap alone.
DRIFT_WIDEN = 2.0
#: Confidence level of the interval.
CI_LEVEL = 0.95
#: Floor (s) of the interval's half-width, added in quadrature: the estimator's resolution
#: (on noiseless sines it is exact to well under 0.1 ms, tests/test_lag.py).
_RESOLUTION_S = 0.001


@dataclass(frozen=True)
class LagEstimate:
    """A motion lag, its confidence interval and the window it was measured on.

    Attributes
    ----------
    lag_s : float
        Delay (s) of the follower's signal behind the leader's (negative: ahead).
    range_s : float
        The search covered shifts in ``[-range_s, range_s]`` (s): ``max_lag``, or
        :data:`LAG_RANGE_FRACTION` of the window. When the lead repeats itself
        (:data:`REPEAT_R`) and shifts a period apart in the range fit alike
        (:data:`RIVAL_R`), the smallest is the lag.
    at_edge : bool
        The best shift lies beyond the range (of the whole-sample shifts searched, one
        further out either way, the outermost; or the refined shift), or a shift one sample
        further out leaves less than :data:`MIN_OVERLAP_S` of overlap: the true lag may be
        outside the range, and ``lag_s``, clipped to it, is then a bound, not an estimate.
    ci_low_s, ci_high_s : float
        The :data:`CI_LEVEL` confidence interval of the lag (s).
    window_s : float
        Duration (s) of the signals compared, ``(T - 1) / hz``.
    gain : float
        The fitted amplitude ratio ``g`` of follower to leader.
    short : str or None
        Why the window is too short for this lag, None when it is not: the lag must lie
        within :data:`LAG_RANGE_FRACTION` of the window (``window_s >= 3 |lag_s|``, so at
        least two thirds of the signals overlap at the lag), inside the range searched
        (not ``at_edge``).
    drift_s : float
        How far (s) the shift moves when fitted on the window's first or last
        :data:`DRIFT_PART` only (the larger move); :data:`DRIFT_WIDEN` times it widens the
        interval in quadrature.
    """

    lag_s: float
    range_s: float
    at_edge: bool
    ci_low_s: float = math.nan
    ci_high_s: float = math.nan
    window_s: float = math.nan
    gain: float = math.nan
    short: str | None = None
    drift_s: float = 0.0


def _coarse(a: FloatArray, b: FloatArray, m: int, min_overlap: int) -> FloatArray:
    """Minus the correlation of ``b`` and ``a`` delayed by each whole-sample shift ``-m..m``
    over their overlap, shape (2m+1,); inf where the overlap is shorter than ``min_overlap``
    samples or a signal is constant there. The overlaps' sums come from prefix sums and
    their cross products from one correlation (no interpolation)."""
    n = a.size
    a = a - a.mean()
    b = b - b.mean()
    s = np.arange(-m, m + 1)
    cnt = (n - np.abs(s)).astype(np.float64)
    pa, pb = np.concatenate([[0.0], np.cumsum(a)]), np.concatenate([[0.0], np.cumsum(b)])
    qa = np.concatenate([[0.0], np.cumsum(a * a)])
    qb = np.concatenate([[0.0], np.cumsum(b * b)])
    pos = s >= 0
    a_hi = np.where(pos, n - s, n)  # a's part: a[a_lo:a_hi], b's: b[b_lo:b_hi]
    a_lo = np.where(pos, 0, -s)
    b_lo = np.where(pos, s, 0)
    b_hi = np.where(pos, n, n + s)
    sa, sb = pa[a_hi] - pa[a_lo], pb[b_hi] - pb[b_lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        va = (qa[a_hi] - qa[a_lo]) - sa * sa / cnt
        vb = (qb[b_hi] - qb[b_lo]) - sb * sb / cnt
        sab = np.correlate(b, a, mode="full")[s + n - 1] - sa * sb / cnt
        den = np.sqrt(np.clip(va, 0.0, None) * np.clip(vb, 0.0, None))
        out = np.where((den > 0) & (cnt >= min_overlap), -sab / den, np.inf)
    return np.asarray(out, dtype=np.float64)


def _repeat(a: FloatArray, m: int, min_overlap: int) -> int | None:
    """The first shift (samples, ``<= m``) at which ``a`` repeats itself: a local maximum of
    its correlation with itself of at least :data:`REPEAT_R`, after the correlation first
    falls below 0; None when it does not repeat within ``m``."""
    r = -_coarse(a, a, m, min_overlap)[m:]  # shifts 0..m
    r[~np.isfinite(r)] = -np.inf
    below = np.flatnonzero(r < 0)
    if below.size == 0:
        return None
    for s in range(int(below[0]) + 1, r.size - 1):
        if r[s] >= REPEAT_R and r[s] >= r[s - 1] and r[s] >= r[s + 1]:
            return s
    return None


def _smallest_of_a_period(a: FloatArray, cost: FloatArray, k: int, min_overlap: int) -> int:
    """Of the best shift ``k`` (an index of ``cost``, whose middle is shift 0) and the shifts
    whole periods of the lead ``a`` away from it that fit about as well (a correlation within
    :data:`RIVAL_R` of the best), the smallest: the lag of a periodic motion is known modulo
    its period only."""
    mid = cost.size // 2
    period = _repeat(a, min(cost.size - 1, a.size - min_overlap), min_overlap)
    if period is None:
        return k
    best = k
    for j in range(k % period, cost.size, period):
        lo, hi = max(j - 2, 0), min(j + 3, cost.size)
        i = lo + int(np.argmin(cost[lo:hi]))  # the period is known to a sample
        if cost[i] <= cost[k] + RIVAL_R and abs(i - mid) < abs(best - mid):
            best = i
    return best


def _slope(a: FloatArray, hz: float) -> FloatArray:
    """d a / d t (per s) by central differences over +- :data:`SLOPE_S` (fewer samples at the
    ends), shape as ``a``: an antisymmetric kernel, so the slope's noise is uncorrelated with
    the sample's own."""
    n = a.size
    q = max(1, round(SLOPE_S * hz))
    k = np.arange(n)
    hi, lo = np.minimum(k + q, n - 1), np.maximum(k - q, 0)
    return np.asarray((a[hi] - a[lo]) * hz / np.maximum(hi - lo, 1), dtype=np.float64)


def _design(lead: FloatArray, slope: FloatArray, t: FloatArray, tau: float,
            part: slice = slice(None)) -> tuple[NDArray[np.bool_], FloatArray, FloatArray]:
    """The overlap at ``tau`` (of the follower's samples in ``part`` only), and the lead and
    its slope delayed by ``tau`` there."""
    ts = t - tau
    ok = (ts >= 0) & (ts <= t[-1])
    keep = np.zeros_like(ok)
    keep[part] = True
    ok &= keep
    return ok, np.interp(ts[ok], t, lead), np.interp(ts[ok], t, slope)


def _refine(lead: FloatArray, follow: FloatArray, t: FloatArray, tau: float,
            hz: float, part: slice = slice(None)) -> float:
    """Gauss-Newton steps of the fit ``follow ~ g lead(t - tau) + c`` from ``tau`` (s), each
    on one overlap and bounded to a sample: the least-squares shift itself, where the
    parabola through whole-sample correlations is not (the overlap changes between them).
    With ``part``, the fit uses the follower's samples in that slice only (the lead whole)."""
    slope = _slope(lead, hz)
    for _ in range(_GN_STEPS * (1 if part == slice(None) else 4)):
        ok, a, z = _design(lead, slope, t, tau, part)
        X = np.column_stack([a, z, np.ones_like(a)])
        coef, *_ = np.linalg.lstsq(X, follow[ok], rcond=None)
        g, h = float(coef[0]), float(coef[1])
        if not g > 0:
            break
        d = float(np.clip(-h / g, -1.0 / hz, 1.0 / hz))  # b ~ g a(t - tau - d) ~ g a - g d a'
        tau += d
        if abs(d) < 1e-7:
            break
    return tau


def _parts(n: int) -> tuple[slice, slice]:
    """The first and the last :data:`DRIFT_PART` of ``n`` samples."""
    m = math.ceil(DRIFT_PART * n)
    return slice(0, m), slice(n - m, n)


def _interval(lead: FloatArray, follow: FloatArray, t: FloatArray, tau: float, hz: float,
              seed: int) -> tuple[float, float]:
    """Half-width (s) of the interval about ``tau`` from the residuals' noise, and the fitted
    gain."""
    ok, a, z = _design(lead, _slope(lead, hz), t, tau)
    b = follow[ok]
    X = np.column_stack([a, np.ones_like(a)])
    coef, *_ = np.linalg.lstsq(X, b, rcond=None)
    g, c = float(coef[0]), float(coef[1])
    e = b - (g * a + c)
    n = e.size
    # linearised model: b = g a(t - tau) + c, d b / d tau = -g a'(t - tau)
    J = np.column_stack([a, np.ones_like(a), -g * z])
    try:
        w = np.linalg.solve(J.T @ J, J.T)[2]  # the tau row of (J'J)^-1 J'
    except np.linalg.LinAlgError:
        return math.inf, g
    L = min(n, max(1, round(BLOCK_S * hz), math.ceil(n ** (1.0 / 3.0))))
    rng = np.random.default_rng(seed)
    nb = math.ceil(n / L)
    starts = rng.integers(0, n - L + 1, size=(BOOTSTRAP_N, nb))
    idx = (starts[:, :, None] + np.arange(L)).reshape(BOOTSTRAP_N, -1)[:, :n]
    dtau = e[idx] @ w * math.sqrt(n / max(n - 3, 1))  # residual degrees of freedom
    half = NormalDist().inv_cdf(0.5 + CI_LEVEL / 2) * float(np.std(dtau))
    return math.hypot(half, _RESOLUTION_S), g


def _drift(lead: FloatArray, follow: FloatArray, t: FloatArray, tau: float,
           hz: float) -> float:
    """How far (s) the shift moves when the fit uses only the first, or only the last,
    :data:`DRIFT_PART` of the follower's samples: the larger of the two moves.

    A shift and a gain describe a follower in steady state. While a start-up transient is
    still decaying in the window (a short run, a robot deep in a chain), the best shift
    depends on where the window lies, by more than the residuals' noise says; the bootstrap
    (which takes the residuals as stationary) cannot see that, and this can."""
    return float(max(abs(_refine(lead, follow, t, tau, hz, part) - tau)
                     for part in _parts(follow.size)))


def motion_lag(lead: ArrayLike, follow: ArrayLike, hz: float = 20.0,
               max_lag: float | None = None, seed: int = 0) -> LagEstimate | None:
    """Delay of ``follow`` behind ``lead``, two signals sampled together at ``hz``, with its
    confidence interval.

    The shift ``tau`` of the least-squares fit ``follow(t) ~ g lead(t - tau) + c`` over the
    signals' overlap, which maximises their correlation there (the module docstring): the
    best whole-sample shift across the range, a parabola through it and its two neighbours,
    then Gauss-Newton steps of the fit on one overlap (linear interpolation of the lead, its
    slope by central differences over :data:`SLOPE_S`). The interval is the normal one of the
    moving-block bootstrap's standard error (:data:`BOOTSTRAP_N` replicates, blocks of at
    least :data:`BLOCK_S`), widened in quadrature by :data:`DRIFT_WIDEN` times the drift of
    the shift between the window's first and last :data:`DRIFT_PART` (a transient still
    decaying in it) and by 1 ms (the estimator's resolution).

    Parameters
    ----------
    lead, follow : array_like, shape (T,)
        The two signals (for example y in m), same length, at the same times.
    hz : float
        Sampling rate (Hz).
    max_lag : float, optional
        Largest shift (s) searched either way. Default :data:`LAG_RANGE_FRACTION` of the
        signals' duration ``(T - 1) / hz``, so every shift leaves two thirds of them to
        compare.
    seed : int
        Seed of the bootstrap's generator.

    Returns
    -------
    LagEstimate or None
        None when the signals are shorter than :data:`MIN_SIGNAL_S`, differ in length, or
        one of them is (nearly) constant. See :class:`LagEstimate` for when the window is
        too short for the lag found.
    """
    a = np.asarray(lead, dtype=np.float64).reshape(-1)
    b = np.asarray(follow, dtype=np.float64).reshape(-1)
    if a.size < hz * MIN_SIGNAL_S or b.size != a.size:
        return None
    if np.std(a) < 1e-6 or np.std(b) < 1e-6:
        return None
    t = np.arange(a.size) / hz
    window = float(t[-1])
    rng = LAG_RANGE_FRACTION * window if max_lag is None else float(max_lag)
    min_overlap = math.ceil(hz * MIN_OVERLAP_S)
    m = math.floor(rng * hz + 1e-9)
    # whole samples over the range (no interpolation), then a parabola through the best
    # three: interpolating noisy samples would favour half-sample shifts, whose interpolated
    # noise is smaller (the variance of (1 - f) x_k + f x_(k+1) is least at f = 1/2)
    cost = _coarse(a, b, m + 1, min_overlap)  # a sample beyond the range either way
    k = int(np.argmin(cost))
    if not np.isfinite(cost[k]):
        return None
    k = _smallest_of_a_period(a, cost, k, min_overlap)
    best = (k - m - 1) / hz
    # at the edge: beyond the range, or where a shift further out leaves too little overlap
    at_edge = k in (0, cost.size - 1) or not (np.isfinite(cost[k - 1])
                                              and np.isfinite(cost[k + 1]))
    if not at_edge:
        c0, c1, c2 = cost[k - 1], cost[k], cost[k + 1]
        den = c0 - 2 * c1 + c2
        if den > 0:
            best += 0.5 / hz * float(c0 - c2) / float(den)
        best = _refine(a, b, t, best, hz)
        at_edge = abs(best) > rng
    best = float(np.clip(best, -rng, rng))
    noise, gain = _interval(a, b, t, best, hz, seed)
    drift = 0.0 if at_edge else _drift(a, b, t, best, hz)
    half = math.hypot(noise, DRIFT_WIDEN * drift)
    short = None
    if at_edge:
        short = f"the best shift lies at the edge of the range searched (+-{rng:.3g} s)"
    elif window < 3.0 * abs(best):
        short = f"the window ({window:.3g} s) is shorter than 3 x the lag ({abs(best):.3g} s)"
    return LagEstimate(lag_s=best, range_s=rng, at_edge=bool(at_edge),
                       ci_low_s=best - half, ci_high_s=best + half, window_s=window,
                       gain=gain, short=short, drift_s=drift)
