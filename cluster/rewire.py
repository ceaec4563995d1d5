"""Re-wiring a potential-field formation graph around lost robots: the one rule every robot
of a potential-field fleet applies, as :func:`cluster.formation.effective_tree` is for
lead-follower trees.

The rule (:func:`rewire`), for the set of lost robots:

1. Every edge and goal term that touches a lost robot is dropped; the survivors' edges stay.
2. If the survivors' graph is no longer rigid, edges between the lost robots' live neighbours
   are added, in a fixed order (pairs by index), each only if it makes the graph more rigid,
   with the desired value that the designed formation gives them (so the formation keeps its
   shape). When that makes the graph rigid, it is kept; otherwise none is added (the lost
   robot's edges are simply dropped).
3. The goal is kept: a goal term of a lost robot moves to its nearest live robot (fewest hops
   in the original graph, then smallest index) with the composed offset; and every connected
   group of survivors with no goal term gets one (at its smallest index), so no group drifts.

"Rigid" is the metric's: for vector potentials a connected graph fixes every relative
position; for distance potentials the graph must be infinitesimally rigid in the plane (its
rigidity matrix has rank ``2 m - 3`` for ``m >= 2`` robots), tested at generic positions.

Desired values of added edges and moved goals come from ``positions``, a realization of the
designed formation (robot positions and virtual-leader positions in one frame). Without one
(distance potentials, whose shape does not fix the positions), no edge is added and a moved goal
keeps its desired value.
"""

from __future__ import annotations

import functools
from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.exceptions import SpecificationError
from cluster.options import METRICS, Metric, check_option

__all__ = ["Rewired", "is_rigid", "rewire"]

FloatArray = NDArray[np.float64]


@functools.cache
def _generic() -> FloatArray:
    """4096 generic points in [-1, 1]^2, shape (4096, 2), read-only, made on first use rather
    than at import: a lead-follower agent (which imports this module but never re-wires a
    distance graph) then never imports ``numpy.random``, about 7 MB of a process's RSS."""
    points: FloatArray = np.random.default_rng(20261217).uniform(-1.0, 1.0, size=(4096, 2))
    points.flags.writeable = False
    return points


@dataclass(frozen=True)
class Rewired:
    """A formation graph re-wired around lost robots.

    Attributes
    ----------
    edges : tuple of (int, int)
        Edges ``(i, j)`` (``d_ij = p_j - p_i``) among the survivors.
    edge_des : tuple of tuple of float
        Desired value of each edge: ``(dx, dy)`` (vector) or ``(d,)`` (distance), m.
    goals : tuple of (int, int)
        Goal terms ``(robot, leader)``.
    goal_des : tuple of tuple of float
        Desired value of each goal term, as for edges.
    added : tuple of (int, int)
        The edges step 2 added (also in ``edges``).
    rigid : bool
        Whether the survivors' graph is rigid.
    """

    edges: tuple[tuple[int, int], ...]
    edge_des: tuple[tuple[float, ...], ...]
    goals: tuple[tuple[int, int], ...]
    goal_des: tuple[tuple[float, ...], ...]
    added: tuple[tuple[int, int], ...]
    rigid: bool


def _rank(nodes: Sequence[int], edges: Collection[tuple[int, int]], metric: Metric) -> int:
    """Rank of the graph's constraint matrix over ``nodes`` (incidence for vectors, rigidity
    matrix at generic positions for distances)."""
    idx = {v: k for k, v in enumerate(nodes)}
    es = [(idx[a], idx[b]) for a, b in edges if a in idx and b in idx]
    if not es:
        return 0
    if metric == "vector":
        M = np.zeros((len(es), len(nodes)))
        for r, (a, b) in enumerate(es):
            M[r, a], M[r, b] = -1.0, 1.0
    else:
        generic = _generic()
        P = generic[np.asarray(nodes) % len(generic)]
        M = np.zeros((len(es), 2 * len(nodes)))
        for r, (a, b) in enumerate(es):
            d = P[b] - P[a]
            M[r, 2 * a:2 * a + 2], M[r, 2 * b:2 * b + 2] = -d, d
    return int(np.linalg.matrix_rank(M))


def _full_rank(m: int, metric: Metric) -> int:
    if metric == "vector":
        return max(m - 1, 0)
    return 0 if m < 2 else 2 * m - 3


def is_rigid(nodes: Collection[int], edges: Collection[tuple[int, int]],
             metric: Metric = "vector") -> bool:
    """Whether the graph over ``nodes`` fixes every relative position (vector metric:
    connected; distance metric: infinitesimally rigid in the plane, generically)."""
    metric = check_option("metric", metric, METRICS, SpecificationError)
    ns = sorted({int(v) for v in nodes})
    return _rank(ns, edges, metric) == _full_rank(len(ns), metric)


def _components(nodes: Sequence[int], edges: Collection[tuple[int, int]]) -> list[list[int]]:
    adj: dict[int, set[int]] = {v: set() for v in nodes}
    for a, b in edges:
        if a in adj and b in adj:
            adj[a].add(b)
            adj[b].add(a)
    seen: set[int] = set()
    out = []
    for v in nodes:
        if v in seen:
            continue
        comp, stack = [], [v]
        seen.add(v)
        while stack:
            u = stack.pop()
            comp.append(u)
            for w in sorted(adj[u] - seen):
                seen.add(w)
                stack.append(w)
        out.append(sorted(comp))
    return out


def _hops(n: int, edges: Collection[tuple[int, int]], start: int) -> dict[int, int]:
    adj: dict[int, set[int]] = {v: set() for v in range(n)}
    for a, b in edges:
        adj[a].add(b)
        adj[b].add(a)
    dist, frontier = {start: 0}, [start]
    while frontier:
        nxt = []
        for u in frontier:
            for w in sorted(adj[u]):
                if w not in dist:
                    dist[w] = dist[u] + 1
                    nxt.append(w)
        frontier = nxt
    return dist


def _value(vec: FloatArray, metric: Metric) -> tuple[float, ...]:
    return (float(vec[0]), float(vec[1])) if metric == "vector" else (float(np.hypot(*vec)),)


def rewire(n: int, edges: Sequence[tuple[int, int]], edge_des: ArrayLike,
           goals: Sequence[tuple[int, int]], goal_des: ArrayLike, lost: Collection[int], *,
           metric: Metric = "vector", positions: ArrayLike | None = None,
           leaders: ArrayLike | None = None) -> Rewired:
    """Re-wire a formation graph around the ``lost`` robots (the module's rule).

    Parameters
    ----------
    n : int
        Number of robots.
    edges : sequence of (int, int)
        The designed edges ``(i, j)``.
    edge_des : array_like, shape (E, 2) or (E,)
        Their desired values (vector, m) or distances (m).
    goals : sequence of (int, int)
        The designed goal terms ``(robot, leader)``.
    goal_des : array_like, shape (G, 2) or (G,)
        Their desired values ``v - p_i`` (vector) or distances.
    lost : collection of int
        Indices of the lost robots.
    metric : {"vector", "distance"}
    positions : array_like, shape (n, 2), optional
        The designed formation's robot positions (m), any frame.
    leaders : array_like, shape (L, 2), optional
        The virtual leaders' positions in that frame (needed with ``positions``).

    Returns
    -------
    Rewired
        The survivors' graph.

    Raises
    ------
    SpecificationError
        For an index out of range or mismatched shapes.
    """
    metric = check_option("metric", metric, METRICS, SpecificationError)
    k = 2 if metric == "vector" else 1
    E = np.asarray(edge_des, dtype=np.float64).reshape(len(edges), k)
    G = np.asarray(goal_des, dtype=np.float64).reshape(len(goals), k)
    gone = {int(j) for j in lost}
    for j in gone:
        if not 0 <= j < n:
            raise SpecificationError(f"rewire: lost robot index {j} out of range 0..{n - 1}")
    P = None if positions is None else np.asarray(positions, dtype=np.float64).reshape(n, 2)
    V = None if leaders is None else np.asarray(leaders, dtype=np.float64).reshape(-1, 2)
    if P is not None and V is None:
        raise SpecificationError("rewire: positions need the leaders' positions too")
    live = [i for i in range(n) if i not in gone]
    out_e = [(int(a), int(b)) for a, b in edges if a not in gone and b not in gone]
    out_ed = [tuple(float(x) for x in E[e]) for e, (a, b) in enumerate(edges)
              if a not in gone and b not in gone]
    added: list[tuple[int, int]] = []
    rigid = is_rigid(live, out_e, metric)
    if not rigid and P is not None and len(live) >= 2:
        nbrs = sorted({int(x) for a, b in edges for x in (a, b)
                       if (a in gone) != (b in gone)} - gone)
        trial, rank = list(out_e), _rank(live, out_e, metric)
        have = {frozenset(e) for e in out_e}
        for ai, a in enumerate(nbrs):
            for b in nbrs[ai + 1:]:
                if frozenset((a, b)) in have:
                    continue
                r = _rank(live, [*trial, (a, b)], metric)
                if r > rank:
                    trial.append((a, b))
                    added.append((a, b))
                    have.add(frozenset((a, b)))
                    rank = r
        if rank == _full_rank(len(live), metric):
            out_e = trial
            out_ed += [_value(P[b] - P[a], metric) for a, b in added]
            rigid = True
        else:
            added = []
    # goals: keep the survivors', move the lost robots', then one per group without any
    out_g = [(int(r), int(v)) for r, v in goals if r not in gone]
    out_gd = [tuple(float(x) for x in G[g]) for g, (r, _) in enumerate(goals) if r not in gone]
    for g, (r, v) in enumerate(goals):
        if r not in gone or not live:
            continue
        hops = _hops(n, [(int(a), int(b)) for a, b in edges], int(r))
        target = min(live, key=lambda i: (hops.get(i, n + 1), i))
        if (target, int(v)) in out_g:
            continue
        out_g.append((target, int(v)))
        out_gd.append(_value(V[v] - P[target], metric) if P is not None and V is not None
                      else tuple(float(x) for x in G[g]))
    for comp in _components(live, out_e):
        if not any(r in comp for r, _ in out_g):
            target = comp[0]
            ref = next((g for g, (r, _) in enumerate(goals)), None)
            v = int(goals[ref][1]) if ref is not None else 0
            out_g.append((target, v))
            if P is not None and V is not None:
                out_gd.append(_value(V[v] - P[target], metric))
            else:
                out_gd.append(tuple(float(x) for x in G[ref]) if ref is not None
                              else (0.0,) * k)
    return Rewired(tuple(out_e), tuple(out_ed), tuple(out_g), tuple(out_gd), tuple(added),
                   rigid)
