"""Events bound to their sender's key: :func:`decode_event`.

Every event is published on its sender's key (:meth:`transport.keys.FleetKeys.event_sender`):
``robot/<id>/events`` for robot ``<id>``'s agent, ``controller/events``, ``supervisor/events``.
A receiver takes the sender from the key, never from the payload: an event whose ``robot``
field disagrees with its key (another robot's id on a robot's key, any id on the controller's
or the supervisor's) is rejected (``id_mismatch``), so under ``--secure`` no identity can speak
for another.
"""

from __future__ import annotations

from transport.codec import decode
from transport.exceptions import MessageError
from transport.keys import EventSender, FleetKeys
from transport.messages import Event

__all__ = ["decode_event"]


def decode_event(keys: FleetKeys, key: str, payload: bytes) -> tuple[Event, EventSender]:
    """Decode an event received on ``key`` and check it against the key's sender.

    Parameters
    ----------
    keys : FleetKeys
        The fleet's keys.
    key : str
        The key the payload came on.
    payload : bytes
        The payload.

    Returns
    -------
    tuple of (Event, EventSender)
        The event and who sent it (from the key).

    Raises
    ------
    MessageError
        ``value`` when ``key`` is no events key of the fleet, ``id_mismatch`` when the
        event's ``robot`` is not the key's, or the codec's reason for a malformed payload.
    """
    sender = keys.event_sender(key)
    if sender is None:
        raise MessageError("value", None, f"{key} is not an events key of fleet {keys.fleet}")
    ev = decode(payload, Event)
    if ev.robot != sender.robot:
        raise MessageError("id_mismatch", "robot",
                           f"event robot {ev.robot}, key {key} says {sender.robot}")
    return ev, sender
