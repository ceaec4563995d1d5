"""Scenario overrides from the command line: ``--set table.key=value`` (and the shorthands
``--feedforward``, ``--sensing-rate``, ...), carried in the scenario *reference*.

A reference with overrides is the base reference (a file, a shipped name, ``chain:N``), a
``?`` and ``&``-separated ``key=value`` assignments, like a URL's query::

    chain:40?follower.feedforward=none&sensing.rate=10&gains.ki=0.08

Every process of a fleet gets the scenario as this one string (the launcher passes
``--scenario REF`` to each, the supervisor records it in the run's metadata, the report
resolves it again), so they all resolve the same scenario. A key is a dotted path into the
TOML document (``duration``, ``gains.ki``, ``definition.parents.3``); a value is a TOML value
(``10``, ``0.3``, ``true``, ``[1, 2]``, ``"text"``), or, when it does not read as one, the
text itself (``none``). The overridden document is then validated as a file is, so a bad
key or value is refused naming it (exit status 2). See ``docs/scenarios.md``.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any
from urllib.parse import quote, unquote

from agents.scenario.errors import ScenarioError

__all__ = ["apply_overrides", "parse_assignment", "parse_value", "split_reference",
           "with_assignments"]

#: A dotted key: a TOML bare key, then bare keys or integers (``definition.parents.3``).
_KEY = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*(\.[A-Za-z0-9_-]+)*")
#: Characters an encoded value keeps as they are (``&``, ``=``, ``?``, ``%``, ``#`` and
#: spaces are percent-encoded).
_SAFE = "-._~+:,[]\"'/"


def parse_value(text: str) -> Any:
    """A value as TOML reads it (``10``, ``0.3``, ``true``, ``[1, 2]``, ``"x"``), else the
    text itself (``none``, ``leader_velocity``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_assignment(text: str, where: str = "--set") -> tuple[str, str]:
    """``table.key=value`` split into its key and value text.

    Raises
    ------
    ScenarioError
        No ``=``, or a key that is not a dotted TOML key; the message names ``where`` and the
        assignment.
    """
    key, eq, value = text.partition("=")
    key = key.strip()
    if not eq:
        raise ScenarioError(f"{where} {text!r}: expected KEY=VALUE, e.g. sensing.rate=10")
    if not _KEY.fullmatch(key):
        raise ScenarioError(f"{where} {text!r}: {key!r} is not a dotted key like gains.ki")
    return key, value.strip()


def with_assignments(ref: str, assignments: list[tuple[str, str]]) -> str:
    """``ref`` with ``assignments`` (key, value text) appended, as one reference."""
    if not assignments:
        return ref
    query = "&".join(f"{k}={quote(v, safe=_SAFE)}" for k, v in assignments)
    base, existing = _split(ref)
    return f"{base}?{existing}&{query}" if existing else f"{base}?{query}"


def _split(ref: str) -> tuple[str, str]:
    if "?" not in ref or Path(ref).exists():
        return ref, ""
    base, _, query = ref.partition("?")
    return base, query


def split_reference(ref: str) -> tuple[str, list[tuple[str, Any]]]:
    """The base reference and its overrides (key, value), in order.

    Raises
    ------
    ScenarioError
        An assignment that does not parse (named with the reference).
    """
    base, query = _split(ref)
    out: list[tuple[str, Any]] = []
    for part in query.split("&") if query else []:
        if part:
            key, value = parse_assignment(unquote(part), ref)
            out.append((key, parse_value(value)))
    return base, out


def apply_overrides(doc: dict[str, Any], overrides: list[tuple[str, Any]],
                    source: str) -> dict[str, Any]:
    """A copy of the TOML document ``doc`` with each override set (tables created as
    needed); the scenario is validated afterwards as a file is.

    Raises
    ------
    ScenarioError
        A key whose path goes through a value that is not a table.
    """
    out = _copy(doc)
    for key, value in overrides:
        node = out
        parts = key.split(".")
        for depth, name in enumerate(parts[:-1]):
            nxt = node.setdefault(name, {})
            if not isinstance(nxt, dict):
                where = ".".join(parts[: depth + 1])
                raise ScenarioError(f"{source}: {key}: {where} is not a table "
                                    f"(it is {type(nxt).__name__} {nxt!r})")
            node = nxt
        node[parts[-1]] = value
    return out


def _copy(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: _copy(v) if isinstance(v, dict) else v for k, v in doc.items()}
