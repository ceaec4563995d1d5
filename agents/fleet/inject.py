"""``clusterspace inject``: ask a running fleet's supervisor to change its trajectory or shape,
and wait for its answer."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from typing import Any

from agents.core.command import EXIT_USAGE
from agents.core.flags import own_settings, scenario_arg
from agents.scenario.catalog import resolve_scenario
from agents.scenario.errors import ScenarioError
from cluster.exceptions import SpecificationError
from cluster.trajectory import check_speed, trajectory_from_spec
from transport.bridge import Node
from transport.codec import encode
from transport.events import decode_event
from transport.flags import add_session_args
from transport.keys import FleetKeys
from transport.messages import Event, Shape, TrajectoryMsg

__all__ = ["add_parser", "parse_values", "run"]


def add_parser(sub: Any) -> None:
    """The ``clusterspace inject`` subcommand."""
    p = sub.add_parser("inject", help="change the trajectory or shape of a running fleet")
    scenario_arg(p)
    p.add_argument("what", choices=["trajectory", "shape"])
    p.add_argument("values", nargs="+", help="KEY=VALUE pairs (trajectory: type=line speed=0.2;"
                                             " shape: d2=3.0)")
    p.add_argument("--ramp", type=float, default=0.0, help="seconds over which a shape changes")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the answer")
    add_session_args(p)
    p.set_defaults(run=run)


def parse_values(pairs: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` arguments as a map; a VALUE that is JSON is decoded, else kept as text.

    Raises
    ------
    ScenarioError
        Naming the argument that is not ``KEY=VALUE``.
    """
    out: dict[str, Any] = {}
    for item in pairs:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ScenarioError(f"inject: expected KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return out


def run(ns: argparse.Namespace) -> int:
    """Publish the change until the supervisor accepts or refuses it, or the timeout ends."""
    sc = resolve_scenario(ns.scenario)
    settings = own_settings(ns, "operator", sc)
    values = parse_values(ns.values)
    msg: TrajectoryMsg | Shape
    if ns.what == "trajectory":
        try:
            traj = trajectory_from_spec({"x0": 0.0, "y0": 0.0, **values}
                                        if values.get("type") in ("sine", "line", "still")
                                        else values, "inject trajectory")
            check_speed(traj, sc.limits.v_max, "inject trajectory")
        except SpecificationError as exc:
            print(f"clusterspace inject: refused: {exc}", file=sys.stderr)
            return EXIT_USAGE
        msg = TrajectoryMsg(rev=0, t0=time.time(), spec=values)
    else:
        bad = [k for k, v in values.items()
               if isinstance(v, bool) or not isinstance(v, int | float)]
        if bad:
            print(f"clusterspace inject: shape values must be numbers: {bad}", file=sys.stderr)
            return EXIT_USAGE
        msg = Shape(rev=0, t=time.time(), values={k: float(v) for k, v in values.items()},
                    ramp=ns.ramp)
    keys = FleetKeys(sc.fleet)

    async def go() -> int:
        answer: asyncio.Future[Event] = asyncio.get_running_loop().create_future()

        def on_event(key: str, payload: bytes, t: float) -> None:
            try:  # the supervisor's answer, on its own key
                ev, _ = decode_event(keys, key, payload)
            except ValueError:
                return
            if ev.what in ("inject_accepted", "inject_refused") and not answer.done():
                answer.set_result(ev)

        async with Node(settings, name="inject") as node:
            node.subscribe(keys.supervisor_events, on_event)
            deadline = time.monotonic() + ns.timeout
            while time.monotonic() < deadline and not answer.done():
                node.publish(keys.inject, encode(msg))
                try:
                    await asyncio.wait_for(asyncio.shield(answer), timeout=0.5)
                except TimeoutError:
                    continue
            if not answer.done():
                print("clusterspace inject: no answer from a supervisor", file=sys.stderr)
                return 1
            ev = answer.result()
            print(f"{ev.what}: {json.dumps(ev.detail)}")
            return 0 if ev.what == "inject_accepted" else EXIT_USAGE

    return asyncio.run(go())
