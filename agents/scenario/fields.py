"""Readers of a scenario's TOML values: tables, numbers, lists and fixed-set options, each
refusing a bad value with a :class:`~agents.scenario.errors.ScenarioError` naming its key."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, TypeVar

from agents.scenario.errors import ScenarioError, field_error
from cluster.options import (
    check_option,
)

__all__ = ["int_list", "number", "option", "pairs", "table"]


_Option = TypeVar("_Option", bound=str)


def option(source: str, key: str, value: object, allowed: tuple[_Option, ...]) -> _Option:
    """``value`` of the fixed-set option ``key``, or a ScenarioError naming file, key, the
    allowed values and the bad value (:func:`cluster.options.check_option`)."""
    return check_option(f"{source}: {key}", value, allowed, ScenarioError)


def table(doc: Mapping[str, Any], key: str, source: str, allowed: set[str] | None,
           required: bool = False) -> dict[str, Any]:
    v = doc.get(key)
    if v is None:
        if required:
            raise field_error(source, f"[{key}]", "missing table")
        return {}
    if not isinstance(v, dict):
        raise field_error(source, key, f"expected a table, got {type(v).__name__}")
    if allowed is not None:
        unknown = sorted(set(v) - allowed)
        if unknown:
            raise field_error(source, f"[{key}]", f"unknown key(s) {unknown}; expected some of "
                       f"{sorted(allowed)}")
    return dict(v)


def number(v: Any, source: str, key: str, *, positive: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise field_error(source, key, f"expected a finite number, got {v!r}")
    if positive and v <= 0:
        raise field_error(source, key, f"expected a number > 0, got {v!r}")
    return float(v)


def int_list(v: Any, source: str, key: str) -> list[int]:
    if not isinstance(v, list) or not v or not all(
        isinstance(x, int) and not isinstance(x, bool) for x in v
    ):
        raise field_error(source, key, f"expected a non-empty list of integers, got {v!r}")
    return list(v)


def pairs(v: Any, source: str, key: str, *, numbers: bool = False) -> list[list[Any]]:
    ok = isinstance(v, list) and all(
        isinstance(p, list) and len(p) == 2 and all(
            (isinstance(x, int | float) if numbers else isinstance(x, int))
            and not isinstance(x, bool) for x in p) for p in v)
    if not ok:
        kind = "numbers" if numbers else "integers"
        raise field_error(source, key, f"expected a list of [a, b] pairs of {kind}, got {v!r}")
    return list(v)
