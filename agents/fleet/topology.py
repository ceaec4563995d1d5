"""How a fleet's processes meet: the threshold above which a fleet runs through one Zenoh
router (every process its client) instead of a full peer mesh.

Kept apart from :mod:`agents.fleet.control` so that the command line can name it without importing
the fleet-starting code into every agent process.
"""

from __future__ import annotations

__all__ = ["ROUTER_THRESHOLD"]

#: Above this many robots a fleet runs through a Zenoh router instead of a full peer mesh:
#: a mesh's keep-alives grow with the square of the number of peers, and BENCHMARKS.md
#: measured a router much cheaper from about 25 agents on.
ROUTER_THRESHOLD = 25
