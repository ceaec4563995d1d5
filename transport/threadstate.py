"""Keeping a Python thread state on the Zenoh threads that run Python callbacks.

zenoh-python runs a callback declared with ``indirect=False`` (a
:class:`transport.mailbox.Mailbox`, a ``direct`` subscription) on the Zenoh thread that
received the sample. That thread is not a Python thread: each call takes the GIL with
``PyGILState_Ensure`` and gives it back with ``PyGILState_Release``, and since nothing else
holds the thread's Python state, the release deletes it and the next call builds a new one.
:func:`keep_thread_state`, called at the top of such a callback, takes one more
``PyGILState_Ensure`` reference on the calling thread, once, and never gives it back: the
release after each call then only drops the GIL, and the state is reused
(``bench/threadstate.py`` measures the saving; BENCHMARKS.md). The states are freed with the
interpreter at exit, when every session is closed and no callback runs any more; the state of a
Zenoh thread that ends before that would not be freed (one small object per such thread). With
the agents' pools (:data:`transport.config.SMALL_RUNTIME`) and with Zenoh's defaults, the
threads that run ``indirect=False`` callbacks are long-lived (BENCHMARKS.md records the check).
"""

from __future__ import annotations

import ctypes
import threading

__all__ = ["keep_thread_state"]

#: ``kept`` is set on the thread state it was kept for (a thread-local lives in the thread
#: state: a new state, even on a thread whose ident was used before, has not got it)
_local = threading.local()


def keep_thread_state() -> None:
    """Keep the calling thread's Python thread state from now on (once per thread state;
    the caller holds the GIL, as every Python callback does)."""
    if not getattr(_local, "kept", False):
        ctypes.pythonapi.PyGILState_Ensure()  # (returns PyGILState_LOCKED: already held)
        _local.kept = True
