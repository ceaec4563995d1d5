"""The fits of bench/propagation.py: per-hop lag slope and per-hop amplitude ratio, with
intervals that cover the true values on seeded noisy data."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.propmeasure import fit_ratio, fit_slope


@pytest.mark.parametrize("seed", range(5))
def test_slope_and_ratio_fits_recover_the_truth(seed: int) -> None:
    rng = np.random.default_rng(seed)
    depths = list(range(1, 41))
    lags = [0.02 + 0.3 * k + float(rng.normal(0, 0.01)) for k in depths]
    ci = [(lag - 0.0196, lag + 0.0196) for lag in lags]
    slope, lo, hi = fit_slope(depths, lags, ci)
    assert lo < slope < hi
    assert abs(slope - 0.3) < 3 * (hi - lo) / 3.92 + 1e-9
    assert hi - lo < 0.002
    amps = [0.1 * 1.05 ** (k - 1) * math.exp(float(rng.normal(0, 0.01))) for k in depths]
    ratio, rlo, rhi = fit_ratio(depths, amps)
    assert rlo < ratio < rhi
    assert ratio == pytest.approx(1.05, abs=3 * (rhi - rlo) / 3.92)
    assert rlo > 1  # an amplifying chain is told from a neutral one


def test_a_poor_fit_widens_the_slope_interval() -> None:
    depths = list(range(1, 11))
    lags = [0.3 * k + (0.05 if k % 2 else -0.05) for k in depths]
    tight = [(lag - 0.002, lag + 0.002) for lag in lags]
    _, lo, hi = fit_slope(depths, lags, tight)
    assert hi - lo > 0.005  # scaled by the reduced chi-square, not the stated intervals
