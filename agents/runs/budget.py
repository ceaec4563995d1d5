"""The lag budget of each hop of a lead-follower run: its motion lag split into parts.

A follower's path trails its leader's by the age of the leader states it acts on plus the
phase lag of its control loop. The age splits into parts the follower measures
(:mod:`agents.robot.hoptiming`, carried by its ``stats`` events as ``hop_timing``), means
over the settled part of the run:

- *transport*: the leader state's stamp to the follower's receive (or to when the state
  became usable behind an injected link delay), corrected for the two robots' clock offsets
  (:func:`agents.runs.metrics.clock_offsets`);
- *compute*: the receive to the follower's next step (its next published state);
- *sensing*: that step to the step acting on the state (the ``[sensing]`` model's hold and
  delay; with exact sensing, the steps that found no newer state and acted on the last one
  again), beside the sensing age :func:`cluster.sensing.hop_lag` predicts;

and one part predicted from the gains and the trajectory's angular frequency ``omega``:

- *control law*: the phase lag (s) of the linearised follower, a first-order loop
  ``rdot = kp (r_l - r)`` without feed-forward: ``atan(omega / kp) / omega``; zero with a
  velocity fed forward (it cancels the loop's own lag). The robots' velocity response
  (``tau``) is left out, as :func:`cluster.sensing.hop_lag` leaves it out: a few ms, and of
  either sign (a diffdrive robot's lookahead point trails a little less with it, a
  holonomic one a little more).

The sum of the parts stands beside the measured motion lag (:mod:`agents.runs.lag`); the
difference is left as ``unexplained_s``, not spread over the parts. Beside them, the lag the
hop adds in the reference simulator (the same law and sensing, without transport) tells
the linearised law's error from the transport's. Recordings whose stats
carry no ``hop_timing`` leave the measured parts, and so the sum, unknown (None); the age
from the states' provenance (``age_s``) is known for every recording.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

from agents.runs.metrics import ClockOffset, clock_shift
from agents.runs.runrecord import RunRecord
from agents.scenario.spec import Scenario
from cluster.leadfollower import LeadFollower
from cluster.sensing import hop_lag
from cluster.trajectory import SineTrajectory

__all__ = ["MIN_STEPS", "TARGET_ABS_S", "TARGET_REL", "add_reference", "control_law_lag",
           "lag_budgets", "sensing_age", "window_means"]

#: The issue's target: the sum of the parts within this share of the measured lag...
TARGET_REL = 0.05
#: ... or within this many seconds of it, whichever is larger.
TARGET_ABS_S = 0.020
#: Fewest steps between the two stats events a window's means are taken over; fewer, and
#: the means are taken over the whole run.
MIN_STEPS = 20


def control_law_lag(sc: Scenario) -> float | None:
    """The control loop's phase lag (s) per hop, predicted (the module docstring); None for
    other definitions and trajectories, a central controller or an integral gain."""
    traj = sc.trajectory
    kp = sc.gains.kp
    if (not isinstance(sc.definition, LeadFollower) or sc.centralized or sc.gains.ki > 0
            or not isinstance(traj, SineTrajectory) or not kp > 0):
        return None
    if sc.knowledge.feedforward != "none":
        return 0.0
    omega = 2.0 * math.pi / traj.period
    return math.atan(omega / kp) / omega


def sensing_age(sc: Scenario) -> float | None:
    """The sensing age (s) :func:`cluster.sensing.hop_lag` predicts per hop, as the agents
    sample (0 when sensing is exact); None where it gives no value."""
    traj = sc.trajectory
    if not isinstance(traj, SineTrajectory):
        return None
    exact_law = replace(sc.knowledge, feedforward="leader_velocity")  # the age alone
    return hop_lag(exact_law, sc.gains.kp, 2.0 * math.pi / traj.period, 1.0 / sc.rate)


def window_means(samples: Sequence[tuple[float, Mapping[str, Any]]],
                 start: float) -> dict[str, float] | None:
    """Mean transport, compute and hold (s, transport on the follower's clock less the
    leader's) per step between the last running sums recorded at or before ``start`` and
    the last ones.

    Parameters
    ----------
    samples : sequence of (float, mapping)
        ``(receive time (s, supervisor clock), hop_timing entry of one leader)`` of a
        follower's stats events, in recording order.
    start : float
        Start (s, supervisor clock) of the window.

    Returns
    -------
    dict or None
        ``steps`` and the means ``transport_s``, ``compute_s`` and ``hold_s``; the whole run's
        when the window holds fewer than :data:`MIN_STEPS` steps; None without samples.
    """
    if not samples:
        return None
    names = ("transport_s", "compute_s", "hold_s")
    end = samples[-1][1]
    before = [s for t, s in samples if t <= start]
    base: Mapping[str, Any] = before[-1] if before else {}
    steps = float(end["steps"]) - float(base.get("steps", 0.0))
    if steps < MIN_STEPS:
        base, steps = {}, float(end["steps"])
    if steps <= 0:
        return None
    out = {k: (float(end[k]) - float(base.get(k, 0.0))) / steps for k in names}
    out["steps"] = steps
    return out


def _timing_samples(data: RunRecord, rid: int,
                    leader: int) -> list[tuple[float, Mapping[str, Any]]]:
    """The running sums of ``rid``'s stats events for ``leader``, with their receive times."""
    out: list[tuple[float, Mapping[str, Any]]] = []
    for ev in data.events:
        if ev.get("what") != "stats" or ev.get("robot") != rid:
            continue
        entry = (ev.get("detail", {}).get("hop_timing") or {}).get(str(leader))
        if isinstance(entry, Mapping) and all(
                isinstance(entry.get(k), int | float)
                for k in ("steps", "transport_s", "compute_s", "hold_s")):
            out.append((float(ev["recv"]), entry))
    return out


def _provenance_age(data: RunRecord, clocks: Mapping[int, ClockOffset], rid: int,
                    leader: int, start: float) -> float | None:
    """Mean age (s) of the leader states ``rid``'s recorded states from ``start`` (s,
    supervisor clock) on acted on: their stamp less the leader state's, clock-corrected."""
    lead_t = {int(r["seq"]): float(r["t"]) for r in data.states.get(leader, [])}
    me, lt = clock_shift(clocks, rid), clock_shift(clocks, leader)
    ages = []
    for r in data.states.get(rid, []):
        src = r.get("src")
        if not src or int(src["leader"]) != leader or float(r["t"]) - me < start:
            continue
        t_l = lead_t.get(int(src["leader_seq"]))
        if t_l is not None:
            ages.append((float(r["t"]) - me) - (t_l - lt))
    return sum(ages) / len(ages) if ages else None


def _within(measured: float | None, total: float | None) -> bool | None:
    if measured is None or total is None:
        return None
    return abs(measured - total) <= max(TARGET_REL * abs(measured), TARGET_ABS_S)


def lag_budgets(data: RunRecord, clocks: Mapping[int, ClockOffset],
                robots: Sequence[Mapping[str, Any]], start: float) -> list[dict[str, Any] | None]:
    """Each robot's lag budget (``report.json``'s ``lag_budget``), None for the root and for
    other definitions than lead-follower.

    Parameters
    ----------
    data : RunRecord
    clocks : mapping of int to ClockOffset
        The robots' clock offsets.
    robots : sequence of mapping
        The report's robot entries, in the scenario's order (``id``, ``depth``, ``leader``,
        ``motion_lag_s``, ``motion_lag_behind_root_s``).
    start : float
        Start (s, supervisor clock) of the settled part the means are taken over.

    Returns
    -------
    list of dict or None
        Per robot: the parts (s; None when unknown), their ``sum_s``, the ``measured_s`` lag
        behind the leader and the ``unexplained_s`` rest, whether the sum is within the
        target (:data:`TARGET_REL` or :data:`TARGET_ABS_S`), the ``steps`` averaged, the
        provenance's ``age_s``, the predicted ``sensing_predicted_s``, and behind the root
        the sum along the path (``behind_root_sum_s``) beside the measured lag.
    """
    sc = data.scenario
    d = sc.definition
    if not isinstance(d, LeadFollower):
        return [None] * len(robots)
    law, predicted = control_law_lag(sc), sensing_age(sc)
    out: list[dict[str, Any] | None] = []
    for r in robots:
        rid, leader = int(r["id"]), r["leader"]
        if leader is None or int(r["depth"]) == 0:
            out.append(None)
            continue
        means = window_means(_timing_samples(data, rid, int(leader)), start)
        transport = compute = sensing = None
        if means is not None:
            transport = (means["transport_s"] - clock_shift(clocks, rid)
                         + clock_shift(clocks, int(leader)))
            compute, sensing = means["compute_s"], means["hold_s"]
        parts = (transport, compute, sensing, law)
        total = None if any(p is None for p in parts) else sum(p for p in parts if p is not None)
        measured = r["motion_lag_s"]
        out.append({
            "transport_s": transport, "compute_s": compute, "sensing_s": sensing,
            "sensing_predicted_s": predicted, "control_law_s": law, "sum_s": total,
            "measured_s": measured,
            "unexplained_s": None if measured is None or total is None else measured - total,
            "within_target": _within(measured, total),
            "steps": None if means is None else int(means["steps"]),
            "age_s": _provenance_age(data, clocks, rid, int(leader), start),
            "behind_root_sum_s": None, "behind_root_measured_s": r["motion_lag_behind_root_s"],
            "reference_hop_s": None})
    by_id = {int(r["id"]): (r, b) for r, b in zip(robots, out, strict=True)}
    for r, b in zip(robots, out, strict=True):
        if b is not None:
            b["behind_root_sum_s"] = _path_sum(by_id, int(r["id"]))
    return out


def add_reference(robots: Sequence[Mapping[str, Any]]) -> None:
    """Put in each robot's budget the lag its hop adds in the reference simulator (the same
    law and sensing, no transport): its lag behind the root there less its leader's."""
    ref = {int(r["id"]): r["motion_lag_behind_root_reference_s"] for r in robots}
    for r in robots:
        b = r.get("lag_budget")
        if b is None or r["leader"] is None:
            continue
        mine, theirs = ref.get(int(r["id"])), ref.get(int(r["leader"]))
        b["reference_hop_s"] = None if mine is None or theirs is None else mine - theirs


def _path_sum(by_id: Mapping[int, tuple[Mapping[str, Any], dict[str, Any] | None]],
              rid: int) -> float | None:
    """The sum of the budgets (s) along the leaders from ``rid`` up to the root; None when
    one of them is unknown or the path does not reach the root."""
    total, cur, seen = 0.0, rid, set()
    while cur in by_id and cur not in seen:
        seen.add(cur)
        r, b = by_id[cur]
        if b is None:
            return total if int(r["depth"]) == 0 else None
        if b["sum_s"] is None:
            return None
        total += b["sum_s"]
        cur = int(r["leader"])
    return None
