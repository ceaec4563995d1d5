"""A fleet as Foxglove messages: poses, scene, graph, reference, per-robot plots and logs.

Pure functions from a :class:`agents.views.watch.FleetWatch` to JSON messages of Foxglove's
well-known schemas (``foxglove.FrameTransforms``, ``foxglove.SceneUpdate``, ``foxglove.Log``)
plus one schema of ours for plots (``clusterspace.RobotMetrics``). The live viewer
(:mod:`agents.views.foxglove`) serves them over Foxglove's WebSocket protocol and the
supervisor writes the same messages, with the same schemas, into the recording, so one
Foxglove layout (``docs/foxglove-layout.json``) shows a live fleet and a recorded run alike.

Topics (:data:`TOPICS`):

``/tf``
    ``foxglove.FrameTransforms``: frame ``robot<id>`` in ``world`` per robot heard from
    (x, y in m, heading as a rotation about z).
``/scene``
    ``foxglove.SceneUpdate``: each robot as an arrow in its frame with a label (id, role);
    a lost robot stays at its last pose, red, labelled LOST.
``/graph``
    ``foxglove.SceneUpdate``: one entity per edge ``edge-<leader>-<follower>`` (leader graph of
    a lead-follower fleet, neighbour graph of a potential field), a line coloured by the age
    its information carries (green 0 ms to red :data:`AGE_RED_MS`), red when an end is lost,
    purple when one is rejoining, cyan for an edge the repair made; its metadata has
    ``leader``, ``follower``, ``state`` and ``age_ms``.
``/reference``
    ``foxglove.SceneUpdate``: the reference trajectory (a line over the run so far and the
    next seconds) and the reference point now.
``/metrics``
    ``clusterspace.RobotMetrics``, one message per robot: ``robot``, ``formation_error_m``,
    ``info_age_ms``, ``hop_age_ms``, ``rate_hz`` (plot ``/metrics{robot==2}.hop_age_ms``).
``/log``
    ``foxglove.Log``: lost and rejoining robots, repairs, injections, refusals.

Units: metres, radians, milliseconds for ages; timestamps are ``{"sec", "nsec"}``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Final

from agents.views.events import WatchedEvent
from agents.views.watch import Edge, EdgeState, FleetWatch

__all__ = [
    "AGE_RED_MS",
    "GRAPH_TOPIC",
    "LOG_TOPIC",
    "METRICS_TOPIC",
    "REFERENCE_TOPIC",
    "SCENE_TOPIC",
    "SCHEMAS",
    "TF_TOPIC",
    "TOPICS",
    "WORLD",
    "SceneWriter",
    "age_color",
    "frame_of",
    "frames",
    "graph",
    "log",
    "metrics",
    "periodic",
    "reference",
    "robots",
    "stamp",
]

TF_TOPIC: Final = "/tf"
SCENE_TOPIC: Final = "/scene"
GRAPH_TOPIC: Final = "/graph"
REFERENCE_TOPIC: Final = "/reference"
METRICS_TOPIC: Final = "/metrics"
LOG_TOPIC: Final = "/log"
#: The fixed frame.
WORLD: Final = "world"
#: An edge whose information is this old (ms) or older is drawn red.
AGE_RED_MS: Final = 100.0
#: Seconds of reference trajectory drawn ahead of now.
_AHEAD_S: Final = 10.0
_REF_POINTS: Final = 200

Json = dict[str, Any]


# ------------------------------------------------------------------------------ schemas
def _obj(title: str | None, props: dict[str, Any]) -> Json:
    out: Json = {"type": "object", "properties": props}
    if title is not None:
        out = {"title": title, **out}
    return out


_NUM: Final[Json] = {"type": "number"}
_STR: Final[Json] = {"type": "string"}
_INT: Final[Json] = {"type": "integer"}
_BOOL: Final[Json] = {"type": "boolean"}
_TIME = _obj(None, {"sec": _INT, "nsec": _INT})
_VEC3 = _obj(None, {"x": _NUM, "y": _NUM, "z": _NUM})
_QUAT = _obj(None, {"x": _NUM, "y": _NUM, "z": _NUM, "w": _NUM})
_POSE = _obj(None, {"position": _VEC3, "orientation": _QUAT})
_COLOR = _obj(None, {"r": _NUM, "g": _NUM, "b": _NUM, "a": _NUM})


def _array(items: Json) -> Json:
    return {"type": "array", "items": items}


_FRAME_TRANSFORM = _obj("foxglove.FrameTransform", {
    "timestamp": _TIME, "parent_frame_id": _STR, "child_frame_id": _STR,
    "translation": _VEC3, "rotation": _QUAT})
_LINE = _obj("foxglove.LinePrimitive", {
    "type": {"type": "integer", "enum": [0, 1, 2], "description": "0 strip, 1 loop, 2 list"},
    "pose": _POSE, "thickness": _NUM, "scale_invariant": _BOOL, "points": _array(_VEC3),
    "color": _COLOR, "colors": _array(_COLOR), "indices": _array(_INT)})
_ARROW = _obj("foxglove.ArrowPrimitive", {
    "pose": _POSE, "shaft_length": _NUM, "shaft_diameter": _NUM, "head_length": _NUM,
    "head_diameter": _NUM, "color": _COLOR})
_SPHERE = _obj("foxglove.SpherePrimitive", {"pose": _POSE, "size": _VEC3, "color": _COLOR})
_TEXT = _obj("foxglove.TextPrimitive", {
    "pose": _POSE, "billboard": _BOOL, "font_size": _NUM, "scale_invariant": _BOOL,
    "color": _COLOR, "text": _STR})
_ENTITY = _obj("foxglove.SceneEntity", {
    "timestamp": _TIME, "frame_id": _STR, "id": _STR, "lifetime": _TIME,
    "frame_locked": _BOOL,
    "metadata": _array(_obj("foxglove.KeyValuePair", {"key": _STR, "value": _STR})),
    "arrows": _array(_ARROW), "cubes": _array(_obj(None, {})),
    "spheres": _array(_SPHERE), "cylinders": _array(_obj(None, {})),
    "lines": _array(_LINE), "triangles": _array(_obj(None, {})), "texts": _array(_TEXT),
    "models": _array(_obj(None, {}))})
_DELETION = _obj("foxglove.SceneEntityDeletion", {
    "timestamp": _TIME, "type": {"type": "integer", "enum": [0, 1]}, "id": _STR})

#: JSON Schema of each topic's messages; the ``title`` is the schema name.
SCHEMAS: Final[dict[str, Json]] = {
    TF_TOPIC: _obj("foxglove.FrameTransforms", {"transforms": _array(_FRAME_TRANSFORM)}),
    SCENE_TOPIC: _obj("foxglove.SceneUpdate", {"deletions": _array(_DELETION),
                                               "entities": _array(_ENTITY)}),
    METRICS_TOPIC: _obj("clusterspace.RobotMetrics", {
        "timestamp": _TIME, "robot": _INT,
        "formation_error_m": {"type": ["number", "null"]},
        "info_age_ms": {"type": ["number", "null"]},
        "hop_age_ms": {"type": ["number", "null"]},
        "rate_hz": _NUM, "liveness": _STR}),
    LOG_TOPIC: _obj("foxglove.Log", {
        "timestamp": _TIME,
        "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5],
                  "description": "1 debug, 2 info, 3 warning, 4 error, 5 fatal"},
        "message": _STR, "name": _STR, "file": _STR, "line": _INT}),
}
SCHEMAS[GRAPH_TOPIC] = SCHEMAS[SCENE_TOPIC]
SCHEMAS[REFERENCE_TOPIC] = SCHEMAS[SCENE_TOPIC]
#: Every topic, in a fixed order.
TOPICS: Final = (TF_TOPIC, SCENE_TOPIC, GRAPH_TOPIC, REFERENCE_TOPIC, METRICS_TOPIC, LOG_TOPIC)


# ------------------------------------------------------------------------------ helpers
def stamp(t: float) -> Json:
    """A Foxglove time ``{"sec", "nsec"}`` for ``t`` seconds since the epoch."""
    sec = math.floor(t)
    return {"sec": int(sec), "nsec": min(999_999_999, round((t - sec) * 1e9))}


def frame_of(rid: int) -> str:
    """The frame of robot ``rid``."""
    return f"robot{rid}"


def _yaw(th: float) -> Json:
    return {"x": 0.0, "y": 0.0, "z": math.sin(th / 2.0), "w": math.cos(th / 2.0)}


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, th: float = 0.0) -> Json:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": _yaw(th)}


def _color(r: float, g: float, b: float, a: float = 1.0) -> Json:
    return {"r": r, "g": g, "b": b, "a": a}


_RED = _color(0.9, 0.1, 0.1)
_PURPLE = _color(0.6, 0.2, 0.9)
_CYAN = _color(0.1, 0.8, 0.9)
_WHITE = _color(1.0, 1.0, 1.0)
_GREY = _color(0.6, 0.6, 0.6)
_ZERO_TIME: Final[Json] = {"sec": 0, "nsec": 0}


def age_color(age_ms: float | None) -> Json:
    """Green at 0 ms through yellow to red at :data:`AGE_RED_MS` and above; grey if unknown."""
    if age_ms is None or not math.isfinite(age_ms):
        return dict(_GREY)
    u = min(1.0, max(0.0, age_ms / AGE_RED_MS))
    return _color(min(1.0, 2.0 * u), min(1.0, 2.0 * (1.0 - u)), 0.1)


def _entity(t: float, frame: str, eid: str, **parts: Any) -> Json:
    return {"timestamp": stamp(t), "frame_id": frame, "id": eid, "lifetime": _ZERO_TIME,
            "frame_locked": frame != WORLD, "metadata": parts.pop("metadata", []),
            "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
            "triangles": [], "texts": [], "models": [], **parts}


def _text(text: str, color: Json, x: float = 0.0, y: float = 0.0, z: float = 0.3) -> Json:
    return {"pose": _pose(x, y, z), "billboard": True, "font_size": 14.0,
            "scale_invariant": True, "color": color, "text": text}


# ----------------------------------------------------------------------------- messages
def frames(watch: FleetWatch, now: float) -> Json:
    """``/tf``: every robot heard from, its frame in ``world``."""
    out = []
    for rid, v in watch.robots.items():
        if v.state is None:
            continue
        x, y, th = v.state.pose
        out.append({"timestamp": stamp(now), "parent_frame_id": WORLD,
                    "child_frame_id": frame_of(rid), "translation": {"x": x, "y": y, "z": 0.0},
                    "rotation": _yaw(th)})
    return {"transforms": out}


def robots(watch: FleetWatch, now: float) -> Json:
    """``/scene``: an arrow and a label per robot heard from (red and LOST when lost)."""
    ents = []
    for rid, v in watch.robots.items():
        if v.state is None:
            continue
        live = v.liveness(now)
        color = {"lost": _RED, "rejoining": _PURPLE, "silent": _GREY}.get(live, _CYAN)
        label = f"{rid} {v.role}" + ("" if live == "alive" else f" {live.upper()}")
        ents.append(_entity(now, frame_of(rid), f"robot-{rid}", arrows=[{
            "pose": _pose(), "shaft_length": 0.35, "shaft_diameter": 0.08,
            "head_length": 0.15, "head_diameter": 0.2, "color": color}],
            texts=[_text(label, color)],
            metadata=[{"key": "robot", "value": str(rid)}, {"key": "liveness", "value": live}]))
    return {"deletions": [], "entities": ents}


_EDGE_COLOR: dict[EdgeState, Json] = {"lost": _RED, "rejoining": _PURPLE, "repair": _CYAN}


def _edge_entity(watch: FleetWatch, e: Edge, now: float) -> Json | None:
    a, b = watch.robots[e.leader].state, watch.robots[e.follower].state
    if a is None or b is None:
        return None
    color = _EDGE_COLOR.get(e.state) or age_color(e.age_ms)
    mid_x, mid_y = (a.pose[0] + b.pose[0]) / 2.0, (a.pose[1] + b.pose[1]) / 2.0
    label = (e.state.upper() if e.state != "ok" else
             ("" if e.age_ms is None else f"{e.age_ms:.1f} ms"))
    return _entity(now, WORLD, f"edge-{e.leader}-{e.follower}", lines=[{
        "type": 0, "pose": _pose(), "thickness": 4.0 if e.state == "ok" else 6.0,
        "scale_invariant": True,
        "points": [{"x": a.pose[0], "y": a.pose[1], "z": 0.0},
                   {"x": b.pose[0], "y": b.pose[1], "z": 0.0}],
        "color": color, "colors": [], "indices": []}],
        texts=[_text(label, color, mid_x, mid_y, 0.1)] if label else [],
        metadata=[{"key": "leader", "value": str(e.leader)},
                  {"key": "follower", "value": str(e.follower)},
                  {"key": "state", "value": e.state},
                  {"key": "age_ms", "value": "" if e.age_ms is None else f"{e.age_ms:.3f}"}])


def graph(watch: FleetWatch, now: float) -> Json:
    """``/graph``: every edge whose two ends were heard from; edges that went away are
    deleted (a repair edge undone by a rejoin)."""
    ents = [ent for e in watch.edges(now) if (ent := _edge_entity(watch, e, now)) is not None]
    return {"deletions": [{"timestamp": stamp(now), "type": 1, "id": ""}], "entities": ents}


def reference(watch: FleetWatch, now: float) -> Json:
    """``/reference``: the reference path from its start (or the last 30 s) to
    :data:`_AHEAD_S` ahead, and the reference point now."""
    t0 = watch.track.t0
    start = now - 30.0 if t0 is None else max(t0, now - 30.0)
    pts = []
    for k in range(_REF_POINTS + 1):
        x, y, _ = watch.reference(start + (now + _AHEAD_S - start) * k / _REF_POINTS)
        pts.append({"x": x, "y": y, "z": 0.0})
    x, y, th = watch.reference(now)
    color = _color(1.0, 1.0, 1.0, 0.6)
    return {"deletions": [], "entities": [_entity(
        now, WORLD, "reference",
        lines=[{"type": 0, "pose": _pose(), "thickness": 2.0, "scale_invariant": True,
                "points": pts, "color": color, "colors": [], "indices": []}],
        spheres=[{"pose": _pose(x, y, 0.0, th), "size": {"x": 0.15, "y": 0.15, "z": 0.15},
                  "color": _WHITE}],
        metadata=[{"key": "rev", "value": str(watch.track.rev)}])]}


def metrics(watch: FleetWatch, now: float) -> list[Json]:
    """``/metrics``: one message per robot (call :meth:`FleetWatch.update_errors` first)."""
    return [{"timestamp": stamp(now), "robot": rid, "formation_error_m": v.error_m,
             "info_age_ms": v.info_age_ms, "hop_age_ms": v.hop_age_ms,
             "rate_hz": v.rate(now), "liveness": v.liveness(now)}
            for rid, v in watch.robots.items()]


_LEVELS: Final = {"info": 2, "warning": 3, "error": 4}


def log(ev: WatchedEvent) -> Json:
    """``/log``: one event as a Foxglove log line."""
    return {"timestamp": stamp(ev.t), "level": _LEVELS[ev.level], "message": ev.text,
            "name": "clusterspace" if ev.robot is None else frame_of(ev.robot),
            "file": ev.what, "line": 0}


def periodic(watch: FleetWatch, now: float) -> list[tuple[str, Json]]:
    """Every periodic message at ``now`` as ``(topic, message)``: poses, scene, graph,
    reference and one ``/metrics`` per robot (formation errors are recomputed)."""
    watch.update_errors(now)
    out: list[tuple[str, Json]] = [(TF_TOPIC, frames(watch, now)),
                                   (SCENE_TOPIC, robots(watch, now)),
                                   (GRAPH_TOPIC, graph(watch, now)),
                                   (REFERENCE_TOPIC, reference(watch, now))]
    out += [(METRICS_TOPIC, m) for m in metrics(watch, now)]
    return out


class SceneWriter:
    """Hands a fleet's Foxglove messages to a sink: the periodic ones on every :meth:`tick`,
    and each event once.

    Parameters
    ----------
    watch : FleetWatch
        The fleet.
    write : callable
        ``write(topic, message, log_time)`` (log time in s since the epoch): a Foxglove
        channel's ``log`` for the viewer, the recorder's ``write`` for the supervisor.
    """

    def __init__(self, watch: FleetWatch, write: Callable[[str, Json, float], None]) -> None:
        self.watch = watch
        self.write = write
        self._events = 0

    def tick(self, now: float) -> None:
        """Write every periodic message at ``now``, then the events not written yet."""
        w = self.watch
        for topic, msg in periodic(w, now):
            self.write(topic, msg, now)
        fresh = min(w.event_count - self._events, len(w.events))
        for ev in list(w.events)[len(w.events) - fresh:]:
            self.write(LOG_TOPIC, log(ev), ev.t)
        self._events = w.event_count
