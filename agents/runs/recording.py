"""The reader of a fleet's recording: the messages and metadata of an MCAP file, closed or
cut short by a killed writer (:mod:`agents.runs.recorder` writes them).

A killed writer leaves a file without summary or footer, possibly ending inside a record.
:func:`read_recording` and :func:`read_metadata` walk the file's record framing themselves
and stop cleanly at the last complete record, rather than relying on
:class:`mcap.stream_reader.StreamReader`, which raises on a truncated file (an
:class:`~mcap.exceptions.EndOfFile`, or a bare :class:`struct.error` inside a chunk) after
having already yielded part of it, and :func:`mcap.reader.make_reader`, which needs the
summary at the end of the file. :func:`recording_complete` tells whether the footer was
written. Times are float seconds since the epoch (stored as integer nanoseconds).
"""

from __future__ import annotations

import io
import json
import os
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, McapRecord, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

__all__ = [
    "NS_PER_S",
    "RecordedMessage",
    "read_metadata",
    "read_recording",
    "recording_complete",
]

#: Nanoseconds per second: the file's times are integer nanoseconds since the epoch.
NS_PER_S: Final[int] = 1_000_000_000

_MAGIC: Final[bytes] = b"\x89MCAP0\r\n"
_PREFIX: Final[struct.Struct] = struct.Struct("<BQ")  # opcode, record length
_TRAILING_MAGIC: Final[int] = -1  # pseudo-opcode: the magic after the footer is there


@dataclass(frozen=True)
class RecordedMessage:
    """One message read back from a recording.

    Attributes
    ----------
    topic : str
        Topic (channel) the message was recorded on.
    log_time : float
        Time the recorder received the message, in seconds since the epoch.
    publish_time : float
        Time the message was published, in seconds since the epoch (the log time when the
        recorder was not given one).
    data : dict[str, Any]
        The message, decoded from JSON.
    """

    topic: str
    log_time: float
    publish_time: float
    data: dict[str, Any]


def read_recording(path: Path) -> Iterator[RecordedMessage]:
    """Iterate over the messages of a recording, in file order.

    Works on a properly closed file and on one whose writer was killed: reading stops
    cleanly at the last complete record. Messages on channels that are not JSON-encoded
    are skipped.

    Parameters
    ----------
    path : Path
        The MCAP file.

    Yields
    ------
    RecordedMessage
        Each message, with its topic, times in seconds and decoded data.

    Raises
    ------
    ValueError
        If the file does not start like an MCAP file (a file shorter than the MCAP magic
        that matches its beginning is taken as an empty recording).
    """
    channels: dict[int, Channel] = {}
    wanted = frozenset({Opcode.CHANNEL, Opcode.CHUNK, Opcode.MESSAGE})
    for opcode, body in _iter_records(Path(path), wanted):
        record = _parse(opcode, body)
        inner = breakup_chunk(record) if isinstance(record, Chunk) else [record]
        for item in inner:
            if isinstance(item, Channel):
                channels[item.id] = item
            elif isinstance(item, Message):
                channel = channels.get(item.channel_id)
                if channel is None or channel.message_encoding != "json":
                    continue
                yield RecordedMessage(
                    topic=channel.topic,
                    log_time=item.log_time / NS_PER_S,
                    publish_time=item.publish_time / NS_PER_S,
                    data=json.loads(item.data),
                )


def read_metadata(path: Path) -> dict[str, dict[str, str]]:
    """Read the metadata records of a recording, closed or truncated.

    Parameters
    ----------
    path : Path
        The MCAP file.

    Returns
    -------
    dict[str, dict[str, str]]
        Key/value pairs by record name; of several records with one name, the last wins.

    Raises
    ------
    ValueError
        If the file does not start like an MCAP file.
    """
    found: dict[str, dict[str, str]] = {}
    for opcode, body in _iter_records(Path(path), frozenset({Opcode.METADATA})):
        record = _parse(opcode, body)
        if isinstance(record, Metadata):
            found[record.name] = dict(record.metadata)
    return found


def recording_complete(path: Path) -> bool:
    """Tell whether a recording was closed: its footer and closing magic were written.

    Parameters
    ----------
    path : Path
        The MCAP file.

    Returns
    -------
    bool
        ``True`` if the file ends with a complete footer record and the MCAP magic.

    Raises
    ------
    ValueError
        If the file does not start like an MCAP file.
    """
    records = _iter_records(Path(path), frozenset({_TRAILING_MAGIC}))
    return any(opcode == _TRAILING_MAGIC for opcode, _ in records)


def _iter_records(path: Path, wanted: frozenset[int]) -> Iterator[tuple[int, bytes]]:
    """Walk the top-level records of an MCAP file, stopping at the first incomplete one.

    Parameters
    ----------
    path : Path
        The MCAP file.
    wanted : frozenset[int]
        Opcodes of the records to yield; others are skipped unread. With
        ``_TRAILING_MAGIC`` in it, ``(_TRAILING_MAGIC, b"")`` is yielded after a complete
        footer when the closing magic follows it.

    Yields
    ------
    tuple[int, bytes]
        Each complete wanted record's opcode and body.
    """
    with path.open("rb") as f:
        head = f.read(len(_MAGIC))
        if head != _MAGIC:
            if _MAGIC.startswith(head):
                return
            raise ValueError(f"{path} is not an MCAP file")
        size = os.fstat(f.fileno()).st_size
        position = len(_MAGIC)
        while True:
            prefix = f.read(_PREFIX.size)
            if len(prefix) < _PREFIX.size:
                return
            opcode, length = _PREFIX.unpack(prefix)
            end = position + _PREFIX.size + length
            if end > size:  # the file may have grown since it was measured
                size = os.fstat(f.fileno()).st_size
                if end > size:
                    return
            if opcode in wanted:
                body = f.read(length)
                if len(body) < length:
                    return
                yield opcode, body
            else:
                f.seek(end)
            position = end
            if opcode == Opcode.FOOTER:
                if _TRAILING_MAGIC in wanted and f.read(len(_MAGIC)) == _MAGIC:
                    yield _TRAILING_MAGIC, b""
                return


def _parse(opcode: int, body: bytes) -> McapRecord:
    """Parse one complete record with the mcap library's stream reader."""
    reader = StreamReader(
        io.BytesIO(_PREFIX.pack(opcode, len(body)) + body), skip_magic=True, emit_chunks=True
    )
    record: McapRecord = next(iter(reader.records))
    return record
