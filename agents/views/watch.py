"""The one model of a running fleet that the live views and the supervisor share.

:class:`FleetWatch` takes what a fleet says (states, events, trajectory, shape, liveliness)
and keeps, per robot, what a person watching it wants to know: its newest state, role and
leader, its publish rate, its information age and the age its last hop added, its formation
error, how many messages it rejected, whether it is alive, lost or rejoining; and the fleet's
graph (designed and repaired edges), the reference trajectory in force and the latest events.
Each robot's newest state and liveness live in its :class:`agents.core.roster.Roster`. It is
plain logic over decoded messages (unit-testable without Zenoh); :mod:`agents.views.session`
feeds it from a read-only Zenoh session.
"""

from __future__ import annotations

import math
import statistics
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from agents.core.roster import Roster
from agents.core.shaping import ShapeState
from agents.core.tracking import TrajectoryState
from agents.runs.metrics import formation_errors
from agents.scenario.spec import Scenario
from agents.views.events import WatchedEvent, watched
from cluster.exceptions import SpecificationError
from cluster.leadfollower import LeadFollower
from transport.codec import decode, decode_state
from transport.events import decode_event
from transport.exceptions import MessageError
from transport.keys import FleetKeys
from transport.messages import Event, Shape, State, TrajectoryMsg

__all__ = [
    "EVENTS_KEPT",
    "SILENT_AFTER",
    "Edge",
    "EdgeState",
    "FleetWatch",
    "Liveness",
    "RobotView",
]

#: How many of the latest events a :class:`FleetWatch` keeps.
EVENTS_KEPT = 200
#: Information ages kept per robot for the running median.
_AGES_KEPT = 40
#: Window (s) over which a robot's publish rate is measured.
_RATE_WINDOW = 2.0
#: Recent sequence numbers kept per robot, to find the leader state a hop used.
_SEQS_KEPT = 64
#: A live robot silent for this long (s) is shown as ``silent``.
SILENT_AFTER = 1.0

#: How a robot is doing: ``alive`` (token and recent states), ``silent`` (token but no state
#: for :data:`SILENT_AFTER` s), ``rejoining`` (restarted, taking its place), ``lost`` (its token
#: went away) or ``absent`` (never seen).
Liveness = Literal["alive", "silent", "rejoining", "lost", "absent"]
#: An edge of the graph: ``ok``, ``lost`` (an end is lost), ``rejoining`` (an end is
#: rejoining) or ``repair`` (an edge the repair rule made, not in the design).
EdgeState = Literal["ok", "lost", "rejoining", "repair"]


@dataclass
class RobotView:
    """What a :class:`FleetWatch` knows about one robot.

    Attributes
    ----------
    id : int
        Robot id.
    roster : Roster
        The fleet's roster, which holds its newest state and liveness (:attr:`state`,
        :attr:`received`, :attr:`alive`).
    index : int
        Its index in the roster.
    role : str
        From its newest state (``leader``, ``follower``, ``rejoining``...).
    leader : int or None
        The robot its newest state was computed from (``src.leader``).
    info_age_ms : float or None
        ``t - src.origin`` of its newest state (0 for the root), ms.
    hop_age_ms : float or None
        What its last hop added: its state's ``t`` minus the leader state's ``t``, ms.
    rejected : int
        Messages it rejected, from its newest ``stats`` event.
    error_m : float or None
        Formation error (m), from the last :meth:`FleetWatch.update_errors`.
    """

    id: int
    roster: Roster = field(repr=False)
    index: int
    role: str = ""
    leader: int | None = None
    info_age_ms: float | None = None
    hop_age_ms: float | None = None
    rejected: int = 0
    error_m: float | None = None
    ages: deque[float] = field(default_factory=lambda: deque(maxlen=_AGES_KEPT))
    arrivals: deque[float] = field(default_factory=deque)
    first_arrival: float = 0.0
    seqs: dict[int, float] = field(default_factory=dict)

    @property
    def state(self) -> State | None:
        """Its newest state (ordering rule of :mod:`agents.core.ordering`), or None."""
        return self.roster.state(self.index)

    @property
    def received(self) -> float:
        """Local time (s since the epoch) its newest state arrived (0 before any)."""
        h = self.roster.get(self.index)
        return 0.0 if h is None else h.received

    @property
    def alive(self) -> bool | None:
        """Its liveliness token: None before it was ever seen."""
        return self.roster.alive_of(self.index)

    def liveness(self, now: float) -> Liveness:
        """How the robot is doing at local time ``now`` (see :data:`Liveness`)."""
        if self.alive is None:
            return "absent" if self.state is None else "alive"
        if not self.alive:
            return "lost"
        if self.role == "rejoining":
            return "rejoining"
        if self.state is None or now - self.received > SILENT_AFTER:
            return "silent"
        return "alive"

    def rate(self, now: float) -> float:
        """States taken (each newer than the one before) per second over the last
        :data:`_RATE_WINDOW` s, or since the first if that is more recent."""
        while self.arrivals and self.arrivals[0] < now - _RATE_WINDOW:
            self.arrivals.popleft()
        span = min(_RATE_WINDOW, now - self.first_arrival) if self.first_arrival else 0.0
        return len(self.arrivals) / max(span, 0.5)

    def age_p50(self) -> float | None:
        """Median information age (ms) of its last states, or None."""
        return statistics.median(self.ages) if self.ages else None


@dataclass(frozen=True)
class Edge:
    """One edge of the fleet's graph: ``follower`` uses ``leader``'s state.

    Attributes
    ----------
    leader, follower : int
        Robot ids.
    state : EdgeState
        See :data:`EdgeState`.
    age_ms : float or None
        The information age the edge carries: the follower's last hop age (ms).
    """

    leader: int
    follower: int
    state: EdgeState
    age_ms: float | None


class FleetWatch:
    """The live model of one fleet, fed with decoded messages.

    Parameters
    ----------
    scenario : Scenario
        The fleet's scenario (its robots, definition, trajectory and shape).

    Attributes
    ----------
    roster : Roster
        Each robot's newest state and liveness, by index in the scenario's order.
    robots : dict of int to RobotView
        By robot id, in the scenario's order.
    events : deque of WatchedEvent
        The latest events, oldest first.
    rejected : int
        Messages this watcher could not decode (dropped).
    processes : set of str
        Liveliness keys alive now (robots, controller, supervisor).
    seen_any : bool
        Whether any process of the fleet was ever seen alive.
    changes : int
        Bumped on every event (views poll it to tell what is new).
    """

    def __init__(self, scenario: Scenario) -> None:
        self.sc = scenario
        self.keys = FleetKeys(scenario.fleet)
        self.roster = Roster(scenario.ids)
        self.robots: dict[int, RobotView] = {
            rid: RobotView(rid, self.roster, j) for j, rid in enumerate(scenario.ids)}
        self.track = TrajectoryState(scenario.trajectory)
        self.shape = ShapeState(scenario.definition, scenario.shape)
        self.events: deque[WatchedEvent] = deque(maxlen=EVENTS_KEPT)
        self.event_count = 0
        self.rejected = 0
        self.processes: set[str] = set()
        self.seen_any = False
        d = scenario.definition
        self.design: list[tuple[int, int]] = []  # (leader id, follower id)
        if isinstance(d, LeadFollower):
            self.design = [(scenario.ids[int(p)], scenario.ids[j])
                           for j, p in enumerate(d.parents) if int(p) >= 0]
        elif not scenario.centralized:  # potential fields: the neighbour graph
            deps = d.dependencies()
            self.design = [(scenario.ids[i], scenario.ids[j]) for j in range(d.n)
                           for i in sorted(deps[j]) if i != j]

    # ------------------------------------------------------------------------ feeding it
    def on_state(self, key: str, payload: bytes, t_recv: float) -> None:
        """A payload on ``robot/<id>/state``: decode it (or count it dropped) and take it."""
        rid = self.keys.robot_id_from_key(key)
        try:
            msg = decode_state(payload, rid=rid)
        except MessageError:
            self.rejected += 1
            return
        self.take_state(msg, t_recv)

    def take_state(self, msg: State, t_recv: float) -> None:
        """Take a decoded state (dropped if stale, unknown or sent from the future)."""
        verdict = self.roster.offer(msg, t_recv)
        if verdict == "unknown":  # not a robot of this fleet
            self.rejected += 1
        if verdict != "newer":
            return
        view = self.robots[msg.id]
        view.arrivals.append(t_recv)
        view.first_arrival = view.first_arrival or t_recv
        view.seqs[msg.seq] = msg.t
        if len(view.seqs) > _SEQS_KEPT:
            del view.seqs[next(iter(view.seqs))]
        view.role = msg.role
        if msg.src is None:
            view.leader, view.hop_age_ms = None, None
            view.info_age_ms = 0.0 if msg.role == "leader" else None
        else:
            view.leader = msg.src.leader
            view.info_age_ms = (msg.t - msg.src.origin) * 1000.0
            lead = self.robots.get(msg.src.leader)
            lt = None if lead is None else lead.seqs.get(msg.src.leader_seq)
            view.hop_age_ms = None if lt is None else (msg.t - lt) * 1000.0
        if view.info_age_ms is not None:
            view.ages.append(view.info_age_ms)

    def on_event(self, key: str, payload: bytes, t_recv: float) -> None:
        """A payload on an events key: taken as its key's sender's (one whose ``robot`` field
        names another sender is counted in :attr:`rejected`)."""
        try:
            ev, _ = decode_event(self.keys, key, payload)
        except MessageError:
            self.rejected += 1
            return
        self.take_event(ev)

    def take_event(self, ev: Event) -> None:
        """Take a decoded event: ``stats`` update the counters, others may be shown."""
        if ev.what == "stats" and ev.robot in self.robots:
            n = ev.detail.get("rejected")
            if isinstance(n, int) and not isinstance(n, bool):
                self.robots[ev.robot].rejected = n
            return
        shown = watched(ev)
        if shown is not None:
            self._add(shown)

    def on_trajectory(self, key: str, payload: bytes, t_recv: float) -> None:
        """A payload on ``trajectory``: take a newer revision."""
        try:
            msg = decode(payload, TrajectoryMsg)
            first = not self.track.started
            if self.track.apply(msg) and first:
                self.shape.anchor(msg.t0)
        except (MessageError, SpecificationError):
            self.rejected += 1

    def on_shape(self, key: str, payload: bytes, t_recv: float) -> None:
        """A payload on ``shape``: take a newer reachable shape."""
        try:
            self.shape.apply(decode(payload, Shape))
        except (MessageError, SpecificationError):
            self.rejected += 1

    def on_alive(self, key: str, alive: bool, t: float) -> None:
        """A liveliness change of any process of the fleet."""
        if alive:
            self.processes.add(key)
            self.seen_any = True
        else:
            self.processes.discard(key)
        rid = self.keys.robot_id_from_key(key)
        j = self.roster.index(rid)
        if j is not None:
            was = self.roster.alive_of(j)
            self.roster.set_alive(j, alive)
            if was is not None or not alive:  # the first sighting is not news
                what = "alive" if alive else "lost"
                self._add(WatchedEvent(t, what, rid, f"robot {rid} {what.upper()}",
                                       "info" if alive else "error"))
        elif key in (self.keys.supervisor_alive, self.keys.controller_alive):
            who = key.rsplit("/", 2)[-2]
            if not alive:
                self._add(WatchedEvent(t, "lost", None, f"{who} LOST", "warning"))

    def _add(self, ev: WatchedEvent) -> None:
        self.events.append(ev)
        self.event_count += 1

    # --------------------------------------------------------------------------- reading
    @property
    def fleet_gone(self) -> bool:
        """Whether the fleet was seen and every one of its processes is gone now."""
        return self.seen_any and not self.processes

    def live_ids(self) -> list[int]:
        """Ids of the robots alive now (token present, or a state without a token seen)."""
        return [rid for rid, v in self.robots.items()
                if v.alive or (v.alive is None and v.state is not None)]

    def rate_text(self, now: float) -> str:
        """The rate the fleet holds now, for a progress line: the median and the slowest of
        the robots' rates (:meth:`RobotView.rate`) among those alive, against the rate asked."""
        rates = sorted(self.robots[rid].rate(now) for rid in self.live_ids())
        if not rates:
            return f"rate n/a (asked {self.sc.rate:g} Hz)"
        return (f"rate {statistics.median(rates):.1f} Hz, slowest {rates[0]:.1f} "
                f"(asked {self.sc.rate:g})")

    def update_errors(self, now: float) -> None:
        """Recompute every robot's formation error from the newest poses at ``now``."""
        ids = self.sc.ids
        present = [ids.index(r) for r in self.live_ids() if self.robots[r].state is not None]
        poses = np.zeros((self.sc.n, 3))
        for j in present:
            st = self.robots[ids[j]].state
            if st is not None:
                poses[j] = st.pose
        err = formation_errors(self.sc.definition, poses, self.shape.values(now), present)
        for j, rid in enumerate(ids):
            e = float(err[j])
            self.robots[rid].error_m = None if math.isnan(e) else e

    def edges(self, now: float) -> list[Edge]:
        """The graph now: the designed edges, marked lost or rejoining where an end is, plus
        the edges the repair rule made (a robot following another than its designed leader).
        """
        out: list[Edge] = []
        seen: set[tuple[int, int]] = set()
        for lead, fol in self.design:
            seen.add((lead, fol))
            out.append(Edge(lead, fol, self._edge_state(lead, fol, now),
                            self.robots[fol].hop_age_ms
                            if self.robots[fol].leader == lead else None))
        for rid, v in self.robots.items():
            if (v.leader is not None and v.leader in self.robots and (v.leader, rid) not in seen
                    and v.liveness(now) not in ("lost", "absent")
                    and isinstance(self.sc.definition, LeadFollower)):
                seen.add((v.leader, rid))
                state = self._edge_state(v.leader, rid, now)
                out.append(Edge(v.leader, rid, "repair" if state == "ok" else state,
                                v.hop_age_ms))
        return out

    def _edge_state(self, lead: int, fol: int, now: float) -> EdgeState:
        ends = (self.robots[lead].liveness(now), self.robots[fol].liveness(now))
        if "lost" in ends:
            return "lost"
        if "rejoining" in ends:
            return "rejoining"
        return "ok"

    def reference(self, now: float) -> tuple[float, float, float]:
        """The reference pose (x, y, heading) at ``now``."""
        pose, _ = self.track.sample(now)
        return (float(pose[0]), float(pose[1]), float(pose[2]))
