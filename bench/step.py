"""What one periodic follower tick of a robot agent costs in-process, without Zenoh: take a
leader state (decode, check, accept), then the step (plant, law, limits, State, encode). Timed
in a tight loop (caches warm) and with a 8 MB array rewritten between ticks (caches flushed),
which is closer to a fleet where 50 other processes run between two 20 Hz ticks.

    .venv/bin/python bench/step.py                    # chain:50, robot 25; about 5 s
    .venv/bin/python bench/step.py --scenario paper_chain --robot 3
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time
from typing import Any

import numpy as np

from agents.robot.agent import RobotAgent
from agents.scenario.catalog import resolve_scenario
from transport.codec import encode_state
from transport.config import SessionSettings
from transport.messages import State

__all__ = ["FollowerTick", "main"]


class _NoNode:
    """What the agent's step calls on its node, doing nothing (no Zenoh session)."""

    def __init__(self) -> None:
        self.lock = threading.RLock()
        self.subscriptions: list[str] = []

    class stats:  # noqa: N801 - mirrors NodeStats' attribute
        coalesced = 0

    def publish(self, key: str, payload: bytes) -> None:
        pass

    def mailbox(self, key: str, size: int = 32) -> Any:
        class _Empty:
            def take(self) -> list[Any]:
                return []
        return _Empty()

    def subscribe(self, *args: Any, **kwargs: Any) -> None:
        pass

    def unsubscribe(self, key: str) -> bool:
        return True

    def call_soon(self, fn: Any) -> None:
        fn()


class FollowerTick:
    """One follower of ``scenario`` (robot ``robot``) without Zenoh: :meth:`prepare` makes
    its leader's next state (the leader's work), :meth:`run` is the follower's tick on it
    (decode, check, accept, then the step: plant, law, limits, State, encode).

    Raises
    ------
    ValueError
        If the robot is not a follower of the scenario.
    """

    def __init__(self, scenario: str, robot: int) -> None:
        sc = resolve_scenario(scenario)
        self.agent = agent = RobotAgent(sc, robot, SessionSettings())
        agent.node = _NoNode()  # type: ignore[assignment]
        agent.refresh_tree(time.time())
        lead = agent.current_leader
        if lead is None:
            raise ValueError(f"robot {robot} of {scenario} is not a follower")
        agent.track.t0 = time.time()  # the trajectory runs
        self.lead = sc.ids[lead]
        self.key = agent.keys.state(self.lead)
        self.seq = 0
        self.payload = self.prepare()

    def prepare(self) -> bytes:
        """The leader's next state, encoded (kept for :meth:`run`)."""
        self.seq += 1
        st = State(id=self.lead, seq=self.seq, t=time.time(), pose=(0.01 * self.seq, 1.0, 0.0),
                   vel=(0.2, 0.0, 0.0), src=None, role="follower")
        self.payload = encode_state(st)
        return self.payload

    def run(self) -> None:
        """The follower's tick on the prepared state."""
        agent = self.agent
        agent.on_state(self.key, self.payload, time.time())
        agent.last_step = time.time() - 0.05
        agent.step()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="chain:50")
    ap.add_argument("--robot", type=int, default=25, help="a follower's id")
    ap.add_argument("--ticks", type=int, default=2000)
    ns = ap.parse_args()
    try:
        follower = FollowerTick(ns.scenario, ns.robot)
    except ValueError as exc:
        ap.error(str(exc))

    def tick() -> None:
        follower.prepare()  # (the leader's work, outside the timing)
        t = time.perf_counter()
        follower.run()
        times.append(time.perf_counter() - t)

    times: list[float] = []
    for _ in range(200):
        tick()
    times.clear()
    for _ in range(ns.ticks):
        tick()
    warm = statistics.median(times)
    junk = np.zeros(8_000_000, dtype=np.uint8)
    times.clear()
    for _ in range(max(100, ns.ticks // 5)):
        junk += 1
        tick()
    cold = statistics.median(times)
    print(f"{ns.scenario} robot {ns.robot}: follower tick p50 {warm * 1e6:.1f} us warm, "
          f"{cold * 1e6:.1f} us with the caches flushed between ticks")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
