"""Exceptions raised by the ``transport`` package.

Every error the package raises on purpose is one of the three classes below, and each
subclasses a built-in exception so that callers who do not know this package can still catch
it sensibly:

- :class:`TransportError` (a :class:`RuntimeError`): the Zenoh session could not be opened,
  or a node was used in a state that does not allow it (for example before it was opened).
- :class:`ConfigError` (a :class:`ValueError`): bad command-line flags, session settings,
  Zenoh configuration or fleet name. The message names the offending flag or key.
- :class:`MessageError` (a :class:`ValueError`): a payload that cannot be decoded or a message
  that cannot be encoded. Its :attr:`MessageError.reason` is one of :data:`REJECT_REASONS`.
"""

from __future__ import annotations

__all__ = ["REJECT_REASONS", "ConfigError", "MessageError", "TransportError"]

#: The fixed set of reasons a message is rejected for (:attr:`MessageError.reason`):
#:
#: ``"msgpack"``
#:     the bytes are not valid msgpack (truncated, trailing data, bad UTF-8, nested too deep...);
#: ``"too_large"``
#:     the payload is longer than :data:`transport.codec.MAX_MESSAGE_BYTES`;
#: ``"not_a_map"``
#:     the top-level msgpack object is not a map;
#: ``"version"``
#:     the schema version ``"v"`` is missing, not an integer or not the one this code speaks;
#: ``"kind"``
#:     the kind ``"k"`` is missing, unknown or not the kind the receiver expects;
#: ``"missing"``
#:     a required field is absent;
#: ``"type"``
#:     a field has the wrong type (booleans are never numbers);
#: ``"non_finite"``
#:     a number is NaN or infinite;
#: ``"value"``
#:     a field has the right type but a bad value (negative id or sequence number, a vector
#:     that is not exactly three numbers, an unknown extra field, nesting too deep...);
#: ``"id_mismatch"``
#:     the robot id inside the message is not the one its key expression names.
REJECT_REASONS: tuple[str, ...] = (
    "msgpack",
    "too_large",
    "not_a_map",
    "version",
    "kind",
    "missing",
    "type",
    "non_finite",
    "value",
    "id_mismatch",
)


class TransportError(RuntimeError):
    """The Zenoh session failed, or a :class:`transport.Node` was used in the wrong state."""


class ConfigError(ValueError):
    """Bad session settings, command-line flags, Zenoh configuration or fleet name.

    The message always names the offending flag, field or configuration key.
    """


class MessageError(ValueError):
    """A payload was rejected by the codec (or a message could not be encoded).

    Parameters
    ----------
    reason : str
        Why, one of :data:`REJECT_REASONS`.
    field : str or None, optional
        The offending field, as a dotted path with list indices (``"pose[2]"``,
        ``"src.leader"``, ``"spec.waypoints[3][0]"``), when the failure concerns one.
    detail : str, optional
        A human-readable explanation.

    Attributes
    ----------
    reason : str
        Why the message was rejected, one of :data:`REJECT_REASONS`.
    field : str or None
        The offending field, if any.
    """

    reason: str
    field: str | None

    def __init__(self, reason: str, field: str | None = None, detail: str = "") -> None:
        self.reason = reason
        self.field = field
        text = reason if field is None else f"{reason} (field {field!r})"
        if detail:
            text = f"{text}: {detail}"
        super().__init__(text)

    def __reduce__(self) -> tuple[type[MessageError], tuple[str, str | None, str]]:
        """Support pickling (the default would lose ``field``)."""
        text = str(self)
        prefix = self.reason if self.field is None else f"{self.reason} (field {self.field!r})"
        detail = text[len(prefix) + 2 :] if text.startswith(prefix + ": ") else ""
        return (MessageError, (self.reason, self.field, detail))
