"""What every process of a fleet shares: :class:`FleetService`.

The robot agent, the centralized controller and the supervisor are each a
:class:`FleetService`. The base opens the Zenoh node and declares the process's liveliness
token, keeps the fleet's keys, the trajectory and shape in force, and the reject counter,
decodes messages or counts why not (:meth:`FleetService.decode_or_reject`), publishes events
and periodic ``stats``, and runs supervised periodic tasks (:meth:`FleetService.every`). A
process adds only its own subscriptions (:meth:`setup`), tasks (:meth:`tasks`) and statistics
(:meth:`stats_detail`).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import deque
from collections.abc import Callable, Coroutine
from typing import Any, TypeVar, cast

from agents.core.ordering import too_far_ahead
from agents.core.service import Service
from agents.core.shaping import ShapeState
from agents.core.tracking import TrajectoryState
from agents.scenario.spec import Scenario
from cluster.exceptions import SpecificationError
from cluster.trajectory import check_speed, trajectory_from_spec
from transport.bridge import Node
from transport.codec import RejectCounter, decode, decode_state, encode
from transport.config import SessionSettings
from transport.exceptions import MessageError
from transport.keys import FleetKeys
from transport.messages import Command, Event, Shape, State, TrajectoryMsg

__all__ = ["CLOSE_TIMEOUT", "KEPT_EVENTS", "MIN_CLOSE", "RECENT_EVENTS", "RID_CACHE",
           "STATS_PERIOD", "STOP_BUDGET", "FleetService", "close_budget"]

_log = logging.getLogger(__name__)

_M = TypeVar("_M", State, Command, TrajectoryMsg, Shape, Event)

#: Seconds between two ``stats`` events.
STATS_PERIOD = 2.0
#: How long a process that exits right after stopping waits for its session to close (s).
CLOSE_TIMEOUT = 1.5
#: Such a process aims to end its session's close this long (s) after its stop request: the
#: wait for the close is what the stop left of it, capped by :data:`CLOSE_TIMEOUT` and at
#: least :data:`MIN_CLOSE`. It is a target, not a bound: a loaded machine adds its delays
#: (a 100-robot peer mesh: BENCHMARKS.md).
STOP_BUDGET = 1.7
#: The least time (s) a session is given to close.
MIN_CLOSE = 0.2

#: How many distinct keys :meth:`FleetService.robot_of` remembers the robot id of.
RID_CACHE = 4096


def close_budget(cap: float, since_stop: float | None) -> float:
    """How long (s) a session may take to close, ``since_stop`` s after the stop request
    (None: the service ended without one): what is left of :data:`STOP_BUDGET`, at most
    ``cap`` and at least :data:`MIN_CLOSE`."""
    left = STOP_BUDGET - (since_stop if since_stop is not None else 0.0)
    return max(MIN_CLOSE, min(cap, left))


#: How many of its latest events a process holds on to, and how many it keeps at most while
#: it may be cut off (the oldest go first).
RECENT_EVENTS = 32
KEPT_EVENTS = 512
#: Events not kept to be sent again: counters and clock answers, stale once late.
_NOT_KEPT = frozenset({"stats", "pong"})


class FleetService(Service):
    """Base of a fleet's processes.

    ``stats_period`` (class attribute): seconds between ``stats`` events, None for none.

    Parameters
    ----------
    scenario : Scenario
    settings : SessionSettings
        Zenoh session settings.
    name : str
        Process name in logs (``agent2``, ``controller``, ``supervisor``).
    robot : int or None
        The robot id events are published under (None for fleet-wide processes).
    """

    stats_period: float | None = STATS_PERIOD
    #: Longest wait (s) for the Zenoh session to close when stopping (None: as long as it
    #: takes). Agents and the controller bound it: they end with ``os._exit`` right after.
    close_timeout: float | None = None
    #: Whether the close waits only for what the stop left of :data:`STOP_BUDGET`
    #: (``close_timeout`` in full otherwise: a real robot's last stop command must get out)
    budget_close = True

    def __init__(self, scenario: Scenario, settings: SessionSettings, name: str,
                 robot: int | None = None) -> None:
        super().__init__()
        self.sc = scenario
        self.settings = settings
        self.name = name
        self.robot = robot
        self.keys = FleetKeys(scenario.fleet)
        self.node: Node | None = None
        self.rejects = RejectCounter()
        self.track = TrajectoryState(scenario.trajectory)
        self.shape = ShapeState(scenario.definition, scenario.shape)
        self.sent = 0
        #: the latest events this process published (key, payload, send time), and while
        #: :attr:`keeping`, every one since: what may have been lost in a partition, to send
        #: again once the process is back (:meth:`send_kept`)
        self.recent_events: deque[tuple[str, bytes, float]] = deque(maxlen=RECENT_EVENTS)
        self.kept_events: deque[tuple[str, bytes, float]] = deque(maxlen=KEPT_EVENTS)
        self.keeping = False
        self.received = 0
        self._fleet_ids = frozenset(scenario.ids)
        #: robot id (or None) of each key seen, so a state stream parses its key once; at
        #: most RID_CACHE keys (a wildcard subscriber could be sent any number of them)
        self._rid_of: dict[str, int | None] = {}
        #: the last well-formed trajectory payload taken or found not newer
        self._traj_seen: bytes | None = None

    # ------------------------------------------------------------------ what a process adds
    @property
    def token(self) -> str:
        """Key of this process's liveliness token."""
        raise NotImplementedError

    @property
    def events_key(self) -> str:
        """Key this process publishes its events on: its own (``robot/<id>/events`` for a
        robot's agent), so the router's rules bind each event to its sender."""
        if self.robot is None:
            raise NotImplementedError(f"{type(self).__name__}: a process without a robot id "
                                      "names its events key")
        return self.keys.robot_events(self.robot)

    def setup(self, node: Node) -> None:
        """Declare this process's subscriptions (the node is open, the token declared)."""

    def tasks(self) -> list[tuple[str, Coroutine[Any, Any, None]]]:
        """This process's long-running tasks, by name (the stats task is added)."""
        return []

    def finish(self) -> None:
        """Last words before the node closes (after the tasks ended)."""

    def stats_detail(self) -> dict[str, object]:
        """This process's counters for its ``stats`` events."""
        return {}

    # ------------------------------------------------------------------------ life cycle
    async def main(self) -> None:
        async with Node(self.settings, name=self.name,
                        close_timeout=self.close_timeout) as node:
            self.node = node
            node.declare_publisher(self.events_key)
            node.declare_token(self.token)
            with node.lock:
                self.setup(node)
            try:
                async with asyncio.TaskGroup() as tg:
                    for name, coro in self.tasks():
                        self.spawn(tg, coro, name)
                    if self.stats_period is not None:
                        self.spawn(tg, self.every(self.stats_period, self.publish_stats,
                                                  first=self.stats_period), "stats")
            finally:  # also after a crashed task: a real robot's base is still stopped
                with node.lock:
                    self.finish()
                    if self.stats_period is not None:
                        self.publish_stats(final=True)
                t_close = time.monotonic()
                if self.close_timeout is not None and self.budget_close:
                    node.close_timeout = close_budget(self.close_timeout,
                                                      self._since_stop(t_close))
        with node.lock:  # a direct handler still running sees either the node or None
            self.node = None
        done = time.monotonic()
        since = self._since_stop(done)
        if since is not None:
            _log.info("%s: stopped (%s) %.2f s after the request: tasks and finish %.2f s, "
                      "session close %.2f s", self.name, self.stop_reason, since,
                      since - (done - t_close), done - t_close)

    def _since_stop(self, now: float) -> float | None:
        return None if self.stop_requested is None else now - self.stop_requested

    async def every(self, period: float, fn: Callable[[], None], *,
                    first: float = 0.0) -> None:
        """Call ``fn()`` every ``period`` s (holding the node's lock) until stopping.

        Ticks keep a fixed schedule; after a stall longer than a period the schedule restarts
        from now instead of firing the missed ticks back to back.
        """
        loop = asyncio.get_running_loop()
        next_tick = loop.time() + first
        while not await self.sleep(next_tick - loop.time()):
            if self.node is not None:
                with self.node.lock:
                    fn()
            else:
                fn()
            next_tick += period
            if next_tick < loop.time() - period:
                next_tick = loop.time()

    # ------------------------------------------------------------------------- messages
    def reject(self, reason: str, key: str, detail: str = "") -> None:
        """Count a dropped message (and log it, at most once a second)."""
        self.rejects.add(reason)
        if self.rejects.should_log(time.monotonic()):
            _log.warning("%s: dropped message on %s (%s %s); %d rejected so far", self.name,
                         key, reason, detail, self.rejects.total)

    def decode_or_reject(self, key: str, payload: bytes, expect: type[_M], *,
                         rid: int | None = None, received: float | None = None) -> _M | None:
        """Decode ``payload`` as ``expect`` or count why not and return None.

        ``rid``: the robot id the key names; a State or Command claiming another is rejected
        (``id_mismatch``), and so is an id outside the fleet (``unknown_id``). ``received``:
        the local receive time; a message sent further ahead of it than
        :data:`agents.core.ordering.FUTURE_TOLERANCE` is rejected (``future``).
        """
        try:
            # states come 20+ times a second per robot: the fast decoder, same results
            msg = (cast(_M, decode_state(payload, rid=rid))  # type: ignore[redundant-cast]
                   if expect is State else decode(payload, expect, rid=rid))
        except MessageError as exc:
            self.reject(exc.reason, key, str(exc))
            return None
        if rid is not None and rid not in self._fleet_ids:
            self.reject("unknown_id", key, f"id {rid}")
            return None
        sent = getattr(msg, "t", None)
        if received is not None and isinstance(sent, float) and too_far_ahead(sent, received):
            self.reject("future", key, f"sent {sent - received:.3g} s ahead of its arrival")
            return None
        return msg

    def state_of(self, key: str, payload: bytes, t_recv: float) -> State | None:
        """The state a sample on a robot's state key carries, counted as received; None (the
        reason counted) when the key names no robot or the payload is refused
        (:meth:`decode_or_reject`)."""
        rid = self.robot_of(key)
        if rid is None:
            self.reject("id_mismatch", key, "not a robot key")
            return None
        msg = self.decode_or_reject(key, payload, State, rid=rid, received=t_recv)
        if msg is not None:
            self.received += 1
        return msg

    def robot_of(self, key: str) -> int | None:
        """The robot id a state/command key names (None if it names none)."""
        try:
            return self._rid_of[key]
        except KeyError:
            rid = self.keys.robot_id_from_key(key)
            if len(self._rid_of) < RID_CACHE:
                self._rid_of[key] = rid
            return rid

    def event(self, what: str, detail: dict[str, object]) -> None:
        """Publish an event on this process's :attr:`events_key`."""
        node = self.node
        if node is None:
            return
        ev = Event(t=time.time(), what=what, robot=self.robot, detail=dict(detail))
        try:
            payload = encode(ev)
        except MessageError:
            _log.exception("%s: could not encode event %s", self.name, what)
            return
        if what not in _NOT_KEPT:
            sent = (self.events_key, payload, ev.t)
            self.recent_events.append(sent)
            if self.keeping:
                self.kept_events.append(sent)
        node.publish(self.events_key, payload)

    def keep_events(self, since: float) -> None:
        """Keep every event from now on, and the ones sent since ``since`` (s since the
        epoch), to send them again later: the process may be cut off from the fleet."""
        if not self.keeping:
            self.keeping = True
            self.kept_events.extend(e for e in self.recent_events if e[2] >= since)

    def send_kept(self) -> int:
        """Send the events kept since :meth:`keep_events` again, with their own times, and
        stop keeping; return how many. A receiver takes an event it already has once."""
        node, kept = self.node, list(self.kept_events)
        self.keeping = False
        self.kept_events.clear()
        if node is not None:
            for key, payload, _ in kept:
                node.publish(key, payload)
        return len(kept)

    def publish_stats(self, final: bool = False) -> None:
        """Publish a ``stats`` event: the common counters plus :meth:`stats_detail`."""
        self.event("stats", {
            "sent": self.sent, "received": self.received, "rejected": self.rejects.total,
            "rejected_by_reason": self.rejects.by_reason, "final": final,
            **self.stats_detail()})

    def answer_clock(self, node: Node) -> None:
        """Answer the supervisor's clock probes (what every process but it does)."""
        node.subscribe(self.keys.clock, self.on_ping)

    def on_ping(self, key: str, payload: bytes, t_recv: float) -> None:
        """Answer a clock probe with a pong on :attr:`events_key` (NTP-style: t1 sent, t2
        received, t3 answered)."""
        msg = self.decode_or_reject(key, payload, Event)
        if msg is None:
            return
        t1 = msg.detail.get("t1")
        if msg.what != "ping" or isinstance(t1, bool) or not isinstance(t1, int | float):
            self.reject("value", key, "not a ping")
            return
        self.event("pong", {"t1": float(t1), "t2": t_recv, "t3": time.time()})

    # ------------------------------------------------------------ trajectory and shape
    def follow_plan(self, node: Node) -> None:
        """Subscribe to the fleet's trajectory and shape (what every controlling process
        does)."""
        node.subscribe(self.keys.trajectory, self.on_trajectory_message)
        node.subscribe(self.keys.shape, self.on_shape_message)

    def on_trajectory_message(self, key: str, payload: bytes, t_recv: float) -> None:
        """Take a newer trajectory revision, or count and report why not.

        The supervisor sends the current trajectory again every second: a payload equal to
        the last well-formed one taken or found not newer is skipped without decoding (it
        would decode to the same revision, which is not newer). Anything else is decoded, so
        every malformed or refused copy is still counted.
        """
        if payload == self._traj_seen:
            return
        msg = self.decode_or_reject(key, payload, TrajectoryMsg)
        if msg is None:
            return
        if msg.rev <= self.track.rev:
            self._traj_seen = payload
            return
        first = not self.track.started
        try:
            traj = trajectory_from_spec(msg.spec, "injected trajectory")
            check_speed(traj, self.sc.limits.v_max, f"trajectory rev {msg.rev}")
            self.track.set(traj, msg.t0, msg.rev)
        except SpecificationError as exc:
            self.reject("value", key, str(exc))
            self.event("refused", {"what": "trajectory", "rev": msg.rev, "reason": str(exc)})
            return
        self._traj_seen = payload
        if first:
            self.shape.anchor(msg.t0)
        self.event("trajectory", {"rev": msg.rev, "t0": msg.t0})

    def on_shape_message(self, key: str, payload: bytes, t_recv: float) -> None:
        """Take a newer reachable shape, or count and report why not."""
        msg = self.decode_or_reject(key, payload, Shape)
        if msg is None:
            return
        try:
            applied = self.shape.apply(msg)
        except SpecificationError as exc:
            self.reject("value", key, str(exc))
            self.event("refused", {"what": "shape", "rev": msg.rev, "reason": str(exc)})
            return
        if applied:
            self.event("shape", {"rev": msg.rev, "values": dict(msg.values), "ramp": msg.ramp})
