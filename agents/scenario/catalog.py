"""Finding scenarios: files, the shipped catalogue, generated fleets (``chain:N``) and the
scenarios a process keeps resolved for the agents forked from it."""

from __future__ import annotations

import argparse
import math
import tomllib
from pathlib import Path
from typing import Any

from agents.scenario.errors import ScenarioError
from agents.scenario.overrides import apply_overrides, split_reference
from agents.scenario.spec import GENERATED_KINDS, GeneratedKind, Scenario, parse_document
from cluster.options import (
    check_option,
)

__all__ = [
    "SCENARIO_DIR",
    "add_parser",
    "generated_scenario",
    "keep_resolved",
    "load_scenario",
    "parse_scenario_text",
    "resolve_scenario",
    "run",
    "scenario_names",
]


#: Folder of the scenarios shipped with the package.
SCENARIO_DIR = Path(__file__).resolve().parent / "shipped"


def load_scenario(path: Path | str, overrides: list[tuple[str, Any]] | None = None,
                  source: str | None = None) -> Scenario:
    """Read and validate a scenario file, with ``overrides`` (key, value) set
    (:mod:`agents.scenario.overrides`); ``source`` names it (default the path)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read scenario file: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{p}: not UTF-8 text: {exc}") from None
    return parse_scenario_text(text, str(p), overrides, source, p.parent)


def parse_scenario_text(text: str, source: str, overrides: list[tuple[str, Any]] | None = None,
                        name: str | None = None, folder: Path | None = None) -> Scenario:
    """Validate a scenario given as TOML text; ``source`` names the text in error messages
    and ``name`` (default ``source``) the scenario once ``overrides`` are set."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    name = name or source
    return parse_document(apply_overrides(doc, overrides or [], name), name, folder)


def scenario_names() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(q.stem for q in SCENARIO_DIR.glob("*.toml"))


def generated_scenario(kind: GeneratedKind, n: int, *,
                       sets: list[tuple[str, Any]] | None = None,
                       source: str | None = None, **overrides: Any) -> Scenario:
    """An N-robot scenario without a file: ``chain``, ``star`` or ``potential``.

    Followers sit 1.5 m apart at bearing pi/2 (north) of their leader; a potential-field
    fleet is a column of robots tied to their predecessors with robot 1 on the goal.
    ``overrides`` replace whole top-level entries, then ``sets`` (dotted key, value) set single
    keys (:mod:`agents.scenario.overrides`); ``source`` names the scenario (default
    ``generated:KIND:N``).
    """
    kind = check_option(f"generated:{kind}:{n}: kind", kind, GENERATED_KINDS, ScenarioError)
    if not 2 <= n <= 1000:
        raise ScenarioError(f"generated:{kind}:{n}: n must be between 2 and 1000")
    ids = list(range(1, n + 1))
    doc: dict[str, Any] = {"name": f"{kind}{n}", "duration": 40.0, "robots": {"ids": ids},
                           "trajectory": {"type": "sine"}}
    if kind in ("chain", "star"):
        parents = {str(i): (i - 1 if kind == "chain" else 1) for i in ids[1:]}
        doc["definition"] = {"type": "lead_follower", "parents": parents}
        doc["shape"] = {}
        for i in ids[1:]:
            doc["shape"][f"d{i}"] = 1.5 if kind == "chain" else 1.5 * (i - 1)
            doc["shape"][f"psi{i}"] = math.pi / 2
    else:
        doc["definition"] = {"type": "potential_field",
                             "edges": [[i - 1, i] for i in ids[1:]], "goals": [[1, 0]]}
        doc["shape"] = {"gx1_0": 0.0, "gy1_0": 0.0}
        for i in ids[1:]:
            doc["shape"][f"x{i - 1}_{i}"] = 0.0
            doc["shape"][f"y{i - 1}_{i}"] = 1.5
    for k, v in overrides.items():
        doc[k] = v
    name = source or f"generated:{kind}:{n}"
    return parse_document(apply_overrides(doc, sets or [], name), name)


#: Scenarios :func:`keep_resolved` resolved in this process, by reference.
_KEPT: dict[str, Scenario] = {}


def keep_resolved(ref: str) -> Scenario:
    """Resolve ``ref`` now, and have :func:`resolve_scenario` return this same scenario for it
    from now on in this process and in the processes forked from it: the fork server
    (:mod:`agents.fleet.spawner`) does this once for the agents of a fleet, which would otherwise
    each parse or generate it again (about 0.05 s of CPU for ``chain:100``)."""
    sc = _KEPT.get(ref)
    if sc is None:
        sc = _KEPT[ref] = resolve_scenario(ref)
    return sc


def resolve_scenario(ref: str) -> Scenario:
    """A scenario from a path, a shipped name (``paper_chain``) or ``chain:N``/``star:N``/
    ``potential:N``, each optionally followed by ``?key=value&...`` overrides
    (:mod:`agents.scenario.overrides`); with overrides the scenario's ``source`` is ``ref``
    (``generated:ref`` for a generated one)."""
    kept = _KEPT.get(ref)
    if kept is not None:
        return kept
    base, sets = split_reference(ref)
    if sets:
        return _resolve(base, sets, ref)
    return _resolve(ref, [], None)


def _resolve(ref: str, sets: list[tuple[str, Any]], source: str | None) -> Scenario:
    if ":" in ref and not Path(ref).exists():
        text, _, num = ref.partition(":")
        try:
            n = int(num)
        except ValueError:
            raise ScenarioError(f"{ref}: expected KIND:N with an integer N") from None
        kind = check_option(f"{ref}: kind", text, GENERATED_KINDS, ScenarioError)
        return generated_scenario(kind, n, sets=sets,
                                  source=None if source is None else f"generated:{source}")
    p = Path(ref)
    if p.suffix == ".toml" or p.exists():
        return load_scenario(p, sets, source)
    shipped = SCENARIO_DIR / f"{ref}.toml"
    if shipped.exists():
        return load_scenario(shipped, sets, source)
    raise ScenarioError(
        f"{ref}: no such scenario file or shipped scenario; shipped: {', '.join(scenario_names())}"
    )


def add_parser(sub: Any) -> None:
    """The ``clusterspace scenarios`` subcommand."""
    p = sub.add_parser("scenarios", help="list and check the shipped scenarios")
    p.set_defaults(run=run)


def run(ns: argparse.Namespace) -> int:
    """Load every shipped scenario and print a line about each."""
    for name in scenario_names():
        sc = resolve_scenario(name)
        kind = "centralized" if sc.centralized else "distributed"
        print(f"{name:28s} {type(sc.definition).__name__:18s} {sc.n} robots, {kind}: "
              f"{sc.description}")
    return 0
