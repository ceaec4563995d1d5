"""Which running fleet a live view joins, and the read-only session settings to join it.

A view (``clusterspace view``, ``clusterspace top``) names its fleet by run folder (one with a
``pids.json``, ``runs/current`` by default) or by scenario. A run folder gives the scenario and
the join flags its fleet printed. A scenario with ``--connect`` joins that endpoint; without it
the newest run folder under ``--runs-dir`` whose fleet is the scenario's and still runs is
used. The session is always a client of the fleet's endpoint (a peer seed accepts clients), so
it adds no peer to the mesh; with ``--secure`` it shows the read-only ``observer``
certificate.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path

from agents.core import procs
from agents.runs.rundir import CURRENT, PIDS, FleetRecord, RunDirError, read_pids
from agents.scenario.catalog import resolve_scenario
from agents.scenario.errors import ScenarioError
from agents.scenario.spec import Scenario
from transport.config import SessionSettings
from transport.flags import add_session_args, settings_from_args

__all__ = ["OBSERVER", "Target", "TargetError", "resolve_target", "target_args", "target_of"]

#: The identity a view shows on a secure fleet.
OBSERVER = "observer"


class TargetError(ScenarioError):
    """No running fleet matches what the view was asked to join; the message says why."""


@dataclass(frozen=True)
class Target:
    """A fleet to watch.

    Attributes
    ----------
    scenario : Scenario
        Its scenario.
    settings : SessionSettings
        Read-only session settings that reach it.
    run_dir : pathlib.Path or None
        Its run folder, when known.
    """

    scenario: Scenario
    settings: SessionSettings
    run_dir: Path | None


def _running(rec: FleetRecord) -> bool:
    return any(procs.alive(e.pid) for e in rec.procs.values())


def _join_settings(rec: FleetRecord, where: Path, lease_ms: int) -> SessionSettings:
    parser = argparse.ArgumentParser(prog="join", add_help=False)
    add_session_args(parser)
    try:
        ns = parser.parse_args(rec.join)
    except SystemExit:
        raise TargetError(f"{where / PIDS}: key 'join': cannot parse {rec.join!r}") from None
    ns.lease_ms = lease_ms
    return settings_from_args(ns)


def _observer(settings: SessionSettings) -> SessionSettings:
    """``settings`` as a client that listens nowhere, as the observer on a secure fleet."""
    out = settings
    if out.connect:
        out = replace(out, mode="client", listen=())
    if out.secure is not None and out.identity is None:
        out = replace(out, identity=OBSERVER)
    return out


def resolve_target(target: str | None, user: SessionSettings, *, user_connects: bool,
                   runs_dir: Path = Path("runs")) -> Target:
    """Find the fleet to watch.

    Parameters
    ----------
    target : str or None
        A run folder, a scenario (file, shipped name or ``chain:N``), or None for
        ``<runs_dir>/current``.
    user : SessionSettings
        The session flags given on the command line.
    user_connects : bool
        Whether ``--connect`` was given (it then wins over a run folder's endpoint).
    runs_dir : pathlib.Path
        Where run folders are looked for.

    Returns
    -------
    Target
        The fleet.

    Raises
    ------
    TargetError
        If no running fleet matches.
    RunDirError
        If a run folder's ``pids.json`` is malformed.
    ScenarioError
        If the scenario is bad.
    """
    path = Path(runs_dir) / CURRENT if target is None else Path(target)
    if (path / PIDS).is_file():
        rec = read_pids(path)
        sc = resolve_scenario(rec.scenario)
        if user_connects:
            return Target(sc, _observer(user), path)
        if not _running(rec):
            raise TargetError(f"{path}: its fleet is not running (no process of {path / PIDS} "
                              "is alive)")
        return Target(sc, _observer(_join_settings(rec, path, user.lease_ms)), path)
    if target is None:
        raise TargetError(f"{path}: no run folder there; name a run folder or a scenario "
                          "(with --connect ENDPOINT for a fleet started elsewhere)")
    sc = resolve_scenario(target)
    if user_connects:
        return Target(sc, _observer(user), None)
    for run in sorted(Path(runs_dir).glob(f"*/{PIDS}"), key=lambda p: p.stat().st_mtime,
                      reverse=True):
        try:
            rec = read_pids(run.parent)
        except RunDirError:
            continue
        if rec.fleet == sc.fleet and _running(rec):
            return Target(sc, _observer(_join_settings(rec, run.parent, user.lease_ms)),
                          run.parent)
    raise TargetError(f"no running fleet {sc.fleet!r} under {runs_dir}/; give its run folder "
                      "or --connect ENDPOINT")


def target_args(p: argparse.ArgumentParser) -> None:
    """What the live views take: the fleet to join and the session flags."""
    p.add_argument("target", nargs="?", default=None,
                   help="run folder (default runs/current) or scenario of a running fleet")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"),
                   help="where to look for the scenario's running fleet")
    add_session_args(p)


def target_of(ns: argparse.Namespace) -> Target:
    """The fleet :func:`target_args`'s flags name (:func:`resolve_target`)."""
    return resolve_target(ns.target, settings_from_args(ns), user_connects=bool(ns.connect),
                          runs_dir=ns.runs_dir)
