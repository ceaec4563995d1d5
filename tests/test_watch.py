"""The live views' model and messages without Zenoh: :class:`agents.views.watch.FleetWatch` fed
with decoded messages, the Foxglove messages of :mod:`agents.views.scene` checked against their
JSON Schemas, the terminal table of :mod:`agents.views.top`, the shipped Foxglove layout, and how a
view finds its fleet (:mod:`agents.views.target`)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.runs.rundir import FleetRecord, ProcEntry, write_pids
from agents.scenario.catalog import resolve_scenario
from agents.views import scene
from agents.views.target import TargetError, resolve_target
from agents.views.top import render
from agents.views.watch import FleetWatch
from transport.codec import encode, encode_state
from transport.config import SessionSettings
from transport.keys import FleetKeys
from transport.messages import Event, Provenance, State, TrajectoryMsg

REPO = Path(__file__).resolve().parent.parent
LAYOUT = REPO / "docs" / "foxglove-layout.json"


def _state(rid: int, seq: int, t: float, pose: tuple[float, float, float],
           src: Provenance | None = None, role: str = "follower") -> State:
    return State(id=rid, seq=seq, t=t, pose=pose, vel=(0.0, 0.0, 0.0), src=src, role=role)


def _chain_watch(n: int = 3, t: float = 1000.0) -> FleetWatch:
    """A chain 1 -> 2 -> ... -> n, every robot alive with one state (2 m apart in y)."""
    w = FleetWatch(resolve_scenario(f"chain:{n}"))
    keys = w.keys
    for rid in range(1, n + 1):
        w.on_alive(keys.alive(rid), True, t)
    w.take_state(_state(1, 5, t, (0.0, 0.0, 0.0), role="leader"), t + 0.001)
    for rid in range(2, n + 1):
        lead = w.robots[rid - 1].state
        assert lead is not None
        origin = lead.t if lead.src is None else lead.src.origin
        w.take_state(_state(rid, 5, lead.t + 0.004, (0.0, 2.0 * (rid - 1), 0.0),
                            Provenance(rid - 1, lead.seq, origin)), lead.t + 0.005)
    return w


def test_states_give_role_leader_ages_and_hop_age():
    w = _chain_watch(3)
    r3 = w.robots[3]
    assert (r3.role, r3.leader) == ("follower", 2)
    assert r3.info_age_ms == pytest.approx(8.0)
    assert r3.hop_age_ms == pytest.approx(4.0)
    assert w.robots[1].info_age_ms == 0.0 and w.robots[1].hop_age_ms is None
    assert [e.state for e in w.edges(1000.01)] == ["ok", "ok"]
    assert w.events == type(w.events)()  # first sightings are not news


def test_an_older_state_does_not_replace_the_newest():
    w = _chain_watch(2)
    w.take_state(_state(2, 4, 999.0, (9.0, 9.0, 0.0)), 1000.02)
    st_ = w.robots[2].state
    assert st_ is not None and st_.pose == (0.0, 2.0, 0.0)


def test_malformed_and_foreign_messages_are_dropped_and_counted():
    w = FleetWatch(resolve_scenario("chain:2"))
    keys = w.keys
    w.on_state(keys.state(1), b"\xc1", 1.0)
    w.on_state(keys.state(1), encode_state(_state(2, 1, 1.0, (0.0, 0.0, 0.0))), 1.0)  # id
    w.on_event(keys.robot_events(1), b"not msgpack", 1.0)
    w.on_state(keys.state(7), encode_state(_state(7, 1, 1.0, (0.0, 0.0, 0.0))), 1.0)
    # an event in another robot's name, or in a robot's on the supervisor's key
    w.on_event(keys.robot_events(1), encode(Event(t=1.0, what="stats", robot=2,
                                                   detail={"rejected": 9})), 1.0)
    w.on_event(keys.supervisor_events, encode(Event(t=1.0, what="stats", robot=2,
                                                    detail={"rejected": 9})), 1.0)
    assert w.rejected == 6
    assert w.robots[2].rejected != 9
    assert all(v.state is None for v in w.robots.values())


def test_a_lost_robot_marks_its_edges_and_a_repair_edge_appears():
    w = _chain_watch(3)
    w.on_alive(w.keys.alive(2), False, 1000.1)
    assert w.robots[2].liveness(1000.1) == "lost"
    # robot 3 follows robot 1 after the repair
    w.take_state(_state(3, 6, 1000.15, (0.0, 4.0, 0.0), Provenance(1, 5, 1000.0)), 1000.151)
    edges = {(e.leader, e.follower): e.state for e in w.edges(1000.2)}
    assert edges == {(1, 2): "lost", (2, 3): "lost", (1, 3): "repair"}
    assert [e.text for e in w.events] == ["robot 2 LOST"]
    assert w.events[-1].level == "error"


def test_rejoining_and_silent_robots():
    w = _chain_watch(3)
    w.take_state(_state(2, 9, 1000.3, (0.0, 2.0, 0.0), Provenance(1, 5, 1000.0),
                        role="rejoining"), 1000.301)
    assert w.robots[2].liveness(1000.31) == "rejoining"
    assert {(e.leader, e.follower): e.state for e in w.edges(1000.31)}[(1, 2)] == "rejoining"
    assert w.robots[3].liveness(1000.0 + 5.0) == "silent"


def test_events_shown_and_stats_counted():
    w = _chain_watch(2)
    w.on_event(w.keys.robot_events(2), encode(Event(t=1.0, what="stats", robot=2,
                                                    detail={"rejected": 7})), 1.0)
    w.on_event(w.keys.robot_events(2), encode(Event(t=2.0, what="pong", robot=2, detail={})),
               2.0)
    w.take_event(Event(t=3.0, what="repair", robot=2,
                       detail={"old_leader": 1, "new_leader": None, "role": "leader"}))
    w.take_event(Event(t=4.0, what="inject_refused", robot=None,
                       detail={"what": "shape", "reason": "unreachable"}))
    assert w.robots[2].rejected == 7
    assert [e.what for e in w.events] == ["repair", "inject_refused"]
    assert "leader 1 -> None" in w.events[0].text and w.events[1].level == "warning"


def test_the_fleet_is_gone_when_every_process_went_away():
    w = FleetWatch(resolve_scenario("chain:2"))
    assert not w.fleet_gone  # never seen: not gone, just not there yet
    w.on_alive(w.keys.supervisor_alive, True, 1.0)
    w.on_alive(w.keys.alive(1), True, 1.0)
    w.on_alive(w.keys.alive(1), False, 2.0)
    assert not w.fleet_gone
    w.on_alive(w.keys.supervisor_alive, False, 3.0)
    assert w.fleet_gone


def test_formation_errors_and_reference():
    w = _chain_watch(3)
    w.on_trajectory(w.keys.trajectory, encode(TrajectoryMsg(
        rev=1, t0=1000.0, spec={"type": "line", "x0": 0.0, "y0": 0.0, "speed": 0.0,
                                "direction": 0.0})), 1000.0)
    assert w.track.rev == 1
    w.update_errors(1000.01)
    # chain:3 wants each follower 1.5 m north of its leader; they are 2 m north
    assert w.robots[2].error_m == pytest.approx(0.5)
    assert w.robots[3].error_m == pytest.approx(0.5)
    assert w.robots[1].error_m == 0.0
    assert w.reference(1000.0)[:2] == pytest.approx((0.0, 0.0))


# ------------------------------------------------------------------------------ messages
def _validate(topic: str, msg: dict[str, Any]) -> None:
    jsonschema.validate(msg, scene.SCHEMAS[topic])


def test_scene_messages_follow_their_schemas():
    w = _chain_watch(3)
    w.on_alive(w.keys.alive(3), False, 1000.2)
    w.take_event(Event(t=1000.2, what="repair", robot=3, detail={}))
    out: list[tuple[str, dict[str, Any]]] = []
    scene.SceneWriter(w, lambda topic, msg, t: out.append((topic, msg))).tick(1000.25)
    topics = [t for t, _ in out]
    assert set(topics) == set(scene.TOPICS) and topics.count(scene.METRICS_TOPIC) == 3
    for topic, msg in out:
        _validate(topic, msg)
    tf = dict(out)[scene.TF_TOPIC]
    assert [t["child_frame_id"] for t in tf["transforms"]] == ["robot1", "robot2", "robot3"]
    graph = dict(out)[scene.GRAPH_TOPIC]
    meta = {e["id"]: {kv["key"]: kv["value"] for kv in e["metadata"]}
            for e in graph["entities"]}
    assert meta["edge-2-3"]["state"] == "lost" and meta["edge-1-2"]["state"] == "ok"
    assert float(meta["edge-1-2"]["age_ms"]) == pytest.approx(4.0)
    logs = [m for t, m in out if t == scene.LOG_TOPIC]
    assert [m["level"] for m in logs] == [4, 2]  # LOST is an error, a repair information
    again: list[tuple[str, dict[str, Any]]] = []
    writer = scene.SceneWriter(w, lambda topic, msg, t: again.append((topic, msg)))
    writer.tick(1000.3)
    writer.tick(1000.4)
    assert [t for t, _ in again].count(scene.LOG_TOPIC) == 2  # each event once


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=0.0, max_value=4e9, allow_nan=False))
def test_stamps_round_trip(t):
    s = scene.stamp(t)
    assert 0 <= s["nsec"] < 1_000_000_000
    assert s["sec"] + s["nsec"] * 1e-9 == pytest.approx(t, abs=2e-6)


@given(st.floats(min_value=0.0, max_value=1e4, allow_nan=False),
       st.floats(min_value=0.0, max_value=1e4, allow_nan=False))
def test_older_edges_are_redder(a, b):
    lo, hi = sorted((a, b))
    c_lo, c_hi = scene.age_color(lo), scene.age_color(hi)
    assert c_lo["r"] <= c_hi["r"] and c_lo["g"] >= c_hi["g"]


@settings(max_examples=100, deadline=None)
@given(st.integers(min_value=2, max_value=8), st.data())
def test_an_edge_is_lost_exactly_when_an_end_is(n, data):
    w = _chain_watch(n)
    lost = data.draw(st.sets(st.integers(min_value=1, max_value=n)))
    for rid in lost:
        w.on_alive(w.keys.alive(rid), False, 1000.1)
    designed = {(e.leader, e.follower): e.state for e in w.edges(1000.1)
                if (e.leader, e.follower) in w.design}
    assert set(designed) == set(w.design)
    for (a, b), state in designed.items():
        assert (state == "lost") == bool({a, b} & lost)


# -------------------------------------------------------------------------------- top
def test_top_table_names_every_robot_and_marks_the_lost():
    w = _chain_watch(3)
    w.on_alive(w.keys.alive(2), False, 1000.1)
    text = render(w, 1000.2, color=False)
    rows = {line.split()[0]: line for line in text.splitlines()
            if line.split()[:1] in (["1"], ["2"], ["3"])}
    assert set(rows) == {"1", "2", "3"}
    assert rows["2"].endswith("LOST") and rows["1"].endswith("alive")
    assert rows["3"].split()[1:3] == ["follower", "2"]
    assert "robot 2 LOST" in text and "\x1b" not in text
    assert "\x1b[1;31m" in render(w, 1000.2, color=True)


# ----------------------------------------------------------------------------- layout
def _layout_topics(doc: dict[str, Any]) -> set[str]:
    found: set[str] = set()
    for panel, cfg in doc["configById"].items():
        kind = panel.split("!")[0]
        if kind == "3D":
            found |= set(cfg["topics"])
        elif kind == "Plot":
            found |= {re.match(r"(/[^.{]+)", p["value"])[1] for p in cfg["paths"]}  # type: ignore[index]
        elif kind == "Log":
            found.add(cfg["topicToRender"])
        else:
            raise AssertionError(f"unexpected panel {panel}")
    return found


def _layout_panels(node: Any) -> set[str]:
    if isinstance(node, str):
        return {node}
    return _layout_panels(node["first"]) | _layout_panels(node["second"])


def test_the_layout_parses_and_names_only_channels_the_viewer_and_recording_have():
    doc = json.loads(LAYOUT.read_text(encoding="utf-8"))
    topics = _layout_topics(doc)
    assert topics <= set(scene.TOPICS), topics - set(scene.TOPICS)
    # every panel is placed, and it shows poses' scene, graph, reference, plots and logs
    assert _layout_panels(doc["layout"]) == set(doc["configById"])
    assert {scene.SCENE_TOPIC, scene.GRAPH_TOPIC, scene.REFERENCE_TOPIC, scene.METRICS_TOPIC,
            scene.LOG_TOPIC} <= topics
    fields = {p["value"].rsplit(".", 1)[1] for cfg in doc["configById"].values()
              for p in cfg.get("paths", [])}
    assert fields <= set(scene.SCHEMAS[scene.METRICS_TOPIC]["properties"]), fields
    assert doc["configById"]["3D!fleet"]["followTf"] == scene.WORLD


# ----------------------------------------------------------------------------- target
def _record(tmp: Path, pid: int) -> Path:
    run = tmp / "runs" / "chain_3-1"
    (run / "logs").mkdir(parents=True)
    write_pids(run, FleetRecord(scenario="chain:3", fleet=resolve_scenario("chain:3").fleet,
                                topology="peer",
                                topology_reason="test", endpoint="tcp/127.0.0.1:7999",
                                join=["--connect", "tcp/127.0.0.1:7999"],
                                procs={"supervisor": ProcEntry(pid, ["x"], "logs/s.log")},
                                started=1.0, detached=True))
    return run


def test_a_view_joins_a_run_folder_as_a_client_of_its_endpoint(tmp_path):
    import os

    run = _record(tmp_path, os.getpid())  # a live pid stands for the fleet's supervisor
    target = resolve_target(str(run), SessionSettings(), user_connects=False)
    assert target.scenario.fleet == resolve_scenario("chain:3").fleet
    assert target.settings.mode == "client" and target.settings.connect == (
        "tcp/127.0.0.1:7999",) and target.settings.listen == ()
    by_scenario = resolve_target("chain:3", SessionSettings(), user_connects=False,
                                 runs_dir=tmp_path / "runs")
    assert by_scenario.run_dir == run
    secure = resolve_target("chain:3", SessionSettings(mode="client",
                                                       connect=("tls/127.0.0.1:1",),
                                                       secure=tmp_path),
                            user_connects=True)
    assert secure.settings.identity == "observer" and secure.settings.mode == "client"


def test_a_view_of_no_running_fleet_says_why(tmp_path):
    with pytest.raises(TargetError, match="no running fleet"):
        resolve_target("chain:3", SessionSettings(), user_connects=False,
                       runs_dir=tmp_path / "runs")
    with pytest.raises(TargetError, match="no run folder there"):
        resolve_target(None, SessionSettings(), user_connects=False, runs_dir=tmp_path)
    dead = _record(tmp_path, 2**22 + 12345)
    with pytest.raises(TargetError, match="not running"):
        resolve_target(str(dead), SessionSettings(), user_connects=False)


def test_keys_of_the_watch_are_the_fleets():
    w = FleetWatch(resolve_scenario("chain:2"))
    assert w.keys == FleetKeys(resolve_scenario("chain:2").fleet)
    assert math.isfinite(w.reference(0.0)[0])
