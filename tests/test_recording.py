"""Tests of agents.runs.recorder and agents.runs.recording: MCAP round trips, truncated files
and a writer killed for real."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from agents.runs.recorder import DEFAULT_FLUSH_INTERVAL, Recorder
from agents.runs.recording import (
    RecordedMessage,
    read_metadata,
    read_recording,
    recording_complete,
)

REPO = Path(__file__).resolve().parents[1]
EPOCH = 1_754_000_000.0  # an epoch time of 2025, where a float's resolution is ~0.24 µs

STATE_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "RobotState",
    "properties": {
        "robot": {"type": "string"},
        "seq": {"type": "integer"},
        "pose": {"type": "array", "items": {"type": "number"}},
        "nested": {"type": "object", "properties": {"ok": {"type": "boolean"}}},
    },
}
COMMAND_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {"seq": {"type": "integer"}, "v": {"type": "number"}},
}
TOPICS = {
    "/robot0/state": ("RobotState", STATE_SCHEMA),
    "/robot1/state": ("RobotState", STATE_SCHEMA),
    "/robot0/cmd": ("Command", COMMAND_SCHEMA),
}


def _message(i: int) -> tuple[str, dict[str, Any]]:
    """The i-th message of the test recordings, on one of three topics."""
    topic = list(TOPICS)[i % len(TOPICS)]
    if topic.endswith("cmd"):
        return topic, {"seq": i, "v": 0.25 * i - 3.0}
    return topic, {
        "robot": topic.split("/")[1],
        "seq": i,
        "pose": [i * 0.1, -i / 3, 1e-9 * i],
        "nested": {"ok": i % 2 == 0, "name": "ρομπότ ✓"},
    }


def _record(
    path: Path, count: int, *, flush_every: int = 0, flush_interval: float = 1000.0
) -> list[RecordedMessage]:
    """Write ``count`` messages (plus metadata) to ``path``; return what should be read back.

    With ``flush_every`` > 0 the recorder is flushed after every that many messages, so the
    file holds many chunks.
    """
    expected: list[RecordedMessage] = []
    with Recorder(path, profile="", flush_interval=flush_interval) as rec:
        rec.add_metadata("run", {"scenario": "triangle", "seed": "7"})
        for topic, (name, schema) in TOPICS.items():
            rec.add_channel(topic, name, schema)
        for i in range(count):
            topic, data = _message(i)
            log_time = EPOCH + i * 0.01 + 1e-7 * (i % 3)
            publish_time = None if i % 4 == 0 else log_time - 0.002
            rec.write(topic, data, log_time=log_time, publish_time=publish_time)
            expected.append(
                RecordedMessage(
                    topic=topic,
                    log_time=log_time,
                    publish_time=log_time if publish_time is None else publish_time,
                    data=data,
                )
            )
            if flush_every and (i + 1) % flush_every == 0:
                rec.flush()
            if i == count // 2:
                rec.add_metadata("midway", {"messages": str(i + 1)})
    return expected


# -- round trips ---------------------------------------------------------------------------


def test_round_trip_many_messages_on_several_channels(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    expected = _record(path, 3000, flush_every=250)
    got = list(read_recording(path))
    assert got == expected  # times compare exactly: float epoch seconds round-trip via ns
    assert recording_complete(path)
    assert read_metadata(path) == {
        "run": {"scenario": "triangle", "seed": "7"},
        "midway": {"messages": "1501"},
    }


def test_closed_file_has_a_summary_for_the_official_reader(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    expected = _record(path, 500, flush_every=60)
    with path.open("rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        assert header.library == "clusterspace"
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        assert summary.statistics.message_count == 500
        assert summary.statistics.metadata_count == 2
        assert len(summary.chunk_indexes) >= 500 // 60
        assert {c.topic for c in summary.channels.values()} == set(TOPICS)
        assert {m.name for m in reader.iter_metadata()} == {"run", "midway"}
        messages = list(reader.iter_messages(log_time_order=False))
    assert [(c.topic, json.loads(m.data)) for _, c, m in messages] == [
        (e.topic, e.data) for e in expected
    ]
    assert [m.log_time / 10**9 for _, _, m in messages] == [e.log_time for e in expected]


def test_channels_carry_json_schemas(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    _record(path, 10)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert len(summary.schemas) == 2  # the two state topics share one schema record
    for channel in summary.channels.values():
        assert channel.message_encoding == "json"
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "jsonschema"
        name, json_schema = TOPICS[channel.topic]
        assert schema.name == name
        assert json.loads(schema.data) == json_schema


def test_add_channel_is_idempotent_per_topic(tmp_path: Path) -> None:
    with Recorder(tmp_path / "run.mcap") as rec:
        first = rec.add_channel("/a", "A", COMMAND_SCHEMA)
        again = rec.add_channel("/a", "A", dict(reversed(list(COMMAND_SCHEMA.items()))))
        other = rec.add_channel("/b", "A", COMMAND_SCHEMA)
        assert first == again != other
        with pytest.raises(ValueError, match="/a"):
            rec.add_channel("/a", "A", STATE_SCHEMA)
        with pytest.raises(ValueError, match="/a"):
            rec.add_channel("/a", "B", COMMAND_SCHEMA)


def test_write_to_a_topic_without_channel_raises_key_error(tmp_path: Path) -> None:
    with Recorder(tmp_path / "run.mcap") as rec:
        rec.add_channel("/known", "A", COMMAND_SCHEMA)
        with pytest.raises(KeyError, match="/unknown"):
            rec.write("/unknown", {"seq": 1}, log_time=EPOCH)
        rec.write("/known", {"seq": 2}, log_time=EPOCH)
    assert [m.data for m in read_recording(tmp_path / "run.mcap")] == [{"seq": 2}]


def test_bad_times_and_use_after_close_raise(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "run.mcap")
    rec.add_channel("/a", "A", COMMAND_SCHEMA)
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="log_time"):
            rec.write("/a", {}, log_time=bad)
        with pytest.raises(ValueError, match="publish_time"):
            rec.write("/a", {}, log_time=EPOCH, publish_time=bad)
    rec.close()
    rec.close()  # closing twice is fine
    assert rec.closed
    with pytest.raises(ValueError, match="closed"):
        rec.write("/a", {}, log_time=EPOCH)
    with pytest.raises(ValueError, match="closed"):
        rec.add_metadata("x", {})
    assert recording_complete(tmp_path / "run.mcap")


def test_non_finite_floats_and_numpy_values_are_encoded_as_json(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with Recorder(path) as rec:
        rec.add_channel("/a", "A", {"type": "object"})
        rec.write(
            "/a",
            {"x": math.nan, "y": [1.0, -math.inf], "z": np.array([1.5, 2.5]), "k": np.int64(3)},
            log_time=EPOCH,
        )
        rec.write("/a", {"v": np.float32(0.5), "w": np.array([np.nan])}, log_time=EPOCH + 1)
    data = [m.data for m in read_recording(path)]
    assert data == [{"x": None, "y": [1.0, None], "z": [1.5, 2.5], "k": 3}, {"v": 0.5, "w": [None]}]


def test_context_manager_closes_the_file_on_error(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with pytest.raises(RuntimeError), Recorder(path) as rec:
        rec.add_channel("/a", "A", COMMAND_SCHEMA)
        rec.write("/a", {"seq": 1}, log_time=EPOCH)
        raise RuntimeError("boom")
    assert recording_complete(path)
    assert len(list(read_recording(path))) == 1


def test_metadata_of_the_same_name_last_wins_and_values_must_be_strings(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with Recorder(path) as rec:
        rec.add_metadata("run", {"state": "started"})
        rec.add_metadata("run", {"state": "done", "exit": "0"})
        with pytest.raises(TypeError):
            rec.add_metadata("bad", {"n": 1})  # type: ignore[dict-item]
    assert read_metadata(path) == {"run": {"state": "done", "exit": "0"}}


def test_not_an_mcap_file_raises_but_a_short_prefix_is_empty(tmp_path: Path) -> None:
    bogus = tmp_path / "bogus.mcap"
    bogus.write_bytes(b"PK\x03\x04 definitely a zip")
    with pytest.raises(ValueError, match="not an MCAP file"):
        list(read_recording(bogus))
    empty = tmp_path / "empty.mcap"
    for content in (b"", b"\x89MC"):
        empty.write_bytes(content)
        assert list(read_recording(empty)) == []
        assert read_metadata(empty) == {}
        assert not recording_complete(empty)


# -- truncation ----------------------------------------------------------------------------


def _assert_every_cut_reads_a_prefix(
    data: bytes, expected: list[RecordedMessage], tmp_path: Path, step: int = 7
) -> None:
    """Cut ``data`` every ``step`` bytes (and at the last bytes); each cut reads a prefix."""
    cut_file = tmp_path / "cut.mcap"
    cuts = sorted({*range(0, len(data), step), *range(max(0, len(data) - 40), len(data))})
    previous = 0
    for cut in cuts:
        cut_file.write_bytes(data[:cut])
        got = list(read_recording(cut_file))
        assert got == expected[: len(got)], f"cut at {cut} of {len(data)} bytes"
        assert len(got) >= previous, f"cut at {cut} lost messages that a shorter cut had"
        previous = len(got)
        assert set(read_metadata(cut_file)) <= {"run", "midway"}
        assert not recording_complete(cut_file), f"cut at {cut} of {len(data)} bytes"
    cut_file.write_bytes(data)
    assert list(read_recording(cut_file)) == expected


@pytest.mark.parametrize(
    ("count", "flush_every", "flush_interval"),
    [(90, 5, 1000.0), (30, 0, 0.0), (90, 0, 1000.0)],
    ids=["chunk-every-5", "chunk-every-message", "one-chunk"],
)
def test_truncated_recording_reads_a_prefix(
    tmp_path: Path, count: int, flush_every: int, flush_interval: float
) -> None:
    path = tmp_path / "run.mcap"
    expected = _record(path, count, flush_every=flush_every, flush_interval=flush_interval)
    data = path.read_bytes()
    _assert_every_cut_reads_a_prefix(data, expected, tmp_path)
    # the closing summary is cut off first: a file cut after the last chunk has everything
    assert recording_complete(path)


def test_truncated_unchunked_file_of_another_writer_reads_a_prefix(tmp_path: Path) -> None:
    path = tmp_path / "raw.mcap"
    expected: list[RecordedMessage] = []
    with path.open("wb") as f:
        writer = Writer(f, use_chunking=False)
        writer.start()
        schema = writer.register_schema("A", "jsonschema", json.dumps(COMMAND_SCHEMA).encode())
        channel = writer.register_channel("/a", "json", schema)
        for i in range(40):
            ns = 1_754_000_000_000_000_000 + i * 1_000_000
            writer.add_message(channel, ns, json.dumps({"seq": i}).encode(), ns)
            seconds = ns / 10**9  # int / int rounds correctly; ns / 1e9 does not
            expected.append(RecordedMessage("/a", seconds, seconds, {"seq": i}))
        finish: Callable[[], None] = writer.finish  # unannotated in mcap
        finish()
    _assert_every_cut_reads_a_prefix(path.read_bytes(), expected, tmp_path, step=3)


def test_bytes_of_an_open_recorder_read_as_a_prefix(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    expected: list[RecordedMessage] = []
    rec = Recorder(path, flush_interval=1000.0)
    try:
        rec.add_metadata("run", {"scenario": "line"})
        for topic, (name, schema) in TOPICS.items():
            rec.add_channel(topic, name, schema)
        snapshots: list[tuple[bytes, int]] = [(path.read_bytes(), 0)]
        for i in range(120):
            topic, data = _message(i)
            rec.write(topic, data, log_time=EPOCH + i)
            expected.append(RecordedMessage(topic, EPOCH + i, EPOCH + i, data))
            if i % 10 == 9:
                rec.flush()
                snapshots.append((path.read_bytes(), i + 1))
            elif i % 10 == 4:  # mid-batch: only the flushed messages are in the file yet
                snapshots.append((path.read_bytes(), i // 10 * 10))
    finally:
        rec.close()
    for content, flushed in snapshots:
        snapshot = tmp_path / "snapshot.mcap"
        snapshot.write_bytes(content)
        got = list(read_recording(snapshot))
        assert got == expected[:flushed]
        assert read_metadata(snapshot) == {"run": {"scenario": "line"}}
        assert not recording_complete(snapshot)
    last_open = snapshots[-1][0]
    _assert_every_cut_reads_a_prefix(last_open, expected, tmp_path, step=11)


def test_timer_hands_messages_to_the_os_within_the_flush_interval(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with Recorder(path) as rec:
        rec.add_channel("/a", "A", COMMAND_SCHEMA)
        for i in range(20):
            rec.write("/a", {"seq": i}, log_time=EPOCH + i)
        written = time.monotonic()
        before = rec.flush_count
        assert rec.wait_for_flush(before, timeout=DEFAULT_FLUSH_INTERVAL + 0.3)
        delay = time.monotonic() - written
        count = len(list(read_recording(path)))
        assert count == 20, f"only {count} of 20 messages in the file after {delay:.3f} s"
        assert delay < DEFAULT_FLUSH_INTERVAL + 0.3


# -- a writer killed for real --------------------------------------------------------------

CHILD = r"""
import sys, time
from pathlib import Path
from agents.runs.recorder import Recorder

path, mode = Path(sys.argv[1]), sys.argv[2]
with Recorder(path) as rec:
    rec.add_metadata("run", {"mode": mode})
    rec.add_channel("/a", "A", {"type": "object"})
    rec.add_channel("/b", "B", {"type": "object"})
    deadline = time.monotonic() + 60.0  # never outlive a broken test for long
    i = 0
    while time.monotonic() < deadline:
        rec.write("/a" if i % 2 else "/b", {"i": i, "pad": "x" * (i % 50)}, log_time=time.time())
        i += 1
        if mode == "flush":
            if i % 10 == 0:
                rec.flush()
                print(i, flush=True)
        else:
            print(i, time.monotonic(), flush=True)
"""


def _spawn(path: Path, mode: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path), mode],
        stdout=subprocess.PIPE,
        text=True,
        cwd=REPO,
        env=env,
    )


def _check_killed_recording(path: Path, at_least: int) -> None:
    got = list(read_recording(path))
    assert len(got) >= at_least
    assert [m.data["i"] for m in got] == list(range(len(got)))
    assert [m.topic for m in got] == ["/a" if i % 2 else "/b" for i in range(len(got))]
    assert not recording_complete(path)
    assert read_metadata(path)["run"]["mode"] in {"flush", "timer"}


@pytest.mark.timeout(120)
def test_sigkilled_writer_keeps_every_flushed_message(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    child = _spawn(path, "flush")
    try:
        assert child.stdout is not None
        flushed = 0
        while flushed < 200:
            line = child.stdout.readline()
            assert line, f"child ended early with {child.poll()}"
            flushed = int(line)
        child.send_signal(signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
    assert child.returncode == -signal.SIGKILL
    _check_killed_recording(path, flushed)


@pytest.mark.timeout(120)
def test_sigkilled_writer_keeps_what_it_wrote_half_a_second_before(tmp_path: Path) -> None:
    """Without explicit flushes, the timer alone saves what was written >= 0.5 s before."""
    path = tmp_path / "killed.mcap"
    child = _spawn(path, "timer")
    try:
        assert child.stdout is not None
        written, marked_at, now = 0, math.inf, 0.0
        while now < marked_at + 0.5:  # the child's own clock: no sleeping here
            line = child.stdout.readline()
            assert line, f"child ended early with {child.poll()}"
            count, now = int(line.split()[0]), float(line.split()[1])
            if written < 200:
                written = count
                marked_at = now if count >= 200 else math.inf
        child.send_signal(signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
    assert child.returncode == -signal.SIGKILL
    _check_killed_recording(path, written)
