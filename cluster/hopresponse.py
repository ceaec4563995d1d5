"""One hop of a lead-follower chain as a linear system: how a follower's position answers its
leader's, and how the spacing error grows or shrinks from hop to hop (string stability).

Linearised about the formation (``d`` and ``psi`` near their targets, so the local inverse
block ``C`` maps the block error to the position error one to one), the follower law of
:class:`cluster.single.FollowerLaw` commands, per world axis,

    u_i = F v_l(t - a) + kp (x_l(t - a) + o - x_i) + ki integral(x_l(t - a) + o - x_i)

where ``x_l(t - a)`` is the leader state it senses, ``a`` old (:func:`cluster.sensing.hop_lag`
gives the sensing age), ``F`` is 1 with feed-forward (the leader's published velocity, its
real one) and 0 without (``feedforward = "none"``), and the robot's velocity answers the
command in first order, ``tau v' + v = u``. Then

    G(s) = X_i / X_l = e^{-s a} (F s^2 + kp s + ki) / (tau s^3 + s^2 + kp s + ki).

The spacing error of hop ``k`` (robot ``k`` behind robot ``k - 1``), ``e_k = x_(k-1) - x_k``,
is ``(1 - G) x_(k-1)``, and ``x_(k-1) = G^(k-1) x_0``; so ``e_(k+1) = G e_k``: on a motion
of angular frequency ``omega`` the error amplitude is multiplied by ``|G(j omega)|`` at every
hop. The chain amplifies the error along it (is string unstable at that frequency) when
``|G(j omega)| > 1``: an integral gain does (``ki > omega^2 / 2`` without feed-forward,
``tau = 0``), and so, by a few thousandths, does the robots' velocity lag with
feed-forward. The sampling at the control rate and the hold are left out (the loop gain per
period, ``kp h``, is small: 0.05 at the defaults).

That scalar ``G`` holds when the follower sits where the shape puts it. A follower of a leader
that also moves steadily (the sine's constant x speed) does not, without feed-forward: it
trails by ``v / kp`` across its bearing, and the law's polar coordinates (``d``, ``psi``) then
couple the two world axes (a few per cent per hop at the paper's sine).
:func:`linearised_hop` linearises :class:`cluster.single.FollowerLaw` itself, numerically,
about that operating point: a 2 x 2 matrix ``G`` over the world x and y, and a chain's hops
multiply it (:func:`chain_response`).
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from cluster.control import Gains
from cluster.exceptions import SpecificationError
from cluster.options import Feedforward
from cluster.single import FollowerLaw

__all__ = ["chain_response", "error_gain", "hop_response", "linearised_hop", "phase_lag"]

ComplexArray = NDArray[np.complex128]
#: Step (m, or m s for the integral) of the numerical derivatives.
_EPS = 1e-6


def hop_response(omega: float, *, kp: float, ki: float = 0.0, tau: float = 0.0,
                 feedforward: bool = True, age: float = 0.0) -> complex:
    """``G(j omega)`` of one hop (the module docstring): the follower's position over its
    leader's at angular frequency ``omega`` (rad/s), for gains ``kp`` (1/s), ``ki`` (1/s^2),
    the robots' velocity time constant ``tau`` (s), with or without feed-forward, and the
    sensing age ``age`` (s)."""
    if not (math.isfinite(omega) and omega > 0):
        raise SpecificationError(f"omega must be a number > 0 (rad/s), got {omega!r}")
    for name, v in (("kp", kp), ("ki", ki), ("tau", tau), ("age", age)):
        if not (math.isfinite(v) and v >= 0):
            raise SpecificationError(f"{name} must be a finite number >= 0, got {v!r}")
    s = 1j * omega
    f = 1.0 if feedforward else 0.0
    den = tau * s**3 + s**2 + kp * s + ki
    if den == 0:
        raise SpecificationError("the hop has a pole at j omega (kp = 0 and ki = omega^2)")
    return complex(cmath.exp(-s * age) * (f * s**2 + kp * s + ki) / den)


def error_gain(g: complex, depth: int) -> float:
    """``|(1 - G) G^(depth - 1)|``: the amplitude of the spacing error of the hop at
    ``depth`` (>= 1) per unit amplitude of the root's motion, for a chain of identical hops
    ``g`` (:func:`hop_response`)."""
    if depth < 1:
        raise SpecificationError(f"depth must be >= 1, got {depth}")
    return abs(1 - g) * abs(g) ** (depth - 1)


def phase_lag(g: complex, omega: float) -> float:
    """The time (s) by which a hop ``g`` delays a motion of angular frequency ``omega``:
    ``-arg(G) / omega``, taken in ``(-pi, pi]`` before the sensing age is added back (pass
    ``g`` without its age, ``age=0``, and add the age when it exceeds half a period)."""
    return -cmath.phase(g) / omega


def _law(law: FollowerLaw, p: NDArray[np.float64], integral: NDArray[np.float64],
         w: NDArray[np.float64], d: float, psi: float) -> NDArray[np.float64]:
    """The law's command (ux, uy) and block error (e_d, e_psi) for the follower at ``p`` with
    the integral ``integral`` (d, psi), its leader sensed at ``w = (lx, ly, lvx, lvy)``."""
    law._pi.integral = [float(integral[0]), float(integral[1]), 0.0]
    own = (float(p[0]), float(p[1]), 0.0)
    leader = (float(w[0]), float(w[1]), 0.0)
    u = law.command(own, leader, (float(w[2]), float(w[3]), 0.0), (d, psi, 0.0),
                    (0.0, 0.0, 0.0), 0.0)
    cb = law.block(own, leader)
    return np.array([u[0], u[1], d - cb[0], math.remainder(psi - cb[1], 2 * math.pi)])


def _jacobian(f: Callable[[NDArray[np.float64]], NDArray[np.float64]],
              x: NDArray[np.float64]) -> NDArray[np.float64]:
    cols = []
    for j in range(x.size):
        dx = np.zeros(x.size)
        dx[j] = _EPS
        cols.append((f(x + dx) - f(x - dx)) / (2 * _EPS))
    return np.column_stack(cols)


def _expm(m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Matrix exponential: Taylor series of ``m / 2^k`` then ``k`` squarings (small, mild
    matrices only: the plant over one control period)."""
    k = max(0, math.ceil(math.log2(max(float(np.abs(m).sum()), 1e-300))) + 4)
    a = m / 2.0**k
    out = np.eye(m.shape[0])
    term = np.eye(m.shape[0])
    for n in range(1, 20):
        term = term @ a / n
        out = out + term
    for _ in range(k):
        out = out @ out
    return out


def linearised_hop(omega: float, gains: Gains, *, d: float, psi: float, tau: float,
                   feedforward: Feedforward = "leader_velocity", age: float = 0.0,
                   speed: tuple[float, float] = (0.0, 0.0),
                   period: float | None = None) -> ComplexArray:
    """``G(j omega)`` of one hop of :class:`cluster.single.FollowerLaw` (global bearings, a
    holonomic robot with velocity time constant ``tau`` > 0), linearised about its steady
    state behind a leader moving at ``speed`` (m/s): the 2 x 2 matrix taking the leader's
    world (x, y) motion at ``omega`` to the follower's, with the sensing age ``age`` (s).

    The operating point is found by Newton's method: the follower's position (and, with an
    integral gain, the integral) at which the law commands exactly the leader's velocity;
    the derivatives are central differences of the law itself. With a control ``period``
    (s) the law runs as the agents and the simulator run it: it samples every ``period``,
    holds its command in between (the robot answering in first order) and adds ``e period``
    to its integral before using it; without, in continuous time.
    """
    if not tau > 0:
        raise SpecificationError(f"tau must be > 0 here, got {tau!r}")
    law = FollowerLaw(gains, None, feedforward=feedforward)
    lead = np.array([0.0, 0.0, speed[0], speed[1]])
    p0 = np.array([d * math.cos(psi), d * math.sin(psi)])
    i0 = np.zeros(2)
    with_i = gains.ki > 0

    def residual(x: NDArray[np.float64]) -> NDArray[np.float64]:  # command - leader velocity
        p, i = (p0, x) if with_i else (x, i0)
        return np.asarray(_law(law, p, i, lead, d, psi)[:2] - lead[2:], dtype=np.float64)

    x = (i0 if with_i else p0).copy()
    for _ in range(50):
        r = residual(x)
        if float(np.max(np.abs(r))) < 1e-12:
            break
        x = x - np.linalg.solve(_jacobian(residual, x), r)
    else:
        raise SpecificationError("no steady state of the follower behind its leader")
    p0, i0 = (p0, x) if with_i else (x, i0)
    jp = _jacobian(lambda p: _law(law, p, i0, lead, d, psi), p0)  # (u, e) over p
    ji = _jacobian(lambda i: _law(law, p0, i, lead, d, psi), i0)  # (u, e) over the integral
    jw = _jacobian(lambda w: _law(law, p0, i0, w, d, psi), lead)  # (u, e) over the leader
    s = 1j * omega
    w_of = cmath.exp(-s * age) * (jw[:, :2] + s * jw[:, 2:])  # leader velocity = s position
    # plant: p' = v, v' = (u - v) / tau
    ap = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 2)), -np.eye(2) / tau]])
    bp = np.vstack([np.zeros((2, 2)), np.eye(2) / tau])
    cp = np.hstack([jp[:2], np.zeros((2, 2))])  # u over (p, v)
    ep = np.hstack([jp[2:], np.zeros((2, 2))])  # e over (p, v)
    ku, ke = ji[:2], ji[2:]
    if period is None:  # state (p, v, I): I' = e, u = cp x + ku I + w
        a = np.block([[ap + bp @ cp, bp @ ku], [ep, ke]])
        b = np.vstack([bp @ w_of[:2], w_of[2:]])
        h = np.linalg.solve(s * np.eye(6) - a, b)
        return np.asarray(h[:2, :], dtype=np.complex128)
    hp = float(period)
    big = _expm(np.block([[ap, bp], [np.zeros((2, 6))]]) * hp)
    phi, gam = big[:4, :4], big[:4, 4:]
    # state (p, v, I_prev): I_k = I_prev + h e_k; u_k = cp x + ku I_k + w_u
    eye = np.eye(2)
    u_x = cp + hp * ku @ ep
    a = np.block([[phi + gam @ u_x, gam @ ku], [hp * ep, eye + hp * ke]])
    w_u = w_of[:2] + hp * ku @ w_of[2:]
    b = np.vstack([gam @ w_u, hp * w_of[2:]])
    z = cmath.exp(s * hp)
    h = np.linalg.solve(z * np.eye(6) - a, b)
    return np.asarray(h[:2, :], dtype=np.complex128)


def chain_response(g: ComplexArray, root: tuple[complex, complex], depth: int,
                   ) -> tuple[list[ComplexArray], list[ComplexArray]]:
    """Positions (x, y phasors) of robots 0..``depth`` of a chain of identical hops ``g``
    (:func:`linearised_hop`) whose root moves as ``root``, and the spacing errors
    ``x_(k-1) - x_k`` of hops 1..``depth``."""
    xs = [np.asarray(root, dtype=np.complex128)]
    for _ in range(depth):
        xs.append(g @ xs[-1])
    return xs, [xs[k - 1] - xs[k] for k in range(1, depth + 1)]
