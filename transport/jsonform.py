"""The JSON form of the messages and its JSON Schema, as the recording writes them.

:func:`to_jsonable` gives ``{"kind": <kind>, <field>: <value>, ...}`` for a message (validated
as :func:`~transport.codec.encode` validates), :func:`json_schema` a JSON Schema (draft
2020-12) of that form for each message type (:mod:`transport.messages`).
"""

from __future__ import annotations

from typing import Any, Final

from transport.exceptions import MessageError
from transport.messages import (
    KINDS,
    SCHEMA_VERSION,
    Command,
    Event,
    Message,
    Shape,
    State,
    TrajectoryMsg,
)
from transport.validation import normalized, wire_fields

__all__ = ["json_schema", "to_jsonable"]


def to_jsonable(msg: Message) -> dict[str, Any]:
    """The JSON form of a message, for recording.

    Parameters
    ----------
    msg : Message
        The message (validated like :func:`~transport.codec.encode` does).

    Returns
    -------
    dict
        ``{"kind": <kind>, <field>: <value>, ...}`` with lists for vectors and a map (or
        None) for ``src``; :func:`json_schema` describes it. Safe for ``json.dumps``.

    Raises
    ------
    MessageError
        If the message is invalid.
    """
    try:
        kind, clean = normalized(msg)
    except RecursionError:
        raise MessageError("value", None, "nested too deep") from None
    out: dict[str, Any] = {"kind": kind}
    out.update(wire_fields(clean))
    return out


_NUMBER: Final[dict[str, Any]] = {"type": "number"}
_UINT: Final[dict[str, Any]] = {"type": "integer", "minimum": 0}
_VEC3: Final[dict[str, Any]] = {
    "type": "array",
    "items": _NUMBER,
    "minItems": 3,
    "maxItems": 3,
}
_PROVENANCE: Final[dict[str, Any]] = {
    "type": "object",
    "properties": {"leader": _UINT, "leader_seq": _UINT, "origin": _NUMBER},
    "required": ["leader", "leader_seq", "origin"],
    "additionalProperties": False,
}
_SPEC_VALUE: Final[dict[str, Any]] = {
    "anyOf": [
        {"type": "number"},
        {"type": "string"},
        {"type": "boolean"},
        {"type": "array", "items": _NUMBER},
        {"type": "array", "items": {"type": "array", "items": _NUMBER}},
    ]
}
_PROPERTIES: Final[dict[type[Any], dict[str, Any]]] = {
    State: {
        "id": _UINT,
        "seq": _UINT,
        "t": _NUMBER,
        "pose": _VEC3,
        "vel": _VEC3,
        "src": {"anyOf": [{"type": "null"}, _PROVENANCE]},
        "role": {"type": "string"},
    },
    Command: {"id": _UINT, "seq": _UINT, "t": _NUMBER, "vel": _VEC3, "origin": _NUMBER},
    TrajectoryMsg: {
        "rev": _UINT,
        "t0": _NUMBER,
        "spec": {
            "type": "object",
            "propertyNames": {"minLength": 1},
            "additionalProperties": _SPEC_VALUE,
        },
    },
    Shape: {
        "rev": _UINT,
        "t": _NUMBER,
        "values": {
            "type": "object",
            "propertyNames": {"minLength": 1},
            "additionalProperties": _NUMBER,
        },
        "ramp": {"type": "number", "minimum": 0},
    },
    Event: {
        "t": _NUMBER,
        "what": {"type": "string", "minLength": 1},
        "robot": {"anyOf": [{"type": "null"}, _UINT]},
        "detail": {"type": "object"},
    },
}


def json_schema(kind: type[Message]) -> dict[str, Any]:
    """A JSON Schema (draft 2020-12) of the :func:`to_jsonable` form of one message type.

    Parameters
    ----------
    kind : type
        A message type: :class:`State`, :class:`Command`, :class:`TrajectoryMsg`,
        :class:`Shape` or :class:`Event`.

    Returns
    -------
    dict
        The schema (a fresh copy, safe to modify).

    Raises
    ------
    MessageError
        With reason ``"kind"`` if ``kind`` is not a message type.
    """
    name = KINDS.get(kind)
    if name is None:
        raise MessageError("kind", None, f"not a message type: {kind!r}")
    properties: dict[str, Any] = {"kind": {"const": name}}
    properties.update(_PROPERTIES[kind])
    schema: dict[str, Any] = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        # TrajectoryMsg is recorded as "clusterspace.Trajectory", the name recordings carry
        "title": f"clusterspace.{kind.__name__.removesuffix('Msg')}",
        "description": (kind.__doc__ or "").strip().splitlines()[0],
        "$comment": f"clusterspace message schema version {SCHEMA_VERSION}",
        "type": "object",
        "properties": properties,
        "required": list(properties),
        "additionalProperties": False,
    }
    copied: dict[str, Any] = _deep_copy(schema)
    return copied


def _deep_copy(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _deep_copy(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_deep_copy(v) for v in value]
    return value
