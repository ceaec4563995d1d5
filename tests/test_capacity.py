"""What a machine holds (agents/fleet/capacity.py) and the flags built on it: the warning
before a fleet it cannot hold starts, ``--rate HZ|auto`` folded into the scenario every
process resolves, the lease scaled to the fleet's size, the report's rate held, and the
agents' ``--nice``."""

from __future__ import annotations

import argparse

import pytest

from agents.fleet import flags
from agents.fleet.capacity import (
    HEADROOM,
    LEASE_MAX_MS,
    STEP_CPU_S,
    Capacity,
    calibrate,
    fleet_lease,
)
from agents.fleet.flags import fleet_args, fleet_scenario, fleet_settings
from agents.robot.main import add_parser
from agents.runs.metrics import rates_held


def test_the_rate_a_machine_holds_falls_with_the_fleet_and_the_calibration():
    cap = Capacity(2, 1.0)
    assert cap.rate(200) == pytest.approx(2 / (200 * STEP_CPU_S))
    assert cap.rate(100) == pytest.approx(2 * cap.rate(200))
    assert Capacity(2, 2.0).rate(200) == pytest.approx(cap.rate(200) / 2)  # a slower machine
    assert Capacity(4, 1.0).rate(200) == pytest.approx(2 * cap.rate(200))


def test_auto_keeps_the_rate_asked_when_it_fits_and_plans_room_when_not():
    cap = Capacity(2, 1.0)
    assert cap.auto_rate(3, 20.0) == 20.0
    assert cap.auto_rate(150, 20.0) == 20.0  # (held, if only just: no room is planned)
    fit = cap.auto_rate(250, 20.0)
    assert fit <= HEADROOM * cap.rate(250) and fit * 2 == int(fit * 2) and fit >= 1.0
    assert Capacity(1, 1000.0).auto_rate(250, 20.0) == 1.0  # never below 1 Hz


def test_a_fleet_the_machine_cannot_hold_is_warned_of_with_a_rate_to_ask_for():
    cap = Capacity(2, 1.0)
    assert cap.warning(50, 20.0) is None
    text = cap.warning(400, 20.0)
    assert text is not None and "400 robots at 20 Hz" in text
    assert f"running them at {cap.auto_rate(400, 20.0):g} Hz; --rate 20 insists" in text
    text = cap.warning(400, 20.0, insisted=True)
    assert text is not None and f"--rate {cap.auto_rate(400, 20.0):g} runs them" in text


def test_the_calibration_is_a_positive_factor():
    assert 0 < calibrate(rounds=50, repeats=1) < 1e3


def test_the_lease_grows_with_the_fleet_but_never_below_the_one_asked():
    assert fleet_lease(3, 500) == 500
    assert fleet_lease(200, 500) == 3000
    assert fleet_lease(10_000, 500) == LEASE_MAX_MS
    assert fleet_lease(200, 8000) == 8000


def _fleet(argv: list[str]) -> tuple[argparse.Namespace, float, int]:
    p = argparse.ArgumentParser()
    fleet_args(p)
    ns = p.parse_args(argv)
    sc = fleet_scenario(ns)
    return ns, sc.rate, fleet_settings(ns, sc).lease_ms


def test_rate_flag_is_folded_into_the_scenario_every_process_resolves(capsys, monkeypatch):
    monkeypatch.setattr(flags, "estimate", lambda: Capacity(2, 1.0))  # (this test's machine)
    ns, rate, lease = _fleet(["chain:5", "--rate", "8"])
    assert rate == 8.0 and ns.scenario == "chain:5?control.rate=8" and lease == 500
    ns, rate, _ = _fleet(["chain:5", "--rate", "auto"])
    assert rate == 20.0 and ns.scenario == "chain:5"  # (it fits: the scenario's)
    assert "rate auto: 20 Hz" in capsys.readouterr().err
    ns, rate, lease = _fleet(["chain:400"])  # (it cannot hold that at 20 Hz)
    assert rate == Capacity(2, 1.0).auto_rate(400, 20.0) < 20.0
    assert ns.scenario == f"chain:400?control.rate={rate:g}"
    assert "--rate 20 insists" in capsys.readouterr().err and lease == LEASE_MAX_MS
    ns, rate, _ = _fleet(["chain:400", "--rate", "20"])
    assert rate == 20.0 and "runs them at a rate it holds" in capsys.readouterr().err
    _, _, lease = _fleet(["chain:5", "--lease-ms", "700"])
    assert lease == 700


def test_a_bad_rate_is_refused_naming_it(capsys):
    p = argparse.ArgumentParser()
    fleet_args(p)
    for bad in ("fast", "0", "-3", "inf"):
        with pytest.raises(SystemExit) as exc:
            p.parse_args(["chain:3", "--rate", bad])
        assert exc.value.code == 2
        assert "--rate" in capsys.readouterr().err


def test_an_agents_niceness_is_checked():
    p = argparse.ArgumentParser()
    add_parser(p.add_subparsers())
    assert p.parse_args(["agent", "--scenario", "chain:3", "--id", "1", "--nice", "10"]).nice == 10
    with pytest.raises(SystemExit):
        p.parse_args(["agent", "--scenario", "chain:3", "--id", "1", "--nice", "20"])


def test_the_rate_held_is_the_median_robots_and_a_slower_fleet_says_so():
    def rows(hz: float, n: int, first: int = 1) -> list[dict[str, float]]:
        return [{"seq": first + k, "t": k / hz} for k in range(n)]

    held = rates_held({1: rows(20.0, 41), 2: rows(19.0, 39), 3: rows(21.0, 43)}, 20.0)
    assert held["rate_held_hz"] == pytest.approx(20.0)
    assert held["rate_min_hz"] == pytest.approx(19.0) and not held["ran_slower"]
    slow = rates_held({1: rows(15.0, 31), 2: rows(14.0, 29)}, 20.0)
    assert slow["ran_slower"] and slow["rate_held_hz"] == pytest.approx(14.5)
    assert rates_held({1: rows(20.0, 1)}, 20.0)["rate_held_hz"] is None
