"""The fleet-measuring harness of the runtime benchmarks: watch a fleet, time it, analyse it.

What ``bench/scale.py`` and ``bench/secure.py`` share to measure a fleet of robots publishing
states: :class:`Outcome` (everything measured in one configuration), :class:`Observer` (a bare
Zenoh session recording every state and liveliness token), :func:`wait_startup`,
:class:`Announcer` (the trajectory once a second, as a supervisor would publish it),
:class:`CpuWindow` (CPU shares of the processes and the machine over a window),
:func:`sigterm_and_time` (timed shutdown) and :func:`analyse` (delivery, rates and ages of the
states received in the window).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from bench._common import Proc, ProcGroup, cpu_seconds, machine_cpu, machine_steal
from transport.codec import decode, encode
from transport.config import SessionSettings, build_config
from transport.keys import FleetKeys
from transport.messages import State, TrajectoryMsg

__all__ = [
    "EXIT_GRACE_S",
    "Announcer",
    "CpuWindow",
    "Observer",
    "Outcome",
    "analyse",
    "sigterm_and_time",
    "wait_startup",
]

#: "exits within this long of SIGTERM" (issue #8)
EXIT_GRACE_S = 2.0


@dataclass
class Outcome:
    """Everything measured in one configuration (one fleet, one topology, one N)."""

    n: int
    topology: str
    fleet: str
    t_tokens: float = math.nan  # s from the last spawn until all N tokens were seen
    t_states: float = math.nan  # s from the last spawn until a state of every robot was seen
    tokens_seen: int = 0
    cpu_fleet: float = math.nan  # share of all cores, 0..1
    cpu_router: float = math.nan
    cpu_observer: float = math.nan
    machine_busy: float = math.nan
    steal: float = math.nan
    cpu_s: dict[int, float] = field(default_factory=dict)  # robot id -> CPU s in the window
    steps: dict[int, int] = field(default_factory=dict)  # robot id -> states published
    rss: list[float] = field(default_factory=list)
    threads: list[int] = field(default_factory=list)
    pss: list[float] = field(default_factory=list)
    router_rss: float = math.nan
    delivered: int = 0
    expected: int = 0
    silent: int = 0  # robots without a state in the window
    rates: list[float] = field(default_factory=list)
    latency: list[float] = field(default_factory=list)
    hop_age: list[float] = field(default_factory=list)
    tail_age: list[float] = field(default_factory=list)
    stale: int = 0  # follower states in the window without provenance
    followers: int = 0
    #: follower states computed from the same leader state as the state before them, and
    #: leader states a follower's consecutive states stepped over
    repeats: int = 0
    skipped: int = 0
    exit_s: list[float] = field(default_factory=list)  # SIGTERM -> exit, fleet processes
    terminated: int = 0  # fleet processes sent SIGTERM
    alive_after_grace: int = 0  # of those, still running EXIT_GRACE_S after it
    router_exit_s: float = math.nan
    notes: list[str] = field(default_factory=list)
    stragglers: list[str] = field(default_factory=list)
    bad_exits: dict[str, int] = field(default_factory=dict)
    elapsed: float = 0.0
    phases: dict[str, float] = field(default_factory=dict)  # seconds spent in each phase
    silent_ids: list[int] = field(default_factory=list)

    @property
    def share(self) -> float:
        return self.delivered / self.expected if self.expected else math.nan

    @property
    def ms_per_step(self) -> list[float]:
        """CPU ms per published state, one value per process that published."""
        return [self.cpu_s[r] * 1000.0 / self.steps[r] for r in self.cpu_s
                if self.steps.get(r, 0) > 0]

    @property
    def exit_max(self) -> float:
        """Slowest exit after SIGTERM (inf when one never exited before the stop timeout)."""
        if not self.terminated:
            return math.nan
        return max(self.exit_s) if len(self.exit_s) == self.terminated else math.inf


class Observer:
    """A bare Zenoh session that records every state and the liveliness tokens, doing as
    little as possible in the callbacks (a receive time and the payload bytes)."""

    def __init__(self, settings: SessionSettings, keys: FleetKeys) -> None:
        self.keys = keys
        self.samples: list[tuple[float, bytes]] = []
        self.alive_first: dict[str, float] = {}
        self.alive_now: set[str] = set()
        self.lock = threading.Lock()
        self.session: Any = zenoh.open(build_config(settings))
        self.entities: list[Any] = []
        try:
            self.entities.append(self.session.declare_subscriber(keys.all_states, self._on_state))
            self.entities.append(self.session.liveliness().declare_subscriber(
                keys.all_alive, self._on_alive, history=True))
            self.pub = self.session.declare_publisher(keys.trajectory)
            self.entities.append(self.pub)
        except BaseException:
            self.close()
            raise

    def _on_state(self, sample: Any) -> None:
        self.samples.append((time.time(), sample.payload.to_bytes()))

    def _on_alive(self, sample: Any) -> None:
        now = time.time()
        key = str(sample.key_expr)
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.alive_now.discard(key)
            else:
                self.alive_now.add(key)
                self.alive_first.setdefault(key, now)

    def close(self) -> None:
        for e in self.entities:
            with contextlib.suppress(Exception):
                e.undeclare()
        self.entities.clear()
        with contextlib.suppress(Exception):
            self.session.close()


def wait_startup(out: Outcome, observer: Observer, group: ProcGroup, t_last: float,
                 timeout: float) -> set[int]:
    """Wait up to ``timeout`` s until ``observer`` has seen all ``out.n`` liveliness tokens
    and a state of every robot; fill ``out.t_tokens``, ``out.t_states`` (s after ``t_last``,
    the last spawn) and ``out.tokens_seen``, and note processes that exited meanwhile.

    Returns
    -------
    set of int
        The robots a state was seen from.
    """
    seen: set[int] = set()
    scanned = 0
    deadline = time.time() + timeout
    while time.time() < deadline:
        with observer.lock:
            if len(observer.alive_first) >= out.n and math.isnan(out.t_tokens):
                out.t_tokens = max(observer.alive_first.values()) - t_last
        samples = observer.samples
        end = len(samples)
        for t_recv, payload in samples[scanned:end]:
            try:
                s = decode(payload, State)
            except ValueError:
                continue
            if s.id not in seen:
                seen.add(s.id)
                if len(seen) == out.n:
                    out.t_states = t_recv - t_last
        scanned = end
        if not math.isnan(out.t_tokens) and not math.isnan(out.t_states):
            break
        if len(group.alive()) < len(group.procs):
            out.notes.append(f"{len(group.procs) - len(group.alive())} processes exited "
                             "during start-up")
            break
        time.sleep(0.1)
    out.tokens_seen = len(observer.alive_first)
    return seen


class Announcer:
    """Publishes a scenario's trajectory on ``pub`` once a second from a thread, from
    :meth:`start` until :meth:`stop` (a supervisor's job; no supervisor runs)."""

    def __init__(self, pub: Any, spec: Any) -> None:
        self.pub = pub
        self.spec = spec
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start publishing; the trajectory begins half a second from now."""
        traj = encode(TrajectoryMsg(rev=1, t0=time.time() + 0.5, spec=self.spec))

        def loop() -> None:
            while not self._stop.is_set():
                with contextlib.suppress(Exception):
                    self.pub.put(traj)
                self._stop.wait(1.0)

        self._thread = threading.Thread(target=loop, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop publishing (idempotent)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)


class CpuWindow:
    """CPU time of named processes, and the machine's busy and steal shares, between
    :meth:`begin` and :meth:`end`."""

    def __init__(self, pids: dict[str, int]) -> None:
        self.pids = pids
        self.machine_busy = math.nan
        self.steal = math.nan
        self._cpu0: dict[str, tuple[float, float | None]] = {}
        self._cpu1: dict[str, tuple[float, float | None]] = {}
        self._m0: tuple[float, float] = (0.0, 0.0)
        self._s0: tuple[float, float] = (0.0, 0.0)

    def _read(self) -> dict[str, tuple[float, float | None]]:
        # each reading carries its own time: under overload, reading /proc for 100
        # processes takes a while, and a shared wall time would overcount
        return {k: (time.monotonic(), cpu_seconds(p)) for k, p in self.pids.items()}

    def begin(self) -> None:
        """Take the first readings."""
        self._cpu0 = self._read()
        self._m0 = machine_cpu()
        self._s0 = machine_steal()

    def end(self) -> None:
        """Take the last readings; fill :attr:`machine_busy` and :attr:`steal` (0..1)."""
        m1 = machine_cpu()
        s1 = machine_steal()
        self._cpu1 = self._read()
        self.machine_busy = (m1[0] - self._m0[0]) / max(m1[1] - self._m0[1], 1e-9)
        self.steal = (s1[0] - self._s0[0]) / max(s1[1] - self._s0[1], 1e-9)

    def share(self, name: str) -> float:
        """CPU of process ``name`` in the window, in cores (0..1 of one core); NaN if it
        was not read at both ends."""
        (ta, a), (tb, b) = self._cpu0.get(name, (0.0, None)), self._cpu1.get(name, (0.0, None))
        if a is None or b is None or tb <= ta:
            return math.nan
        return (b - a) / (tb - ta)

    def used(self, names: list[str]) -> float:
        """CPU of the processes ``names`` together, as a share of all cores (0..1)."""
        cores = os.cpu_count() or 1
        return sum(x for x in map(self.share, names) if not math.isnan(x)) / cores


def sigterm_and_time(procs: list[Proc], limit: float) -> tuple[dict[str, float], int]:
    """SIGTERM every process of ``procs`` at once and poll until all exit or ``limit`` s pass.

    Returns the seconds from its SIGTERM to its exit for every process that exited, and the
    number still running :data:`EXIT_GRACE_S` after the SIGTERM. Nothing is killed here."""
    sent: dict[str, float] = {}
    for p in procs:
        if p.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.popen.send_signal(signal.SIGCONT)
                p.popen.send_signal(signal.SIGTERM)
        sent[p.name] = time.monotonic()
    t0 = time.monotonic()
    exited: dict[str, float] = {}
    pending = list(procs)
    alive_after: int | None = None
    while pending:
        now = time.monotonic()
        for p in list(pending):
            if p.popen.poll() is not None:
                exited[p.name] = now - sent[p.name]
                pending.remove(p)
        if alive_after is None and now - t0 >= EXIT_GRACE_S:
            alive_after = sum(1 for p in pending if now - sent[p.name] >= EXIT_GRACE_S)
        if not pending or now - t0 >= limit:
            break
        time.sleep(0.01)
    if alive_after is None:  # everything exited before the grace ran out
        alive_after = len(pending)
    return exited, alive_after


def analyse(out: Outcome, ids: tuple[int, ...] | list[int],
            window: list[tuple[float, bytes]], w0: float, w1: float) -> None:
    """Delivery, rates and ages from the states received in the window [w0, w1]."""
    states: list[tuple[float, State]] = []
    for t_recv, payload in window:
        if not w0 <= t_recv <= w1:
            continue
        try:
            states.append((t_recv, decode(payload, State)))
        except ValueError:
            continue
    sent_at = {(s.id, s.seq): s.t for _, s in states}
    by_robot: dict[int, list[State]] = {}
    for t_recv, s in states:
        by_robot.setdefault(s.id, []).append(s)
        out.latency.append((t_recv - s.t) * 1000.0)
    tail = max(ids)
    root = min(ids)
    for rid in ids:
        rows = by_robot.get(rid, [])
        if not rows:
            out.silent += 1
            out.silent_ids.append(rid)
            continue
        seqs = {s.seq for s in rows}
        lo, hi = min(seqs), max(seqs)
        out.expected += hi - lo + 1
        out.delivered += len(seqs)
        out.steps[rid] = hi - lo + 1
        ts = [s.t for s in rows]
        if hi > lo and max(ts) > min(ts):
            out.rates.append((hi - lo) / (max(ts) - min(ts)))
        if rid == root:
            continue
        _count_provenance(out, rows)
        for s in rows:
            out.followers += 1
            if s.src is None:
                out.stale += 1
                continue
            lt = sent_at.get((s.src.leader, s.src.leader_seq))
            if lt is not None:
                out.hop_age.append((s.t - lt) * 1000.0)
            if rid == tail:
                out.tail_age.append((s.t - s.src.origin) * 1000.0)


def _count_provenance(out: Outcome, rows: list[State]) -> None:
    """Add to ``out.repeats`` and ``out.skipped`` what one follower's consecutive states (by
    ``seq``) say of the leader states they were computed from: the same one again (a step
    without news: a deadline, or a free-running tick), or more than one newer (states merged
    into one step, or lost)."""
    prev: State | None = None
    for s in sorted(rows, key=lambda r: r.seq):
        if (prev is not None and s.seq == prev.seq + 1 and s.src is not None
                and prev.src is not None and s.src.leader == prev.src.leader):
            gap = s.src.leader_seq - prev.src.leader_seq
            if gap == 0:
                out.repeats += 1
            elif gap > 1:
                out.skipped += gap - 1
        prev = s
