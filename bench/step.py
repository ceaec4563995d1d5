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

from agents.robot import RobotAgent
from agents.scenario import resolve_scenario
from transport.codec import State, encode_state
from transport.config import SessionSettings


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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="chain:50")
    ap.add_argument("--robot", type=int, default=25, help="a follower's id")
    ap.add_argument("--ticks", type=int, default=2000)
    ns = ap.parse_args()
    sc = resolve_scenario(ns.scenario)
    agent = RobotAgent(sc, ns.robot, SessionSettings())
    agent.node = _NoNode()  # type: ignore[assignment]
    agent._refresh_tree(time.time())
    lead = agent.current_leader
    if lead is None:
        ap.error(f"robot {ns.robot} of {ns.scenario} is not a follower")
    agent.track.t0 = time.time()  # the trajectory runs
    key = agent.keys.state(sc.ids[lead])
    seq = 0

    def tick() -> None:
        nonlocal seq
        seq += 1
        st = State(id=sc.ids[lead], seq=seq, t=time.time(), pose=(0.01 * seq, 1.0, 0.0),
                   vel=(0.2, 0.0, 0.0), src=None, role="follower")
        payload = encode_state(st)  # (the leader's work, outside the timing)
        t = time.perf_counter()
        agent._on_state(key, payload, time.time())
        agent.last_step = time.time() - 0.05
        agent._step()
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
