"""Versioned msgpack codec of the clusterspace messages, with strict validation.

Every payload on the wire is one msgpack map::

    {"v": 1, "k": <kind>, <field>: <value>, ...}

``"v"`` is :data:`SCHEMA_VERSION`, ``"k"`` names the message type (``"state"``, ``"cmd"``,
``"traj"``, ``"shape"``, ``"event"``) and the other keys are the fields of that message's
dataclass, by name. Vectors are arrays of exactly three floats, a provenance (``src``) is a
map or nil, times are seconds since the epoch (``time.time()`` of the sender).

:func:`decode` trusts nothing: a payload that is too long, not msgpack, not a map, of another
schema version or kind, with a missing, mistyped, non-finite, out-of-range or unknown field
raises :class:`~transport.exceptions.MessageError` (and nothing else, whatever the bytes), whose
``reason`` is one of :data:`~transport.exceptions.REJECT_REASONS`. Booleans are never accepted
as numbers; integers are accepted where floats are expected and converted. Fields that have a
default in the dataclass may be left out of a payload; :func:`encode` always writes them all.
:func:`encode` validates in the same way, so whatever it returns decodes.

:func:`to_jsonable` and :func:`json_schema` give the JSON form of the messages, and a JSON
Schema (draft 2020-12) for each type, for recording. :class:`RejectCounter` counts rejected
payloads by reason and rate-limits the log lines about them.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Callable, Mapping
from dataclasses import MISSING, dataclass, field, fields
from typing import Any, Final, TypeVar, overload

import msgpack

from transport.exceptions import MessageError

__all__ = [
    "KINDS",
    "MAX_MESSAGE_BYTES",
    "MAX_NESTING",
    "SCHEMA_VERSION",
    "Command",
    "Event",
    "Message",
    "Provenance",
    "RejectCounter",
    "Shape",
    "State",
    "Trajectory",
    "Vec3",
    "decode",
    "decode_state",
    "encode",
    "encode_state",
    "json_schema",
    "kind_of",
    "to_jsonable",
]

#: Version of the wire schema, sent as ``"v"`` in every message.
SCHEMA_VERSION: Final = 1

#: Longest payload :func:`decode` accepts (and :func:`encode` produces), in bytes.
MAX_MESSAGE_BYTES: Final = 65536

#: Deepest nesting of lists and maps accepted inside ``Event.detail``.
MAX_NESTING: Final = 16

Vec3 = tuple[float, float, float]

_INT_MIN = -(2**63)
_UINT_MAX = 2**64 - 1


@dataclass(frozen=True)
class Provenance:
    """Which leader state a state or command was computed from.

    Parameters
    ----------
    leader : int
        Id of the leader robot whose state was used.
    leader_seq : int
        Sequence number of that leader state.
    origin : float
        Send time (``time.time()``, seconds) at the root of the chain: the leader's own
        ``origin`` if it had one, else the leader state's send time. ``t - origin`` of a
        follower state is the lag accumulated along the chain.
    """

    leader: int
    leader_seq: int
    origin: float


@dataclass(frozen=True)
class State:
    """The state of one robot, published by that robot on ``robot/<id>/state``.

    Parameters
    ----------
    id : int
        Robot id (>= 0).
    seq : int
        Sequence number (>= 0), incremented by one per published state.
    t : float
        Time at which ``pose`` and ``vel`` are valid, taken by the sender just before it
        sends (its ``time.time()``, seconds).
    pose : tuple of 3 float
        ``(x, y, theta)`` in metres and radians.
    vel : tuple of 3 float
        ``(xdot, ydot, thetadot)``.
    src : Provenance or None, default None
        The leader state this state's command was computed from (None for leaders and for
        robots that are commanded centrally).
    role : str, default ""
        Free-form role label (``"leader"``, ``"follower"``...).
    """

    id: int
    seq: int
    t: float
    pose: Vec3
    vel: Vec3
    src: Provenance | None = None
    role: str = ""


@dataclass(frozen=True)
class Command:
    """A velocity command for robot ``id``, from the centralized controller.

    Parameters
    ----------
    id : int
        Robot id the command is for (>= 0).
    seq : int
        Controller's sequence number (>= 0).
    t : float
        Controller's send time, seconds.
    vel : tuple of 3 float
        Commanded ``(xdot, ydot, thetadot)``.
    origin : float
        Oldest send time of the robot states the command was computed from.
    """

    id: int
    seq: int
    t: float
    vel: Vec3
    origin: float


@dataclass(frozen=True)
class Trajectory:
    """A trajectory for the formation, revision ``rev``, starting at time ``t0``.

    Parameters
    ----------
    rev : int
        Revision (>= 0); receivers keep the highest one seen.
    t0 : float
        Start time, seconds.
    spec : dict
        Trajectory description, interpreted by ``cluster``. Checked only structurally here:
        nonempty string keys, values that are int, float, str, bool, a list of numbers or a
        list of lists of numbers.
    """

    rev: int
    t0: float
    spec: dict[str, Any]


@dataclass(frozen=True)
class Shape:
    """Desired values of (some) shape variables of the cluster, revision ``rev``.

    Parameters
    ----------
    rev : int
        Revision (>= 0).
    t : float
        Send time, seconds.
    values : dict of str to float
        Cluster variable name -> desired value.
    ramp : float, default 0.0
        Seconds over which to move to the new values (>= 0; 0 means at once).
    """

    rev: int
    t: float
    values: dict[str, float]
    ramp: float = 0.0


@dataclass(frozen=True)
class Event:
    """Something worth recording: a fault, a mode change, a note.

    Parameters
    ----------
    t : float
        Time of the event, seconds.
    what : str
        Short nonempty name (``"robot_lost"``, ``"trajectory_changed"``...).
    robot : int or None, default None
        Robot concerned, if any.
    detail : dict, default {}
        JSON-like details: string keys; values None, bool, int, finite float, str, lists
        and maps of those (nested at most :data:`MAX_NESTING` deep).
    """

    t: float
    what: str
    robot: int | None = None
    detail: dict[str, Any] = field(default_factory=dict)


Message = State | Command | Trajectory | Shape | Event

#: Wire kind of each message type.
KINDS: Final[dict[type[Any], str]] = {
    State: "state",
    Command: "cmd",
    Trajectory: "traj",
    Shape: "shape",
    Event: "event",
}
_TYPES: Final[dict[str, type[Any]]] = {kind: cls for cls, kind in KINDS.items()}

_Parser = Callable[[Any, str], Any]
_MISSING: Final = object()


# --- field parsers: (wire value, field path) -> normalized value, or MessageError ---


def _is_number(value: object) -> bool:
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
    if number > _UINT_MAX:
        raise MessageError("value", path, "does not fit in 64 bits")
    return number


def _opt_uint(value: Any, path: str) -> int | None:
    return None if value is None else _uint(value, path)


def _float(value: Any, path: str) -> float:
    if not _is_number(value):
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
    if not _INT_MIN <= number <= _UINT_MAX:
        raise MessageError("value", path, "integer does not fit in 64 bits")
    return number


def _number(value: Any, path: str) -> int | float:
    """A number that keeps its int-ness (for the free-form spec)."""
    if not _is_number(value):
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
    provenance: Provenance = _build(Provenance, _map(value, path), path + ".")
    return provenance


def _spec_value(value: Any, path: str) -> Any:
    if isinstance(value, (bool, str)):
        return value
    if _is_number(value):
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
    if _is_number(value):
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
    Trajectory: (("rev", _uint), ("t0", _float), ("spec", _spec)),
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


def _build(cls: type[Any], wire: Mapping[Any, Any], prefix: str = "") -> Any:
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


def kind_of(msg: object) -> str:
    """The wire kind (``"state"``, ``"cmd"``, ...) of a message.

    Parameters
    ----------
    msg : Message
        A message instance.

    Returns
    -------
    str
        Its kind.

    Raises
    ------
    MessageError
        With reason ``"kind"`` if ``msg`` is not one of the message types.
    """
    kind = KINDS.get(type(msg))
    if kind is None:
        raise MessageError("kind", None, f"not a message type: {type(msg).__name__}")
    return kind


def _validated(msg: Message) -> tuple[str, Any]:
    """Re-validate a message instance: its kind and a normalized copy."""
    kind = kind_of(msg)
    raw = {f.name: getattr(msg, f.name) for f in fields(msg)}
    return kind, _build(type(msg), raw)


def _wire_value(value: Any) -> Any:
    if isinstance(value, Provenance):
        return {"leader": value.leader, "leader_seq": value.leader_seq, "origin": value.origin}
    if isinstance(value, tuple):
        return list(value)
    return value


def _fields_dict(msg: Any) -> dict[str, Any]:
    return {f.name: _wire_value(getattr(msg, f.name)) for f in fields(msg)}


def encode(msg: Message) -> bytes:
    """Encode a message into its msgpack wire form.

    Parameters
    ----------
    msg : Message
        The message. Its fields are validated as strictly as :func:`decode` does.

    Returns
    -------
    bytes
        The payload, at most :data:`MAX_MESSAGE_BYTES` long.

    Raises
    ------
    MessageError
        If the message is invalid (non-finite pose, negative id...) or encodes too long.
    """
    try:
        kind, clean = _validated(msg)
        wire: dict[str, Any] = {"v": SCHEMA_VERSION, "k": kind}
        wire.update(_fields_dict(clean))
        payload: bytes = msgpack.packb(wire, use_bin_type=True)
    except MessageError:
        raise
    except RecursionError:
        raise MessageError("value", None, "nested too deep") from None
    except Exception as exc:
        raise MessageError("value", None, f"cannot encode: {exc}") from None
    if len(payload) > MAX_MESSAGE_BYTES:
        raise MessageError("too_large", None, f"{len(payload)} bytes, limit {MAX_MESSAGE_BYTES}")
    return payload


def encode_state(state: State) -> bytes:
    """:func:`encode` for a :class:`State`, without re-validating every field.

    The fast path of a robot agent, which builds its own states 20+ times a second. It gives
    the same bytes as ``encode(state)`` (tests/test_codec.py holds them equal) and still
    refuses what would make the state unreadable: a non-finite number or a negative id or
    sequence number.

    Raises
    ------
    MessageError
        With reason ``"non_finite"`` or ``"value"``, naming the field.
    """
    pose, vel, src = state.pose, state.vel, state.src
    for name, vec in (("pose", pose), ("vel", vel)):
        # x * 0.0 is 0.0 for every finite x and nan for inf and nan: one test for three
        if len(vec) != 3 or vec[0] * 0.0 + vec[1] * 0.0 + vec[2] * 0.0 != 0.0:
            raise MessageError("non_finite", name, f"expected 3 finite floats, got {vec!r}")
    if not math.isfinite(state.t):
        raise MessageError("non_finite", "t", f"got {state.t!r}")
    if state.id < 0 or state.seq < 0:
        raise MessageError("value", "id", f"id and seq must be >= 0, got {state.id}, {state.seq}")
    wire = {"v": SCHEMA_VERSION, "k": "state", "id": state.id, "seq": state.seq,
            "t": float(state.t), "pose": [float(pose[0]), float(pose[1]), float(pose[2])],
            "vel": [float(vel[0]), float(vel[1]), float(vel[2])],
            "src": None if src is None else {"leader": src.leader, "leader_seq": src.leader_seq,
                                             "origin": float(src.origin)},
            "role": state.role}
    payload: bytes = msgpack.packb(wire, use_bin_type=True)
    return payload


_M = TypeVar("_M", State, Command, Trajectory, Shape, Event)


@overload
def decode(
    payload: bytes | bytearray | memoryview, expect: type[_M], *, rid: int | None = None
) -> _M: ...


@overload
def decode(
    payload: bytes | bytearray | memoryview, expect: None = None, *, rid: int | None = None
) -> Message: ...


def decode(
    payload: bytes | bytearray | memoryview,
    expect: type[Any] | None = None,
    *,
    rid: int | None = None,
) -> Message:
    """Decode and strictly validate a payload.

    Parameters
    ----------
    payload : bytes-like
        The received bytes.
    expect : message type or None, default None
        When given, any other kind is rejected with reason ``"kind"``.
    rid : int or None, default None
        When given, a :class:`State` or :class:`Command` whose ``id`` differs is rejected with
        reason ``"id_mismatch"`` (pass the id parsed from the key the payload came on).

    Returns
    -------
    Message
        The message: a frozen dataclass with Python floats, 3-tuples for vectors (typed as
        ``expect`` when that is given).

    Raises
    ------
    MessageError
        Whatever is wrong with the payload; never any other exception.
    """
    try:
        return _decode(payload, expect, rid)
    except MessageError:
        raise
    except RecursionError:
        raise MessageError("value", None, "nested too deep") from None
    except Exception as exc:  # a safety net: validation bugs must not escape as other types
        raise MessageError("value", None, _describe(exc)) from None


def _describe(exc: BaseException) -> str:
    text = str(exc)
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _decode(
    payload: bytes | bytearray | memoryview, expect: type[Message] | None, rid: int | None
) -> Message:
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise MessageError("type", None, f"payload must be bytes, got {type(payload).__name__}")
    size = payload.nbytes if isinstance(payload, memoryview) else len(payload)
    if size > MAX_MESSAGE_BYTES:
        raise MessageError("too_large", None, f"{size} bytes, limit {MAX_MESSAGE_BYTES}")
    try:
        obj = msgpack.unpackb(
            bytes(payload),
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_str_len=MAX_MESSAGE_BYTES,
            max_bin_len=MAX_MESSAGE_BYTES,
            max_array_len=MAX_MESSAGE_BYTES,
            max_map_len=MAX_MESSAGE_BYTES,
            max_ext_len=MAX_MESSAGE_BYTES,
        )
    except Exception as exc:  # ValueError, TypeError, UnicodeDecodeError, msgpack errors...
        raise MessageError("msgpack", None, _describe(exc)) from None
    if not isinstance(obj, dict):
        raise MessageError("not_a_map", None, f"top level is {type(obj).__name__}")
    version = obj.get("v", _MISSING)
    if version is _MISSING:
        raise MessageError("version", "v", "schema version missing")
    if isinstance(version, bool) or not isinstance(version, int) or version != SCHEMA_VERSION:
        raise MessageError("version", "v", f"expected {SCHEMA_VERSION}, got {version!r}")
    kind = obj.get("k", _MISSING)
    if kind is _MISSING:
        raise MessageError("kind", "k", "message kind missing")
    cls = _TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise MessageError("kind", "k", f"unknown message kind {kind!r}")
    if expect is not None and cls is not expect:
        raise MessageError(
            "kind", "k", f"expected {KINDS.get(expect, expect.__name__)!r}, got {kind!r}"
        )
    msg: Message = _build(cls, obj)
    if rid is not None and isinstance(msg, (State, Command)) and msg.id != rid:
        raise MessageError("id_mismatch", "id", f"message id {msg.id}, key says {rid}")
    return msg


_STATE_KEYS: Final = frozenset(("v", "k", "id", "seq", "t", "pose", "vel", "src", "role"))
_SRC_KEYS: Final = frozenset(("leader", "leader_seq", "origin"))


def _fast_float(x: Any) -> bool:
    return type(x) is float and math.isfinite(x)


def _fast_uint(x: Any) -> bool:
    return type(x) is int and 0 <= x <= _UINT_MAX


def _fast_vec3(x: Any) -> bool:
    # three floats, all finite: x * 0.0 is 0.0 for a finite x and nan for inf and nan
    return (type(x) is list and len(x) == 3 and type(x[0]) is float and type(x[1]) is float
            and type(x[2]) is float and x[0] * 0.0 + x[1] * 0.0 + x[2] * 0.0 == 0.0)


def decode_state(payload: bytes | bytearray | memoryview, *, rid: int | None = None) -> State:
    """``decode(payload, State, rid=rid)``, faster for well-formed states.

    The fast path of a follower, which decodes its leader's state 20+ times a second. It takes
    only payloads in the exact form :func:`encode` writes (every field present, floats as
    floats), which :func:`decode` accepts too, and gives the same :class:`State`; anything
    else goes through :func:`decode`, so the result and every rejection reason are exactly
    :func:`decode`'s (tests/test_state_encoding.py holds them equal).

    Raises
    ------
    MessageError
        As :func:`decode` does.
    """
    if type(payload) is bytes and len(payload) <= MAX_MESSAGE_BYTES:
        try:
            obj = msgpack.unpackb(payload, raw=False, strict_map_key=True)
        except Exception:
            obj = None
        if (type(obj) is dict and obj.keys() == _STATE_KEYS and type(obj["v"]) is int
                and obj["v"] == SCHEMA_VERSION and obj["k"] == "state"
                and _fast_uint(obj["id"]) and _fast_uint(obj["seq"]) and _fast_float(obj["t"])
                and _fast_vec3(obj["pose"]) and _fast_vec3(obj["vel"])
                and type(obj["role"]) is str):
            src = obj["src"]
            prov: Provenance | None = None
            if (type(src) is dict and src.keys() == _SRC_KEYS and _fast_uint(src["leader"])
                    and _fast_uint(src["leader_seq"]) and _fast_float(src["origin"])):
                prov = Provenance(src["leader"], src["leader_seq"], src["origin"])
            if src is None or prov is not None:
                if rid is not None and obj["id"] != rid:
                    raise MessageError("id_mismatch", "id",
                                       f"message id {obj['id']}, key says {rid}")
                p, v = obj["pose"], obj["vel"]
                return State(id=obj["id"], seq=obj["seq"], t=obj["t"], pose=(p[0], p[1], p[2]),
                             vel=(v[0], v[1], v[2]), src=prov, role=obj["role"])
    return decode(payload, State, rid=rid)


def to_jsonable(msg: Message) -> dict[str, Any]:
    """The JSON form of a message, for recording.

    Parameters
    ----------
    msg : Message
        The message (validated like :func:`encode` does).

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
        kind, clean = _validated(msg)
    except RecursionError:
        raise MessageError("value", None, "nested too deep") from None
    out: dict[str, Any] = {"kind": kind}
    out.update(_fields_dict(clean))
    return out


# --- JSON Schema ---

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
    Trajectory: {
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
        A message type: :class:`State`, :class:`Command`, :class:`Trajectory`,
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
        "title": f"clusterspace.{kind.__name__}",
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


class RejectCounter:
    """Counts rejected payloads by reason and rate-limits the log lines about them.

    Parameters
    ----------
    interval : float, default 1.0
        Shortest time in seconds between two log lines (:meth:`should_log`).

    Examples
    --------
    >>> counter = RejectCounter()
    >>> counter.add("msgpack")
    >>> counter.should_log(100.0), counter.should_log(100.5), counter.should_log(101.0)
    (True, False, True)
    """

    def __init__(self, interval: float = 1.0) -> None:
        if isinstance(interval, bool) or not _is_number(interval) or not interval >= 0:
            raise ValueError(f"interval: must be a number >= 0, got {interval!r}")
        self._interval = float(interval)
        self._counts: dict[str, int] = {}
        self._total = 0
        self._last_log: float | None = None

    def __repr__(self) -> str:
        return f"RejectCounter(total={self._total}, by_reason={self._counts!r})"

    def add(self, reason: str) -> None:
        """Count one rejected payload.

        Parameters
        ----------
        reason : str
            Why it was rejected, normally one of :data:`REJECT_REASONS` (others are counted
            too, under their own name).
        """
        self._counts[reason] = self._counts.get(reason, 0) + 1
        self._total += 1

    @property
    def total(self) -> int:
        """Number of rejected payloads so far."""
        return self._total

    @property
    def by_reason(self) -> dict[str, int]:
        """Rejections per reason (a copy)."""
        return dict(self._counts)

    def should_log(self, now: float | None = None) -> bool:
        """Whether a log line may be written now (at most one per ``interval``).

        Parameters
        ----------
        now : float or None, default None
            Current time in seconds (any monotonic clock); ``time.monotonic()`` if None.

        Returns
        -------
        bool
            True at most once per ``interval`` (a True answer starts a new interval).
        """
        current = time.monotonic() if now is None else float(now)
        if self._last_log is not None and current - self._last_log < self._interval:
            return False
        self._last_log = current
        return True
