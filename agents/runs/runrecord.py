"""Loading a run folder into a typed run record: the one place that reads a run's files.

A run folder holds the supervisor's recordings (``recording.mcap``, and
``recording-<k>.mcap`` after a restart; complete, or cut short by a kill) and, when agents
were killed with ``launch_scripts/kill_agent.sh``, ``faults.jsonl``. :func:`load_run` reads
them into a :class:`RunRecord`: per robot its states, the fleet's events, the supervisor's
liveliness changes and notes, the faults, the recording's metadata and the scenario. Rows
keep the recorded JSON fields (plus ``recv``, the supervisor's receive time), so the record
is as complete as the recording.

Topics are recognised with :class:`transport.keys.FleetKeys` (the fleet's own keys) and
with the run folder's topic names (:data:`agents.runs.rundir.LIVELINESS_TOPIC` and the
others), never rebuilt here.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypedDict, cast

from agents.core.ordering import newer
from agents.runs.recording import read_metadata, read_recording, recording_complete
from agents.runs.rundir import recordings
from agents.runs.topics import LIVELINESS_TOPIC, REJECTED_TOPIC, SUPERVISOR_TOPIC
from agents.scenario.catalog import parse_scenario_text, resolve_scenario
from agents.scenario.errors import ScenarioError
from agents.scenario.spec import Scenario
from transport.keys import FleetKeys

__all__ = [
    "EventRow",
    "LivelinessRow",
    "ProvenanceRow",
    "RunRecord",
    "StateRow",
    "SupervisorRow",
    "load_run",
    "scenario_from_metadata",
]


class ProvenanceRow(TypedDict):
    """Which leader state a state was computed from (see :class:`transport.messages.Provenance`)."""

    leader: int
    leader_seq: int
    origin: float
    """Send time (s, the root's clock) at the root of the chain."""


class StateRow(TypedDict):
    """A recorded robot state (see :class:`transport.messages.State`)."""

    id: int
    seq: int
    t: float
    """Time (s, the robot's clock) at which pose and vel are valid."""
    pose: list[float]
    """``[x, y, theta]`` in m, m, rad."""
    vel: list[float]
    """``[xdot, ydot, thetadot]`` in m/s, m/s, rad/s."""
    src: ProvenanceRow | None
    role: str
    recv: float
    """Time (s, the supervisor's clock) the supervisor received it."""


class EventRow(TypedDict):
    """A recorded fleet event (see :class:`transport.messages.Event`)."""

    t: float
    """Time (s, the sender's clock)."""
    what: str
    robot: int | None
    detail: dict[str, Any]
    recv: float
    """Time (s, the supervisor's clock) the supervisor received it."""


class LivelinessRow(TypedDict):
    """A liveliness change the supervisor saw (a token appearing or vanishing)."""

    key: str
    robot: int | None
    alive: bool
    t: float
    """Time (s, the supervisor's clock)."""


class SupervisorRow(TypedDict):
    """A note of the supervisor (``trajectory_start``, ``finished``, ``stopped``...)."""

    what: str
    detail: dict[str, Any]
    """Details, with ``t`` (s, the supervisor's clock)."""


@dataclass
class RunRecord:
    """Everything recorded about one run.

    Attributes
    ----------
    scenario : Scenario
        The scenario the run played.
    t0 : float or None
        Start time (s, supervisor clock) of the first trajectory, None if none was recorded.
    states : dict of int to list of StateRow
        Per robot id, its states in recording order: those a receiver would take under the
        ordering rule of :mod:`agents.core.ordering` (each newer than the one before it).
    stale_states : Counter of int
        Per robot id, recorded states left out by that rule (stale, reordered or duplicated:
        a flood or a replay on the robot's key).
    events : list of EventRow
        The fleet's events (``stats``, ``pong``, repairs...), in recording order.
    liveliness : list of LivelinessRow
    supervisor : list of SupervisorRow
    faults : list of dict
        Lines of ``faults.jsonl``: ``t`` (s, epoch), ``robot``, ``signal``...
    rejected : Counter of str
        Messages the supervisor could not decode, by reason.
    complete : bool
        Every recording was closed properly (False when the supervisor was killed).
    end : float
        Latest receive time (s, supervisor clock) in the recordings.
    metadata : dict
        The first recording's metadata records, by name.
    files : list of Path
        The recordings read, oldest first.
    """

    scenario: Scenario
    t0: float | None
    states: dict[int, list[StateRow]] = field(default_factory=dict)
    stale_states: Counter[int] = field(default_factory=Counter)
    events: list[EventRow] = field(default_factory=list)
    liveliness: list[LivelinessRow] = field(default_factory=list)
    supervisor: list[SupervisorRow] = field(default_factory=list)
    faults: list[dict[str, Any]] = field(default_factory=list)
    rejected: Counter[str] = field(default_factory=Counter)
    complete: bool = True
    end: float = 0.0
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)


def scenario_from_metadata(run_dir: Path, metadata: dict[str, dict[str, str]]) -> Scenario:
    """The scenario a recording's ``scenario`` metadata names (its TOML text, else its ref).

    Raises
    ------
    ScenarioError
        If the metadata names no scenario, or it does not parse.
    """
    meta = metadata.get("scenario", {})
    text, ref = meta.get("toml", ""), meta.get("ref", "")
    if text:
        return parse_scenario_text(text, meta.get("source", str(run_dir)))
    if ref:
        return resolve_scenario(ref.removeprefix("generated:"))
    raise ScenarioError(f"{run_dir}: the recording names no scenario")


def _faults(path: Path) -> list[dict[str, Any]]:
    """The JSON lines of ``faults.jsonl`` (lines that do not parse are skipped)."""
    out: list[dict[str, Any]] = []
    if not path.exists():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict):
            out.append(row)
    return out


def load_run(run_dir: Path, scenario: Scenario | None = None) -> RunRecord:
    """Read a run folder (tolerates a recording cut short by a kill).

    Parameters
    ----------
    run_dir : Path
        The run folder.
    scenario : Scenario, optional
        The run's scenario; default the one the recording's metadata names.

    Returns
    -------
    RunRecord

    Raises
    ------
    FileNotFoundError
        If the folder holds no recording.
    ScenarioError
        If no scenario is given and the recording names none.
    """
    run_dir = Path(run_dir)
    files = recordings(run_dir)
    if not files:
        raise FileNotFoundError(f"{run_dir}: no recording.mcap")
    metadata = read_metadata(files[0])
    sc = scenario or scenario_from_metadata(run_dir, metadata)
    keys = FleetKeys(sc.fleet)
    legacy_events = f"{keys.prefix}/events"
    rec = RunRecord(scenario=sc, t0=None, complete=all(recording_complete(f) for f in files),
                    metadata=metadata, files=files)
    for m in (m for f in files for m in read_recording(f)):
        rec.end = max(rec.end, m.log_time)
        d = m.data
        rid = keys.robot_id_from_key(m.topic)
        if rid is not None and m.topic == keys.state(rid):
            rows = rec.states.setdefault(int(d["id"]), [])
            # what a receiver would have taken (agents/core/ordering.py): a flood of stale copies
            # on a robot's key does not count as that robot's states (the far-future check is
            # left out: a robot whose clock is ahead of the supervisor's would lose them all)
            t, recv = float(d["t"]), m.log_time
            if rows and not newer(t, recv, rows[-1]["t"], rows[-1]["recv"]):
                rec.stale_states[int(d["id"])] += 1
                continue
            rows.append(cast(StateRow, {**d, "recv": recv}))
        elif m.topic == keys.trajectory:
            if rec.t0 is None or int(d.get("rev", 0)) == 1:
                rec.t0 = float(d["t0"]) if rec.t0 is None else min(rec.t0, float(d["t0"]))
        elif (sender := keys.event_sender(m.topic)) is not None or m.topic == legacy_events:
            # the sender is the key's (the supervisor records only events that agree with
            # their key; a recording made before per-sender keys has them all on one key)
            if sender is not None and d.get("robot") != sender.robot:
                rec.rejected["id_mismatch"] += 1
                continue
            rec.events.append(cast(EventRow, {**d, "recv": m.log_time}))
        elif m.topic == LIVELINESS_TOPIC:
            rec.liveliness.append(cast(LivelinessRow, dict(d)))
        elif m.topic == SUPERVISOR_TOPIC:
            rec.supervisor.append(cast(SupervisorRow, dict(d)))
        elif m.topic == REJECTED_TOPIC:
            rec.rejected[str(d.get("reason"))] += 1
    rec.faults = _faults(run_dir / "faults.jsonl")
    return rec
