"""Scenario files: one TOML file describes a whole fleet run, read with the standard tomllib.

A scenario names the cluster definition and its parameters, the robots (ids, initial poses,
model), gains, limits, control rate and mode, the trajectory, the desired shape (and ramps),
the duration and transport settings. Every process of a fleet reads the same file, so a robot
agent derives its dependencies from the same definition as everyone else.

Bad files are refused with :class:`ScenarioError`, whose message names the file, the key and
what was expected; the command line turns it into exit status 2. See ``docs/scenarios.md``.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final, Literal, TypeVar, get_args

import numpy as np
from numpy.typing import NDArray

from agents.scenario.bases import BaseSpec, parse_bases, sim_base
from cluster.base import ClusterDefinition
from cluster.conditioning import check_shape_condition
from cluster.control import Gains, VelocityLimits
from cluster.exceptions import NotInvertibleError, SingularityError, SpecificationError
from cluster.formation import formation_poses
from cluster.leadfollower import LeadFollower
from cluster.options import (
    BEARINGS,
    FEEDFORWARDS,
    GRADIENTS,
    LAW_MODES,
    PSI_DIRECTIONS,
    ROBOT_MODELS,
    LawMode,
    RobotModel,
    check_option,
)
from cluster.potential import PotentialField
from cluster.sensing import Knowledge
from cluster.structure import VirtualStructure
from cluster.trajectory import ShapeRamp, ShapeSchedule, Trajectory, trajectory_from_spec
from cluster.triangle import TriangleCentroid

__all__ = [
    "CONTROL_MODES",
    "DEFINITIONS",
    "GENERATED_KINDS",
    "SCENARIO_DIR",
    "ControlMode",
    "DefinitionType",
    "GeneratedKind",
    "Scenario",
    "ScenarioError",
    "generated_scenario",
    "keep_resolved",
    "load_scenario",
    "parse_scenario_text",
    "resolve_scenario",
    "scenario_names",
]

#: Folder of the scenarios shipped with the package.
SCENARIO_DIR = Path(__file__).resolve().parent / "shipped"

#: The ``[definition] type`` of a scenario.
DefinitionType = Literal["triangle", "lead_follower", "potential_field", "virtual_structure"]
#: How agents run their control: a fixed-rate loop, or a follower stepping on each new leader
#: state.
ControlMode = Literal["periodic", "event"]
#: The kinds of generated scenarios (``chain:N``, ``star:N``, ``potential:N``).
GeneratedKind = Literal["chain", "star", "potential"]

#: Allowed values of :data:`DefinitionType`.
DEFINITIONS: Final[tuple[DefinitionType, ...]] = get_args(DefinitionType)
#: Allowed values of :data:`ControlMode`.
CONTROL_MODES: Final[tuple[ControlMode, ...]] = get_args(ControlMode)
#: Allowed values of :data:`GeneratedKind`.
GENERATED_KINDS: Final[tuple[GeneratedKind, ...]] = get_args(GeneratedKind)

_TOP = {"name", "description", "duration", "fleet", "definition", "robots", "gains", "limits",
        "control", "trajectory", "shape", "shape_ramps", "transport", "security", "follower",
        "sensing", "bases"}
_DEF_KEYS = {
    "triangle": {"type", "heading_offset"},
    "lead_follower": {"type", "parents", "bearing", "psi_direction"},
    "potential_field": {"type", "edges", "goals", "leaders", "metric", "xi", "xi_goal",
                        "heading_gain", "repulsion_radius", "repulsion_gain", "gradient"},
    "virtual_structure": {"type", "points", "heading_offset"},
}
_ROBOT_KEYS = {"ids", "initial", "model", "lookahead", "perturbation", "seed"}
_CONTROL_KEYS = {"rate", "mode", "law", "command_timeout"}
_TRANSPORT_KEYS = {"lease_ms"}
_SECURITY_KEYS = {"dir"}
_FOLLOWER_KEYS = {"feedforward"}
_SENSING_KEYS = {"rate", "delay", "noise", "seed"}


class ScenarioError(SpecificationError):
    """A scenario file (or generated scenario) that cannot be run; names file and key."""


@dataclass(frozen=True)
class Scenario:
    """A validated fleet run description.

    Attributes
    ----------
    name, description : str
    source : str
        File the scenario came from (or ``generated:<kind>:<n>``).
    fleet : str
        Fleet name (the Zenoh key prefix ``clusterspace/<fleet>``).
    definition : ClusterDefinition
    definition_spec : dict
        The ``[definition]`` table as read.
    ids : tuple of int
        Robot ids, in definition index order.
    initial : ndarray, shape (n, 3)
        Initial poses.
    model : {"holonomic", "diffdrive"}
        Robot model.
    lookahead : float
        Look-ahead distance of differential-drive robots (m).
    gains : Gains
    limits : VelocityLimits
    rate : float
        Control rate (Hz).
    control_mode : {"periodic", "event"}
        "periodic" (a fixed-rate loop) or "event" (a follower steps on each new leader state).
    law : {"auto", "centralized", "distributed"}
        Whether the fleet runs distributed, centrally, or as its definition implies ("auto").
    command_timeout : float
        Centralized members stop when no command arrived for this long (s).
    trajectory : Trajectory
    shape : ShapeSchedule
    duration : float
        Run time after the trajectory starts (s).
    lease_ms : int
        Zenoh lease (ms): how fast a hung process is detected.
    security_dir : pathlib.Path or None
        ``[security] dir``: the fleet's keys folder (``clusterspace keys``), relative to the
        scenario file's folder; every process of the fleet then runs secure, as with
        ``--secure DIR`` (which takes precedence). None: not secure unless asked.
    knowledge : Knowledge
        ``[follower]`` and ``[sensing]``: what lead-follower followers know of their leader
        and feed forward (:mod:`cluster.sensing`); the default is everything, exactly.
    bases : tuple of BaseSpec
        ``[bases]``: each robot's base, in ``ids`` order (:mod:`agents.scenario.bases`); empty:
        every robot simulated as ``model``.
    """

    name: str
    description: str
    source: str
    fleet: str
    definition: ClusterDefinition
    definition_spec: dict[str, Any]
    ids: tuple[int, ...]
    initial: NDArray[np.float64]
    model: RobotModel
    lookahead: float
    gains: Gains
    limits: VelocityLimits
    rate: float
    control_mode: ControlMode
    law: LawMode
    command_timeout: float
    trajectory: Trajectory
    shape: ShapeSchedule
    duration: float
    lease_ms: int = 500
    security_dir: Path | None = None
    knowledge: Knowledge = field(default_factory=Knowledge)
    bases: tuple[BaseSpec, ...] = ()
    raw: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def n(self) -> int:
        """Number of robots."""
        return len(self.ids)

    def index_of(self, robot_id: int) -> int:
        """Definition index of a robot id (ScenarioError if unknown)."""
        try:
            return self.ids.index(robot_id)
        except ValueError:
            raise ScenarioError(
                f"{self.source}: robot id {robot_id} is not in robots.ids {list(self.ids)}"
            ) from None

    def base_of(self, index: int) -> BaseSpec:
        """The base of the robot at definition index ``index``."""
        if self.bases:
            return self.bases[index]
        return sim_base(self.model, self.limits)

    @property
    def centralized(self) -> bool:
        """Whether the fleet runs one central controller process."""
        if self.law == "centralized":
            return True
        if self.law == "distributed":
            return False
        return not isinstance(self.definition, LeadFollower | PotentialField)

    def with_overrides(self, **changes: Any) -> Scenario:
        """A copy with some fields replaced (for command-line overrides)."""
        return replace(self, **changes)


def _err(source: str, key: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{source}: {key}: {msg}")


_Option = TypeVar("_Option", bound=str)


def _option(source: str, key: str, value: object, allowed: tuple[_Option, ...]) -> _Option:
    """``value`` of the fixed-set option ``key``, or a ScenarioError naming file, key, the
    allowed values and the bad value (:func:`cluster.options.check_option`)."""
    return check_option(f"{source}: {key}", value, allowed, ScenarioError)


def _table(doc: Mapping[str, Any], key: str, source: str, allowed: set[str] | None,
           required: bool = False) -> dict[str, Any]:
    v = doc.get(key)
    if v is None:
        if required:
            raise _err(source, f"[{key}]", "missing table")
        return {}
    if not isinstance(v, dict):
        raise _err(source, key, f"expected a table, got {type(v).__name__}")
    if allowed is not None:
        unknown = sorted(set(v) - allowed)
        if unknown:
            raise _err(source, f"[{key}]", f"unknown key(s) {unknown}; expected some of "
                       f"{sorted(allowed)}")
    return dict(v)


def _number(v: Any, source: str, key: str, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise _err(source, key, f"expected a finite number, got {v!r}")
    if positive and v <= 0:
        raise _err(source, key, f"expected a number > 0, got {v!r}")
    return float(v)


def _int_list(v: Any, source: str, key: str) -> list[int]:
    if not isinstance(v, list) or not v or not all(
        isinstance(x, int) and not isinstance(x, bool) for x in v
    ):
        raise _err(source, key, f"expected a non-empty list of integers, got {v!r}")
    return list(v)


def _pairs(v: Any, source: str, key: str, *, numbers: bool = False) -> list[list[Any]]:
    ok = isinstance(v, list) and all(
        isinstance(p, list) and len(p) == 2 and all(
            (isinstance(x, int | float) if numbers else isinstance(x, int))
            and not isinstance(x, bool) for x in p) for p in v)
    if not ok:
        kind = "numbers" if numbers else "integers"
        raise _err(source, key, f"expected a list of [a, b] pairs of {kind}, got {v!r}")
    return list(v)


def _build_definition(spec: dict[str, Any], ids: list[int], source: str) -> ClusterDefinition:
    kind = _option(source, "definition.type", spec.get("type"), DEFINITIONS)
    unknown = sorted(set(spec) - _DEF_KEYS[kind])
    if unknown:
        raise _err(source, "[definition]", f"unknown key(s) {unknown} for type {kind!r}; "
                   f"expected some of {sorted(_DEF_KEYS[kind])}")
    index = {rid: k for k, rid in enumerate(ids)}

    def idx(rid: Any, key: str) -> int:
        if rid not in index:
            raise _err(source, key, f"robot id {rid!r} is not in robots.ids {ids}")
        return index[rid]

    try:
        if kind == "triangle":
            if len(ids) != 3:
                raise _err(source, "robots.ids",
                           f"the triangle definition needs exactly 3 robots, got {len(ids)}")
            off = _number(spec.get("heading_offset", 0.0), source, "definition.heading_offset")
            return TriangleCentroid(heading_offset=off, labels=(ids[0], ids[1], ids[2]))
        if kind == "lead_follower":
            par_spec = spec.get("parents")
            if not isinstance(par_spec, dict) or not par_spec:
                raise _err(source, "definition.parents",
                           'expected a table of follower id = leader id, e.g. {"2" = 1, "3" = 2}')
            parents = [-1] * len(ids)
            for fid, lid in par_spec.items():
                try:
                    fi = int(fid)
                except ValueError:
                    raise _err(source, f"definition.parents.{fid}",
                               "follower ids must be integers") from None
                if isinstance(lid, bool) or not isinstance(lid, int):
                    raise _err(source, f"definition.parents.{fid}",
                               f"expected a leader id (integer), got {lid!r}")
                parents[idx(fi, f"definition.parents.{fid}")] = idx(
                    lid, f"definition.parents.{fid}")
            bearing = _option(source, "definition.bearing", spec.get("bearing", "global"),
                              BEARINGS)
            direction = _option(source, "definition.psi_direction",
                                spec.get("psi_direction", "leader_to_follower"), PSI_DIRECTIONS)
            return LeadFollower(parents, bearing=bearing, psi_direction=direction, labels=ids)
        if kind == "potential_field":
            edges = [[idx(a, "definition.edges"), idx(b, "definition.edges")]
                     for a, b in _pairs(spec.get("edges", []), source, "definition.edges")]
            goals_raw = spec.get("goals", [[ids[0], 0]])
            goals = [[idx(a, "definition.goals"), int(k)]
                     for a, k in _pairs(goals_raw, source, "definition.goals")]
            leaders = spec.get("leaders")
            lead = (None if leaders is None
                    else [tuple(p) for p in _pairs(leaders, source, "definition.leaders",
                                                   numbers=True)])
            gains = {k: _number(spec[k], source, f"definition.{k}")
                     for k in ("xi", "xi_goal", "heading_gain", "repulsion_radius",
                               "repulsion_gain") if k in spec}
            gradient = _option(source, "definition.gradient", spec.get("gradient", "robot"),
                               GRADIENTS)
            return PotentialField(
                len(ids), [tuple(e) for e in edges], [tuple(g) for g in goals],  # type: ignore[misc]
                leaders=lead, metric=spec.get("metric", "vector"), gradient=gradient,
                labels=ids, **gains)
        pts = _pairs(spec.get("points"), source, "definition.points", numbers=True)
        if len(pts) != len(ids):
            raise _err(source, "definition.points",
                       f"expected one point per robot ({len(ids)}), got {len(pts)}")
        off = _number(spec.get("heading_offset", 0.0), source, "definition.heading_offset")
        return VirtualStructure([(float(p[0]), float(p[1])) for p in pts],
                                heading_offset=off, labels=ids)
    except ScenarioError:
        raise
    except SpecificationError as exc:
        raise _err(source, "[definition]", str(exc)) from None


def _parse(doc: dict[str, Any], source: str) -> Scenario:
    unknown = sorted(set(doc) - _TOP)
    if unknown:
        raise _err(source, "top level", f"unknown key(s) {unknown}; expected some of "
                   f"{sorted(_TOP)}")
    name = doc.get("name")
    if not isinstance(name, str) or not name:
        raise _err(source, "name", "missing or not a string")
    fleet = doc.get("fleet", name)
    if not isinstance(fleet, str) or not fleet or not all(
        ch.isalnum() or ch in "_-" for ch in fleet
    ):
        raise _err(source, "fleet", f"expected letters, digits, '_' or '-', got {fleet!r}")
    desc = doc.get("description", "")
    if not isinstance(desc, str):
        raise _err(source, "description", "expected a string")
    duration = _number(doc.get("duration", 60.0), source, "duration", positive=True)

    robots = _table(doc, "robots", source, _ROBOT_KEYS, required=True)
    if "ids" not in robots:
        raise _err(source, "robots.ids", "missing (list of robot ids, e.g. [1, 2, 3])")
    ids = _int_list(robots["ids"], source, "robots.ids")
    if len(set(ids)) != len(ids) or any(i < 0 for i in ids):
        raise _err(source, "robots.ids", f"ids must be distinct integers >= 0, got {ids}")
    model = _option(source, "robots.model", robots.get("model", "holonomic"), ROBOT_MODELS)
    lookahead = _number(robots.get("lookahead", 0.2), source, "robots.lookahead", positive=True)

    dspec = _table(doc, "definition", source, None, required=True)
    definition = _build_definition(dspec, ids, source)

    try:
        gains = Gains.from_mapping(_table(doc, "gains", source, None), f"{source}: [gains]")
        limits = VelocityLimits.from_mapping(_table(doc, "limits", source, None),
                                             f"{source}: [limits]")
    except ScenarioError:
        raise
    except SpecificationError as exc:
        raise ScenarioError(str(exc) if source in str(exc) else f"{source}: {exc}") from None

    control = _table(doc, "control", source, _CONTROL_KEYS)
    rate = _number(control.get("rate", 20.0), source, "control.rate", positive=True)
    cmode = _option(source, "control.mode", control.get("mode", "periodic"), CONTROL_MODES)
    law = _option(source, "control.law", control.get("law", "auto"), LAW_MODES)
    cmd_timeout = _number(control.get("command_timeout", 0.5), source, "control.command_timeout",
                          positive=True)
    if law == "distributed" and not isinstance(definition, LeadFollower | PotentialField):
        raise _err(source, "control.law", f"{dspec['type']} is centralized; it cannot run "
                   "distributed")
    if law == "centralized" and isinstance(definition, PotentialField):
        raise _err(source, "control.law", "potential fields run with the distributed gradient law")

    tspec = _table(doc, "trajectory", source, None)
    try:
        trajectory = trajectory_from_spec(tspec or {"type": "sine"}, f"{source}: [trajectory]")
    except SpecificationError as exc:
        raise ScenarioError(str(exc)) from None

    shape_in = _table(doc, "shape", source, None)
    for k, v in shape_in.items():
        _number(v, source, f"shape.{k}")
    try:
        base = definition.check_shape({k: float(v) for k, v in shape_in.items()})
    except SpecificationError as exc:
        raise _err(source, "[shape]", str(exc)) from None
    ramps_raw = doc.get("shape_ramps", [])
    if not isinstance(ramps_raw, list):
        raise _err(source, "shape_ramps", "expected an array of tables [[shape_ramps]]")
    ramps = []
    for num, r in enumerate(ramps_raw):
        where = f"shape_ramps[{num}]"
        if not isinstance(r, dict) or set(r) - {"name", "to", "start", "duration"}:
            raise _err(source, where, "expected keys name, to, start, duration")
        nm = r.get("name")
        if nm not in base:
            raise _err(source, f"{where}.name", f"unknown shape variable {nm!r}; expected one of "
                       f"{sorted(base)}")
        ramps.append(ShapeRamp(str(nm), base[str(nm)], _number(r.get("to"), source, f"{where}.to"),
                               _number(r.get("start", 0.0), source, f"{where}.start"),
                               _number(r.get("duration", 0.0), source, f"{where}.duration")))
    schedule = ShapeSchedule(base, tuple(ramps))
    try:
        check_shape_condition(definition, base)
    except SpecificationError as exc:
        raise _err(source, "[shape]", str(exc)) from None
    try:
        for t in np.linspace(0.0, duration, 41):
            definition.check_shape(schedule.at(float(t))[0])
            check_shape_condition(definition, schedule.at(float(t))[0], f"shape at t={t:.3g} s")
    except SpecificationError as exc:
        raise _err(source, "shape_ramps", f"the ramped shape becomes unreachable: {exc}") from None

    initial = _initial(robots, definition, trajectory, base, len(ids), source)

    transport = _table(doc, "transport", source, _TRANSPORT_KEYS)
    lease = transport.get("lease_ms", 500)
    if isinstance(lease, bool) or not isinstance(lease, int) or not 100 <= lease <= 60000:
        raise _err(source, "transport.lease_ms", f"expected an integer 100..60000, got {lease!r}")

    security = _table(doc, "security", source, _SECURITY_KEYS)
    security_dir: Path | None = None
    if "dir" in security:
        sdir = security["dir"]
        if not isinstance(sdir, str) or not sdir:
            raise _err(source, "security.dir", f"expected a folder path (string), got {sdir!r}")
        src = Path(source)
        base_dir = src.parent if src.suffix == ".toml" else Path.cwd()
        security_dir = (base_dir / sdir).resolve()

    knowledge = _knowledge(doc, definition, law, source)
    bases = parse_bases(doc.get("bases"), ids, model, limits, source)

    return Scenario(
        name=name, description=desc, source=source, fleet=fleet, definition=definition,
        definition_spec=dspec, ids=tuple(ids), initial=initial, model=model,
        lookahead=lookahead, gains=gains, limits=limits, rate=rate, control_mode=cmode,
        law=law, command_timeout=cmd_timeout, trajectory=trajectory, shape=schedule,
        duration=duration, lease_ms=lease, security_dir=security_dir, knowledge=knowledge,
        bases=bases, raw=doc,
    )


def _knowledge(doc: dict[str, Any], definition: ClusterDefinition, law: LawMode,
               source: str) -> Knowledge:
    """The ``[follower]`` and ``[sensing]`` tables, checked key by key."""
    fol = _table(doc, "follower", source, _FOLLOWER_KEYS)
    sen = _table(doc, "sensing", source, _SENSING_KEYS)
    ff = _option(source, "follower.feedforward", fol.get("feedforward", "leader_velocity"),
                 FEEDFORWARDS)
    rate = (None if "rate" not in sen
            else _number(sen["rate"], source, "sensing.rate", positive=True))
    delay = _number(sen.get("delay", 0.0), source, "sensing.delay")
    noise = _number(sen.get("noise", 0.0), source, "sensing.noise")
    for key, v in (("delay", delay), ("noise", noise)):
        if v < 0:
            raise _err(source, f"sensing.{key}", f"expected a number >= 0, got {v!r}")
    seed = sen.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise _err(source, "sensing.seed", f"expected an integer >= 0, got {seed!r}")
    knowledge = Knowledge(feedforward=ff, rate=rate, delay=delay, noise=noise, seed=seed)
    if not knowledge.exact and (not isinstance(definition, LeadFollower)
                                or law == "centralized"):
        table = "[follower]" if fol else "[sensing]"
        raise _err(source, table, "follower knowledge applies to distributed lead-follower "
                   "clusters only (a lead_follower definition, control.law not centralized)")
    return knowledge


def _initial(robots: dict[str, Any], definition: ClusterDefinition, trajectory: Trajectory,
             shape: dict[str, float], n: int, source: str) -> NDArray[np.float64]:
    if "initial" in robots:
        init = robots["initial"]
        ok = isinstance(init, list) and len(init) == n and all(
            isinstance(p, list) and len(p) == 3 and all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                for x in p) for p in init)
        if not ok:
            raise _err(source, "robots.initial",
                       f"expected {n} poses [x, y, heading], one per robot id, got {init!r}")
        poses = np.asarray(init, dtype=np.float64)
    else:
        ref, _ = trajectory.sample(0.0)
        try:
            poses = formation_poses(definition, ref, shape)
        except (NotInvertibleError, SingularityError) as exc:
            raise _err(source, "robots.initial", f"required here: {exc}") from None
    pert = _number(robots.get("perturbation", 0.0), source, "robots.perturbation")
    if pert > 0:
        seed = robots.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise _err(source, "robots.seed", f"expected an integer, got {seed!r}")
        rng = np.random.default_rng(seed)
        poses = poses + np.column_stack([rng.uniform(-pert, pert, (n, 2)), np.zeros(n)])
    return poses


def load_scenario(path: Path | str) -> Scenario:
    """Read and validate a scenario file."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read scenario file: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{p}: not UTF-8 text: {exc}") from None
    return parse_scenario_text(text, str(p))


def parse_scenario_text(text: str, source: str) -> Scenario:
    """Validate a scenario given as TOML text; ``source`` names it in error messages."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    return _parse(doc, source)


def scenario_names() -> list[str]:
    """Names of the shipped scenarios."""
    return sorted(q.stem for q in SCENARIO_DIR.glob("*.toml"))


def generated_scenario(kind: GeneratedKind, n: int, **overrides: Any) -> Scenario:
    """An N-robot scenario without a file: ``chain``, ``star`` or ``potential``.

    Followers sit 1.5 m apart at bearing pi/2 (north) of their leader; a potential-field
    fleet is a column of robots tied to their predecessors with robot 1 on the goal.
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
    return _parse(doc, f"generated:{kind}:{n}")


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
    ``potential:N``."""
    kept = _KEPT.get(ref)
    if kept is not None:
        return kept
    if ":" in ref and not Path(ref).exists():
        text, _, num = ref.partition(":")
        try:
            n = int(num)
        except ValueError:
            raise ScenarioError(f"{ref}: expected KIND:N with an integer N") from None
        kind = check_option(f"{ref}: kind", text, GENERATED_KINDS, ScenarioError)
        return generated_scenario(kind, n)
    p = Path(ref)
    if p.suffix == ".toml" or p.exists():
        return load_scenario(p)
    shipped = SCENARIO_DIR / f"{ref}.toml"
    if shipped.exists():
        return load_scenario(shipped)
    raise ScenarioError(
        f"{ref}: no such scenario file or shipped scenario; shipped: {', '.join(scenario_names())}"
    )
