"""``clusterspace run`` end to end on every shipped scenario: real processes, a real recording,
and a report whose final formation error is within 5 cm of the reference simulator's."""

from __future__ import annotations

import subprocess
import sys

import pytest

from agents.scenario import scenario_names
from tests.fleet import REPO
from tests.report_schema import check_report_file

pytestmark = [pytest.mark.integration, pytest.mark.timeout(240)]

#: Seconds each shipped scenario runs in the test (the shipped duration is 60 s).
DURATION = 20


@pytest.mark.parametrize("name", scenario_names())
def test_run_matches_the_reference_simulator(tmp_path, name):
    res = subprocess.run(
        [sys.executable, "-m", "agents.cli", "run", name, "--duration", str(DURATION),
         "--runs-dir", str(tmp_path), "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=200)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    rep = check_report_file(run_dir)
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
