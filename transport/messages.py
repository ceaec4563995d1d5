"""The clusterspace messages: frozen dataclasses, their wire kinds and the schema limits.

:class:`State`, :class:`Command`, :class:`TrajectoryMsg`, :class:`Shape` and :class:`Event`
(with :class:`Provenance` inside a state) are what the agents exchange; :data:`KINDS` names
each type's wire kind. Times are seconds since the epoch (``time.time()`` of the sender),
vectors 3-tuples ``(x, y, theta)`` in metres and radians. What a valid field is lives in
:mod:`transport.validation`, the msgpack form in :mod:`transport.codec`, the JSON form used by
the recording in :mod:`transport.jsonform`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Final

from transport.exceptions import MessageError

__all__ = [
    "KINDS",
    "MAX_MESSAGE_BYTES",
    "MAX_NESTING",
    "SCHEMA_VERSION",
    "Command",
    "Event",
    "Message",
    "Provenance",
    "Shape",
    "State",
    "TrajectoryMsg",
    "Vec3",
    "kind_of",
]

#: Version of the wire schema, sent as ``"v"`` in every message.
SCHEMA_VERSION: Final = 1

#: Longest payload :func:`decode` accepts (and :func:`encode` produces), in bytes.
MAX_MESSAGE_BYTES: Final = 65536

#: Deepest nesting of lists and maps accepted inside ``Event.detail``.
MAX_NESTING: Final = 16

Vec3 = tuple[float, float, float]



@dataclass(frozen=True)
class Provenance:
    """Which leader state a state or command was computed from.

    Parameters
    ----------
    leader : int
        Id of the leader robot whose state was used.
    leader_seq : int
        Sequence number of that leader state.
    origin : float
        Send time (``time.time()``, seconds) at the root of the chain: the leader's own
        ``origin`` if it had one, else the leader state's send time. ``t - origin`` of a
        follower state is the lag accumulated along the chain.
    """

    leader: int
    leader_seq: int
    origin: float


@dataclass(frozen=True)
class State:
    """The state of one robot, published by that robot on ``robot/<id>/state``.

    Parameters
    ----------
    id : int
        Robot id (>= 0).
    seq : int
        Sequence number (>= 0), incremented by one per published state.
    t : float
        Time at which ``pose`` and ``vel`` are valid, taken by the sender just before it
        sends (its ``time.time()``, seconds).
    pose : tuple of 3 float
        ``(x, y, theta)`` in metres and radians.
    vel : tuple of 3 float
        ``(xdot, ydot, thetadot)``.
    src : Provenance or None, default None
        The leader state this state's command was computed from (None for leaders and for
        robots that are commanded centrally).
    role : str, default ""
        Free-form role label (``"leader"``, ``"follower"``...).
    """

    id: int
    seq: int
    t: float
    pose: Vec3
    vel: Vec3
    src: Provenance | None = None
    role: str = ""


@dataclass(frozen=True)
class Command:
    """A velocity command for robot ``id``, from the centralized controller.

    Parameters
    ----------
    id : int
        Robot id the command is for (>= 0).
    seq : int
        Controller's sequence number (>= 0).
    t : float
        Controller's send time, seconds.
    vel : tuple of 3 float
        Commanded ``(xdot, ydot, thetadot)``.
    origin : float
        Oldest send time of the robot states the command was computed from.
    """

    id: int
    seq: int
    t: float
    vel: Vec3
    origin: float


@dataclass(frozen=True)
class TrajectoryMsg:
    """A trajectory for the formation, revision ``rev``, starting at time ``t0``.

    Parameters
    ----------
    rev : int
        Revision (>= 0); receivers keep the highest one seen.
    t0 : float
        Start time, seconds.
    spec : dict
        TrajectoryMsg description, interpreted by ``cluster``. Checked only structurally here:
        nonempty string keys, values that are int, float, str, bool, a list of numbers or a
        list of lists of numbers.
    """

    rev: int
    t0: float
    spec: dict[str, Any]


@dataclass(frozen=True)
class Shape:
    """Desired values of (some) shape variables of the cluster, revision ``rev``.

    Parameters
    ----------
    rev : int
        Revision (>= 0).
    t : float
        Send time, seconds.
    values : dict of str to float
        Cluster variable name -> desired value.
    ramp : float, default 0.0
        Seconds over which to move to the new values (>= 0; 0 means at once).
    """

    rev: int
    t: float
    values: dict[str, float]
    ramp: float = 0.0


@dataclass(frozen=True)
class Event:
    """Something worth recording: a fault, a mode change, a note.

    Parameters
    ----------
    t : float
        Time of the event, seconds.
    what : str
        Short nonempty name (``"robot_lost"``, ``"trajectory_changed"``...).
    robot : int or None, default None
        Robot concerned, if any.
    detail : dict, default {}
        JSON-like details: string keys; values None, bool, int, finite float, str, lists
        and maps of those (nested at most :data:`MAX_NESTING` deep).
    """

    t: float
    what: str
    robot: int | None = None
    detail: dict[str, Any] = field(default_factory=dict)


Message = State | Command | TrajectoryMsg | Shape | Event

#: Wire kind of each message type.
KINDS: Final[dict[type[Any], str]] = {
    State: "state",
    Command: "cmd",
    TrajectoryMsg: "traj",
    Shape: "shape",
    Event: "event",
}


def kind_of(msg: object) -> str:
    """The wire kind (``"state"``, ``"cmd"``, ...) of a message.

    Parameters
    ----------
    msg : Message
        A message instance.

    Returns
    -------
    str
        Its kind.

    Raises
    ------
    MessageError
        With reason ``"kind"`` if ``msg`` is not one of the message types.
    """
    kind = KINDS.get(type(msg))
    if kind is None:
        raise MessageError("kind", None, f"not a message type: {type(msg).__name__}")
    return kind
