"""The agents' fast state encoder gives exactly the bytes of the strict encoder, and refuses
what would make a state unreadable."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport.codec import Provenance, State, decode, encode, encode_state
from transport.exceptions import MessageError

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
