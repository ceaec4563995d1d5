"""What a lead-follower follower knows of its leader: the sensing model and the feed-forward.

The paper's followers knew their leader's *position* only, sensed at some rate and with some
age; ours by default get every state the leader publishes, velocity included, and feed that
velocity forward through the local inverse block. :class:`Knowledge` holds the choice (the
scenario's ``[follower]`` and ``[sensing]`` tables), :class:`LeaderSensor` turns the stream of
leader states a follower receives into what it senses at a given time:

- *sample and hold*: with ``rate`` set, the follower takes a sample at every instant
  ``k / rate`` (s, its clock) and holds it until the next; without, every state it receives is
  a sample;
- *delay*: a sample holds the newest received leader state at least ``delay`` s old (by the
  state's own time stamp);
- *noise*: independent Gaussian noise of standard deviation ``noise`` (m) on each sample's
  x and y, from a generator seeded by ``(seed, follower index)``;
- *estimated velocity*: finite differences of consecutive samples' positions (and headings),
  over the difference of the sampled states' time stamps.

:func:`feedforward_velocity` then picks the leader velocity a follower's law feeds forward.
Everything is pure (no clock, no I/O): the reference simulator and the robot agents feed the
same class, the first with its simulated time, the second with the wall clock.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from cluster.angles import wrap1
from cluster.exceptions import SpecificationError
from cluster.options import FEEDFORWARDS, Feedforward, check_option

__all__ = ["Knowledge", "LeaderSensor", "Sensed", "feedforward_velocity", "hop_lag"]

#: A pose (x, y, th) or a velocity (vx, vy, w), world frame (m, rad, m/s, rad/s).
Vec3 = tuple[float, float, float]
T = TypeVar("T")

_ZERO: Vec3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Knowledge:
    """What followers know of their leader and what they feed forward.

    Attributes
    ----------
    feedforward : {"leader_velocity", "none", "estimated"}
        The leader's published velocity (the exact local inverse block, the default),
        nothing (the paper's position-only follower: a first-order loop on position), or the
        finite-difference estimate of the sensed positions.
    rate : float or None
        Hz at which a follower samples its leader's state; None: every state received.
    delay : float
        Age (s) of what a follower senses, >= 0.
    noise : float
        Standard deviation (m) of the Gaussian noise on sensed x and y, >= 0.
    seed : int
        Seed of the noise (each follower's generator is seeded with ``(seed, its index)``).
    """

    feedforward: Feedforward = "leader_velocity"
    rate: float | None = None
    delay: float = 0.0
    noise: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        check_option("follower.feedforward", self.feedforward, FEEDFORWARDS)
        if self.rate is not None and not (_finite(self.rate) and self.rate > 0):
            raise SpecificationError(f"sensing.rate must be a number > 0 (Hz), got {self.rate!r}")
        for name in ("delay", "noise"):
            v = getattr(self, name)
            if not (_finite(v) and v >= 0):
                raise SpecificationError(f"sensing.{name} must be a finite number >= 0, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise SpecificationError(f"sensing.seed must be an integer >= 0, got {self.seed!r}")

    @property
    def exact(self) -> bool:
        """Every state received, as received, with the leader's published velocity: the
        followers need no sensor (today's behaviour, bit for bit)."""
        return (self.feedforward == "leader_velocity" and self.rate is None
                and self.delay == 0.0 and self.noise == 0.0)

    def sensor(self, follower: int) -> LeaderSensor[object]:
        """A fresh sensor for the follower of robot index ``follower``."""
        return LeaderSensor(self, follower)


def _finite(v: object) -> bool:
    return (not isinstance(v, bool) and isinstance(v, int | float)
            and math.isfinite(float(v)))


@dataclass(frozen=True)
class Sensed(Generic[T]):
    """One sample of the leader as a follower senses it.

    Attributes
    ----------
    t : float
        Time stamp (s) of the leader state sampled.
    pose : (x, y, th)
        Its pose, with the sensing noise on x and y.
    vel : (vx, vy, w)
        The velocity the leader published with it.
    est_vel : (vx, vy, w)
        Finite-difference velocity from the previous sample (zero for the first).
    tag : object
        What the caller stored with the state (the agent: its ``State`` message).
    """

    t: float
    pose: Vec3
    vel: Vec3
    est_vel: Vec3
    tag: T


class LeaderSensor(Generic[T]):
    """One follower's sensing of its leader (see the module docstring).

    Parameters
    ----------
    knowledge : Knowledge
    follower : int
        The follower's robot index (seeds its noise).

    Notes
    -----
    :meth:`sensed` is a function of the states observed and of ``now``: calling it again at
    the same time, or at any time within the same sample, returns the same sample (noise is
    drawn once per sample).
    """

    def __init__(self, knowledge: Knowledge, follower: int) -> None:
        self.knowledge = knowledge
        self._rng = np.random.default_rng((knowledge.seed, int(follower)))
        self._buf: deque[tuple[float, Vec3, Vec3, T]] = deque()
        self._instant: int | None = None  # the sample instant last taken (rate set)
        self._sampled: float | None = None  # time stamp of the state last sampled
        self._last: Sensed[T] | None = None

    def reset(self) -> None:
        """Forget everything sensed (the follower's leader changed)."""
        self._buf.clear()
        self._instant = None
        self._sampled = None
        self._last = None

    def observe(self, t: float, pose: Vec3, vel: Vec3, tag: T) -> None:
        """A leader state stamped ``t`` (s) was received; older or equal stamps are ignored."""
        if self._buf and t <= self._buf[-1][0]:
            return
        self._buf.append((float(t), pose, vel, tag))

    def sensed(self, now: float) -> Sensed[T] | None:
        """What the follower senses of its leader at ``now`` (s); None before any sample."""
        k = self.knowledge
        instant = math.floor(now * k.rate + 1e-9) if k.rate is not None else 0
        when = instant / k.rate if k.rate is not None else now
        if k.rate is not None:
            if instant == self._instant:
                return self._last  # held until the next sample instant
            self._instant = instant
        # the newest state at least `delay` old at the sample instant
        cut = when - k.delay
        buf = self._buf
        while len(buf) > 1 and buf[1][0] <= cut + 1e-12:
            buf.popleft()
        if not buf or buf[0][0] > cut + 1e-12:
            return self._last
        t, pose, vel, tag = buf[0]
        if self._sampled == t:
            return self._last  # the same state again: the same sample
        if k.noise > 0:
            nx, ny = self._rng.normal(0.0, k.noise, 2)
            pose = (pose[0] + float(nx), pose[1] + float(ny), pose[2])
        est = _ZERO
        prev = self._last
        if prev is not None and t > prev.t:
            h = t - prev.t
            est = ((pose[0] - prev.pose[0]) / h, (pose[1] - prev.pose[1]) / h,
                   wrap1(pose[2] - prev.pose[2]) / h)
        elif prev is not None:
            est = prev.est_vel
        self._sampled = t
        self._last = Sensed(t, pose, vel, est, tag)
        return self._last


def feedforward_velocity(mode: Feedforward, sample: Sensed[T]) -> Vec3:
    """The leader velocity a follower's law feeds forward, for a feed-forward ``mode``."""
    if mode == "leader_velocity":
        return sample.vel
    if mode == "estimated":
        return sample.est_vel
    return _ZERO


def hop_lag(knowledge: Knowledge, kp: float, omega: float, control_period: float, *,
            aligned: bool = False) -> float | None:
    """The first-order motion lag (s) of a follower behind its leader on a sine of angular
    frequency ``omega`` (rad/s): what one hop of a chain adds.

    Linearised about the formation (``d`` and ``psi`` close to their targets, ``C`` of the
    local inverse block maps the block error to the position error), a follower without
    feed-forward obeys ``rdot_i = kp (r_l(t - a) + o - r_i)``: a first-order low-pass with
    time constant ``1/kp`` on its leader's path delayed by the sensing age ``a``. On
    ``y_l = A sin(omega t)`` it answers ``A / sqrt(1 + (omega/kp)^2) sin(omega (t - a) -
    atan(omega/kp))``, so it trails by

        lag = atan(omega / kp) / omega + a.

    With feed-forward (published or estimated velocity) the loop's lag cancels and only the
    age remains: the mean over control steps (period ``h``) of the step's time minus the
    stamp of the leader state it uses. A follower's steps fall on its leader's stamps (the
    reference simulator; the agents, phase-locked, step just after each state arrives), and
    with a sensing ``rate`` it samples at the instants ``k / rate`` of its own clock, taking
    the newest state at least ``delay`` old at the instant. A step thus uses a state
    ``(t - I) + delay + u`` old: ``t - I`` since the sample instant ``I``, and ``u`` from
    the cut ``I - delay`` back to the newest stamp before it.

    - *Unaligned* (the agents: their clock's grid has any phase to the leader's stamps; and
      any rate, 7 or 13 Hz at 20 Hz control): the steps fall on the stamps, so the age is
      ``h ceil((x + delay) / h)`` for ``x = t - I``, which is spread evenly over a sample
      period ``P = 1/rate``. Its mean is ``(G(delay + P) - G(delay)) / P`` with
      ``G(y) = h^2 k (k + 1) / 2 + h (k + 1) (y - k h)``, ``k = floor(y / h)`` (the integral
      of ``h ceil(y / h)``); for ``P`` and ``delay`` whole periods that is
      ``delay + (1/rate + h) / 2``, and it holds for every fixed phase but 0.
    - *Aligned* (``aligned=True``: the instants fall on the stamps, ``1/rate`` and ``delay``
      whole control periods, as in the reference simulator with ``clock_offset=0``):
      ``u = 0`` and a sample is used ``0, h, 2h, ...`` after it was taken, so the age is
      ``delay + (1/rate - h) / 2`` (``delay`` with ``1/rate <= h``), one period less.

    With every state received (no ``rate``) the age is ``delay`` (the newest state at least
    ``delay`` old, with ``delay`` whole control periods), plus the hop's transport in the
    agents. The robots' first-order velocity response
    (``tau``) sits inside the loop and adds only ``tau (omega/kp)^2 / (1 + (omega/kp)^2)``,
    about 4.5 ms at the defaults (``tau = 0.05`` s, ``kp = 1``, a 20 s period), which is
    left out.

    Parameters
    ----------
    knowledge : Knowledge
    kp : float
        Proportional gain (1/s), > 0 for the no-feed-forward formula.
    omega : float
        Angular frequency (rad/s) of the leader's motion, > 0.
    control_period : float
        The followers' control period (s).
    aligned : bool
        The sample instants fall on the leader's stamps (see above); default the agents'
        unaligned sampling.

    Returns
    -------
    float or None
        The lag (s), None when no formula applies (``kp`` or ``omega`` not > 0).
    """
    if not (omega > 0 and control_period > 0):
        return None
    age = knowledge.delay
    if knowledge.rate is not None and aligned:
        age += max(1.0 / knowledge.rate - control_period, 0.0) / 2.0
    elif knowledge.rate is not None:
        age = _unaligned_age(knowledge.delay, 1.0 / knowledge.rate, control_period)
    if knowledge.feedforward != "none":
        return age
    if not kp > 0:
        return None
    return math.atan(omega / kp) / omega + age


def _unaligned_age(delay: float, period: float, h: float) -> float:
    """Mean of ``h ceil((x + delay) / h)`` (s) over ``x`` spread evenly over ``[0, period)``:
    the sensing age of unaligned sampling (:func:`hop_lag`)."""

    def integral(y: float) -> float:  # of h ceil(u / h) du from 0 to y
        k = math.floor(y / h + 1e-9)
        return h * h * k * (k + 1) / 2.0 + h * (k + 1) * max(y - k * h, 0.0)

    return (integral(delay + period) - integral(delay)) / period
