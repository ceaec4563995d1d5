"""Integration tests of the distributed runtime: real agent, controller and supervisor processes
talking over real Zenoh sessions on loopback (no mocked transport)."""

from __future__ import annotations

import math
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from agents.scenario.spec import Scenario
from cluster.angles import wrap1
from cluster.leadfollower import LeadFollower
from tests.fleet import REPO, FleetHarness
from transport.messages import State

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]

#: Formation error (m), and error of the distances p and q (m), of a settled centralized line.
SHAPE_TOLERANCE = 0.05
#: Error (rad) of an angular shape variable (the line's skew angle beta) when settled.
ANGLE_TOLERANCE = 0.03
#: Distance (m) the lead robot travels before the line counts as settled and moving.
SETTLE_TRAVEL = 1.0
#: Seconds the settled line must keep its shape.
HOLD_TIME = 3.0


def follower_errors(h: FleetHarness, since: float) -> dict[int, float]:
    """Largest distance of each follower from its leader + desired offset, over states sent
    after ``since``; the leader's pose is taken at the follower's send time (extrapolated from
    its nearest earlier state with its velocity)."""
    sc: Scenario = h.sc
    d = sc.definition
    assert isinstance(d, LeadFollower)
    shape = sc.shape.base
    out: dict[int, float] = {}
    for j, rid in enumerate(sc.ids):
        lead = d.leader_of(j)
        if lead is None:
            continue
        lid = sc.ids[lead]
        lstates = h.states.get(lid, [])
        lt = np.array([s.t for s in lstates])
        worst = 0.0
        for s in h.states.get(rid, []):
            if s.t < since or lt.size == 0:
                continue
            k = int(np.searchsorted(lt, s.t)) - 1
            if k < 0:
                continue
            L = lstates[k]
            lp = np.array(L.pose[:2]) + np.array(L.vel[:2]) * (s.t - L.t)
            ang = shape[f"psi{rid}"]
            target = lp + shape[f"d{rid}"] * np.array([math.cos(ang), math.sin(ang)])
            worst = max(worst, float(np.hypot(*(np.array(s.pose[:2]) - target))))
        out[rid] = worst
    return out


def moved(h: FleetHarness, rid: int, since: float) -> float:
    rows = [s for s in h.states.get(rid, []) if s.t >= since]
    if len(rows) < 2:
        return 0.0
    return float(np.hypot(rows[-1].pose[0] - rows[0].pose[0], rows[-1].pose[1] - rows[0].pose[1]))


def heading_of(s: State | None) -> float | None:
    if s is None or math.hypot(s.vel[0], s.vel[1]) < 0.1:
        return None
    return math.atan2(s.vel[1], s.vel[0])


async def test_chain_holds_formation_and_follows_an_injected_trajectory(tmp_path):
    h = FleetHarness("chain:3", tmp_path)
    try:
        await h.start()
        await h.wait_for(h.running, 45, "the trajectory to reach all three agents")
        t_run = time.time()
        # past the start-up transient (the sine starts with a velocity step), hold the shape
        await h.wait_for(lambda: moved(h, 1, t_run) >= 1.0, 20, "the leader to travel 1 m")
        t_settled = time.time()
        await h.wait_for(lambda: moved(h, 1, t_settled) >= 1.5, 20, "1.5 m more")
        errs = follower_errors(h, t_settled)
        assert set(errs) == {2, 3}
        assert max(errs.values()) < 0.05, errs

        # a follower hears only its leader: the subscriptions it reports, and its derived deps
        await h.wait_for(lambda: h.events_of("stats", 3), 10, "stats of robot 3")
        # (the first report: a repair, after a lease lost on a very busy machine, would add one)
        subs = h.events_of("stats", 3)[0].detail["subscriptions"]
        state_subs = [k for k in subs if k.endswith("/state")]
        assert state_subs == [h.keys.state(2)], subs
        assert h.events_of("stats", 3)[-1].detail["depends_on"] == [2]
        await h.wait_for(lambda: h.events_of("stats", 1), 10, "stats of robot 1")
        assert h.events_of("stats", 1)[-1].detail["depends_on"] == []

        # change the trajectory at run time: north instead of the sine
        res = subprocess.run(
            [sys.executable, "-m", "agents.cli", "inject", "--scenario", "chain:3",
             "--connect", h.seed, "trajectory", "type=line", "direction=1.5707963267948966",
             "speed=0.3"], cwd=REPO, capture_output=True, text=True, timeout=30)
        assert res.returncode == 0, res.stderr + res.stdout
        assert "inject_accepted" in res.stdout

        def all_north() -> bool:
            hs = [heading_of(h.latest(r)) for r in (1, 2, 3)]
            return all(x is not None and abs(x - math.pi / 2) < 0.15 for x in hs)

        await h.wait_for(all_north, 15, "leader and followers to head north")
        t_north = time.time()
        await h.wait_for(lambda: moved(h, 1, t_north) >= 0.6, 10, "the leader to go 0.6 m north")
        errs = follower_errors(h, t_north)
        assert max(errs.values()) < 0.05, errs
    finally:
        codes = await h.close()
    assert all(c == 0 for c in codes.values()), codes


async def test_injected_unreachable_shape_is_refused_and_fleet_keeps_its_shape(tmp_path):
    h = FleetHarness("chain:3", tmp_path)
    try:
        await h.start()
        await h.wait_for(h.running, 45, "the trajectory to reach all three agents")
        res = subprocess.run(
            [sys.executable, "-m", "agents.cli", "inject", "--scenario", "chain:3",
             "--connect", h.seed, "shape", "d2=-1.0"], cwd=REPO, capture_output=True,
            text=True, timeout=30)
        assert res.returncode == 2, res.stdout + res.stderr
        assert "inject_refused" in res.stdout and "d2" in res.stdout
        # a good change ramps in and is followed
        res = subprocess.run(
            [sys.executable, "-m", "agents.cli", "inject", "--scenario", "chain:3",
             "--connect", h.seed, "shape", "d2=2.5", "--ramp", "1.0"], cwd=REPO,
            capture_output=True, text=True, timeout=30)
        assert res.returncode == 0, res.stdout + res.stderr

        def d2() -> float:
            a, b = h.latest(1), h.latest(2)
            if a is None or b is None:
                return 0.0
            return math.hypot(b.pose[0] - a.pose[0], b.pose[1] - a.pose[1])

        await h.wait_for(lambda: abs(d2() - 2.5) < 0.05, 15, "robot 2 to move out to 2.5 m")
        assert h.events_of("shape", 2) and not h.events_of("refused", 2)
    finally:
        codes = await h.close()
    assert all(c == 0 for c in codes.values()), codes


async def test_centralized_line_holds_its_shape(tmp_path):
    h = FleetHarness("paper_centralized_line", tmp_path)
    sc = h.sc
    d = sc.definition
    lead_id = sc.ids[0]
    try:
        await h.start()
        await h.wait_for(h.running, 45, "the trajectory to reach all three agents")

        def poses() -> np.ndarray | None:
            latest = [h.latest(r) for r in sc.ids]
            if any(s is None for s in latest):
                return None
            return np.array([s.pose for s in latest if s is not None]).reshape(-1)

        def shape_error() -> float:
            r = poses()
            return math.inf if r is None else float(d.formation_error(r, sc.shape.base).max())

        t0 = time.time()
        await h.wait_for(lambda: shape_error() < SHAPE_TOLERANCE
                         and moved(h, lead_id, t0) > SETTLE_TRAVEL, 40,
                         "the centralized line to settle and travel")
        # it holds: HOLD_TIME later still in shape
        t1 = time.time()
        await h.wait_for(lambda: time.time() - t1 > HOLD_TIME and h.latest(lead_id) is not None,
                         10, "HOLD_TIME more seconds of states")
        assert shape_error() < SHAPE_TOLERANCE
        # the line's shape variables, by name, at the scenario's values (p = 2, q = 4, beta = 0)
        r = poses()
        assert r is not None
        c = dict(zip(d.names, d.kin(r).tolist(), strict=True))
        want = sc.shape.base
        for name in ("p", "q"):
            assert abs(c[name] - want[name]) < SHAPE_TOLERANCE, (name, c, want)
        assert abs(wrap1(c["beta"] - want["beta"])) < ANGLE_TOLERANCE, (c, want)
        assert h.events_of("stats") and not h.events_of("controller_halt")
    finally:
        codes = await h.close()
    assert all(c == 0 for c in codes.values()), codes


async def test_every_process_exits_cleanly_on_sigterm_within_2s(tmp_path):
    h = FleetHarness("paper_centralized_line", tmp_path)
    try:
        await h.start()
        await h.wait_for(h.running, 45, "the trajectory to reach all three agents")
        await h.wait_for(lambda: all(h.states.get(r) for r in h.sc.ids), 10, "states")
        times = {}
        for name, proc in h.procs.items():
            t = time.monotonic()
            proc.popen.send_signal(signal.SIGTERM)
            code = proc.popen.wait(timeout=10)
            times[name] = (time.monotonic() - t, code)
    finally:
        await h.close()
    assert set(times) == {"supervisor", "controller", "agent1", "agent2", "agent3"}
    for name, (dt, code) in times.items():
        assert code == 0, (name, code)
        assert dt < 2.0, (name, dt)
    for name in ("controller", "agent1", "agent2", "agent3"):  # each says how its stop went
        text = h.procs[name].text()
        assert re.search(r"stopped \(signal SIGTERM\) [0-9.]+ s after the request: tasks and "
                         r"finish [0-9.]+ s, session close [0-9.]+ s", text), (name, text[-800:])


async def test_fleet_through_a_router_with_clients(tmp_path):
    """The across-machines setup on loopback: one router, everything else a client."""
    h = FleetHarness("chain:3", tmp_path)
    client = ["--mode", "client", "--connect", h.seed]
    try:
        h.spawn("router", ["router", "--listen", h.seed])
        h.spawn("supervisor", ["supervisor", *h.common(), "--run-dir", str(h.run_dir),
                               "--duration", "0", "--adopt-wait", "0.2", "--lead-in", "0.5",
                               "--no-report", "--start-timeout", "60", *client])
        await h.observe()
        await h.wait_for(lambda: h.alive.get(h.keys.supervisor_alive), 40, "the supervisor")
        for rid in h.sc.ids:
            h.spawn(f"agent{rid}", ["agent", *h.common(), "--id", str(rid), *client])
        await h.wait_for(h.running, 45, "the trajectory to reach all three agents")
        t = time.time()
        await h.wait_for(lambda: moved(h, 1, t) >= 1.0, 20, "the leader to travel 1 m")
        t_settled = time.time()
        await h.wait_for(lambda: moved(h, 1, t_settled) >= 1.0, 20, "1 m more")
        assert max(follower_errors(h, t_settled).values()) < 0.05
    finally:
        codes = await h.close()
    assert all(c == 0 for c in codes.values()), codes
