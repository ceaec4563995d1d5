"""Unit tests of transport's codec, key expressions and session settings (no network).

The codec is held to: exact round trips of every message type, one rejection reason per kind
of bad payload, and fuzzing (random bytes, random msgpack structures, mutated valid messages)
that must only ever yield a valid message or a MessageError.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import socket
from dataclasses import replace
from pathlib import Path
from typing import Any

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from transport import (
    KINDS,
    MAX_MESSAGE_BYTES,
    REJECT_REASONS,
    SCHEMA_VERSION,
    Command,
    ConfigError,
    Event,
    FleetKeys,
    Message,
    MessageError,
    Provenance,
    RejectCounter,
    SessionSettings,
    Shape,
    State,
    TrajectoryMsg,
    add_session_args,
    build_config,
    decode,
    encode,
    free_port,
    json_schema,
    kind_of,
    settings_from_args,
    to_jsonable,
)
from transport.config import _ephemeral_low

__all__: list[str] = []

# --- round trips ---

ROUND_TRIP: list[tuple[str, Message]] = [
    ("state", State(0, 0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))),
    (
        "state_with_src",
        State(
            3,
            17,
            1.7e9 + 0.123456,
            (1.5, -2.25, 3.14159),
            (0.3, 0.0, -0.1),
            Provenance(leader=1, leader_seq=16, origin=1.7e9),
            role="follower",
        ),
    ),
    ("state_big_ids", State(2**63, 2**64 - 1, -5.0, (1e300, -1e-300, 0.0), (0.0, 0.0, 0.0))),
    ("cmd", Command(id=2, seq=99, t=12.5, vel=(0.1, -0.2, 0.05), origin=12.4)),
    (
        "traj",
        TrajectoryMsg(
            rev=4,
            t0=100.0,
            spec={
                "type": "sine",
                "vx": 0.3,
                "amplitude": 1,
                "loop": False,
                "center": [0.0, 1.0],
                "waypoints": [[0.0, 0.0], [1.0, 2.0, 3.0], []],
                "empty": [],
            },
        ),
    ),
    ("traj_empty_spec", TrajectoryMsg(rev=0, t0=0.0, spec={})),
    ("shape", Shape(rev=1, t=5.0, values={"p": 2.0, "q": 4.0, "beta": 0.0}, ramp=2.5)),
    ("shape_default_ramp", Shape(rev=2, t=5.0, values={})),
    ("event", Event(t=1.0, what="robot_lost", robot=2, detail={"after_s": 0.4, "n": [1, 2]})),
    ("event_defaults", Event(t=1.0, what="started")),
    (
        "event_nested_detail",
        Event(
            t=2.0,
            what="note",
            detail={"a": {"b": {"c": [None, True, "x", 1.5, -3, {"d": []}]}}, "": "empty key"},
        ),
    ),
]


@pytest.mark.parametrize("msg", [m for _, m in ROUND_TRIP], ids=[n for n, _ in ROUND_TRIP])
def test_round_trip(msg: Message) -> None:
    payload = encode(msg)
    assert isinstance(payload, bytes)
    assert len(payload) <= MAX_MESSAGE_BYTES
    back = decode(payload)
    assert back == msg
    assert type(back) is type(msg)
    assert decode(payload, type(msg)) == msg
    assert encode(back) == payload
    wire = msgpack.unpackb(payload)
    assert wire["v"] == SCHEMA_VERSION
    assert wire["k"] == kind_of(msg) == KINDS[type(msg)]


def test_decode_normalizes_ints_and_lists() -> None:
    wire = {
        "v": 1,
        "k": "state",
        "id": 1,
        "seq": 2,
        "t": 3,
        "pose": [1, 2, 3],
        "vel": [0, 0, 0],
        "src": {"leader": 0, "leader_seq": 5, "origin": 7},
    }
    msg = decode(msgpack.packb(wire))
    assert isinstance(msg, State)
    assert msg.pose == (1.0, 2.0, 3.0)
    assert all(type(x) is float for x in (*msg.pose, *msg.vel, msg.t))
    assert msg.src is not None and type(msg.src.origin) is float
    assert msg.role == ""  # defaulted field may be absent


def test_encode_normalizes_and_accepts_lists() -> None:
    msg = State(1, 2, 3, [1, 2, 3], (0, 0, 0))  # type: ignore[arg-type]
    back = decode(encode(msg))
    assert isinstance(back, State)
    assert back.pose == (1.0, 2.0, 3.0) and type(back.t) is float


def test_expect_and_rid() -> None:
    payload = encode(Command(id=2, seq=0, t=0.0, vel=(0.0, 0.0, 0.0), origin=0.0))
    assert isinstance(decode(payload, Command, rid=2), Command)
    with pytest.raises(MessageError) as info:
        decode(payload, State)
    assert info.value.reason == "kind"
    with pytest.raises(MessageError) as info:
        decode(payload, rid=3)
    assert (info.value.reason, info.value.field) == ("id_mismatch", "id")


def test_to_jsonable_and_schema() -> None:
    for _, msg in ROUND_TRIP:
        doc = to_jsonable(msg)
        assert doc["kind"] == kind_of(msg)
        text = json.dumps(doc, allow_nan=False)
        assert json.loads(text) == doc
        schema = json_schema(type(msg))
        assert schema["$schema"].endswith("2020-12/schema")
        _check_schema(doc, schema)


def test_schema_covers_every_kind() -> None:
    for cls, kind in KINDS.items():
        schema = json_schema(cls)
        assert schema["properties"]["kind"] == {"const": kind}
        assert set(schema["required"]) == set(schema["properties"])
    with pytest.raises(MessageError):
        json_schema(Provenance)  # type: ignore[arg-type]


def test_schema_rejects_what_the_codec_rejects() -> None:
    doc = to_jsonable(ROUND_TRIP[1][1])
    schema = json_schema(State)
    for bad in ({**doc, "pose": [1.0, 2.0]}, {**doc, "id": -1}, {**doc, "extra": 1}):
        with pytest.raises(AssertionError):
            _check_schema(bad, schema)


def _check_schema(value: Any, schema: dict[str, Any]) -> None:
    """A tiny JSON Schema checker for the keywords json_schema uses (asserts on mismatch)."""
    if "const" in schema:
        assert value == schema["const"]
    if "anyOf" in schema:
        errors = 0
        for option in schema["anyOf"]:
            try:
                _check_schema(value, option)
            except AssertionError:
                errors += 1
        assert errors < len(schema["anyOf"]), f"{value!r} matches no option"
    kind = schema.get("type")
    checks = {
        "object": lambda v: isinstance(v, dict),
        "array": lambda v: isinstance(v, list),
        "string": lambda v: isinstance(v, str),
        "boolean": lambda v: isinstance(v, bool),
        "null": lambda v: v is None,
        "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    }
    if kind is not None:
        assert checks[kind](value), f"{value!r} is not {kind}"
    if "minimum" in schema:
        assert value >= schema["minimum"]
    if "minLength" in schema:
        assert len(value) >= schema["minLength"]
    if isinstance(value, list):
        assert len(value) >= schema.get("minItems", 0)
        assert len(value) <= schema.get("maxItems", len(value))
        for item in value:
            _check_schema(item, schema.get("items", {}))
    if isinstance(value, dict) and kind == "object":
        properties = schema.get("properties", {})
        for name in schema.get("required", []):
            assert name in value, f"missing {name}"
        for name, item in value.items():
            _check_schema(name, schema.get("propertyNames", {}))
            if name in properties:
                _check_schema(item, properties[name])
            else:
                extra = schema.get("additionalProperties", True)
                assert extra is not False, f"unexpected {name}"
                if isinstance(extra, dict):
                    _check_schema(item, extra)


# --- rejections ---

GOOD_STATE: dict[str, Any] = {
    "v": 1,
    "k": "state",
    "id": 1,
    "seq": 5,
    "t": 10.0,
    "pose": [0.0, 1.0, 2.0],
    "vel": [0.0, 0.0, 0.0],
    "src": None,
    "role": "leader",
}


def _state(**changes: Any) -> bytes:
    wire = {**GOOD_STATE, **changes}
    packed: bytes = msgpack.packb(
        {k: v for k, v in wire.items() if v is not _DROP}, use_bin_type=True
    )
    return packed


_DROP: Any = object()


def _nested(depth: int) -> list[Any]:
    value: list[Any] = []
    for _ in range(depth):
        value = [value]
    return value


NAN = float("nan")
INF = float("inf")

REJECTIONS: list[tuple[str, bytes, str, str | None]] = [
    ("empty", b"", "msgpack", None),
    ("reserved_byte", b"\xc1", "msgpack", None),
    ("truncated", _state()[:-3], "msgpack", None),
    ("trailing_data", _state() + b"\x00", "msgpack", None),
    ("bad_utf8", b"\x81\xa1v\xa2\xff\xfe", "msgpack", None),
    ("int_map_key", msgpack.packb({1: 2}), "msgpack", None),
    ("deep_nesting", b"\x91" * 5000 + b"\xc0", "msgpack", None),
    ("too_large", b"\x00" * (MAX_MESSAGE_BYTES + 1), "too_large", None),
    ("array", msgpack.packb([1, "state"]), "not_a_map", None),
    ("scalar", msgpack.packb(7), "not_a_map", None),
    ("nil", msgpack.packb(None), "not_a_map", None),
    ("no_version", _state(v=_DROP), "version", "v"),
    ("version_2", _state(v=2), "version", "v"),
    ("version_bool", _state(v=True), "version", "v"),
    ("version_str", _state(v="1"), "version", "v"),
    ("no_kind", _state(k=_DROP), "kind", "k"),
    ("unknown_kind", _state(k="teleport"), "kind", "k"),
    ("kind_not_str", _state(k=3), "kind", "k"),
    ("missing_id", _state(id=_DROP), "missing", "id"),
    ("missing_pose", _state(pose=_DROP), "missing", "pose"),
    ("missing_src_field", _state(src={"leader": 1, "leader_seq": 2}), "missing", "src.origin"),
    ("id_bool", _state(id=True), "type", "id"),
    ("id_float", _state(id=1.0), "type", "id"),
    ("t_bool", _state(t=False), "type", "t"),
    ("t_str", _state(t="10"), "type", "t"),
    ("pose_str", _state(pose="0,1,2"), "type", "pose"),
    ("pose_map", _state(pose={"x": 0}), "type", "pose"),
    ("pose_elem_bool", _state(pose=[0.0, True, 2.0]), "type", "pose[1]"),
    ("pose_elem_nil", _state(pose=[0.0, 1.0, None]), "type", "pose[2]"),
    ("role_int", _state(role=3), "type", "role"),
    ("src_list", _state(src=[1, 2, 3.0]), "type", "src"),
    ("bin_for_str", _state(role=b"leader"), "type", "role"),
    ("ext_type", _state(t=msgpack.ExtType(5, b"xx")), "type", "t"),
    ("pose_nan", _state(pose=[0.0, NAN, 2.0]), "non_finite", "pose[1]"),
    ("vel_inf", _state(vel=[-INF, 0.0, 0.0]), "non_finite", "vel[0]"),
    ("t_nan", _state(t=NAN), "non_finite", "t"),
    (
        "src_origin_inf",
        _state(src={"leader": 1, "leader_seq": 2, "origin": INF}),
        "non_finite",
        "src.origin",
    ),
    ("negative_id", _state(id=-1), "value", "id"),
    ("negative_seq", _state(seq=-5), "value", "seq"),
    ("pose_2", _state(pose=[0.0, 1.0]), "value", "pose"),
    ("pose_4", _state(pose=[0.0, 1.0, 2.0, 3.0]), "value", "pose"),
    ("extra_field", _state(extra=1), "value", "extra"),
    ("extra_bin_key", _state(**{"x": 1}).replace(b"\xa1x", b"\xc4\x01x"), "value", "b'x'"),
    (
        "extra_src_field",
        _state(src={"leader": 1, "leader_seq": 2, "origin": 0.0, "z": 1}),
        "value",
        "src.z",
    ),
    (
        "cmd_missing_origin",
        msgpack.packb({"v": 1, "k": "cmd", "id": 1, "seq": 0, "t": 0.0, "vel": [0, 0, 0]}),
        "missing",
        "origin",
    ),
    (
        "traj_spec_nested_map",
        msgpack.packb({"v": 1, "k": "traj", "rev": 0, "t0": 0.0, "spec": {"a": {"b": 1}}}),
        "type",
        "spec.a",
    ),
    (
        "traj_spec_bool_in_list",
        msgpack.packb({"v": 1, "k": "traj", "rev": 0, "t0": 0.0, "spec": {"a": [1.0, True]}}),
        "type",
        "spec.a[1]",
    ),
    (
        "traj_spec_3_levels",
        msgpack.packb({"v": 1, "k": "traj", "rev": 0, "t0": 0.0, "spec": {"a": [[[1.0]]]}}),
        "type",
        "spec.a[0][0]",
    ),
    (
        "traj_spec_nan",
        msgpack.packb({"v": 1, "k": "traj", "rev": 0, "t0": 0.0, "spec": {"a": [[NAN]]}}),
        "non_finite",
        "spec.a[0][0]",
    ),
    (
        "traj_spec_empty_key",
        msgpack.packb({"v": 1, "k": "traj", "rev": 0, "t0": 0.0, "spec": {"": 1}}),
        "value",
        "spec",
    ),
    (
        "traj_negative_rev",
        msgpack.packb({"v": 1, "k": "traj", "rev": -1, "t0": 0.0, "spec": {}}),
        "value",
        "rev",
    ),
    (
        "shape_value_str",
        msgpack.packb({"v": 1, "k": "shape", "rev": 0, "t": 0.0, "values": {"p": "2"}}),
        "type",
        "values.p",
    ),
    (
        "shape_negative_ramp",
        msgpack.packb({"v": 1, "k": "shape", "rev": 0, "t": 0.0, "values": {}, "ramp": -1.0}),
        "value",
        "ramp",
    ),
    (
        "event_empty_what",
        msgpack.packb({"v": 1, "k": "event", "t": 0.0, "what": ""}),
        "value",
        "what",
    ),
    (
        "event_robot_negative",
        msgpack.packb({"v": 1, "k": "event", "t": 0.0, "what": "x", "robot": -2}),
        "value",
        "robot",
    ),
    (
        "event_detail_bin",
        msgpack.packb(
            {"v": 1, "k": "event", "t": 0.0, "what": "x", "detail": {"b": b"\x00"}},
            use_bin_type=True,
        ),
        "type",
        "detail.b",
    ),
    (
        "event_detail_too_deep",
        msgpack.packb({"v": 1, "k": "event", "t": 0.0, "what": "x", "detail": {"a": _nested(20)}}),
        "value",
        None,
    ),
    (
        "event_detail_nan",
        msgpack.packb({"v": 1, "k": "event", "t": 0.0, "what": "x", "detail": {"a": [NAN]}}),
        "non_finite",
        "detail.a[0]",
    ),
]


@pytest.mark.parametrize(
    ("payload", "reason", "field"),
    [(p, r, f) for _, p, r, f in REJECTIONS],
    ids=[name for name, *_ in REJECTIONS],
)
def test_rejections(payload: bytes, reason: str, field: str | None) -> None:
    with pytest.raises(MessageError) as info:
        decode(payload)
    assert info.value.reason == reason, str(info.value)
    assert info.value.reason in REJECT_REASONS
    if field is not None:
        assert info.value.field == field, str(info.value)


# Payloads rejected only because of the key they arrived on: (name, payload, rid, reason, field).
KEYED_REJECTIONS: list[tuple[str, bytes, int, str, str | None]] = [
    ("state_on_other_robots_key", _state(id=2), 3, "id_mismatch", "id"),
    (
        "cmd_on_other_robots_key",
        msgpack.packb(
            {"v": 1, "k": "cmd", "id": 4, "seq": 0, "t": 0.0, "vel": [0, 0, 0], "origin": 0.0}
        ),
        5,
        "id_mismatch",
        "id",
    ),
]


@pytest.mark.parametrize(
    ("payload", "rid", "reason", "field"),
    [(p, k, r, f) for _, p, k, r, f in KEYED_REJECTIONS],
    ids=[name for name, *_ in KEYED_REJECTIONS],
)
def test_keyed_rejections(payload: bytes, rid: int, reason: str, field: str | None) -> None:
    assert isinstance(decode(payload), (State, Command))  # valid but for the key
    with pytest.raises(MessageError) as info:
        decode(payload, rid=rid)
    assert (info.value.reason, info.value.field) == (reason, field), str(info.value)


def _rejection_reason(payload: bytes, rid: int | None = None) -> str:
    """The reason ``decode`` gives for rejecting ``payload`` (fails if it is accepted)."""
    try:
        decode(payload, rid=rid)
    except MessageError as exc:
        return exc.reason
    pytest.fail(f"payload accepted: {payload[:40]!r}")


def test_every_reason_is_exercised() -> None:
    # the reasons decode really gives for the payloads above, not the ones the tables claim
    covered = {_rejection_reason(payload) for _, payload, _, _ in REJECTIONS}
    covered |= {_rejection_reason(payload, rid) for _, payload, rid, _, _ in KEYED_REJECTIONS}
    assert covered == set(REJECT_REASONS)


def test_non_bytes_payload() -> None:
    with pytest.raises(MessageError):
        decode("not bytes")  # type: ignore[call-overload]
    assert isinstance(decode(bytearray(_state())), State)
    assert isinstance(decode(memoryview(_state())), State)


GOOD = State(1, 0, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

ENCODE_REJECTIONS: list[tuple[str, Any, str]] = [
    ("pose_nan", replace(GOOD, pose=(0.0, NAN, 0.0)), "non_finite"),
    ("t_inf", replace(GOOD, t=INF), "non_finite"),
    ("negative_id", replace(GOOD, id=-1), "value"),
    ("bool_seq", replace(GOOD, seq=True), "type"),
    ("short_vel", replace(GOOD, vel=(0.0, 0.0)), "value"),  # type: ignore[arg-type]
    ("bad_src", replace(GOOD, src=(1, 2, 3.0)), "type"),  # type: ignore[arg-type]
    ("not_a_message", {"k": "state"}, "kind"),
    ("provenance_alone", Provenance(1, 2, 3.0), "kind"),
    ("detail_set", Event(t=0.0, what="x", detail={"s": {1, 2}}), "type"),
    ("too_large", Event(t=0.0, what="x", detail={"s": "x" * MAX_MESSAGE_BYTES}), "too_large"),
    ("huge_int", TrajectoryMsg(rev=0, t0=0.0, spec={"n": 2**70}), "value"),
]


@pytest.mark.parametrize(
    ("msg", "reason"),
    [(m, r) for _, m, r in ENCODE_REJECTIONS],
    ids=[n for n, *_ in ENCODE_REJECTIONS],
)
def test_encode_rejections(msg: Any, reason: str) -> None:
    with pytest.raises(MessageError) as info:
        encode(msg)
    assert info.value.reason == reason, str(info.value)


def test_message_error_attributes() -> None:
    err = MessageError("type", "pose[1]", "expected a number")
    assert isinstance(err, ValueError)
    assert (err.reason, err.field) == ("type", "pose[1]")
    assert "pose[1]" in str(err) and "expected a number" in str(err)
    import pickle

    clone = pickle.loads(pickle.dumps(err))
    assert (clone.reason, clone.field, str(clone)) == (err.reason, err.field, str(err))


# --- fuzzing: whatever the bytes, decode returns a valid message or raises MessageError ---


def _check_decode(payload: bytes) -> None:
    try:
        msg = decode(payload)
    except MessageError as exc:
        assert exc.reason in REJECT_REASONS
        return
    assert type(msg) in KINDS
    assert decode(encode(msg)) == msg  # anything accepted is valid and re-encodes


_leaf = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12)
    | st.binary(max_size=12)
    | st.sampled_from(["v", "k", "state", "cmd", "traj", "shape", "event", "id", "pose"])
)
_msgpackable = st.recursive(
    _leaf,
    lambda children: (
        st.lists(children, max_size=6)
        | st.dictionaries(
            st.text(max_size=8) | st.sampled_from(list(GOOD_STATE)), children, max_size=6
        )
    ),
    max_leaves=30,
)

FUZZ = settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@settings(max_examples=3000, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_random_bytes(payload: bytes) -> None:
    _check_decode(payload)


def test_fuzz_many_random_bytes() -> None:
    rng = random.Random(20240601)
    prefixes = [b"", *(encode(m)[: rng.randrange(1, 40)] for _, m in ROUND_TRIP)]
    for _ in range(20000):
        tail = rng.randbytes(rng.randrange(0, 64))
        _check_decode(rng.choice(prefixes) + tail)


@FUZZ
@given(_msgpackable)
def test_fuzz_random_structures(value: Any) -> None:
    _check_decode(msgpack.packb(value, use_bin_type=True))


_VALID_WIRE = [msgpack.unpackb(encode(m)) for _, m in ROUND_TRIP]


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(_VALID_WIRE),
    st.lists(
        st.tuples(
            st.sampled_from([*GOOD_STATE, "spec", "values", "detail", "zz"]),
            _msgpackable | st.just(_DROP),
        ),
        max_size=3,
    ),
)
def test_fuzz_mutated_fields(wire: dict[str, Any], changes: list[tuple[str, Any]]) -> None:
    mutated = dict(wire)
    for key, value in changes:
        if value is _DROP:
            mutated.pop(key, None)
        else:
            mutated[key] = value
    _check_decode(msgpack.packb(mutated, use_bin_type=True))


@FUZZ
@given(
    st.sampled_from([encode(m) for _, m in ROUND_TRIP]),
    st.lists(st.tuples(st.integers(min_value=0), st.integers(0, 255)), min_size=1, max_size=4),
    st.integers(min_value=0),
)
def test_fuzz_mutated_bytes(payload: bytes, flips: list[tuple[int, int]], cut: int) -> None:
    data = bytearray(payload)
    for position, byte in flips:
        data[position % len(data)] = byte
    _check_decode(bytes(data))
    _check_decode(bytes(data[: cut % (len(data) + 1)]))


# --- RejectCounter ---


def test_reject_counter_counts_and_rate_limits() -> None:
    counter = RejectCounter()
    assert counter.total == 0 and counter.by_reason == {}
    for reason in ("msgpack", "type", "type", "id_mismatch"):
        counter.add(reason)
    assert counter.total == 4
    assert counter.by_reason == {"msgpack": 1, "type": 2, "id_mismatch": 1}
    counter.by_reason["type"] = 100  # a copy
    assert counter.by_reason["type"] == 2
    assert counter.should_log(1000.0)
    assert not counter.should_log(1000.2)
    assert not counter.should_log(1000.999)
    assert counter.should_log(1001.0)
    assert not counter.should_log(1001.5)
    assert counter.should_log(1010.0)
    assert RejectCounter().should_log()  # default clock


def test_reject_counter_interval() -> None:
    counter = RejectCounter(interval=5.0)
    assert counter.should_log(0.0)
    assert not counter.should_log(4.9)
    assert counter.should_log(5.0)
    with pytest.raises(ValueError):
        RejectCounter(interval=-1.0)


# --- key expressions ---


def test_fleet_keys() -> None:
    keys = FleetKeys("demo-1_a")
    assert keys.prefix == "clusterspace/demo-1_a"
    assert keys.state(3) == "clusterspace/demo-1_a/robot/3/state"
    assert keys.cmd(0) == "clusterspace/demo-1_a/robot/0/cmd"
    assert keys.alive(12) == "clusterspace/demo-1_a/robot/12/alive"
    assert keys.all_states == "clusterspace/demo-1_a/robot/*/state"
    assert keys.all_alive == "clusterspace/demo-1_a/robot/*/alive"
    assert keys.controller_alive == "clusterspace/demo-1_a/controller/alive"
    assert keys.supervisor_alive == "clusterspace/demo-1_a/supervisor/alive"
    assert keys.trajectory == "clusterspace/demo-1_a/trajectory"
    assert keys.shape == "clusterspace/demo-1_a/shape"
    assert keys.robot_events(3) == "clusterspace/demo-1_a/robot/3/events"
    assert keys.controller_events == "clusterspace/demo-1_a/controller/events"
    assert keys.supervisor_events == "clusterspace/demo-1_a/supervisor/events"
    assert keys.event_sender(keys.robot_events(3)) == ("robot", 3)
    assert keys.event_sender(keys.supervisor_events) == ("supervisor", None)
    assert keys.event_sender(keys.controller_events) == ("controller", None)
    for other in (keys.state(3), keys.all_robot_events, "clusterspace/demo-1_a/events",
                  "clusterspace/other/supervisor/events", keys.robot(3) + "/events/x"):
        assert keys.event_sender(other) is None, other
    assert keys.inject == "clusterspace/demo-1_a/inject"
    assert keys.all_cmds == "clusterspace/demo-1_a/robot/*/cmd"
    assert keys.everything == "clusterspace/demo-1_a/**"
    assert keys == FleetKeys("demo-1_a") and keys != FleetKeys("other")


@pytest.mark.parametrize(
    ("key", "rid"),
    [
        ("clusterspace/demo/robot/3/state", 3),
        ("clusterspace/demo/robot/0/alive", 0),
        ("clusterspace/demo/robot/120/cmd", 120),
        ("clusterspace/demo/robot/*/state", None),
        ("clusterspace/demo/robot/03/state", None),
        ("clusterspace/demo/robot/-1/state", None),
        ("clusterspace/demo/robot/3", None),
        ("clusterspace/demo/robot/3/", None),
        ("clusterspace/other/robot/3/state", None),
        ("clusterspace/demo/trajectory", None),
        ("clusterspace/demo/robot/3\n/state", None),
        ("", None),
    ],
)
def test_robot_id_from_key(key: str, rid: int | None) -> None:
    assert FleetKeys("demo").robot_id_from_key(key) == rid


def test_robot_id_round_trip() -> None:
    keys = FleetKeys("f")
    for rid in (0, 1, 9, 10, 12345):
        for key in (keys.state(rid), keys.cmd(rid), keys.alive(rid)):
            assert keys.robot_id_from_key(key) == rid


@pytest.mark.parametrize("fleet", ["", "a/b", "a b", "a*", "é", "demo\n", "a.b", None, 3])
def test_bad_fleet_name(fleet: Any) -> None:
    with pytest.raises(ConfigError, match="fleet"):
        FleetKeys(fleet)


@pytest.mark.parametrize("rid", [-1, True, 1.0, "3", None])
def test_bad_robot_id(rid: Any) -> None:
    with pytest.raises(ConfigError, match="rid"):
        FleetKeys("demo").state(rid)


# --- session settings ---


def test_settings_defaults() -> None:
    peer = SessionSettings()
    assert (peer.mode, peer.connect, peer.listen) == ("peer", (), ("tcp/127.0.0.1:0",))
    assert (peer.lease_ms, peer.multicast, peer.config_file) == (500, False, None)
    assert SessionSettings(mode="client").listen == ()
    assert SessionSettings(mode="router").listen == ("tcp/127.0.0.1:0",)
    assert SessionSettings(mode="client", listen=("tcp/127.0.0.1:7000",)).listen == (
        "tcp/127.0.0.1:7000",
    )
    assert SessionSettings() == SessionSettings(listen=("tcp/127.0.0.1:0",))


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"mode": "server"}, "mode"),
        ({"connect": ("127.0.0.1:7447",)}, "connect"),
        ({"connect": ("tcp/127.0.0.1",)}, "connect"),
        ({"connect": "tcp/127.0.0.1:7447"}, "connect"),
        ({"connect": ("tcp/127.0.0.1:99999",)}, "connect"),
        ({"listen": ("tcp//:1",)}, "listen"),
        ({"listen": ("tcp/127.0.0.1:7447\n",)}, "listen"),
        ({"lease_ms": 99}, "lease_ms"),
        ({"lease_ms": 60001}, "lease_ms"),
        ({"lease_ms": True}, "lease_ms"),
        ({"lease_ms": 500.0}, "lease_ms"),
        ({"multicast": 1}, "multicast"),
    ],
)
def test_bad_settings(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError, match=field):
        SessionSettings(**kwargs)


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/127.0.0.1:7447",
        "udp/localhost:0",
        "tcp/[::1]:7447",
        "tls/host.example:443",
        "tcp/127.0.0.1:7447#iface=lo",
        "tcp/127.0.0.1:7447?prio=6-7",
    ],
)
def test_good_endpoints(endpoint: str) -> None:
    assert SessionSettings(connect=(endpoint,)).connect == (endpoint,)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="agent", exit_on_error=False)
    add_session_args(parser)
    return parser


@pytest.mark.parametrize(
    "settings_",
    [
        SessionSettings(),
        SessionSettings(mode="client", connect=("tcp/127.0.0.1:7447",)),
        SessionSettings(mode="peer", listen=()),
        SessionSettings(
            mode="router",
            connect=("tcp/127.0.0.1:1", "tcp/127.0.0.1:2"),
            listen=("tcp/127.0.0.1:7447", "tcp/127.0.0.1:7448"),
            config_file=Path("/tmp/zenoh.json5"),
            lease_ms=1000,
            multicast=True,
        ),
    ],
)
def test_to_argv_round_trip(settings_: SessionSettings) -> None:
    ns = _parser().parse_args(settings_.to_argv())
    assert settings_from_args(ns) == settings_


def test_args_defaults_and_errors() -> None:
    parser = _parser()
    assert settings_from_args(parser.parse_args([])) == SessionSettings()
    ns = parser.parse_args(["--connect", "tcp/127.0.0.1:1", "--connect", "tcp/127.0.0.1:2"])
    assert settings_from_args(ns).connect == ("tcp/127.0.0.1:1", "tcp/127.0.0.1:2")
    with pytest.raises(ConfigError, match="--lease-ms"):
        settings_from_args(parser.parse_args(["--lease-ms", "5"]))
    with pytest.raises(ConfigError, match="--connect"):
        settings_from_args(parser.parse_args(["--connect", "nonsense"]))
    with pytest.raises(ConfigError, match="--no-listen"):
        settings_from_args(parser.parse_args(["--no-listen", "--listen", "tcp/127.0.0.1:1"]))
    with pytest.raises(argparse.ArgumentError):
        parser.parse_args(["--mode", "server"])


def _get(config: Any, key: str) -> Any:
    return json.loads(config.get_json(key))


def test_build_config() -> None:
    settings_ = SessionSettings(connect=("tcp/127.0.0.1:7447",), lease_ms=800)
    config = build_config(settings_)
    assert _get(config, "mode") == "peer"
    assert _get(config, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(config, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _get(config, "scouting/multicast/enabled") is False
    assert _get(config, "scouting/gossip/enabled") is True
    assert _get(config, "transport/link/tx/lease") == 800
    assert _get(config, "connect/timeout_ms") == -1
    assert _get(config, "connect/exit_on_failure") is False
    assert _get(config, "connect/retry")["period_init_ms"] == 100
    client = build_config(SessionSettings(mode="client", connect=("tcp/127.0.0.1:7447",)))
    assert _get(client, "connect/timeout_ms") > 0
    assert _get(client, "connect/exit_on_failure") is True


def test_build_config_from_file(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        "{ // a comment\n  connect: { retry: { period_init_ms: 250 } },\n"
        "  transport: { link: { tx: { keep_alive: 8 } } } }\n"
    )
    config = build_config(SessionSettings(config_file=path))
    assert _get(config, "connect/retry")["period_init_ms"] == 250  # the file wins here
    assert _get(config, "transport/link/tx/keep_alive") == 8
    assert _get(config, "transport/link/tx/lease") == 500  # the settings win here
    with pytest.raises(ConfigError, match="--config"):
        build_config(SessionSettings(config_file=tmp_path / "missing.json5"))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(ConfigError, match="--config"):
        build_config(SessionSettings(config_file=bad))


def test_free_port_is_bindable_and_below_the_ephemeral_range() -> None:
    low = _ephemeral_low()
    ports = {free_port() for _ in range(20)}
    for port in ports:
        assert max(1024, low - 12000) <= port < low, (port, low)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
            sock.bind(("127.0.0.1", port))  # free: it binds
    assert len(ports) > 1  # picked at random, not one fixed port


def test_float_fields_stay_finite() -> None:
    msg = decode(encode(State(0, 0, 1e308, (1e308, -1e308, 0.0), (0.0, 0.0, 0.0))))
    assert isinstance(msg, State) and all(math.isfinite(x) for x in msg.pose)
