"""A drill's schedule as the user writes it: network faults (``partition:C@6+4``), host clock
shifts (``C=+0.25``) and which host each robot runs on."""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from typing import Literal, get_args

from agents.fleet.netns import HOSTS
from agents.scenario.errors import ScenarioError

__all__ = ["FaultKind", "NetFault", "check_overlaps", "host_of", "parse_clock", "parse_fault"]


#: Kinds of network fault.
FaultKind = Literal["partition", "loss", "router"]


_FAULT_RE = re.compile(r"^(?P<kind>[a-z]+):(?P<host>[A-Z])(?::(?P<value>[0-9.]+))?"
                       r"@(?P<at>[0-9.]+)\+(?P<length>[0-9.]+)$")


@dataclass(frozen=True)
class NetFault:
    """One network fault of a drill.

    Attributes
    ----------
    kind : {"partition", "loss", "router"}
        Partition the host (all but loopback dropped), drop ``value`` % of what its link
        receives, or kill its router (restarted ``length`` s later).
    host : str
        The host (``A``, ``B``, ``C``).
    at : float
        Seconds after the fleet is running.
    length : float
        How long it lasts (s).
    value : float
        The loss in percent (loss only).
    """

    kind: FaultKind
    host: str
    at: float
    length: float
    value: float = 0.0


def parse_fault(text: str) -> NetFault:
    """``partition:C@6+4``, ``loss:B:20@4+6`` or ``router:B@10+1`` (kind:host[:value]@at+length).

    Raises
    ------
    ScenarioError
        Naming what is wrong.
    """
    m = _FAULT_RE.match(text.strip())
    if m is None:
        raise ScenarioError(f"--fault {text!r}: expected KIND:HOST[:VALUE]@AT+LENGTH, e.g. "
                            "partition:C@6+4, loss:B:20@4+6, router:B@10+1")
    kind, host = m["kind"], m["host"]
    if kind not in get_args(FaultKind):
        raise ScenarioError(f"--fault {text!r}: kind must be one of "
                            f"{', '.join(get_args(FaultKind))}, got {kind!r}")
    if host not in HOSTS:
        raise ScenarioError(f"--fault {text!r}: host must be one of {', '.join(HOSTS)}")
    value = float(m["value"]) if m["value"] else 0.0
    if kind == "loss" and not 0 < value <= 100:
        raise ScenarioError(f"--fault {text!r}: loss needs a percentage in (0, 100]")
    if kind != "loss" and m["value"]:
        raise ScenarioError(f"--fault {text!r}: only loss takes a value")
    length = float(m["length"])
    if length <= 0:
        raise ScenarioError(f"--fault {text!r}: the length must be > 0 s")
    return NetFault(kind, host, float(m["at"]), length, value)  # type: ignore[arg-type]


def check_overlaps(faults: list[NetFault]) -> None:
    """Refuse two partition/loss faults on one host that overlap in time: each sets that
    host's whole nftables rule set, so the second would silently end the first.

    Raises
    ------
    ScenarioError
        Naming the two faults.
    """
    nft = sorted((x for x in faults if x.kind in ("partition", "loss")),
                 key=lambda x: (x.host, x.at))
    for a, b in itertools.pairwise(nft):
        if a.host == b.host and b.at < a.at + a.length:
            raise ScenarioError(
                f"--fault {b.kind}:{b.host}@{b.at:g}+{b.length:g} overlaps "
                f"{a.kind}:{a.host}@{a.at:g}+{a.length:g}: one partition or loss per host at a "
                "time")


def parse_clock(text: str) -> tuple[str, float]:
    """``B=+0.25``: host B's processes run with their clock 0.25 s ahead.

    Raises
    ------
    ScenarioError
        Naming what is wrong.
    """
    host, sep, value = text.partition("=")
    try:
        off = float(value)
    except ValueError:
        off = math.nan
    if not sep or host not in HOSTS or not math.isfinite(off) or abs(off) > 3600:
        raise ScenarioError(f"--clock {text!r}: expected HOST=SECONDS with HOST one of "
                            f"{', '.join(HOSTS)}, e.g. B=+0.25")
    return host, off


def host_of(index: int) -> str:
    """The host robot index ``index`` runs on (round robin)."""
    return HOSTS[index % len(HOSTS)]
