"""The events a live view of a fleet shows: which ones, their one-line summary and level."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from transport.messages import Event

__all__ = ["SHOWN_EVENTS", "WatchedEvent", "watched"]

#: Events a view shows (besides liveliness changes): faults, repairs, injections, refusals.
SHOWN_EVENTS = frozenset({
    "repair", "rejoined", "placed", "resumed", "halt", "rewired", "watchdog", "refused",
    "controller_halt", "controller_resume", "inject_accepted", "inject_refused", "finished"})


@dataclass(frozen=True)
class WatchedEvent:
    """One event worth showing.

    Attributes
    ----------
    t : float
        When it happened (sender's time, s since the epoch).
    what : str
        ``lost``, ``alive`` (liveliness) or the event's ``what`` (``repair``...).
    robot : int or None
        The robot concerned, None for fleet-wide events.
    text : str
        A one-line summary.
    level : {"info", "warning", "error"}
        How serious it is.
    """

    t: float
    what: str
    robot: int | None
    text: str
    level: Literal["info", "warning", "error"] = "info"


def watched(ev: Event) -> WatchedEvent | None:
    """The view of a fleet's event, or None if it is not one a view shows."""
    if ev.what not in SHOWN_EVENTS:
        return None
    return WatchedEvent(ev.t, ev.what, ev.robot, _summary(ev), _level(ev.what))


def _level(what: str) -> Literal["info", "warning", "error"]:
    if what in ("watchdog", "halt", "controller_halt", "inject_refused", "refused"):
        return "warning"
    return "info"


def _summary(ev: Event) -> str:
    """One line for an event: who, what and its main details."""
    who = f"robot {ev.robot}" if ev.robot is not None else "supervisor"
    d = ev.detail
    if ev.what == "repair":
        return (f"{who} repair: leader {d.get('old_leader')} -> {d.get('new_leader')} "
                f"(role {d.get('role')})")
    if ev.what in ("inject_accepted", "inject_refused"):
        rest = {k: v for k, v in d.items() if k != "what"}
        return f"{who} {ev.what} {d.get('what')}: {rest}"
    if ev.what == "halt":
        rest = {k: v for k, v in d.items() if k != "reason"}
        return f"{who} halt: {d.get('reason')} {rest}" if rest else f"{who} halt: {d.get('reason')}"
    if ev.what == "rejoined":
        return f"{who} rejoined (error {d.get('error_m')} m)"
    if ev.what == "refused":
        return f"{who} refused {d.get('what')}: {d.get('reason')}"
    return f"{who} {ev.what} {d}" if d else f"{who} {ev.what}"
