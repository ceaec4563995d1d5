"""String options with a fixed set of values: their ``Literal`` types and the one check.

Every option of ``cluster`` that takes one of a fixed set of strings is typed with one of the
``Literal`` types below, and its allowed values are the tuple next to it, derived from that
type (so the two cannot drift apart). Values that come from outside (files, messages, command
lines) are checked with :func:`check_option`, which the other packages use for their own
fixed options too (``agents.scenario.spec``, ``transport.config``): the error it raises names the
option, the allowed values and the bad value.

Examples
--------
>>> check_option("bearing", "body", BEARINGS)
'body'
>>> check_option("bearing", "relative", BEARINGS)
Traceback (most recent call last):
    ...
cluster.exceptions.SpecificationError: bearing must be one of global, body, got 'relative'
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final, Literal, TypeVar, get_args

from cluster.exceptions import SpecificationError

__all__ = [
    "BEARINGS",
    "FEEDFORWARDS",
    "GRADIENTS",
    "LAW_MODES",
    "METRICS",
    "PSI_DIRECTIONS",
    "ROBOT_MODELS",
    "TRAJECTORY_TYPES",
    "Bearing",
    "Feedforward",
    "Gradient",
    "LawMode",
    "Metric",
    "PsiDirection",
    "RobotModel",
    "TrajectoryType",
    "check_option",
]

#: Frame of a lead-follower bearing ``psi``: the world frame, or the local leader's body frame.
Bearing = Literal["global", "body"]
#: Which way a lead-follower bearing ``psi`` points: from the leader to the follower (ours, the
#: default), or from the follower to its leader (the paper's eq. 11).
PsiDirection = Literal["leader_to_follower", "follower_to_leader"]
#: What a follower feeds forward of its leader's motion: the velocity its leader publishes,
#: nothing (the paper's position-only follower), or finite differences of sensed positions.
Feedforward = Literal["leader_velocity", "none", "estimated"]
#: Potential-field variables: relative vectors, or distances (rotation left free).
Metric = Literal["vector", "distance"]
#: Potential-field law: the robot-space gradient ``-dU/dr``, or the paper's cluster-space
#: gradient ``F = -dU/dc`` mapped through ``J^-1`` (:class:`cluster.potential.PotentialField`).
Gradient = Literal["robot", "cluster"]
#: Simulated robot models (:func:`cluster.robots.make_robots`).
RobotModel = Literal["holonomic", "diffdrive"]
#: How a fleet law runs (:func:`cluster.law.make_law`): by definition, or forced.
LawMode = Literal["auto", "centralized", "distributed"]
#: The ``type`` of a trajectory spec (:func:`cluster.trajectory.trajectory_from_spec`).
TrajectoryType = Literal["sine", "line", "circle", "waypoints", "still"]

#: Allowed values of :data:`Bearing`.
BEARINGS: Final[tuple[Bearing, ...]] = get_args(Bearing)
#: Allowed values of :data:`PsiDirection`.
PSI_DIRECTIONS: Final[tuple[PsiDirection, ...]] = get_args(PsiDirection)
#: Allowed values of :data:`Feedforward`.
FEEDFORWARDS: Final[tuple[Feedforward, ...]] = get_args(Feedforward)
#: Allowed values of :data:`Metric`.
METRICS: Final[tuple[Metric, ...]] = get_args(Metric)
#: Allowed values of :data:`Gradient`.
GRADIENTS: Final[tuple[Gradient, ...]] = get_args(Gradient)
#: Allowed values of :data:`RobotModel`.
ROBOT_MODELS: Final[tuple[RobotModel, ...]] = get_args(RobotModel)
#: Allowed values of :data:`LawMode`.
LAW_MODES: Final[tuple[LawMode, ...]] = get_args(LawMode)
#: Allowed values of :data:`TrajectoryType`.
TRAJECTORY_TYPES: Final[tuple[TrajectoryType, ...]] = get_args(TrajectoryType)

_Option = TypeVar("_Option", bound=str)


def check_option(
    option: str,
    value: object,
    allowed: tuple[_Option, ...],
    error: Callable[[str], Exception] = SpecificationError,
) -> _Option:
    """Check that ``value`` is one of the ``allowed`` strings of ``option``.

    Parameters
    ----------
    option : str
        Name of the option as the user knows it (``"bearing"``, ``"file.toml: robots.model"``),
        the start of the error message.
    value : object
        The value given (anything: it may come from a file or a message).
    allowed : tuple of str
        The allowed values, normally one of the tuples of this module (or of the package that
        owns the option), derived from its ``Literal`` type.
    error : callable, default SpecificationError
        Builds the exception to raise from the message (an exception class of the caller's
        package, such as ``ConfigError`` or ``ScenarioError``).

    Returns
    -------
    str
        ``value``, typed as the option's ``Literal`` type.

    Raises
    ------
    Exception
        ``error(message)`` when ``value`` is not one of ``allowed`` (a non-string never is);
        the message reads ``"<option> must be one of <a>, <b>, got <value!r>"``.
    """
    for choice in allowed:
        if isinstance(value, str) and value == choice:
            return choice
    raise error(f"{option} must be one of {', '.join(allowed)}, got {value!r}")
