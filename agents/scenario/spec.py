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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Final, Literal, get_args

import numpy as np
from numpy.typing import NDArray

from agents.scenario.bases import BaseSpec, parse_bases, sim_base
from agents.scenario.definition import build_definition
from agents.scenario.errors import ScenarioError, field_error
from agents.scenario.fields import int_list, number, option, table
from cluster.base import ClusterDefinition
from cluster.conditioning import check_shape_condition
from cluster.control import Gains, VelocityLimits
from cluster.exceptions import NotInvertibleError, SingularityError, SpecificationError
from cluster.formation import formation_poses
from cluster.leadfollower import LeadFollower
from cluster.options import (
    FEEDFORWARDS,
    LAW_MODES,
    ROBOT_MODELS,
    LawMode,
    RobotModel,
)
from cluster.potential import PotentialField
from cluster.sensing import Knowledge
from cluster.trajectory import ShapeRamp, ShapeSchedule, Trajectory, trajectory_from_spec

__all__ = [
    "CONTROL_MODES",
    "GENERATED_KINDS",
    "ControlMode",
    "GeneratedKind",
    "Scenario",
    "parse_document",
]


#: How agents run their control: a fixed-rate loop, or a follower stepping on each new leader
#: state.
ControlMode = Literal["periodic", "event"]
#: The kinds of generated scenarios (``chain:N``, ``star:N``, ``potential:N``).
GeneratedKind = Literal["chain", "star", "potential"]

#: Allowed values of :data:`ControlMode`.
CONTROL_MODES: Final[tuple[ControlMode, ...]] = get_args(ControlMode)
#: Allowed values of :data:`GeneratedKind`.
GENERATED_KINDS: Final[tuple[GeneratedKind, ...]] = get_args(GeneratedKind)

_TOP = {"name", "description", "duration", "fleet", "definition", "robots", "gains", "limits",
        "control", "trajectory", "shape", "shape_ramps", "transport", "security", "follower",
        "sensing", "bases"}
_ROBOT_KEYS = {"ids", "initial", "model", "lookahead", "perturbation", "seed"}
_CONTROL_KEYS = {"rate", "mode", "law", "command_timeout"}
_TRANSPORT_KEYS = {"lease_ms"}
_SECURITY_KEYS = {"dir"}
_FOLLOWER_KEYS = {"feedforward"}
_SENSING_KEYS = {"rate", "delay", "noise", "seed"}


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


def parse_document(doc: dict[str, Any], source: str, folder: Path | None = None) -> Scenario:
    """Validate a scenario's TOML document; ``source`` names it in error messages, ``folder``
    is where ``[security] dir`` is relative to (default: ``source``'s folder when it is a
    ``.toml`` path, else the working directory)."""
    unknown = sorted(set(doc) - _TOP)
    if unknown:
        raise field_error(source, "top level", f"unknown key(s) {unknown}; expected some of "
                   f"{sorted(_TOP)}")
    name = doc.get("name")
    if not isinstance(name, str) or not name:
        raise field_error(source, "name", "missing or not a string")
    fleet = doc.get("fleet", name)
    if not isinstance(fleet, str) or not fleet or not all(
        ch.isalnum() or ch in "_-" for ch in fleet
    ):
        raise field_error(source, "fleet", f"expected letters, digits, '_' or '-', got {fleet!r}")
    desc = doc.get("description", "")
    if not isinstance(desc, str):
        raise field_error(source, "description", "expected a string")
    duration = number(doc.get("duration", 60.0), source, "duration", positive=True)

    robots = table(doc, "robots", source, _ROBOT_KEYS, required=True)
    if "ids" not in robots:
        raise field_error(source, "robots.ids", "missing (list of robot ids, e.g. [1, 2, 3])")
    ids = int_list(robots["ids"], source, "robots.ids")
    if len(set(ids)) != len(ids) or any(i < 0 for i in ids):
        raise field_error(source, "robots.ids", f"ids must be distinct integers >= 0, got {ids}")
    model = option(source, "robots.model", robots.get("model", "holonomic"), ROBOT_MODELS)
    lookahead = number(robots.get("lookahead", 0.2), source, "robots.lookahead", positive=True)

    dspec = table(doc, "definition", source, None, required=True)
    definition = build_definition(dspec, ids, source)

    try:
        gains = Gains.from_mapping(table(doc, "gains", source, None), f"{source}: [gains]")
        limits = VelocityLimits.from_mapping(table(doc, "limits", source, None),
                                             f"{source}: [limits]")
    except ScenarioError:
        raise
    except SpecificationError as exc:
        raise ScenarioError(str(exc) if source in str(exc) else f"{source}: {exc}") from None

    control = table(doc, "control", source, _CONTROL_KEYS)
    rate = number(control.get("rate", 20.0), source, "control.rate", positive=True)
    cmode = option(source, "control.mode", control.get("mode", "periodic"), CONTROL_MODES)
    law = option(source, "control.law", control.get("law", "auto"), LAW_MODES)
    cmd_timeout = number(control.get("command_timeout", 0.5), source, "control.command_timeout",
                          positive=True)
    if law == "distributed" and not isinstance(definition, LeadFollower | PotentialField):
        raise field_error(source, "control.law", f"{dspec['type']} is centralized; it cannot run "
                   "distributed")
    if law == "centralized" and isinstance(definition, PotentialField):
        raise field_error(source, "control.law",
                          "potential fields run with the distributed gradient law")

    tspec = table(doc, "trajectory", source, None)
    try:
        trajectory = trajectory_from_spec(tspec or {"type": "sine"}, f"{source}: [trajectory]")
    except SpecificationError as exc:
        raise ScenarioError(str(exc)) from None

    shape_in = table(doc, "shape", source, None)
    for k, v in shape_in.items():
        number(v, source, f"shape.{k}")
    try:
        base = definition.check_shape({k: float(v) for k, v in shape_in.items()})
    except SpecificationError as exc:
        raise field_error(source, "[shape]", str(exc)) from None
    ramps_raw = doc.get("shape_ramps", [])
    if not isinstance(ramps_raw, list):
        raise field_error(source, "shape_ramps", "expected an array of tables [[shape_ramps]]")
    ramps = []
    for num, r in enumerate(ramps_raw):
        where = f"shape_ramps[{num}]"
        if not isinstance(r, dict) or set(r) - {"name", "to", "start", "duration"}:
            raise field_error(source, where, "expected keys name, to, start, duration")
        nm = r.get("name")
        if nm not in base:
            raise field_error(source, f"{where}.name",
                              f"unknown shape variable {nm!r}; expected one of "
                       f"{sorted(base)}")
        ramps.append(ShapeRamp(str(nm), base[str(nm)], number(r.get("to"), source, f"{where}.to"),
                               number(r.get("start", 0.0), source, f"{where}.start"),
                               number(r.get("duration", 0.0), source, f"{where}.duration")))
    schedule = ShapeSchedule(base, tuple(ramps))
    try:
        check_shape_condition(definition, base)
    except SpecificationError as exc:
        raise field_error(source, "[shape]", str(exc)) from None
    try:
        for t in np.linspace(0.0, duration, 41):
            definition.check_shape(schedule.at(float(t))[0])
            check_shape_condition(definition, schedule.at(float(t))[0], f"shape at t={t:.3g} s")
    except SpecificationError as exc:
        raise field_error(source, "shape_ramps",
                          f"the ramped shape becomes unreachable: {exc}") from None

    initial = _initial(robots, definition, trajectory, base, len(ids), source)

    transport = table(doc, "transport", source, _TRANSPORT_KEYS)
    lease = transport.get("lease_ms", 500)
    if isinstance(lease, bool) or not isinstance(lease, int) or not 100 <= lease <= 60000:
        raise field_error(source, "transport.lease_ms",
                          f"expected an integer 100..60000, got {lease!r}")

    security = table(doc, "security", source, _SECURITY_KEYS)
    security_dir: Path | None = None
    if "dir" in security:
        sdir = security["dir"]
        if not isinstance(sdir, str) or not sdir:
            raise field_error(source, "security.dir",
                              f"expected a folder path (string), got {sdir!r}")
        src = Path(source)
        base_dir = folder or (src.parent if src.suffix == ".toml" else Path.cwd())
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
    fol = table(doc, "follower", source, _FOLLOWER_KEYS)
    sen = table(doc, "sensing", source, _SENSING_KEYS)
    ff = option(source, "follower.feedforward", fol.get("feedforward", "leader_velocity"),
                 FEEDFORWARDS)
    rate = (None if "rate" not in sen
            else number(sen["rate"], source, "sensing.rate", positive=True))
    delay = number(sen.get("delay", 0.0), source, "sensing.delay")
    noise = number(sen.get("noise", 0.0), source, "sensing.noise")
    for key, v in (("delay", delay), ("noise", noise)):
        if v < 0:
            raise field_error(source, f"sensing.{key}", f"expected a number >= 0, got {v!r}")
    seed = sen.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise field_error(source, "sensing.seed", f"expected an integer >= 0, got {seed!r}")
    knowledge = Knowledge(feedforward=ff, rate=rate, delay=delay, noise=noise, seed=seed)
    if not knowledge.exact and (not isinstance(definition, LeadFollower)
                                or law == "centralized"):
        where = "[follower]" if fol else "[sensing]"
        raise field_error(source, where, "follower knowledge applies to distributed lead-follower "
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
            raise field_error(source, "robots.initial",
                       f"expected {n} poses [x, y, heading], one per robot id, got {init!r}")
        poses = np.asarray(init, dtype=np.float64)
    else:
        ref, _ = trajectory.sample(0.0)
        try:
            poses = formation_poses(definition, ref, shape)
        except (NotInvertibleError, SingularityError) as exc:
            raise field_error(source, "robots.initial", f"required here: {exc}") from None
    pert = number(robots.get("perturbation", 0.0), source, "robots.perturbation")
    if pert > 0:
        seed = robots.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise field_error(source, "robots.seed", f"expected an integer, got {seed!r}")
        rng = np.random.default_rng(seed)
        poses = poses + np.column_stack([rng.uniform(-pert, pert, (n, 2)), np.zeros(n)])
    return poses


