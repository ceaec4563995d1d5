"""The text of a run report (``report.md``), from the report's numbers.

One function, :func:`render_markdown`, turns the content of ``report.json`` into markdown:
nothing is computed here that the JSON does not hold.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

from agents.runs.faulttable import render_fault_timeline

__all__ = ["render_markdown"]


def _fmt(v: Any, scale: float = 1.0, digits: int = 1) -> str:
    """``v * scale`` with ``digits`` decimals, ``-`` for None and non-finite numbers."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v * scale:.{digits}f}"


def _timing(timings: list[str]) -> str:
    names = {"locked": "phase-locked to their leader", "free": "free-running"}
    return " and ".join(names.get(t, t) for t in timings) or "n/a"


def _held(rep: Mapping[str, Any]) -> str:
    """The line on the rate the fleet really held."""
    held, low = rep.get("rate_held_hz"), rep.get("rate_min_hz")
    if held is None:
        return "- rate held: n/a (no states)"
    text = f"{held:.1f} Hz (slowest robot {low:.1f} Hz) of the {rep['rate_hz']:g} Hz asked"
    if rep.get("ran_slower"):
        return (f"- **ran slower**: the fleet held {text}; the machine could not hold the rate "
                "asked, and the run is compared with the reference at the rate it held")
    return f"- rate held: {text}"


def render_markdown(rep: Mapping[str, Any]) -> str:
    """The text of ``report.md`` for a report (the content of ``report.json``).

    Parameters
    ----------
    rep : mapping
        A report as :func:`agents.runs.report.build_report` returns it (``series`` and the
        reference's ``sim`` are not used).

    Returns
    -------
    str
        Markdown: the run's setup, the comparison with the reference simulator, a table of
        the robots, the timeline of faults and recovery, a drill's fault timeline, the
        clocks.
    """
    lines = [f"# Run report: {rep['scenario']}", "",
             f"- definition: {rep['definition']}, {rep['robots_n']} robots ({rep['model']}), "
             f"control {rep['control_mode']} at {rep['rate_hz']:g} Hz",
             f"- recorded {rep['recorded_s']:.1f} s of {rep['duration_s']:g} s"
             f"{'' if rep['recording_complete'] else ' (recording cut short: read up to the cut)'}",
             f"- injected link impairment: delay {rep['link']['delay_s'] or 0:g} s, "
             f"loss {rep['link']['loss'] or 0:g}",
             f"- agents ran: control {', '.join(rep['agent_control']['mode']) or 'n/a'}; "
             f"periodic followers {_timing(rep['agent_control']['timing'])}"]
    lines.append(_held(rep))
    if rep["definition"] == "LeadFollower":
        lines.append(f"- followers: {_knowledge(rep['follower_knowledge'])}")
    lines.append("")
    rules = rep.get("access_rules")
    if rules is not None:
        lines += ["## Access rules in force (secure fleet: mutual TLS, default deny)", "",
                  "| identities | allow | flows | messages | keys |", "|---|---|---|---|---|"]
        lines += [f"| {', '.join(r['identities'])} | {r['permission']} | "
                  f"{', '.join(r['flows'])} | {', '.join(r['messages'])} | "
                  f"{', '.join(r['key_exprs'])} |" for r in rules]
        lines.append("")
    ref = rep.get("reference")
    if ref:
        ok = "PASS" if ref["within_tolerance"] else "FAIL"
        lines += ["## Against the reference simulator (zero delay)", "",
                  f"Final formation error (RMS of the worst robot over the last 20% of the run): "
                  f"run {_fmt(ref['final_error_run_m'], 100, 2)} cm, reference "
                  f"{_fmt(ref['final_error_sim_m'], 100, 2)} cm, difference "
                  f"{_fmt(ref['difference_m'], 100, 2)} cm (tolerance "
                  f"{ref['tolerance_m'] * 100:g} cm): **{ok}**"
                  + (f" (the reference at the {ref['rate_hz']:.1f} Hz the fleet held)"
                     if rep.get("ran_slower") else ""), ""]
    lines += ["## Robots", "",
              "| id | depth | leader | info age p50 / p95 / p99 (ms) | hop p50 / p99 (ms) "
              "| motion lag behind leader / root (s) | formation error RMS / max (cm) "
              "| published | received | rejected |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rep["robots"]:
        a, h, e, m = r["info_age_ms"], r["hop_latency_ms"], r["formation_error_m"], r["messages"]
        lines.append(
            f"| {r['id']} | {r['depth']} | {r['leader'] if r['leader'] is not None else '-'} "
            f"| {_fmt(a['p50'])} / {_fmt(a['p95'])} / {_fmt(a['p99'])} "
            f"| {_fmt(h['p50'])} / {_fmt(h['p99'])} "
            f"| {_lag_cell(r, 'motion_lag')} / {_lag_cell(r, 'motion_lag_behind_root')} "
            f"| {_fmt(e['rms'], 100, 2)} / {_fmt(e['max'], 100, 2)} | {m['published']} "
            f"| {m['received'] if m['received'] is not None else '-'} | {m['rejected']} |")
    hops = [r["hop_latency_ms"]["p50"] for r in rep["robots"]
            if r["hop_latency_ms"]["p50"] is not None]
    if hops:
        period = 1000.0 / rep["rate_hz"]
        timing = rep.get("agent_control", {}).get("timing", [])
        delayed = bool((rep.get("link") or {}).get("delay_s"))
        if rep["control_mode"] == "periodic" and timing == ["locked"] and delayed:
            expect = (f"periodic control at {rep['rate_hz']:g} Hz, followers phase-locked to "
                      "their leader behind a delaying link: a follower ticks just after its "
                      "leader's delayed state is due, so a hop adds transport, the link's "
                      "delay and compute time")
        elif rep["control_mode"] == "periodic" and timing == ["locked"]:
            expect = (f"periodic control at {rep['rate_hz']:g} Hz, followers phase-locked to "
                      "their leader: a follower steps on its leader's state as it arrives, so "
                      "a hop adds transport and compute time, and a state that is late is "
                      "waited for")
        elif rep["control_mode"] == "periodic":
            expect = (f"periodic control at {rep['rate_hz']:g} Hz, free-running followers: a "
                      "follower uses its leader's newest state at its own next tick, so a hop "
                      f"adds between 0 and one period ({period:.0f} ms), {period / 2:.0f} ms "
                      "on average over random phases (each pair of processes keeps one phase "
                      "for the run)")
        else:
            expect = ("event-driven control: a follower steps as soon as its leader's state "
                      "arrives, so a hop adds transport and compute time only")
        k = rep["follower_knowledge"]
        if k["sensing_rate_hz"] is not None or k["sensing_delay_s"]:
            expect += (f"; these followers also sense their leader's state "
                       f"{k['sensing_delay_s']:g} s old"
                       + (f" at {k['sensing_rate_hz']:g} Hz (held between samples)"
                          if k["sensing_rate_hz"] is not None else "")
                       + ", which each hop adds")
        lines += ["", f"Expected per hop with {expect}. Measured per-hop p50: "
                  f"{min(hops):.1f} to {max(hops):.1f} ms across followers."]
    lines += ["", "Information age: a state's send time minus the root's origin time carried by "
              "its provenance. Hop: its send time minus the send time of the leader state it "
              "used. Motion lag: delay of the robot's y(t) behind its leader's (the root's: "
              "behind the reference), the shift of the least-squares fit of one path to the "
              "other with a gain (the peak of their normalised cross-correlation) after the "
              "transient, searched over +- a third of the settled part each robot was present "
              "for, +- half its 95% interval (a block bootstrap of the fit's residuals, widened by "
              "twice the shift's drift across the window: a transient still decaying)."]
    edge = [f"robot {r['id']} (behind {what}, searched +- {rng:.2f} s)"
            for r in rep["robots"]
            for what, flag, rng in (
                ("its leader or the reference", r["motion_lag_at_edge"], r["motion_lag_range_s"]),
                ("the root", r["motion_lag_behind_root_at_edge"],
                 r["motion_lag_behind_root_range_s"]))
            if flag and rng is not None]
    if edge:
        lines += ["", "**Motion lag at the edge of its search range** (marked (edge)): the "
                  "best shift is the range's limit, so the true lag may lie beyond it, for "
                  + ", ".join(edge) + "."]
    short = [f"robot {r['id']} (behind {what}: {r[key + '_short']})"
             for r in rep["robots"]
             for what, key in (("its leader or the reference", "motion_lag"),
                               ("the root", "motion_lag_behind_root"))
             if r.get(key + "_short") and not r[key + "_at_edge"]]
    if short:
        lines += ["", "**Window too short for the lag** (marked (short)): a lag needs a window "
                  "of at least 3 x the lag, for " + ", ".join(short) + "."]
    if rep["definition"] == "LeadFollower":
        lines += _lag_section(rep)
        lines += _budget_section(rep)
    lines.append("")
    odom = [r for r in rep["robots"] if r.get("odometry")]
    if odom:  # ROS 2 robots (agents/bases/ros2.py)
        lines += ["## Odometry of the ROS 2 robots", "",
                  "| id | received | late (> 0.1 s gap) | rejected | stale (braked) | "
                  "longest gap (ms) |", "|---|---|---|---|---|---|"]
        lines += [f"| {r['id']} | {o['received']} | {o['late']} | {o['rejected']} | "
                  f"{o['stale']} | {_fmt(o['max_gap_s'], 1000.0)} |"
                  for r in odom for o in [r["odometry"]]]
        lines.append("")
    evs = list(rep["events"])
    lines += ["## Timeline of faults and recovery", ""]
    if not evs:
        lines.append("No faults or repairs.")
    else:
        lines += ["| t (s) | event | robot | detection (ms) | detail |", "|---|---|---|---|---|"]
        for e in evs:
            det = {k: v for k, v in e["detail"].items() if k not in ("key", "alive")}
            who = e["robot"] if e["robot"] is not None else "-"
            lines.append(f"| {e['t']:.2f} | {e['kind']} | {who} | {_fmt(e['detection_ms'])} "
                         f"| {json.dumps(det, default=str)[:120]} |")
    if rep.get("fault_timeline") is not None:  # a multi-host drill's network faults
        lines += ["", *render_fault_timeline(rep["fault_timeline"])]
    if rep["clock_offsets"]:
        offs = rep["clock_offsets"].values()
        worst = max(abs(v["offset_ms"]) for v in offs)
        rtt = max(v["rtt_ms"] for v in offs)
        lines += ["", f"Clocks: every robot's offset from the supervisor's clock was estimated "
                  f"NTP-style from ping/pong probes and removed from the latencies above; the "
                  f"largest offset was {worst:.3f} ms (round trips up to {rtt:.2f} ms)."]
    if rep["rejected_at_supervisor"]:
        lines += ["", f"Messages the supervisor could not decode: {rep['rejected_at_supervisor']}"]
    lines += ["", "Plots: `paths.png` (run solid, reference dashed), `error.png`, `lag.png`"
              + (", `budget.png`" if any(r.get("lag_budget") for r in rep["robots"]) else "")
              + ".", ""]
    return "\n".join(lines)


def _knowledge(k: Mapping[str, Any]) -> str:
    """What the followers knew of their leader, in words."""
    ff = {"leader_velocity": "its published velocity fed forward",
          "none": "no velocity fed forward (position only, as in the paper)",
          "estimated": "a finite-difference velocity fed forward"}[k["feedforward"]]
    rate = (f"sampled at {k['sensing_rate_hz']:g} Hz" if k["sensing_rate_hz"] is not None
            else "every state received")
    noise = f", {k['sensing_noise_m'] * 100:g} cm noise (seed {k['sensing_seed']})" if (
        k["sensing_noise_m"]) else ""
    where = {"leader_to_follower": "psi from leader to follower",
             "follower_to_leader": "psi from follower to leader (the paper's eq. 11)"}.get(
        k["psi_direction"] or "", "")
    return (f"leader's state {rate}, {k['sensing_delay_s']:g} s old{noise}; {ff}; {where}")


def _lag_section(rep: Mapping[str, Any]) -> list[str]:
    """The motion lag along the tree: measured, in the reference simulator, first-order."""
    k = rep["follower_knowledge"]
    lines = ["", "## Motion lag along the tree", "",
             "| id | depth | behind leader: run [95% interval] / first-order (s) "
             "| behind root: run [95% interval] / reference / first-order (s) "
             "| window behind leader / root (s) |", "|---|---|---|---|---|"]
    for r in sorted(rep["robots"], key=lambda r: (r["depth"], r["id"])):
        lines.append(
            f"| {r['id']} | {r['depth']} "
            f"| {_lag_cell(r, 'motion_lag', interval=True)} / "
            f"{_fmt(r['motion_lag_first_order_s'], 1, 3)} "
            f"| {_lag_cell(r, 'motion_lag_behind_root', interval=True)}"
            f" / {_fmt(r['motion_lag_behind_root_reference_s'], 1, 3)} / "
            f"{_fmt(r['motion_lag_behind_root_first_order_s'], 1, 3)} "
            f"| {_fmt(r.get('motion_lag_window_s'), 1, 1)} / "
            f"{_fmt(r.get('motion_lag_behind_root_window_s'), 1, 1)} |")
    hop = k["first_order_hop_lag_s"]
    if hop is None:
        lines += ["", "No first-order value: it needs a distributed lead-follower cluster on "
                  "the sine trajectory with a proportional law (ki = 0)."]
        return lines
    form = ("atan(omega/kp)/omega + a" if k["feedforward"] == "none"
            else "a (the feed-forward cancels the loop's own lag)")
    lines += ["", f"First-order value per hop: {form} = {hop:.3f} s, with omega the sine's "
              "angular frequency, kp the gain and a the sensing age (delay plus the mean hold "
              "of the samples as the agents sample, off their leader's stamps: "
              "(1/rate + control period)/2 when 1/rate is whole control periods); behind the "
              "root: depth x that. Reference: the zero-delay simulator with the same "
              "follower knowledge, sampling as the agents do."]
    return lines


def _lag_cell(r: Mapping[str, Any], key: str, interval: bool = False) -> str:
    """A robot's motion lag ``key`` (s) for a table: ``lag +- half its interval`` (or
    ``lag [low, high]`` with ``interval``), marked ``(edge)`` at its search range's edge and
    ``(short)`` when the window is too short for it."""
    v = r[key + "_s"]
    text = _fmt(v, 1, 3)
    ci = r.get(key + "_ci_s")
    if v is not None and ci is not None:
        text = (f"{text} [{ci[0]:.3f}, {ci[1]:.3f}]" if interval
                else f"{text} +- {(ci[1] - ci[0]) / 2:.3f}")
    if v is not None and r[key + "_at_edge"]:
        return f"{text} (edge)"
    return f"{text} (short)" if v is not None and r.get(key + "_short") else text


def _budget_section(rep: Mapping[str, Any]) -> list[str]:
    """The lag budget per hop: the measured parts, the predicted law, their sum beside the
    measured lag (agents.runs.budget), in ms."""
    rows = sorted((r for r in rep["robots"] if r.get("lag_budget")),
                  key=lambda r: (r["depth"], r["id"]))
    if not rows:
        return []
    lines = ["", "## Lag budget per hop (ms)", "",
             "| id | depth | leader | transport | compute | sensing and hold (predicted) "
             "| control law (predicted) | sum | measured [95% interval] | unexplained "
             "| within target | reference | behind root: sum / measured |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        b = r["lag_budget"]
        ok = {True: "yes", False: "**no**", None: "-"}[b["within_target"]]
        ci = r.get("motion_lag_ci_s")
        measured = _fmt(b["measured_s"], 1000.0) + (
            f" [{ci[0] * 1000:.1f}, {ci[1] * 1000:.1f}]" if ci is not None else "")
        lines.append(
            f"| {r['id']} | {r['depth']} | {r['leader']} | {_fmt(b['transport_s'], 1000.0)} "
            f"| {_fmt(b['compute_s'], 1000.0)} | {_fmt(b['sensing_s'], 1000.0)} "
            f"({_fmt(b['sensing_predicted_s'], 1000.0)}) "
            f"| {_fmt(b['control_law_s'], 1000.0)} | **{_fmt(b['sum_s'], 1000.0)}** "
            f"| {measured} | {_fmt(b['unexplained_s'], 1000.0)} | {ok} "
            f"| {_fmt(b['reference_hop_s'], 1000.0)} "
            f"| {_fmt(b['behind_root_sum_s'], 1000.0)} / "
            f"{_fmt(b['behind_root_measured_s'], 1000.0)} |")
    lines += ["", "Means over the settled part. Transport: a leader state's stamp to "
              "the follower's receive (behind an injected link delay: to when it became "
              "usable), clock-corrected; compute: the receive to the follower's next step; "
              "sensing and hold: that step to the step acting on the state (the [sensing] "
              "sample and hold and delay; with exact sensing, the steps that found no newer "
              "state and acted on the last one again), beside the sensing age cluster."
              "sensing.hop_lag predicts; all three measured by the follower (its stats' "
              "hop_timing). "
              "Control law: the loop's phase lag predicted by the linearised first-order "
              "follower, atan(omega/kp)/omega without feed-forward, 0 with it. Unexplained: "
              "measured minus sum. Target: within 5% of the measured lag or 20 ms. Reference: "
              "the lag the hop adds in the zero-delay reference simulator (the same law and "
              "sensing, no transport), so measured minus reference is what the fleet's "
              "timing adds, and reference minus sensing is the law's own lag."]
    unknown = [str(r["id"]) for r in rows if r["lag_budget"]["transport_s"] is None]
    if unknown:
        lines += ["", f"Robots {', '.join(unknown)}: the recording's stats carry no hop "
                  "timing, so transport, compute and sensing are unknown (-); the age of the "
                  "leader states they acted on, from the provenance: " + ", ".join(
                      f"{r['id']} {_fmt(r['lag_budget']['age_s'], 1000.0)} ms"
                      for r in rows if r["lag_budget"]["transport_s"] is None) + "."]
    return lines
