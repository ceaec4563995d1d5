"""The fork server (agents/fleet/spawner.py): a large fleet's agents are forked from one process
that imported their code, re-parented to the launcher, and behave like any other agent
(real processes over real Zenoh on loopback).

Each test runs the starting side in a child process (``clusterspace run``, or a small
script): :class:`agents.fleet.spawner.Spawner` makes its caller a subreaper for good, which the test
process itself must not become."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from agents.fleet.spawner import FORK_THRESHOLD
from tests.fleet import REPO, RunFleet

integration = pytest.mark.integration

_PROBE = """
import json, os, sys
from tests.waiting import until
from pathlib import Path
from agents.fleet.spawner import Spawner, SpawnError
out, tmp = {}, Path(sys.argv[1])
with Spawner(tmp / "spawner.log") as sp:
    for name, argv in (("supervisor", ["supervisor", "--scenario", "chain:3"]),
                       ("empty", [])):
        try:
            sp.start(argv, tmp / f"{name}.log")
            out[name] = "started"
        except SpawnError as exc:
            out[name] = str(exc)
    bad = sp.start(["agent", "--scenario", "chain:3", "--id", "99"], tmp / "bad.log",
                   env={"CS_PROBE": "1"})
    out["bad_parent"] = int(open(f"/proc/{bad.pid}/status").read()
                            .split("PPid:")[1].split()[0]) == os.getpid()
    out["bad_code"] = bad.wait(30)
    comm = sp.start(["agent", "--scenario", "chain:3", "--id", "98"], tmp / "comm.log")
    # it names itself first thing after the fork (a zombie keeps its name until reaped)
    def name():
        return open(f"/proc/{comm.pid}/comm").read().strip()
    try:
        until(lambda: name() == "agent98", 20, "the agent's name")
    except TimeoutError:
        pass
    out["comm"] = name()
    comm.wait(30)
# a request given up half-way (no answer in time): the server is closed, the agent it forked
# late is killed and reaped, and no later request pairs with that late answer
import agents.fleet.spawner as spawner
def attempt(sp, what, rid):
    try:
        sp.start(["agent", "--scenario", "chain:3", "--id", rid], tmp / f"{what}.log")
        out[what] = "started"
    except SpawnError as exc:
        out[what] = str(exc)
with Spawner(tmp / "spawner2.log") as sp:
    spawner.ANSWER_TIMEOUT = 0.0
    attempt(sp, "late", "2")
    spawner.ANSWER_TIMEOUT = 10.0
    attempt(sp, "after", "3")
try:
    os.waitpid(-1, os.WNOHANG)
    out["children_left"] = True
except ChildProcessError:
    out["children_left"] = False
print(json.dumps(out))
"""


def test_the_fork_server_forks_only_agents_and_reports_their_exit(tmp_path: Path) -> None:
    """It refuses what is not an agent, naming it; a forked agent's parent is the starting
    process, which reads its exit status (a bad robot id exits 2 with the usual message in
    its own log), and its process name is agent<ID>. A request given up half-way closes the
    server and kills the agent it forked late, so no answer pairs with the wrong request."""
    res = subprocess.run([sys.executable, "-c", _PROBE, str(tmp_path)], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert "only agents are forked" in out["supervisor"] and "supervisor" in out["supervisor"]
    assert "only agents are forked" in out["empty"]
    assert out["bad_parent"] is True
    assert out["bad_code"] == 2
    assert "robot id 99 is not in robots.ids" in (tmp_path / "bad.log").read_text()
    assert out["comm"] == "agent98"
    assert "did not answer" in out["late"]
    assert "closed after a failed request" in out["after"]
    assert out["children_left"] is False  # the late agent was killed and reaped


@integration
@pytest.mark.timeout(240)
async def test_a_large_fleet_runs_forked_from_one_process(tmp_path: Path) -> None:
    """Above FORK_THRESHOLD robots ``clusterspace run`` forks its agents: it says so, each
    agent's parent is the run process, a kill drill on one is seen (its token goes, the run
    calls it a drill), and stop_fleet.sh ends the run with status 0 and a report."""
    n = FORK_THRESHOLD + 1
    h = RunFleet(f"chain:{n}", tmp_path, start_args=["--duration", "0"])
    code = None
    try:
        await h.start()
        assert h.run is not None
        await h.wait_for(h.running, 120, "the trajectory to reach every agent")
        agents = {name: pid for name, pid in h.pids.items() if name.startswith("agent")}
        assert len(agents) == n
        for name, pid in agents.items():
            status = Path(f"/proc/{pid}/status").read_text()
            assert int(status.split("PPid:")[1].split()[0]) == h.run.pid, name
        t_kill = h.kill(str(n), "KILL")
        await h.wait_for(lambda: h.changed_at(h.keys.alive(n), False, t_kill) is not None, 15,
                         f"the loss of robot {n}")
        res = h.script("stop_fleet.sh")
        assert "supervisor: exited" in res.stdout, res.stdout
        code = await h.wait_run(90)
    finally:
        await h.close()
    out = h.run_log.read_text()
    assert "processes: agents forked" in out, out[-3000:]
    assert code == 0, out[-3000:]
    assert f"agent{n}" in out and "ended by kill_agent.sh" in out, out[-3000:]
    assert "exited unexpectedly" not in out, out[-3000:]
    assert (h.run_dir / "report.md").exists()
