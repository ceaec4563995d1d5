"""The in-process reference simulator: any definition, law, robot model and trajectory, run at
a fixed step with zero communication delay. It is the ground truth the distributed runs are
compared with, and it reproduces the paper's experiments (Figs. 8-11).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cluster.base import ClusterDefinition
from cluster.control import Gains, VelocityLimits
from cluster.exceptions import SpecificationError
from cluster.law import DistributedLeadFollowerLaw, make_law
from cluster.options import LawMode, RobotModel
from cluster.robots import make_robots
from cluster.sensing import Knowledge
from cluster.trajectory import ShapeSchedule, Trajectory

__all__ = ["SimResult", "simulate"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class SimResult:
    """Time series of a simulated run.

    Attributes
    ----------
    t : ndarray, shape (T,)
        Sample times (s).
    poses, vels : ndarray, shape (T, n, 3)
        Robot poses and world-frame velocities at each sample.
    ref : ndarray, shape (T, 3)
        Trajectory reference pose.
    error : ndarray, shape (T, n)
        Per-robot formation error (m), see ``ClusterDefinition.formation_error``.
    """

    t: FloatArray
    poses: FloatArray
    vels: FloatArray
    ref: FloatArray
    error: FloatArray

    def settled_error(self, after: float) -> float:
        """Largest formation error (m) over robots and samples at ``t >= after``."""
        mask = self.t >= after
        if not mask.any():
            raise SpecificationError(f"no samples after t={after} s (run ends at {self.t[-1]})")
        return float(self.error[mask].max())


def simulate(
    definition: ClusterDefinition,
    trajectory: Trajectory,
    shape: ShapeSchedule,
    initial: ArrayLike,
    *,
    duration: float,
    model: RobotModel = "holonomic",
    gains: Gains | None = None,
    limits: VelocityLimits | None = None,
    lookahead: float = 0.2,
    mode: LawMode = "auto",
    control_period: float = 0.05,
    substeps: int = 5,
    record_every: int = 1,
    knowledge: Knowledge | None = None,
    clock_offset: float = 0.0,
) -> SimResult:
    """Run a formation with zero communication delay.

    Parameters
    ----------
    definition : ClusterDefinition
    trajectory : Trajectory
        Reference of the cluster (time 0 is the start of the run).
    shape : ShapeSchedule
        Desired shape over time.
    initial : array_like, shape (n, 3)
        Initial poses of the robots' controlled points.
    duration : float
        Simulated time (s).
    model : {"holonomic", "diffdrive"}
    gains, limits
        Controller gains and robot limits (limits also bound the commands).
    mode : {"auto", "centralized", "distributed"}
        See :func:`cluster.law.make_law`.
    control_period : float
        Period of the control loop (s), 20 Hz by default like the agents.
    substeps : int
        Plant integration steps per control period.
    record_every : int
        Record every k-th control step.
    knowledge : Knowledge, optional
        What followers of a distributed lead-follower cluster know of their leader
        (feed-forward and sensing, :mod:`cluster.sensing`); default everything, exactly.
        Sensors sample at the instants ``k / rate`` of the followers' clock.
    clock_offset : float
        The followers' clock minus the simulated time (s). With 0 the sample instants fall
        on the control steps and the leader's stamps when ``1/rate`` is a whole number of
        periods (aligned); any other offset puts them off the stamps as in the robot
        agents, whose clocks have any phase to their leader's states
        (:func:`cluster.sensing.hop_lag`).
    """
    if not (duration > 0 and control_period > 0 and substeps >= 1 and record_every >= 1):
        raise SpecificationError("simulate: duration, control_period, substeps must be positive")
    lim = limits or VelocityLimits()
    robots = make_robots(model, np.asarray(initial, dtype=np.float64).reshape(-1, 3), lim,
                         lookahead)
    if robots.pose.shape[0] != definition.n:
        raise SpecificationError(
            f"simulate: {robots.pose.shape[0]} initial poses for a {definition.n}-robot cluster"
        )
    law = make_law(definition, gains, lim, mode, controls_heading=robots.controls_heading,
                   knowledge=knowledge)
    sensed = law if isinstance(law, DistributedLeadFollowerLaw) and law.sensors else None
    steps = round(duration / control_period)
    h = control_period / substeps
    ts, P, V, R, E = [], [], [], [], []
    for k in range(steps + 1):
        t = k * control_period
        ref, rate = trajectory.sample(t)
        values, rates = shape.at(t)
        pose, vel = robots.pose, robots.velocity
        if k % record_every == 0:
            ts.append(t)
            P.append(pose)
            V.append(vel)
            R.append(ref)
            E.append(definition.formation_error(pose.reshape(-1), values))
        if k == steps:
            break
        if sensed is not None:
            sensed.observe(t + clock_offset, pose, vel)
        cmd = law.command(pose, vel, ref, rate, values, rates, control_period)
        for _ in range(substeps):
            robots.step(cmd, h)
    return SimResult(np.array(ts), np.array(P), np.array(V), np.array(R), np.array(E))
