"""Integration tests of transport.Node: real Zenoh sessions on loopback, real OS processes.

A tiny echo peer runs in a child process (``python -c``): it listens on a free port, declares
a liveliness token and republishes whatever arrives on ``robot/<id>/cmd`` to
``robot/<id>/state``. The test process connects its own Node to it. Every child is killed in
``finally`` and every Node closed; each wait is an asyncio.Event (or threading.Event) with a
timeout. Measured numbers are printed (``pytest -s`` shows them).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import statistics
import sys
import threading
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from transport import (
    FleetKeys,
    Node,
    NodeStats,
    SessionSettings,
    State,
    TransportError,
    decode,
    encode,
    free_port,
)

__all__: list[str] = []

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 10.0

ECHO_PEER = """
import asyncio, signal, sys
from transport import FleetKeys, Node, SessionSettings

async def main() -> None:
    port, fleet, rid = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    keys = FleetKeys(fleet)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    settings = SessionSettings(listen=(f"tcp/127.0.0.1:{port}",))
    async with Node(settings, name="echo") as node:
        out = keys.state(rid)
        node.subscribe(keys.cmd(rid), lambda key, payload, t: node.publish(out, payload))
        node.declare_token(keys.alive(rid))
        print("READY", node.zid, flush=True)
        await stop.wait()
    print("BYE", flush=True)

asyncio.run(main())
"""

# Children that leave in bad ways; each must still exit promptly (no hang at exit).
BAD_EXITS = {
    "never_closed": """
import asyncio, sys
from transport import Node, SessionSettings

async def main() -> None:
    node = await Node(SessionSettings(), name="leak").open()
    node.subscribe("clusterspace/x/**", lambda k, p, t: None)
    node.watch_liveliness("clusterspace/x/**", lambda k, a, t: None)
    node.declare_token("clusterspace/x/alive")
    node.publish("clusterspace/x/data", b"1")
    print("READY", flush=True)

asyncio.run(main())
""",
    "raises": """
import asyncio
from transport import Node, SessionSettings

async def main() -> None:
    async with Node(SessionSettings(), name="boom") as node:
        node.subscribe("clusterspace/x/**", lambda k, p, t: None)
        node.declare_token("clusterspace/x/alive")
        print("READY", flush=True)
        raise RuntimeError("boom")

asyncio.run(main())
""",
    "cancelled": """
import asyncio
from transport import Node, SessionSettings

async def forever() -> None:
    async with Node(SessionSettings(), name="slow") as node:
        node.subscribe("clusterspace/x/**", lambda k, p, t: None)
        print("READY", flush=True)
        await asyncio.Event().wait()

asyncio.run(asyncio.wait_for(forever(), 1.0))
""",
    "cancelled_while_opening": """
import asyncio
from transport import Node, SessionSettings

async def main() -> None:
    node = Node(SessionSettings(connect=("tcp/127.0.0.1:9",)), name="opening")
    task = asyncio.ensure_future(node.open())
    started = asyncio.Event()
    asyncio.get_running_loop().call_soon(started.set)
    await started.wait()  # one turn of the loop: open() has begun
    task.cancel()
    print("READY", flush=True)
    try:
        await task
    except asyncio.CancelledError:
        pass

asyncio.run(main())
""",
}

#: How each BAD_EXITS child must end: its exit status and a text its stderr must contain.
#: ``never_closed`` returns normally (0) and the exit hook closes its node, saying so;
#: ``raises`` and ``cancelled`` die of their uncaught exception (1: RuntimeError, and the
#: TimeoutError of ``asyncio.wait_for``); ``cancelled_while_opening`` catches the cancellation
#: and returns normally (0) with nothing to report (no text required).
BAD_EXIT_OUTCOMES: dict[str, tuple[int, str]] = {
    "never_closed": (0, "closing Zenoh node 'leak' left open at interpreter exit"),
    "raises": (1, "RuntimeError: boom"),
    "cancelled": (1, "TimeoutError"),
    "cancelled_while_opening": (0, ""),
}


def _child_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH")) if p)
    env.pop("RUST_LOG", None)
    return env


@dataclass
class Child:
    """A child process, its stderr file and (for the echo peer) its port and keys."""

    proc: asyncio.subprocess.Process
    stderr: Path
    port: int = 0

    def errors(self) -> str:
        return self.stderr.read_text(errors="replace")[-3000:]


@contextlib.asynccontextmanager
async def spawn(code: str, args: list[str], tmp_path: Path) -> AsyncIterator[Child]:
    """Start ``python -c code args...``; kill it on the way out, whatever happens."""
    stderr = tmp_path / f"child-{len(list(tmp_path.iterdir()))}.err"
    with stderr.open("wb") as err:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-c",
            code,
            *args,
            stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.PIPE,
            stderr=err,
            cwd=ROOT,
            env=_child_env(),
        )
    try:
        yield Child(proc, stderr)
    finally:
        if proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                proc.kill()
        await proc.wait()


async def read_line(child: Child, prefix: str, timeout: float = TIMEOUT) -> str:
    """The next stdout line of ``child``, which must start with ``prefix``."""
    assert child.proc.stdout is not None
    try:
        line = await asyncio.wait_for(child.proc.stdout.readline(), timeout)
    except TimeoutError:
        pytest.fail(f"no {prefix!r} line from the child within {timeout} s:\n{child.errors()}")
    text = line.decode().strip()
    assert text.startswith(prefix), f"got {text!r} instead of {prefix!r}:\n{child.errors()}"
    return text


@contextlib.asynccontextmanager
async def echo_peer(tmp_path: Path, fleet: str, rid: int, port: int = 0) -> AsyncIterator[Child]:
    """An echo peer child, ready (READY printed) when this yields."""
    port = port or free_port()
    async with spawn(ECHO_PEER, [str(port), fleet, str(rid)], tmp_path) as child:
        child.port = port
        await read_line(child, "READY")
        yield child


def _client_settings(port: int) -> SessionSettings:
    return SessionSettings(connect=(f"tcp/127.0.0.1:{port}",))


def _state(rid: int, seq: int) -> bytes:
    return encode(State(rid, seq, time.time(), (float(seq), 0.0, 0.0), (0.0, 0.0, 0.0)))


async def _publish_until(node: Node, key: str, got: asyncio.Event, rid: int = 1) -> float:
    """Publish a state on ``key`` every 20 ms until ``got`` is set; the time it took."""
    start = time.monotonic()
    seq = 0
    while not got.is_set():
        if time.monotonic() - start > TIMEOUT:
            pytest.fail(f"no answer to what was published on {key}")
        node.publish(key, _state(rid, seq))
        seq += 1
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(got.wait(), 0.02)
    return time.monotonic() - start


async def _ping_until_echo(node: Node, keys: FleetKeys, rid: int, got: asyncio.Event) -> float:
    """Publish on robot ``rid``'s cmd key until the first echo arrives; the time it took."""
    return await _publish_until(node, keys.cmd(rid), got, rid)


async def test_echo_round_trip(tmp_path: Path) -> None:
    keys, rid = FleetKeys("echo"), 4
    async with (
        echo_peer(tmp_path, keys.fleet, rid) as child,
        Node(_client_settings(child.port), name="test") as node,
    ):
        received: list[tuple[str, bytes, float]] = []
        got = asyncio.Event()

        def on_state(key: str, payload: bytes, t: float) -> None:
            assert threading.current_thread() is threading.main_thread()
            received.append((key, payload, t))
            got.set()

        node.subscribe(keys.state(rid), on_state)
        assert node.subscriptions == [keys.state(rid)]
        first = await _ping_until_echo(node, keys, rid, got)

        key, payload, _ = received[-1]
        assert key == keys.state(rid)
        assert isinstance(decode(payload, State, rid=rid), State)

        rtts = []
        for seq in range(1000, 1200):
            got.clear()
            payload = _state(rid, seq)
            sent = time.perf_counter()
            node.publish(keys.cmd(rid), payload)
            await asyncio.wait_for(got.wait(), TIMEOUT)
            rtts.append(time.perf_counter() - sent)
            assert received[-1][1] == payload
        rtts.sort()
        p50, p90 = statistics.median(rtts), rtts[int(0.9 * len(rtts))]
        print(
            f"\nfirst echo after {first * 1e3:.0f} ms; round trip over 2 processes "
            f"p50 {p50 * 1e3:.2f} ms, p90 {p90 * 1e3:.2f} ms, max {rtts[-1] * 1e3:.2f} ms"
        )
        assert p50 < 0.05
        assert node.stats.handler_errors == 0


async def test_seed_starting_late(tmp_path: Path) -> None:
    """A peer whose seed is not up yet keeps retrying and connects when it comes."""
    keys, rid, port = FleetKeys("late"), 1, free_port()
    async with Node(_client_settings(port), name="early") as node:
        got = asyncio.Event()
        node.subscribe(keys.state(rid), lambda key, payload, t: got.set())
        node.publish(keys.cmd(rid), _state(rid, 0))  # nobody there yet: fine
        async with echo_peer(tmp_path, keys.fleet, rid, port=port):
            waited = await _ping_until_echo(node, keys, rid, got)
            print(f"\nlate seed: first echo {waited * 1e3:.0f} ms after the seed was ready")
            assert waited < 5.0


async def test_liveliness_sigkill(tmp_path: Path) -> None:
    keys, rid = FleetKeys("live"), 7
    async with (
        echo_peer(tmp_path, keys.fleet, rid) as child,
        Node(_client_settings(child.port), name="watcher") as node,
    ):
        alive, gone = asyncio.Event(), asyncio.Event()
        changes: list[tuple[str, bool, float]] = []

        def on_change(key: str, is_alive: bool, t: float) -> None:
            changes.append((key, is_alive, t))
            (alive if is_alive else gone).set()

        node.watch_liveliness(keys.all_alive, on_change)
        assert node.liveliness_watches == [keys.all_alive]
        await asyncio.wait_for(alive.wait(), TIMEOUT)
        assert changes[0][:2] == (keys.alive(rid), True)

        killed = time.time()
        child.proc.send_signal(signal.SIGKILL)
        await asyncio.wait_for(gone.wait(), TIMEOUT)
        key, is_alive, detected = changes[-1]
        assert (key, is_alive) == (keys.alive(rid), False)
        print(f"\nliveliness DELETE {(detected - killed) * 1e3:.1f} ms after SIGKILL")
        assert detected - killed < 1.0


async def test_sigterm_exits_cleanly(tmp_path: Path) -> None:
    async with echo_peer(tmp_path, "term", 0) as child:
        child.proc.send_signal(signal.SIGTERM)
        await read_line(child, "BYE")
        code = await asyncio.wait_for(child.proc.wait(), TIMEOUT)
        assert code == 0, child.errors()


@pytest.mark.parametrize("name", sorted(BAD_EXITS))
async def test_no_hang_at_exit(tmp_path: Path, name: str) -> None:
    async with spawn(BAD_EXITS[name], [], tmp_path) as child:
        await read_line(child, "READY")
        start = time.monotonic()
        try:
            code = await asyncio.wait_for(child.proc.wait(), TIMEOUT)
        except TimeoutError:
            pytest.fail(f"{name}: the child hangs at exit:\n{child.errors()}")
        print(f"\n{name}: exited with {code} after {(time.monotonic() - start) * 1e3:.0f} ms")
        expected_code, expected_text = BAD_EXIT_OUTCOMES[name]
        assert code == expected_code, child.errors()
        assert expected_text in child.errors(), child.errors()


class _CountingStats(NodeStats):
    """NodeStats that sets a threading.Event once ``received`` reaches a target."""

    def __init__(self, target: int) -> None:
        self.reached = threading.Event()
        self.target = target
        super().__init__()

    def __setattr__(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)
        if name == "received" and value >= self.target:
            self.reached.set()


async def test_latest_only_coalesces() -> None:
    keys = FleetKeys("coalesce")
    n = 200
    async with Node(SessionSettings(), name="local") as node:
        stats = _CountingStats(target=2 * n)
        node.stats = stats
        calls: list[tuple[str, int]] = []
        done = asyncio.Event()

        def on_state(key: str, payload: bytes, t: float) -> None:
            msg = decode(payload, State)
            calls.append((key, msg.seq))
            if len(calls) == 2:
                done.set()

        node.subscribe(keys.all_states, on_state, latest_only=True)
        # Keep the loop busy (no await) while 2n samples arrive on two keys.
        for seq in range(n):
            node.publish(keys.state(0), _state(0, seq))
            node.publish(keys.state(1), _state(1, seq))
        assert stats.reached.wait(TIMEOUT), f"only {stats.received} samples arrived"
        await asyncio.wait_for(done.wait(), TIMEOUT)
        assert sorted(calls) == [(keys.state(0), n - 1), (keys.state(1), n - 1)]
        assert stats.coalesced == 2 * n - 2
        assert stats.delivered == 2


async def test_fifo_delivers_everything_in_order() -> None:
    keys = FleetKeys("fifo")
    n = 200
    async with Node(SessionSettings(), name="local") as node:
        seqs: list[int] = []
        done = asyncio.Event()

        def on_state(key: str, payload: bytes, t: float) -> None:
            msg = decode(payload, State)
            seqs.append(msg.seq)
            if len(seqs) == n:
                done.set()

        node.subscribe(keys.state(0), on_state)
        for seq in range(n):
            node.publish(keys.state(0), _state(0, seq))
        await asyncio.wait_for(done.wait(), TIMEOUT)
        assert seqs == list(range(n))


async def test_handler_exception_does_not_stop_the_stream(
    caplog: pytest.LogCaptureFixture,
) -> None:
    keys = FleetKeys("errors")
    async with Node(SessionSettings(), name="local") as node:
        good: list[int] = []
        done = asyncio.Event()

        def on_state(key: str, payload: bytes, t: float) -> None:
            seq = decode(payload, State).seq
            if seq % 2:
                raise ValueError(f"odd {seq}")
            good.append(seq)
            if seq == 18:
                done.set()

        node.subscribe(keys.state(0), on_state)
        for seq in range(19):
            node.publish(keys.state(0), _state(0, seq))
        await asyncio.wait_for(done.wait(), TIMEOUT)
        assert good == list(range(0, 19, 2))
        assert node.stats.handler_errors == 9
        assert any("raised" in r.getMessage() for r in caplog.records)


async def test_life_cycle() -> None:
    node = Node(SessionSettings(), name="cycle")
    assert not node.is_open
    with pytest.raises(TransportError):
        node.publish("clusterspace/x/a", b"early")
    with pytest.raises(TransportError):
        _ = node.zid
    async with node:
        assert node.is_open and len(node.zid) > 0
        node.publish("clusterspace/x/a", b"1")
        node.declare_token("clusterspace/x/alive")
        with pytest.raises(TransportError):
            node.subscribe("clusterspace/x/**/**/[", lambda k, p, t: None)
        with pytest.raises(TransportError):
            await node.open()
    assert not node.is_open
    node.publish("clusterspace/x/a", b"late")  # dropped, not raised
    assert node.stats.dropped == 1 and node.stats.published == 1
    await node.close()
    node.close_sync()  # idempotent
    with pytest.raises(TransportError):
        node.subscribe("clusterspace/x/**", lambda k, p, t: None)


async def test_bad_config_file_is_a_config_error(tmp_path: Path) -> None:
    from transport import ConfigError

    with pytest.raises(ConfigError):
        async with Node(SessionSettings(config_file=tmp_path / "none.json5")):
            pass


async def test_peers_gossip_into_a_full_mesh() -> None:
    """Two peers that only know one seed talk directly, even after the seed is gone."""
    keys, port = FleetKeys("mesh"), free_port()
    seed = Node(SessionSettings(listen=(f"tcp/127.0.0.1:{port}",)), name="seed")
    b, c = Node(_client_settings(port), name="b"), Node(_client_settings(port), name="c")
    try:
        await seed.open()
        await asyncio.gather(b.open(), c.open())
        got = asyncio.Event()
        c.subscribe(keys.state(1), lambda key, payload, t: got.set())
        await _publish_until(b, keys.state(1), got)
        seed.close_sync()  # b and c must have their own link now
        got.clear()
        await _publish_until(b, keys.state(1), got)
    finally:
        for node in (c, b, seed):
            node.close_sync()


async def test_client_without_router_fails(tmp_path: Path) -> None:
    """A client whose router never comes fails to open (after the file's connect timeout)."""
    path = tmp_path / "client.json5"
    path.write_text("{ connect: { timeout_ms: 300 } }")
    settings = SessionSettings(
        mode="client", connect=(f"tcp/127.0.0.1:{free_port()}",), config_file=path
    )
    node = Node(settings, name="lonely")
    start = time.monotonic()
    with pytest.raises(TransportError, match="cannot open"):
        await node.open()
    assert time.monotonic() - start < TIMEOUT
    assert not node.is_open
    node.close_sync()


_THREADS_OF_A_SESSION = """
import os, sys, threading, zenoh
from transport.config import SessionSettings, build_config, free_port, use_small_runtime
if sys.argv[1] == "small":
    print(use_small_runtime())
print(os.environ.get("ZENOH_RUNTIME", "-").replace(" ", ""))
# two loopback peers, one connected to the other: Zenoh builds a pool when it first needs it,
# so a link must be up for the receive and transmit pools to exist
end = f"tcp/127.0.0.1:{free_port()}"
s = zenoh.open(build_config(SessionSettings(listen=(end,))))
c = zenoh.open(build_config(SessionSettings(connect=(end,), listen=())))
linked = threading.Event()  # the listener's token reaches the other peer over the link
token = s.liveliness().declare_token("threads/linked")
watch = c.liveliness().declare_subscriber("threads/linked", lambda _: linked.set(),
                                          history=True)
assert linked.wait(10.0) and list(c.info.peers_zid()), "the peers did not connect"
watch.undeclare()  # (its callback's thread is not the session's)
token.undeclare()
print(len(os.listdir("/proc/self/task")))
c.close()
s.close()
"""


def _session_threads(kind: str, env: dict[str, str]) -> tuple[str, str, int]:
    """(what use_small_runtime said, ZENOH_RUNTIME as the session saw it, its threads)."""
    import subprocess

    res = subprocess.run([sys.executable, "-c", _THREADS_OF_A_SESSION, kind],
                         capture_output=True, text=True, timeout=60,
                         cwd=Path(__file__).resolve().parents[1], env=env)
    assert res.returncode == 0, res.stderr[-800:]
    lines = res.stdout.split()
    return (lines[0] if kind == "small" else ""), lines[-2], int(lines[-1])


@pytest.mark.integration
def test_a_small_runtime_opens_a_session_with_fewer_threads_and_yields_to_the_user() -> None:
    from transport.config import SMALL_RUNTIME

    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    _, _, default = _session_threads("default", env)
    told, seen, small = _session_threads("small", env)
    assert (told, seen) == ("True", SMALL_RUNTIME.replace(" ", ""))
    assert small < default
    # a ZENOH_RUNTIME the user set stands, and its (default) pools are larger
    told, seen, mine = _session_threads("small", {**env, "ZENOH_RUNTIME": "()"})
    assert (told, seen) == ("False", "()")
    assert mine > small


async def test_direct_handlers_keep_their_python_thread_state() -> None:
    """A direct handler runs on a Zenoh thread; its Python thread state is built once and
    kept (transport.threadstate), not built anew for every sample: a thread-local set by the
    first call is still there in the later ones."""
    keys, port = FleetKeys("tstate"), free_port()
    a = Node(SessionSettings(listen=(f"tcp/127.0.0.1:{port}",)), name="a")
    b = Node(_client_settings(port), name="b")
    local = threading.local()
    calls: list[tuple[int, bool]] = []  # (thread ident, the thread-local was there)
    enough = asyncio.Event()
    loop = asyncio.get_running_loop()

    def handler(key: str, payload: bytes, t: float) -> None:
        calls.append((threading.get_ident(), getattr(local, "seen", False)))
        local.seen = True
        if len(calls) >= 40:
            loop.call_soon_threadsafe(enough.set)

    try:
        await a.open()
        await b.open()
        a.subscribe(keys.state(1), handler, direct=True)
        await _publish_until(b, keys.state(1), enough)
    finally:
        for node in (b, a):
            node.close_sync()
    assert all(ident != threading.main_thread().ident for ident, _ in calls)
    first_on: set[int] = set()
    fresh = 0
    for ident, seen in calls:
        if not seen:
            fresh += 1
            assert ident not in first_on, "a thread's Python state was built again"
            first_on.add(ident)
    assert fresh == len(first_on) < len(calls)
