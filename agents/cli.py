"""The ``clusterspace`` command line: run, agent, controller, supervisor, inject, report,
simulate, router, keys, scenarios, view and top.

Every command that talks to a fleet takes the same Zenoh flags (``--connect``, ``--listen``,
``--mode``, ``--config``, ``--lease-ms``, ``--secure DIR``). Bad scenarios and bad arguments
exit with status 2 and a message naming the file, key or flag.

A secure session (``--secure DIR``, or ``[security] dir`` in the scenario) shows the
certificate of its command's identity: ``agent`` is ``robot<ID>``, ``controller``,
``supervisor`` and ``router`` are themselves, ``inject`` is the ``operator`` (who may put on
``inject`` only, for the supervisor to check) and anything else that only reads (``run``
following its fleet) is the read-only ``observer``. ``--identity`` overrides it.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from agents.runs.rundir import RunDirError
from agents.scenario.catalog import resolve_scenario, scenario_names
from agents.scenario.errors import ScenarioError
from agents.scenario.spec import Scenario
from cluster.exceptions import SpecificationError
from transport.config import (
    SessionSettings,
    add_session_args,
    settings_from_args,
    use_small_runtime,
)
from transport.exceptions import ConfigError
from transport.security import KeysError, robot_identity

__all__ = ["build_parser", "main"]

EXIT_USAGE = 2


def _scenario_arg(p: argparse.ArgumentParser, positional: bool = False) -> None:
    help_ = ("scenario: a .toml file, a shipped name (paper_chain, ...) or "
             "chain:N/star:N/potential:N")
    if positional:
        p.add_argument("scenario", help=help_)
    else:
        p.add_argument("--scenario", required=True, help=help_)


def _fleet_args(p: argparse.ArgumentParser) -> None:
    """Topology choice and session flags of a whole fleet (``run``, ``fleet start``)."""
    from agents.fleet.topology import ROUTER_THRESHOLD

    top = p.add_mutually_exclusive_group()
    top.add_argument("--router", dest="topology", action="store_const", const="router",
                     help="start a Zenoh router and make every process its client (the "
                          f"default above {ROUTER_THRESHOLD} robots)")
    top.add_argument("--peer", dest="topology", action="store_const", const="peer",
                     help="embedded peer mesh seeded by the supervisor, however many robots")
    p.set_defaults(topology="auto")
    add_session_args(p)
    p.add_argument("--secure-keys", dest="secure", action="store_const", const=_AUTO_KEYS,
                   help=argparse.SUPPRESS)
    p.set_defaults(lease_ms=None)  # None: the scenario's lease
    p.add_argument("--view", action="store_true",
                   help="also start the Foxglove viewer (clusterspace view), stopped with the "
                        "fleet")
    p.add_argument("--view-port", type=_port, default=None, metavar="PORT",
                   help="the viewer's WebSocket port (default 8765; implies --view)")


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number, got {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port in 0..65535, got {port}")
    return port


def _view_port(ns: argparse.Namespace) -> int | None:
    """The viewer port of ``run --view`` / ``fleet start --view``, or None for no viewer."""
    from agents.views.foxglove import DEFAULT_PORT

    if ns.view_port is not None:
        return int(ns.view_port)
    return DEFAULT_PORT if ns.view else None


def _watch_args(p: argparse.ArgumentParser) -> None:
    """What ``view`` and ``top`` take: the fleet to join and session flags."""
    p.add_argument("target", nargs="?", default=None,
                   help="run folder (default runs/current) or scenario of a running fleet")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"),
                   help="where to look for the scenario's running fleet")
    add_session_args(p)


#: ``run --secure`` / ``fleet start --secure`` without DIR: throw-away keys in the run folder.
_AUTO_KEYS = Path("<throw-away keys>")


def _secure_arg(argv: list[str]) -> list[str]:
    """``--secure`` without a DIR on a fleet command becomes ``--secure-keys`` (issue
    throw-away keys into the run folder)."""
    out = list(argv)
    if out[:1] != ["run"] and out[:2] != ["fleet", "start"]:
        return out
    for k, arg in enumerate(out):
        if arg == "--secure" and (k + 1 == len(out) or out[k + 1].startswith("-")):
            out[k] = "--secure-keys"
    return out


def _with_scenario_security(ns: argparse.Namespace, sc: Scenario) -> None:
    """``[security] dir`` of the scenario, unless ``--secure`` was given."""
    if getattr(ns, "secure", None) is None and sc.security_dir is not None:
        ns.secure = sc.security_dir


def _fleet_settings(ns: argparse.Namespace, sc: Scenario) -> SessionSettings:
    from agents.fleet.control import PENDING_KEYS

    if ns.lease_ms is None:
        ns.lease_ms = sc.lease_ms
    _with_scenario_security(ns, sc)
    if ns.secure == _AUTO_KEYS:
        ns.secure = PENDING_KEYS
    if ns.secure is not None and ns.mode is None:
        ns.mode = "client" if ns.connect else "router"  # router: the one the fleet starts
    return settings_from_args(ns)


def _own_settings(ns: argparse.Namespace, identity: str, sc: Scenario | None = None,
                  ) -> SessionSettings:
    """One process's settings; a secure session shows ``identity``'s certificate unless
    ``--identity`` names another."""
    if sc is not None:
        _with_scenario_security(ns, sc)
    settings = settings_from_args(ns)
    if settings.secure is not None and settings.identity is None:
        settings = replace(settings, identity=identity)
    return settings


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    # (no docstrings in an agent forked by the fork server, which runs python -OO)
    ap = argparse.ArgumentParser(prog="clusterspace",
                                 description=(__doc__ or "clusterspace").split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="run a whole fleet on this machine and write its report")
    _scenario_arg(p, positional=True)
    p.add_argument("--duration", type=float, help="seconds after the trajectory start")
    p.add_argument("--control", choices=["periodic", "event"], help="agents' control mode")
    p.add_argument("--runs-dir", type=Path, default=Path("runs"), help="where run folders go")
    p.add_argument("--link-delay", default="0", help="delay on received states, e.g. 20ms")
    p.add_argument("--link-loss", type=float, default=0.0, help="share of received states lost")
    p.add_argument("--quiet", action="store_true", help="print only the end of the run")
    _fleet_args(p)

    p = sub.add_parser("agent", help="run one robot agent")
    _scenario_arg(p)
    p.add_argument("--id", type=int, required=True, help="robot id")
    p.add_argument("--control", choices=["periodic", "event"])
    p.add_argument("--rate", type=float, help="control rate (Hz)")
    p.add_argument("--link-delay", default="0", help="delay on received states, e.g. 20ms")
    p.add_argument("--link-loss", type=float, default=0.0, help="share of received states lost")
    p.add_argument("--rejoin", action="store_true",
                   help="restarted into a running fleet: take its place, then rejoin")
    timing = p.add_mutually_exclusive_group()
    timing.add_argument("--phase-lock", dest="timing", action="store_const", const="locked",
                        help="periodic followers tick just after their leader's state is due "
                             "(the default)")
    timing.add_argument("--free-run", dest="timing", action="store_const", const="free",
                        help="periodic followers run their own free-running loop")
    p.set_defaults(timing="locked")
    add_session_args(p)

    p = sub.add_parser("ros2-sim-robot", help="a stand-in ROS 2 robot (rmw_zenoh wire format: "
                       "cmd_vel in, odom out at 50 Hz)")
    from agents.bases.standin import add_standin_args

    add_standin_args(p)
    add_session_args(p)

    p = sub.add_parser("controller", help="run the centralized cluster controller")
    _scenario_arg(p)
    p.add_argument("--rate", type=float, help="control rate (Hz)")
    add_session_args(p)

    p = sub.add_parser("supervisor", help="run the supervisor (trajectory, recording, report)")
    _scenario_arg(p)
    p.add_argument("--run-dir", type=Path, required=True)
    p.add_argument("--duration", type=float, help="seconds after the start; 0 = until stopped")
    p.add_argument("--start-timeout", type=float, default=30.0,
                   help="longest wait for the whole fleet before starting anyway (s)")
    p.add_argument("--adopt-wait", type=float, default=2.5,
                   help="how long to listen for a trajectory the fleet already runs (s)")
    p.add_argument("--lead-in", type=float, default=1.0,
                   help="seconds between announcing the trajectory and its start")
    p.add_argument("--no-report", action="store_true")
    add_session_args(p)

    p = sub.add_parser("inject", help="change the trajectory or shape of a running fleet")
    _scenario_arg(p)
    p.add_argument("what", choices=["trajectory", "shape"])
    p.add_argument("values", nargs="+", help="KEY=VALUE pairs (trajectory: type=line speed=0.2;"
                                             " shape: d2=3.0)")
    p.add_argument("--ramp", type=float, default=0.0, help="seconds over which a shape changes")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the answer")
    add_session_args(p)

    p = sub.add_parser("report", help="rebuild a run's report from its recording")
    p.add_argument("run_dir", type=Path)

    p = sub.add_parser("simulate", help="reference simulator (zero delay): plots and errors")
    _scenario_arg(p, positional=True)
    p.add_argument("--out", type=Path, default=Path("runs/reference"))
    p.add_argument("--model", choices=["holonomic", "diffdrive"])
    p.add_argument("--duration", type=float)

    p = sub.add_parser("router", help="run a Zenoh router for fleets across machines")
    add_session_args(p)

    p = sub.add_parser("keys", help="issue a fleet's CA and certificates (for --secure)")
    _scenario_arg(p, positional=True)
    p.add_argument("--out", type=Path, required=True, help="keys folder to write")
    p.add_argument("--force", action="store_true", help="replace existing files")
    p.add_argument("--robot", type=int, action="append", metavar="ID",
                   help="issue only a certificate for robot ID from the CA in --out "
                        "(repeatable)")
    p.add_argument("--rules", action="store_true",
                   help="write only the router's configuration with the scenario's access "
                        "rules (access.json5; replaced, it holds no secret)")
    p.add_argument("--days", type=int, default=365, help="validity in days (default 365)")
    p.add_argument("--router-host", action="append", default=[], metavar="HOST",
                   help="another name or address the router is reached at (a SAN of its "
                        "certificate; localhost, 127.0.0.1 and ::1 always are)")

    sub.add_parser("scenarios", help="list and check the shipped scenarios")

    from agents.fleet.drill import add_parser as add_hosts_parser

    add_hosts_parser(sub)
    p = sub.add_parser("view", help="serve a running fleet to Foxglove over WebSocket")
    _watch_args(p)
    p.add_argument("--port", type=_port, default=8765, help="WebSocket port (default 8765)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on")

    p = sub.add_parser("top", help="a running fleet as a table in the terminal")
    _watch_args(p)

    p = sub.add_parser("fleet", help="drive a background fleet (used by launch_scripts/)")
    fsub = p.add_subparsers(dest="action", required=True)
    f = fsub.add_parser("start", help="start supervisor, controller and agents in the background")
    _scenario_arg(f, positional=True)
    f.add_argument("--runs-dir", type=Path, default=Path("runs"))
    f.add_argument("--control", choices=["periodic", "event"])
    f.add_argument("--link-delay", default="0")
    f.add_argument("--link-loss", type=float, default=0.0)
    _fleet_args(f)
    for action, text in (("kill", "send a signal to one process"),
                         ("restart", "start a killed process again"),
                         ("stop", "stop the fleet; the supervisor writes the report")):
        f = fsub.add_parser(action, help=text)
        f.add_argument("--run-dir", type=Path, default=Path("runs/current"))
        if action != "stop":
            f.add_argument("who", help="robot id, agent<ID>, controller, supervisor or router")
        if action == "kill":
            f.add_argument("signal", nargs="?", default="KILL", help="KILL, STOP, TERM, CONT")
    return ap


def _link(ns: argparse.Namespace) -> Any:
    from agents.robot.link import LinkImpairment, parse_duration

    try:
        return LinkImpairment(delay=parse_duration(ns.link_delay), loss=ns.link_loss)
    except ValueError as exc:
        raise ScenarioError(f"--link-delay/--link-loss: {exc}") from None


def _parse_values(pairs: list[str]) -> dict[str, Any]:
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


def _cmd_inject(ns: argparse.Namespace, sc: Scenario, settings: SessionSettings) -> int:
    from transport.bridge import Node
    from transport.codec import Event, Shape, Trajectory, decode, encode
    from transport.keys import FleetKeys

    values = _parse_values(ns.values)
    msg: Trajectory | Shape
    if ns.what == "trajectory":
        from cluster.trajectory import check_speed, trajectory_from_spec

        try:
            traj = trajectory_from_spec({"x0": 0.0, "y0": 0.0, **values}
                                        if values.get("type") in ("sine", "line", "still")
                                        else values, "inject trajectory")
            check_speed(traj, sc.limits.v_max, "inject trajectory")
        except SpecificationError as exc:
            print(f"clusterspace inject: refused: {exc}", file=sys.stderr)
            return EXIT_USAGE
        msg = Trajectory(rev=0, t0=time.time(), spec=values)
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
            try:
                ev = decode(payload, Event)
            except ValueError:
                return
            if ev.what in ("inject_accepted", "inject_refused") and not answer.done():
                answer.set_result(ev)

        async with Node(settings, name="inject") as node:
            node.subscribe(keys.events, on_event)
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


def _cmd_simulate(ns: argparse.Namespace, sc: Scenario) -> int:
    from agents.runs.plots import plot_reference
    from cluster.simulator import simulate

    model = ns.model or sc.model
    duration = ns.duration or sc.duration
    res = simulate(sc.definition, sc.trajectory, sc.shape, sc.initial, duration=duration,
                   model=model, gains=sc.gains, limits=sc.limits, lookahead=sc.lookahead,
                   mode="centralized" if sc.centralized else "auto",
                   control_period=1.0 / sc.rate, knowledge=sc.knowledge)
    ns.out.mkdir(parents=True, exist_ok=True)
    png = plot_reference(res, sc, ns.out / f"{sc.name}-{model}.png")
    after = min(20.0, 0.3 * duration)
    print(f"{sc.name} ({model}): worst formation error after {after:g} s: "
          f"{res.settled_error(after) * 100:.2f} cm; plot: {png}")
    return 0


def _cmd_keys(ns: argparse.Namespace, sc: Scenario) -> int:
    from agents.fleet.certs import issue_fleet, issue_robot, scenario_access
    from transport.security import ACCESS_FILE, router_config, write_router_config

    rules = ns.out / ACCESS_FILE
    if ns.rules:
        write_router_config(rules, router_config(scenario_access(sc)))
        print(f"access rules of {sc.name} written to {rules}")
        return 0
    if ns.robot:
        written = []
        for rid in ns.robot:
            written += issue_robot(ns.out, rid, sc.fleet, force=ns.force, days=ns.days)
            if rid not in sc.ids:
                print(f"note: robot {rid} is not in {sc.source}'s robots.ids: the router's "
                      "rules grant it nothing until the scenario lists it", file=sys.stderr)
        print(f"issued {', '.join(str(p) for p in written)}; regenerate the router's rules "
              f"with `clusterspace keys {ns.scenario} --out {ns.out} --rules`")
        return 0
    if rules.exists() and not ns.force:
        raise KeysError(f"{rules} exists; nothing was written (use --force to replace)")
    written = issue_fleet(sc, ns.out, force=ns.force, days=ns.days,
                          router_hosts=ns.router_host)
    write_router_config(rules, router_config(scenario_access(sc)))
    print(f"fleet CA and {len(written) // 2 - 1} identities written to {ns.out}; router "
          f"rules in {rules}")
    return 0


def _cmd_router(settings: SessionSettings) -> int:
    from agents.core.service import Service, run_service
    from transport.bridge import Node

    if settings.secure is not None and (
            settings.config_file is None
            or "access_control" not in settings.config_file.read_text(encoding="utf-8")):
        print("clusterspace router: warning: --secure without access rules (--config "
              "DIR/access.json5 from `clusterspace keys`): any certificate of the CA may put "
              "and subscribe anything", file=sys.stderr)

    class Router(Service):
        name = "router"

        async def main(self) -> None:
            async with Node(replace(settings, mode="router"), name="router") as node:
                print(f"zenoh router {node.zid} listening on {list(settings.listen)}",
                      flush=True)
                await self.wait_stopped()

    return run_service(Router())


def _cmd_fleet(ns: argparse.Namespace) -> int:
    from agents.fleet import control as fleetctl
    from agents.runs.rundir import REPORT_MD, RunDirError, read_pids

    try:
        if ns.action == "start":
            sc = resolve_scenario(ns.scenario)
            link = _link(ns)
            extra = (["--link-delay", ns.link_delay, "--link-loss", str(ns.link_loss)]
                     if link.delay or link.loss else [])
            view_port = _view_port(ns)
            run_dir = fleetctl.start_background(ns.scenario, sc, ns.runs_dir,
                                                control_mode=ns.control, agent_args=extra,
                                                settings=_fleet_settings(ns, sc),
                                                topology=ns.topology, view_port=view_port)
            rec = read_pids(run_dir)
            print(f"topology: {rec.topology} ({rec.topology_reason})\n"
                  f"join this fleet with: {' '.join(rec.join)}", file=sys.stderr)
            if view_port is not None:
                from agents.fleet.run import viewer_line

                print(viewer_line(view_port, run_dir), file=sys.stderr)
            print(run_dir)
            return 0
        run_dir = ns.run_dir.resolve()
        if ns.action == "kill":
            fault = fleetctl.kill_process(run_dir, ns.who, ns.signal)
            print(f"sent SIG{fault.signal} to {fault.process} (pid {fault.pid})")
            return 0
        if ns.action == "restart":
            pid = fleetctl.restart_process(run_dir, ns.who)
            print(f"restarted {ns.who} (pid {pid})")
            return 0
        for name, ex in fleetctl.stop_background(run_dir).items():
            code = "" if ex.code is None else f" (status {ex.code})"
            print(f"{name}: {ex.outcome}{code}")
    except (fleetctl.FleetError, RunDirError) as exc:
        print(f"clusterspace fleet {ns.action}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    report = run_dir / REPORT_MD
    print(f"report: {report}" if report.exists() else f"no report in {run_dir}")
    return 0


def _cmd_watch(ns: argparse.Namespace) -> int:
    """``view`` and ``top``: find the fleet, then serve it or draw it."""
    from agents.views.target import resolve_target

    target = resolve_target(ns.target, settings_from_args(ns), user_connects=bool(ns.connect),
                            runs_dir=ns.runs_dir)
    if ns.command == "top":
        from agents.views.top import run_top

        return run_top(target)
    from agents.views.foxglove import ViewerError, run_view

    try:
        return run_view(target, host=ns.host, port=ns.port)
    except ViewerError as exc:
        print(f"clusterspace view: {exc}", file=sys.stderr)
        return EXIT_USAGE


def _dispatch(ns: argparse.Namespace) -> int:
    cmd = ns.command
    if cmd == "scenarios":
        for name in scenario_names():
            sc = resolve_scenario(name)
            kind = "centralized" if sc.centralized else "distributed"
            print(f"{name:28s} {type(sc.definition).__name__:18s} {sc.n} robots, {kind}: "
                  f"{sc.description}")
        return 0
    if cmd == "report":
        from agents.runs.report import write_report

        rep = write_report(ns.run_dir)
        print(f"report written to {ns.run_dir / 'report.md'} "
              f"({len(rep['robots'])} robots, {len(rep['events'])} events)")
        return 0
    if cmd == "router":
        if ns.mode is None and ns.secure is not None:
            ns.mode = "router"
        return _cmd_router(_own_settings(ns, "router"))
    if cmd == "fleet":
        return _cmd_fleet(ns)
    if cmd == "hosts":
        from agents.fleet.drill import main as hosts_main

        return hosts_main(ns)
    if cmd in ("view", "top"):
        return _cmd_watch(ns)
    if cmd == "ros2-sim-robot":
        from agents.bases.standin import run_standin

        return run_standin(ns, settings_from_args(ns))
    sc = resolve_scenario(ns.scenario)
    if cmd == "keys":
        return _cmd_keys(ns, sc)
    if cmd == "run":
        from agents.fleet.run import run_fleet

        link = _link(ns)
        extra = []
        if link.delay or link.loss:
            extra = ["--link-delay", ns.link_delay, "--link-loss", str(ns.link_loss)]
        from agents.fleet.control import FleetError

        try:
            code, _ = run_fleet(ns.scenario, sc, ns.runs_dir, duration=ns.duration,
                                control_mode=ns.control, agent_args=extra,
                                settings=_fleet_settings(ns, sc), topology=ns.topology,
                                quiet=ns.quiet, view_port=_view_port(ns))
        except FleetError as exc:
            print(f"clusterspace run: {exc}", file=sys.stderr)
            return 1
        return code
    if cmd == "simulate":
        return _cmd_simulate(ns, sc)
    own = {"agent": robot_identity(ns.id) if cmd == "agent" and ns.id >= 0 else "observer",
           "controller": "controller", "supervisor": "supervisor", "inject": "operator"}
    settings = _own_settings(ns, own.get(cmd, "observer"), sc)
    if cmd == "agent":
        from agents.core.service import run_service
        from agents.robot.agent import RobotAgent

        sc.index_of(ns.id)
        use_small_runtime()  # a robot is a small process (before its session opens)
        return run_service(RobotAgent(sc, ns.id, settings, control_mode=ns.control,
                                      rate=ns.rate, link=_link(ns), rejoin=ns.rejoin,
                                      timing=ns.timing), fast_exit=True)
    if cmd == "controller":
        from agents.controller import ClusterController
        from agents.core.service import run_service

        if not sc.centralized:
            raise ScenarioError(f"{sc.source}: {type(sc.definition).__name__} runs distributed; "
                                "it has no central controller")
        return run_service(ClusterController(sc, settings, rate=ns.rate), fast_exit=True)
    if cmd == "supervisor":
        from agents.core.service import run_service
        from agents.supervisor import Supervisor

        return run_service(Supervisor(sc, settings, ns.run_dir, duration=ns.duration,
                                      start_timeout=ns.start_timeout,
                                      adopt_wait=ns.adopt_wait, lead_in=ns.lead_in,
                                      write_report=not ns.no_report, scenario_ref=ns.scenario))
    if cmd == "inject":
        return _cmd_inject(ns, sc, settings)
    raise AssertionError(cmd)  # pragma: no cover - argparse restricts the choices


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``clusterspace`` command."""
    ns = build_parser().parse_args(_secure_arg(sys.argv[1:] if argv is None else argv))
    try:
        return _dispatch(ns)
    except (ScenarioError, ConfigError, FileNotFoundError, KeysError, RunDirError) as exc:
        print(f"clusterspace {ns.command}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except SpecificationError as exc:
        print(f"clusterspace {ns.command}: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
