"""A stand-in ROS 2 robot: ``clusterspace ros2-sim-robot``, a whole "ROS robot" with no ROS.

It speaks exactly the wire format a ROS 2 robot running rmw_zenoh does
(:mod:`transport.ros2`): it subscribes to ``<namespace>/cmd_vel`` (``geometry_msgs/Twist``,
body frame), integrates the Twist it holds as a differential-drive robot (``linear.x``,
``angular.z``) or a holonomic one (also ``linear.y``) under velocity and acceleration limits
(the plants of :mod:`cluster.single`), and publishes ``<namespace>/odom``
(``nav_msgs/Odometry``: ``base_link`` in ``odom``, which starts at the robot's start pose,
twist in ``base_link``) at 50 Hz, with optional Gaussian noise on the pose. Like a real base it
has its own ``cmd_vel`` watchdog: no Twist for :data:`WATCHDOG` s and it brakes to rest.

It is a :class:`agents.core.service.Service`: SIGTERM/SIGINT stop it cleanly and its Zenoh session
is closed on every exit path.
"""

from __future__ import annotations

import argparse
import logging
import math
import random
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from agents.core.service import Service, run_service
from cluster.control import VelocityLimits
from cluster.options import RobotModel
from cluster.single import DiffDrivePlant, HolonomicPlant, Vec3
from transport.bridge import Node
from transport.config import SessionSettings
from transport.exceptions import MessageError
from transport.flags import add_session_args, settings_from_args
from transport.ros2 import (
    ODOM,
    TWIST,
    KeyFormat,
    Odometry,
    decode_sample,
    decode_twist,
    encode_odometry,
)
from transport.roslink import RosLink
from transport.security import base_identity

if TYPE_CHECKING:
    from agents.scenario.spec import Scenario

__all__ = ["ODOM_RATE", "WATCHDOG", "StandIn", "StandInRobot", "add_parser", "run",
           "standin_command", "standin_of"]

_log = logging.getLogger(__name__)

#: Odometry rate (Hz).
ODOM_RATE = 50.0
#: No Twist for this long (s): the robot brakes to rest.
WATCHDOG = 0.5
#: Integration step (s).
_STEP = 0.005
#: Look-ahead distance of the internal diff-drive plant (any value > 0: its axle moves the same).
_L = 0.2


@dataclass(frozen=True)
class StandIn:
    """What a stand-in robot is.

    Attributes
    ----------
    namespace : str
        Its ROS namespace (``"robot1"``).
    model : {"diffdrive", "holonomic"}
    domain_id : int
    key_format : {"rmw_zenoh", "bridge"}
    bridge_prefix : str
    cmd_vel, odom : str
        Topic names relative to the namespace (or absolute).
    limits : VelocityLimits
        Its own speed, acceleration and response limits.
    rate : float
        Odometry rate (Hz).
    watchdog : float
        ``cmd_vel`` watchdog (s).
    noise : float
        Standard deviation of the odometry position noise (m); heading noise is a tenth of it
        (rad).
    seed : int
        Seed of the noise.
    """

    namespace: str
    model: RobotModel = "diffdrive"
    domain_id: int = 0
    key_format: KeyFormat = "rmw_zenoh"
    bridge_prefix: str = ""
    cmd_vel: str = "cmd_vel"
    odom: str = "odom"
    limits: VelocityLimits = field(default_factory=VelocityLimits)
    rate: float = ODOM_RATE
    watchdog: float = WATCHDOG
    noise: float = 0.0
    seed: int = 0


class StandInRobot(Service):
    """The stand-in robot process.

    Parameters
    ----------
    spec : StandIn
    settings : SessionSettings
        Its Zenoh session (the same mesh or router as the fleet, or the robot's router).
    """

    def __init__(self, spec: StandIn, settings: SessionSettings) -> None:
        super().__init__()
        if not (math.isfinite(spec.rate) and spec.rate > 0):
            raise ValueError(f"odometry rate must be > 0 Hz, got {spec.rate!r}")
        if not (math.isfinite(spec.watchdog) and spec.watchdog > 0):
            raise ValueError(f"watchdog must be > 0 s, got {spec.watchdog!r}")
        if not (math.isfinite(spec.noise) and spec.noise >= 0):
            raise ValueError(f"noise must be >= 0 m, got {spec.noise!r}")
        self.spec = spec
        self.settings = settings
        self.name = f"ros2sim-{spec.namespace.strip('/') or 'robot'}"
        self.plant: HolonomicPlant | DiffDrivePlant = (
            HolonomicPlant((0.0, 0.0, 0.0), spec.limits) if spec.model == "holonomic"
            else DiffDrivePlant((_L, 0.0, 0.0), spec.limits, _L))
        self.twist = (0.0, 0.0, 0.0)  # held body-frame (vx, vy, wz)
        self.last_twist: float | None = None
        self.tripped = False
        self.received = self.rejected = self.trips = self.published = 0
        self.rng = random.Random(spec.seed)
        self.link: RosLink | None = None
        self.odom_key = ""

    def _on_twist(self, key: str, payload: bytes, attachment: bytes | None,
                  t_recv: float) -> None:
        try:
            t = decode_sample(self.spec.key_format, payload, attachment, decode_twist)
        except MessageError as exc:
            self.rejected += 1
            if self.rejected in (1, 10, 100, 1000):
                _log.warning("%s: dropped a Twist: %s (%d so far)", self.name, exc,
                             self.rejected)
            return
        self.received += 1
        self.twist = (t.vx, t.vy if self.spec.model == "holonomic" else 0.0, t.wz)
        self.last_twist = time.monotonic()
        if self.tripped:
            self.tripped = False
            _log.info("%s: cmd_vel again: watchdog released", self.name)

    def _command(self) -> Vec3:
        """The held Twist as the plant's world-frame command, at the current heading."""
        vx, vy, wz = self.twist
        th = self.plant.pose[2]
        c, s = math.cos(th), math.sin(th)
        if isinstance(self.plant, HolonomicPlant):
            return (c * vx - s * vy, s * vx + c * vy, wz)
        return (vx * c - _L * wz * s, vx * s + _L * wz * c, wz)  # look-ahead point's velocity

    def integrate(self, dt: float, now: float) -> None:
        """Advance ``dt`` s under the held Twist (zero once the watchdog has tripped)."""
        if self.last_twist is None or now - self.last_twist > self.spec.watchdog:
            if not self.tripped and self.last_twist is not None:
                self.trips += 1
                _log.warning("%s: watchdog: no cmd_vel for %.2f s: braking", self.name,
                             now - self.last_twist)
            self.tripped = self.last_twist is not None
            self.twist = (0.0, 0.0, 0.0)
        k = max(1, math.ceil(dt / _STEP))
        for _ in range(k):
            self.plant.step(self._command(), dt / k)

    def odometry(self, stamp: float) -> Odometry:
        """The current odometry (``base_link`` in ``odom``, twist in ``base_link``)."""
        p = self.plant
        if isinstance(p, HolonomicPlant):
            x, y, th = p.pose
            c, s = math.cos(th), math.sin(th)
            vx, vy, w = p.velocity
            bvx, bvy = c * vx + s * vy, -s * vx + c * vy
        else:
            x, y, th, bvx, bvy, w = p.ax, p.ay, p.th, p.v, 0.0, p.w
        n = self.spec.noise
        if n > 0:
            x, y, th = (x + self.rng.gauss(0.0, n), y + self.rng.gauss(0.0, n),
                        th + self.rng.gauss(0.0, n / 10))
        return Odometry(stamp=stamp, frame_id="odom", child_frame_id="base_link", x=x, y=y,
                        yaw=math.atan2(math.sin(th), math.cos(th)), vx=bvx, vy=bvy, wz=w)

    async def main(self) -> None:
        sp = self.spec
        async with Node(self.settings, name=self.name, close_timeout=1.5) as node:
            with node.lock:
                self.link = link = RosLink(node, key_format=sp.key_format,
                                           domain_id=sp.domain_id, node_name="ros2_sim_robot",
                                           namespace=sp.namespace,
                                           bridge_prefix=sp.bridge_prefix)
                self.odom_key = link.advertise(sp.odom, ODOM)
                cmd_key = link.subscribe(sp.cmd_vel, TWIST, self._on_twist)
            _log.info("%s: odometry on %s at %g Hz, cmd_vel on %s, watchdog %g s", self.name,
                      self.odom_key, sp.rate, cmd_key, sp.watchdog)
            period = 1.0 / sp.rate
            last = time.monotonic()
            next_tick = last
            while True:
                now = time.monotonic()
                with node.lock:
                    self.integrate(now - last, now)
                    link.publish(self.odom_key, encode_odometry(self.odometry(time.time())))
                    self.published += 1
                last = now
                next_tick += period
                if next_tick < now - period:  # after a stall: a fresh schedule
                    next_tick = now
                if await self.sleep(next_tick - time.monotonic()):
                    break
        _log.info("%s: stopped (%s): %d Twists (%d dropped), %d odometry messages, "
                  "%d watchdog trips", self.name, self.stop_reason, self.received,
                  self.rejected, self.published, self.trips)


def standin_of(sc: Scenario, robot_id: int) -> StandIn:
    """The stand-in for robot ``robot_id`` of a scenario: its ``[bases]`` entry (namespace,
    domain, key format, topics, noise, speed limits) and the scenario's ``[limits]``."""
    i = sc.index_of(robot_id)
    b = sc.base_of(i)
    lim = replace(sc.limits, v_max=b.v_max, w_max=b.w_max)
    return StandIn(namespace=b.namespace, model=sc.model, domain_id=b.domain_id,
                   key_format=b.key_format, bridge_prefix=b.bridge_prefix, cmd_vel=b.cmd_vel,
                   odom=b.odom, limits=lim, noise=b.standin_noise, seed=robot_id)


def standin_command(ref: str, robot_id: int) -> list[str]:
    """``ros2-sim-robot`` arguments for robot ``robot_id`` of scenario ``ref`` (the session
    flags go after them)."""
    return ["ros2-sim-robot", "--scenario", ref, "--id", str(robot_id)]


def add_parser(sub: Any) -> None:
    """The ``clusterspace ros2-sim-robot`` subcommand."""
    p = sub.add_parser("ros2-sim-robot", help="a stand-in ROS 2 robot (rmw_zenoh wire format: "
                       "cmd_vel in, odom out at 50 Hz)")
    p.set_defaults(run=run)
    p.add_argument("--scenario", help="take the robot from this scenario's [bases] "
                   "(with --id); the flags below override it")
    p.add_argument("--id", type=int, help="robot id in --scenario")
    p.add_argument("--namespace", help="ROS namespace, e.g. robot1")
    p.add_argument("--model", choices=["diffdrive", "holonomic"])
    p.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default 0)")
    p.add_argument("--key-format", choices=["rmw_zenoh", "bridge"])
    p.add_argument("--bridge-prefix", help="zenoh-bridge-ros2dds namespace")
    p.add_argument("--cmd-vel", help="Twist topic (default cmd_vel)")
    p.add_argument("--odom", help="Odometry topic (default odom)")
    p.add_argument("--odom-rate", type=float, help=f"Hz (default {ODOM_RATE:g})")
    p.add_argument("--watchdog", type=float, help=f"cmd_vel watchdog, s (default {WATCHDOG:g})")
    p.add_argument("--noise", type=float, help="odometry position noise, m (default 0)")
    p.add_argument("--seed", type=int, help="noise seed")
    p.add_argument("--v-max", type=float, help="m/s")
    p.add_argument("--w-max", type=float, help="rad/s")
    add_session_args(p)


def run(ns: argparse.Namespace) -> int:
    """Run ``clusterspace ros2-sim-robot`` (exit status 2 on bad flags)."""
    settings = settings_from_args(ns)
    if settings.secure is not None and settings.identity is None and ns.id is not None:
        # a secure stand-in shows its base's certificate: it may take its cmd_vel, publish
        # its odometry and declare its graph tokens, nothing else (transport/access.py)
        settings = replace(settings, identity=base_identity(ns.id))
    from agents.scenario.catalog import resolve_scenario
    from agents.scenario.errors import ScenarioError

    if ns.scenario is not None:
        if ns.id is None:
            raise ScenarioError("ros2-sim-robot: --scenario needs --id")
        spec = standin_of(resolve_scenario(ns.scenario), ns.id)
    elif ns.namespace is None:
        raise ScenarioError("ros2-sim-robot: give --namespace (or --scenario and --id)")
    else:
        spec = StandIn(namespace=ns.namespace)
    over = {"namespace": ns.namespace, "model": ns.model, "domain_id": ns.domain_id,
            "key_format": ns.key_format, "bridge_prefix": ns.bridge_prefix,
            "cmd_vel": ns.cmd_vel, "odom": ns.odom, "rate": ns.odom_rate,
            "watchdog": ns.watchdog, "noise": ns.noise, "seed": ns.seed}
    spec = replace(spec, **{k: v for k, v in over.items() if v is not None})
    if ns.v_max is not None or ns.w_max is not None:
        spec = replace(spec, limits=replace(spec.limits, v_max=ns.v_max or spec.limits.v_max,
                                            w_max=ns.w_max or spec.limits.w_max))
    if spec.domain_id < 0 or spec.domain_id > 232:
        raise ScenarioError(f"ros2-sim-robot: --domain-id: expected 0..232, got "
                            f"{spec.domain_id}")
    try:
        robot = StandInRobot(spec, settings)
    except ValueError as exc:
        raise ScenarioError(f"ros2-sim-robot: {exc}") from None
    return run_service(robot, fast_exit=True)
