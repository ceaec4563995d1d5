"""The agents' fast state encoder gives exactly the bytes of the strict encoder, and refuses
what would make a state unreadable; the fast state decoder gives exactly the strict decoder's
result or rejection, on valid, mutated and arbitrary payloads."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.codec import decode, decode_state, encode, encode_state
from transport.exceptions import MessageError
from transport.messages import Provenance, State

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
vec3 = st.tuples(finite, finite, finite)
roles = st.sampled_from(["leader", "follower", "potential", "member", "rejoining", ""])
provenances = st.none() | st.builds(Provenance, st.integers(0, 2**31), st.integers(0, 2**62),
                                    finite)


@settings(max_examples=2000, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 2**62), finite, vec3, vec3, provenances, roles)
def test_fast_encoder_gives_the_strict_encoders_bytes(rid, seq, t, pose, vel, src, role):
    s = State(id=rid, seq=seq, t=t, pose=pose, vel=vel, src=src, role=role)
    fast = encode_state(s)
    assert fast == encode(s)
    assert decode(fast, State, rid=rid) == s


@pytest.mark.parametrize(("change", "field"), [
    ({"pose": (0.0, math.nan, 0.0)}, "pose"), ({"vel": (math.inf, 0.0, 0.0)}, "vel"),
    ({"t": math.nan}, "t"), ({"seq": -1}, "id"), ({"id": -2}, "id")])
def test_fast_encoder_refuses_unreadable_states(change, field):
    base = {"id": 1, "seq": 1, "t": 1.0, "pose": (0.0, 0.0, 0.0), "vel": (0.0, 0.0, 0.0)}
    with pytest.raises(MessageError) as err:
        encode_state(State(**{**base, **change}))  # type: ignore[arg-type]
    assert err.value.field == field


def _same(payload: bytes, rid: int | None) -> None:
    try:
        want: object = decode(payload, State, rid=rid)
    except MessageError as exc:
        want = ("rejected", exc.reason, exc.field)
    try:
        got: object = decode_state(payload, rid=rid)
    except MessageError as exc:
        got = ("rejected", exc.reason, exc.field)
    assert got == want, (payload, got, want)


@settings(max_examples=2000, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 2**62), finite, vec3, vec3, provenances, roles,
       st.none() | st.integers(0, 2**31))
def test_fast_decoder_equals_the_strict_one_on_valid_states(rid, seq, t, pose, vel, src, role,
                                                             key_rid):
    s = State(id=rid, seq=seq, t=t, pose=pose, vel=vel, src=src, role=role)
    _same(encode(s), key_rid if key_rid is None or key_rid % 2 else rid)


wire_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats()
    | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                 max_size=4), max_leaves=10)
fields = st.sampled_from(["v", "k", "id", "seq", "t", "pose", "vel", "src", "role", "x"])


@settings(max_examples=3000, deadline=None)
@given(st.dictionaries(fields, wire_values, max_size=10), st.booleans())
def test_fast_decoder_equals_the_strict_one_on_mutated_states(changes, drop):
    base = msgpack.unpackb(encode(State(id=3, seq=7, t=1.5, pose=(1.0, 2.0, 3.0),
                                        vel=(0.1, 0.2, 0.3), src=Provenance(1, 2, 0.5),
                                        role="follower")))
    doc = {**base, **changes}
    if drop and changes:
        doc.pop(next(iter(changes)))
    _same(msgpack.packb(doc), 3)


@settings(max_examples=1000, deadline=None)
@given(st.binary(max_size=200))
def test_fast_decoder_equals_the_strict_one_on_arbitrary_bytes(payload):
    _same(payload, None)
