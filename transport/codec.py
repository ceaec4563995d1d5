"""Versioned msgpack codec of the clusterspace messages, with strict validation.

Every payload on the wire is one msgpack map::

    {"v": 1, "k": <kind>, <field>: <value>, ...}

``"v"`` is :data:`~transport.messages.SCHEMA_VERSION`, ``"k"`` names the message type
(``"state"``, ``"cmd"``, ``"traj"``, ``"shape"``, ``"event"``) and the other keys are the
fields of that message's dataclass (:mod:`transport.messages`), by name. Vectors are arrays of
exactly three floats, a provenance (``src``) is a map or nil.

:func:`decode` trusts nothing: a payload that is too long, not msgpack, not a map, of another
schema version or kind, with a missing, mistyped, non-finite, out-of-range or unknown field
raises :class:`~transport.exceptions.MessageError` (and nothing else, whatever the bytes), whose
``reason`` is one of :data:`~transport.exceptions.REJECT_REASONS` (the field rules are in
:mod:`transport.validation`). :func:`encode` writes every field and validates in the same way,
so whatever it returns decodes. :func:`encode_state` and :func:`decode_state` are the robots'
fast paths, with the same bytes and results. :class:`RejectCounter` counts rejected payloads
by reason and rate-limits the log lines about them.
"""

from __future__ import annotations

import math
import time
from typing import Any, Final, TypeVar, overload

import msgpack

from transport.exceptions import MessageError
from transport.messages import (
    KINDS,
    MAX_MESSAGE_BYTES,
    SCHEMA_VERSION,
    Command,
    Event,
    Message,
    Provenance,
    Shape,
    State,
    TrajectoryMsg,
)
from transport.validation import UINT_MAX, build_message, is_number, normalized, wire_fields

__all__ = ["RejectCounter", "decode", "decode_state", "encode", "encode_state"]

_TYPES: Final[dict[str, type[Any]]] = {kind: cls for cls, kind in KINDS.items()}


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
        kind, clean = normalized(msg)
        wire: dict[str, Any] = {"v": SCHEMA_VERSION, "k": kind}
        wire.update(wire_fields(clean))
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


_M = TypeVar("_M", State, Command, TrajectoryMsg, Shape, Event)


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
    if "v" not in obj:
        raise MessageError("version", "v", "schema version missing")
    version = obj["v"]
    if isinstance(version, bool) or not isinstance(version, int) or version != SCHEMA_VERSION:
        raise MessageError("version", "v", f"expected {SCHEMA_VERSION}, got {version!r}")
    if "k" not in obj:
        raise MessageError("kind", "k", "message kind missing")
    kind = obj["k"]
    cls = _TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise MessageError("kind", "k", f"unknown message kind {kind!r}")
    if expect is not None and cls is not expect:
        raise MessageError(
            "kind", "k", f"expected {KINDS.get(expect, expect.__name__)!r}, got {kind!r}"
        )
    msg: Message = build_message(cls, obj)
    if rid is not None and isinstance(msg, (State, Command)) and msg.id != rid:
        raise MessageError("id_mismatch", "id", f"message id {msg.id}, key says {rid}")
    return msg


_STATE_KEYS: Final = frozenset(("v", "k", "id", "seq", "t", "pose", "vel", "src", "role"))
_SRC_KEYS: Final = frozenset(("leader", "leader_seq", "origin"))


def _fast_float(x: Any) -> bool:
    return type(x) is float and math.isfinite(x)


def _fast_uint(x: Any) -> bool:
    return type(x) is int and 0 <= x <= UINT_MAX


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
        if isinstance(interval, bool) or not is_number(interval) or not interval >= 0:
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
