"""``clusterspace top``: a running fleet as a table in the terminal, redrawn every second.

One row per robot: id, role, leader, publish rate, median information age, formation error,
messages it rejected and liveness (``alive``, ``silent``, ``rejoining``, ``LOST``), then the
latest events. Plain ANSI (clear and home, bold and colour for lost robots) on stdout, no
curses: it works over SSH. It follows the fleet read-only (:func:`agents.views.session.follow`) and
ends on Ctrl-C, SIGTERM, or about a second after every process of the fleet is gone.
"""

from __future__ import annotations

import argparse
import sys
import time
from typing import IO, Any

from agents.core.service import Service, run_service
from agents.views.session import follow
from agents.views.target import Target, target_args, target_of
from agents.views.watch import FleetWatch, Liveness
from transport.exceptions import TransportError

__all__ = ["EVENTS_SHOWN", "PERIOD", "Top", "add_parser", "render", "run", "run_top"]

#: Seconds between two redraws.
PERIOD = 1.0
#: Latest events shown under the table.
EVENTS_SHOWN = 8

_CLEAR = "\x1b[H\x1b[2J"
_RED = "\x1b[1;31m"
_YELLOW = "\x1b[33m"
_OFF = "\x1b[0m"
_MARK: dict[Liveness, str] = {"alive": "alive", "silent": "silent", "rejoining": "rejoining",
                              "lost": "LOST", "absent": "absent"}


def _num(value: float | None, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def render(watch: FleetWatch, now: float, *, color: bool = True) -> str:
    """The screen at ``now``: header, one row per robot, latest events.

    Parameters
    ----------
    watch : FleetWatch
        The fleet (formation errors are recomputed).
    now : float
        ``time.time()``.
    color : bool
        Colour lost (red) and silent or rejoining (yellow) rows.

    Returns
    -------
    str
        Lines ending in newlines, no screen control codes.
    """
    watch.update_errors(now)
    sc = watch.sc
    t0 = watch.track.t0
    clock = "not started" if t0 is None else f"t={now - t0:+.1f} s"
    alive = sum(1 for v in watch.robots.values() if v.liveness(now) in ("alive", "rejoining"))
    lines = [f"clusterspace top  fleet {sc.fleet}  {time.strftime('%H:%M:%S')}  {clock}  "
             f"robots {alive}/{sc.n}  trajectory rev {watch.track.rev}  "
             f"dropped here {watch.rejected}",
             "",
             f"{'id':>4} {'role':<10} {'leader':>6} {'rate Hz':>8} {'age p50 ms':>10} "
             f"{'error cm':>9} {'rejected':>8}  liveness"]
    for rid, v in watch.robots.items():
        live = v.liveness(now)
        err = None if v.error_m is None else v.error_m * 100.0
        row = (f"{rid:>4} {v.role or '-':<10} {'-' if v.leader is None else v.leader:>6} "
               f"{v.rate(now):>8.1f} {_num(v.age_p50(), '.1f'):>10} {_num(err, '.1f'):>9} "
               f"{v.rejected:>8}  {_MARK[live]}")
        if color and live == "lost":
            row = f"{_RED}{row}{_OFF}"
        elif color and live in ("silent", "rejoining"):
            row = f"{_YELLOW}{row}{_OFF}"
        lines.append(row)
    lines += ["", "latest events:"]
    shown = list(watch.events)[-EVENTS_SHOWN:]
    if not shown:
        lines.append("  (none yet)")
    for ev in shown:
        lines.append(f"  {time.strftime('%H:%M:%S', time.localtime(ev.t))} {ev.text}")
    return "\n".join(lines) + "\n"


class Top(Service):
    """The terminal view of one fleet.

    Parameters
    ----------
    target : Target
        The fleet and how to join it.
    out : text stream
        The terminal.
    period : float
        Seconds between redraws.
    """

    name = "top"

    def __init__(self, target: Target, *, out: IO[str] = sys.stdout,
                 period: float = PERIOD) -> None:
        super().__init__()
        self.target = target
        self.out = out
        self.period = period
        self.watch = FleetWatch(target.scenario)
        self.color = bool(getattr(out, "isatty", lambda: False)())

    def _draw(self, now: float) -> None:
        self.out.write(_CLEAR + render(self.watch, now, color=self.color))
        self.out.flush()

    async def main(self) -> None:
        try:
            why = await follow(self.watch, self.target.settings, self.stop_event,
                               tick=self._draw, period=self.period, name="top")
        except TransportError as exc:
            self.out.write(f"clusterspace top: cannot follow the fleet: {exc}\n")
            self.exit_code = 1
            return
        self.out.write(f"clusterspace top: {why}\n")
        self.out.flush()


def run_top(target: Target) -> int:
    """Run the terminal view until Ctrl-C or the fleet stops; its exit status."""
    return run_service(Top(target))


def add_parser(sub: Any) -> None:
    """The ``clusterspace top`` subcommand."""
    p = sub.add_parser("top", help="a running fleet as a table in the terminal")
    target_args(p)
    p.set_defaults(run=run)


def run(ns: argparse.Namespace) -> int:
    """Draw the fleet the flags name until it stops."""
    return run_top(target_of(ns))
