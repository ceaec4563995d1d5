"""Shared numerical checks for cluster definitions: central differences with wrapped angles."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from cluster.angles import wrap

__all__ = ["central_difference", "wrapped_diff"]


def wrapped_diff(a: NDArray[np.float64], b: NDArray[np.float64], angular: NDArray[np.bool_]
                 ) -> NDArray[np.float64]:
    """``a - b`` with the angular components wrapped."""
    d = np.asarray(a - b, dtype=np.float64)
    d[angular] = wrap(d[angular])
    return d


def central_difference(
    f: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    x: NDArray[np.float64],
    out_angular: NDArray[np.bool_],
    h: float = 1e-6,
) -> NDArray[np.float64]:
    """Numerical Jacobian of ``f`` at ``x`` by central differences, angles wrapped."""
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = h
        cols.append(wrapped_diff(f(x + e), f(x - e), out_angular) / (2 * h))
    return np.array(cols).T
