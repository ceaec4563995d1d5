"""The numbers of a run report, as pure functions on arrays and run records (no file I/O).

Clock offsets (NTP-style, from the ``pong`` events that answer the supervisor's probes),
percentiles, paths resampled on a uniform grid, formation errors (the one function the
supervisor's live formation error and the report share) and the settled part of a run.
The motion-lag estimator is :mod:`agents.runs.lag`.

Clock convention
----------------
A robot's clock *offset* is its clock minus the supervisor's: positive when the robot's
clock is ahead. A robot timestamp ``t`` reads ``t - offset`` on the supervisor's clock, so
a latency measured across the two clocks is corrected by subtracting the offset from the
robot's timestamps.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from typing import Any, TypedDict

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.base import ClusterDefinition
from cluster.exceptions import SingularityError, SpecificationError
from cluster.formation import effective_tree
from cluster.leadfollower import LeadFollower

__all__ = [
    "ABSENT_AFTER",
    "GRID_HZ",
    "ClockOffset",
    "clock_offsets",
    "clock_shift",
    "final_error",
    "formation_error_series",
    "formation_errors",
    "ntp_samples",
    "percentile",
    "published_count",
    "rates_held",
    "resample",
    "settled_start",
    "time_grid",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: A fleet held its rate when its median robot published at least this share of the rate
#: asked; below it, the run "ran slower" and its reference runs at the rate held.
HELD_SHARE = 0.95


def rates_held(states: Mapping[int, Sequence[Mapping[str, Any]]],
               asked: float) -> dict[str, Any]:
    """The rate the fleet really held: each robot's published states (:func:`published_count`)
    over the span of its states' times, the median and the slowest robot (Hz), and whether
    the median fell below :data:`HELD_SHARE` of the rate ``asked`` (it ran slower)."""
    per: list[float] = []
    for rows in states.values():
        if len(rows) < 2:
            continue
        span = float(rows[-1]["t"]) - float(rows[0]["t"])
        if span > 0:
            per.append((published_count(rows) - 1) / span)
    if not per:
        return {"rate_held_hz": None, "rate_min_hz": None, "ran_slower": False}
    med = float(np.median(per))
    return {"rate_held_hz": med, "rate_min_hz": float(min(per)),
            "ran_slower": med < HELD_SHARE * asked}


def published_count(rows: Sequence[Mapping[str, Any]]) -> int:
    """How many states a robot published over a run, from their sequence numbers.

    ``rows``: its states in order, each with an integer ``seq``. Each run of increasing
    sequence numbers (a process restarts from 1) counts ``last - first + 1``, so states the
    supervisor never saw (superseded by a newer one while it was busy) still count, and copies
    or a flood of old states do not.
    """
    total = 0
    first = prev = None
    for row in rows:
        seq = int(row["seq"])
        if prev is None or seq <= prev:
            if first is not None and prev is not None:
                total += prev - first + 1
            first = seq
        prev = seq
    if first is not None and prev is not None:
        total += prev - first + 1
    return total


#: Uniform grid (Hz) on which paths are resampled for errors and lag.
GRID_HZ = 20.0
#: Robots silent for longer than this (s) count as absent at a grid time.
ABSENT_AFTER = 0.5


class ClockOffset(TypedDict):
    """A robot's clock offset from the supervisor's, as written in ``report.json``."""

    offset_ms: float
    """Robot clock minus supervisor clock (ms); positive when the robot's clock is ahead."""
    rtt_ms: float
    """Median round trip (ms) of the probes the estimate used."""
    probes: float
    """Number of probes answered (a count, kept a float as in earlier reports)."""


def ntp_samples(t1: ArrayLike, t2: ArrayLike, t3: ArrayLike,
                t4: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Offset and round trip of clock probes, NTP-style.

    Parameters
    ----------
    t1 : array_like, shape (k,)
        Send times of the pings on the supervisor's clock (s).
    t2 : array_like, shape (k,)
        Receive times of the pings on the robot's clock (s).
    t3 : array_like, shape (k,)
        Send times of the pongs on the robot's clock (s).
    t4 : array_like, shape (k,)
        Receive (record) times of the pongs on the supervisor's clock (s).

    Returns
    -------
    offset : ndarray, shape (k,)
        ``((t2 - t1) + (t3 - t4)) / 2`` (s): robot clock minus supervisor clock, off by
        half the difference of the two one-way delays, so within ``rtt / 2`` of the truth.
    rtt : ndarray, shape (k,)
        ``(t4 - t1) - (t3 - t2)`` (s): the round trip without the robot's answering time.
    """
    a, b, c, d = (np.asarray(x, dtype=np.float64) for x in (t1, t2, t3, t4))
    return ((b - a) + (c - d)) / 2.0, (d - a) - (c - b)


def clock_offsets(events: Iterable[Mapping[str, Any]]) -> dict[int, ClockOffset]:
    """Each robot's clock offset from the supervisor's, from its ``pong`` events.

    Parameters
    ----------
    events : iterable of mapping
        Recorded events: a pong has ``what == "pong"``, ``robot`` (its id), ``recv`` (t4,
        supervisor clock, s) and ``detail`` with ``t1`` (supervisor clock), ``t2`` and
        ``t3`` (robot clock), in seconds. Other events, and pongs missing a time, are
        skipped.

    Returns
    -------
    dict of int to ClockOffset
        Per robot id: the median offset of the quarter of its probes with the shortest
        round trips (the least queued ones), their median round trip and the probe count.
        Each probe's offset is within half its round trip of the true offset, so the
        estimate is within half the longest round trip of the probes used (exact when the
        two one-way delays are equal). Removing it from a robot's timestamps
        (``t - offset``) puts them on the supervisor's clock.
    """
    rows: dict[int, list[tuple[float, float, float, float]]] = {}
    for ev in events:
        if ev.get("what") != "pong" or ev.get("robot") is None:
            continue
        det = ev.get("detail", {})
        try:
            t1, t2, t3 = float(det["t1"]), float(det["t2"]), float(det["t3"])
            t4 = float(ev["recv"])
        except (KeyError, TypeError, ValueError):
            continue
        rows.setdefault(int(ev["robot"]), []).append((t1, t2, t3, t4))
    out: dict[int, ClockOffset] = {}
    for rid, probes in rows.items():
        offset, rtt = ntp_samples(*np.array(probes).T)
        order = np.lexsort((offset, rtt))  # shortest round trips first
        best = order[: max(1, len(probes) // 4)]
        out[rid] = {"offset_ms": float(np.median(offset[best])) * 1000.0,
                    "rtt_ms": float(np.median(rtt[best])) * 1000.0,
                    "probes": float(len(probes))}
    return out


def clock_shift(clocks: Mapping[int, ClockOffset], rid: int) -> float:
    """Seconds to subtract from robot ``rid``'s timestamps to read them on the supervisor's
    clock (0 when its offset is unknown), from :func:`clock_offsets`."""
    off = clocks.get(rid)
    return off["offset_ms"] / 1000.0 if off is not None else 0.0


def percentile(values: Sequence[float], q: float) -> float | None:
    """The ``q``-th percentile (0-100) of ``values`` (linear interpolation), None if empty."""
    return None if not values else float(np.percentile(values, q))


def time_grid(start: float, end: float, hz: float = GRID_HZ) -> FloatArray:
    """Uniform times (s) from ``start`` (included) to ``end`` (excluded) at ``hz``, shape (T,)."""
    return np.arange(start, end, 1.0 / hz)


def resample(t: ArrayLike, poses: ArrayLike, grid: ArrayLike,
             absent_after: float = ABSENT_AFTER) -> tuple[FloatArray, BoolArray]:
    """A robot's poses on a time grid, and where it was present.

    Parameters
    ----------
    t : array_like, shape (k,)
        Times (s) at which the poses are valid, in any order.
    poses : array_like, shape (k, 3)
        ``(x, y, theta)`` in m and rad.
    grid : array_like, shape (T,)
        Times (s) to resample at.
    absent_after : float
        Seconds after its latest pose at which a robot counts as absent.

    Returns
    -------
    poses : ndarray, shape (T, 3)
        x, y interpolated linearly between the poses around each grid time (held after
        the last one); theta held from the latest pose. Zeros where no pose precedes.
    present : ndarray of bool, shape (T,)
        A pose precedes the grid time by at most ``absent_after``.
    """
    g = np.asarray(grid, dtype=np.float64)
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    if tt.size == 0:
        return np.zeros((g.size, 3)), np.zeros(g.size, dtype=bool)
    order = np.argsort(tt, kind="stable")
    tt = tt[order]
    P = np.asarray(poses, dtype=np.float64).reshape(-1, 3)[order]
    idx = np.searchsorted(tt, g, side="right") - 1
    ok = idx >= 0
    idx = np.clip(idx, 0, tt.size - 1)
    present = ok & (g - tt[idx] <= absent_after)
    nxt = np.clip(idx + 1, 0, tt.size - 1)
    span = np.where(tt[nxt] > tt[idx], tt[nxt] - tt[idx], 1.0)
    w = np.clip((g - tt[idx]) / span, 0.0, 1.0)[:, None]
    out = P[idx].copy()
    out[:, :2] = P[idx, :2] * (1 - w) + P[nxt, :2] * w
    return out, present


def formation_errors(definition: ClusterDefinition, poses: ArrayLike,
                     shape: Mapping[str, float], live: Collection[int]) -> FloatArray:
    """Every robot's formation error (m) at one instant; NaN where it is undefined.

    A lead-follower robot's error is its distance from its slot next to its effective
    leader in the tree repaired for the live robots (0 for the effective root). The other
    definitions need every robot: their error is ``definition.formation_error`` when all
    are live, else undefined. A shape the definition refuses, or poses at a singularity of
    its kinematics (all robots in one spot, say), leave every error undefined.

    Parameters
    ----------
    definition : ClusterDefinition
    poses : array_like, shape (n, 3)
        Poses ``(x, y, theta)`` (m, rad) by robot index; rows of absent robots are ignored.
    shape : mapping of str to float
        Desired shape variables (m, rad).
    live : collection of int
        Indices of the robots present.

    Returns
    -------
    ndarray, shape (n,)
        Errors in m, NaN for absent robots and where undefined.
    """
    n = definition.n
    err = np.full(n, np.nan)
    alive = sorted({int(j) for j in live})
    if not alive:
        return err
    P = np.asarray(poses, dtype=np.float64).reshape(n, 3)
    try:
        if isinstance(definition, LeadFollower):
            for j, e in effective_tree(definition, shape, alive).errors(P).items():
                err[j] = e
        elif len(alive) == n:
            err[:] = definition.formation_error(P.reshape(-1), shape)
    except (SpecificationError, SingularityError):
        err[:] = np.nan
    return err


def formation_error_series(definition: ClusterDefinition, poses: ArrayLike, present: ArrayLike,
                           shape_at: Callable[[int], Mapping[str, float]]) -> FloatArray:
    """:func:`formation_errors` at every grid time.

    Parameters
    ----------
    definition : ClusterDefinition
    poses : array_like, shape (T, n, 3)
        Poses (m, rad) on the grid.
    present : array_like of bool, shape (T, n)
        Which robots are present at each grid time.
    shape_at : callable
        ``shape_at(k)``: the desired shape variables at grid index ``k``.

    Returns
    -------
    ndarray, shape (T, n)
        Errors in m, NaN where a robot is absent or its error undefined.
    """
    P = np.asarray(poses, dtype=np.float64)
    M = np.asarray(present, dtype=bool)
    T, n = M.shape
    err = np.full((T, n), np.nan)
    for k in range(T):
        live = np.flatnonzero(M[k]).tolist()
        if live:
            err[k] = formation_errors(definition, P[k], shape_at(k), live)
    return err


def final_error(err: ArrayLike, t: ArrayLike, start: float) -> float | None:
    """RMS over time of the worst robot's formation error from ``start`` on.

    Parameters
    ----------
    err : array_like, shape (T, n)
        Formation errors (m), NaN where undefined.
    t : array_like, shape (T,)
        Times (s) of the rows.
    start : float
        First time (s) counted.

    Returns
    -------
    float or None
        The RMS (m), None when no row from ``start`` on has a defined error.
    """
    E = np.asarray(err, dtype=np.float64)
    mask = np.asarray(t, dtype=np.float64) >= start
    if not mask.any():
        return None
    worst = np.max(np.where(np.isnan(E[mask]), -np.inf, E[mask]), axis=1)
    worst = worst[np.isfinite(worst)]
    return None if worst.size == 0 else float(np.sqrt(np.mean(worst**2)))


def settled_start(duration: float) -> float:
    """Start (s) of the settled part of a run lasting ``duration`` s: the transient before."""
    return min(20.0, 0.3 * duration)
