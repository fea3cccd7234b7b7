"""MCAP logs of flockz runs: writing them crash-safely, reading them back, summarising them.

One channel per key expression, JSON messages with the JSON Schema of their type, log time =
receive time and publish time = the sender's stamp; a ``flockz.run`` metadata record and the
scenario as an attachment, so that any MCAP tool decodes every channel without flockz. The writer
closes and fsyncs a chunk at least every half second, so a crash loses about a second at most; a
file cut short is read up to its last complete record and reported truncated. Long flights can
be split into parts that the readers here read as one recording. The layout, the indexes and the
parts are described in docs/architecture.md, "Recordings"; commands read logs through
:mod:`flockz.logs.reader`.
"""

from __future__ import annotations

import json
import os
import platform
import struct
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, NamedTuple

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from flockz.bus import keys, wire
from flockz.model import scene

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
#: The scene channel's encoding: Foxglove's protobuf schema, as its SDK ships it.
SCENE_ENCODING = "protobuf"
RUN_METADATA = "flockz.run"
SCENARIO_ATTACHMENT = "scenario.toml"
DEFAULT_CHUNK_SIZE = 64 * 1024
DEFAULT_FLUSH_INTERVAL = 0.5
#: The summary's indexes (see the module docstring for why not per-message ones).
INDEX_TYPES = IndexType.CHUNK | IndexType.ATTACHMENT | IndexType.METADATA

_MEDIA_TYPES = {
    ".toml": "application/toml",
    ".json": "application/json",
    ".txt": "text/plain",
    ".md": "text/markdown",
}


class TruncatedLogError(Exception):
    """The log ends before its footer: it was cut short (e.g. the writer crashed)."""


def _media_type(name: str) -> str:
    return _MEDIA_TYPES.get(Path(name).suffix.lower(), "application/octet-stream")


def _stringify(values: Mapping[str, Any]) -> dict[str, str]:
    # MCAP metadata maps strings to strings: anything else is stored as JSON text.
    return {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True) for k, v in values.items()}


def type_for_topic(topic: str) -> str:
    """The message type recorded on ``topic`` (a flockz data key or a view topic): a wire type, or
    :data:`flockz.bus.keys.SCENE_TYPE` for the scene."""
    view = keys.view_kind(topic)
    if view == keys.SCENE:
        return keys.SCENE_TYPE
    kind = view or keys.parse_key(topic).kind
    msg_type = keys.MESSAGE_TYPE.get(kind)
    if msg_type is None:
        raise ValueError(f"{topic!r} is a liveliness key, it carries no messages")
    return msg_type


class McapLogger:
    """Writes a flockz MCAP log; use as a context manager or call :meth:`close`.

    Not for concurrent use from several threads without care: calls are serialised by a lock,
    but the recorder funnels samples through one thread anyway.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, Any] | None = None,
        attachments: Mapping[str, bytes] | None = None,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        flush_interval: float = DEFAULT_FLUSH_INTERVAL,
        compression: CompressionType = CompressionType.ZSTD,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._clock = clock
        self._flush_interval = flush_interval
        self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115  # closed in close()
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=compression,
                              index_types=INDEX_TYPES)
        self._writer.start(profile="", library=_library_id())
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self._dirty = False
        self._closed = False
        now = time.time_ns()
        if metadata is not None:
            self._writer.add_metadata(RUN_METADATA, _stringify(metadata))
        for name, data in (attachments or {}).items():
            self._writer.add_attachment(
                create_time=now,
                log_time=now,
                name=name,
                media_type=_media_type(name),
                data=bytes(data),
            )
        # The header, run metadata and scenario reach the disk before any message does.
        self._sync()
        self._last_flush = self._clock()

    def _channel(self, topic: str, msg_type: str | None) -> int:
        channel_id = self._channels.get(topic)
        if channel_id is not None:
            return channel_id
        msg_type = msg_type or type_for_topic(topic)
        is_scene = msg_type == keys.SCENE_TYPE
        schema_id = self._schemas.get(msg_type)
        if schema_id is None:
            if is_scene:
                name, encoding, data = scene.scene_schema()
            else:
                name, encoding = wire.schema_name(msg_type), SCHEMA_ENCODING
                data = wire.schema_bytes(msg_type)
            schema_id = self._writer.register_schema(name=name, encoding=encoding, data=data)
            self._schemas[msg_type] = schema_id
        channel_id = self._writer.register_channel(
            topic=topic,
            message_encoding=SCENE_ENCODING if is_scene else MESSAGE_ENCODING,
            schema_id=schema_id,
            metadata={"flockz.type": msg_type, "flockz.version": str(wire.VERSION)},
        )
        self._channels[topic] = channel_id
        self._sequence[channel_id] = 0
        return channel_id

    def log_bytes(
        self,
        topic: str,
        data: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        msg_type: str | None = None,
    ) -> None:
        """Append an already encoded (and validated) message on ``topic``.

        ``msg_type`` defaults to the type of the key; ``publish_time_ns`` to ``log_time_ns``.
        """
        with self._lock:
            self._check_open()
            channel_id = self._channel(topic, msg_type)
            self._sequence[channel_id] += 1
            self._writer.add_message(
                channel_id=channel_id,
                log_time=log_time_ns,
                data=data,
                publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
                sequence=self._sequence[channel_id] & 0xFFFFFFFF,
            )
            self.counts[topic] = self.counts.get(topic, 0) + 1
            self._dirty = True
            self._maybe_flush_locked()

    def log(
        self,
        topic: str,
        msg: Mapping[str, Any],
        log_time_ns: int,
        publish_time_ns: int | None = None,
        msg_type: str | None = None,
    ) -> None:
        """Encode ``msg`` (validating it) and append it on ``topic``."""
        msg_type = msg_type or type_for_topic(topic)
        self.log_bytes(topic, wire.encode(msg_type, msg), log_time_ns, publish_time_ns, msg_type)

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """Write a metadata record (non-string values stored as JSON) and sync it to disk."""
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name, _stringify(values))
            self._sync()

    def maybe_flush(self) -> bool:
        """Flush if messages have waited ``flush_interval`` or more; True if it flushed.

        Call this regularly even when no message arrives, so the last ones reach the disk.
        """
        with self._lock:
            if self._closed:
                return False
            return self._maybe_flush_locked()

    def flush(self) -> None:
        """Close the current chunk and make everything written so far durable."""
        with self._lock:
            self._check_open()
            self._sync()

    def close(self) -> None:
        """Write the summary and footer, sync and close the file (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
            finally:
                self._file.close()

    def _maybe_flush_locked(self) -> bool:
        if not self._dirty or self._clock() - self._last_flush < self._flush_interval:
            return False
        self._sync()
        return True

    def _sync(self) -> None:
        # Writer.flush() ends the open chunk and flushes Python's buffer; fsync reaches the disk.
        self._writer.flush()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._dirty = False
        self._last_flush = self._clock()

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"log {self.path} is closed")

    def __enter__(self) -> McapLogger:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _library_id() -> str:
    try:
        mcap_version = version("mcap")
    except PackageNotFoundError:
        mcap_version = "unknown"
    return f"flockz mcaplog (wire v{wire.VERSION}); mcap-python {mcap_version}"


# --- reading ------------------------------------------------------------------------------


class RawMessage(NamedTuple):
    """One recorded message, undecoded."""

    topic: str
    log_time: int
    publish_time: int
    data: bytes
    schema_name: str
    message_encoding: str = MESSAGE_ENCODING


@dataclass
class _ScanState:
    truncated: bool = True
    error: str | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)


# What a cut or corrupted file can raise while a record is parsed: short reads, bad lengths (one
# beyond what a read can take overflows), a chunk whose compressed bytes are incomplete or hit
# (zstandard raises its own error type, found by the fuzz test).
_READ_ERRORS: tuple[type[BaseException], ...] = (
    McapError, struct.error, EOFError, ValueError, OSError, MemoryError, OverflowError,
)
try:
    from zstandard import ZstdError

    _READ_ERRORS = (*_READ_ERRORS, ZstdError)
except ImportError:  # without zstandard the mcap reader cannot open zstd chunks at all
    pass


def _scan(path: str | Path, state: _ScanState) -> Iterator[RawMessage]:
    with open(path, "rb") as stream:
        try:
            size = os.fstat(stream.fileno()).st_size
            reader = StreamReader(stream, record_size_limit=max(size, 1))
            for record in reader.records:
                if isinstance(record, Message):
                    channel = state.channels.get(record.channel_id)
                    if channel is None:
                        state.error = f"message on unknown channel {record.channel_id}"
                        return
                    schema = state.schemas.get(channel.schema_id)
                    yield RawMessage(
                        channel.topic,
                        record.log_time,
                        record.publish_time,
                        record.data,
                        schema.name if schema is not None else "",
                        channel.message_encoding,
                    )
                elif isinstance(record, Schema):
                    state.schemas[record.id] = record
                elif isinstance(record, Channel):
                    state.channels[record.id] = record
                elif isinstance(record, Metadata):
                    state.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    state.attachments[record.name] = bytes(record.data)
                elif isinstance(record, Footer):
                    # Complete unless the closing magic after it is missing (the reader raises).
                    state.truncated = False
        except _READ_ERRORS as exc:
            state.truncated = True
            state.error = f"{type(exc).__name__}: {exc}"[:300]


def part_path(path: str | Path, part: int) -> Path:
    """The file of part ``part`` of the recording whose first part is ``path``."""
    path = Path(path)
    return path if part == 0 else path.with_name(f"{path.stem}.{part:03d}{path.suffix}")


def _recording_id(path: Path) -> tuple[str, str] | None:
    """(recording id, part) from a part's ``flockz.run`` record, read from the file's start."""
    try:
        with open(path, "rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            for record in StreamReader(stream, record_size_limit=max(size, 1)).records:
                if isinstance(record, Metadata) and record.name == RUN_METADATA:
                    meta = record.metadata
                    return (meta["recording"], meta.get("part", "0")) if "recording" in meta else None
                if isinstance(record, (Message, Footer)):
                    return None  # the run record comes before any message
    except _READ_ERRORS:
        return None
    return None


def log_parts(path: str | Path) -> list[Path]:
    """The files of the recording whose first part is ``path``, in order: ``path`` alone unless
    the recorder split it; a later part counts only if it carries the same recording id."""
    first = Path(path)
    ident = _recording_id(first)
    parts = [first]
    if ident is None:
        return parts
    while True:
        candidate = part_path(first, len(parts))
        if not candidate.exists() or _recording_id(candidate) != (ident[0], str(len(parts))):
            return parts
        parts.append(candidate)


def iter_raw(path: str | Path, *, strict: bool = True) -> Iterator[RawMessage]:
    """Every message of the log (all its parts) in file order, undecoded.

    A truncated file yields what is readable, then raises :class:`TruncatedLogError` if
    ``strict``, or just stops.
    """
    for part in log_parts(path):
        state = _ScanState()
        yield from _scan(part, state)
        if state.truncated:
            if strict:
                raise TruncatedLogError(f"{part}: {state.error or 'no footer'}")
            return


def read_log(path: str | Path, *, strict: bool = True) -> Iterator[tuple[str, int, int, dict[str, Any]]]:
    """``(topic, log_time_ns, publish_time_ns, message)`` for every message, in file order.

    Messages are parsed as strict JSON (see :func:`flockz.bus.wire.loads`); the protobuf channel
    of the scene is left out (:func:`iter_scenes`). See :func:`iter_raw` for
    ``strict``.
    """
    for raw in iter_raw(path, strict=strict):
        if raw.message_encoding != SCENE_ENCODING:
            yield raw.topic, raw.log_time, raw.publish_time, wire.loads(raw.data)


def iter_scenes(path: str | Path, *, strict: bool = True) -> Iterator[tuple[int, dict[str, Any]]]:
    """``(log_time_ns, scene)`` for every recorded scene, decoded with the Foxglove SDK's schema
    (:func:`flockz.model.scene.decode_scene`); see :func:`iter_raw` for ``strict``."""
    for raw in iter_raw(path, strict=strict):
        if raw.topic == keys.VIEW_TOPICS[keys.SCENE]:
            yield raw.log_time, scene.decode_scene(raw.data)


@dataclass
class LogSummary:
    """What :func:`summarize_log` found in a log."""

    path: str
    truncated: bool
    error: str | None
    message_count: int
    topics: dict[str, int]
    schemas: dict[str, str]
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, int]
    start_ns: int | None
    end_ns: int | None
    #: The files read: the recording's parts (see :func:`log_parts`).
    parts: list[str] = field(default_factory=list)


def summarize_log(path: str | Path) -> LogSummary:
    """Per-topic message counts, metadata, attachment sizes, time range and truncation of a
    recording, all its parts together (a later part's metadata record replaces an earlier one's
    of the same name: the recorder's last one holds the whole recording's figures).

    Reads sequentially (never seeks to a summary section), so a file cut short, or one still
    being written, is summarised up to its last complete record with ``truncated=True``.
    """
    topics: dict[str, int] = {}
    start: int | None = None
    end: int | None = None
    schemas: dict[str, str] = {}
    metadata: dict[str, dict[str, str]] = {}
    attachments: dict[str, int] = {}
    truncated, error = False, None
    parts = log_parts(path)
    for part in parts:
        state = _ScanState()
        for raw in _scan(part, state):
            topics[raw.topic] = topics.get(raw.topic, 0) + 1
            start = raw.log_time if start is None else min(start, raw.log_time)
            end = raw.log_time if end is None else max(end, raw.log_time)
        schemas.update({
            ch.topic: state.schemas[ch.schema_id].name if ch.schema_id in state.schemas else ""
            for ch in state.channels.values()
        })
        metadata.update(state.metadata)
        attachments.update({name: len(data) for name, data in state.attachments.items()})
        if state.truncated:
            truncated, error = True, state.error
            break
    return LogSummary(
        path=str(path),
        truncated=truncated,
        error=error,
        message_count=sum(topics.values()),
        topics=topics,
        schemas=schemas,
        metadata=metadata,
        attachments=attachments,
        start_ns=start,
        end_ns=end,
        parts=[str(p) for p in parts],
    )


def run_metadata(
    swarm: str, scenario: str | None = None, seed: int | None = None, extra: Mapping[str, Any] | None = None
) -> dict[str, str]:
    """The ``flockz.run`` metadata: scenario name, seed, software versions and swarm."""
    versions: dict[str, str] = {"wire": str(wire.VERSION), "python": platform.python_version()}
    for label, dist in (("flockz", "flockz"), ("zenoh", "eclipse-zenoh"), ("mcap", "mcap")):
        try:
            versions[label] = version(dist)
        except PackageNotFoundError:
            versions[label] = "unknown"
    values: dict[str, Any] = {
        "swarm": swarm,
        "scenario": scenario or "",
        "seed": "" if seed is None else str(seed),
        "versions": versions,
    }
    values.update(extra or {})
    return _stringify(values)


def read_attachment(path: str | Path, name: str) -> bytes | None:
    """The attachment ``name`` of the log (e.g. :data:`SCENARIO_ATTACHMENT`), or None."""
    state = _ScanState()
    for _ in _scan(path, state):
        pass
    return state.attachments.get(name)
