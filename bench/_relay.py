"""One process of the bare Zenoh relay chain of bench/hop_latency.py: pure zenoh-python, no
project code.

Process 0 publishes ``<prefix>/r/0`` at ``--rate`` Hz (payload: sequence number and send time,
padded to ``--size`` bytes). Process k (1..K-1) subscribes ``<prefix>/r/(k-1)`` and republishes
each payload on ``<prefix>/r/k`` from inside the Zenoh callback. Process K writes one line per
sample, ``<receive time> <receive time - origin time> <seq>``, to ``--out``.

Every process is a Zenoh peer with multicast scouting off and gossip on, with the agents' lease
(``--lease-ms``, default 500), listening on its own loopback port;
process 0 listens on ``--seed`` and the others connect to it (gossip makes the mesh). SIGTERM
and SIGINT close the session; the process also exits when its parent goes away.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import struct
import sys
import threading
import time
from typing import Any

import zenoh

HEADER = struct.Struct("<qd")


def config(listen: str, connect: str | None, lease_ms: int) -> zenoh.Config:
    """A peer's configuration, as ``transport/config.py`` builds it for an agent."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("listen/endpoints", json.dumps([listen]))
    conf.insert_json5("connect/endpoints", json.dumps([connect] if connect else []))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "true")
    conf.insert_json5("transport/link/tx/lease", json.dumps(lease_ms))
    conf.insert_json5("connect/retry", json.dumps(
        {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 1.5}))
    conf.insert_json5("connect/timeout_ms", "-1")
    conf.insert_json5("connect/exit_on_failure", "false")
    return conf


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--index", type=int, required=True)
    ap.add_argument("--hops", type=int, required=True)
    ap.add_argument("--seed", required=True, help="tcp/127.0.0.1:PORT of process 0")
    ap.add_argument("--prefix", required=True)
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--out", default="")
    ap.add_argument("--lease-ms", type=int, default=500, help="link lease, ms (default 500)")
    ns = ap.parse_args()
    if not 0 <= ns.index <= ns.hops or ns.hops < 1:
        ap.error("need 1 <= --hops and 0 <= --index <= --hops")
    if not (0 < ns.rate <= 1000):
        ap.error(f"--rate must be in (0, 1000] Hz, got {ns.rate}")
    if not 100 <= ns.lease_ms <= 60_000:
        ap.error(f"--lease-ms must be within 100..60000, got {ns.lease_ms}")
    k, K = ns.index, ns.hops
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    parent = os.getppid()
    listen = ns.seed if k == 0 else "tcp/127.0.0.1:0"
    out: Any = open(ns.out, "w", buffering=1) if k == K else None  # noqa: SIM115
    session = zenoh.open(config(listen, None if k == 0 else ns.seed, ns.lease_ms))
    entities: list[Any] = []
    try:
        if k < K:
            pub = session.declare_publisher(f"{ns.prefix}/r/{k}")
            entities.append(pub)
        if k > 0:
            if k < K:
                def relay(sample: zenoh.Sample) -> None:
                    pub.put(sample.payload.to_bytes())
            else:
                def relay(sample: zenoh.Sample) -> None:
                    now = time.time()
                    seq, origin = HEADER.unpack_from(sample.payload.to_bytes())
                    out.write(f"{now:.6f} {now - origin:.7f} {seq}\n")
            entities.append(session.declare_subscriber(f"{ns.prefix}/r/{k - 1}", relay))
        period = 1.0 / ns.rate
        pad = b"\0" * max(0, ns.size - HEADER.size)
        seq = 0
        next_t = time.monotonic()
        while not stop.is_set():
            if os.getppid() != parent:
                break
            if k == 0:
                seq += 1
                pub.put(HEADER.pack(seq, time.time()) + pad)
                next_t += period
                delay = next_t - time.monotonic()
                if delay < -period:
                    next_t, delay = time.monotonic(), 0.0
                stop.wait(max(0.0, delay))
            else:
                stop.wait(0.5)
    finally:
        for e in entities:
            with contextlib.suppress(Exception):
                e.undeclare()
        session.close()
        if out is not None:
            out.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
