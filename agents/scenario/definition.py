"""A scenario's ``[definition]`` table made into a cluster definition of :mod:`cluster`."""

from __future__ import annotations

from typing import Any, Final, Literal, get_args

from agents.scenario.errors import ScenarioError, field_error
from agents.scenario.fields import number, option, pairs
from cluster.base import ClusterDefinition
from cluster.exceptions import SpecificationError
from cluster.leadfollower import LeadFollower
from cluster.options import (
    BEARINGS,
    GRADIENTS,
    PSI_DIRECTIONS,
)
from cluster.potential import PotentialField
from cluster.structure import VirtualStructure
from cluster.triangle import TriangleCentroid

__all__ = ["DEFINITIONS", "DefinitionType", "build_definition"]


#: The ``[definition] type`` of a scenario.
DefinitionType = Literal["triangle", "lead_follower", "potential_field", "virtual_structure"]


#: Allowed values of :data:`DefinitionType`.
DEFINITIONS: Final[tuple[DefinitionType, ...]] = get_args(DefinitionType)


_DEF_KEYS = {
    "triangle": {"type", "heading_offset"},
    "lead_follower": {"type", "parents", "bearing", "psi_direction"},
    "potential_field": {"type", "edges", "goals", "leaders", "metric", "xi", "xi_goal",
                        "heading_gain", "repulsion_radius", "repulsion_gain", "gradient"},
    "virtual_structure": {"type", "points", "heading_offset"},
}


def build_definition(spec: dict[str, Any], ids: list[int], source: str) -> ClusterDefinition:
    kind = option(source, "definition.type", spec.get("type"), DEFINITIONS)
    unknown = sorted(set(spec) - _DEF_KEYS[kind])
    if unknown:
        raise field_error(source, "[definition]", f"unknown key(s) {unknown} for type {kind!r}; "
                   f"expected some of {sorted(_DEF_KEYS[kind])}")
    index = {rid: k for k, rid in enumerate(ids)}

    def idx(rid: Any, key: str) -> int:
        if rid not in index:
            raise field_error(source, key, f"robot id {rid!r} is not in robots.ids {ids}")
        return index[rid]

    try:
        if kind == "triangle":
            if len(ids) != 3:
                raise field_error(source, "robots.ids",
                           f"the triangle definition needs exactly 3 robots, got {len(ids)}")
            off = number(spec.get("heading_offset", 0.0), source, "definition.heading_offset")
            return TriangleCentroid(heading_offset=off, labels=(ids[0], ids[1], ids[2]))
        if kind == "lead_follower":
            par_spec = spec.get("parents")
            if not isinstance(par_spec, dict) or not par_spec:
                raise field_error(source, "definition.parents",
                           'expected a table of follower id = leader id, e.g. {"2" = 1, "3" = 2}')
            parents = [-1] * len(ids)
            for fid, lid in par_spec.items():
                try:
                    fi = int(fid)
                except ValueError:
                    raise field_error(source, f"definition.parents.{fid}",
                               "follower ids must be integers") from None
                if isinstance(lid, bool) or not isinstance(lid, int):
                    raise field_error(source, f"definition.parents.{fid}",
                               f"expected a leader id (integer), got {lid!r}")
                parents[idx(fi, f"definition.parents.{fid}")] = idx(
                    lid, f"definition.parents.{fid}")
            bearing = option(source, "definition.bearing", spec.get("bearing", "global"),
                              BEARINGS)
            direction = option(source, "definition.psi_direction",
                                spec.get("psi_direction", "leader_to_follower"), PSI_DIRECTIONS)
            return LeadFollower(parents, bearing=bearing, psi_direction=direction, labels=ids)
        if kind == "potential_field":
            edges = [[idx(a, "definition.edges"), idx(b, "definition.edges")]
                     for a, b in pairs(spec.get("edges", []), source, "definition.edges")]
            goals_raw = spec.get("goals", [[ids[0], 0]])
            goals = [[idx(a, "definition.goals"), int(k)]
                     for a, k in pairs(goals_raw, source, "definition.goals")]
            leaders = spec.get("leaders")
            lead = (None if leaders is None
                    else [tuple(p) for p in pairs(leaders, source, "definition.leaders",
                                                   numbers=True)])
            gains = {k: number(spec[k], source, f"definition.{k}")
                     for k in ("xi", "xi_goal", "heading_gain", "repulsion_radius",
                               "repulsion_gain") if k in spec}
            gradient = option(source, "definition.gradient", spec.get("gradient", "robot"),
                               GRADIENTS)
            return PotentialField(
                len(ids), [tuple(e) for e in edges], [tuple(g) for g in goals],  # type: ignore[misc]
                leaders=lead, metric=spec.get("metric", "vector"), gradient=gradient,
                labels=ids, **gains)
        pts = pairs(spec.get("points"), source, "definition.points", numbers=True)
        if len(pts) != len(ids):
            raise field_error(source, "definition.points",
                       f"expected one point per robot ({len(ids)}), got {len(pts)}")
        off = number(spec.get("heading_offset", 0.0), source, "definition.heading_offset")
        return VirtualStructure([(float(p[0]), float(p[1])) for p in pts],
                                heading_offset=off, labels=ids)
    except ScenarioError:
        raise
    except SpecificationError as exc:
        raise field_error(source, "[definition]", str(exc)) from None
