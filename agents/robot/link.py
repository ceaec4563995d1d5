"""Injected link impairment: the delay and loss an agent adds to what it receives, for
wireless-like links (``--link-delay 20ms --link-loss 0.05``)."""

from __future__ import annotations

import argparse
import asyncio
import math
import random
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from agents.scenario.errors import ScenarioError

__all__ = ["Link", "LinkImpairment", "add_link_args", "link_argv", "link_from_args",
           "parse_duration"]

_T = TypeVar("_T")


def parse_duration(text: str) -> float:
    """Parse ``20ms``, ``0.5s`` or a bare number of seconds into seconds.

    Raises
    ------
    ValueError
        Naming the text when it is not a non-negative duration.
    """
    t = text.strip().lower()
    scale = 1.0
    if t.endswith("ms"):
        t, scale = t[:-2], 1e-3
    elif t.endswith("s"):
        t = t[:-1]
    try:
        v = float(t) * scale
    except ValueError:
        raise ValueError(f"not a duration: {text!r} (use e.g. 20ms or 0.5s)") from None
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"duration must be >= 0, got {text!r}")
    return v


@dataclass(frozen=True)
class LinkImpairment:
    """Delay and loss injected on what an agent receives from its leader or neighbours.

    Attributes
    ----------
    delay : float
        Added delay (s) before a received state is used.
    loss : float
        Share of received states dropped, in [0, 1).
    seed : int
        Seed of the loss draw.
    """

    delay: float = 0.0
    loss: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delay) and self.delay >= 0):
            raise ValueError(f"link delay must be >= 0 s, got {self.delay}")
        if not (0.0 <= self.loss < 1.0):
            raise ValueError(f"link loss must be in [0, 1), got {self.loss}")


class Link:
    """One agent's impaired receive path: drops a share of what arrives, delays the rest.

    Parameters
    ----------
    spec : LinkImpairment
    robot : int
        The receiving robot's id (each robot draws its own loss sequence from the seed).

    Attributes
    ----------
    dropped : int
        Messages dropped so far.
    """

    def __init__(self, spec: LinkImpairment, robot: int) -> None:
        self.spec = spec
        self.dropped = 0
        self._rng = random.Random(spec.seed * 1000003 + robot)

    @property
    def delays(self) -> bool:
        """Whether messages are delayed (then they are handed over on the event loop)."""
        return self.spec.delay > 0

    def deliver(self, fn: Callable[[_T, float], None], msg: _T, t_recv: float) -> None:
        """Call ``fn(msg, t_usable)`` now, after the delay (on the running event loop), or
        never (a loss)."""
        if self.spec.loss and self._rng.random() < self.spec.loss:
            self.dropped += 1
        elif self.spec.delay > 0:
            asyncio.get_running_loop().call_later(self.spec.delay, fn, msg,
                                                  time.time() + self.spec.delay)
        else:
            fn(msg, t_recv)


def add_link_args(p: argparse.ArgumentParser) -> None:
    """``--link-delay`` and ``--link-loss``: the impairment on what the agents receive."""
    p.add_argument("--link-delay", default="0", help="delay on received states, e.g. 20ms")
    p.add_argument("--link-loss", type=float, default=0.0, help="share of received states lost")


def link_from_args(ns: argparse.Namespace) -> LinkImpairment:
    """The impairment ``--link-delay``/``--link-loss`` ask for.

    Raises
    ------
    ScenarioError
        Naming both flags, when the delay is not a duration or the loss not in [0, 1].
    """
    try:
        return LinkImpairment(delay=parse_duration(ns.link_delay), loss=ns.link_loss)
    except ValueError as exc:
        raise ScenarioError(f"--link-delay/--link-loss: {exc}") from None


def link_argv(ns: argparse.Namespace) -> list[str]:
    """The agents' ``--link-delay``/``--link-loss`` arguments (none for a clean link)."""
    link = link_from_args(ns)
    if not (link.delay or link.loss):
        return []
    return ["--link-delay", ns.link_delay, "--link-loss", str(ns.link_loss)]
