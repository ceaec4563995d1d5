"""Command-line pieces shared by the runtime benchmarks (scale.py, secure.py, hop_latency.py).

The argparse value types and the flags every script takes alike, a run's frame (:func:`study`:
the machine, the log folder it keeps or removes, the total time), progress on stderr, the
"aims" printer with its met / not met verdicts, and the tail of a progress line (notes,
processes killed or exiting badly).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TypeVar

from bench._common import exit_on_signals, print_machine

T = TypeVar("T")

__all__ = [
    "add_keep_logs",
    "add_lease",
    "add_rate",
    "add_spawn",
    "add_start_timeout",
    "add_stop_timeout",
    "add_window",
    "choices",
    "ints",
    "lease",
    "nonneg",
    "positive",
    "print_aims",
    "problems",
    "progress",
    "ranges",
    "run_each",
    "run_logs",
    "study",
    "verdict",
]


# ---------------------------------------------------------------------------- value types
def ints(minimum: int) -> Callable[[str], list[int]]:
    """A type of comma-separated integers, each at least ``minimum``."""

    def parse(text: str) -> list[int]:
        try:
            vals = [int(x) for x in text.split(",") if x.strip()]
        except ValueError:
            msg = f"expected comma-separated integers, got {text!r}"
            raise argparse.ArgumentTypeError(msg) from None
        if not vals or min(vals) < minimum:
            raise argparse.ArgumentTypeError(f"expected integers >= {minimum}, got {text!r}")
        return vals

    return parse


def choices(allowed: tuple[str, ...], what: str) -> Callable[[str], list[str]]:
    """A type of a comma-separated subset of ``allowed``, no value twice."""

    def parse(text: str) -> list[str]:
        vals = [x.strip() for x in text.split(",") if x.strip()]
        bad = [v for v in vals if v not in allowed]
        if not vals or bad or len(set(vals)) != len(vals):
            raise argparse.ArgumentTypeError(
                f"{what} are a comma-separated subset of {','.join(allowed)}; got {text!r}")
        return vals

    return parse


def _number(text: str, ok: Callable[[float], bool], expected: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and ok(v)):
        raise argparse.ArgumentTypeError(f"expected a number {expected}, got {text!r}")
    return v


def positive(text: str) -> float:
    """A finite number > 0."""
    return _number(text, lambda v: v > 0, "> 0")


def nonneg(text: str) -> float:
    """A finite number >= 0."""
    return _number(text, lambda v: v >= 0, ">= 0")


def lease(text: str) -> int:
    """A Zenoh link lease in ms, 100..60000."""
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 100 <= v <= 60_000:
        raise argparse.ArgumentTypeError(f"lease must be within 100..60000 ms, got {v}")
    return v


# ---------------------------------------------------------------------------------- flags
def add_rate(ap: argparse.ArgumentParser) -> None:
    """``--rate``: the control / publish rate, Hz."""
    ap.add_argument("--rate", type=positive, default=20.0,
                    help="control / publish rate, Hz (default 20)")


def add_window(ap: argparse.ArgumentParser, window: float, settle: float | None) -> None:
    """``--window`` (s, default ``window``) and, unless ``settle`` is None, ``--settle``."""
    ap.add_argument("--window", type=positive, default=window,
                    help=f"measurement window per configuration, s (default {window:g})")
    if settle is not None:
        ap.add_argument("--settle", type=nonneg, default=settle,
                        help=f"seconds between start-up and the window (default {settle:g})")


def add_start_timeout(ap: argparse.ArgumentParser) -> None:
    """``--start-timeout``: the start-up wait, plus 0.3 s per robot."""
    ap.add_argument("--start-timeout", type=positive, default=15.0,
                    help="start-up wait is this plus 0.3 s per robot (default 15)")


def add_stop_timeout(ap: argparse.ArgumentParser, at_least: float | None = None) -> None:
    """``--stop-timeout``: how long the processes get to exit on SIGTERM before SIGKILL."""
    floor = f", at least {at_least:g}" if at_least is not None else ""
    ap.add_argument("--stop-timeout", type=positive, default=10.0,
                    help="seconds given to the processes to exit on SIGTERM before SIGKILL "
                    f"(default 10{floor})")


def add_lease(ap: argparse.ArgumentParser) -> None:
    """``--lease-ms``: the Zenoh link lease of every process."""
    ap.add_argument("--lease-ms", type=lease, default=500,
                    help="zenoh link lease of every process, 100..60000 (default 500)")


def add_spawn(ap: argparse.ArgumentParser, threshold: int) -> None:
    """``--spawn``: agents forked by the fork server, exec'd, or forked above ``threshold``."""
    ap.add_argument("--spawn", choices=["auto", "fork", "exec"], default="auto",
                    help="how agents start: forked by the fork server (agents/fleet/spawner.py), "
                    f"exec'd one by one, or auto: forked above {threshold} robots, as "
                    "clusterspace run does (default auto)")


def add_keep_logs(ap: argparse.ArgumentParser, what: str = "process logs") -> None:
    """``--keep-logs DIR``: keep ``what`` there instead of in a temporary folder."""
    ap.add_argument("--keep-logs", type=Path, default=None,
                    help=f"keep {what} in this folder (default: a temporary folder, removed)")


# ------------------------------------------------------------------------------ log folder
@contextmanager
def run_logs(keep: Path | None, prefix: str) -> Iterator[Path]:
    """The folder of a run's process logs: ``keep`` (created, kept), or a temporary folder
    named ``prefix...``, removed on the way out. Absolute either way, since the processes
    run from the repository root."""
    logs = (keep or Path(tempfile.mkdtemp(prefix=prefix))).resolve()
    logs.mkdir(parents=True, exist_ok=True)
    try:
        yield logs
    finally:
        if keep is None:
            shutil.rmtree(logs, ignore_errors=True)


@contextmanager
def study(keep: Path | None, prefix: str) -> Iterator[Path]:
    """A benchmark run's frame: SIGTERM and SIGHUP turned into SystemExit (so every process
    is stopped), the machine printed, the log folder (:func:`run_logs`) given to the body and,
    once it has finished without an error, the total time printed."""
    exit_on_signals()
    print_machine()
    t_start = time.monotonic()
    with run_logs(keep, prefix) as logs:
        yield logs
    print(f"\ntotal time {time.monotonic() - t_start:.0f} s")


# -------------------------------------------------------------------------------- printing
def progress(line: str) -> None:
    """A progress line on stderr, at once."""
    print(line, file=sys.stderr, flush=True)



def run_each(jobs: Iterable[tuple[str, Callable[[], T]]], line: Callable[[T], str]) -> list[T]:
    """Run each ``(label, job)`` in order, with ``label`` on stderr before it and the
    progress ``line`` of its result after it; the results."""
    results: list[T] = []
    for label, job in jobs:
        progress(label)
        result = job()
        progress(line(result))
        results.append(result)
    return results


def verdict(ok: bool) -> str:
    """``met`` or ``not met``."""
    return "met" if ok else "not met"


def print_aims(lines: Sequence[str], preface: str = "") -> None:
    """The aims of issue #8 on stdout, one ``- line`` each (after ``preface``, if any)."""
    print("\nAims (issue #8):\n")
    if preface:
        print(f"{preface}\n")
    for line in lines:
        print(f"- {line}")


def ranges(ids: Sequence[int]) -> str:
    """1,2,3,7 -> '1-3, 7'."""
    parts: list[str] = []
    for i in sorted(ids):
        if parts and parts[-1].split("-")[-1] == str(i - 1):
            parts[-1] = f"{parts[-1].split('-')[0]}-{i}"
        else:
            parts.append(str(i))
    return ", ".join(parts)


def problems(notes: Sequence[str], stragglers: Sequence[str], bad_exits: dict[str, int],
             silent_ids: Sequence[int] = ()) -> list[str]:
    """What a progress line adds after its figures: robots silent in the window, notes,
    processes SIGKILLed after the stop timeout, and other non-zero exit codes."""
    out: list[str] = []
    if silent_ids:
        out.append(f"no state in the window from robots {ranges(silent_ids)}")
    out += [f"NOTE: {note}" for note in notes]
    if stragglers:
        out.append(f"did not exit within the stop timeout (SIGKILLed): {', '.join(stragglers)}")
    bad = {k: v for k, v in bad_exits.items() if k not in stragglers}
    if bad:
        out.append(f"non-zero exit codes: {json.dumps(bad)}")
    return out
