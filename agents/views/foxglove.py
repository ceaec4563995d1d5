"""``clusterspace view``: serve a running fleet to Foxglove over its WebSocket protocol.

The viewer follows the fleet read-only (:func:`agents.views.session.follow`) and serves, through the
``foxglove-sdk`` package (the ``viz`` extra), the channels of :mod:`agents.views.scene`: poses
(``/tf``), the robots (``/scene``), the leader or neighbour graph coloured by information age
and marked where a robot is lost or rejoining (``/graph``), the reference trajectory
(``/reference``), per-robot formation error and ages (``/metrics``) and events as log lines
(``/log``). Open Foxglove, connect to ``ws://HOST:PORT`` (Foxglove WebSocket) and import
``docs/foxglove-layout.json``.

Every message is JSON with the JSON Schema of :data:`agents.views.scene.SCHEMAS`, the same schemas
the supervisor records, so the layout shows a recorded run the same way.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import IO, Any

from agents.core.command import EXIT_USAGE
from agents.core.flags import port as port_number
from agents.core.service import Service, run_service
from agents.views import scene
from agents.views.session import follow
from agents.views.target import Target, target_args, target_of
from agents.views.watch import FleetWatch
from transport.exceptions import TransportError

__all__ = ["DEFAULT_PORT", "PERIOD", "PERIOD_PER_ROBOT", "View", "ViewerError", "add_parser", "run",
           "run_view"]

_log = logging.getLogger(__name__)

#: The WebSocket port Foxglove expects by default.
DEFAULT_PORT = 8765
#: Seconds between two rounds of periodic messages (at least; a round costs about 0.35 ms of
#: CPU per robot, so a large fleet gets :data:`PERIOD_PER_ROBOT` s per robot).
PERIOD = 0.1
PERIOD_PER_ROBOT = 0.005


class ViewerError(RuntimeError):
    """The viewer cannot start (``foxglove-sdk`` missing, the port taken)."""


def _foxglove() -> Any:
    try:
        import foxglove
    except ImportError:
        raise ViewerError("clusterspace view needs the foxglove-sdk package: "
                          "pip install 'clusterspace[viz]'") from None
    return foxglove


class View(Service):
    """The Foxglove server of one fleet.

    Parameters
    ----------
    target : Target
        The fleet and how to join it.
    host : str
        Address the WebSocket server binds to (loopback by default).
    port : int
        Its port (0: any free port; the address is printed).
    out : text stream
        Where the address line goes.
    """

    name = "viewer"

    def __init__(self, target: Target, *, host: str = "127.0.0.1", port: int = DEFAULT_PORT,
                 out: IO[str] = sys.stdout) -> None:
        super().__init__()
        if not 0 <= port <= 65535:
            raise ViewerError(f"--port: expected 0..65535, got {port}")
        self.target = target
        self.host, self.port, self.out = host, port, out
        self.watch = FleetWatch(target.scenario)
        self._channels: dict[str, Any] = {}
        self._writer = scene.SceneWriter(self.watch, self._send)

    def _send(self, topic: str, msg: dict[str, Any], t: float) -> None:
        self._channels[topic].log(msg, log_time=int(t * 1e9))

    async def main(self) -> None:
        fox = _foxglove()
        ctx = fox.Context()
        self._channels = {t: fox.Channel(t, schema=scene.SCHEMAS[t], context=ctx)
                          for t in scene.TOPICS}
        try:
            server = fox.start_server(name=f"clusterspace {self.target.scenario.fleet}",
                                      host=self.host, port=self.port, context=ctx)
        except Exception as exc:
            raise ViewerError(f"cannot serve on {self.host}:{self.port}: {exc}") from exc
        try:
            print(f"[view] fleet {self.target.scenario.fleet}: Foxglove WebSocket at "
                  f"ws://{self.host}:{server.port} (layout: docs/foxglove-layout.json)",
                  file=self.out, flush=True)
            why = await follow(self.watch, self.target.settings, self.stop_event,
                               tick=self._writer.tick, name="viewer",
                               period=max(PERIOD, PERIOD_PER_ROBOT * self.watch.sc.n))
            print(f"[view] {why}", file=self.out, flush=True)
        except TransportError as exc:
            _log.error("viewer: cannot follow the fleet: %s", exc)
            self.exit_code = 1
        finally:
            server.stop()
            for ch in self._channels.values():
                ch.close()


def run_view(target: Target, *, host: str, port: int) -> int:
    """Run the viewer until Ctrl-C, SIGTERM or the fleet stops; its exit status."""
    return run_service(View(target, host=host, port=port))


def add_parser(sub: Any) -> None:
    """The ``clusterspace view`` subcommand."""
    p = sub.add_parser("view", help="serve a running fleet to Foxglove over WebSocket")
    target_args(p)
    p.add_argument("--port", type=port_number, default=DEFAULT_PORT,
                   help=f"WebSocket port (default {DEFAULT_PORT})")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on")
    p.set_defaults(run=run)


def run(ns: argparse.Namespace) -> int:
    """Serve the fleet the flags name until it stops."""
    try:
        return run_view(target_of(ns), host=ns.host, port=ns.port)
    except ViewerError as exc:
        print(f"clusterspace view: {exc}", file=sys.stderr)
        return EXIT_USAGE
