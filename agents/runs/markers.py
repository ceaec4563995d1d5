"""The files a fleet's processes leave in its run folder to say where the run is: the
supervisor listens (``supervisor.ready``), the fleet was asked to stop (``stop.requested``).
Each holds one time (Unix s); the launcher waits for the first, the report ends at the second.
"""

from __future__ import annotations

import time
from pathlib import Path

__all__ = ["READY", "STOPPING", "mark_ready", "mark_stopping", "stop_requested"]

#: Written by the supervisor once its token and subscriptions are declared.
READY = "supervisor.ready"
#: Written before a fleet's processes are stopped (``stop_fleet.sh``, the end of a run).
STOPPING = "stop.requested"


def mark_ready(run_dir: Path) -> None:
    """Say that the supervisor listens: a large fleet's agents start after it."""
    (Path(run_dir) / READY).write_text(f"{time.time():.3f}\n", encoding="utf-8")


def mark_stopping(run_dir: Path) -> None:
    """Say that the fleet is being stopped now (the first request counts)."""
    path = Path(run_dir) / STOPPING
    if not path.exists():
        path.write_text(f"{time.time():.3f}\n", encoding="utf-8")


def stop_requested(run_dir: Path | None) -> float | None:
    """When the fleet in ``run_dir`` was first asked to stop (Unix s), or None.

    Raises
    ------
    ValueError
        If the file does not hold a time.
    """
    path = None if run_dir is None else Path(run_dir) / STOPPING
    if path is None or not path.is_file():
        return None
    text = path.read_text(encoding="utf-8").strip()
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{path}: not a time: {text[:40]!r}") from None
