"""Reports of synthetic recordings: checked against docs/report.schema.json, with known lags,
hop latencies, hop timings and clock offsets written into the recording, and the lag range's
edge said."""

from __future__ import annotations

import json
import subprocess
import sys
from copy import deepcopy
from pathlib import Path
from typing import Any

import pytest

from agents.runs.markdown import render_markdown
from agents.runs.markers import STOPPING
from agents.runs.recorder import Recorder
from agents.runs.report import build_report, write_report
from agents.runs.runrecord import load_run
from agents.runs.topics import LIVELINESS_TOPIC, SUPERVISOR_TOPIC
from agents.scenario.catalog import parse_scenario_text
from agents.scenario.spec import Scenario
from tests.report_schema import SCHEMA_PATH, check_report_file, report_errors
from transport.keys import FleetKeys

REPO = Path(__file__).resolve().parents[1]
EPOCH = 1_754_000_000.0
HZ = 20.0
#: Each hop adds this much (s) between a leader's state and the follower's.
HOP = 0.010
#: Motion delay (s) of each follower behind its leader.
LAG = {1: 0.0, 2: 4.0, 3: 2.0}

TOML = """
name = "synthetic_chain"
description = "chain 1 -> 2 -> 3, each follower 2 m north of its leader"
duration = {duration}
[definition]
type = "lead_follower"
parents = {{ "2" = 1, "3" = 2 }}
bearing = "global"
[robots]
ids = [1, 2, 3]
model = "holonomic"
[shape]
d2 = 2.0
psi2 = 1.5707963267948966
d3 = 2.0
psi3 = 1.5707963267948966
[trajectory]
type = "sine"
speed = 0.3
amplitude = 2.0
period = 40.0
"""


def _scenario(duration: float) -> Scenario:
    return parse_scenario_text(TOML.format(duration=duration), "synthetic")


def _record(run_dir: Path, sc: Scenario, clock: dict[int, float]) -> None:
    """A recording of a fleet that moves exactly as :data:`LAG` says.

    Robot ``rid``'s clock is ``clock[rid]`` s ahead of the supervisor's: its state and
    pong timestamps are on that clock. Follower states are sent :data:`HOP` after the
    leader state they use (so information age is HOP times depth).
    """
    keys = FleetKeys(sc.fleet)
    t0 = EPOCH
    run_dir.mkdir(parents=True, exist_ok=True)
    delay = {1: 0.0, 2: LAG[2], 3: LAG[2] + LAG[3]}
    north = {1: 0.0, 2: 2.0, 3: 4.0}
    with Recorder(run_dir / "recording.mcap", profile="clusterspace") as rec:
        rec.add_metadata("scenario", {"ref": "", "source": "synthetic",
                                      "toml": TOML.format(duration=sc.duration),
                                      "fleet": sc.fleet, "kinds": ""})
        for topic in (keys.trajectory, LIVELINESS_TOPIC, SUPERVISOR_TOPIC,
                      *(keys.state(r) for r in sc.ids), *(keys.robot_events(r) for r in sc.ids)):
            rec.add_channel(topic, "synthetic", {"type": "object"})
        for rid in sc.ids:
            rec.write(LIVELINESS_TOPIC, {"key": keys.alive(rid), "robot": rid, "alive": True,
                                         "t": t0 - 1.0}, log_time=t0 - 1.0)
        rec.write(keys.trajectory, {"rev": 1, "t0": t0, "spec": sc.trajectory.to_spec()},
                  log_time=t0 - 0.5)
        steps = int(sc.duration * HZ)
        for k in range(steps):
            for depth, rid in enumerate(sc.ids):
                true = t0 + k / HZ + depth * HOP
                ref, _ = sc.trajectory.sample(k / HZ - delay[rid])
                pose = [float(ref[0]), float(ref[1]) + north[rid], 0.0]
                src = None if rid == 1 else {"leader": rid - 1, "leader_seq": k,
                                             "origin": t0 + k / HZ + clock[1]}
                rec.write(keys.state(rid), {
                    "id": rid, "seq": k, "t": true + clock[rid], "pose": pose,
                    "vel": [0.0, 0.0, 0.0], "src": src,
                    "role": "leader" if rid == 1 else "follower"}, log_time=true + 0.002)
            if k % 40 == 5:  # a clock probe every 2 s, 1 ms each way
                for rid in sc.ids:
                    t1 = t0 + k / HZ
                    t2 = t1 + 0.001 + clock[rid]
                    t3 = t2 + 0.0002
                    rec.write(keys.robot_events(rid), {"t": t3, "what": "pong", "robot": rid,
                                            "detail": {"t1": t1, "t2": t2, "t3": t3}},
                              log_time=t3 - clock[rid] + 0.001)
        rec.write(keys.robot_events(3), {"t": t0 + 10.0, "what": "repaired", "robot": 3,
                                "detail": {"detect_ms": 12.5, "leader": 1}}, log_time=t0 + 10)
        end = t0 + sc.duration
        # robot 2's hop: 4 ms of transport (read across the clocks) and 6 ms of compute
        hop = {"1": {"steps": steps, "transport_s": steps * (0.004 + clock[2] - clock[1]),
                     "compute_s": steps * 0.006, "hold_s": 0.0}}
        for rid in sc.ids[:2]:  # robot 3 never reports stats: its counts are unknown
            rec.write(keys.robot_events(rid), {"t": end, "what": "stats", "robot": rid, "detail": {
                "role": "leader" if rid == 1 else "follower", "sent": steps,
                "received": 0 if rid == 1 else steps, "rejected": 0,
                "rejected_by_reason": {}, "dropped_link": 0,
                "hop_timing": {} if rid == 1 else hop}}, log_time=end)
        rec.write(SUPERVISOR_TOPIC, {"what": "finished", "detail": {"t": end}}, log_time=end)


@pytest.fixture(scope="module")
def skewed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """A 40 s run whose robot 2 clock is 1.5 s ahead and robot 3's 0.8 s behind."""
    run_dir = tmp_path_factory.mktemp("skewed")
    sc = _scenario(40.0)
    _record(run_dir, sc, {1: 0.0, 2: 1.5, 3: -0.8})
    write_report(run_dir, sc)
    return run_dir, check_report_file(run_dir)


def test_the_schema_is_a_valid_draft_2020_12_schema() -> None:
    from jsonschema import Draft202012Validator

    schema = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    Draft202012Validator.check_schema(schema)


def test_clock_offsets_are_removed_from_latencies(skewed: tuple[Path, dict[str, Any]]) -> None:
    _, rep = skewed
    offs = rep["clock_offsets"]
    assert offs["1"]["offset_ms"] == pytest.approx(0.0, abs=0.01)
    assert offs["2"]["offset_ms"] == pytest.approx(1500.0, abs=0.01)  # ahead: positive
    assert offs["3"]["offset_ms"] == pytest.approx(-800.0, abs=0.01)  # behind: negative
    r1, r2, r3 = rep["robots"]
    assert r2["hop_latency_ms"]["p50"] == pytest.approx(HOP * 1000.0, abs=0.01)
    assert r3["hop_latency_ms"]["p50"] == pytest.approx(HOP * 1000.0, abs=0.01)
    assert r2["info_age_ms"]["p50"] == pytest.approx(HOP * 1000.0, abs=0.01)
    assert r3["info_age_ms"]["p50"] == pytest.approx(2 * HOP * 1000.0, abs=0.01)
    assert r1["info_age_ms"]["p50"] == 0.0
    assert [r["leader"] for r in rep["robots"]] == [None, 1, 2]
    assert r3["messages"]["sent"] is None and r2["messages"]["sent"] == 800
    (repair,) = [e for e in rep["events"] if e["kind"] == "repaired"]
    assert repair["detection_ms"] == 12.5 and repair["t"] == pytest.approx(10.0)


def test_the_lag_budget_splits_the_hop_and_leaves_the_rest_unexplained(
        skewed: tuple[Path, dict[str, Any]]) -> None:
    """Robot 2's stats split its 10 ms hop into 4 ms of transport (robot 2's clock 1.5 s
    ahead) and 6 ms of compute; its path trails by 4 s, which no part explains (a leader
    velocity fed forward: no law lag). Robot 3 reports no stats: its parts are unknown."""
    _, rep = skewed
    r1, r2, r3 = rep["robots"]
    assert r1["lag_budget"] is None
    b2, b3 = r2["lag_budget"], r3["lag_budget"]
    assert b2["transport_s"] == pytest.approx(0.004, abs=1e-5)
    assert b2["compute_s"] == pytest.approx(0.006) and b2["sensing_s"] == 0.0
    assert b2["control_law_s"] == 0.0 and b2["sensing_predicted_s"] == 0.0
    assert b2["sum_s"] == pytest.approx(HOP, abs=1e-5)
    assert b2["age_s"] == pytest.approx(HOP, abs=1e-5)
    assert b2["unexplained_s"] == pytest.approx(LAG[2] - HOP, abs=0.05)
    assert b2["within_target"] is False and b2["steps"] == 800
    assert b3["transport_s"] is None and b3["sum_s"] is None and b3["within_target"] is None
    assert b3["age_s"] == pytest.approx(HOP, abs=1e-5)
    md = (skewed[0] / "report.md").read_text(encoding="utf-8")
    assert "## Lag budget per hop (ms)" in md and "| 2 | 1 | 1 | 4.0 | 6.0 |" in md
    assert "Robots 3: the recording's stats carry no hop timing" in md


def test_lags_of_4_and_6_s_are_measured_not_clipped(tmp_path: Path) -> None:
    sc = _scenario(40.0)  # settled part 28 s: lags searched over +- 9.3 s
    _record(tmp_path, sc, {1: 0.0, 2: 0.0, 3: 0.0})
    rep = build_report(load_run(tmp_path, sc), with_reference=False)
    r1, r2, r3 = rep["robots"]
    assert r2["motion_lag_s"] == pytest.approx(4.0, abs=0.05)
    assert r3["motion_lag_s"] == pytest.approx(2.0, abs=0.05)
    assert r3["motion_lag_behind_root_s"] == pytest.approx(6.0, abs=0.05)
    assert r1["motion_lag_s"] == pytest.approx(0.0, abs=0.05)  # the root: behind the reference
    for r in rep["robots"]:
        assert r["motion_lag_range_s"] == pytest.approx(28.0 / 3, abs=0.1)
        assert not r["motion_lag_at_edge"] and not r["motion_lag_behind_root_at_edge"]
        assert r["motion_lag_window_s"] == pytest.approx(28.0, abs=0.2)
        assert r["motion_lag_short"] is None and r["motion_lag_behind_root_short"] is None
    for r, key, true in ((r2, "motion_lag", 4.0), (r3, "motion_lag", 2.0),
                         (r3, "motion_lag_behind_root", 6.0)):
        low, high = r[key + "_ci_s"]
        assert low <= r[key + "_s"] <= high and high - low < 0.1
        assert low - 0.05 <= true <= high + 0.05  # the paths are interpolated at 20 Hz
    assert r1["motion_lag_behind_root_ci_s"] is None  # the root: no lag behind itself
    md = render_markdown(rep)
    low, high = r3["motion_lag_behind_root_ci_s"]
    assert f"[{low:.3f}, {high:.3f}]" in md and "(short)" not in md


def test_motion_lags_are_measured_on_the_supervisors_clock(
        skewed: tuple[Path, dict[str, Any]]) -> None:
    """Robot 2's clock is 1.5 s ahead and robot 3's 0.8 s behind: read on their own clocks,
    the paths would put robot 2 5.5 s behind robot 1 and robot 3 -0.3 s behind robot 2."""
    _, rep = skewed
    _, r2, r3 = rep["robots"]
    assert r2["motion_lag_s"] == pytest.approx(4.0, abs=0.05)
    assert r3["motion_lag_s"] == pytest.approx(2.0, abs=0.05)
    assert r3["motion_lag_behind_root_s"] == pytest.approx(6.0, abs=0.05)


def test_a_lag_at_the_edge_of_the_range_is_flagged_and_said(tmp_path: Path) -> None:
    sc = _scenario(20.0)  # settled part 14 s: +- 4.67 s, so 6 s behind the root is beyond
    _record(tmp_path, sc, {1: 0.0, 2: 0.0, 3: 0.0})
    write_report(tmp_path, sc)
    rep = check_report_file(tmp_path)
    _, r2, r3 = rep["robots"]
    assert r2["motion_lag_s"] == pytest.approx(4.0, abs=0.05) and not r2["motion_lag_at_edge"]
    assert r3["motion_lag_behind_root_at_edge"] is True
    rng = r3["motion_lag_behind_root_range_s"]
    assert rng == pytest.approx(14.0 / 3, abs=0.1)
    assert r3["motion_lag_behind_root_s"] == pytest.approx(rng, abs=0.06)
    assert "edge of the range" in r3["motion_lag_behind_root_short"]
    assert r2["motion_lag_short"] is None
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert "**Motion lag at the edge of its search range**" in md
    assert "robot 3 (behind the root" in md and "(edge)" in md
    assert "robot 2 (behind" not in md


def test_the_report_rebuilds_from_the_recording_alone(
        skewed: tuple[Path, dict[str, Any]], tmp_path: Path) -> None:
    run_dir, rep = skewed
    copy = tmp_path / "copy"
    copy.mkdir()
    (copy / "recording.mcap").write_bytes((run_dir / "recording.mcap").read_bytes())
    res = subprocess.run([sys.executable, "-m", "agents.cli", "report", str(copy)],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    again = check_report_file(copy)
    assert again["robots"] == rep["robots"]
    assert again["clock_offsets"] == rep["clock_offsets"]


@pytest.mark.parametrize("breakage", [
    lambda r: r.pop("robots"),
    lambda r: r["robots"][0].pop("motion_lag_at_edge"),
    lambda r: r["robots"][0].__setitem__("motion_lag_at_edge", "no"),
    lambda r: r["robots"][1]["hop_latency_ms"].__setitem__("p50", "8 ms"),
    lambda r: r["clock_offsets"].__setitem__("robot2", r["clock_offsets"]["2"]),
    lambda r: r.__setitem__("control_mode", "sometimes"),
    lambda r: r.__setitem__("unknown_key", 1),
    lambda r: r["reference"].pop("within_tolerance"),
    lambda r: r["robots"][1].pop("lag_budget"),
    lambda r: r["robots"][1]["lag_budget"].pop("unexplained_s"),
    lambda r: r["robots"][1]["lag_budget"].__setitem__("sum_s", "10 ms"),
    lambda r: r["robots"][1]["lag_budget"].__setitem__("extra_s", 0.0),
])
def test_the_schema_rejects_a_broken_report(skewed: tuple[Path, dict[str, Any]],
                                            breakage: Any) -> None:
    _, rep = skewed
    assert report_errors(rep) == []
    broken = deepcopy(rep)
    breakage(broken)
    assert report_errors(broken)


def test_importing_the_report_does_not_import_matplotlib() -> None:
    code = ("import sys, agents.runs.report, agents.runs.plots, agents.runs.markdown, "
            "agents.runs.metrics; "
            "print('matplotlib' in sys.modules)")
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "False"


def test_metrics_do_no_file_io() -> None:
    import agents.runs.metrics as metrics

    src = Path(metrics.__file__).read_text(encoding="utf-8")
    for word in ("open(", "Path", "read_text", "write_text", "import os", "recording"):
        assert word not in src.split('"""', 2)[2], word


def test_the_report_ends_where_the_fleet_was_asked_to_stop(tmp_path: Path) -> None:
    """A fleet stopped by stop_fleet.sh stops robot by robot; what they do then is not the
    formation. The report's window ends at the stop request (``stop.requested``)."""
    sc = _scenario(40.0)
    _record(tmp_path, sc, {1: 0.0, 2: 0.0, 3: 0.0})
    whole = build_report(load_run(tmp_path, sc), with_reference=False)
    (tmp_path / STOPPING).write_text(f"{EPOCH + 30.0:.3f}\n")
    cut = build_report(load_run(tmp_path, sc), with_reference=False)
    assert whole["recorded_s"] > 35.0
    assert cut["recorded_s"] == pytest.approx(30.0, abs=0.1)
    (tmp_path / STOPPING).write_text("soon\n")
    with pytest.raises(ValueError, match=r"stop\.requested: not a time"):
        build_report(load_run(tmp_path, sc), with_reference=False)
