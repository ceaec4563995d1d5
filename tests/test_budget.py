"""The lag budget's arithmetic: the follower's running sums (agents/robot/hoptiming.py) and the
report's means, clock correction, sums and remainders on a synthetic run record
(agents/runs/budget.py)."""

from __future__ import annotations

import math
from typing import Any, cast

import pytest

from agents.robot.hoptiming import HopTiming
from agents.runs.budget import (
    MIN_STEPS,
    add_reference,
    control_law_lag,
    lag_budgets,
    sensing_age,
    window_means,
)
from agents.runs.metrics import ClockOffset
from agents.runs.runrecord import EventRow, RunRecord, StateRow
from agents.scenario.catalog import parse_scenario_text, resolve_scenario
from agents.scenario.spec import Scenario
from tests.test_report_schema import TOML as CHAIN
from transport.messages import Provenance


def _scenario(ff: str = "none") -> Scenario:
    """The synthetic chain 1 -> 2 -> 3 of the schema tests (a sine of period 40 s)."""
    text = CHAIN.format(duration=40.0) + f'[follower]\nfeedforward = "{ff}"\n'
    return parse_scenario_text(text, "synthetic")


def test_hop_timing_splits_each_used_states_age_at_its_receive_and_next_step() -> None:
    h = HopTiming()
    # leader 1's state 7 stamped 10.0 (its clock), received at 10.3 (ours), first step 10.35
    h.received(1, 7, 10.0, 10.3)
    h.step(10.35, Provenance(1, 7, 10.0))
    h.received(1, 8, 10.05, 10.36)
    h.step(10.40, Provenance(1, 7, 10.0))  # a held sample: state 7 again
    h.step(10.45, None)  # no source: not counted
    h.step(10.50, Provenance(1, 99, 0.0))  # a state never received: not counted
    h.step(10.55, Provenance(1, 8, 10.0))
    d = h.detail()["1"]
    assert d["steps"] == 3
    assert d["transport_s"] == pytest.approx(0.3 + 0.3 + 0.31)
    assert d["compute_s"] == pytest.approx(0.05 + 0.05 + 0.04)
    assert d["hold_s"] == pytest.approx(0.0 + 0.05 + 0.15)  # state 8 first stepped at 10.40


def test_hop_timing_forgets_the_oldest_states() -> None:
    h = HopTiming(keep=2)
    for seq in range(3):
        h.received(1, seq, float(seq), seq + 0.1)
    h.step(5.0, Provenance(1, 0, 0.0))  # forgotten
    assert h.detail() == {}
    h.step(5.0, Provenance(1, 2, 0.0))
    assert h.detail()["1"]["steps"] == 1


def _sums(steps: float, transport: float, compute: float, hold: float) -> dict[str, float]:
    return {"steps": steps, "transport_s": steps * transport, "compute_s": steps * compute,
            "hold_s": steps * hold}


def test_window_means_difference_the_running_sums_from_the_settled_start() -> None:
    early = _sums(100, 0.5, 0.5, 0.5)  # a transient with other timings
    late = {k: early[k] + v for k, v in _sums(400, 0.2, 0.01, 0.1).items()}
    m = window_means([(5.0, early), (50.0, late)], start=10.0)
    assert m is not None
    assert m["steps"] == 400
    assert (m["transport_s"], m["compute_s"], m["hold_s"]) == pytest.approx((0.2, 0.01, 0.1))
    # a window with too few steps falls back to the whole run
    few = {k: late[k] + v for k, v in _sums(MIN_STEPS - 1, 9.0, 9.0, 9.0).items()}
    m = window_means([(5.0, early), (50.0, late), (60.0, few)], start=55.0)
    assert m is not None and m["steps"] == few["steps"]
    assert m["compute_s"] == pytest.approx(few["compute_s"] / few["steps"])
    assert window_means([], start=0.0) is None


def _record(sc: Scenario, clock: dict[int, float], timing: bool) -> RunRecord:
    """States of a chain whose hops each add an age of 0.35 s (stamps 50 ms apart), and
    stats carrying 0.2 s of transport, 0.05 s of compute and 0.1 s of hold per hop."""
    rec = RunRecord(scenario=sc, t0=0.0)
    for depth, rid in enumerate(sc.ids):
        rows = []
        for k in range(200):
            t = k * 0.05 + 0.35 * depth + clock[rid]
            src = (None if depth == 0 else
                   {"leader": rid - 1, "leader_seq": k, "origin": k * 0.05 + clock[1]})
            rows.append(cast(StateRow, {"id": rid, "seq": k, "t": t, "pose": [0.0, 0.0, 0.0],
                                        "vel": [0.0, 0.0, 0.0], "src": src, "recv": t}))
        rec.states[rid] = rows
    for rid in sc.ids[1:]:
        hop = {str(rid - 1): _sums(150, 0.2 + clock[rid] - clock[rid - 1], 0.05, 0.1)}
        rec.events.append(cast(EventRow, {
            "t": 10.0, "what": "stats", "robot": rid, "recv": 10.0,
            "detail": {"hop_timing": hop} if timing else {"sent": 200}}))
    return rec


def _robots(measured: dict[int, float]) -> list[dict[str, Any]]:
    root = {1: 0.0, 2: measured[2], 3: measured[2] + measured[3]}
    return [{"id": rid, "depth": rid - 1, "leader": None if rid == 1 else rid - 1,
             "motion_lag_s": measured.get(rid), "motion_lag_behind_root_s": root[rid],
             "motion_lag_behind_root_reference_s": None} for rid in (1, 2, 3)]


def _clocks(clock: dict[int, float]) -> dict[int, ClockOffset]:
    return {rid: {"offset_ms": off * 1000.0, "rtt_ms": 0.1, "probes": 10.0}
            for rid, off in clock.items()}


def test_the_budget_adds_the_parts_corrects_the_clocks_and_keeps_the_remainder() -> None:
    sc = _scenario("none")
    clock = {1: 0.0, 2: 1.5, 3: -0.8}
    law = math.atan(math.pi / 20.0) / (math.pi / 20.0)  # omega = 2 pi / 40 s, kp = 1
    robots = _robots({1: 0.0, 2: 0.35 + law + 0.01, 3: 0.35 + law + 0.1})
    out = lag_budgets(_record(sc, clock, timing=True), _clocks(clock), robots, start=0.0)
    assert out[0] is None  # the root has no hop
    b2, b3 = out[1], out[2]
    assert b2 is not None and b3 is not None
    for b in (b2, b3):
        assert b["transport_s"] == pytest.approx(0.2)  # the clocks' 1.5 s and 2.3 s removed
        assert (b["compute_s"], b["sensing_s"]) == pytest.approx((0.05, 0.1))
        assert b["control_law_s"] == pytest.approx(law)
        assert b["sum_s"] == pytest.approx(0.35 + law)
        assert b["age_s"] == pytest.approx(0.35)  # from the provenance: the parts' sum
        assert b["steps"] == 150
    assert b2["unexplained_s"] == pytest.approx(0.01) and b2["within_target"] is True
    assert b3["unexplained_s"] == pytest.approx(0.1) and b3["within_target"] is False
    assert b3["behind_root_sum_s"] == pytest.approx(2 * (0.35 + law))
    assert b3["behind_root_measured_s"] == pytest.approx(robots[2]["motion_lag_behind_root_s"])
    robots[1]["lag_budget"], robots[2]["lag_budget"] = b2, b3
    robots[1]["motion_lag_behind_root_reference_s"] = 1.3
    robots[2]["motion_lag_behind_root_reference_s"] = 2.5
    robots[0]["motion_lag_behind_root_reference_s"] = 0.0
    add_reference(robots)
    assert b2["reference_hop_s"] == pytest.approx(1.3)
    assert b3["reference_hop_s"] == pytest.approx(1.2)


def test_a_recording_without_hop_timing_leaves_the_measured_parts_unknown() -> None:
    sc = _scenario("leader_velocity")
    clock = {1: 0.0, 2: 0.0, 3: 0.0}
    out = lag_budgets(_record(sc, clock, timing=False), _clocks(clock),
                      _robots({2: 0.4, 3: 0.4}), start=0.0)
    b = out[1]
    assert b is not None
    assert b["transport_s"] is None and b["compute_s"] is None and b["sensing_s"] is None
    assert b["sum_s"] is None and b["unexplained_s"] is None and b["within_target"] is None
    assert b["control_law_s"] == 0.0  # the feed-forward cancels the loop's lag
    assert b["age_s"] == pytest.approx(0.35)
    assert b["behind_root_sum_s"] is None


def test_the_predicted_parts_of_the_shipped_chains() -> None:
    faithful = resolve_scenario("paper_chain_faithful")
    omega = 2.0 * math.pi / 20.0
    assert control_law_lag(faithful) == pytest.approx(math.atan(omega) / omega)
    assert sensing_age(faithful) == pytest.approx(0.3 + (0.1 + 0.05) / 2)
    exact = resolve_scenario("paper_chain")
    assert control_law_lag(exact) == 0.0 and sensing_age(exact) == 0.0
