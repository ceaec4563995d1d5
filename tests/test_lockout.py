"""Well-formed messages from anyone cannot lock a robot out, on a plain (unsecured) fleet:

- a state with a send time far in the future is rejected and counted (``future``);
- a forged leader state with ``seq`` 2**63 and a send time just inside the tolerance is
  followed at most until the leader's next real state: the follower is back on its real leader
  within one control period of that state;
- a trajectory faster than the robots' limit is refused by ``inject`` (exit 2, naming the
  limit) and by the agents when it arrives another way;
- a flood of stale copies on one robot's key costs the supervisor bounded work: it records the
  rest of the fleet without falling behind, and the report counts what the robot really
  published.

Real processes over real Zenoh on loopback (tests/fleet.py)."""

from __future__ import annotations

import asyncio
import math
import re
import subprocess
import sys
import time

import pytest

from agents.core.ordering import FUTURE_TOLERANCE
from agents.runs.recording import read_recording
from agents.runs.report import write_report
from agents.runs.runrecord import load_run
from tests.fleet import REPO, FleetHarness
from transport.bridge import Node
from transport.codec import encode
from transport.config import SessionSettings
from transport.messages import State, TrajectoryMsg

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

PERIOD = 0.05  # the generated chain's 20 Hz
#: How long after the leader's next real state the follower may still use the forgery: one
#: control period, plus scheduling slack on a shared 2-core machine.
RECOVERY = PERIOD + 0.05
FORGED_SEQ = 2**63


async def started(h: FleetHarness) -> None:
    await h.start()
    await h.wait_for(h.running, 45, "the trajectory to reach every agent")
    await h.wait_for(lambda: len(h.states.get(2, [])) > 20, 20, "robot 2's states")


def forged(t: float, seq: int = FORGED_SEQ) -> bytes:
    return encode(State(id=1, seq=seq, t=t, pose=(50.0, 50.0, 0.0), vel=(0.0, 0.0, 0.0),
                        src=None, role="leader"))


async def test_forged_leader_states_do_not_lock_the_follower_out(tmp_path):
    h = FleetHarness("chain:2", tmp_path)
    try:
        await started(h)
        node = h.node
        assert node is not None
        # far in the future: rejected and counted
        node.publish(h.keys.state(1), forged(time.time() + 1e6))

        def future_counted() -> bool:
            ev = h.events_of("stats", 2)
            return bool(ev) and ev[-1].detail["rejected_by_reason"].get("future", 0) >= 1

        await h.wait_for(future_counted, 10, "robot 2 to count the far-future state")
        # seq 2**63 and a send time just inside the tolerance: the worst a forger can do
        t_forge = time.time()
        node.publish(h.keys.state(1), forged(t_forge + FUTURE_TOLERANCE * 0.9))

        def real_after() -> list[State]:
            return [s for s in h.states.get(2, []) if s.t > t_forge + 0.01 and s.src is not None
                    and s.src.leader_seq != FORGED_SEQ]

        await h.wait_for(lambda: len(real_after()) >= 20, 10, "robot 2 back on robot 1")
        # the first real leader state sent after the forgery arrived (the forgery's arrival
        # is after t_forge; robot 1 states sent after t_forge + one period are surely later)
        next_real = min(s.t for s in h.states[1] if s.t > t_forge + PERIOD)
        back = min(s.t for s in real_after())
        assert back <= next_real + RECOVERY, (back - next_real)
        used_forgery = [s for s in h.states[2] if s.src is not None
                        and s.src.leader_seq == FORGED_SEQ]
        assert all(s.t <= next_real + RECOVERY for s in used_forgery)
        # not steered away: robot 2 holds its slot next to robot 1 (1.5 m north)
        last2, last1 = h.states[2][-1], h.latest(1)
        assert last1 is not None
        slot = (last1.pose[0], last1.pose[1] + 1.5)
        assert math.hypot(last2.pose[0] - slot[0], last2.pose[1] - slot[1]) < 0.2
    finally:
        codes = await h.close()
    assert codes.get("agent2") == 0, codes


def test_inject_refuses_a_trajectory_faster_than_the_robots():
    res = subprocess.run(
        [sys.executable, "-m", "agents.cli", "inject", "--scenario", "paper_chain",
         "trajectory", "type=line", "direction=1.57", "speed=1e6"],
        cwd=REPO, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res
    assert "limits.v_max = 1 m/s" in res.stderr, res.stderr


async def test_agents_refuse_a_too_fast_trajectory_sent_on_the_fleets_key(tmp_path):
    h = FleetHarness("chain:2", tmp_path)
    try:
        await started(h)
        await h.wait_for(lambda: h.events_of("stats", 2), 10, "robot 2's stats")
        rev = h.events_of("stats", 2)[-1].detail["traj_rev"]
        assert h.node is not None
        h.node.publish(h.keys.trajectory, encode(TrajectoryMsg(
            rev=99, t0=time.time(), spec={"type": "line", "speed": 5.0, "direction": 0.0})))
        await h.wait_for(lambda: h.events_of("refused", 2), 10, "robot 2 to refuse it")
        assert "limits.v_max" in h.events_of("refused", 2)[-1].detail["reason"]
        await h.wait_for(lambda: h.events_of("stats", 2)[-1].t > time.time() - 1.0, 10,
                         "a fresh stats event")
        assert h.events_of("stats", 2)[-1].detail["traj_rev"] == rev
    finally:
        await h.close()


async def test_a_flood_on_one_key_costs_the_supervisor_bounded_work(tmp_path):
    h = FleetHarness("chain:3", tmp_path)
    rate, seconds = 20_000, 4.0
    try:
        await started(h)
        stale = encode(h.states[1][0])  # a real state of robot 1, long superseded
        async with Node(SessionSettings(connect=(h.seed,)), name="flood") as flood:
            flood.declare_publisher(h.keys.state(1))
            t_start = time.time()
            sent, total = 0, int(rate * seconds)
            # the whole flood is sent, paced at `rate` at most: a loaded machine only makes it
            # last longer (the test's own process is the flooder)
            while sent < total:
                # one millisecond's worth at a time, then let the event loop breathe
                for _ in range(rate // 1000):
                    flood.publish(h.keys.state(1), stale)
                    sent += 1
                await asyncio.sleep(max(0.0, t_start + sent / rate - time.time()))  # pacing
            t_end = time.time()
        await h.wait_for(lambda: len(h.states.get(3, [])) > 0 and h.states[3][-1].t > t_end + 1,
                         10, "a second of states after the flood")
    finally:
        await h.close()
    # the supervisor kept up: robot 3's states during the flood were recorded promptly
    lags = [m.log_time - m.data["t"] for m in read_recording(h.run_dir / "recording.mcap")
            if m.topic == h.keys.state(3) and t_start <= m.data["t"] <= t_end]
    assert len(lags) > 50 and max(lags) < 0.5, (len(lags), max(lags, default=None))
    rep = write_report(h.run_dir, h.sc)
    robot1 = next(r for r in rep["robots"] if r["id"] == 1)
    assert robot1["messages"]["stale_on_key"] > 100  # the flood was seen, and left out
    # what robot 1 really published while it was recorded: every sequence number the test's
    # own subscriber saw in that span (publishers may drop a state for everyone under load,
    # which the count from sequence numbers still includes)
    rows = load_run(h.run_dir, h.sc).states[1]
    seen = {s.seq for s in h.states[1] if rows[0]["t"] <= s.t <= rows[-1]["t"]}
    published = robot1["messages"]["published"]
    assert len(seen) <= published <= len(seen) + 5, (published, len(seen))


def _supervisor_errors(log: str) -> list[float]:
    """The formation errors (m) the supervisor's progress lines reported, in order."""
    out = []
    for line in log.splitlines():
        m = re.search(r"formation error max (\d+(?:\.\d+)?) cm", line)
        if m:
            out.append(float(m.group(1)) / 100.0)
    return out


async def test_a_flood_of_stale_states_does_not_move_the_supervisors_formation(tmp_path):
    """Stale copies of robot 1's state (seq 1, sent 1000 s ago) are dropped by the supervisor
    as the robots drop them: the formation error it reports stays what the robots hold."""
    h = FleetHarness("chain:3", tmp_path)
    rate, seconds = 20_000, 3.0
    try:
        await started(h)
        log = h.procs["supervisor"]
        await h.wait_for(lambda: len(_supervisor_errors(log.text())) >= 2, 20,
                         "the supervisor's formation error")
        before = len(_supervisor_errors(log.text()))
        real = h.states[1][-1]
        stale = encode(State(id=1, seq=1, t=real.t - 1000.0, pose=real.pose, vel=real.vel,
                             src=real.src, role=real.role))
        async with Node(SessionSettings(connect=(h.seed,)), name="flood") as flood:
            flood.declare_publisher(h.keys.state(1))
            t_start, sent, total = time.time(), 0, int(rate * seconds)
            while sent < total:  # paced at `rate` at most, one millisecond's worth at a time
                for _ in range(rate // 1000):
                    flood.publish(h.keys.state(1), stale)
                    sent += 1
                await asyncio.sleep(max(0.0, t_start + sent / rate - time.time()))  # pacing
        during = len(_supervisor_errors(log.text()))
        await h.wait_for(lambda: len(_supervisor_errors(log.text())) > during, 10,
                         "a progress line after the flood")
    finally:
        await h.close()
    errs = _supervisor_errors(log.text())[before:during + 1]
    assert len(errs) >= 2, errs
    assert max(errs) < 0.05, errs  # the robots hold their slots within a few cm
