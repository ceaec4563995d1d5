"""The centralized cluster controller: one process for a centralized definition (the centroid
triangle of section III, virtual structures, or any cluster run with ``law = "centralized"``).

It subscribes to every robot's state, runs the full-cluster controller with the dense inverse
Jacobian at the control rate, and publishes each robot's velocity command. When a robot is lost
(its liveliness token goes) or its state goes stale, the controller cannot compute the cluster
variables any more: it commands every robot to stop, says why in an event, and resumes when
the fleet is whole again. Agents stop by themselves when commands stop coming (watchdog).
"""

from __future__ import annotations

import asyncio
import logging
import time

import numpy as np

from agents.scenario import Scenario
from agents.service import Service
from agents.shaping import ShapeState
from cluster.exceptions import SpecificationError
from cluster.law import CentralizedLaw
from cluster.trajectory import Trajectory, trajectory_from_spec
from transport.bridge import Node
from transport.codec import (
    Command,
    Event,
    RejectCounter,
    Shape,
    State,
    decode,
    encode,
)
from transport.codec import Trajectory as TrajectoryMsg
from transport.config import SessionSettings
from transport.exceptions import MessageError
from transport.keys import FleetKeys

__all__ = ["ClusterController"]

_log = logging.getLogger(__name__)


class ClusterController(Service):
    """Central controller process of a fleet.

    Parameters
    ----------
    scenario : Scenario
    settings : SessionSettings
    rate : float, optional
        Control rate (Hz), default the scenario's.
    """

    name = "controller"

    def __init__(self, scenario: Scenario, settings: SessionSettings,
                 rate: float | None = None) -> None:
        super().__init__()
        self.sc = scenario
        self.settings = settings
        self.keys = FleetKeys(scenario.fleet)
        self.rate = float(rate or scenario.rate)
        self.law = CentralizedLaw(scenario.definition, scenario.gains, scenario.limits,
                                  controls_heading=scenario.model != "diffdrive")
        self.states: dict[int, tuple[State, float]] = {}
        self.alive: set[int] = set()
        self.trajectory: Trajectory = scenario.trajectory
        self.traj_t0: float | None = None
        self.traj_rev = 0
        self.shape = ShapeState(scenario.definition, scenario.shape)
        self.rejects = RejectCounter()
        self.seq = 0
        self.halted_reason: str | None = None
        self.complete_once = False
        self.node: Node | None = None
        self.sent = 0
        self.received = 0
        self.stale_after = max(0.5, 10.0 / self.rate)

    async def main(self) -> None:
        async with Node(self.settings, name=self.name) as node:
            self.node = node
            node.declare_token(self.keys.controller_alive)
            node.subscribe(self.keys.all_states, self._on_state, latest_only=True)
            node.subscribe(self.keys.trajectory, self._on_trajectory)
            node.subscribe(self.keys.shape, self._on_shape)
            node.watch_liveliness(self.keys.all_alive, self._on_alive)
            async with asyncio.TaskGroup() as tg:
                self.spawn(tg, self._loop(), "control")
                self.spawn(tg, self._stats(), "stats")
            # leave the robots at rest when the controller stops cleanly
            self._publish_all(np.zeros((self.sc.n, 3)), time.time())
            self._event("stats", self._stats_detail(final=True))

    # ---------------------------------------------------------------------------- handlers
    def _reject(self, reason: str, key: str) -> None:
        self.rejects.add(reason)
        if self.rejects.should_log(time.monotonic()):
            _log.warning("controller: dropped message on %s (%s); %d rejected", key, reason,
                         self.rejects.total)

    def _on_state(self, key: str, payload: bytes, t_recv: float) -> None:
        try:
            msg = decode(payload, State)
        except MessageError as exc:
            self._reject(exc.reason, key)
            return
        rid = self.keys.robot_id_from_key(key)
        if rid is None or rid != msg.id:
            self._reject("id_mismatch", key)
            return
        if msg.id not in self.sc.ids:
            self._reject("unknown_id", key)
            return
        self.received += 1
        self.states[self.sc.ids.index(msg.id)] = (msg, time.time())

    def _on_trajectory(self, key: str, payload: bytes, t_recv: float) -> None:
        try:
            msg = decode(payload, TrajectoryMsg)
        except MessageError as exc:
            self._reject(exc.reason, key)
            return
        if msg.rev <= self.traj_rev:
            return
        try:
            self.trajectory = trajectory_from_spec(msg.spec)
        except SpecificationError:
            self._reject("value", key)
            return
        if self.traj_t0 is None:
            self.shape.anchor(msg.t0)
        self.traj_t0, self.traj_rev = msg.t0, msg.rev

    def _on_shape(self, key: str, payload: bytes, t_recv: float) -> None:
        try:
            msg = decode(payload, Shape)
            self.shape.apply(msg)
        except MessageError as exc:
            self._reject(exc.reason, key)
        except SpecificationError:
            self._reject("value", key)

    def _on_alive(self, key: str, alive: bool, t: float) -> None:
        rid = self.keys.robot_id_from_key(key)
        if rid is None or rid not in self.sc.ids:
            return
        j = self.sc.ids.index(rid)
        if alive:
            self.alive.add(j)
        else:
            self.alive.discard(j)
            self.states.pop(j, None)

    # ----------------------------------------------------------------------------- control
    def _event(self, what: str, detail: dict[str, object]) -> None:
        if self.node is not None:
            self.node.publish(self.keys.events,
                              encode(Event(t=time.time(), what=what, robot=None, detail=detail)))

    def _publish_all(self, cmds: np.ndarray, origin: float) -> None:
        if self.node is None:
            return
        self.seq += 1
        now = time.time()
        for i, rid in enumerate(self.sc.ids):
            v = cmds[i]
            msg = Command(id=rid, seq=self.seq, t=now, origin=origin,
                          vel=(float(v[0]), float(v[1]), float(v[2])))
            self.node.publish(self.keys.cmd(rid), encode(msg))
            self.sent += 1

    def _halt(self, reason: str) -> None:
        if self.halted_reason != reason:
            self.halted_reason = reason
            _log.warning("controller: stopping the fleet: %s", reason)
            self._event("controller_halt", {"reason": reason})

    def step(self) -> None:
        """One control step over the latest states."""
        now = time.time()
        n = self.sc.n
        missing = [self.sc.ids[j] for j in range(n)
                   if j not in self.states or now - self.states[j][1] > self.stale_after]
        if missing:
            if self.complete_once:  # before the fleet was first whole, this is start-up
                self._halt(f"no current state from robot(s) {missing}")
            self._publish_all(np.zeros((n, 3)), now)
            return
        self.complete_once = True
        if self.halted_reason is not None:
            self._event("controller_resume", {"after": self.halted_reason})
            self.halted_reason = None
        poses = np.array([self.states[j][0].pose for j in range(n)])
        vels = np.array([self.states[j][0].vel for j in range(n)])
        origin = min(self.states[j][0].t for j in range(n))
        if self.traj_t0 is None:
            self._publish_all(np.zeros((n, 3)), origin)
            return
        ref, rate = self.trajectory.sample(now - self.traj_t0)
        try:
            cmds = self.law.command(poses, vels, ref, rate, self.shape.values(now),
                                    self.shape.rates(now), 1.0 / self.rate)
        except SpecificationError as exc:  # includes SingularityError
            self._halt(f"cluster variables undefined: {exc}")
            cmds = np.zeros((n, 3))
        if not np.all(np.isfinite(cmds)):
            self._halt("non-finite command")
            cmds = np.zeros((n, 3))
        self._publish_all(cmds, origin)

    async def _loop(self) -> None:
        period = 1.0 / self.rate
        loop = asyncio.get_running_loop()
        next_tick = loop.time()
        while not self.stopping:
            self.step()
            next_tick += period
            delay = next_tick - loop.time()
            if delay < -period:
                next_tick, delay = loop.time(), 0.0
            if await self.sleep(delay):
                break

    def _stats_detail(self, final: bool = False) -> dict[str, object]:
        return {"sent": self.sent, "received": self.received, "rejected": self.rejects.total,
                "rejected_by_reason": dict(self.rejects.by_reason), "final": final,
                "halted": self.halted_reason or "", "rate": self.rate}

    async def _stats(self) -> None:
        while not await self.sleep(2.0):
            self._event("stats", self._stats_detail())

