"""The robot agent: one OS process per robot, running asyncio over one Zenoh session.

The agent owns its simulated robot, its controller block and its Jacobian block. It subscribes
only to the states its block depends on, as derived from the cluster definition's sparsity: a
lead-follower follower hears its (effective) leader, a potential-field robot its graph
neighbours, a member of a centralized cluster only its own command. It publishes its own state
(pose, velocity, sequence number, send time and the provenance of the leader state it used).

Control runs periodically (default 20 Hz) or, for followers, on each new leader state (event
mode). A lead-follower agent watches the fleet's liveliness tokens and applies the shared repair
rule (:func:`cluster.formation.effective_tree`) when robots are lost or come back. Malformed
or impersonating messages are dropped and counted, never crash or steer the agent.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from agents.scenario import Scenario, ScenarioError
from agents.service import Service
from agents.shaping import ShapeState
from cluster.control import Gains
from cluster.exceptions import SpecificationError
from cluster.formation import RepairedTree, effective_tree, formation_poses
from cluster.law import FollowerBlocks, LeaderBlock, PotentialBlock
from cluster.leadfollower import LeadFollower
from cluster.potential import PotentialField
from cluster.robots import make_robots
from cluster.trajectory import Trajectory, trajectory_from_spec
from transport.bridge import Node
from transport.codec import (
    Command,
    Event,
    Provenance,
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

__all__ = ["LinkImpairment", "RobotAgent", "parse_duration"]

_log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

#: Plant integration step (s); the control period is split into steps no longer than this.
PLANT_STEP = 0.01
#: A neighbour state older than this many control periods (at least 0.5 s) is stale.
STALE_PERIODS = 10
#: A gap this long (s) between two control steps means the process was hung (SIGSTOP).
HANG_GAP = 1.0
#: After a hang the robot base keeps its last command this long (s), then brakes to rest,
#: as a base's command watchdog would.
BASE_WATCHDOG = 0.5
#: A rejoining robot is back in its place when within this distance (m) ...
REJOIN_TOLERANCE = 0.05
#: ... for this long (s).
REJOIN_HOLD = 1.0


def parse_duration(text: str) -> float:
    """Parse ``20ms``, ``0.5s`` or a bare number of seconds into seconds.

    Raises
    ------
    ValueError
        Naming the text when it is not a non-negative duration.
    """
    t = text.strip().lower()
    scale = 1.0
    if t.endswith("ms"):
        t, scale = t[:-2], 1e-3
    elif t.endswith("s"):
        t = t[:-1]
    try:
        v = float(t) * scale
    except ValueError:
        raise ValueError(f"not a duration: {text!r} (use e.g. 20ms or 0.5s)") from None
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"duration must be >= 0, got {text!r}")
    return v


@dataclass(frozen=True)
class LinkImpairment:
    """Delay and loss injected on what an agent receives from its leader or neighbours.

    Attributes
    ----------
    delay : float
        Added delay (s) before a received state is used.
    loss : float
        Share of received states dropped, in [0, 1).
    seed : int
        Seed of the loss draw.
    """

    delay: float = 0.0
    loss: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delay) and self.delay >= 0):
            raise ValueError(f"link delay must be >= 0 s, got {self.delay}")
        if not (0.0 <= self.loss < 1.0):
            raise ValueError(f"link loss must be in [0, 1), got {self.loss}")


@dataclass
class _Heard:
    state: State
    received: float  # local time (time.time()) at which it became usable


class RobotAgent(Service):
    """One robot of a fleet.

    Parameters
    ----------
    scenario : Scenario
    robot_id : int
        This robot's id (must be in the scenario's ids).
    settings : SessionSettings
        Zenoh session settings.
    control_mode : {"periodic", "event"}, optional
        Overrides the scenario's control mode.
    rate : float, optional
        Overrides the scenario's control rate (Hz).
    link : LinkImpairment, optional
        Injected delay and loss on received states.
    rejoin : bool
        The robot is restarted into a running fleet: it places itself in its slot relative to
        the robot it follows (its last physical pose is unknown to a fresh process) and stays
        "rejoining", ignored by its followers, until it holds its place; then the repair that
        covered for it is undone.
    """

    name = "agent"

    def __init__(self, scenario: Scenario, robot_id: int, settings: SessionSettings, *,
                 control_mode: str | None = None, rate: float | None = None,
                 link: LinkImpairment | None = None, rejoin: bool = False) -> None:
        super().__init__()
        self.sc = scenario
        self.id = int(robot_id)
        self.index = scenario.index_of(self.id)
        self.name = f"agent{self.id}"
        self.settings = settings
        self.keys = FleetKeys(scenario.fleet)
        self.mode = control_mode or scenario.control_mode
        if self.mode not in ("periodic", "event"):
            raise ScenarioError(f"control mode must be periodic or event, got {self.mode!r}")
        self.rate = float(rate or scenario.rate)
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ScenarioError(f"control rate must be > 0 Hz, got {rate!r}")
        self.link = link or LinkImpairment()
        self._rng = random.Random(self.link.seed * 1000003 + self.id)
        d = scenario.definition
        self.definition = d
        if scenario.centralized:
            self.role = "member"
        elif isinstance(d, LeadFollower):
            self.role = "leader" if d.root == self.index else "follower"
        elif isinstance(d, PotentialField):
            self.role = "potential"
        else:  # pragma: no cover - scenario validation prevents this
            raise ScenarioError(f"{type(d).__name__} cannot run distributed")
        #: robot indices whose state this block needs (derived from the Jacobian's sparsity)
        self.dependencies = frozenset(d.dependencies()[self.index] - {self.index})
        self.robot = make_robots(scenario.model, scenario.initial[self.index : self.index + 1],
                                 scenario.limits, scenario.lookahead)
        self.u = np.zeros(3)
        self.gains: Gains = scenario.gains
        # differential-drive robots ignore heading commands: do not let those scale the rest
        self.turns = scenario.model != "diffdrive"
        self.leader_block = LeaderBlock(self.gains, scenario.limits, controls_heading=self.turns)
        self.follower_block: FollowerBlocks | None = None
        if isinstance(d, LeadFollower) and self.index != d.root:
            self.follower_block = FollowerBlocks(d, [self.index], self.gains, scenario.limits,
                                                 controls_heading=self.turns)
        self.potential_block = (PotentialBlock(d, [self.index], scenario.limits,
                                               controls_heading=self.turns)
                                if isinstance(d, PotentialField) else None)
        self.trajectory: Trajectory = scenario.trajectory
        self.traj_t0: float | None = None
        self.traj_rev = 0
        self.shape = ShapeState(d, scenario.shape)
        self.heard: dict[int, _Heard] = {}
        self.alive: set[int] = set(range(scenario.n))
        self._tree_cache: tuple[tuple[frozenset[int], tuple[float, ...]], RepairedTree] | None
        self._tree_cache = None
        self.current_leader: int | None = None  # index
        self.cmd: Command | None = None
        self.cmd_received = 0.0
        self.watchdog_tripped = False
        self.rejects = RejectCounter()
        self.sent = 0
        self.received = 0
        self.dropped_link = 0
        self.seq = 0
        self.node: Node | None = None
        self._subscribed: set[int] = set()
        self.stale_after = max(0.5, STALE_PERIODS / self.rate)
        self.lead_follower = isinstance(d, LeadFollower) and self.role != "member"
        self.rejoining = rejoin and self.lead_follower
        self.placed = not self.rejoining
        self.rejoin_ok_since: float | None = None
        self.pending: set[int] = set()  # came back, not yet holding their place
        self.lost_ever: set[int] = set()
        self._tree_initialized = False
        self.last_step = time.time()

    # ------------------------------------------------------------------------------- setup
    async def main(self) -> None:
        async with Node(self.settings, name=self.name) as node:
            self.node = node
            node.declare_token(self.keys.alive(self.id))
            node.subscribe(self.keys.trajectory, self._on_trajectory)
            node.subscribe(self.keys.shape, self._on_shape)
            node.subscribe(self.keys.clock, self._on_ping)
            if self.role == "member":
                node.subscribe(self.keys.cmd(self.id), self._on_command, latest_only=True)
            elif self.role == "potential":
                for j in sorted(self.dependencies):
                    self._listen(j)
            else:
                node.watch_liveliness(self.keys.all_alive, self._on_alive)
                self._update_tree(time.time())
            self._event("started", {"role": self.role, "mode": self.mode, "rate": self.rate,
                                    "depends_on": sorted(self.sc.ids[j] for j in self.dependencies),
                                    "link_delay": self.link.delay, "link_loss": self.link.loss})
            self.last_step = time.time()
            async with asyncio.TaskGroup() as tg:
                self.spawn(tg, self._control_loop(), "control")
                self.spawn(tg, self._stats_loop(), "stats")
            self._publish_stats(final=True)

    def _listen(self, index: int) -> None:
        """Subscribe to robot ``index``'s state (once)."""
        if index in self._subscribed or self.node is None:
            return
        self._subscribed.add(index)
        self.node.subscribe(self.keys.state(self.sc.ids[index]), self._on_state, latest_only=True)

    # ---------------------------------------------------------------------------- handlers
    def _reject(self, reason: str, key: str, detail: str = "") -> None:
        self.rejects.add(reason)
        if self.rejects.should_log(time.monotonic()):
            _log.warning("%s: dropped message on %s (%s %s); %d rejected so far", self.name,
                         key, reason, detail, self.rejects.total)

    def _on_state(self, key: str, payload: bytes, t_recv: float) -> None:
        try:
            msg = decode(payload, State)
        except MessageError as exc:
            self._reject(exc.reason, key, str(exc))
            return
        rid = self.keys.robot_id_from_key(key)
        if rid is None or rid != msg.id:
            self._reject("id_mismatch", key, f"claims id {msg.id}")
            return
        if msg.id not in self.sc.ids:
            self._reject("unknown_id", key, f"id {msg.id}")
            return
        self.received += 1
        if self.link.loss and self._rng.random() < self.link.loss:
            self.dropped_link += 1
            return
        if self.link.delay > 0:
            asyncio.get_running_loop().call_later(self.link.delay, self._accept_state, msg)
        else:
            self._accept_state(msg)

    def _accept_state(self, msg: State) -> None:
        j = self.sc.ids.index(msg.id)
        old = self.heard.get(j)
        if old is not None and msg.seq <= old.state.seq and msg.t <= old.state.t:
            return  # reordered or duplicated
        self.heard[j] = _Heard(msg, time.time())
        if self.lead_follower:
            back = msg.role != "rejoining"
            if j in self.pending and back:
                self.pending.discard(j)
                self._update_tree(time.time())
            elif not back and j not in self.pending and j in self.alive:
                self.pending.add(j)
                self._update_tree(time.time())
        if j == self.current_leader and self.mode == "event" and self.role == "follower":
            self._step()  # event-driven: act on the new leader state right away

    def _on_command(self, key: str, payload: bytes, t_recv: float) -> None:
        try:
            msg = decode(payload, Command)
        except MessageError as exc:
            self._reject(exc.reason, key, str(exc))
            return
        if msg.id != self.id:
            self._reject("id_mismatch", key, f"command for id {msg.id}")
            return
        if not all(math.isfinite(v) for v in msg.vel):
            self._reject("non_finite", key)
            return
        self.received += 1
        if self.cmd is not None and msg.seq <= self.cmd.seq and msg.t <= self.cmd.t:
            return
        self.cmd = msg
        self.cmd_received = time.time()

    def _on_trajectory(self, key: str, payload: bytes, t_recv: float) -> None:
        try:
            msg = decode(payload, TrajectoryMsg)
        except MessageError as exc:
            self._reject(exc.reason, key, str(exc))
            return
        if msg.rev <= self.traj_rev:
            return
        try:
            traj = trajectory_from_spec(msg.spec, "injected trajectory")
        except SpecificationError as exc:
            self._reject("value", key, str(exc))
            self._event("refused", {"what": "trajectory", "rev": msg.rev, "reason": str(exc)})
            return
        first = self.traj_t0 is None
        self.trajectory, self.traj_t0, self.traj_rev = traj, msg.t0, msg.rev
        if first:
            self.shape.anchor(msg.t0)
        self._event("trajectory", {"rev": msg.rev, "t0": msg.t0})

    def _on_shape(self, key: str, payload: bytes, t_recv: float) -> None:
        try:
            msg = decode(payload, Shape)
        except MessageError as exc:
            self._reject(exc.reason, key, str(exc))
            return
        try:
            applied = self.shape.apply(msg)
        except SpecificationError as exc:
            self._reject("value", key, str(exc))
            self._event("refused", {"what": "shape", "rev": msg.rev, "reason": str(exc)})
            return
        if applied:
            self._event("shape", {"rev": msg.rev, "values": dict(msg.values), "ramp": msg.ramp})

    def _on_ping(self, key: str, payload: bytes, t_recv: float) -> None:
        """Answer a supervisor's clock probe (NTP-style: t1 sent, t2 received, t3 answered)."""
        try:
            msg = decode(payload, Event)
        except MessageError as exc:
            self._reject(exc.reason, key, str(exc))
            return
        t1 = msg.detail.get("t1")
        if msg.what != "ping" or isinstance(t1, bool) or not isinstance(t1, int | float):
            self._reject("value", key, "not a ping")
            return
        self._event("pong", {"t1": float(t1), "t2": t_recv, "t3": time.time()})

    def _on_alive(self, key: str, alive: bool, t: float) -> None:
        rid = self.keys.robot_id_from_key(key)
        if rid is None or rid not in self.sc.ids or rid == self.id:
            return
        j = self.sc.ids.index(rid)
        if alive:
            if j in self.lost_ever and j not in self.alive:
                self.pending.add(j)  # back, but not in its place yet
            self.alive.add(j)
        else:
            self.alive.discard(j)
            self.pending.discard(j)
            self.lost_ever.add(j)
            self.heard.pop(j, None)
        self._update_tree(t)

    # ----------------------------------------------------------------------------- repair
    def _tree(self, now: float) -> RepairedTree:
        assert isinstance(self.definition, LeadFollower)
        values = self.shape.values(now)
        key = (frozenset((self.alive - self.pending) | {self.index}),
               tuple(sorted(values.items())))
        flat = tuple(v for _, v in key[1])
        if self._tree_cache is None or self._tree_cache[0] != (key[0], flat):
            self._tree_cache = ((key[0], flat),
                                effective_tree(self.definition, values, key[0]))
        return self._tree_cache[1]

    def _update_tree(self, t: float) -> None:
        if not isinstance(self.definition, LeadFollower) or self.role == "member":
            return
        tree = self._tree(time.time())
        lead = tree.leader_of(self.index)
        if lead == self.current_leader and (lead is None or lead in self._subscribed):
            return
        old = self.current_leader
        self.current_leader = lead
        if lead is not None:
            self._listen(lead)
        original = self.definition.leader_of(self.index)
        self.role = "leader" if lead is None else "follower"
        first = not self._tree_initialized
        self._tree_initialized = True
        if not first or lead != original:
            detect_ms = max(0.0, (time.time() - t) * 1000.0)
            self._event("repair", {
                "old_leader": None if old is None else self.sc.ids[old],
                "new_leader": None if lead is None else self.sc.ids[lead],
                "role": self.role, "detect_ms": detect_ms,
                "alive": sorted(self.sc.ids[j] for j in self.alive | {self.index})})

    # ---------------------------------------------------------------------------- control
    def _ref(self, now: float) -> tuple[FloatArray, FloatArray]:
        if self.traj_t0 is None:
            return self.trajectory.sample(-1.0)  # holds the start pose, at rest
        return self.trajectory.sample(now - self.traj_t0)

    def _command(self, now: float, pose: FloatArray, vel: FloatArray,
                 dt: float) -> tuple[FloatArray, Provenance | None]:
        if self.role == "member":
            if self.cmd is not None and now - self.cmd_received <= self.sc.command_timeout:
                self.watchdog_tripped = False
                return np.asarray(self.cmd.vel, dtype=np.float64), None
            if not self.watchdog_tripped and self.traj_t0 is not None:
                self.watchdog_tripped = True
                self._event("watchdog", {"last_command_age_s":
                                         None if self.cmd is None else now - self.cmd_received})
            return np.zeros(3), None
        ref, rate = self._ref(now)
        if self.role == "leader":
            if self.traj_t0 is None:
                return np.zeros(3), None
            ref = self._slot_reference(now, ref)
            return self.leader_block.command(pose, ref, rate, dt), None
        if self.role == "follower":
            return self._follow(now, pose, ref, rate, dt)
        return self._potential(now, pose, ref, rate, dt)

    def _follow(self, now: float, pose: FloatArray, ref: FloatArray, rate: FloatArray,
                dt: float) -> tuple[FloatArray, Provenance | None]:
        assert isinstance(self.definition, LeadFollower)
        lead = self.current_leader
        heard = None if lead is None else self.heard.get(lead)
        if lead is None or heard is None or now - heard.received > self.stale_after:
            return np.zeros(3), None
        if self.follower_block is None:
            self.follower_block = FollowerBlocks(self.definition, [self.index], self.gains,
                                                 self.sc.limits, controls_heading=self.turns)
        tree = self._tree(now)
        c_des, cd_des = self.follower_block.targets(tree.shape, self.shape.rates(now), ref, rate)
        L = heard.state
        u = self.follower_block.command(pose[None], np.asarray(L.pose)[None],
                                        np.asarray(L.vel)[None], c_des, cd_des, dt)[0]
        origin = L.src.origin if L.src is not None else L.t
        return u, Provenance(L.id, L.seq, origin)

    def _potential(self, now: float, pose: FloatArray, ref: FloatArray, rate: FloatArray,
                   dt: float) -> tuple[FloatArray, Provenance | None]:
        pf = self.definition
        assert isinstance(pf, PotentialField) and self.potential_block is not None
        values = self.shape.values(now)
        ed, _ = pf.split_shape(values)
        poses = np.tile(pose, (pf.n, 1))
        best: State | None = None
        for j in self.dependencies:
            heard = self.heard.get(j)
            if heard is not None and now - heard.received <= self.stale_after:
                poses[j] = heard.state.pose
                s = heard.state
                o = s.src.origin if s.src is not None else s.t
                if best is None or o < (best.src.origin if best.src else best.t):
                    best = s
                continue
            # a silent neighbour exerts no force: place it where its edge is satisfied
            for e, (a, b) in enumerate(pf.edges):
                if a == self.index and b == j and pf.metric == "vector":
                    poses[j, :2] = pose[:2] + ed[e]
                elif b == self.index and a == j and pf.metric == "vector":
                    poses[j, :2] = pose[:2] - ed[e]
        u = self.potential_block.command(poses, np.zeros_like(poses), ref, rate, values,
                                         self.shape.rates(now), dt)[self.index]
        if best is None:
            return u, None
        origin = best.src.origin if best.src is not None else best.t
        return u, Provenance(best.id, best.seq, origin)

    def _slot_reference(self, now: float, ref: FloatArray) -> FloatArray:
        """The trajectory reference moved to this robot's slot: a promoted leader keeps its
        place in the formation instead of jumping onto the lost root's path."""
        d = self.definition
        if not isinstance(d, LeadFollower) or self.index == d.root:
            return ref
        P = formation_poses(d, np.array([0.0, 0.0, ref[2]]), self.shape.values(now))
        out = ref.copy()
        out[:2] += P[self.index, :2] - P[d.root, :2]
        return out

    def _slot(self, now: float) -> FloatArray | None:
        """Where this robot belongs now (x, y), relative to the robot it follows."""
        if self.role == "leader":
            if self.traj_t0 is None:
                return None
            return self._slot_reference(now, self._ref(now)[0])[:2]
        lead = self.current_leader
        heard = None if lead is None else self.heard.get(lead)
        if lead is None or heard is None:
            return None
        return self._tree(now).slot(self.index, heard.state.pose)

    def _rejoin_progress(self, now: float) -> None:
        """Place a restarted robot in its slot, then hold it there before rejoining."""
        slot = self._slot(now)
        if slot is None:
            return
        if not self.placed:
            pose = self.robot.pose[0]
            pose[:2] = slot
            self.robot.reset(pose[None])
            self.placed = True
            self._event("placed", {"x": float(slot[0]), "y": float(slot[1])})
        err = float(np.hypot(*(self.robot.pose[0, :2] - slot)))
        if err > REJOIN_TOLERANCE:
            self.rejoin_ok_since = None
        elif self.rejoin_ok_since is None:
            self.rejoin_ok_since = now
        elif now - self.rejoin_ok_since >= REJOIN_HOLD:
            self.rejoining = False
            self._event("rejoined", {"error_m": err})

    def _advance_plant(self, dt: float) -> None:
        """Integrate the robot over dt under the last command (a hung process's base keeps
        the command for BASE_WATCHDOG s, then brakes under its acceleration limits)."""
        if dt <= 0:
            return
        moving = min(dt, BASE_WATCHDOG) if dt > HANG_GAP else dt
        k = max(1, math.ceil(moving / PLANT_STEP))
        for _ in range(k):
            self.robot.step(self.u[None], moving / k)
        if dt > HANG_GAP:
            rest = min(dt - moving, 3.0)
            k = max(1, math.ceil(rest / PLANT_STEP))
            for _ in range(k):
                self.robot.step(np.zeros((1, 3)), rest / k)
            self.u = np.zeros(3)

    def _step(self) -> None:
        now = time.time()
        dt = min(max(now - self.last_step, 0.0), 30.0)
        self.last_step = now
        self._advance_plant(dt)
        if dt > HANG_GAP:
            self._event("resumed", {"gap_s": dt})
            if self.lead_follower:
                self.rejoining, self.rejoin_ok_since = True, None
        if self.rejoining:
            self._rejoin_progress(now)
        pose, vel = self.robot.pose[0], self.robot.velocity[0]
        u, src = self._command(now, pose, vel, max(dt, 1e-3))
        if not np.all(np.isfinite(u)):
            _log.error("%s: non-finite command %s; holding still", self.name, u)
            u = np.zeros(3)
        self.u = u
        self.seq += 1
        # t is when pose and velocity are valid (a stall after this must not skew it)
        state = State(id=self.id, seq=self.seq, t=now,
                      pose=(float(pose[0]), float(pose[1]), float(pose[2])),
                      vel=(float(vel[0]), float(vel[1]), float(vel[2])), src=src,
                      role="rejoining" if self.rejoining else self.role)
        if self.node is not None:
            self.node.publish(self.keys.state(self.id), encode(state))
            self.sent += 1

    async def _control_loop(self) -> None:
        period = 1.0 / self.rate
        loop = asyncio.get_running_loop()
        next_tick = loop.time()
        while not self.stopping:
            if self.mode == "event" and self.role == "follower":
                # leader states step the robot (see _accept_state); step here only when none
                # came for two periods, so a silent leader still gets the stale-state stop
                wait = 2 * period - (time.time() - self.last_step)
                if wait > 0:
                    if await self.sleep(wait):
                        break
                    continue
                self._step()
                continue
            self._step()
            next_tick += period
            delay = next_tick - loop.time()
            if delay < -period:  # fell behind (machine busy or process stopped): resync
                next_tick = loop.time()
                delay = 0.0
            if await self.sleep(delay):
                break

    # ------------------------------------------------------------------------------ stats
    def _event(self, what: str, detail: dict[str, object]) -> None:
        if self.node is None:
            return
        ev = Event(t=time.time(), what=what, robot=self.id, detail=dict(detail))
        try:
            self.node.publish(self.keys.events, encode(ev))
        except MessageError:
            _log.exception("%s: could not encode event %s", self.name, what)

    def _publish_stats(self, final: bool = False) -> None:
        leader = self.current_leader
        self._event("stats", {
            "sent": self.sent, "received": self.received, "rejected": self.rejects.total,
            "rejected_by_reason": dict(self.rejects.by_reason), "dropped_link": self.dropped_link,
            # state samples replaced by a newer one before they were looked at
            "superseded": self.node.stats.coalesced if self.node else 0,
            "role": self.role, "leader": None if leader is None else self.sc.ids[leader],
            "traj_rev": self.traj_rev, "traj_t0": self.traj_t0,
            "traj_spec": self.trajectory.to_spec() if self.traj_rev else None,
            "shape_rev": self.shape.rev, "final": final,
            "mode": self.mode, "rate": self.rate,
            "depends_on": sorted(self.sc.ids[j] for j in self.dependencies),
            "subscriptions": list(self.node.subscriptions) if self.node else [],
        })

    async def _stats_loop(self) -> None:
        while not await self.sleep(2.0):
            self._publish_stats()
