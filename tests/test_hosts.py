"""Fleets across three hosts (network namespaces joined by veth links on a bridge, a Zenoh router
per host) with network faults, through ``clusterspace hosts`` (agents/fleet/drill.py): real
namespaces, real nftables, real libfaketime, real Zenoh, real processes.

One chain drill is shared by most tests (one setup, about 45 s): ``chain:6`` with robots
1, 4 on host A (with the supervisor), 2, 5 on B, 3, 6 on C, so every edge crosses hosts; host
C's clock runs 0.25 s ahead; C is partitioned for 4 s, then B's link loses 20% of its packets
for 5 s, then B's router is killed and restarted 1 s later. A potential-field drill has its
centre robot cut off, with one router on host A that every process is a client of and the
kernel's default TCP settings (the chain drill sets a 10 ms minimum retransmission timeout).
Each test asserts on the run folder: the recording, ``faults.jsonl``, the report and the
drill's ``drill.json``.

A machine that cannot build namespaces (no root, no iproute2 or nftables) fails these tests
with the reason; they are not skipped.
"""

from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from agents.fleet.faultspec import check_overlaps, parse_clock, parse_fault
from agents.fleet.netns import NetnsError, check_tools
from agents.runs.rundir import read_faults
from agents.scenario.errors import ScenarioError
from tests.fleet import REPO
from tests.report_schema import check_report_file

pytestmark = [pytest.mark.integration, pytest.mark.timeout(400)]

CHAIN_FAULTS = ["partition:C@3+4", "loss:B:20@15+5", "router:B@22+1"]
SHIFT = 0.25


def _drill(tmp: Path, scenario: str, faults: list[str], duration: float,
           clock: list[str] | None = None, flags: tuple[str, ...] = (),
           ) -> tuple[Path, dict[str, Any]]:
    try:
        check_tools(clock=bool(clock))
    except NetnsError as exc:
        pytest.fail(f"the multi-host harness cannot run on this machine: {exc}")
    args = [sys.executable, "-m", "agents.cli", "hosts", scenario, "--duration",
            str(duration), "--runs-dir", str(tmp), "--quiet"]
    for f in faults:
        args += ["--fault", f]
    for c in clock or []:
        args += ["--clock", c]
    args += flags
    res = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=300,
                         env={"PYTHONPATH": str(REPO), "PATH": "/usr/sbin:/usr/bin:/sbin:/bin"})
    run_dir = (tmp / "current").resolve()
    assert res.returncode == 0, f"clusterspace hosts failed ({res.returncode}):\n" \
        f"{res.stdout}\n{res.stderr}"
    d = json.loads((run_dir / "drill.json").read_text())
    # nothing is left behind: none of this run's namespaces (and so links, nft tables)
    left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    names = {ln.split()[0] for ln in left.splitlines() if ln.strip()}
    assert len(d["namespaces"]) == 4 and not names & set(d["namespaces"]), (names, d)
    return run_dir, d


@pytest.fixture(scope="module")
def chain(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    return _drill(tmp_path_factory.mktemp("chain"), "chain:6", CHAIN_FAULTS, 31.0,
                  [f"C=+{SHIFT}"])


def _fault(d: dict[str, Any], kind: str) -> dict[str, Any]:
    return next(f for f in d["faults"] if f["kind"] == kind)


def _report(run_dir: Path) -> dict[str, Any]:
    return json.loads((run_dir / "report.json").read_text())


def _events(run_dir: Path, what: str) -> list[dict[str, Any]]:
    from agents.runs.runrecord import load_run

    return [e for e in load_run(run_dir).events if e["what"] == what]


_HALT_LINE = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),(\d{3}) \S+ WARNING \S+ halt \((\w+)\)")


def _logged_halts(log: Path, start: float, end: float) -> list[tuple[str, float]]:
    """(reason, time) of the halts a robot's log shows between ``start`` and ``end`` (s since
    the epoch, the robot's own clock, as its events carry)."""
    out = []
    for line in log.read_text().splitlines():
        m = _HALT_LINE.match(line)
        if m:
            t = time.mktime(time.strptime(m[1], "%Y-%m-%d %H:%M:%S")) + int(m[2]) / 1000.0
            if start <= t <= end:
                out.append((m[3], t))
    return out


def test_chain_across_three_hosts_holds_its_formation(chain: tuple[Path, dict[str, Any]]):
    run_dir, d = chain
    assert d["hosts"] == {"A": [1, 4], "B": [2, 5], "C": [3, 6]}
    # the harness's TCP settings, read back from each host's kernel
    assert d["tcp"] == {h: {"rto_min": "10ms", "thin_linear_timeouts": True} for h in "ABC"}, d
    before = _fault(d, "none")
    assert before["peak_error_m"] is not None and before["peak_error_m"] < 0.10, before
    # every agent and the supervisor ran to the end and stopped cleanly
    assert all(e["outcome"] == "exited" and e["code"] == 0 for n, e in d["exits"].items()
               if not n.startswith("router")), d["exits"]
    rec = json.loads((run_dir / "pids.json").read_text())
    cmds = {n: p["cmd"] for n, p in rec["procs"].items()}
    assert cmds["agent3"][:3] == ["ip", "netns", "exec"] and cmds["agent3"][3].endswith("-C")


def test_partition_and_heal(chain: tuple[Path, dict[str, Any]]):
    run_dir, d = chain
    f = _fault(d, "partition")
    # the rest of the fleet notices when the leases expire and repairs around C
    assert f["detect_s"] is not None and f["detect_s"] < 1.0, f
    assert f["repair_s"] is not None and f["repair_s"] < 1.2, f
    t0, t1 = f["t_start"], f["t_end"]
    repairs = [e for e in _events(run_dir, "repair") if t0 <= e["recv"] <= t1]
    assert any(e["robot"] == 4 and e["detail"]["new_leader"] == 2 for e in repairs), repairs
    # robot 4 (on A) heard nothing fresh from its leader 3 and said so before the lease expired
    halts = [e for e in _events(run_dir, "halt") if t0 <= e["recv"] <= t1]
    assert any(e["robot"] == 4 and e["detail"]["reason"] == "stale_leader" for e in halts)
    # the cut-off followers halted; what they said while cut off is delivered after the
    # heal, with its own times: every halt their logs show is in the recording
    halted = [e for e in _events(run_dir, "halt") if e["robot"] in (3, 6)]
    for rid in (3, 6):
        logged = _logged_halts(run_dir / "logs" / f"agent{rid}.log", t0 - 2.0, t1 + 2.0)
        assert logged, f"agent{rid} logged no halt during the partition"
        for reason, t_log in logged:
            assert any(e["robot"] == rid and e["detail"].get("reason") == reason
                       and abs(float(e["t"]) - t_log) < 0.05 for e in halted), \
                (rid, reason, t_log, halted)
    # ... and braked to rest where they were instead of driving on stale data
    from agents.runs.runrecord import load_run

    data = load_run(run_dir)
    for rid in (3, 6):
        rows = data.states[rid]
        last = max((r for r in rows if r["recv"] <= t0), key=lambda r: r["recv"])
        nxt = min((r for r in rows if r["recv"] > t1), key=lambda r: r["recv"])
        gap = math.hypot(nxt["pose"][0] - last["pose"][0], nxt["pose"][1] - last["pose"][1])
        v = math.hypot(*last["vel"][:2])
        # 0.5 s on its last command, then braking (a_max 1 m/s^2 by default): well under
        # the 1.2 m the fleet drove during the 4 s partition
        assert gap < v * 0.6 + v * v / 2.0 + 0.05, (rid, gap, v)
        # back through the rejoin protocol (its first state heard after the heal may already
        # be moving towards its slot: the gap above is what shows it did not drive on)
        assert nxt["role"] == "rejoining", nxt
    # they rejoin and the repair is undone; nobody was restarted
    assert f["rejoin_s"] is not None, f
    rejoined = {e["robot"] for e in _events(run_dir, "rejoined") if e["recv"] > t1}
    assert {3, 6} <= rejoined
    undo = [e for e in _events(run_dir, "repair") if e["recv"] > t1 and e["robot"] == 4]
    assert any(e["detail"]["new_leader"] == 3 for e in undo), undo
    assert f["final_error_m"] is not None and f["final_error_m"] < 0.05, f
    faults = [x for x in read_faults(run_dir) if x.signal in ("PARTITION", "HEAL")
              and x.host == "C"]
    assert {(x.signal, x.robot) for x in faults} == {
        ("PARTITION", 3), ("PARTITION", 6), ("HEAL", 3), ("HEAL", 6)}
    kinds = {e["kind"] for e in _report(run_dir)["events"]}
    assert {"fault:PARTITION", "fault:HEAL", "fault:LOSS", "fault:CLOCK"} <= kinds
    # the report's fault timeline: a row per fault, with the numbers the drill measured
    rep = check_report_file(run_dir)
    rows = rep["fault_timeline"]
    assert [r["fault"] for r in rows] == ["partition C", "loss 20% on B", "router B killed"]
    assert rows[0]["robots"] == [3, 6] and rows[0]["detect_s"] == f["detect_s"], rows[0]
    assert rows[0]["resume_s"] == f["resume_s"] and rows[0]["formed_s"] == f["formed_s"]
    md = (run_dir / "report.md").read_text()
    assert "## Fault timeline" in md and "| partition C | 3, 6 |" in md, md[-3000:]


def test_loss_on_one_link_holds_within_10_cm(chain: tuple[Path, dict[str, Any]]):
    run_dir, d = chain
    f = _fault(d, "loss")
    assert f["peak_error_m"] is not None and f["peak_error_m"] < 0.10, f
    assert f["detect_s"] is None, f"a lossy link must not look like a lost robot: {f}"
    heal = next(x for x in read_faults(run_dir) if x.signal == "HEAL" and x.host == "B")
    dropped = int(heal.detail.split("(")[1].split()[0])
    assert dropped > 50, heal  # the loss was real


def test_router_restart(chain: tuple[Path, dict[str, Any]]):
    run_dir, d = chain
    f = _fault(d, "router")
    assert f["detect_s"] is not None and f["detect_s"] < 1.0, f
    # the clients reconnected to the restarted router and the fleet resumed within 3 s
    assert f["resume_s"] is not None and f["resume_s"] < 3.0, f
    assert f["rejoin_s"] is not None, f
    assert f["final_error_m"] is not None and f["final_error_m"] < 0.05, f
    kinds = [(x.signal, x.process) for x in read_faults(run_dir)]
    assert ("KILL", "routerB") in kinds and ("RESTART", "routerB") in kinds


def test_clock_shift(chain: tuple[Path, dict[str, Any]]):
    run_dir, _ = chain
    rep = _report(run_dir)
    offsets = {int(k): v["offset_ms"] for k, v in rep["clock_offsets"].items()}
    for rid in (1, 2, 4, 5):
        assert abs(offsets[rid]) < 5.0, offsets
    for rid in (3, 6):  # on host C
        assert abs(offsets[rid] - SHIFT * 1000.0) < 5.0, offsets
    robots = {r["id"]: r for r in rep["robots"]}
    # corrected, the hops and ages across the shift are plausible; uncorrected they would be
    # off by the 250 ms shift. The bounds are what a periodic 20 Hz chain can take on a busy
    # machine (a hop at most one period plus 10 ms, as tests/test_latency.py allows), not a
    # measure of its phase lock
    for rid in (3, 4, 6):  # 3 and 6 run ahead; 4 follows 3 across the shift
        hop = robots[rid]["hop_latency_ms"]["p50"]
        age = robots[rid]["info_age_ms"]["p50"]
        assert 0.0 < hop < 60.0, (rid, robots[rid])
        assert 0.0 < age < SHIFT * 1000.0 / 2, (rid, robots[rid])




def test_potential_field_rewires_around_a_lost_robot(tmp_path: Path):
    """The centre (robot 2, host B) is cut off: 1, 3 and 4 re-wire by the shared rule (edges
    1-3 and 1-4 with the offsets the shape implies; robot 1 keeps the goal) and keep their
    shape; the cut-off centre halts; on heal it is back within one lease and the designed
    graph is back. One router on host A, the kernel's default TCP settings."""
    run_dir, d = _drill(tmp_path / "runs", "potential_star", ["partition:B@3+3"], 14.0,
                        flags=("--one-router", "--default-tcp"))
    assert d["tcp"] == {h: {"rto_min": None, "thin_linear_timeouts": False} for h in "ABC"}, d
    f = _fault(d, "partition")
    t0, t1 = f["t_start"], f["t_end"]
    # one router on A, every process its client across the bridge, the kernel's default TCP
    # settings (a 200 ms minimum retransmission timeout): the centre's old link to the router
    # still holds unacknowledged data at the heal, and closing it blocks (Zenoh's 10 s
    # SO_LINGER) until its next retransmission, seconds later. The centre is heard again
    # within one lease (0.5 s) and a margin of the heal all the same.
    assert f["token_back_s"] is not None and f["token_back_s"] < 1.0, f
    assert f["resume_s"] is not None and f["resume_s"] < 1.0, f
    rw = [e for e in _events(run_dir, "rewired") if t0 <= e["recv"] <= t1]
    by = {e["robot"]: e["detail"] for e in rw}
    assert set(by) == {1, 3, 4}, rw
    assert by[1]["lost"] == [2] and by[1]["rigid"] and by[1]["goal"] == [1]
    assert sorted(map(tuple, by[1]["added"])) == [(1, 3), (1, 4)], by[1]
    assert by[3]["neighbours"] == [1] and by[4]["neighbours"] == [1]
    from agents.runs.runrecord import load_run

    data = load_run(run_dir)

    def at(rid: int, t: float) -> tuple[float, float]:
        r = min(data.states[rid], key=lambda r: abs(r["recv"] - t))
        return r["pose"][0], r["pose"][1]

    # the survivors keep the designed offsets to each other (p3 - p1 = (-2, 0)) while cut
    for t in (t0 + 2.0, t1 - 0.1):
        (x1, y1), (x3, y3), (x4, y4) = at(1, t), at(3, t), at(4, t)
        assert math.hypot(x3 - x1 + 2.0, y3 - y1) < 0.10, (t, x3 - x1, y3 - y1)
        assert math.hypot(x4 - x1 + 1.0, y4 - y1 + 2.2) < 0.10, (t, x4 - x1, y4 - y1)
    log = (run_dir / "logs" / "agent2.log").read_text()
    assert "halt (no_quorum)" in log, log[-2000:]
    back = [e for e in _events(run_dir, "rewired") if e["recv"] > t1]
    assert {e["robot"] for e in back if e["detail"]["lost"] == []} >= {1, 3, 4}, back
    # the centre drives back into the designed graph (the gradient law converges slowly:
    # a time constant of seconds with the goal on one robot)
    assert f["final_error_m"] is not None and f["final_error_m"] < 0.10, f


def test_fault_and_clock_options_are_checked():
    assert parse_fault("loss:B:20@4+6").value == 20.0
    for bad, why in (("drop:B@1+1", "kind"), ("partition:D@1+1", "host"),
                     ("loss:B@1+1", "percentage"), ("partition:B:5@1+1", "only loss"),
                     ("partition:B@1+0", "length"), ("partition B", "expected")):
        with pytest.raises(ScenarioError, match=why):
            parse_fault(bad)
    assert parse_clock("C=+0.25") == ("C", 0.25)
    check_overlaps([parse_fault("partition:C@3+4"), parse_fault("loss:C:20@7+2"),
                    parse_fault("loss:B:20@4+6"), parse_fault("router:C@4+1")])
    with pytest.raises(ScenarioError, match="overlaps partition:C@3"):
        check_overlaps([parse_fault("loss:C:20@5+4"), parse_fault("partition:C@3+4")])
    with pytest.raises(ScenarioError, match="HOST=SECONDS"):
        parse_clock("D=1")


def test_missing_tools_fail_with_the_reason(monkeypatch: pytest.MonkeyPatch):
    import agents.fleet.netns as netns

    monkeypatch.setattr(netns.shutil, "which", lambda tool: None)
    monkeypatch.setattr(netns.subprocess, "run", lambda *a, **k: None)  # no installing here
    with pytest.raises(NetnsError, match="ip is not installed"):
        check_tools()


def test_network_fault_lines_round_trip(tmp_path: Path):
    from agents.runs.rundir import Fault, append_fault

    f = Fault(t=1.0, signal="LOSS", process="agent2", robot=2, pid=7, host="B",
              detail="loss 20%")
    append_fault(tmp_path, f)
    assert read_faults(tmp_path) == [f]


def test_sigterm_cleans_up(tmp_path: Path):
    """SIGTERM while the fleet runs: the drill stops every process (the supervisor still writes
    its report), removes its namespaces and exits 130."""
    try:
        check_tools()
    except NetnsError as exc:
        pytest.fail(f"the multi-host harness cannot run on this machine: {exc}")
    p = subprocess.Popen([sys.executable, "-m", "agents.cli", "hosts", "chain:3", "--duration",
                          "60", "--runs-dir", str(tmp_path)], cwd=REPO, text=True,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         env={"PYTHONPATH": str(REPO), "PATH": "/usr/sbin:/usr/bin:/sbin:/bin"})
    try:
        assert p.stdout is not None
        seen = []
        for line in p.stdout:  # the drill says when the fleet runs (pytest's timeout bounds it)
            seen.append(line)
            if "fleet running" in line:
                break
        else:
            raise AssertionError("".join(seen))
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=150) == 130, "".join(seen)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    run_dir = (tmp_path / "current").resolve()
    d = json.loads((run_dir / "drill.json").read_text())
    left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert d["namespaces"] and not {ln.split()[0] for ln in left.splitlines() if ln.strip()} \
        & set(d["namespaces"])
    assert all(e["outcome"] == "exited" for e in d["exits"].values()), d["exits"]
    assert (run_dir / "report.json").exists()
