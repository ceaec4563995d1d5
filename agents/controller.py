"""The centralized cluster controller: one process for a centralized definition (the centroid
triangle of section III, virtual structures, or any cluster run with ``law = "centralized"``).

It subscribes to every robot's state, runs the full-cluster controller with the dense inverse
Jacobian at the control rate, and publishes each robot's velocity command. When a robot is lost
(its liveliness token goes) or its state goes stale, the controller cannot compute the cluster
variables any more: it commands every robot to stop, says why in an event, and resumes when
the fleet is whole again. Agents stop by themselves when commands stop coming (watchdog).
Near a singularity its commands slow down (:mod:`cluster.conditioning`) and it puts a
``near_singular`` event, and ``singularity_clear`` once clear again.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Coroutine
from typing import Any

import numpy as np

from agents.core.flags import own_settings, rate_arg, scenario_arg
from agents.core.fleetservice import CLOSE_TIMEOUT, FleetService
from agents.core.roster import Roster
from agents.core.service import run_service
from agents.scenario.catalog import resolve_scenario
from agents.scenario.errors import ScenarioError
from agents.scenario.spec import Scenario
from cluster.conditioning import COND_SLOW, ConditionWatch
from cluster.exceptions import SpecificationError
from cluster.law import CentralizedLaw
from transport.bridge import Node
from transport.codec import encode
from transport.config import SessionSettings
from transport.flags import add_session_args
from transport.messages import Command

__all__ = ["CentralController", "add_parser", "run"]

_log = logging.getLogger(__name__)


class CentralController(FleetService):
    """Central controller process of a fleet.

    Parameters
    ----------
    scenario : Scenario
    settings : SessionSettings
    rate : float, optional
        Control rate (Hz), default the scenario's.

    Attributes
    ----------
    roster : Roster
        Each robot's newest state and liveness (a lost robot's state is forgotten).
    """

    close_timeout = CLOSE_TIMEOUT

    def __init__(self, scenario: Scenario, settings: SessionSettings,
                 rate: float | None = None) -> None:
        super().__init__(scenario, settings, "controller")
        self.rate = float(rate or scenario.rate)
        self.law = CentralizedLaw(scenario.definition, scenario.gains, scenario.limits,
                                  controls_heading=scenario.model != "diffdrive")
        self.watch = ConditionWatch()
        self.roster = Roster(scenario.ids)  # each robot's newest state and liveness
        self.seq = 0
        self.halted_reason: str | None = None
        self.complete_once = False
        self.stale_after = max(0.5, 10.0 / self.rate)

    @property
    def token(self) -> str:
        return self.keys.controller_alive

    @property
    def events_key(self) -> str:
        return self.keys.controller_events

    def setup(self, node: Node) -> None:
        node.subscribe(self.keys.all_states, self._on_state, latest_only=True)
        self.follow_plan(node)
        node.watch_liveliness(self.keys.all_alive, self._on_alive)

    def tasks(self) -> list[tuple[str, Coroutine[Any, Any, None]]]:
        return [("control", self.every(1.0 / self.rate, self.step))]

    def finish(self) -> None:
        # leave the robots at rest when the controller stops cleanly
        self._publish_all(np.zeros((self.sc.n, 3)), time.time())

    # ---------------------------------------------------------------------------- handlers
    def _on_state(self, key: str, payload: bytes, t_recv: float) -> None:
        msg = self.state_of(key, payload, t_recv)
        if msg is not None:
            self.roster.offer(msg, time.time())

    def _on_alive(self, key: str, alive: bool, t: float) -> None:
        j = self.roster.index(self.robot_of(key))
        if j is None:
            return
        self.roster.set_alive(j, alive)
        if not alive:
            self.roster.forget(j)

    # ----------------------------------------------------------------------------- control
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
            self.event("controller_halt", {"reason": reason})

    def step(self) -> None:
        """One control step over the latest states."""
        now = time.time()
        n = self.sc.n
        missing = [self.sc.ids[j] for j in self.roster.missing(now, self.stale_after)]
        if missing:
            if self.complete_once:  # before the fleet was first whole, this is start-up
                self._halt(f"no current state from robot(s) {missing}")
            self._publish_all(np.zeros((n, 3)), now)
            return
        self.complete_once = True
        if self.halted_reason is not None:
            self.event("controller_resume", {"after": self.halted_reason})
            self.halted_reason = None
        states = [self.roster[j].state for j in range(n)]
        poses = np.array([s.pose for s in states])
        vels = np.array([s.vel for s in states])
        origin = min(s.t for s in states)
        if not self.track.started:
            self._publish_all(np.zeros((n, 3)), origin)
            return
        ref3, rate3 = self.track.sample(now)
        ref, rate = np.array(ref3), np.array(rate3)
        try:
            cmds = self.law.command(poses, vels, ref, rate, self.shape.values(now),
                                    self.shape.rates(now), 1.0 / self.rate)
        except SpecificationError as exc:  # includes SingularityError
            self._halt(f"cluster variables undefined: {exc}")
            cmds = np.zeros((n, 3))
        if not np.all(np.isfinite(cmds)):
            self._halt("non-finite command")
            cmds = np.zeros((n, 3))
        self._watch_condition()
        self._publish_all(cmds, origin)

    def _watch_condition(self) -> None:
        """Say when the fleet drifts toward a singularity and is slowed (and when not)."""
        law = self.law
        warn = self.watch.update(law.condition)
        if warn is not None:
            self.event(warn, {"condition": law.condition, "speed_scale": law.scale,
                              "threshold": COND_SLOW})

    def stats_detail(self) -> dict[str, object]:
        return {"halted": self.halted_reason or "", "rate": self.rate}


def add_parser(sub: Any) -> None:
    """The ``clusterspace controller`` subcommand."""
    p = sub.add_parser("controller", help="run the centralized cluster controller")
    scenario_arg(p)
    rate_arg(p)
    add_session_args(p)
    p.set_defaults(run=run)


def run(ns: argparse.Namespace) -> int:
    """Run the central controller of a centralized scenario until it is stopped."""
    sc = resolve_scenario(ns.scenario)
    settings = own_settings(ns, "controller", sc)
    if not sc.centralized:
        raise ScenarioError(f"{sc.source}: {type(sc.definition).__name__} runs distributed; "
                            "it has no central controller")
    return run_service(CentralController(sc, settings, rate=ns.rate), fast_exit=True)
