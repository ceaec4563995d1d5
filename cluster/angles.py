"""Angle helpers: wrapping to (-pi, pi] and 2-D rotations, on scalars or arrays."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["rot2", "wrap", "wrap1"]

_TWO_PI = 2.0 * np.pi


def wrap(angle: ArrayLike) -> NDArray[np.float64]:
    """Wrap angles to the half-open interval (-pi, pi].

    Parameters
    ----------
    angle : array_like
        Angles in radians, any shape.

    Returns
    -------
    ndarray
        Same shape, each value in (-pi, pi].
    """
    a = np.asarray(angle, dtype=np.float64)
    if a.size and -np.pi < a.min() and a.max() <= np.pi:
        return a.copy()  # already wrapped (atan2 results, most errors): two reductions only
    # subtracting the nearest multiple of 2 pi is several times faster than np.mod; it gives
    # [-pi, pi] (ties round to even), and the one value outside (-pi, pi] is moved up
    w = a - _TWO_PI * np.round(a / _TWO_PI)
    return np.asarray(np.where(w <= -np.pi, w + _TWO_PI, w), dtype=np.float64)


def wrap1(angle: float) -> float:
    """:func:`wrap` for one Python float, without numpy's per-call overhead (same result)."""
    w = math.pi - (math.pi - angle) % _TWO_PI
    return math.pi if w <= -math.pi else w


def rot2(theta: float) -> NDArray[np.float64]:
    """Rotation matrix of shape (2, 2) for a counter-clockwise angle ``theta`` (rad)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])
