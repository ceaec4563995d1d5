"""``clusterspace run`` end to end on every shipped scenario: real processes, a real recording,
and a report whose final formation error is within 5 cm of the reference simulator's."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agents.core import procs
from agents.fleet.plan import ROUTER_THRESHOLD, plan_fleet
from agents.runs.markers import READY
from agents.runs.rundir import read_faults, read_pids
from agents.scenario.catalog import scenario_names
from tests.fleet import REPO, RunFleet
from tests.report_schema import check_report_file
from transport.config import SessionSettings
from transport.exceptions import ConfigError
from transport.security import ACCESS_FILE

pytestmark = pytest.mark.timeout(240)
integration = pytest.mark.integration

#: Seconds each shipped scenario runs in the test (the shipped duration is 60 s).
DURATION = 20
#: Seconds the lag run of paper_chain_faithful lasts: after the transient (0.3 of it) the
#: 21 s left hold more than one period of the sine and robot 3's ~2.6 s lag fits well
#: inside the search range (a third of them).
LAG_DURATION = 30
#: The distributed lags behind the root may differ from the simulator's by this fraction.
LAG_TOLERANCE = 0.2


def _run(tmp_path, name, duration, *extra):
    """``clusterspace run NAME --duration S [EXTRA]``; its run folder and checked report.json."""
    res = subprocess.run(
        [sys.executable, "-m", "agents.cli", "run", name, "--duration", str(duration),
         "--runs-dir", str(tmp_path), "--quiet", *extra],
        cwd=REPO, capture_output=True, text=True, timeout=200)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir() and not p.is_symlink()]
    return run_dir, check_report_file(run_dir)


@integration
@pytest.mark.parametrize("name", [n for n in scenario_names() if n != "paper_chain_faithful"])
def test_run_matches_the_reference_simulator(tmp_path, name):
    """(paper_chain_faithful runs, longer, in the lag test below.)"""
    run_dir, rep = _run(tmp_path, name, DURATION)
    assert (tmp_path / "current").resolve() == run_dir.resolve()  # runs/current points at it
    ref = rep["reference"]
    assert ref["final_error_run_m"] is not None and ref["final_error_sim_m"] is not None
    assert ref["difference_m"] <= 0.05, ref
    assert ref["within_tolerance"] is True
    assert rep["recorded_s"] >= DURATION - 1
    assert len(rep["robots"]) == rep["robots_n"]
    for r in rep["robots"]:
        assert r["messages"]["published"] > DURATION * 15  # ~20 Hz
        assert r["messages"]["rejected"] == 0
    md = (run_dir / "report.md").read_text()
    assert "**PASS**" in md and "| id | depth | leader |" in md
    for png in ("paths.png", "error.png", "lag.png"):
        assert (run_dir / png).stat().st_size > 1000

    # the report can be rebuilt from the recording alone, with the same numbers
    (run_dir / "report.json").unlink()
    res = subprocess.run([sys.executable, "-m", "agents.cli", "report", str(run_dir)],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    again = check_report_file(run_dir)
    assert again["robots"] == rep["robots"]
    assert again["reference"]["difference_m"] == ref["difference_m"]


@integration
def test_a_secure_fleet_of_ros2_robots_matches_the_reference_simulator(tmp_path):
    """``paper_chain_ros2 --secure``: the stand-ins run as their ``base<ID>`` identities behind
    the router's rules, and the fleet still holds its formation to a complete report."""
    run_dir, rep = _run(tmp_path, "paper_chain_ros2", DURATION, "--secure")
    ref = rep["reference"]
    assert ref["final_error_run_m"] is not None and ref["difference_m"] <= 0.05, ref
    assert rep["recorded_s"] >= DURATION - 1
    assert all(r["messages"]["published"] > DURATION * 15 for r in rep["robots"])
    rules = (run_dir / ACCESS_FILE).read_text()
    assert json.loads(rules.split("\n", 1)[1])["access_control"]["default_permission"] == "deny"
    assert "base2" in rules  # the stand-ins' own identities have rules
    assert {p.name for p in (run_dir / "keys").iterdir()} >= {"base1.pem", "robot1.pem"}


@integration
def test_faithful_chain_run_shows_the_simulators_lag_growth(tmp_path):
    """Fig. 10 as the paper ran it, as real agents: position-only followers sensing their
    leader at 10 Hz, 0.3 s old. Robot 2 trails robot 1 by over half a second, robot 3 trails
    it by more than that, and both lags behind the root are the reference simulator's within
    20% (and near the first-order value)."""
    run_dir, rep = _run(tmp_path, "paper_chain_faithful", LAG_DURATION)
    k = rep["follower_knowledge"]
    assert (k["feedforward"], k["sensing_rate_hz"], k["sensing_delay_s"]) == ("none", 10.0, 0.3)
    assert k["psi_direction"] == "follower_to_leader"
    r1, r2, r3 = sorted(rep["robots"], key=lambda r: r["depth"])
    assert (r1["id"], r2["id"], r3["id"]) == (1, 2, 3)
    for r in (r2, r3):
        assert r["motion_lag_behind_root_s"] is not None, r
        assert not r["motion_lag_behind_root_at_edge"] and not r["motion_lag_at_edge"], r
    run2, run3 = r2["motion_lag_behind_root_s"], r3["motion_lag_behind_root_s"]
    assert run2 > 0.5
    assert run3 > run2 + 0.5  # the lag grows with depth
    for r in (r2, r3):
        sim = r["motion_lag_behind_root_reference_s"]
        assert sim is not None
        assert abs(r["motion_lag_behind_root_s"] - sim) <= LAG_TOLERANCE * sim, (r, sim)
        first = r["motion_lag_behind_root_first_order_s"]
        assert abs(r["motion_lag_behind_root_s"] - first) <= LAG_TOLERANCE * first, (r, first)
    assert r3["motion_lag_behind_root_reference_s"] > r2["motion_lag_behind_root_reference_s"]
    ref = rep["reference"]
    assert ref["within_tolerance"] is True, ref
    md = (run_dir / "report.md").read_text()
    assert "## Motion lag along the tree" in md and "atan(omega/kp)/omega + a" in md
    assert "no velocity fed forward" in md
    assert (run_dir / "paths.png").stat().st_size > 1000


# --------------------------------------------------------------------- topology and flags
def test_topology_follows_the_fleet_size_and_the_flags():
    base = SessionSettings(lease_ms=700)
    small = plan_fleet(ROUTER_THRESHOLD, base)
    assert small.topology == "peer" and small.router is None
    assert small.seed.listen == (small.endpoint,) and small.endpoint.endswith(tuple("0123456789"))
    assert not small.endpoint.endswith(":0")  # a concrete port others can join
    assert small.member.connect == (small.endpoint,) and small.member.mode == "peer"
    assert small.join == ["--connect", small.endpoint]
    big = plan_fleet(ROUTER_THRESHOLD + 1, base)
    assert big.topology == "router" and big.router is not None
    assert f"{ROUTER_THRESHOLD + 1} robots" in big.reason
    assert big.router.mode == "router" and big.router.listen == (big.endpoint,)
    assert big.seed == big.member
    assert big.member.mode == "client" and big.member.connect == (big.endpoint,)
    assert big.member.listen == () and big.member.lease_ms == 700
    assert plan_fleet(100, base, "peer").topology == "peer"
    assert plan_fleet(2, base, "router").topology == "router"
    fixed = plan_fleet(3, SessionSettings(listen=("tcp/127.0.0.1:7999",)))
    assert fixed.endpoint == "tcp/127.0.0.1:7999"
    # every process a client of someone else's router: no router of our own
    ext = plan_fleet(3, SessionSettings(mode="client", connect=("tcp/127.0.0.1:7447",)))
    assert ext.topology == "router" and ext.router is None
    assert ext.member.to_argv()[:4] == ["--mode", "client", "--connect", "tcp/127.0.0.1:7447"]
    assert ext.join == ["--mode", "client", "--connect", "tcp/127.0.0.1:7447"]
    with pytest.raises(ConfigError, match="--mode router"):
        plan_fleet(3, SessionSettings(mode="router"))
    with pytest.raises(ConfigError, match="--connect"):
        plan_fleet(3, SessionSettings(mode="client"))
    with pytest.raises(ConfigError, match="--peer"):
        plan_fleet(3, SessionSettings(mode="client", connect=("tcp/127.0.0.1:1",)), "peer")


@integration
async def test_run_through_its_own_router(tmp_path):
    """``run --router``: a router process, every other process its client, pids.json says so;
    the run finishes by itself and stops the router last."""
    h = RunFleet("chain:3", tmp_path, start_args=["--router", "--duration", "6"])
    try:
        await _router_run(h)
    finally:
        await h.close()
    out = h.run_log.read_text()
    assert "topology: Zenoh router" in out and "--router given" in out, out
    assert "finished: the supervisor's finished event" in out, out
    assert (h.run_dir / "report.md").exists()
    assert "killed after the grace period" not in out, out


def _started_at(pid: int) -> float:
    """When a running process started (Unix s, to the kernel's clock tick)."""
    uptime, now = float(Path("/proc/uptime").read_text().split()[0]), time.time()
    ticks = int(Path(f"/proc/{pid}/stat").read_text().rsplit(") ", 1)[1].split()[19])
    return now - uptime + ticks / os.sysconf("SC_CLK_TCK")


async def _router_run(h: RunFleet) -> None:
    await h.start()
    rec = read_pids(h.run_dir)
    assert rec.topology == "router" and next(iter(rec.procs)) == "router"
    assert rec.join == ["--mode", "client", "--connect", rec.endpoint]
    for name, entry in rec.procs.items():
        if name != "router":
            i = entry.cmd.index("--mode")
            assert entry.cmd[i + 1] == "client" and rec.endpoint in entry.cmd, entry.cmd
    await h.wait_for(h.running, 60, "the trajectory to reach every agent")
    # the agents of a fleet with a router start once the supervisor listens
    ready = float((h.run_dir / READY).read_text())
    agents = [e.pid for name, e in rec.procs.items() if name.startswith("agent")]
    assert agents and all(_started_at(pid) >= ready - 0.02 for pid in agents), ready
    router = rec.procs["router"].pid
    assert procs.alive(router)
    assert await h.wait_run(120) == 0, h.run_log.read_text()[-3000:]
    assert not procs.alive(router)


@integration
async def test_launch_scripts_drive_a_folder_from_clusterspace_run(tmp_path):
    """kill_agent.sh, restart_agent.sh and stop_fleet.sh on a ``clusterspace run`` folder
    (which once failed with KeyError: 'procs'); the kill is a drill, not a failure."""
    h = RunFleet("chain:3", tmp_path, start_args=["--duration", "0"])
    try:
        await h.start()
        await h.wait_for(h.running, 60, "the trajectory to reach every agent")
        t_kill = h.kill("2", "KILL")
        await h.wait_for(lambda: h.changed_at(h.keys.alive(2), False, t_kill) is not None, 10,
                         "the loss of robot 2")
        await h.wait_for(lambda: any(e.detail.get("new_leader") == 1 and e.t >= t_kill
                                     for e in h.events_of("repair", 3)), 10,
                         "robot 3 to follow robot 1")
        t_back = time.time()
        h.restart("2")
        assert h.pids["agent2"] != read_faults(h.run_dir)[0].pid
        await h.wait_for(lambda: any(e.t >= t_back for e in h.events_of("rejoined", 2)), 45,
                         "robot 2 to rejoin")
        res = h.script("stop_fleet.sh")
        assert "supervisor: exited" in res.stdout and "report: " in res.stdout, res.stdout
        code = await h.wait_run(60)
    finally:
        await h.close()
    out = h.run_log.read_text()
    assert code == 0, out[-3000:]
    assert "agent2" in out and "ended by kill_agent.sh" in out, out[-3000:]
    assert "the supervisor exited" in out, out[-3000:]
    assert [f.signal for f in read_faults(h.run_dir)] == ["KILL", "RESTART"]
    assert not any(procs.alive(p) for p in h.pids.values())
    assert (h.run_dir / "report.md").exists()
