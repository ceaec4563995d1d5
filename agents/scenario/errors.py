"""The error of a scenario that cannot be run, and the one helper that words it."""

from __future__ import annotations

from cluster.exceptions import SpecificationError

__all__ = ["ScenarioError", "field_error"]


class ScenarioError(SpecificationError):
    """A scenario file (or generated scenario) that cannot be run; names file and key."""


def field_error(source: str, key: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{source}: {key}: {msg}")
