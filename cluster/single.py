"""One robot's control step on Python floats: the fast path of a robot agent.

The numpy classes of :mod:`cluster.robots` and :mod:`cluster.law` serve whole fleets (the
reference simulator, the centralized controller). A robot agent steps *one* robot 20 or more
times a second, where numpy's per-call overhead is most of the cost. This module repeats the
same arithmetic on floats for one robot:

- :class:`HolonomicPlant` and :class:`DiffDrivePlant`: one robot of
  :class:`~cluster.robots.HolonomicRobots` / :class:`~cluster.robots.DifferentialDriveRobots`;
  :func:`advance` integrates one over a control period, in sub-steps, or in one step when the
  robot's velocity already equals the command (then a step is exact for any length) or, for a
  holonomic robot whose limits do not bind, in one closed-form sum of its sub-steps;
- :class:`LeaderLaw`: :class:`~cluster.law.LeaderBlock` (track the reference pose);
- :class:`FollowerLaw`: one robot of :class:`~cluster.law.FollowerBlocks` (regulate its
  ``(d, psi, phi)`` block and map it through the local inverse block with its leader's
  velocity).

``tests/test_single.py`` holds each equal to its numpy counterpart within 1e-12 on thousands of
random configurations. Poses and velocities are ``(x, y, th)`` and ``(vx, vy, w)`` tuples in the
world frame (m, rad, m/s, rad/s); angles leave every function wrapped to (-pi, pi].
"""

from __future__ import annotations

import math
from typing import Literal

from cluster.angles import wrap1
from cluster.conditioning import follower_condition, speed_scale
from cluster.control import Gains, VelocityLimits
from cluster.exceptions import SpecificationError
from cluster.options import FEEDFORWARDS, Feedforward, check_option

__all__ = [
    "DiffDrivePlant",
    "FollowerLaw",
    "HolonomicPlant",
    "LeaderLaw",
    "Plant",
    "Vec3",
    "advance",
    "limit_factor",
    "make_plant",
]

#: A pose (x, y, th) or a velocity (vx, vy, w).
Vec3 = tuple[float, float, float]

#: A velocity that differs from the command by less than this (m/s, rad/s) counts as settled.
SETTLED = 1e-12


def _clip(x: float, bound: float) -> float:
    return -bound if x < -bound else (bound if x > bound else x)


def _lag(current: float, target: float, k: float) -> float:
    """First-order response over one step: ``k = 1 - exp(-dt / tau)`` (1 for tau = 0)."""
    return current + (target - current) * k


class HolonomicPlant:
    """One omnidirectional robot: :class:`cluster.robots.HolonomicRobots` on floats.

    Parameters
    ----------
    pose : (x, y, th)
        Initial pose (m, m, rad); the robot starts at rest.
    limits : VelocityLimits
    """

    controls_heading = True

    def __init__(self, pose: Vec3, limits: VelocityLimits) -> None:
        self.limits = limits
        self.reset(pose)

    def reset(self, pose: Vec3) -> None:
        """Place the robot at ``pose``, at rest."""
        x, y, th = (float(v) for v in pose)
        if not all(math.isfinite(v) for v in (x, y, th)):
            raise SpecificationError(f"robot pose must be finite, got {pose!r}")
        self.x, self.y, self.th = x, y, wrap1(th)
        self.vx = self.vy = self.w = 0.0

    @property
    def pose(self) -> Vec3:
        """Pose (x, y, th) of the robot."""
        return (self.x, self.y, self.th)

    @property
    def velocity(self) -> Vec3:
        """World-frame velocity (vx, vy, w)."""
        return (self.vx, self.vy, self.w)

    def settled(self, u: Vec3) -> bool:
        """Whether the velocity equals command ``u`` (a step of any length is then exact)."""
        return (abs(u[0] - self.vx) <= SETTLED and abs(u[1] - self.vy) <= SETTLED
                and abs(u[2] - self.w) <= SETTLED)

    def steps(self, u: Vec3, h: float, n: int) -> bool:
        """Take ``n`` steps of ``h`` s under command ``u`` at once, in closed form, when no
        limit binds in any of them; return False (and change nothing) when one might.

        With no limit binding, step ``j`` gives ``v_j = u + (v_0 - u) r^j`` with
        ``r = exp(-h / tau)`` (exactly :meth:`step`'s first-order lag), and the position sums
        ``h v_j``: a geometric series. The first step's velocity change is the largest
        (``|v_0 - u| (1 - r)``), and every ``v_j`` lies between ``v_0`` and ``u``, so checking
        the acceleration caps on the first step and the speed caps at both ends is enough.
        The result equals ``n`` calls of :meth:`step` to rounding (tests/test_single.py).
        """
        lim = self.limits
        if n < 1 or h <= 0:
            return False
        if lim.tau > 0:  # r = exp(-h / tau); geo = sum_{j=1..n} r^j = r (1 - r^n) / (1 - r)
            first = -math.expm1(-h / lim.tau)  # 1 - r, without cancellation for h << tau
            rn = math.exp(-n * h / lim.tau)
            geo = (1.0 - first) * math.expm1(-n * h / lim.tau) / -first
        else:
            first, rn, geo = 1.0, 0.0, 0.0
        ex, ey, ew = self.vx - u[0], self.vy - u[1], self.w - u[2]
        if (math.hypot(ex, ey) * first > lim.a_max * h
                or abs(ew) * first > lim.alpha_max * h
                or math.hypot(u[0], u[1]) > lim.v_max or math.hypot(self.vx, self.vy) > lim.v_max
                or abs(u[2]) > lim.w_max or abs(self.w) > lim.w_max):
            return False
        t = h * n
        self.x += u[0] * t + ex * h * geo
        self.y += u[1] * t + ey * h * geo
        self.th = wrap1(self.th + u[2] * t + ew * h * geo)
        self.vx, self.vy, self.w = u[0] + ex * rn, u[1] + ey * rn, u[2] + ew * rn
        return True

    def step(self, u: Vec3, dt: float) -> None:
        """Advance ``dt`` seconds under world-frame command ``u``."""
        lim = self.limits
        k = 1.0 - math.exp(-dt / lim.tau) if lim.tau > 0 else 1.0
        tx, ty, tw = _lag(self.vx, u[0], k), _lag(self.vy, u[1], k), _lag(self.w, u[2], k)
        dvx, dvy = tx - self.vx, ty - self.vy
        norm = math.hypot(dvx, dvy)
        cap = lim.a_max * dt
        if norm > cap:
            f = cap / max(norm, 1e-300)
            dvx, dvy = dvx * f, dvy * f
        dw = _clip(tw - self.w, lim.alpha_max * dt)
        vx, vy = self.vx + dvx, self.vy + dvy
        speed = math.hypot(vx, vy)
        if speed > lim.v_max:
            f = lim.v_max / max(speed, 1e-300)
            vx, vy = vx * f, vy * f
        self.vx, self.vy, self.w = vx, vy, _clip(self.w + dw, lim.w_max)
        self.x += self.vx * dt
        self.y += self.vy * dt
        self.th = wrap1(self.th + self.w * dt)


class DiffDrivePlant:
    """One unicycle tracking a point ``lookahead`` m ahead of its axle, on floats.

    Same model as :class:`cluster.robots.DifferentialDriveRobots`: ``pose`` and ``velocity``
    are those of the look-ahead point; the heading command is ignored.

    Parameters
    ----------
    pose : (x, y, th)
        Initial pose of the look-ahead point; the axle sits ``lookahead`` m behind it.
    limits : VelocityLimits
    lookahead : float
        Distance L (m) of the controlled point ahead of the axle, > 0.
    """

    controls_heading = False

    def __init__(self, pose: Vec3, limits: VelocityLimits, lookahead: float) -> None:
        if not (math.isfinite(lookahead) and lookahead > 0):
            raise SpecificationError(f"lookahead must be > 0 m, got {lookahead}")
        self.limits = limits
        self.lookahead = float(lookahead)
        self.reset(pose)

    def reset(self, pose: Vec3) -> None:
        """Place the look-ahead point at ``pose``, at rest."""
        x, y, th = (float(v) for v in pose)
        if not all(math.isfinite(v) for v in (x, y, th)):
            raise SpecificationError(f"robot pose must be finite, got {pose!r}")
        th = wrap1(th)
        L = self.lookahead
        self.ax, self.ay, self.th = x - L * math.cos(th), y - L * math.sin(th), th
        self.v = self.w = 0.0

    @property
    def pose(self) -> Vec3:
        """Pose (x, y, th) of the look-ahead point."""
        L = self.lookahead
        return (self.ax + L * math.cos(self.th), self.ay + L * math.sin(self.th), self.th)

    @property
    def velocity(self) -> Vec3:
        """World-frame velocity (vx, vy, w) of the look-ahead point."""
        c, s, L = math.cos(self.th), math.sin(self.th), self.lookahead
        return (self.v * c - L * self.w * s, self.v * s + L * self.w * c, self.w)

    def _targets(self, u: Vec3) -> tuple[float, float]:
        c, s = math.cos(self.th), math.sin(self.th)
        return c * u[0] + s * u[1], (-s * u[0] + c * u[1]) / self.lookahead

    def settled(self, u: Vec3) -> bool:
        """Whether (v, w) equals what command ``u`` asks for *and* the robot does not turn:
        then the command stays constant over the step and one step of any length is exact."""
        tv, tw = self._targets(u)
        return abs(self.w) <= SETTLED and abs(tw) <= SETTLED and abs(tv - self.v) <= SETTLED

    def step(self, u: Vec3, dt: float) -> None:
        """Advance ``dt`` seconds under world-frame command ``u`` (heading part ignored)."""
        lim = self.limits
        tv, tw = self._targets(u)
        k = 1.0 - math.exp(-dt / lim.tau) if lim.tau > 0 else 1.0
        tv, tw = _lag(self.v, tv, k), _lag(self.w, tw, k)
        v = _clip(self.v + _clip(tv - self.v, lim.a_max * dt), lim.v_max)
        w = _clip(self.w + _clip(tw - self.w, lim.alpha_max * dt), lim.w_max)
        self.v, self.w = v, w
        c, s = math.cos(self.th), math.sin(self.th)
        dth = w * dt
        if abs(dth) < 1e-9:
            k1, k2 = dt, 0.0
        else:
            k1, k2 = math.sin(dth) / w, (1.0 - math.cos(dth)) / w
        self.ax += v * (k1 * c - k2 * s)
        self.ay += v * (k1 * s + k2 * c)
        self.th = wrap1(self.th + dth)


#: Either plant.
Plant = HolonomicPlant | DiffDrivePlant


def make_plant(model: Literal["holonomic", "diffdrive"], pose: Vec3, limits: VelocityLimits,
               lookahead: float = 0.2) -> Plant:
    """The single-robot plant of a named model."""
    if model == "holonomic":
        return HolonomicPlant(pose, limits)
    if model == "diffdrive":
        return DiffDrivePlant(pose, limits, lookahead)
    raise SpecificationError(f"robot model must be 'holonomic' or 'diffdrive', got {model!r}")


def advance(plant: Plant, u: Vec3, dt: float, max_step: float) -> int:
    """Integrate ``plant`` over ``dt`` s under a constant command ``u``.

    The period is split into equal sub-steps of at most ``max_step`` s, as the agents always
    did, except when the plant is already settled on ``u`` (:meth:`HolonomicPlant.settled`):
    then one step is exact and is taken alone. A holonomic plant whose limits do not bind
    takes all the sub-steps at once in closed form (:meth:`HolonomicPlant.steps`), with the
    same result.

    Returns
    -------
    int
        The number of steps computed: 1 for a settled plant or a closed-form advance, else the
        number of sub-steps (0 when ``dt <= 0``).
    """
    if dt <= 0:
        return 0
    if plant.settled(u):
        plant.step(u, dt)
        return 1
    k = max(1, math.ceil(dt / max_step))
    h = dt / k
    if k > 1 and isinstance(plant, HolonomicPlant) and plant.steps(u, h, k):
        return 1
    for _ in range(k):
        plant.step(u, h)
    return k


def limit_factor(u: Vec3, limits: VelocityLimits, turn: bool) -> float:
    """The factor in (0, 1] :func:`cluster.control.scale_to_limits` applies to one robot's
    command."""
    speed = math.sqrt(u[0] * u[0] + u[1] * u[1])
    rate = abs(u[2]) if turn else 0.0
    return min(1.0, limits.v_max / speed if speed > 0 else 1.0,
               limits.w_max / rate if rate > 0 else 1.0)


class _PI:
    """Proportional-integral rates on three variables, :class:`ClusterController` on floats."""

    def __init__(self, gains: Gains, angular: tuple[bool, bool, bool]) -> None:
        self.gains = gains
        self.angular = angular
        self.integral = [0.0, 0.0, 0.0]
        #: Hold the integral at the next :meth:`rate` (``ClusterController.hold``).
        self.hold = False

    def rate(self, c: Vec3, c_des: Vec3, cd_des: Vec3, dt: float) -> Vec3:
        kp, ki = self.gains.kp, self.gains.ki
        e = [c_des[j] - c[j] for j in range(3)]
        for j in range(3):
            if self.angular[j]:
                e[j] = wrap1(e[j])
        out = [cd_des[j] + kp * e[j] for j in range(3)]
        if ki > 0:
            lim = self.gains.i_limit
            for j in range(3):
                self.integral[j] = _clip(self.integral[j] + (0.0 if self.hold else e[j] * dt),
                                         lim)
                out[j] = out[j] + ki * self.integral[j]
        return (out[0], out[1], out[2])


class LeaderLaw:
    """The lead robot's law on floats: track the reference pose (:class:`LeaderBlock`).

    Parameters
    ----------
    gains : Gains
    limits : VelocityLimits or None
        The command is scaled as a whole to these limits.
    controls_heading : bool
        False for robots that ignore heading commands (the turn rate then does not scale).
    """

    def __init__(self, gains: Gains, limits: VelocityLimits | None, *,
                 controls_heading: bool = True) -> None:
        self._pi = _PI(gains, (False, False, True))
        self.limits = limits
        self.turn = controls_heading

    def command(self, pose: Vec3, ref: Vec3, ref_rate: Vec3, dt: float) -> Vec3:
        """World-frame command (vx, vy, w) towards ``ref`` moving at ``ref_rate``."""
        u = self._pi.rate(pose, ref, ref_rate, dt)
        f = limit_factor(u, self.limits, self.turn) if self.limits is not None else 1.0
        self._pi.hold = f < 1.0  # (anti-windup: ClusterController.hold)
        return (u[0] * f, u[1] * f, u[2] * f) if f < 1.0 else u


class FollowerLaw:
    """One follower's block law on floats (one robot of :class:`FollowerBlocks`).

    Parameters
    ----------
    gains : Gains
    limits : VelocityLimits or None
    body : bool
        Bearings in the leader's body frame (``psi`` minus the leader's heading).
    controls_heading : bool
        As for :class:`LeaderLaw`.
    psi0 : float
        Offset of the bearings (rad): pi when they point from the follower to its leader.
    feedforward : {"leader_velocity", "none", "estimated"}
        "none" drops the leader-velocity term (the paper's position-only follower); the
        other two feed forward the ``leader_vel`` given.
    """

    def __init__(self, gains: Gains, limits: VelocityLimits | None, *, body: bool = False,
                 controls_heading: bool = True, psi0: float = 0.0,
                 feedforward: Feedforward = "leader_velocity") -> None:
        self._pi = _PI(gains, (False, True, True))
        self.limits = limits
        self.body = body
        self.psi0 = psi0
        self.feedforward = check_option("feedforward", feedforward, FEEDFORWARDS)
        self.turn = controls_heading
        #: Condition number of the block at the last command, and the share of it kept
        #: (:mod:`cluster.conditioning`).
        self.condition = 1.0
        self.scale = 1.0

    @staticmethod
    def targets(d: float, psi: float, phi: float, rates: Vec3, ref_th: float,
                ref_w: float) -> tuple[Vec3, Vec3]:
        """Desired block ``(d, psi, th_ref + phi)`` and its rate, from the shape values
        ``d, psi, phi`` of this follower, their rates and the reference heading and turn
        rate (as :meth:`FollowerBlocks.targets`)."""
        return ((d, wrap1(psi), wrap1(ref_th + phi)),
                (rates[0], rates[1], ref_w + rates[2]))

    def block(self, own: Vec3, leader: Vec3) -> Vec3:
        """The follower's measured block ``(d, psi, phi)``."""
        dx, dy = own[0] - leader[0], own[1] - leader[1]
        psi = math.atan2(dy, dx) + self.psi0 - (leader[2] if self.body else 0.0)
        return (math.sqrt(dx * dx + dy * dy), wrap1(psi), wrap1(own[2]))

    def command(self, own: Vec3, leader: Vec3, leader_vel: Vec3, c_des: Vec3, cd_des: Vec3,
                dt: float) -> Vec3:
        """World-frame command: ``rdot_i = M rdot_l + C cdot_cmd``, scaled to the limits and
        then by :func:`~cluster.conditioning.speed_scale` of the block's condition number."""
        cb = self.block(own, leader)
        cd = self._pi.rate(cb, c_des, cd_des, dt)
        if self.feedforward == "none":
            leader_vel = (0.0, 0.0, 0.0)
        ang = cb[1] - self.psi0 + (leader[2] if self.body else 0.0)
        ca, sa = math.cos(ang), math.sin(ang)
        turn = cb[0] * cd[1]
        if self.body:
            turn = turn + cb[0] * leader_vel[2]
        u = (leader_vel[0] + ca * cd[0] - sa * turn, leader_vel[1] + sa * cd[0] + ca * turn,
             cd[2])
        f = limit_factor(u, self.limits, self.turn) if self.limits is not None else 1.0
        if f < 1.0:
            u = (u[0] * f, u[1] * f, u[2] * f)
        self.condition = follower_condition(cb[0], self.body)
        self.scale = speed_scale(self.condition)
        self._pi.hold = f < 1.0 or self.scale < 1.0  # (anti-windup: ClusterController.hold)
        if self.scale < 1.0:
            u = (u[0] * self.scale, u[1] * self.scale, u[2] * self.scale)
        return u
