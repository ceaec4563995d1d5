"""bench/paper_measure.py's comparison of two lag estimates (issue 25: a short and a long run
of paper_chain_faithful agree within 3 %, with overlapping intervals), and the number format
of the generated pages (bench/_common.py ``fmt``)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from bench._common import fmt
from bench.paper_measure import agree


def est(lag: float | None, lo: float, hi: float) -> dict[str, object]:
    return {"lag": lag, "ci": [lo, hi]}


def test_agree_within_and_overlapping() -> None:
    diff, close, overlap = agree(est(1.33, 1.32, 1.34), est(1.32, 1.31, 1.325))
    assert math.isclose(diff, 0.01 / 1.32)
    assert close and overlap


def test_agree_flags_a_large_difference_and_disjoint_intervals() -> None:
    diff, close, overlap = agree(est(1.40, 1.39, 1.41), est(1.32, 1.31, 1.33))
    assert diff > 0.03 and not close and not overlap


def test_agree_close_but_disjoint() -> None:
    _, close, overlap = agree(est(1.330, 1.329, 1.331), est(1.320, 1.319, 1.321))
    assert close and not overlap


def test_agree_without_a_lag() -> None:
    diff, close, overlap = agree(est(None, 0, 0), est(1.3, 1.2, 1.4))
    assert math.isnan(diff) and not close and not overlap


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-1e6, 1e6), digits=st.integers(0, 6))
def test_fmt_never_prints_a_negative_zero(x: float, digits: int) -> None:
    """A table cell reads as the number rounded: a negative that rounds to zero is ``0.00``,
    anything else keeps its sign."""
    text = fmt(x, digits)
    assert float(text) == pytest.approx(round(x, digits), abs=10.0 ** -digits)
    assert not (text.startswith("-") and float(text) == 0.0), text
    assume(round(x, digits) != 0)
    assert text.startswith("-") == (x < 0)
