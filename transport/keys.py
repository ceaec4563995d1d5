"""Zenoh key expressions of one clusterspace fleet.

Everything a fleet says lives under one root, ``clusterspace/<fleet>``, so several fleets can
share a Zenoh network and one subscription to :attr:`FleetKeys.everything` records a whole
fleet::

    clusterspace/<fleet>/robot/<id>/state    State of robot <id>, published by that robot
    clusterspace/<fleet>/robot/<id>/cmd      Command for robot <id> (centralized controller)
    clusterspace/<fleet>/robot/<id>/alive    liveliness token of robot <id>
    clusterspace/<fleet>/robot/<id>/events   Event of robot <id> (its agent; ``robot`` = <id>)
    clusterspace/<fleet>/controller/alive    liveliness token of the centralized controller
    clusterspace/<fleet>/controller/events   Event of the controller (``robot`` = nil)
    clusterspace/<fleet>/supervisor/alive    liveliness token of the supervisor
    clusterspace/<fleet>/supervisor/events   Event of the supervisor (``robot`` = nil):
                                             ``finished``, ``inject_accepted``/``_refused``
    clusterspace/<fleet>/trajectory          Trajectory (supervisor -> leaders)
    clusterspace/<fleet>/shape               Shape (supervisor -> controllers)
    clusterspace/<fleet>/clock               Event "ping" (supervisor -> all; answered by
                                             "pong" events on each sender's events key,
                                             NTP-style clock offsets)
    clusterspace/<fleet>/inject              Trajectory or Shape to validate and apply
                                             (clusterspace inject -> supervisor)

Every event is on its sender's key: a receiver takes the sender from the key
(:meth:`FleetKeys.event_sender`), never from the payload, so the router's rules bind each event
to the identity that sent it. :attr:`FleetKeys.event_keys` are the three key expressions a
follower subscribes to.

Robot ids are integers >= 0, written in plain decimal (no sign, no leading zeros).
"""

from __future__ import annotations

import re
from typing import Literal, NamedTuple

from transport.exceptions import ConfigError

__all__ = ["ROOT", "EventSender", "FleetKeys"]

#: First chunk of every clusterspace key expression.
ROOT = "clusterspace"

_FLEET_RE = re.compile(r"[A-Za-z0-9_-]+")
_RID_RE = re.compile(r"0|[1-9][0-9]*")


class EventSender(NamedTuple):
    """Who sent an event, as its key says: ``kind`` and, for a robot, its id.

    Attributes
    ----------
    kind : {"robot", "controller", "supervisor"}
    robot : int or None
        The robot id (``kind == "robot"``), else None: what the event's ``robot`` field must
        hold.
    """

    kind: Literal["robot", "controller", "supervisor"]
    robot: int | None = None


def _check_rid(rid: object) -> int:
    """Validate a robot id (an int >= 0, not a bool)."""
    if isinstance(rid, bool) or not isinstance(rid, int):
        raise ConfigError(f"rid: robot id must be an int >= 0, got {rid!r}")
    if rid < 0:
        raise ConfigError(f"rid: robot id must be >= 0, got {rid}")
    return rid


class FleetKeys:
    """The key expressions of one fleet.

    Parameters
    ----------
    fleet : str
        Fleet name: nonempty, only ASCII letters, digits, ``_`` and ``-``.

    Raises
    ------
    ConfigError
        If the fleet name is invalid (the message names ``fleet``).

    Examples
    --------
    >>> keys = FleetKeys("demo")
    >>> keys.state(2)
    'clusterspace/demo/robot/2/state'
    >>> keys.robot_id_from_key("clusterspace/demo/robot/2/state")
    2
    """

    __slots__ = ("_fleet", "_prefix")

    def __init__(self, fleet: str) -> None:
        if not isinstance(fleet, str) or _FLEET_RE.fullmatch(fleet) is None:
            raise ConfigError(
                f"fleet: name must be nonempty and use only A-Z a-z 0-9 _ -, got {fleet!r}"
            )
        self._fleet = fleet
        self._prefix = f"{ROOT}/{fleet}"

    def __repr__(self) -> str:
        return f"FleetKeys({self._fleet!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, FleetKeys) and other._fleet == self._fleet

    def __hash__(self) -> int:
        return hash((FleetKeys, self._fleet))

    @property
    def fleet(self) -> str:
        """The fleet name."""
        return self._fleet

    @property
    def prefix(self) -> str:
        """The fleet's root, ``clusterspace/<fleet>``."""
        return self._prefix

    def robot(self, rid: int) -> str:
        """Root of robot ``rid``'s keys, ``clusterspace/<fleet>/robot/<rid>``.

        Parameters
        ----------
        rid : int
            Robot id, >= 0.

        Returns
        -------
        str
            The key prefix.

        Raises
        ------
        ConfigError
            If ``rid`` is not an int >= 0.
        """
        return f"{self._prefix}/robot/{_check_rid(rid)}"

    def state(self, rid: int) -> str:
        """Key of robot ``rid``'s state stream, ``.../robot/<rid>/state``."""
        return f"{self.robot(rid)}/state"

    def cmd(self, rid: int) -> str:
        """Key of the commands for robot ``rid``, ``.../robot/<rid>/cmd``."""
        return f"{self.robot(rid)}/cmd"

    def alive(self, rid: int) -> str:
        """Key of robot ``rid``'s liveliness token, ``.../robot/<rid>/alive``."""
        return f"{self.robot(rid)}/alive"

    @property
    def all_states(self) -> str:
        """Key expression matching every robot's state, ``.../robot/*/state``."""
        return f"{self._prefix}/robot/*/state"

    @property
    def all_cmds(self) -> str:
        """Key expression matching every robot's commands, ``.../robot/*/cmd``."""
        return f"{self._prefix}/robot/*/cmd"

    @property
    def all_alive(self) -> str:
        """Key expression matching every robot's liveliness token, ``.../robot/*/alive``."""
        return f"{self._prefix}/robot/*/alive"

    @property
    def controller_alive(self) -> str:
        """Liveliness token of the centralized controller, ``.../controller/alive``."""
        return f"{self._prefix}/controller/alive"

    @property
    def supervisor_alive(self) -> str:
        """Liveliness token of the supervisor, ``.../supervisor/alive``."""
        return f"{self._prefix}/supervisor/alive"

    @property
    def trajectory(self) -> str:
        """Key of trajectory updates, ``.../trajectory``."""
        return f"{self._prefix}/trajectory"

    @property
    def shape(self) -> str:
        """Key of formation-shape updates, ``.../shape``."""
        return f"{self._prefix}/shape"

    def robot_events(self, rid: int) -> str:
        """Key of robot ``rid``'s events (its agent's, only), ``.../robot/<rid>/events``."""
        return f"{self.robot(rid)}/events"

    @property
    def all_robot_events(self) -> str:
        """Key expression matching every robot's events, ``.../robot/*/events``."""
        return f"{self._prefix}/robot/*/events"

    @property
    def controller_events(self) -> str:
        """Key of the centralized controller's events, ``.../controller/events``."""
        return f"{self._prefix}/controller/events"

    @property
    def supervisor_events(self) -> str:
        """Key of the supervisor's events, ``.../supervisor/events``."""
        return f"{self._prefix}/supervisor/events"

    @property
    def event_keys(self) -> tuple[str, str, str]:
        """What a follower of every event subscribes to: every robot's, the controller's and
        the supervisor's events keys."""
        return (self.all_robot_events, self.controller_events, self.supervisor_events)

    def event_sender(self, key: str) -> EventSender | None:
        """Who may send events on ``key``, or None when it is no events key of this fleet.

        Parameters
        ----------
        key : str
            A key, for example ``"clusterspace/demo/robot/3/events"``.

        Returns
        -------
        EventSender or None
            ``EventSender("robot", 3)``, ``EventSender("controller")`` or
            ``EventSender("supervisor")``.
        """
        if key == self.supervisor_events:
            return EventSender("supervisor")
        if key == self.controller_events:
            return EventSender("controller")
        rid = self.robot_id_from_key(key)
        if rid is not None and key == self.robot_events(rid):
            return EventSender("robot", rid)
        return None

    @property
    def clock(self) -> str:
        """Key of clock probes (supervisor ``ping`` events agents answer), ``.../clock``."""
        return f"{self._prefix}/clock"

    @property
    def inject(self) -> str:
        """Key of run-time injection requests to the supervisor, ``.../inject``."""
        return f"{self._prefix}/inject"

    @property
    def everything(self) -> str:
        """Key expression matching every key of the fleet, ``clusterspace/<fleet>/**``."""
        return f"{self._prefix}/**"

    def robot_id_from_key(self, key: str) -> int | None:
        """Parse the robot id out of a robot key of this fleet.

        Parameters
        ----------
        key : str
            A key, for example ``"clusterspace/demo/robot/3/state"``.

        Returns
        -------
        int or None
            The robot id, or None when ``key`` is not ``clusterspace/<fleet>/robot/<id>/...``
            for this fleet with a plain decimal id (wildcards are not ids).
        """
        if not isinstance(key, str):
            return None
        head = f"{self._prefix}/robot/"
        if not key.startswith(head):
            return None
        rest = key[len(head) :].split("/", 1)
        if len(rest) != 2 or not rest[1] or _RID_RE.fullmatch(rest[0]) is None:
            return None
        return int(rest[0])
