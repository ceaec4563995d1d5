"""Giving memory back: what a process frees stays in glibc's heap (and in its resident set)
until it is trimmed.

An agent frees most of what its start-up built (parsing, the first tree, the session's
set-up) within its first second; :func:`trim` then hands those pages back (about 1.2 MB of a
forked agent's RSS; BENCHMARKS.md, "Memory of a forked agent"). The fork server trims
before it forks, so no agent inherits freed pages either.
"""

from __future__ import annotations

import contextlib
import ctypes

__all__ = ["TRIM_AFTER", "trim"]

#: Seconds after its control loop starts at which a robot agent trims its heap once.
TRIM_AFTER = 2.0


def trim() -> bool:
    """Return the heap's free pages to the system (glibc ``malloc_trim(0)``, about 0.6 ms for
    a robot agent); False where there is no such call (another C library)."""
    with contextlib.suppress(OSError, AttributeError):
        return bool(ctypes.CDLL(None).malloc_trim(0) >= 0)
    return False
