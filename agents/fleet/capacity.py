"""How fast this machine can run a fleet: the capacity estimate behind the warning that
``clusterspace run`` and ``clusterspace fleet start`` (``start_fleet.sh``) print before they
start a fleet the machine cannot hold at the rate asked, behind their ``--rate auto``, and the
lease a large fleet's processes get. A fleet the machine cannot hold at the rate asked runs at
a rate it holds unless that rate is insisted on (``--rate HZ``).

The estimate is the CPU one robot's control step costs the whole fleet (the agent, and its
share of the router's forwarding and of the supervisor's recording), measured here once
(:data:`STEP_CPU_S`), scaled by a short calibration (:func:`calibrate`: a few hundred state
encodings and decodings, about 20 ms, against their time on the machine the cost was measured
on) and divided among the machine's cores.
"""

from __future__ import annotations

import math
import os
import time

from transport.codec import decode, encode_state
from transport.messages import Provenance, State

__all__ = [
    "CALIBRATION_REF_S",
    "HEADROOM",
    "LEASE_MAX_MS",
    "LEASE_PER_ROBOT_MS",
    "STEP_CPU_S",
    "Capacity",
    "calibrate",
    "estimate",
    "fleet_lease",
]

#: CPU seconds one robot's step costs the fleet, on the 2-core machine it was measured on:
#: ``start_fleet.sh chain 150`` at 20 Hz used 91.5% of it with robots at 23.9 Hz (0.51 ms),
#: ``chain 200`` (agents at nice 10) held a median of 15.2 Hz with it 100% busy (0.66 ms,
#: inflated by the contention; BENCHMARKS.md, issue 27).
STEP_CPU_S = 0.0006
#: The share of what the machine reaches saturated that a fleet it cannot hold is planned at.
#: Saturated, a fleet steps more cheaply than below saturation (Zenoh batches more, threads
#: wake less): chain:200 at 11.5 Hz (0.75 of it) still kept the machine 99.4% busy, with 30 ms
#: hops; about 2,000 robot-steps a second, 0.6 of the saturated 3,000, leave room.
HEADROOM = 0.6
#: :func:`calibrate`'s time (s) on the machine :data:`STEP_CPU_S` was measured on.
CALIBRATION_REF_S = 0.0166
#: The lease a fleet's processes get per robot (ms), unless one is given: a process starved
#: of the CPU on a loaded machine must not lose its links (a dead one's link closes at once,
#: whatever the lease).
LEASE_PER_ROBOT_MS = 15
#: The longest lease :func:`fleet_lease` gives (ms).
LEASE_MAX_MS = 5000

_ROUNDS = 1000


def calibrate(rounds: int = _ROUNDS, repeats: int = 3) -> float:
    """This machine's speed against the one :data:`STEP_CPU_S` was measured on: the time of
    ``rounds`` encodings and decodings of a follower's state (the best of ``repeats``) over
    :data:`CALIBRATION_REF_S` (above 1: slower)."""
    state = State(id=7, seq=1, t=time.time(), pose=(1.0, 2.0, 0.5), vel=(0.3, 0.1, 0.0),
                  src=Provenance(leader=6, leader_seq=1, origin=time.time()), role="follower")
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(rounds):
            decode(encode_state(state), State)
        best = min(best, time.perf_counter() - t0)
    return best * (_ROUNDS / rounds) / CALIBRATION_REF_S


class Capacity:
    """What this machine holds.

    Parameters
    ----------
    cores : int
        CPU cores.
    speed : float
        :func:`calibrate`'s factor (above 1: slower than the reference machine).
    """

    def __init__(self, cores: int, speed: float) -> None:
        self.cores = max(1, int(cores))
        self.speed = max(float(speed), 1e-3)

    def rate(self, n: int) -> float:
        """The rate (Hz) ``n`` robots run at with the machine saturated."""
        return self.cores / (max(1, n) * STEP_CPU_S * self.speed)

    def auto_rate(self, n: int, asked: float) -> float:
        """The rate a fleet of ``n`` robots runs at when none is insisted on (``--rate
        auto``, the default): the rate ``asked`` if this machine holds it, else
        :data:`HEADROOM` of what it holds saturated, in half-Hz steps (at least 1 Hz)."""
        if self.rate(n) >= asked:
            return asked
        return max(1.0, math.floor(HEADROOM * self.rate(n) * 2.0) / 2.0)

    def warning(self, n: int, asked: float, insisted: bool = False) -> str | None:
        """What to tell the user before starting ``n`` robots at ``asked`` Hz, or None when
        this machine holds that: that they run at :meth:`auto_rate` instead, or, when the rate
        was ``insisted`` on (``--rate HZ``), what to expect."""
        if self.rate(n) >= asked:
            return None
        head = (f"warning: this machine ({self.cores} cores) cannot hold {n} robots at "
                f"{asked:g} Hz (saturated, they would run at about {self.rate(n):.1f} Hz, with "
                f"every hop waiting for a core)")
        if insisted:
            return f"{head}; --rate {self.auto_rate(n, asked):g} runs them at a rate it holds"
        return (f"{head}: running them at {self.auto_rate(n, asked):g} Hz; --rate {asked:g} "
                f"insists")


def estimate() -> Capacity:
    """This machine's :class:`Capacity`: its cores (those this process may run on) and a
    short calibration (about 20 ms)."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return Capacity(cores, calibrate())


def fleet_lease(n: int, lease_ms: int) -> int:
    """The lease (ms) of the processes of an ``n``-robot fleet whose scenario asks
    ``lease_ms``: at least :data:`LEASE_PER_ROBOT_MS` per robot (up to :data:`LEASE_MAX_MS`)."""
    return max(int(lease_ms), min(LEASE_MAX_MS, LEASE_PER_ROBOT_MS * int(n)))
