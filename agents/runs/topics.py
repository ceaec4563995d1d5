"""The recording's own topics, beside the fleet's keys: their names and JSON schemas
(liveliness changes, rejected messages, the supervisor's notes)."""

from __future__ import annotations

from typing import Any

__all__ = ["LIVELINESS_SCHEMA", "LIVELINESS_TOPIC", "REJECTED_SCHEMA", "REJECTED_TOPIC",
           "SUPERVISOR_SCHEMA", "SUPERVISOR_TOPIC"]

#: Recording topic of liveliness changes seen by the supervisor.
LIVELINESS_TOPIC = "liveliness"
#: Recording topic of messages the supervisor could not decode.
REJECTED_TOPIC = "rejected"
#: Recording topic of the supervisor's own notes (trajectory_start, finished, stopped, ...).
SUPERVISOR_TOPIC = "supervisor"

#: Schema of a liveliness change.
LIVELINESS_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "clusterspace.Liveliness",
    "properties": {"key": {"type": "string"}, "robot": {"type": ["integer", "null"]},
                   "alive": {"type": "boolean"}, "t": {"type": "number"}},
}
#: Schema of a rejected message.
REJECTED_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "clusterspace.Rejected",
    "properties": {"key": {"type": "string"}, "reason": {"type": "string"},
                   "detail": {"type": "string"}, "size": {"type": "integer"}},
}
#: Schema of a supervisor's note.
SUPERVISOR_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "clusterspace.SupervisorEvent",
    "properties": {"what": {"type": "string"}, "detail": {"type": "object"}},
}
