"""Strict validation of message fields: what :mod:`transport.codec` and the JSON form accept.

Each field of each message type (:mod:`transport.messages`) has a parser that takes a wire
value and its path (``"pose"``, ``"src.leader"``) and returns the normalized value or raises
:class:`~transport.exceptions.MessageError`. Booleans are never accepted as numbers; integers
are accepted where floats are expected and converted. Fields with a default in the dataclass
may be absent; unknown fields are refused. :func:`build_message` builds a message from a wire
map, :func:`normalized` re-validates an instance, :func:`wire_fields` gives its fields in wire
form.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import MISSING, fields
from typing import Any, Final

from transport.exceptions import MessageError
from transport.messages import (
    MAX_NESTING,
    Command,
    Event,
    Message,
    Provenance,
    Shape,
    State,
    TrajectoryMsg,
    Vec3,
    kind_of,
)

__all__ = ["UINT_MAX", "build_message", "is_number", "normalized", "wire_fields"]

_INT_MIN = -(2**63)
#: Largest unsigned integer a field takes (64 bits).
UINT_MAX: Final = 2**64 - 1

_Parser = Callable[[Any, str], Any]
_MISSING: Final = object()


def is_number(value: object) -> bool:
    """Whether ``value`` is a real number (an int or a float, never a bool)."""
    t = type(value)
    if t is float or t is int:  # the common case, without the slow abstract-class check
        return True
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _uint(value: Any, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise MessageError("type", path, f"expected an integer, got {type(value).__name__}")
    number = int(value)
    if number < 0:
        raise MessageError("value", path, f"must be >= 0, got {number}")
    if number > UINT_MAX:
        raise MessageError("value", path, "does not fit in 64 bits")
    return number


def _opt_uint(value: Any, path: str) -> int | None:
    return None if value is None else _uint(value, path)


def _float(value: Any, path: str) -> float:
    if not is_number(value):
        raise MessageError("type", path, f"expected a number, got {type(value).__name__}")
    try:
        number = float(value)
    except (OverflowError, ValueError, TypeError):
        raise MessageError("non_finite", path, "number out of float range") from None
    if not math.isfinite(number):
        raise MessageError("non_finite", path, f"{number!r} is not finite")
    return number


def _nonneg_float(value: Any, path: str) -> float:
    number = _float(value, path)
    if number < 0.0:
        raise MessageError("value", path, f"must be >= 0, got {number}")
    return number


def _vec3(value: Any, path: str) -> Vec3:
    if not isinstance(value, (list, tuple)):
        raise MessageError("type", path, f"expected an array, got {type(value).__name__}")
    if len(value) != 3:
        raise MessageError("value", path, f"expected exactly 3 numbers, got {len(value)}")
    return (
        _float(value[0], f"{path}[0]"),
        _float(value[1], f"{path}[1]"),
        _float(value[2], f"{path}[2]"),
    )


def _str(value: Any, path: str) -> str:
    if not isinstance(value, str):
        raise MessageError("type", path, f"expected a string, got {type(value).__name__}")
    return value


def _nonempty_str(value: Any, path: str) -> str:
    text = _str(value, path)
    if not text:
        raise MessageError("value", path, "must not be empty")
    return text


def _key(key: Any, path: str) -> str:
    if not isinstance(key, str):
        raise MessageError("type", path, f"map keys must be strings, got {type(key).__name__}")
    if not key:
        raise MessageError("value", path, "map keys must not be empty")
    return key


def _plain_int(value: Any, path: str) -> int:
    number = int(value)
    if not _INT_MIN <= number <= UINT_MAX:
        raise MessageError("value", path, "integer does not fit in 64 bits")
    return number


def _number(value: Any, path: str) -> int | float:
    """A number that keeps its int-ness (for the free-form spec)."""
    if not is_number(value):
        raise MessageError("type", path, f"expected a number, got {type(value).__name__}")
    if isinstance(value, numbers.Integral):
        return _plain_int(value, path)
    return _float(value, path)


def _map(value: Any, path: str) -> Mapping[Any, Any]:
    if not isinstance(value, Mapping):
        raise MessageError("type", path, f"expected a map, got {type(value).__name__}")
    return value


def _provenance(value: Any, path: str) -> Provenance | None:
    if value is None:
        return None
    if isinstance(value, Provenance):
        value = {f.name: getattr(value, f.name) for f in fields(Provenance)}
    provenance: Provenance = build_message(Provenance, _map(value, path), path + ".")
    return provenance


def _spec_value(value: Any, path: str) -> Any:
    if isinstance(value, (bool, str)):
        return value
    if is_number(value):
        return _number(value, path)
    if isinstance(value, (list, tuple)):
        items: list[Any] = []
        for i, item in enumerate(value):
            item_path = f"{path}[{i}]"
            if isinstance(item, (list, tuple)):
                items.append([_number(x, f"{item_path}[{j}]") for j, x in enumerate(item)])
            else:
                items.append(_number(item, item_path))
        return items
    raise MessageError(
        "type",
        path,
        "expected int, float, str, bool, a list of numbers or a list of lists of numbers, "
        f"got {type(value).__name__}",
    )


def _spec(value: Any, path: str) -> dict[str, Any]:
    return {_key(k, path): _spec_value(v, f"{path}.{k}") for k, v in _map(value, path).items()}


def _values(value: Any, path: str) -> dict[str, float]:
    return {_key(k, path): _float(v, f"{path}.{k}") for k, v in _map(value, path).items()}


def _json_value(value: Any, path: str, depth: int) -> Any:
    if value is None or isinstance(value, (bool, str)):
        return value
    if is_number(value):
        return _number(value, path)
    if depth >= MAX_NESTING:
        raise MessageError("value", path, f"nested deeper than {MAX_NESTING} levels")
    if isinstance(value, (list, tuple)):
        return [_json_value(x, f"{path}[{i}]", depth + 1) for i, x in enumerate(value)]
    if isinstance(value, Mapping):
        return {
            _str_key(k, path): _json_value(v, f"{path}.{k}", depth + 1) for k, v in value.items()
        }
    raise MessageError("type", path, f"expected a JSON-like value, got {type(value).__name__}")


def _detail(value: Any, path: str) -> dict[str, Any]:
    return {
        _str_key(k, path): _json_value(v, f"{path}.{k}", 1) for k, v in _map(value, path).items()
    }


def _str_key(key: Any, path: str) -> str:
    if not isinstance(key, str):
        raise MessageError("type", path, f"map keys must be strings, got {key!r}")
    return key


# (field name, parser) of every message type, in dataclass order.
_FIELD_PARSERS: Final[dict[type[Any], tuple[tuple[str, _Parser], ...]]] = {
    Provenance: (("leader", _uint), ("leader_seq", _uint), ("origin", _float)),
    State: (
        ("id", _uint),
        ("seq", _uint),
        ("t", _float),
        ("pose", _vec3),
        ("vel", _vec3),
        ("src", _provenance),
        ("role", _str),
    ),
    Command: (("id", _uint), ("seq", _uint), ("t", _float), ("vel", _vec3), ("origin", _float)),
    TrajectoryMsg: (("rev", _uint), ("t0", _float), ("spec", _spec)),
    Shape: (("rev", _uint), ("t", _float), ("values", _values), ("ramp", _nonneg_float)),
    Event: (("t", _float), ("what", _nonempty_str), ("robot", _opt_uint), ("detail", _detail)),
}


def _constant(value: Any) -> Callable[[], Any]:
    return lambda: value


def _defaults(cls: type[Any]) -> dict[str, Callable[[], Any]]:
    """Factories for the fields of ``cls`` that have a default."""
    out: dict[str, Callable[[], Any]] = {}
    for f in fields(cls):
        if f.default_factory is not MISSING:
            out[f.name] = f.default_factory
        elif f.default is not MISSING:
            out[f.name] = _constant(f.default)
    return out


_DEFAULTS: Final[dict[type[Any], dict[str, Callable[[], Any]]]] = {
    cls: _defaults(cls) for cls in _FIELD_PARSERS
}
_FIELD_NAMES: Final[dict[type[Any], frozenset[str]]] = {
    cls: frozenset(name for name, _ in parsers) for cls, parsers in _FIELD_PARSERS.items()
}


def build_message(cls: type[Any], wire: Mapping[Any, Any], prefix: str = "") -> Any:
    """Validate the fields of ``wire`` (without ``v``/``k``) and build a ``cls``."""
    names = _FIELD_NAMES[cls]
    reserved = ("v", "k") if not prefix else ()
    for key in wire:
        if key not in names and key not in reserved:
            shown = key if isinstance(key, str) else repr(key)
            raise MessageError("value", f"{prefix}{shown}", f"unknown field for {cls.__name__}")
    kwargs: dict[str, Any] = {}
    defaults = _DEFAULTS[cls]
    for name, parser in _FIELD_PARSERS[cls]:
        raw = wire.get(name, _MISSING)
        if raw is _MISSING:
            if name not in defaults:
                raise MessageError("missing", f"{prefix}{name}", f"required by {cls.__name__}")
            kwargs[name] = defaults[name]()
        else:
            kwargs[name] = parser(raw, f"{prefix}{name}")
    return cls(**kwargs)


def normalized(msg: Message) -> tuple[str, Any]:
    """Re-validate a message instance: its kind and a normalized copy."""
    kind = kind_of(msg)
    raw = {f.name: getattr(msg, f.name) for f in fields(msg)}
    return kind, build_message(type(msg), raw)


def _wire_value(value: Any) -> Any:
    if isinstance(value, Provenance):
        return {"leader": value.leader, "leader_seq": value.leader_seq, "origin": value.origin}
    if isinstance(value, tuple):
        return list(value)
    return value


def wire_fields(msg: Any) -> dict[str, Any]:
    """The fields of a message by name, with lists for vectors and a map for ``src``."""
    return {f.name: _wire_value(getattr(msg, f.name)) for f in fields(msg)}
