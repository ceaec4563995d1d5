"""The robot base an agent drives, built from what its scenario names for it."""

from __future__ import annotations

from agents.bases.base import RobotBase
from agents.bases.sim import SimulatedBase
from agents.scenario.spec import Scenario
from cluster.single import Vec3, make_plant

__all__ = ["make_base"]


def make_base(sc: Scenario, index: int) -> RobotBase:
    """The base the scenario gives the robot at definition index ``index``."""
    spec = sc.base_of(index)
    pose = tuple(float(v) for v in sc.initial[index])
    initial: Vec3 = (pose[0], pose[1], pose[2])
    if spec.is_ros2:
        from agents.bases.ros2 import Ros2Base

        return Ros2Base(spec, sc.model, initial, sc.lookahead, sc.ids[index])
    return SimulatedBase(make_plant(sc.model, initial, sc.limits, sc.lookahead))
