"""Fault drills with real processes, driven through launch_scripts/kill_agent.sh: lost and
hung agents are detected, the chain is repaired (or a leader promoted), survivors keep their
formation, restarted agents rejoin, and centralized fleets stop safely."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from agents.recording import read_recording
from tests.fleet import ScriptFleet

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

NORTH = math.pi / 2
#: Detection limits (s): a killed process's socket closes at once; a hung one is found when
#: its 500 ms lease expires.
DETECT = {"KILL": 0.2, "STOP": 1.0}


def pair_error(h: ScriptFleet, rid: int, lid: int, d: float, psi: float, since: float) -> float:
    """Worst distance of robot ``rid`` from ``lid``'s pose + (d, psi), over states sent after
    ``since``, the leader's pose extrapolated to each follower state's send time."""
    lead = [s for s in h.states.get(lid, [])]
    lt = np.array([s.t for s in lead])
    worst = 0.0
    n = 0
    for s in h.states.get(rid, []):
        if s.t < since or lt.size == 0:
            continue
        k = int(np.searchsorted(lt, s.t)) - 1
        if k < 0:
            continue
        L = lead[k]
        target = (np.array(L.pose[:2]) + np.array(L.vel[:2]) * (s.t - L.t)
                  + d * np.array([math.cos(psi), math.sin(psi)]))
        worst = max(worst, float(np.hypot(*(np.array(s.pose[:2]) - target))))
        n += 1
    assert n > 10, f"only {n} states of robot {rid} after {since}"
    return worst


def moved(h: ScriptFleet, rid: int, since: float) -> float:
    rows = [s for s in h.states.get(rid, []) if s.t >= since]
    if len(rows) < 2:
        return 0.0
    return float(math.hypot(rows[-1].pose[0] - rows[0].pose[0],
                            rows[-1].pose[1] - rows[0].pose[1]))


def speed(h: ScriptFleet, rid: int) -> float:
    s = h.latest(rid)
    return math.inf if s is None else math.hypot(s.vel[0], s.vel[1])


async def settle(h: ScriptFleet) -> None:
    await h.wait_for(h.running, 45, "the trajectory to reach every agent")
    t = time.time()
    await h.wait_for(lambda: moved(h, h.sc.ids[0], t) >= 1.0, 20, "the fleet to get going")


async def after(h: ScriptFleet, t: float, what: str) -> None:
    """Wait (on incoming states) until wall-clock time t has passed."""
    await h.wait_for(lambda: time.time() >= t, max(1.0, t - time.time() + 5), what)


async def detect(h: ScriptFleet, rid: int, t_kill: float, sig: str) -> float:
    key = h.keys.alive(rid)
    await h.wait_for(lambda: h.changed_at(key, False, t_kill) is not None, 5,
                     f"the loss of robot {rid} to be seen")
    t_det = h.changed_at(key, False, t_kill)
    assert t_det is not None
    assert t_det - t_kill < DETECT[sig], (sig, t_det - t_kill)
    return t_det


def repaired(h: ScriptFleet, rid: int, leader: int | None, since: float) -> bool:
    return any(e.detail.get("new_leader") == leader and e.t >= since
               for e in h.events_of("repair", rid))


@pytest.mark.parametrize("sig", ["KILL", "STOP"])
async def test_chain_middle_follower(tmp_path, sig):
    h = ScriptFleet("chain:3", tmp_path)
    try:
        await h.start()
        await settle(h)
        t_kill = h.kill("2", sig)
        t_det = await detect(h, 2, t_kill, sig)
        await h.wait_for(lambda: repaired(h, 3, 1, t_kill), 5, "robot 3 to follow robot 1")
        alive = h.running_pids()
        assert alive["agent1"] and alive["agent3"] and alive["supervisor"], alive
        # survivors keep the geometry: 3 sits at offset(1->2) + offset(2->3) = (3.0, north)
        await after(h, t_det + 6.0, "six seconds after detection")
        assert pair_error(h, 3, 1, 3.0, NORTH, since=t_det + 5.0) < 0.05
        # back: restart the killed process (it takes its place) or resume the hung one
        t_back = time.time()
        if sig == "KILL":
            h.restart("2")
        else:
            h.kill("2", "CONT")
        await h.wait_for(lambda: any(e.t >= t_back for e in h.events_of("rejoined", 2)), 45,
                         "robot 2 to rejoin")
        await h.wait_for(lambda: repaired(h, 3, 2, t_back), 5, "robot 3 to follow robot 2 again")
        t_ok = time.time()
        await after(h, t_ok + 2.0, "two seconds of the restored chain")
        assert pair_error(h, 2, 1, 1.5, NORTH, since=t_ok) < 0.05
        assert pair_error(h, 3, 2, 1.5, NORTH, since=t_ok + 0.5) < 0.05
    finally:
        await h.close()


@pytest.mark.parametrize("sig", ["KILL", "STOP"])
async def test_chain_root_leader_promotes_a_follower(tmp_path, sig):
    h = ScriptFleet("chain:3", tmp_path)
    try:
        await h.start()
        await settle(h)
        t_kill = h.kill("1", sig)
        t_det = await detect(h, 1, t_kill, sig)
        await h.wait_for(lambda: any(e.detail.get("role") == "leader" and e.t >= t_kill
                                     for e in h.events_of("repair", 2)), 5,
                         "robot 2 to take over the trajectory")
        assert not [e for e in h.events_of("repair", 3) if e.t >= t_kill]  # 3 still follows 2
        await after(h, t_det + 6.0, "six seconds after detection")
        assert moved(h, 2, t_det + 1.0) > 1.0  # the promoted leader goes on
        assert pair_error(h, 3, 2, 1.5, NORTH, since=t_det + 5.0) < 0.05
        t_back = time.time()
        if sig == "KILL":
            h.restart("1")
        else:
            h.kill("1", "CONT")
        await h.wait_for(lambda: any(e.t >= t_back for e in h.events_of("rejoined", 1)), 45,
                         "robot 1 to rejoin")
        await h.wait_for(lambda: repaired(h, 2, 1, t_back), 5, "robot 2 to follow robot 1 again")
        t_ok = time.time()
        await after(h, t_ok + 2.0, "two seconds of the restored chain")
        assert pair_error(h, 2, 1, 1.5, NORTH, since=t_ok + 0.5) < 0.05
    finally:
        await h.close()


async def test_star_follower_loss_leaves_the_others_alone(tmp_path):
    h = ScriptFleet("star:3", tmp_path)
    try:
        await h.start()
        await settle(h)
        t_kill = h.kill("3", "KILL")
        t_det = await detect(h, 3, t_kill, "KILL")
        await after(h, t_det + 3.0, "three seconds after detection")
        assert not [e for e in h.events_of("repair", 2) if e.t >= t_kill]
        assert pair_error(h, 2, 1, 1.5, NORTH, since=t_kill) < 0.05
        t_back = time.time()
        h.restart("3")
        await h.wait_for(lambda: any(e.t >= t_back for e in h.events_of("rejoined", 3)), 30,
                         "robot 3 to rejoin")
        t_ok = time.time()
        await after(h, t_ok + 2.0, "two seconds of the whole star")
        assert pair_error(h, 3, 1, 3.0, NORTH, since=t_ok) < 0.05
    finally:
        await h.close()


async def test_centralized_controller_loss_stops_the_robots_and_restart_resumes(tmp_path):
    h = ScriptFleet("paper_centralized_line", tmp_path)
    try:
        await h.start()
        await settle(h)
        t_kill = h.kill("controller", "KILL")
        await h.wait_for(lambda: all(any(e.t >= t_kill for e in h.events_of("watchdog", r))
                                     for r in h.sc.ids), 10, "every agent's command watchdog")
        await h.wait_for(lambda: max(speed(h, r) for r in h.sc.ids) < 0.02, 5,
                         "the robots to come to rest")
        alive = h.running_pids()
        assert all(alive[f"agent{r}"] for r in h.sc.ids) and alive["supervisor"], alive
        h.restart("controller")
        await h.wait_for(lambda: min(speed(h, r) for r in h.sc.ids) > 0.1, 20,
                         "the robots to move again")

        def shape_error() -> float:
            r = np.array([h.latest(i).pose for i in h.sc.ids]).reshape(-1)
            return float(h.sc.definition.formation_error(r, h.sc.shape.base).max())

        await h.wait_for(lambda: shape_error() < 0.05, 20, "the line to be back in shape")
    finally:
        await h.close()


async def test_centralized_robot_loss_halts_the_fleet_with_a_reason(tmp_path):
    h = ScriptFleet("paper_centralized_line", tmp_path)
    try:
        await h.start()
        await settle(h)
        t_kill = h.kill("2", "KILL")
        await detect(h, 2, t_kill, "KILL")
        await h.wait_for(lambda: any(e.t >= t_kill and "2" in str(e.detail.get("reason"))
                                     for e in h.events_of("controller_halt")), 5,
                         "the controller to halt, naming robot 2")
        await h.wait_for(lambda: max(speed(h, r) for r in (1, 3)) < 0.02, 5,
                         "robots 1 and 3 to come to rest")
        t_back = time.time()
        h.restart("2")
        await h.wait_for(lambda: any(e.t >= t_back for e in h.events_of("controller_resume")),
                         20, "the controller to resume")
    finally:
        await h.close()


async def test_supervisor_loss_does_not_stop_the_fleet_and_a_new_one_adopts_it(tmp_path):
    h = ScriptFleet("chain:3", tmp_path)
    try:
        await h.start()
        await settle(h)
        t_kill = h.kill("supervisor", "KILL")
        await after(h, t_kill + 3.0, "three seconds without a supervisor")
        assert moved(h, 1, t_kill) > 0.8
        assert pair_error(h, 2, 1, 1.5, NORTH, since=t_kill) < 0.05
        assert all(v for k, v in h.running_pids().items() if k != "supervisor")
        h.restart("supervisor")
        log = h.run_dir / "logs" / "supervisor.log"
        await h.wait_for(lambda: "adopted_trajectory" in log.read_text(), 20,
                         "the new supervisor to adopt the running trajectory")
        assert "trajectory_start" not in log.read_text().split("adopted_trajectory")[-1]
    finally:
        await h.close()
    # nothing lost: the killed supervisor's recording reads up to the kill, and the report
    # (written by the restarted supervisor at stop) covers both recordings
    first = list(read_recording(h.run_dir / "recording.mcap"))
    assert len(first) > 100 and first[-1].log_time <= t_kill + 0.01
    assert (h.run_dir / "recording-2.mcap").exists()
    assert "## Timeline of faults and recovery" in (h.run_dir / "report.md").read_text()
