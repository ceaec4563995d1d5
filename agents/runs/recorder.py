"""The writer of a fleet's recording: MCAP files that survive their writer being killed.

The supervisor records every message it receives, with its receive time, into an MCAP file
(the log format that Foxglove and the ROS 2 tools open). Each topic is a channel with message
encoding ``json`` and a schema of encoding ``jsonschema``, so Foxglove can plot any field of
any message. :mod:`agents.runs.recording` reads the files back.

Durability
----------
A recording must stay readable when its writer is SIGKILLed at any moment. The file is
written *chunked* (zstd-compressed chunks with message indexes, so a properly closed file
is fully indexed and opens fast in Foxglove), and the chunk in progress is closed and
handed to the operating system at least every ``flush_interval`` seconds (0.1 s by
default) by a background thread, and also inline by :meth:`Recorder.write` whenever that
much time has passed since the last flush. Data handed to the operating system survives
the death of the process (it sits in the page cache), so everything written more than
about ``flush_interval`` before a kill is in the file; no ``fsync`` is done, as a power
loss is not what this guards against. Flushing every message (``flush_interval=0``) also
works, but makes every message a chunk of its own with its own index records, several
times slower and larger on disk; a timer bounds the loss window just as well.

Times are given in float seconds since the epoch and stored as integer nanoseconds; a
float epoch time (resolution about 0.24 µs) round-trips exactly through the file.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Literal

from mcap.writer import CompressionType, Writer

from agents.runs.recording import NS_PER_S

__all__ = ["DEFAULT_FLUSH_INTERVAL", "Recorder"]

DEFAULT_FLUSH_INTERVAL: Final[float] = 0.1
"""Seconds after which written messages are at the latest handed to the operating system."""

_CHUNK_SIZE: Final[int] = 1024 * 1024
_COMPRESSION: Final[dict[str, CompressionType]] = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}

if not hasattr(Writer, "flush"):  # pragma: no cover - depends on the installed mcap
    raise ImportError("agents.runs.recorder needs mcap>=1.5 (mcap.writer.Writer.flush)")


@dataclass
class _ChannelInfo:
    """What the recorder keeps about a registered channel."""

    id: int
    schema_name: str
    schema_key: str
    sequence: int = 0


class Recorder:
    """Writes messages into an MCAP file incrementally, so that a killed writer loses little.

    Parameters
    ----------
    path : Path
        File to write; an existing file is replaced.
    profile : str, optional
        MCAP profile written in the header; empty for none.
    library : str, optional
        Name of the writing library written in the header.
    flush_interval : float, optional
        At most this many seconds pass between a message being written and it being handed
        to the operating system (and so surviving a SIGKILL of this process). ``0`` flushes
        after every message, without a background thread.
    compression : {"zstd", "lz4", "none"}, optional
        Compression of the chunks.

    Notes
    -----
    The recorder is safe to use from several threads. It is a context manager: leaving the
    ``with`` block closes it, which writes the summary and footer.
    """

    def __init__(
        self,
        path: Path,
        *,
        profile: str = "",
        library: str = "clusterspace",
        flush_interval: float = DEFAULT_FLUSH_INTERVAL,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
    ) -> None:
        if not math.isfinite(flush_interval) or flush_interval < 0:
            raise ValueError(f"flush_interval must be >= 0 seconds, got {flush_interval!r}")
        if compression not in _COMPRESSION:
            raise ValueError(f"unknown compression {compression!r}")
        self.path: Final[Path] = Path(path)
        self._flush_interval = flush_interval
        self._lock = threading.Lock()
        self._flushed = threading.Condition(self._lock)
        #: Number of flushes so far (the file holds everything written before the last one).
        self.flush_count = 0
        self._channels: dict[str, _ChannelInfo] = {}
        self._schemas: dict[tuple[str, str], int] = {}
        self._dirty = False
        self._closed = False
        self._flush_error: BaseException | None = None
        self._file = self.path.open("wb")
        try:
            self._writer = Writer(
                self._file, chunk_size=_CHUNK_SIZE, compression=_COMPRESSION[compression]
            )
            # finish() and flush() carry no annotations in mcap; typed handles for mypy
            self._finish_writer: Callable[[], None] = self._writer.finish
            self._flush_writer: Callable[[], None] = self._writer.flush
            self._writer.start(profile=profile, library=library)
            self._file.flush()
        except BaseException:
            self._file.close()
            raise
        self._last_flush = time.monotonic()
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        if flush_interval > 0:
            self._flusher = threading.Thread(
                target=self._flush_periodically, name="recorder-flush", daemon=True
            )
            self._flusher.start()

    # -- context manager -------------------------------------------------------------------

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- writing ---------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def add_channel(self, topic: str, schema_name: str, json_schema: dict[str, Any]) -> int:
        """Register a JSON channel for a topic, once; later calls return the same id.

        Parameters
        ----------
        topic : str
            Topic of the channel.
        schema_name : str
            Name of the schema (for example the message type's name).
        json_schema : dict[str, Any]
            JSON Schema of the messages; channels with the same name and schema share one
            schema record.

        Returns
        -------
        int
            The channel id.

        Raises
        ------
        ValueError
            If the topic already has a channel with another schema, or the recorder is
            closed.
        """
        key = json.dumps(json_schema, sort_keys=True, separators=(",", ":"))
        with self._lock:
            self._check_open()
            known = self._channels.get(topic)
            if known is not None:
                if (known.schema_name, known.schema_key) != (schema_name, key):
                    raise ValueError(
                        f"topic {topic!r} already has a channel with schema {known.schema_name!r}"
                        " and another JSON schema"
                    )
                return known.id
            schema_id = self._schemas.get((schema_name, key))
            if schema_id is None:
                schema_id = int(
                    self._writer.register_schema(
                        name=schema_name,
                        encoding="jsonschema",
                        data=json.dumps(json_schema).encode(),
                    )
                )
                self._schemas[(schema_name, key)] = schema_id
            channel_id = int(
                self._writer.register_channel(
                    topic=topic, message_encoding="json", schema_id=schema_id
                )
            )
            self._channels[topic] = _ChannelInfo(channel_id, schema_name, key)
            return channel_id

    def write(
        self,
        topic: str,
        obj: Mapping[str, Any],
        *,
        log_time: float,
        publish_time: float | None = None,
    ) -> None:
        """Record one message.

        Parameters
        ----------
        topic : str
            Topic of the message; it must have a channel (see :meth:`add_channel`).
        obj : Mapping[str, Any]
            The message, JSON-encoded. Non-finite floats (not valid JSON) are written as
            ``null``; objects with a ``tolist`` method (numpy arrays and scalars) as lists or
            numbers.
        log_time : float
            Receive time, in seconds since the epoch.
        publish_time : float, optional
            Publish time, in seconds since the epoch; the log time by default.

        Raises
        ------
        KeyError
            If the topic has no channel.
        ValueError
            If a time is negative or not finite, or the recorder is closed.
        TypeError
            If the message cannot be JSON-encoded.
        """
        log_ns = _to_ns(log_time, "log_time")
        publish_ns = log_ns if publish_time is None else _to_ns(publish_time, "publish_time")
        with self._lock:
            self._check_open()
            channel = self._channels.get(topic)
            if channel is None:
                raise KeyError(f"no channel for topic {topic!r}: call add_channel first")
            data = _encode(obj)
            self._writer.add_message(
                channel_id=channel.id,
                log_time=log_ns,
                data=data,
                publish_time=publish_ns,
                sequence=channel.sequence,
            )
            channel.sequence = (channel.sequence + 1) % (1 << 32)
            self._dirty = True
            if time.monotonic() - self._last_flush >= self._flush_interval:
                self._flush_locked()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write an MCAP metadata record (string key/value pairs) and flush it at once.

        Parameters
        ----------
        name : str
            Name of the metadata record, for example ``"run"``.
        data : dict[str, str]
            Its key/value pairs.

        Raises
        ------
        TypeError
            If a key or value is not a string.
        ValueError
            If the recorder is closed.
        """
        for key, value in data.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise TypeError(f"metadata {name!r} must map str to str, got {key!r}: {value!r}")
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name=name, data=dict(data))
            self._flush_locked()

    def flush(self) -> None:
        """Hand everything written so far to the operating system now.

        Raises
        ------
        ValueError
            If the recorder is closed.
        """
        with self._lock:
            self._check_open()
            self._flush_locked()

    def close(self) -> None:
        """Write the summary and footer and close the file; later calls do nothing.

        Raises
        ------
        BaseException
            An error that a background flush met, if it has not been raised yet.
        """
        if self._closed:
            return
        self._stop.set()
        if self._flusher is not None:
            self._flusher.join()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._finish_writer()
                self._file.flush()
            finally:
                self._file.close()
            self._raise_flush_error()

    # -- internals -------------------------------------------------------------------------

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"recorder of {self.path} is closed")
        self._raise_flush_error()

    def _raise_flush_error(self) -> None:
        error, self._flush_error = self._flush_error, None
        if error is not None:
            raise error

    def _flush_locked(self) -> None:
        self._flush_writer()
        self._dirty = False
        self._last_flush = time.monotonic()
        self.flush_count += 1
        self._flushed.notify_all()

    def wait_for_flush(self, after: int, timeout: float) -> bool:
        """Wait until a flush after the ``after``-th has happened; False on timeout."""
        with self._flushed:
            return self._flushed.wait_for(lambda: self.flush_count > after, timeout)

    def _flush_periodically(self) -> None:
        while not self._stop.wait(self._flush_interval):
            with self._lock:
                if self._closed or not self._dirty:
                    continue
                try:
                    self._flush_locked()
                except Exception as error:  # kept for the next call of the owner
                    self._flush_error = error
                    return


# -- encoding ------------------------------------------------------------------------------


def _to_ns(seconds: float, what: str) -> int:
    """Convert float seconds since the epoch to the nearest integer nanosecond."""
    if not math.isfinite(seconds) or seconds < 0:
        raise ValueError(f"{what} must be a finite number of seconds >= 0, got {seconds!r}")
    whole = math.floor(seconds)
    ns = whole * NS_PER_S + round((seconds - whole) * NS_PER_S)  # seconds - whole is exact
    if ns >= 1 << 64:
        raise ValueError(f"{what} {seconds!r} is too far in the future")
    return ns


def _json_default(obj: Any) -> Any:
    """Encode what :mod:`json` does not know: mappings, numpy arrays and scalars."""
    if isinstance(obj, Mapping):
        return dict(obj)
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serializable")


def _finite(obj: Any) -> Any:
    """Copy of a JSON-able value with non-finite floats replaced by ``None``."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {key: _finite(value) for key, value in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(value) for value in obj]
    if callable(getattr(obj, "tolist", None)):
        return _finite(obj.tolist())
    return obj


def _encode(obj: Mapping[str, Any]) -> bytes:
    """JSON-encode a message compactly, writing non-finite floats as ``null``."""
    value = obj if isinstance(obj, dict) else dict(obj)
    try:
        text = json.dumps(value, separators=(",", ":"), allow_nan=False, default=_json_default)
    except ValueError:  # NaN or infinity somewhere (or a cycle, which fails again below)
        text = json.dumps(
            _finite(value), separators=(",", ":"), allow_nan=False, default=_json_default
        )
    return text.encode()
