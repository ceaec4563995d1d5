"""The supervisor: starts the trajectory, takes injections at run time, watches liveliness,
records every message of the fleet into an MCAP file, and writes the run's report at the end.

The fleet does not depend on it: agents keep their last trajectory and formation when the
supervisor is gone, and a restarted supervisor adopts the trajectory the fleet is running
(agents report it in their periodic ``stats`` events) instead of starting a new one.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import sys
import time
from collections.abc import Coroutine
from pathlib import Path
from typing import Any, TextIO

from agents.core.flags import own_settings, scenario_arg
from agents.core.fleetservice import FleetService
from agents.core.probes import ProbeBook
from agents.core.service import run_service
from agents.runs.markers import mark_ready
from agents.runs.recorder import Recorder
from agents.runs.report import write_report
from agents.runs.rundir import recording_path
from agents.runs.topics import (
    LIVELINESS_SCHEMA,
    LIVELINESS_TOPIC,
    REJECTED_SCHEMA,
    REJECTED_TOPIC,
    SUPERVISOR_SCHEMA,
    SUPERVISOR_TOPIC,
)
from agents.scenario.catalog import resolve_scenario
from agents.scenario.spec import Scenario
from agents.views.events import watched
from agents.views.scene import SCHEMAS, SceneWriter
from agents.views.watch import FleetWatch
from cluster.exceptions import SpecificationError
from cluster.trajectory import check_speed, trajectory_from_spec
from transport.bridge import Node
from transport.codec import decode, decode_state, encode
from transport.config import SessionSettings
from transport.events import decode_event
from transport.exceptions import MessageError
from transport.flags import add_session_args
from transport.jsonform import json_schema, to_jsonable
from transport.messages import KINDS, Event, Shape, TrajectoryMsg

__all__ = ["Supervisor", "add_parser", "run"]

_log = logging.getLogger(__name__)

#: Seconds between two deliveries of the fleet's states to the recording (each keeps its
#: receive time): one period of a 20 Hz stream, so the loop is not woken per state
#: (BENCHMARKS.md has what a wake-up per state costs a recorded chain's hops).
STATE_BATCH = 0.05

#: The supervisor's GIL switch interval (s; Python's is 0.005): Zenoh's thread needs it per state.
SWITCH_INTERVAL = 0.0005

#: How many of the latest events the supervisor remembers, to record an event sent again
#: after a partition only once.
EVENTS_REMEMBERED = 4096

#: Seconds between two rounds of the recording's Foxglove channels (agents/views/scene.py), per
#: robot (a round costs about 0.35 ms of CPU per robot), and at least.
SCENE_PERIOD_PER_ROBOT = 0.01
SCENE_PERIOD_MIN = 0.2


class Supervisor(FleetService):
    """Supervisor process of one fleet.

    Parameters
    ----------
    scenario : Scenario
    settings : SessionSettings
    run_dir : Path
        Folder for ``recording.mcap`` and the report.
    duration : float, optional
        Seconds after the trajectory start at which the run is finished (0: until stopped).
        Default the scenario's duration.
    start_timeout : float
        Longest wait for every robot (and controller) to be alive before starting anyway.
    adopt_wait : float
        How long to listen for a trajectory the fleet already runs (a restarted supervisor
        adopts it) before starting a new one.
    lead_in : float
        Seconds between announcing the trajectory and its start time t0.
    write_report : bool
        Write ``report.json``/``report.md`` and plots when stopping.
    progress : TextIO or None
        Where progress lines go (stdout by default).
    scenario_ref : str
        How the scenario was named (recorded in the metadata; default its source).

    Attributes
    ----------
    watch : FleetWatch
        The fleet as the supervisor sees it: its roster holds each robot's newest state and
        liveness.
    """

    stats_period = None  # the supervisor reports in its recording, not in stats events

    def __init__(self, scenario: Scenario, settings: SessionSettings, run_dir: Path, *,
                 duration: float | None = None, start_timeout: float = 30.0,
                 lead_in: float = 1.0, adopt_wait: float = 2.5, write_report: bool = True,
                 progress: TextIO | None = sys.stdout, scenario_ref: str = "") -> None:
        super().__init__(scenario, settings, "supervisor")
        self.run_dir = Path(run_dir)
        self.duration = scenario.duration if duration is None else float(duration)
        self.start_timeout = start_timeout
        self.lead_in = lead_in
        self.adopt_wait = adopt_wait
        self.write_report = write_report
        self.progress = progress
        self.scenario_ref = scenario_ref or scenario.source
        self.controller_alive = False
        self.messages = 0
        self.recorder: Recorder | None = None
        self.finished = False
        self._adopt: asyncio.Event | None = None
        self.probes = ProbeBook()  # the pings sent, and which sender answered each
        #: the latest events recorded, by (key, sender's time, what): one sent again is not
        #: recorded twice
        self._events_seen: dict[tuple[str, float, str], None] = {}
        self._channels: set[tuple[str, str]] = set()  # (topic, schema) registered
        # the fleet as the supervisor sees it (its roster: each robot's newest state and
        # liveness), and the recording's Foxglove channels made from it (agents/views/scene.py)
        self.watch = FleetWatch(scenario)
        self.watch.track, self.watch.shape = self.track, self.shape
        self._scene = SceneWriter(self.watch, self._record_scene)

    # ------------------------------------------------------------------------- recording
    def _record(self, topic: str, schema: str, js: dict[str, Any], obj: dict[str, Any],
                log_time: float, publish_time: float | None = None) -> None:
        if self.recorder is None:
            return
        if (topic, schema) not in self._channels:  # (a schema is dumped once, not per message)
            self.recorder.add_channel(topic, schema, js)
            self._channels.add((topic, schema))
        self.recorder.write(topic, obj, log_time=log_time, publish_time=publish_time)

    def _record_scene(self, topic: str, obj: dict[str, Any], t: float) -> None:
        schema = SCHEMAS[topic]
        self._record(topic, schema["title"], schema, obj, t)

    def _note(self, what: str, detail: dict[str, Any]) -> None:
        """Record (and print) a supervisor event."""
        now = time.time()
        self._record(SUPERVISOR_TOPIC, "clusterspace.SupervisorEvent", SUPERVISOR_SCHEMA,
                     {"what": what, "detail": {"t": now, **detail}}, now)
        self._say(f"{what} {json.dumps(detail, default=str)}")

    def _say(self, line: str) -> None:
        if self.progress is not None:
            t0 = self.track.t0
            t = "" if t0 is None else f" t={time.time() - t0:+7.1f}s"
            print(f"[supervisor{t}] {line}", file=self.progress, flush=True)

    def _on_any(self, key: str, payload: bytes, t_recv: float) -> None:
        self.messages += 1
        if key.endswith("/alive"):
            return
        try:
            # an event is its key's sender's: its robot field must be the key's (rejected and
            # counted if not), a pong counts once per ping it answers; a state key only states
            msg = (decode_event(self.keys, key, payload)[0] if key.endswith("/events")
                   else decode_state(payload) if key.endswith("/state") else decode(payload))
            if isinstance(msg, Event) and msg.what == "pong":
                why = self.probes.answer(key, msg.detail.get("t1"), t_recv)
                if why:
                    raise MessageError("value", "detail.t1", f"pong: {why}")
        except MessageError as exc:
            self.rejects.add(exc.reason)
            self._record(REJECTED_TOPIC, "clusterspace.Rejected", REJECTED_SCHEMA,
                         {"key": key, "reason": exc.reason, "detail": str(exc)[:200],
                          "size": len(payload)}, t_recv)
            return
        if isinstance(msg, Event) and not self._first_time(key, msg):
            return  # sent again after a partition, and it got through the first time too
        kind, pub = type(msg), getattr(msg, "t", None)
        name = f"clusterspace.{kind.__name__}"
        self._record(key, name, {} if (key, name) in self._channels else json_schema(kind),
                     to_jsonable(msg), t_recv, pub if isinstance(pub, float) else None)
        if isinstance(msg, Event):
            self.watch.take_event(msg)
            if msg.what == "stats":
                self._maybe_adopt(msg)
            elif msg.robot is not None or key == self.keys.controller_events:
                shown = watched(msg)  # a robot's or the controller's repair, rejoin, halt...
                if shown is not None:
                    self._say(shown.text)
        elif key == self.keys.inject:
            self._on_inject(msg)

    def _first_time(self, key: str, ev: Event) -> bool:
        """Whether event ``ev`` on ``key`` is new: a robot back from a partition sends again
        what it said while it was cut off (its own time ``t`` and all), and some of it may
        have come through the first time."""
        mark = (key, ev.t, ev.what)
        if mark in self._events_seen:
            return False
        self._events_seen[mark] = None
        if len(self._events_seen) > EVENTS_REMEMBERED:
            del self._events_seen[next(iter(self._events_seen))]
        return True

    def _on_state(self, key: str, payload: bytes, t_recv: float) -> None:
        """Every state, on Zenoh's thread holding the node's lock: into the roster, or dropped
        under the ordering rule as the robots drop it (the recording's own copy of the states
        comes in batches through :meth:`_on_any`, which may drop some under a flood)."""
        try:
            msg = decode_state(payload, rid=self.keys.robot_id_from_key(key))
        except MessageError:
            return  # counted and recorded by _on_any
        self.watch.take_state(msg, t_recv)

    def _on_alive(self, key: str, alive: bool, t: float) -> None:
        self.watch.on_alive(key, alive, t)
        rid = self.keys.robot_id_from_key(key)
        if key == self.keys.controller_alive:
            self.controller_alive = alive
        self._record(LIVELINESS_TOPIC, "clusterspace.Liveliness", LIVELINESS_SCHEMA,
                     {"key": key, "robot": rid, "alive": alive, "t": t}, t)
        who = f"robot {rid}" if rid is not None else key.rsplit("/", 2)[-2]
        self._say(f"{who} {'alive' if alive else 'LOST'}")

    # ---------------------------------------------------------------------- trajectory/shape
    def _maybe_adopt(self, ev: Event) -> None:
        """A restarted supervisor takes over the trajectory the fleet runs."""
        d = ev.detail
        rev, t0, spec = d.get("traj_rev"), d.get("traj_t0"), d.get("traj_spec")
        if not isinstance(rev, int) or rev <= self.track.rev or not isinstance(t0, float):
            return
        if not isinstance(spec, dict):
            return
        try:
            traj = trajectory_from_spec(spec)
        except SpecificationError:
            return
        first = not self.track.started
        self.track.set(traj, t0, rev)
        if first:
            self.shape.anchor(t0)
        self._note("adopted_trajectory", {"rev": rev, "t0": t0, "from_robot": ev.robot})
        if self._adopt is not None:
            self._adopt.set()

    def _publish_trajectory(self) -> None:
        msg = self.track.message()
        if self.node is not None and msg is not None:
            self.node.publish(self.keys.trajectory, encode(msg))

    def _on_inject(self, msg: object) -> None:
        now = time.time()
        if isinstance(msg, TrajectoryMsg):
            spec = dict(msg.spec)
            try:
                if spec.get("type") in ("sine", "line", "still") and self.track.started:
                    ref, _ = self.track.sample(now + self.lead_in)
                    spec.setdefault("x0", ref[0])
                    spec.setdefault("y0", ref[1])
                traj = trajectory_from_spec(spec, "injected trajectory")
                check_speed(traj, self.sc.limits.v_max, "injected trajectory")
            except SpecificationError as exc:
                self._refuse("trajectory", str(exc))
                return
            first = not self.track.started
            self.track.set(traj, now + self.lead_in, self.track.rev + 1)
            if first:
                self.shape.anchor(now + self.lead_in)
            self._publish_trajectory()
            self._accept("trajectory", {"rev": self.track.rev, "spec": self.track.spec})
        elif isinstance(msg, Shape):
            out = Shape(rev=self.shape.rev + 1, t=now, values=dict(msg.values), ramp=msg.ramp)
            try:
                self.shape.apply(out)
            except SpecificationError as exc:
                self._refuse("shape", str(exc))
                return
            if self.node is not None:
                self.node.publish(self.keys.shape, encode(out))
            self._accept("shape", {"rev": out.rev, "values": out.values, "ramp": out.ramp})
        else:
            self._refuse("unknown", f"cannot inject a {type(msg).__name__}")

    def _accept(self, what: str, detail: dict[str, Any]) -> None:
        self._publish_event("inject_accepted", {"what": what, **detail})

    def _refuse(self, what: str, reason: str) -> None:
        self._publish_event("inject_refused", {"what": what, "reason": reason})

    def _publish_event(self, what: str, detail: dict[str, Any]) -> None:
        self.event(what, detail)
        self._say(f"{what} {json.dumps(detail, default=str)}")

    # -------------------------------------------------------------------------------- run
    def formation_error(self) -> float | None:
        """Largest formation error (m) of the live robots heard from, or None.

        The same errors as the report's (:func:`agents.runs.metrics.formation_errors`), over
        the newest states of the watch's roster: None when no error is defined (no robot
        heard from, a definition other than lead-follower missing a robot, a singular shape).
        """
        self.watch.update_errors(time.time())
        errs = [v.error_m for v in self.watch.robots.values() if v.error_m is not None]
        return max(errs) if errs else None

    async def _start(self) -> None:
        """Wait for the fleet, then announce the trajectory (unless one is adopted)."""
        self._adopt = asyncio.Event()
        need_controller = self.sc.centralized
        deadline = time.monotonic() + self.start_timeout
        # a running fleet reports its trajectory within one stats period (2 s)
        adopt_wait = time.monotonic() + self.adopt_wait
        while not self.stopping:
            if self.track.started:
                return
            alive = self.watch.roster.alive
            ready = len(alive) == self.sc.n and (self.controller_alive or not need_controller)
            if ready and time.monotonic() >= min(adopt_wait, deadline):
                break
            if time.monotonic() >= deadline:
                self._note("start_timeout", {"alive": sorted(self.sc.ids[j] for j in alive),
                                             "controller": self.controller_alive})
                break
            if await self.sleep(0.05):
                return
        if not self.track.started and not self.stopping:
            t0 = time.time() + self.lead_in
            self.track.set(self.track.trajectory, t0, 1)
            self.shape.anchor(t0)
            self._publish_trajectory()
            self._note("trajectory_start", {"rev": 1, "t0": t0, "spec": self.track.spec})

    async def _ticker(self) -> None:
        await self._start()
        ticks = 0
        while not await self.sleep(1.0):
            ticks += 1
            self._publish_trajectory()
            if ticks % 2 == 1 and self.node is not None:  # clock probe every 2 s
                t1 = time.time()
                self.probes.sent(t1, t1)  # (pongs are taken on this loop too)
                self.node.publish(self.keys.clock, encode(
                    Event(t=t1, what="ping", robot=None, detail={"t1": t1})))
            # (the roster takes states on Zenoh's thread, holding the node's lock)
            with contextlib.nullcontext() if self.node is None else self.node.lock:
                err, rate = self.formation_error(), self.watch.rate_text(time.time())
            t = None if self.track.t0 is None else time.time() - self.track.t0
            self._say(f"alive {len(self.watch.roster.alive)}/{self.sc.n}  formation error max "
                      f"{'n/a' if err is None else f'{err * 100:.1f} cm'}  {rate}  "
                      f"messages {self.messages}  rejected {self.rejects.total}")
            if (self.duration > 0 and t is not None and t >= self.duration
                    and not self.finished):
                self.finished = True
                self._note("finished", {"duration": self.duration})
                self.event("finished", {"duration": self.duration})
                self._say("FINISHED")

    @property
    def token(self) -> str:
        return self.keys.supervisor_alive

    @property
    def events_key(self) -> str:
        return self.keys.supervisor_events

    def setup(self, node: Node) -> None:
        # states: each into the roster on Zenoh's thread first (the ordering rule sees each
        # before any is dropped, as a robot's does), then recorded in batches off any
        # control path, at most BATCH_DEPTH per key and batch (a flood costs bounded work);
        # commands: the newest per key, as the agents take them; the rest in order
        node.subscribe(self.keys.all_states, self._on_any, batch=STATE_BATCH, first=self._on_state)
        node.subscribe(self.keys.all_cmds, self._on_any, latest_only=True)
        for key in (self.keys.trajectory, self.keys.shape, *self.keys.event_keys,
                    self.keys.clock, self.keys.inject):
            node.subscribe(key, self._on_any)
        node.watch_liveliness(self.keys.all_alive, self._on_alive)
        node.watch_liveliness(self.keys.controller_alive, self._on_alive)
        mark_ready(self.run_dir)  # a large fleet's agents start now (agents.fleet.launch)

    def tasks(self) -> list[tuple[str, Coroutine[Any, Any, None]]]:
        return [("ticker", self._ticker()),
                ("scene", self.every(max(SCENE_PERIOD_MIN, SCENE_PERIOD_PER_ROBOT * self.sc.n),
                                     lambda: self._scene.tick(time.time())))]

    def finish(self) -> None:
        if self.node is not None:
            self.node.flush()  # the states of the last batch are recorded too
        self._scene.tick(time.time())  # the last round: no event since the last tick is lost
        self._note("stopped", {"reason": self.stop_reason})

    async def main(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        with Recorder(recording_path(self.run_dir), profile="clusterspace") as rec:
            self.recorder = rec
            rec.add_metadata("scenario", self._scenario_metadata())
            await super().main()
            self.recorder = None
        if self.write_report:
            try:
                write_report(self.run_dir, self.sc)
                self._say(f"report written to {self.run_dir / 'report.md'}")
            except Exception:
                _log.exception("supervisor: could not write the report")
                self.exit_code = 1

    def _scenario_metadata(self) -> dict[str, str]:
        text = ""
        src = Path(self.sc.source)
        if src.is_file():
            text = src.read_text(encoding="utf-8")
        return {"ref": self.scenario_ref, "source": self.sc.source, "toml": text,
                "fleet": self.sc.fleet, "kinds": ",".join(sorted(KINDS.values()))}


def add_parser(sub: Any) -> None:
    """The ``clusterspace supervisor`` subcommand."""
    p = sub.add_parser("supervisor", help="run the supervisor (trajectory, recording, report)")
    scenario_arg(p)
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
    p.set_defaults(run=run)


def run(ns: argparse.Namespace) -> int:
    """Run the supervisor of a fleet until its duration ends or it is stopped."""
    sc = resolve_scenario(ns.scenario)
    settings = own_settings(ns, "supervisor", sc)
    sys.setswitchinterval(SWITCH_INTERVAL)
    return run_service(Supervisor(sc, settings, ns.run_dir, duration=ns.duration,
                                  start_timeout=ns.start_timeout, adopt_wait=ns.adopt_wait,
                                  lead_in=ns.lead_in, write_report=not ns.no_report,
                                  scenario_ref=ns.scenario))
