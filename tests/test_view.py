"""Live views of a real fleet: ``clusterspace view`` through a headless Foxglove WebSocket
client, and ``clusterspace top`` in a pseudo-terminal.

The WebSocket client speaks the protocol itself (subprotocol ``foxglove.sdk.v1``: JSON
``serverInfo`` and ``advertise``, a JSON ``subscribe``, binary message data frames of opcode
1, subscription id, timestamp and payload), so it checks what Foxglove would get. Every wait
is on a condition with a deadline.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import pty
import re
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

import pytest
import websockets

from agents.core import procs
from agents.runs.recording import read_recording
from agents.runs.rundir import read_pids
from agents.views import scene
from tests.fleet import REPO, RunFleet, ScriptFleet
from tests.waiting import until_async
from transport.config import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

SUBPROTOCOL = "foxglove.sdk.v1"
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


class FoxgloveClient:
    """A minimal Foxglove WebSocket client: advertised channels, subscriptions, messages."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}
        self.by_sub: dict[int, str] = {}
        self.messages: dict[str, list[Any]] = {}

    @classmethod
    async def connect(cls, port: int, timeout: float) -> FoxgloveClient:
        def listening() -> bool:
            with socket.socket() as s:
                s.settimeout(0.2)
                return s.connect_ex(("127.0.0.1", port)) == 0

        await until_async(listening, timeout, f"the viewer to listen on port {port}")
        ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL])
        assert ws.subprotocol == SUBPROTOCOL
        return cls(ws)

    async def pump(self, until: Callable[[], bool], timeout: float, what: str) -> None:
        """Read frames until ``until()`` holds."""
        deadline = time.monotonic() + timeout
        while not until():
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}; got "
                                     f"{ {t: len(m) for t, m in self.messages.items()} }")
            with contextlib.suppress(TimeoutError):
                self.take(await asyncio.wait_for(self.ws.recv(), timeout=min(left, 0.5)))

    def take(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["id"]] = ch
            return
        assert frame[0] == 0x01, f"unexpected binary opcode {frame[0]}"
        sub, _ts = struct.unpack_from("<IQ", frame, 1)
        topic = self.by_sub[sub]
        self.messages.setdefault(topic, []).append(json.loads(frame[13:]))

    async def subscribe_all(self) -> None:
        subs = []
        for k, (cid, ch) in enumerate(sorted(self.channels.items()), start=1):
            self.by_sub[k] = ch["topic"]
            subs.append({"id": k, "channelId": cid})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def latest(self, topic: str) -> Any:
        rows = self.messages.get(topic)
        return rows[-1] if rows else None


def _meta(entity: dict[str, Any]) -> dict[str, str]:
    return {kv["key"]: kv["value"] for kv in entity["metadata"]}


def _edge_states(msg: dict[str, Any] | None) -> dict[str, str]:
    if msg is None:
        return {}
    return {e["id"]: _meta(e)["state"] for e in msg["entities"]}


def _yaw(q: dict[str, float]) -> float:
    return 2.0 * math.atan2(q["z"], q["w"])


async def test_view_serves_poses_graph_and_a_lost_robot(tmp_path):
    port = free_port()
    h = RunFleet("paper_chain", tmp_path,
                 start_args=["--duration", "0", "--view-port", str(port)])
    client: FoxgloveClient | None = None
    try:
        await h.start()
        assert "viewer" in read_pids(h.run_dir).procs
        await h.wait_for(h.running, 60, "the trajectory to reach every agent")
        client = await FoxgloveClient.connect(port, 30)
        await client.pump(lambda: {c["topic"] for c in client.channels.values()}
                          >= set(scene.TOPICS), 20, "every channel to be advertised")
        assert client.server_info["name"] == "clusterspace paper_chain"
        named = {c["topic"]: (c["encoding"], c["schemaName"], c["schemaEncoding"])
                 for c in client.channels.values()}
        for topic in scene.TOPICS:
            assert named[topic] == ("json", scene.SCHEMAS[topic]["title"], "jsonschema")
        await client.subscribe_all()

        # poses: every robot's frame is one of the states that robot published
        def all_posed() -> bool:
            tf = client.latest(scene.TF_TOPIC)
            return tf is not None and len(tf["transforms"]) == 3
        await client.pump(all_posed, 20, "frame transforms of the 3 robots")
        for tr in client.latest(scene.TF_TOPIC)["transforms"]:
            rid = int(tr["child_frame_id"].removeprefix("robot"))
            assert tr["parent_frame_id"] == "world"
            await h.wait_for(lambda rid=rid, tr=tr: any(
                (s.pose[0], s.pose[1]) == (tr["translation"]["x"], tr["translation"]["y"])
                for s in h.states.get(rid, [])), 10, f"robot {rid}'s state in the observer")
            st = next(s for s in h.states[rid]
                      if (s.pose[0], s.pose[1]) == (tr["translation"]["x"],
                                                    tr["translation"]["y"]))
            assert math.isclose(math.remainder(_yaw(tr["rotation"]) - st.pose[2], math.tau),
                                0.0, abs_tol=1e-9)
        await client.pump(lambda: _edge_states(client.latest(scene.GRAPH_TOPIC))
                          == {"edge-1-2": "ok", "edge-2-3": "ok"}, 20, "the chain's edges")
        ages = [float(_meta(e)["age_ms"]) for e in client.latest(scene.GRAPH_TOPIC)["entities"]
                if _meta(e)["age_ms"]]
        assert ages and all(0.0 <= a < 1000.0 for a in ages), ages

        # kill robot 2: both its edges are marked lost, the repair edge 1 -> 3 appears
        h.kill("2")

        def lost() -> bool:
            edges = _edge_states(client.latest(scene.GRAPH_TOPIC))
            return (edges.get("edge-1-2") == "lost" and edges.get("edge-2-3") == "lost"
                    and edges.get("edge-1-3") == "repair")
        await client.pump(lost, 20, "robot 2's edges marked lost and the repair edge 1 -> 3")
        robot2 = next(e for e in client.latest(scene.SCENE_TOPIC)["entities"]
                      if e["id"] == "robot-2")
        assert _meta(robot2)["liveness"] == "lost" and "LOST" in robot2["texts"][0]["text"]
        await client.pump(lambda: any("robot 2 LOST" in m["message"]
                                      for m in client.messages.get(scene.LOG_TOPIC, [])),
                          10, "a log line saying robot 2 is lost")
        await client.pump(lambda: any(m["robot"] == 3 and m["info_age_ms"] is not None
                                      for m in client.messages.get(scene.METRICS_TOPIC, [])),
                          10, "robot 3's metrics")
    finally:
        if client is not None:
            await client.ws.close()
        await h.close()
    out = h.run_log.read_text()
    assert f"viewer: Foxglove WebSocket at ws://127.0.0.1:{port}" in out, out
    viewer_log = (h.run_dir / "logs" / "viewer.log").read_text()
    assert f"ws://127.0.0.1:{port}" in viewer_log, viewer_log
    # the recording has the same channels: the layout's panels show the run offline
    recorded: dict[str, list[dict[str, Any]]] = {}
    for m in read_recording(h.run_dir / "recording.mcap"):
        if m.topic in scene.TOPICS:
            recorded.setdefault(m.topic, []).append(m.data)
    assert set(recorded) == set(scene.TOPICS), sorted(recorded)
    assert any(_edge_states(g).get("edge-2-3") == "lost" for g in recorded[scene.GRAPH_TOPIC])


class Terminal:
    """A child process on a pseudo-terminal, and what it printed."""

    def __init__(self, args: list[str]) -> None:
        master, slave = pty.openpty()
        self.master = master
        self.proc = subprocess.Popen([sys.executable, "-m", "agents.cli", *args], cwd=REPO,
                                     stdin=slave, stdout=slave, stderr=slave,
                                     env=dict(os.environ, PYTHONPATH=str(REPO)),
                                     start_new_session=True)
        os.close(slave)
        os.set_blocking(master, False)
        self.data = b""

    def read(self) -> None:
        with contextlib.suppress(BlockingIOError, OSError):
            while chunk := os.read(self.master, 65536):
                self.data += chunk

    def screen(self) -> str:
        """The last complete screen (text between the last two clears), escapes removed."""
        text = self.data.decode(errors="replace")
        frames = text.split("\x1b[H\x1b[2J")
        last = frames[-2] if len(frames) > 2 else frames[-1]
        return _ANSI.sub("", last)

    async def wait(self, cond: Callable[[str], bool], timeout: float, what: str) -> str:
        def shown() -> bool:
            self.read()
            return cond(self.screen())

        try:
            await until_async(shown, timeout, what, give_up=lambda: self.proc.poll() is not None)
        except TimeoutError as exc:
            self.read()
            raise AssertionError(f"{exc}; the terminal shows:\n"
                                 f"{self.data.decode(errors='replace')[-3000:]}") from None
        return self.screen()

    async def exit_code(self, timeout: float) -> int:
        try:
            return await asyncio.to_thread(self.proc.wait, timeout)
        finally:
            self.read()

    def close(self) -> None:
        procs.stop({"top": self.proc}, grace=2.0)
        os.close(self.master)


def _row(screen: str, rid: int) -> str:
    for line in screen.splitlines():
        if line.split()[:1] == [str(rid)]:
            return line
    return ""


async def test_top_shows_every_robot_and_a_lost_one(tmp_path):
    h = ScriptFleet("paper_chain", tmp_path)
    tops: list[Terminal] = []
    try:
        await h.start()
        await h.wait_for(h.running, 60, "the trajectory to reach every agent")
        top = Terminal(["top", str(h.run_dir)])
        tops.append(top)
        screen = await top.wait(lambda s: all(_row(s, r).endswith("alive") for r in (1, 2, 3)),
                                30, "every robot alive in the table")
        assert "fleet paper_chain" in screen and "robots 3/3" in screen
        assert _row(screen, 2).split()[1:3] == ["follower", "1"], screen
        h.kill("3")
        screen = await top.wait(lambda s: _row(s, 3).endswith("LOST"), 20, "robot 3 LOST")
        assert "robot 3 LOST" in screen and "robots 2/3" in screen, screen
        assert "\x1b[1;31m" in top.data.decode(errors="replace")  # a lost row is red
        # Ctrl-C ends a second view cleanly
        other = Terminal(["top", "paper_chain", "--runs-dir", str(tmp_path / "runs")])
        tops.append(other)
        await other.wait(lambda s: _row(s, 1).endswith("alive"), 30, "robot 1 in the table")
        os.kill(other.proc.pid, signal.SIGINT)
        assert await other.exit_code(10) == 0
        assert b"clusterspace top: stopped" in other.data
        # the first one ends by itself once the fleet is stopped
        h.script("stop_fleet.sh")
        assert await top.exit_code(20) == 0
        assert b"clusterspace top: fleet gone" in top.data
    finally:
        for t in tops:
            t.close()
        await h.close()
