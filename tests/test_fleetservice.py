"""What every fleet process does with the trajectory messages it receives (FleetService), as
logic on one agent without a session: the supervisor's once-a-second copy of the trajectory in
force is taken once, and every malformed or refused copy is still counted."""

from __future__ import annotations

import time
from typing import Any

from agents.robot.agent import RobotAgent
from agents.scenario.catalog import resolve_scenario
from transport.codec import encode
from transport.config import SessionSettings
from transport.messages import TrajectoryMsg

KEY = "clusterspace/test/trajectory"


def _agent() -> RobotAgent:
    return RobotAgent(resolve_scenario("chain:3"), 2, SessionSettings())


def test_a_repeated_trajectory_is_taken_once() -> None:
    a = _agent()
    decoded: list[bytes] = []
    real = a.decode_or_reject

    def counting(key: str, payload: bytes, *args: Any, **kwargs: Any) -> Any:
        decoded.append(payload)
        return real(key, payload, *args, **kwargs)

    a.decode_or_reject = counting  # type: ignore[method-assign]
    t0 = time.time() + 1.0
    good = encode(TrajectoryMsg(rev=1, t0=t0, spec=a.track.spec))
    for _ in range(4):
        a.on_trajectory_message(KEY, good, time.time())
    assert (a.track.rev, a.track.t0) == (1, t0)
    assert a.rejects.total == 0
    assert decoded == [good]  # the three copies after the first were not decoded again
    newer = encode(TrajectoryMsg(rev=2, t0=t0 + 5.0, spec=a.track.spec))
    a.on_trajectory_message(KEY, newer, time.time())
    assert (a.track.rev, a.track.t0) == (2, t0 + 5.0)
    a.on_trajectory_message(KEY, good, time.time())  # the older one again: not newer
    assert (a.track.rev, a.track.t0) == (2, t0 + 5.0)
    assert a.rejects.total == 0


def test_every_copy_of_a_bad_trajectory_is_counted() -> None:
    a = _agent()
    junk = b"\x92\x01\x02"  # a msgpack list, not a message
    fast = encode(TrajectoryMsg(rev=5, t0=time.time(), spec={"type": "line", "speed": 50.0,
                                                          "direction": 0.0}))
    for _ in range(3):
        a.on_trajectory_message(KEY, junk, time.time())
        a.on_trajectory_message(KEY, fast, time.time())
    assert a.rejects.total == 6
    assert a.rejects.by_reason == {"not_a_map": 3, "value": 3}
    assert a.track.rev == 0  # nothing taken
