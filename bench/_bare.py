"""One process of the bare fleet of bench/scale.py: plain zenoh-python and msgpack, no project
code. It is the floor an agent is compared against: the same Zenoh traffic, without asyncio, the
strict codec, the controller or the plant.

``--role robot`` behaves on the wire like one agent of a ``chain:N`` fleet in periodic mode:

- it publishes, at ``--rate`` Hz, a msgpack map with the fields of an encoded ``State``
  (``v``, ``k``, ``id``, ``seq``, ``t``, ``pose``, ``vel``, ``src``, ``role``; the same size
  as the agent's) on ``<prefix>/robot/<id>/state``. ``src`` names the last state heard from
  the robot it follows (if heard in the last 0.5 s), with the chain's ``origin``, so the
  observer measures hop and tail ages exactly as for agents;
- it subscribes to ``<prefix>/robot/<F>/state`` of every ``--follow F`` (keeping only the
  newest payload, in the Zenoh callback), to ``<prefix>/trajectory``, ``/shape`` and
  ``/clock`` (callbacks that only keep the bytes);
- it declares the liveliness token ``<prefix>/robot/<id>/alive`` and subscribes to the fleet's
  tokens ``<prefix>/robot/*/alive`` (with history), as a lead-follower agent does;
- it publishes a stats event on ``<prefix>/robot/<ID>/events`` every 2 s, as an agent does.

``--role router`` is a plain Zenoh router listening on ``--listen``. ``--role check`` opens
and closes one session and exits 0: ``scale.py`` runs it to validate a ``ZENOH_RUNTIME``
string before a long run.

Callbacks run on a Python thread of zenoh-python's (its default); ``BARE_CALLBACKS=direct``
in the environment runs them on Zenoh's own thread (``indirect=False``), as the agents' state
mailboxes do (BENCHMARKS.md: same CPU, 6 threads instead of 11).

The session configuration is the one ``transport/config.py`` builds for an agent: multicast
scouting off, gossip on, the given lease, connect retries every 0.1-1 s, and for a client a
10 s connect timeout after which it fails. SIGTERM and SIGINT undeclare everything and close
the session; the process also exits when its parent goes away.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
import time
from typing import Any

import msgpack
import zenoh

#: A leader state older than this (s) is not used as provenance (the agents' stale bound).
STALE_S = 0.5
#: Seconds between two stats events (as the agents' stats loop).
STATS_PERIOD = 2.0


#: Run callbacks on Zenoh's own thread (``indirect=False``) instead of a Python thread of
#: zenoh-python's (the default): ``BARE_CALLBACKS=direct``.
DIRECT = os.environ.get("BARE_CALLBACKS", "indirect") == "direct"


def cb(fn: Any) -> Any:
    """``fn`` as a Zenoh handler, direct or indirect as :data:`DIRECT` says."""
    return zenoh.handlers.Callback(fn, indirect=False) if DIRECT else fn


def config(mode: str, listen: list[str], connect: list[str], lease_ms: int) -> zenoh.Config:
    """The Zenoh configuration ``transport.config.build_config`` makes for these settings."""
    conf = zenoh.Config()
    client = mode == "client"
    values: dict[str, Any] = {
        "mode": mode,
        "connect/endpoints": connect,
        "listen/endpoints": listen,
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": True,
        "transport/link/tx/lease": lease_ms,
        "connect/retry": {"period_init_ms": 100, "period_max_ms": 1000,
                          "period_increase_factor": 1.5},
        "connect/timeout_ms": 10_000 if client else -1,
        "connect/exit_on_failure": client,
    }
    for key, value in values.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


class Robot:
    """The declarations and the periodic publisher of one bare robot."""

    def __init__(self, session: Any, ns: argparse.Namespace) -> None:
        self.ns = ns
        self.session = session
        p = ns.prefix
        self.heard: dict[int, tuple[float, bytes]] = {}  # followed id -> (receive time, bytes)
        self.alive: set[str] = set()
        self.misc: dict[str, bytes] = {}
        self.received = 0
        # declared in the agent's order; undeclared in the Node's order (see close)
        self.tokens = [session.liveliness().declare_token(f"{p}/robot/{ns.id}/alive")]
        self.subs = [session.declare_subscriber(f"{p}/{k}", cb(self._on_misc))
                     for k in ("trajectory", "shape", "clock")]
        self.live_subs = [session.liveliness().declare_subscriber(
            f"{p}/robot/*/alive", cb(self._on_alive), history=True)]
        for f in ns.follow:
            self.subs.append(session.declare_subscriber(f"{p}/robot/{f}/state",
                                                        cb(self._state_callback(f))))
        drop = zenoh.CongestionControl.DROP
        self.pub = session.declare_publisher(f"{p}/robot/{ns.id}/state", congestion_control=drop)
        self.events = session.declare_publisher(f"{p}/robot/{ns.id}/events",
                                                congestion_control=drop)
        self.seq = 0
        self.sent = 0
        self.role = "follower" if ns.follow else "leader"

    def _on_misc(self, sample: Any) -> None:
        self.misc[str(sample.key_expr)] = sample.payload.to_bytes()

    def _on_alive(self, sample: Any) -> None:
        key = str(sample.key_expr)
        if sample.kind == zenoh.SampleKind.DELETE:
            self.alive.discard(key)
        else:
            self.alive.add(key)

    def _state_callback(self, rid: int) -> Any:
        def on_state(sample: Any) -> None:
            self.heard[rid] = (time.time(), sample.payload.to_bytes())
            self.received += 1
        return on_state

    def _provenance(self, now: float) -> dict[str, Any] | None:
        if len(self.ns.follow) != 1:
            return None
        lid = self.ns.follow[0]
        got = self.heard.get(lid)
        if got is None or now - got[0] > STALE_S:
            return None
        try:
            m = msgpack.unpackb(got[1])
            src = m.get("src")
            origin = src["origin"] if isinstance(src, dict) else m["t"]
            return {"leader": lid, "leader_seq": m["seq"], "origin": origin}
        except Exception:
            return None

    def step(self) -> None:
        """Publish one state (the work of one control step, minus the control)."""
        now = time.time()
        self.seq += 1
        x = 0.01 * self.seq
        state = {"v": 1, "k": "state", "id": self.ns.id, "seq": self.seq, "t": now,
                 "pose": [x + 0.123456789, 1.0 + 0.5 * x, 0.001 * self.seq % 3.0],
                 "vel": [0.2 + 1e-9 * self.seq, 0.1 + 1e-9 * self.seq, 0.0001],
                 "src": self._provenance(now), "role": self.role}
        self.pub.put(msgpack.packb(state, use_bin_type=True))
        self.sent += 1

    def stats(self, final: bool = False) -> None:
        ev = {"v": 1, "k": "event", "t": time.time(), "what": "stats", "robot": self.ns.id,
              "detail": {"sent": self.sent, "received": self.received, "rejected": 0,
                         "rejected_by_reason": {}, "dropped_link": 0, "superseded": 0,
                         "role": self.role,
                         "leader": self.ns.follow[0] if self.ns.follow else None,
                         "alive": len(self.alive), "final": final, "mode": "periodic",
                         "rate": self.ns.rate, "depends_on": list(self.ns.follow)}}
        self.events.put(msgpack.packb(ev, use_bin_type=True))

    def close(self) -> None:
        for e in [*self.live_subs, *self.subs, *self.tokens, self.pub, self.events]:
            with contextlib.suppress(Exception):
                e.undeclare()


def run_robot(session: Any, ns: argparse.Namespace, stop: threading.Event, parent: int) -> None:
    robot = Robot(session, ns)
    try:
        period = 1.0 / ns.rate
        next_t = time.monotonic()
        next_stats = next_t + STATS_PERIOD
        while not stop.is_set() and os.getppid() == parent:
            robot.step()
            now = time.monotonic()
            if now >= next_stats:
                robot.stats()
                next_stats = now + STATS_PERIOD
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # fell behind: resync, as the agents' loop does
                next_t, delay = time.monotonic(), 0.0
            stop.wait(max(0.0, delay))
        with contextlib.suppress(Exception):
            robot.stats(final=True)
    finally:
        robot.close()


def _rid(text: str) -> int:
    try:
        v = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"robot ids are >= 0, got {v}")
    return v


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--role", choices=["robot", "router", "check"], required=True)
    ap.add_argument("--prefix", default="clusterspace/bare",
                    help="key prefix of the fleet, clusterspace/<fleet>")
    ap.add_argument("--id", type=_rid, default=0, help="robot id (role robot)")
    ap.add_argument("--follow", type=_rid, action="append", default=[],
                    help="id of a robot whose state to subscribe to (repeatable)")
    ap.add_argument("--rate", type=float, default=20.0, help="publish rate, Hz (default 20)")
    ap.add_argument("--mode", choices=["peer", "client"], default="peer",
                    help="zenoh mode of a robot (default peer)")
    ap.add_argument("--listen", action="append", default=None,
                    help="endpoint to listen on (default tcp/127.0.0.1:0 for peers and routers)")
    ap.add_argument("--connect", action="append", default=[], help="endpoint to connect to")
    ap.add_argument("--lease-ms", type=int, default=500, help="link lease, ms (default 500)")
    ns = ap.parse_args()
    if not (0 < ns.rate <= 1000):
        ap.error(f"--rate must be in (0, 1000] Hz, got {ns.rate}")
    if not 100 <= ns.lease_ms <= 60_000:
        ap.error(f"--lease-ms must be within 100..60000, got {ns.lease_ms}")
    if ns.id in ns.follow:
        ap.error("a robot cannot --follow itself")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    parent = os.getppid()
    with contextlib.suppress(Exception):
        zenoh.init_log_from_env_or("error")
    if ns.role == "check":
        zenoh.open(config("peer", [], [], ns.lease_ms)).close()
        return 0
    mode = "router" if ns.role == "router" else ns.mode
    listen = ns.listen if ns.listen is not None else (
        [] if mode == "client" else ["tcp/127.0.0.1:0"])
    session = zenoh.open(config(mode, listen, ns.connect, ns.lease_ms))
    try:
        if ns.role == "robot":
            run_robot(session, ns, stop, parent)
        else:
            print(f"bare zenoh router listening on {listen}", flush=True)
            while not stop.is_set() and os.getppid() == parent:
                stop.wait(0.5)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
