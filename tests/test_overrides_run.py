"""A generated chain with command-line overrides runs end to end, and every process of it
resolves the same overridden scenario (issue 25 item 4)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from agents.runs.rundir import read_pids
from agents.scenario.catalog import resolve_scenario
from tests.fleet import REPO
from tests.report_schema import check_report_file

pytestmark = [pytest.mark.timeout(200), pytest.mark.integration]

REF = "chain:4?follower.feedforward=none&sensing.delay=0.2&gains.kp=2"


def test_a_generated_chain_with_overrides_runs_and_its_processes_agree(tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "agents.cli", "run", "chain:4", "--feedforward", "none",
         "--sensing-delay", "0.2", "--set", "gains.kp=2", "--duration", "8",
         "--runs-dir", str(tmp_path), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir() and not p.is_symlink()]
    # every process was started with the one reference that carries the overrides
    rec = read_pids(run_dir)
    assert rec.scenario == REF
    refs = {name: e.cmd[e.cmd.index("--scenario") + 1] for name, e in rec.procs.items()
            if "--scenario" in e.cmd}
    assert set(refs) >= {"supervisor", "agent1", "agent2", "agent3", "agent4"}, refs
    assert set(refs.values()) == {REF}
    sc = resolve_scenario(REF)
    assert (sc.knowledge.feedforward, sc.knowledge.delay, sc.gains.kp) == ("none", 0.2, 2.0)
    # the report resolved it again from the recording's metadata
    rep = check_report_file(run_dir)
    know = rep["follower_knowledge"]
    assert know["feedforward"] == "none" and know["sensing_delay_s"] == 0.2
    # and the agents ran it: each follower used leader states at least 0.2 s old. The report
    # puts each process's stamps on one clock by an estimated offset, which on one host is
    # off by tens of microseconds (CI once saw 199.98 ms), so allow 1 ms of it; without the
    # delay the hop is ~10-50 ms, far below.
    followers = [r for r in rep["robots"] if r["depth"] > 0]
    assert len(followers) == 3
    for r in followers:
        assert r["hop_latency_ms"]["p50"] >= 199.0, r["hop_latency_ms"]
