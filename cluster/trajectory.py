"""Reference trajectories of the cluster, and smooth shape changes over time.

A trajectory gives the cluster's desired reference pose ``(x, y, heading)`` and its time
derivative at any time ``t`` (s, relative to the trajectory's start; before the start it holds
its initial pose at rest). Trajectories travel as plain mappings (``to_spec`` /
:func:`trajectory_from_spec`), which is how the supervisor injects them into a running fleet.

The paper's trajectory is linear in x and sinusoidal in y; its speed and amplitude are not
given, so the defaults here are ``x = x0 + 0.3 t`` (m/s) and ``y = y0 + 1.0 sin(2 pi t / 20)``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from cluster.angles import wrap1
from cluster.exceptions import SpecificationError
from cluster.options import TRAJECTORY_TYPES, TrajectoryType, check_option

__all__ = [
    "CircleTrajectory",
    "LineTrajectory",
    "ShapeRamp",
    "ShapeSchedule",
    "SineTrajectory",
    "StillTrajectory",
    "Trajectory",
    "WaypointTrajectory",
    "check_speed",
    "trajectory_from_spec",
]

FloatArray = NDArray[np.float64]
Sample = tuple[FloatArray, FloatArray]


def _num(spec: Mapping[str, Any], key: str, default: float | None, where: str) -> float:
    if key not in spec:
        if default is None:
            raise SpecificationError(f"{where}: missing required key {key!r}")
        return default
    v = spec[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise SpecificationError(f"{where}: {key!r} must be a finite number, got {v!r}")
    return float(v)


def _heading(spec: Mapping[str, Any], where: str) -> float | None:
    """``None`` for a tangent heading, else the fixed heading (rad)."""
    v = spec.get("heading", 0.0)
    if v == "tangent":
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise SpecificationError(f"{where}: 'heading' must be a number or 'tangent', got {v!r}")
    return float(v)


def _tangent(vx: float, vy: float, ax: float, ay: float) -> tuple[float, float]:
    sp2 = vx * vx + vy * vy
    if sp2 < 1e-12:
        return 0.0, 0.0
    return math.atan2(vy, vx), float((vx * ay - vy * ax) / sp2)


class Trajectory(ABC):
    """A reference pose as a function of time."""

    #: The spec ``type`` of this kind of trajectory.
    kind: ClassVar[TrajectoryType]
    _keys: tuple[str, ...] = ()

    @abstractmethod
    def _at(self, t: float) -> tuple[float, float, float, float, float, float]:
        """x, y, vx, vy, ax, ay at t >= 0."""

    fixed_heading: float | None = 0.0

    def sample(self, t: float) -> Sample:
        """Reference pose (3,) and its rate (3,) at time ``t`` (s)."""
        (x, y, th), rate = self.sample_floats(t)
        return np.array([x, y, th]), np.array(rate)

    def sample_floats(self, t: float) -> tuple[tuple[float, float, float],
                                               tuple[float, float, float]]:
        """:meth:`sample` as float triples (a robot agent's step, without numpy)."""
        moving = t >= 0.0
        x, y, vx, vy, ax, ay = self._at(max(t, 0.0))
        if not moving:
            vx = vy = 0.0
        if self.fixed_heading is None:
            th, w = _tangent(vx, vy, ax, ay) if moving else _tangent(*self._at(0.0)[2:])
            if not moving:
                w = 0.0
        else:
            th, w = self.fixed_heading, 0.0
        return (float(x), float(y), wrap1(th)), (float(vx), float(vy), float(w))

    @abstractmethod
    def to_spec(self) -> dict[str, Any]:
        """Plain mapping that :func:`trajectory_from_spec` turns back into this trajectory."""

    def max_speed(self, horizon: float = 120.0, step: float = 0.05) -> float:
        """Largest reference speed (m/s) over ``[0, horizon]`` s, sampled every ``step`` s
        (exact for the constant-speed kinds; the sine's peak lies on the sampled grid or
        within ``step`` of it)."""
        n = max(1, math.ceil(horizon / step))
        best = 0.0
        for k in range(n + 1):
            _, _, vx, vy, _, _ = self._at(k * step)
            best = max(best, math.hypot(vx, vy))
        return best

    def _heading_spec(self) -> float | str:
        return "tangent" if self.fixed_heading is None else self.fixed_heading


class SineTrajectory(Trajectory):
    """The paper's trajectory: ``x = x0 + speed t``, ``y = y0 + amplitude sin(2 pi t/period)``.

    Parameters
    ----------
    x0, y0 : float
        Start point (m).
    speed : float
        Speed along x (m/s).
    amplitude : float
        Amplitude of the sine in y (m).
    period : float
        Period of the sine (s), > 0.
    heading : float or None
        Fixed reference heading (rad), or None to face along the path.
    """

    kind = "sine"
    _keys = ("x0", "y0", "speed", "amplitude", "period", "heading")

    def __init__(self, x0: float = 0.0, y0: float = 0.0, speed: float = 0.3,
                 amplitude: float = 1.0, period: float = 20.0,
                 heading: float | None = 0.0) -> None:
        if not period > 0:
            raise SpecificationError(f"sine trajectory: period must be > 0 s, got {period}")
        self.x0, self.y0, self.speed = x0, y0, speed
        self.amplitude, self.period, self.fixed_heading = amplitude, period, heading

    def _at(self, t: float) -> tuple[float, float, float, float, float, float]:
        w = 2.0 * np.pi / self.period
        return (self.x0 + self.speed * t, self.y0 + self.amplitude * np.sin(w * t),
                self.speed, self.amplitude * w * np.cos(w * t),
                0.0, -self.amplitude * w * w * np.sin(w * t))

    def to_spec(self) -> dict[str, Any]:
        return {"type": self.kind, "x0": self.x0, "y0": self.y0, "speed": self.speed,
                "amplitude": self.amplitude, "period": self.period,
                "heading": self._heading_spec()}


class LineTrajectory(Trajectory):
    """Straight line from (x0, y0) in direction ``direction`` (rad) at ``speed`` (m/s)."""

    kind = "line"
    _keys = ("x0", "y0", "direction", "speed", "heading")

    def __init__(self, x0: float = 0.0, y0: float = 0.0, direction: float = 0.0,
                 speed: float = 0.3, heading: float | None = 0.0) -> None:
        self.x0, self.y0, self.direction, self.speed = x0, y0, direction, speed
        self.fixed_heading = heading

    def _at(self, t: float) -> tuple[float, float, float, float, float, float]:
        c, s = np.cos(self.direction), np.sin(self.direction)
        return (self.x0 + self.speed * c * t, self.y0 + self.speed * s * t,
                self.speed * c, self.speed * s, 0.0, 0.0)

    def to_spec(self) -> dict[str, Any]:
        return {"type": self.kind, "x0": self.x0, "y0": self.y0, "direction": self.direction,
                "speed": self.speed, "heading": self._heading_spec()}


class CircleTrajectory(Trajectory):
    """Circle of ``radius`` about (cx, cy), one turn per ``period`` (s), starting at ``phase``."""

    kind = "circle"
    _keys = ("cx", "cy", "radius", "period", "phase", "heading")

    def __init__(self, cx: float = 0.0, cy: float = 0.0, radius: float = 3.0,
                 period: float = 60.0, phase: float = 0.0,
                 heading: float | None = None) -> None:
        if not radius > 0 or period == 0:
            raise SpecificationError(
                f"circle trajectory: radius must be > 0 and period nonzero, got {radius}, {period}"
            )
        self.cx, self.cy, self.radius, self.period, self.phase = cx, cy, radius, period, phase
        self.fixed_heading = heading

    def _at(self, t: float) -> tuple[float, float, float, float, float, float]:
        w = 2.0 * np.pi / self.period
        a = self.phase + w * t
        R = self.radius
        return (self.cx + R * np.cos(a), self.cy + R * np.sin(a),
                -R * w * np.sin(a), R * w * np.cos(a),
                -R * w * w * np.cos(a), -R * w * w * np.sin(a))

    def to_spec(self) -> dict[str, Any]:
        return {"type": self.kind, "cx": self.cx, "cy": self.cy, "radius": self.radius,
                "period": self.period, "phase": self.phase, "heading": self._heading_spec()}


class WaypointTrajectory(Trajectory):
    """Piecewise-linear path through waypoints at constant ``speed``; stops at the last one."""

    kind = "waypoints"
    _keys = ("points", "speed", "heading")

    def __init__(self, points: Sequence[Sequence[float]], speed: float = 0.3,
                 heading: float | None = None) -> None:
        P = np.asarray(points, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 2 or not np.all(np.isfinite(P)):
            raise SpecificationError(
                "waypoints trajectory: 'points' must be at least two finite [x, y] pairs"
            )
        if not speed > 0:
            raise SpecificationError(f"waypoints trajectory: speed must be > 0, got {speed}")
        seg = np.hypot(*np.diff(P, axis=0).T)
        if np.any(seg <= 0):
            raise SpecificationError("waypoints trajectory: consecutive points must differ")
        self.points, self.speed, self.fixed_heading = P, float(speed), heading
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])

    def _at(self, t: float) -> tuple[float, float, float, float, float, float]:
        s = self.speed * t
        if s >= self._cum[-1]:
            x, y = self.points[-1]
            return float(x), float(y), 0.0, 0.0, 0.0, 0.0
        k = int(np.searchsorted(self._cum, s, side="right") - 1)
        a, b = self.points[k], self.points[k + 1]
        u = (b - a) / (self._cum[k + 1] - self._cum[k])
        p = a + u * (s - self._cum[k])
        vx, vy = float(u[0] * self.speed), float(u[1] * self.speed)
        return float(p[0]), float(p[1]), vx, vy, 0.0, 0.0

    def sample_floats(self, t: float) -> tuple[tuple[float, float, float],
                                               tuple[float, float, float]]:
        (x, y, th), rate = super().sample_floats(t)
        if self.fixed_heading is None and rate[0] == 0.0 and rate[1] == 0.0:
            # at the end (or before the start) keep the last segment's direction
            seg = self.points[-1] - self.points[-2] if t > 0 else self.points[1] - self.points[0]
            th = math.atan2(float(seg[1]), float(seg[0]))
        return (x, y, th), rate

    def to_spec(self) -> dict[str, Any]:
        return {"type": self.kind, "points": self.points.tolist(), "speed": self.speed,
                "heading": self._heading_spec()}


class StillTrajectory(Trajectory):
    """Hold one pose."""

    kind = "still"
    _keys = ("x0", "y0", "heading")

    def __init__(self, x0: float = 0.0, y0: float = 0.0, heading: float | None = 0.0) -> None:
        self.x0, self.y0 = x0, y0
        self.fixed_heading = 0.0 if heading is None else heading

    def _at(self, t: float) -> tuple[float, float, float, float, float, float]:
        return self.x0, self.y0, 0.0, 0.0, 0.0, 0.0

    def to_spec(self) -> dict[str, Any]:
        return {"type": self.kind, "x0": self.x0, "y0": self.y0, "heading": self._heading_spec()}


_KINDS: dict[TrajectoryType, type[Trajectory]] = {
    cls.kind: cls
    for cls in (SineTrajectory, LineTrajectory, CircleTrajectory, WaypointTrajectory,
                StillTrajectory)
}
if set(_KINDS) != set(TRAJECTORY_TYPES):  # pragma: no cover - a programming error
    raise ImportError(f"trajectory classes {sorted(_KINDS)} do not match {TRAJECTORY_TYPES}")


def check_speed(trajectory: Trajectory, v_max: float, where: str = "trajectory") -> None:
    """Refuse a trajectory faster than the robots can go.

    Raises
    ------
    SpecificationError
        Naming the trajectory's top speed and the limit ``v_max`` (m/s).
    """
    top = trajectory.max_speed()
    if top > v_max * (1.0 + 1e-9):
        raise SpecificationError(
            f"{where}: its speed reaches {top:.3g} m/s, above the robots' limit "
            f"limits.v_max = {v_max:g} m/s")


def trajectory_from_spec(spec: Mapping[str, Any], where: str = "trajectory") -> Trajectory:
    """Build a trajectory from a mapping such as ``{"type": "sine", "speed": 0.3}``.

    Raises
    ------
    SpecificationError
        Naming the unknown type, unknown key or bad value.
    """
    if not isinstance(spec, Mapping):
        raise SpecificationError(f"{where}: expected a table/mapping, got {type(spec).__name__}")
    kind = check_option(f"{where}: 'type'", spec.get("type"), TRAJECTORY_TYPES)
    cls = _KINDS[kind]
    unknown = sorted(set(spec) - {"type", *cls._keys})
    if unknown:
        raise SpecificationError(
            f"{where}: unknown key(s) {unknown} for a {kind} trajectory; expected {list(cls._keys)}"
        )
    w = f"{where} ({kind})"
    head = _heading(spec, w)
    if cls is WaypointTrajectory:
        if "points" not in spec:
            raise SpecificationError(f"{w}: missing required key 'points'")
        return WaypointTrajectory(spec["points"], _num(spec, "speed", 0.3, w), head)
    kwargs = {k: _num(spec, k, _DEFAULTS[cls][k], w)
              for k in cls._keys if k != "heading"}
    return cls(**kwargs, heading=head)  # type: ignore[call-arg]


_DEFAULTS: dict[type[Trajectory], dict[str, float]] = {
    SineTrajectory: {"x0": 0.0, "y0": 0.0, "speed": 0.3, "amplitude": 1.0, "period": 20.0},
    LineTrajectory: {"x0": 0.0, "y0": 0.0, "direction": 0.0, "speed": 0.3},
    CircleTrajectory: {"cx": 0.0, "cy": 0.0, "radius": 3.0, "period": 60.0, "phase": 0.0},
    StillTrajectory: {"x0": 0.0, "y0": 0.0},
}


@dataclass(frozen=True)
class ShapeRamp:
    """A smooth change of one shape variable from ``start_value`` to ``end_value``.

    The change follows a C1 smoothstep over ``[start, start + duration]`` (s), so the
    commanded shape rate is continuous.
    """

    name: str
    start_value: float
    end_value: float
    start: float
    duration: float

    def __post_init__(self) -> None:
        for k in ("start_value", "end_value", "start", "duration"):
            v = getattr(self, k)
            if not np.isfinite(v):
                raise SpecificationError(f"shape ramp {self.name}: {k} must be finite, got {v}")
        if self.duration < 0:
            raise SpecificationError(f"shape ramp {self.name}: duration must be >= 0")

    def at(self, t: float) -> tuple[float, float]:
        """Value and rate at time t."""
        if self.duration == 0:
            return (self.end_value if t >= self.start else self.start_value), 0.0
        u = (t - self.start) / self.duration
        if u <= 0:
            return self.start_value, 0.0
        if u >= 1:
            return self.end_value, 0.0
        delta = self.end_value - self.start_value
        return (self.start_value + delta * (3 * u * u - 2 * u**3),
                delta * (6 * u - 6 * u * u) / self.duration)


@dataclass
class ShapeSchedule:
    """A base shape plus ramps: the shape as a function of time (a trajectory of the shape)."""

    base: dict[str, float]
    ramps: tuple[ShapeRamp, ...] = ()

    def at(self, t: float) -> tuple[dict[str, float], dict[str, float]]:
        """Shape values and rates at time t (later ramps of one variable override earlier)."""
        values = dict(self.base)
        rates: dict[str, float] = {}
        for ramp in sorted(self.ramps, key=lambda r: r.start):
            if t >= ramp.start or ramp.name not in values:
                values[ramp.name], rates[ramp.name] = ramp.at(t)
        return values, rates

    def final(self) -> dict[str, float]:
        """The shape after every ramp has finished."""
        if not self.ramps:
            return dict(self.base)
        return self.at(max(r.start + r.duration for r in self.ramps) + 1.0)[0]
