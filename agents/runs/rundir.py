"""The run folder: what a fleet run leaves on disk, and the one place that knows its layout.

A run folder ``runs/<scenario>-<YYYYmmdd-HHMMSS>[-k]/`` holds::

    pids.json          every process of the fleet: pid, command line, log (see FleetRecord)
    logs/<name>.log    stdout and stderr of each process (supervisor, controller, router,
                       agent<ID>, viewer)
    faults.jsonl       one line per kill/restart made with kill_agent.sh / restart_agent.sh
    recording.mcap     the supervisor's recording; a restarted supervisor writes
                       recording-2.mcap, recording-3.mcap, ... (nothing is overwritten)
    report.json        the report (written by the supervisor when it stops)
    report.md
    *.png              the report's plots

and ``runs/current`` is a symlink to the latest run folder (``clusterspace run`` and
``clusterspace fleet start`` both set it), which the launch scripts use by default.

The recording's own topics are :mod:`agents.runs.topics`; a run's Zenoh keys come from
:class:`transport.keys.FleetKeys` (:attr:`FleetRecord.keys`), so nothing outside
``transport/`` builds key strings.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from agents.core.errors import UsageError
from transport.keys import FleetKeys

__all__ = [
    "CURRENT",
    "FAULTS",
    "LOGS",
    "PIDS",
    "PIDS_FORMAT",
    "REPORT_JSON",
    "REPORT_MD",
    "Fault",
    "FaultKind",
    "FleetRecord",
    "ProcEntry",
    "RunDirError",
    "Topology",
    "append_fault",
    "log_path",
    "new_run_dir",
    "point_current",
    "process_name",
    "read_faults",
    "read_pids",
    "recording_path",
    "recordings",
    "robot_of",
    "write_pids",
]


#: Name of the file listing the fleet's processes.
PIDS = "pids.json"
#: Name of the fault log (JSON lines).
FAULTS = "faults.jsonl"
#: Folder of the processes' log files.
LOGS = "logs"
#: The report files.
REPORT_JSON = "report.json"
REPORT_MD = "report.md"
#: Name of the symlink, next to the run folders, to the latest one.
CURRENT = "current"
#: Version of the ``pids.json`` format written by :func:`write_pids`.
PIDS_FORMAT = 1


#: How a fleet's processes reach each other: ``"peer"`` (a mesh seeded by the supervisor) or
#: ``"router"`` (every process a client of one Zenoh router).
Topology = Literal["peer", "router"]

#: Signals (and RESTART) a fault line may name, and the network faults of a multi-host drill
#: (:mod:`agents.fleet.drill`): a host partitioned and healed, packet loss on its link (``LOSS``,
#: healed by ``HEAL``), its clock shifted.
FaultKind = Literal["KILL", "STOP", "TERM", "CONT", "INT", "RESTART", "PARTITION", "HEAL",
                    "LOSS", "CLOCK"]


class RunDirError(UsageError):
    """A run folder's file is missing or malformed; the message names the file and key."""


# ----------------------------------------------------------------------------- folder layout
def new_run_dir(runs_dir: Path, name: str) -> Path:
    """Create a fresh run folder ``<runs_dir>/<name>-<YYYYmmdd-HHMMSS>`` (with ``logs/``).

    Parameters
    ----------
    runs_dir : pathlib.Path
        Parent folder of the run folders (created if missing).
    name : str
        Usually the scenario's name.

    Returns
    -------
    pathlib.Path
        The new folder; suffixed ``-2``, ``-3``, ... if that second's name is taken.
    """
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = Path(runs_dir) / f"{name}-{stamp}"
    path, k = base, 1
    while True:
        try:
            path.mkdir(parents=True)
            break
        except FileExistsError:
            k += 1
            path = base.with_name(f"{base.name}-{k}")
    (path / LOGS).mkdir()
    return path


def point_current(runs_dir: Path, run_dir: Path) -> Path:
    """Make ``<runs_dir>/current`` a symlink to ``run_dir``; return the link."""
    current = Path(runs_dir) / CURRENT
    tmp = Path(runs_dir) / f".{CURRENT}.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(Path(run_dir).resolve())
    tmp.replace(current)  # atomic: the link is never missing
    return current


def log_path(run_dir: Path, name: str) -> Path:
    """The log file of process ``name`` (``logs/<name>.log``)."""
    return Path(run_dir) / LOGS / f"{name}.log"


def recording_path(run_dir: Path) -> Path:
    """Where a supervisor starting now records: ``recording.mcap``, or ``recording-<k>.mcap``
    when a restarted supervisor finds earlier recordings (nothing recorded is overwritten)."""
    path, k = Path(run_dir) / "recording.mcap", 1
    while path.exists():
        k += 1
        path = Path(run_dir) / f"recording-{k}.mcap"
    return path


def recordings(run_dir: Path) -> list[Path]:
    """Every recording of a run folder, oldest first."""
    found = list(Path(run_dir).glob("recording*.mcap"))

    def order(p: Path) -> int:
        stem = p.stem.removeprefix("recording")
        return int(stem[1:]) if stem.startswith("-") and stem[1:].isdigit() else 1

    return sorted(found, key=order)


# ------------------------------------------------------------------------------- process names
def process_name(who: str) -> str:
    """The process name for a user's ``who``: ``"2"`` -> ``"agent2"``; ``supervisor``,
    ``controller``, ``router``, ``viewer``, ``agent<ID>`` and ``ros2sim<ID>`` (a stand-in ROS 2
    robot) are kept."""
    who = str(who).strip()
    if who in ("supervisor", "controller", "router", "viewer") or \
            who.startswith(("agent", "ros2sim")):
        return who
    return f"agent{who}"


def robot_of(name: str) -> int | None:
    """The robot id of process ``agent<ID>``, else None."""
    rest = name.removeprefix("agent")
    return int(rest) if rest != name and rest.isdigit() else None


# ---------------------------------------------------------------------------------- pids.json
@dataclass
class ProcEntry:
    """One process of a fleet.

    Attributes
    ----------
    pid : int
        Its process id (updated by a restart).
    cmd : list of str
        The command line it was started with (a restart reuses it).
    log : str
        Its log file, relative to the run folder.
    """

    pid: int
    cmd: list[str]
    log: str


@dataclass
class FleetRecord:
    """Contents of ``pids.json``: how a fleet was started and where its processes are.

    Attributes
    ----------
    scenario : str
        The scenario reference the processes were started with (file, name or ``chain:N``).
    fleet : str
        The fleet name (the key prefix ``clusterspace/<fleet>``).
    topology : {"peer", "router"}
        How the processes connect.
    topology_reason : str
        Why that topology was chosen (printed at start).
    endpoint : str
        The endpoint other processes join through (the supervisor's seed, or the router).
    join : list of str
        Session flags that join the fleet from another process, e.g.
        ``["--mode", "client", "--connect", "tcp/127.0.0.1:7447"]``.
    procs : dict of str to ProcEntry
        The processes by name (``supervisor``, ``controller``, ``router``, ``agent<ID>``),
        in start order.
    started : float
        Wall-clock time the fleet was started.
    detached : bool
        Whether the processes run in their own sessions (``fleet start``) or belong to a
        foreground ``clusterspace run``.
    """

    scenario: str
    fleet: str
    topology: Topology
    topology_reason: str
    endpoint: str
    join: list[str]
    procs: dict[str, ProcEntry] = field(default_factory=dict)
    started: float = 0.0
    detached: bool = False

    @property
    def keys(self) -> FleetKeys:
        """The fleet's Zenoh keys."""
        return FleetKeys(self.fleet)

    def to_json(self) -> dict[str, Any]:
        """The JSON document written to ``pids.json``."""
        return {"format": PIDS_FORMAT, **asdict(self)}


def write_pids(run_dir: Path, record: FleetRecord) -> Path:
    """Write ``pids.json`` atomically (readers never see half a file); return its path."""
    path = Path(run_dir) / PIDS
    tmp = path.with_name(f".{PIDS}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(record.to_json(), indent=2) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def _need(doc: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in doc:
        raise RunDirError(f"{where}: missing key {key!r}")
    value = doc[key]
    if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
        raise RunDirError(f"{where}: key {key!r}: expected {_kind_name(kind)}, got {value!r}")
    if not isinstance(value, kind):
        raise RunDirError(f"{where}: key {key!r}: expected {_kind_name(kind)}, got {value!r}")
    return value


def _kind_name(kind: type | tuple[type, ...]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    return " or ".join(k.__name__ for k in kinds)


def _str_list(value: object, where: str, key: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
        raise RunDirError(f"{where}: key {key!r}: expected a list of strings, got {value!r}")
    return list(value)


def read_pids(run_dir: Path) -> FleetRecord:
    """Read and validate ``pids.json``.

    Parameters
    ----------
    run_dir : pathlib.Path
        The run folder (``runs/current`` works: symlinks are followed).

    Returns
    -------
    FleetRecord
        The fleet's record.

    Raises
    ------
    RunDirError
        If the file is missing, is not JSON, is of another format, or a key is missing or of
        the wrong type; the message names the file and the key.
    """
    path = Path(run_dir) / PIDS
    if not path.exists():
        raise RunDirError(f"{path}: no such file (is {run_dir} a folder made by "
                          "'clusterspace run' or start_fleet.sh?)")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunDirError(f"{path}: cannot read: {exc}") from None
    where = str(path)
    if not isinstance(doc, dict):
        raise RunDirError(f"{where}: expected a JSON object, got {type(doc).__name__}")
    if "format" not in doc:
        raise RunDirError(f"{where}: missing key 'format' (written by an older clusterspace; "
                          "start the fleet again)")
    if doc["format"] != PIDS_FORMAT:
        raise RunDirError(f"{where}: key 'format': expected {PIDS_FORMAT}, got {doc['format']!r}")
    topology = _need(doc, "topology", str, where)
    if topology not in get_args(Topology):
        raise RunDirError(f"{where}: key 'topology': expected one of {get_args(Topology)}, "
                          f"got {topology!r}")
    procs_doc = _need(doc, "procs", dict, where)
    procs: dict[str, ProcEntry] = {}
    for name, entry in procs_doc.items():
        here = f"{where}: procs.{name}"
        if not isinstance(entry, dict):
            raise RunDirError(f"{where}: key 'procs.{name}': expected an object, got {entry!r}")
        pid = _need(entry, "pid", int, here)
        if pid <= 0:
            raise RunDirError(f"{here}: key 'pid': expected a positive integer, got {pid}")
        cmd = _str_list(_need(entry, "cmd", list, here), here, "cmd")
        if not cmd:
            raise RunDirError(f"{here}: key 'cmd': empty command line")
        procs[name] = ProcEntry(pid=pid, cmd=cmd, log=_need(entry, "log", str, here))
    started = _need(doc, "started", (int, float), where)
    return FleetRecord(
        scenario=_need(doc, "scenario", str, where),
        fleet=_need(doc, "fleet", str, where),
        topology=topology,
        topology_reason=_need(doc, "topology_reason", str, where),
        endpoint=_need(doc, "endpoint", str, where),
        join=_str_list(_need(doc, "join", list, where), where, "join"),
        procs=procs,
        started=float(started),
        detached=_need(doc, "detached", bool, where),
    )


# ------------------------------------------------------------------------------- faults.jsonl
@dataclass(frozen=True)
class Fault:
    """One line of ``faults.jsonl``: a signal sent to (or a restart of) one process.

    Attributes
    ----------
    t : float
        Wall-clock time of the kill (just before the signal was sent) or restart.
    signal : str
        ``KILL``, ``STOP``, ``TERM``, ``CONT``, ``INT`` or ``RESTART``.
    process : str
        The process name (``agent2``, ``controller``, ``supervisor``, ``router``).
    robot : int or None
        The robot id, for agents.
    pid : int
        The pid signalled (for RESTART: the new process's pid; 0 for a network fault).
    host : str or None
        The host of a multi-host drill the fault hit (None for a single-host fleet).
    detail : str
        What a network fault was (``"loss 20%"``, ``"clock +0.250 s"``), else empty.
    """

    t: float
    signal: FaultKind
    process: str
    robot: int | None
    pid: int
    host: str | None = None
    detail: str = ""

    def __getitem__(self, key: str) -> object:
        """``fault["t"]``: the field ``key``, for callers written for the old dict faults
        (bench/robustness.py).

        Raises
        ------
        KeyError
            If there is no such field.
        """
        if key not in self.__dataclass_fields__:
            raise KeyError(key)
        return getattr(self, key)


def append_fault(run_dir: Path, fault: Fault) -> None:
    """Append one line to ``faults.jsonl`` (the report reads it to time detections)."""
    with open(Path(run_dir) / FAULTS, "a", encoding="utf-8") as fh:
        doc = asdict(fault)
        for key in ("host", "detail"):  # network faults only: kill lines stay as they were
            if not doc[key]:
                del doc[key]
        fh.write(json.dumps(doc) + "\n")


def _opt_str(doc: dict[str, Any], key: str, where: str) -> str | None:
    value = doc.get(key)
    if value is not None and not isinstance(value, str):
        raise RunDirError(f"{where}: key {key!r}: expected a string or null, got {value!r}")
    return value


def read_faults(run_dir: Path) -> list[Fault]:
    """Read ``faults.jsonl`` (empty list when there is none).

    Raises
    ------
    RunDirError
        If a line is not JSON or lacks a key; the message names the file, line and key.
    """
    path = Path(run_dir) / FAULTS
    if not path.exists():
        return []
    out: list[Fault] = []
    for num, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        where = f"{path}:{num}"
        try:
            doc = json.loads(line)
        except json.JSONDecodeError as exc:
            raise RunDirError(f"{where}: not JSON: {exc}") from None
        if not isinstance(doc, dict):
            raise RunDirError(f"{where}: expected a JSON object")
        sig = _need(doc, "signal", str, where)
        if sig not in get_args(FaultKind):
            raise RunDirError(f"{where}: key 'signal': expected one of {get_args(FaultKind)}, "
                              f"got {sig!r}")
        robot = doc.get("robot")
        if robot is not None and (isinstance(robot, bool) or not isinstance(robot, int)):
            raise RunDirError(f"{where}: key 'robot': expected an integer or null, got {robot!r}")
        out.append(Fault(t=float(_need(doc, "t", (int, float), where)), signal=sig,
                         process=_need(doc, "process", str, where), robot=robot,
                         pid=_need(doc, "pid", int, where), host=_opt_str(doc, "host", where),
                         detail=_opt_str(doc, "detail", where) or ""))
    return out
