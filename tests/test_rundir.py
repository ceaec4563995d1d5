"""The run-folder module: pids.json round trip, bad files refused naming file and key, the
fault log, recording names, folder creation and the ``current`` link."""

from __future__ import annotations

import json

import pytest

from agents.runs.rundir import (
    FAULTS,
    PIDS,
    Fault,
    FleetRecord,
    ProcEntry,
    RunDirError,
    append_fault,
    new_run_dir,
    point_current,
    process_name,
    read_faults,
    read_pids,
    recording_path,
    recordings,
    robot_of,
    write_pids,
)


def record() -> FleetRecord:
    return FleetRecord(
        scenario="chain:3", fleet="chain3", topology="router", topology_reason="--router given",
        endpoint="tcp/127.0.0.1:7447", join=["--mode", "client", "--connect", "tcp/127.0.0.1:7447"],
        procs={"router": ProcEntry(10, ["python", "-m", "agents.cli", "router"], "logs/router.log"),
               "agent1": ProcEntry(11, ["python", "agent", "--id", "1"], "logs/agent1.log")},
        started=1234.5, detached=True)


def test_pids_round_trip(tmp_path):
    rec = record()
    write_pids(tmp_path, rec)
    back = read_pids(tmp_path)
    assert back == rec
    assert list(back.procs) == ["router", "agent1"]  # start order kept
    assert back.keys.supervisor_events == "clusterspace/chain3/supervisor/events"
    doc = json.loads((tmp_path / PIDS).read_text())
    assert doc["format"] == 1 and doc["procs"]["agent1"]["pid"] == 11
    assert not list(tmp_path.glob(".*tmp"))  # the temporary file is gone


def _write(tmp_path, doc):
    (tmp_path / PIDS).write_text(json.dumps(doc))


@pytest.mark.parametrize(("change", "key"), [
    (lambda d: d.pop("endpoint"), "'endpoint'"),
    (lambda d: d.update(topology="mesh"), "'topology'"),
    (lambda d: d.update(format=7), "'format'"),
    (lambda d: d.pop("format"), "'format'"),
    (lambda d: d["procs"]["agent1"].update(pid="11"), "'pid'"),
    (lambda d: d["procs"]["agent1"].update(pid=True), "'pid'"),
    (lambda d: d["procs"]["agent1"].update(pid=-3), "'pid'"),
    (lambda d: d["procs"]["agent1"].update(cmd="python agent"), "'cmd'"),
    (lambda d: d["procs"]["agent1"].update(cmd=[]), "'cmd'"),
    (lambda d: d["procs"]["agent1"].pop("log"), "'log'"),
    (lambda d: d["procs"].update(agent1=5), "'procs.agent1'"),
    (lambda d: d.update(join="--connect x"), "'join'"),
    (lambda d: d.update(detached="yes"), "'detached'"),
])
def test_bad_pids_refused_naming_file_and_key(tmp_path, change, key):
    doc = record().to_json()
    change(doc)
    _write(tmp_path, doc)
    with pytest.raises(RunDirError) as err:
        read_pids(tmp_path)
    msg = str(err.value)
    assert str(tmp_path / PIDS) in msg and key in msg, msg
    if "procs" in key or key in ("'pid'", "'cmd'", "'log'"):
        assert "agent1" in msg, msg


def test_old_formats_and_garbage_refused(tmp_path):
    with pytest.raises(RunDirError, match="no such file"):
        read_pids(tmp_path)
    _write(tmp_path, {"seed": "tcp/127.0.0.1:1", "scenario": "chain:3", "pids": {"agent1": 5}})
    with pytest.raises(RunDirError, match="older clusterspace"):
        read_pids(tmp_path)
    (tmp_path / PIDS).write_text("{not json")
    with pytest.raises(RunDirError, match="cannot read"):
        read_pids(tmp_path)
    _write(tmp_path, [1, 2])
    with pytest.raises(RunDirError, match="JSON object"):
        read_pids(tmp_path)


def test_faults_append_and_read(tmp_path):
    assert read_faults(tmp_path) == []
    a = Fault(t=1.5, signal="KILL", process="agent2", robot=2, pid=42)
    b = Fault(t=2.5, signal="RESTART", process="controller", robot=None, pid=43)
    append_fault(tmp_path, a)
    append_fault(tmp_path, b)
    assert read_faults(tmp_path) == [a, b]
    assert a["t"] == 1.5 and a["process"] == "agent2"  # dict-style access still works
    with pytest.raises(KeyError):
        a["nope"]
    # the report reads the same file as plain JSON lines with these keys
    first = json.loads((tmp_path / FAULTS).read_text().splitlines()[0])
    assert first == {"t": 1.5, "signal": "KILL", "process": "agent2", "robot": 2, "pid": 42}
    with open(tmp_path / FAULTS, "a") as fh:
        fh.write('{"t": 3, "signal": "BOOM", "process": "agent1", "robot": 1, "pid": 1}\n')
    with pytest.raises(RunDirError, match=r"faults.jsonl:3: key 'signal'"):
        read_faults(tmp_path)


def test_recording_names(tmp_path):
    assert recording_path(tmp_path).name == "recording.mcap"
    for _ in range(11):
        recording_path(tmp_path).write_bytes(b"x")
    names = [p.name for p in recordings(tmp_path)]
    assert names == ["recording.mcap"] + [f"recording-{k}.mcap" for k in range(2, 12)]


def test_new_run_dir_and_current(tmp_path):
    a = new_run_dir(tmp_path, "chain3")
    b = new_run_dir(tmp_path, "chain3")
    assert a != b and (a / "logs").is_dir() and (b / "logs").is_dir()
    assert a.name.startswith("chain3-")
    link = point_current(tmp_path, a)
    assert link.resolve() == a.resolve()
    point_current(tmp_path, b)
    assert (tmp_path / "current").resolve() == b.resolve()


def test_process_names():
    assert process_name("2") == "agent2"
    assert [process_name(w) for w in ("agent7", "router", "controller", "supervisor",
                                      "viewer")] == \
        ["agent7", "router", "controller", "supervisor", "viewer"]
    assert robot_of("agent12") == 12
    assert robot_of("router") is None and robot_of("agentx") is None
