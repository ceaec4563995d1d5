"""The ``ros2`` robot base: a ROS 2 robot driven over Zenoh, Twist out and Odometry in.

An agent whose scenario gives it ``base = "ros2"`` (:mod:`agents.scenario.bases`) drives its robot
through :class:`Ros2Base` (a :class:`agents.bases.base.RobotBase`); the wire format, rmw_zenoh's or
zenoh-bridge-ros2dds's, is :mod:`transport.ros2`.

Frames (REP-103 and REP-105): the robot's odometry is its ``base_link`` pose in its ``odom``
frame, which starts where the robot started; the scenario's initial pose of the robot says
where that is in the world (for a differential-drive robot the initial pose is its look-ahead
point's, so ``odom`` starts ``lookahead`` m behind it). The Twist is in ``base_link``:
``linear.x`` forward, ``linear.y`` left (holonomic robots only), ``angular.z``
counter-clockwise. A world-frame command is turned into it with the robot's current heading;
a differential-drive robot's look-ahead-point command ``(vx, vy)`` becomes
``v = c vx + s vy``, ``w = (-s vx + c vy) / L``, as the simulated plant does
(:class:`cluster.single.DiffDrivePlant`), and the Twist is scaled as a whole to the base's
``v_max`` and ``w_max``.

Safety:

- until the first odometry arrives the robot is held at rest (zero Twist) and read at its
  scenario pose;
- odometry older than ``odom_timeout`` brakes the robot (zero Twist, an ``odom_stale`` event)
  and its reading turns stale, which takes it out of the formation until it is back in place
  (the agent treats it as a rejoining robot, so its followers repair around it);
- a Twist goes out on every control step and, whatever the control mode, at least
  ``command_rate`` times a second, so the base's own ``cmd_vel`` watchdog never fires while the
  agent runs; :meth:`Ros2Base.stop` (agent stopping, told to stop) sends a zero Twist at once,
  and a follower without a fresh leader commands zero;
- odometry that comes late (a gap over :data:`LATE_GAP`) or is malformed is counted; the
  counters are in the agent's ``stats`` events (``base``).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Coroutine
from typing import TYPE_CHECKING, Any

from agents.bases.base import HANG_GAP, EventSink, Reading, Sleeper
from agents.scenario.bases import BaseSpec
from cluster.angles import wrap1
from cluster.options import RobotModel
from cluster.single import Vec3
from transport.exceptions import MessageError
from transport.ros2 import ODOM, TWIST, Twist, decode_odometry, decode_sample, encode_twist
from transport.roslink import RosLink

if TYPE_CHECKING:
    from transport.bridge import Node

__all__ = ["LATE_GAP", "MISSING_AFTER", "Ros2Base", "body_twist", "odom_to_world"]

_log = logging.getLogger(__name__)

#: Odometry arriving more than this (s) after the previous one counts as late.
LATE_GAP = 0.1
#: No odometry this long (s) after start: an ``odom_missing`` event.
MISSING_AFTER = 2.0
_ZERO: Vec3 = (0.0, 0.0, 0.0)


def odom_to_world(origin: Vec3, lookahead: float, x: float, y: float, yaw: float, vx: float,
                  vy: float, wz: float) -> tuple[Vec3, Vec3]:
    """World pose and velocity of the controlled point from an odometry reading.

    Parameters
    ----------
    origin : (x, y, th)
        Where the ``odom`` frame is in the world (m, rad).
    lookahead : float
        Distance (m) of the controlled point ahead of ``base_link`` (0: holonomic).
    x, y, yaw : float
        ``base_link`` in ``odom`` (m, rad).
    vx, vy, wz : float
        Twist in ``base_link`` (m/s, rad/s).

    Returns
    -------
    pose, vel : (x, y, th), (vx, vy, w)
        World frame.
    """
    c0, s0 = math.cos(origin[2]), math.sin(origin[2])
    bx, by = origin[0] + c0 * x - s0 * y, origin[1] + s0 * x + c0 * y
    th = wrap1(origin[2] + yaw)
    c, s = math.cos(th), math.sin(th)
    L = lookahead
    pose = (bx + L * c, by + L * s, th)
    vel = (c * vx - s * vy - L * wz * s, s * vx + c * vy + L * wz * c, wz)
    return pose, vel


def body_twist(u: Vec3, heading: float, holonomic: bool, lookahead: float, v_max: float,
               w_max: float) -> Twist:
    """The body-frame Twist for world-frame command ``u`` at ``heading``, scaled as a whole
    to ``v_max`` (m/s) and ``w_max`` (rad/s)."""
    c, s = math.cos(heading), math.sin(heading)
    if holonomic:
        vx, vy, wz = c * u[0] + s * u[1], -s * u[0] + c * u[1], u[2]
    else:
        vx, vy, wz = c * u[0] + s * u[1], 0.0, (-s * u[0] + c * u[1]) / lookahead
    speed = math.hypot(vx, vy)
    f = min(1.0, v_max / speed if speed > 0 else 1.0, w_max / abs(wz) if wz else 1.0)
    return Twist(vx * f, vy * f, wz * f)


class Ros2Base:
    """A ROS 2 robot as an agent's base.

    Parameters
    ----------
    spec : BaseSpec
        The robot's ``[bases]`` entry (``base = "ros2"``).
    model : {"holonomic", "diffdrive"}
        How it moves.
    initial : (x, y, th)
        The scenario's initial pose (the look-ahead point's for a diff-drive robot).
    lookahead : float
        Look-ahead distance (m) of a diff-drive robot.
    robot_id : int
        Names the ROS node (``clusterspace_agent<ID>``).
    """

    def __init__(self, spec: BaseSpec, model: RobotModel, initial: Vec3, lookahead: float,
                 robot_id: int) -> None:
        self.spec = spec
        self.holonomic = model == "holonomic"
        self.lookahead = 0.0 if self.holonomic else float(lookahead)
        x0, y0, th0 = initial
        L = self.lookahead
        #: where the robot's odom frame is in the world
        self.origin: Vec3 = (x0 - L * math.cos(th0), y0 - L * math.sin(th0), th0)
        self.initial = initial
        self.robot_id = robot_id
        self.u: Vec3 = _ZERO
        self.link: RosLink | None = None
        self.node: Node | None = None
        self.cmd_key = self.odom_key = ""
        self._event: EventSink | None = None
        self._pose: Vec3 = initial
        self._vel: Vec3 = _ZERO
        self._heard: float | None = None  # local receive time of the latest odometry
        self._attached = 0.0
        self._last_sent = 0.0
        self.stale = False
        self._missing_told = False
        self.odom_received = self.odom_late = self.odom_rejected = self.stale_episodes = 0
        self.twists_sent = self.brakes_sent = 0
        self.max_gap = 0.0

    @property
    def controls_heading(self) -> bool:
        return self.holonomic

    def attach(self, node: Node, event: EventSink) -> None:
        spec = self.spec
        self.node, self._event = node, event
        self.link = RosLink(node, key_format=spec.key_format, domain_id=spec.domain_id,
                            node_name=f"clusterspace_agent{self.robot_id}",
                            namespace=spec.namespace, bridge_prefix=spec.bridge_prefix)
        self.cmd_key = self.link.advertise(spec.cmd_vel, TWIST)
        self.odom_key = self.link.subscribe(spec.odom, ODOM, self._on_odom)
        self._attached = time.time()
        event("base", {"base": "ros2", "cmd_vel": self.cmd_key, "odom": self.odom_key,
                       "key_format": spec.key_format})
        self._send(self._attached)  # at rest until odometry says where it is

    # ------------------------------------------------------------------------- odometry
    def _on_odom(self, key: str, payload: bytes, attachment: bytes | None,
                 t_recv: float) -> None:
        try:
            o = decode_sample(self.spec.key_format, payload, attachment, decode_odometry)
        except MessageError as exc:
            self.odom_rejected += 1
            if self.odom_rejected in (1, 10, 100, 1000):
                _log.warning("robot %d: dropped odometry on %s: %s (%d so far)",
                             self.robot_id, key, exc, self.odom_rejected)
            return
        if self._heard is not None:
            gap = t_recv - self._heard
            self.max_gap = max(self.max_gap, gap)
            if gap > LATE_GAP:
                self.odom_late += 1
        self.odom_received += 1
        self._pose, self._vel = odom_to_world(self.origin, self.lookahead, o.x, o.y, o.yaw,
                                              o.vx, o.vy, o.wz)
        self._heard = t_recv
        if self.stale:
            self.stale = False
            self._tell("odom_fresh", {"stale_episodes": self.stale_episodes})

    def _tell(self, what: str, detail: dict[str, object]) -> None:
        if self._event is not None:
            self._event(what, detail)

    def age(self, now: float) -> float | None:
        """Age (s) of the latest odometry (None: none yet)."""
        return None if self._heard is None else max(0.0, now - self._heard)

    def _check(self, now: float) -> None:
        age = self.age(now)
        if age is None:
            if not self._missing_told and now - self._attached > MISSING_AFTER:
                self._missing_told = True
                self._tell("odom_missing", {"topic": self.odom_key,
                                            "waited_s": now - self._attached})
                _log.warning("robot %d: no odometry on %s yet", self.robot_id, self.odom_key)
        elif age > self.spec.odom_timeout and not self.stale:
            self.stale = True
            self.stale_episodes += 1
            self._tell("odom_stale", {"age_s": age, "limit_s": self.spec.odom_timeout,
                                      "topic": self.odom_key})
            _log.warning("robot %d: odometry %.2f s old: braking", self.robot_id, age)

    # --------------------------------------------------------------------- RobotBase
    def advance(self, dt: float) -> bool:
        # the robot moves by itself; while the agent hung, the robot's cmd_vel watchdog
        # stopped it, so it has fallen out of its place
        return dt > HANG_GAP

    def read(self, now: float) -> Reading:
        self._check(now)
        age = self.age(now)
        if age is None:  # held at its initial pose; with no odometry for MISSING_AFTER s it
            # is not fresh: the agent leaves the formation and its followers repair around it
            return Reading(self.initial, _ZERO, now, now - self._attached <= MISSING_AFTER)
        if self.stale:
            return Reading(self._pose, _ZERO, self._heard or now, False)
        x, y, th = self._pose
        vx, vy, w = self._vel
        # extrapolated to now (by at most odom_timeout): pose and velocity valid at `now`
        return Reading((x + vx * age, y + vy * age, wrap1(th + w * age)), self._vel, now, True)

    def command(self, u: Vec3) -> None:
        self.u = u if all(math.isfinite(v) for v in u) else _ZERO
        self._send(time.time())

    def _send(self, now: float) -> None:
        link = self.link
        if link is None:
            return
        self._check(now)
        if self._heard is None or self.stale:
            twist = Twist(0.0, 0.0, 0.0)
            self.brakes_sent += 1
        else:
            heading = self.read(now).pose[2]
            twist = body_twist(self.u, heading, self.holonomic, self.lookahead,
                               self.spec.v_max, self.spec.w_max)
        link.publish(self.cmd_key, encode_twist(twist))
        self.twists_sent += 1
        self._last_sent = now

    def stop(self) -> None:
        self.u = _ZERO
        if self.link is not None:
            self.link.publish(self.cmd_key, encode_twist(Twist(0.0, 0.0, 0.0)))
            self.twists_sent += 1

    def place(self, pose: Vec3) -> bool:
        return False  # a real robot drives to its place

    def tasks(self, sleep: Sleeper) -> list[tuple[str, Coroutine[Any, Any, None]]]:
        return [("cmd_vel", self._keep_up(sleep))]

    async def _keep_up(self, sleep: Sleeper) -> None:
        """Send the Twist again whenever no control step sent one for a command period."""
        period = 1.0 / self.spec.command_rate
        while not await sleep(max(0.005, self._last_sent + period - time.time())):
            now = time.time()
            if now - self._last_sent >= period and self.node is not None:
                with self.node.lock:
                    self._send(now)

    def stats(self) -> dict[str, object]:
        age = self.age(time.time())
        return {"base": "ros2", "odom_received": self.odom_received,
                "odom_late": self.odom_late, "odom_rejected": self.odom_rejected,
                "odom_stale": self.stale_episodes, "odom_age_s": age,
                "odom_max_gap_s": self.max_gap, "stale_now": self.stale,
                "twists_sent": self.twists_sent, "brakes_sent": self.brakes_sent}
