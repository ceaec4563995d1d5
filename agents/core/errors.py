"""The base of the errors a command reports as bad input (exit status 2) that are not a
scenario's, a session's or a key's: :class:`UsageError`."""

from __future__ import annotations

__all__ = ["UsageError"]


class UsageError(ValueError):
    """Bad input to a command: the message names the file, key or flag that was wrong."""
