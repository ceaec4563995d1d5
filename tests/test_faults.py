"""Fault drills with real processes, driven through launch_scripts/kill_agent.sh: lost and
hung agents are detected, the chain is repaired (or a leader promoted), survivors keep their
formation, restarted agents rejoin, and centralized fleets stop safely.

Every wait is on what the test expects to see (a liveliness change, a ``repair`` or
``rejoined`` event, or enough states of a robot to judge its motion), never on a wall-clock
window: a busy machine makes a test slower, not wrong."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from agents.runs.recording import read_recording
from tests.fleet import ScriptFleet
from tests.report_schema import check_report_file
from transport.messages import State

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


def states_since(h: ScriptFleet, rid: int, since: float) -> list[State]:
    return [s for s in h.states.get(rid, []) if s.t >= since]


async def steady(h: ScriptFleet, rid: int, since: float, skip_s: float, take_s: float) -> float:
    """Wait until robot ``rid`` has sent ``skip_s + take_s`` seconds' worth of states (at the
    scenario's control rate) after ``since``; return the send time of the first state after
    the skipped ones, where a judged window of ``take_s`` seconds of states begins."""
    skip, take = round(skip_s * h.sc.rate), max(11, round(take_s * h.sc.rate))
    await h.wait_for(lambda: len(states_since(h, rid, since)) >= skip + take,
                     skip_s + take_s + 30, f"{skip_s + take_s:g} s of robot {rid}'s states")
    return states_since(h, rid, since)[skip].t


async def detect(h: ScriptFleet, rid: int, t_kill: float, sig: str) -> float:
    key = h.keys.alive(rid)
    await h.wait_for(lambda: h.changed_at(key, False, t_kill) is not None, 5,
                     f"the loss of robot {rid} to be seen")
    t_det = h.changed_at(key, False, t_kill)
    assert t_det is not None
    assert t_det - t_kill < DETECT[sig], (sig, t_det - t_kill)
    return t_det


def repair_time(h: ScriptFleet, rid: int, leader: int | None, since: float) -> float | None:
    """Time of robot ``rid``'s first repair event to ``leader`` after ``since``, or None."""
    return min((e.t for e in h.events_of("repair", rid)
                if e.detail.get("new_leader") == leader and e.t >= since), default=None)


def repaired(h: ScriptFleet, rid: int, leader: int | None, since: float) -> bool:
    return repair_time(h, rid, leader, since) is not None


def event_time(h: ScriptFleet, what: str, rid: int | None, since: float) -> float | None:
    return min((e.t for e in h.events_of(what, rid) if e.t >= since), default=None)


@pytest.mark.parametrize("sig", ["KILL", "STOP"])
async def test_chain_middle_follower(tmp_path, sig):
    h = ScriptFleet("chain:3", tmp_path)
    try:
        await h.start()
        await settle(h)
        t_kill = h.kill("2", sig)
        await detect(h, 2, t_kill, sig)
        await h.wait_for(lambda: repaired(h, 3, 1, t_kill), 5, "robot 3 to follow robot 1")
        t_rep = repair_time(h, 3, 1, t_kill)
        assert t_rep is not None
        alive = h.running_pids()
        assert alive["agent1"] and alive["agent3"] and alive["supervisor"], alive
        # survivors keep the geometry: 3 sits at offset(1->2) + offset(2->3) = (3.0, north),
        # judged over one second of states after five seconds to settle
        start = await steady(h, 3, t_rep, 5.0, 1.0)
        assert pair_error(h, 3, 1, 3.0, NORTH, since=start) < 0.05
        # back: restart the killed process (it takes its place) or resume the hung one
        t_back = time.time()
        if sig == "KILL":
            h.restart("2")
        else:
            h.kill("2", "CONT")
        await h.wait_for(lambda: any(e.t >= t_back for e in h.events_of("rejoined", 2)), 45,
                         "robot 2 to rejoin")
        await h.wait_for(lambda: repaired(h, 3, 2, t_back), 5, "robot 3 to follow robot 2 again")
        t_ok = repair_time(h, 3, 2, t_back)
        assert t_ok is not None
        start2 = await steady(h, 2, t_ok, 0.0, 2.0)  # two seconds of the restored chain
        start3 = await steady(h, 3, t_ok, 0.5, 1.5)
        assert pair_error(h, 2, 1, 1.5, NORTH, since=start2) < 0.05
        assert pair_error(h, 3, 2, 1.5, NORTH, since=start3) < 0.05
        # the repair's subscription to robot 1 is dropped: robot 3 hears only robot 2 again
        await h.wait_for(lambda: [e for e in h.events_of("stats", 3) if e.t > t_ok], 10,
                         "stats of robot 3 after the chain is restored")
        subs = next(e for e in h.events_of("stats", 3) if e.t > t_ok).detail["subscriptions"]
        assert [k for k in subs if k.endswith("/state")] == [h.keys.state(2)], subs
        # the supervisor's log says what happened, as it says alive and LOST
        log = (h.run_dir / "logs" / "supervisor.log").read_text()
        assert "robot 2 LOST" in log
        assert "robot 3 repair: leader 2 -> 1" in log and "robot 2 rejoined" in log, log[-2000:]
    finally:
        await h.close()


@pytest.mark.parametrize("sig", ["KILL", "STOP"])
async def test_chain_root_leader_promotes_a_follower(tmp_path, sig):
    h = ScriptFleet("chain:3", tmp_path)
    try:
        await h.start()
        await settle(h)
        t_kill = h.kill("1", sig)
        await detect(h, 1, t_kill, sig)

        def promoted() -> float | None:
            return min((e.t for e in h.events_of("repair", 2)
                        if e.detail.get("role") == "leader" and e.t >= t_kill), default=None)

        await h.wait_for(lambda: promoted() is not None, 5, "robot 2 to take over the trajectory")
        t_rep = promoted()
        assert t_rep is not None
        # five seconds of the promoted leader's states after one to settle, and of robot 3's
        start2 = await steady(h, 2, t_rep, 1.0, 5.0)
        start3 = await steady(h, 3, t_rep, 5.0, 1.0)
        assert not [e for e in h.events_of("repair", 3) if e.t >= t_kill]  # 3 still follows 2
        assert moved(h, 2, start2) > 1.0  # the promoted leader goes on
        assert pair_error(h, 3, 2, 1.5, NORTH, since=start3) < 0.05
        t_back = time.time()
        if sig == "KILL":
            h.restart("1")
        else:
            h.kill("1", "CONT")
        await h.wait_for(lambda: any(e.t >= t_back for e in h.events_of("rejoined", 1)), 45,
                         "robot 1 to rejoin")
        await h.wait_for(lambda: repaired(h, 2, 1, t_back), 5, "robot 2 to follow robot 1 again")
        t_ok = repair_time(h, 2, 1, t_back)
        assert t_ok is not None
        start = await steady(h, 2, t_ok, 0.5, 1.5)  # two seconds of the restored chain
        assert pair_error(h, 2, 1, 1.5, NORTH, since=start) < 0.05
    finally:
        await h.close()


async def test_star_follower_loss_leaves_the_others_alone(tmp_path):
    h = ScriptFleet("star:3", tmp_path)
    try:
        await h.start()
        await settle(h)
        t_kill = h.kill("3", "KILL")
        t_det = await detect(h, 3, t_kill, "KILL")
        await steady(h, 2, t_det, 0.0, 3.0)  # three seconds of robot 2 after the detection
        assert not [e for e in h.events_of("repair", 2) if e.t >= t_kill]
        assert pair_error(h, 2, 1, 1.5, NORTH, since=t_kill) < 0.05
        t_back = time.time()
        h.restart("3")
        await h.wait_for(lambda: event_time(h, "rejoined", 3, t_back) is not None, 30,
                         "robot 3 to rejoin")
        t_ok = event_time(h, "rejoined", 3, t_back)
        assert t_ok is not None
        start = await steady(h, 3, t_ok, 0.0, 2.0)  # two seconds of the whole star
        assert pair_error(h, 3, 1, 3.0, NORTH, since=start) < 0.05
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
        before = {(m.rev, m.t0) for _, m in h.trajectories}
        assert len(before) == 1, before  # one trajectory, as started by the first supervisor
        t_kill = h.kill("supervisor", "KILL")
        start1 = await steady(h, 1, t_kill, 0.0, 3.0)  # three seconds without a supervisor
        await steady(h, 2, t_kill, 0.0, 3.0)
        assert moved(h, 1, start1) > 0.8
        assert pair_error(h, 2, 1, 1.5, NORTH, since=t_kill) < 0.05
        assert all(v for k, v in h.running_pids().items() if k != "supervisor")
        log = h.run_dir / "logs" / "supervisor.log"
        offset = log.stat().st_size  # the restarted supervisor appends to the same log
        t_back = time.time()
        h.restart("supervisor")
        await h.wait_for(lambda: "adopted_trajectory" in log.read_text()[offset:], 20,
                         "the new supervisor to adopt the running trajectory")
        await h.wait_for(lambda: any(t >= t_back for t, _ in h.trajectories), 10,
                         "the new supervisor to publish the trajectory")
        # it adopted the fleet's trajectory instead of starting a new one: its own log has
        # no trajectory_start, and what it publishes is the first supervisor's trajectory
        assert "trajectory_start" not in log.read_text()[offset:]
        after = {(m.rev, m.t0) for t, m in h.trajectories if t >= t_back}
        assert after == before, (before, after)
    finally:
        await h.close()
    # nothing lost: the killed supervisor's recording reads up to the kill, and the report
    # (written by the restarted supervisor at stop) covers both recordings
    first = list(read_recording(h.run_dir / "recording.mcap"))
    assert len(first) > 100 and first[-1].log_time <= t_kill + 0.01
    assert (h.run_dir / "recording-2.mcap").exists()
    assert "## Timeline of faults and recovery" in (h.run_dir / "report.md").read_text()
    check_report_file(h.run_dir)
