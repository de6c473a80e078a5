"""Reading a recording: :func:`read_recording` and the :class:`Recording` it returns.

It owns the two ways through a file: the indexed read of a whole file (summary, chunk indexes,
CRCs checked) and, for a file cut short or damaged, the prefix read that keeps every message up
to the first record that does not decode (``Recording.complete`` is then ``False``).  A file
that is not a readable handfusion recording raises :class:`~handfusion.errors.RecordingError`
naming it.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

from ...errors import RecordingError
from .loaded import FrameField, Stream
from .schema import (
    _FOOTER_BYTES,
    _MAGIC,
    METADATA_NAME,
    METADATA_TOPIC,
    SCHEMA_VERSION,
    StreamSpec,
    _Corrupt,
    _decode_batch,
    _metadata_crc,
    _readonly,
)


@dataclass(frozen=True, eq=False)
class Recording:
    """A recording fully loaded into read-only numpy arrays.

    ``complete`` is ``False`` when the file was cut short (the writer died) or its summary is
    missing or corrupt; ``streams`` then hold the complete prefix that was on disk.
    """

    path: Path
    metadata: dict
    schema_version: int
    complete: bool
    streams: Mapping[str, Stream]

    @classmethod
    def open(cls, path, on_disk: Sequence[str] = ()) -> Recording:
        """Load ``path``; raise :class:`RecordingError` if it is not a readable handfusion recording.

        The fields of the streams named in ``on_disk`` stay on disk (:class:`FrameField`) where the
        file is whole; a damaged file is loaded whole, what of it is readable."""
        return _read(Path(path), frozenset(on_disk))

    def __getitem__(self, stream: str) -> Stream:
        try:
            return self.streams[stream]
        except KeyError:
            raise KeyError(f"{self.path}: no stream {stream!r} (streams: {', '.join(self.streams)})") from None

    @property
    def n_samples(self) -> int:
        """Samples in all streams together."""
        return sum(len(s) for s in self.streams.values())


def read_recording(path, on_disk: Sequence[str] = ()) -> Recording:
    """Load a recording (see :meth:`Recording.open`)."""
    return Recording.open(path, on_disk)


try:  # errors the compression libraries raise for damaged chunks
    from zstandard import ZstdError as _ZstdError
except ImportError:  # pragma: no cover
    _ZstdError = _Corrupt
#: What the mcap library and the decoders may raise on malformed bytes (RecordingError is re-raised first).
_PARSE_ERRORS = (
    McapError,
    _Corrupt,
    _ZstdError,
    ValueError,
    struct.error,
    EOFError,
    RuntimeError,
    KeyError,
    IndexError,
    TypeError,
    OverflowError,
    MemoryError,
)


class _Collector:
    """Gathers metadata and decoded batches from records in file order."""

    def __init__(self, path: Path, on_disk: frozenset = frozenset()):
        self.path = path
        self.on_disk = on_disk
        self.chunk_offset: int | None = None  # of the chunk whose messages come now (indexed reads)
        self._in_chunk: dict[str, int] = {}  # messages of each stream seen in that chunk
        self.channels: dict[str, int] = {}
        self.version = None
        self.session = None
        self.specs: dict[str, StreamSpec] = {}
        self.topics: dict[int, str] = {}
        self.parts: dict[str, list] = {}
        self.next_sequence: dict[str, int] = {}

    def _set_metadata(self, version, streams, session) -> None:
        if self.version is not None:
            return
        try:
            version = int(version)
        except (TypeError, ValueError):
            raise RecordingError(
                f"{self.path}: not a handfusion recording (schema_version {version!r} is not a number)"
            ) from None
        if version > SCHEMA_VERSION:
            raise RecordingError(
                f"{self.path}: schema version {version} is newer than this handfusion reads (up to {SCHEMA_VERSION}); upgrade handfusion"
            )
        if version < 1:
            raise RecordingError(f"{self.path}: not a handfusion recording (schema_version {version})")
        try:
            specs = [StreamSpec.from_json(s) for s in streams]
        except (TypeError, ValueError, KeyError) as exc:
            raise RecordingError(f"{self.path}: bad stream spec in the session metadata ({exc})") from None
        if not isinstance(session, dict):
            raise RecordingError(f"{self.path}: session metadata is not a JSON object")
        self.version, self.session = version, session
        self.specs = {s.name: s for s in specs}
        self.parts = {s.name: [] for s in specs}

    def metadata_record(self, record: Metadata) -> None:
        if record.name != METADATA_NAME or self.version is not None:
            return
        m = record.metadata
        try:  # a record cut short or damaged lacks a key or fails its CRC (MCAP does not check these)
            if m["crc32"] != str(_metadata_crc(m)):
                return
            version, streams, session = m["schema_version"], json.loads(m["streams"]), json.loads(m["session"])
        except (KeyError, ValueError):
            return
        self._set_metadata(version, streams, session)

    def channel(self, record: Channel) -> None:
        self.topics.setdefault(record.id, record.topic)
        self.channels.setdefault(record.topic, record.id)

    def start_chunk(self, offset: int) -> None:
        self.chunk_offset, self._in_chunk = offset, {}

    def message(self, record: Message) -> None:
        topic = self.topics.get(record.channel_id)
        if topic is None:
            raise _Corrupt(f"message on undeclared channel {record.channel_id}")
        if topic == METADATA_TOPIC:
            if self.version is None:
                try:
                    payload = json.loads(record.data)
                    self._set_metadata(payload["schema_version"], payload["streams"], payload["session"])
                except (KeyError, TypeError, ValueError) as exc:
                    if isinstance(exc, RecordingError):
                        raise
            return
        spec = self.specs.get(topic)
        if spec is not None:
            # The writer numbers each stream's messages 0, 1, 2, ...: a gap or a repeat is a message lost
            # or doubled where no checksum saw it (a chunk whose CRC field itself was damaged to 0).
            expected = self.next_sequence.get(topic, 0)
            if record.sequence != expected:
                raise _Corrupt(f"stream {topic!r}: message {record.sequence} where {expected} was next")
            self.next_sequence[topic] = (expected + 1) & 0xFFFFFFFF
            ts, fields = _decode_batch(spec, record.data)
            if topic in self.on_disk and self.chunk_offset is not None:
                ordinal = self._in_chunk.get(topic, 0)
                self._in_chunk[topic] = ordinal + 1
                fields = (self.chunk_offset, ordinal, len(ts))  # where the samples are, not the samples
                ts = ts.copy()  # the message's bytes can go
            self.parts[topic].append((ts, fields))

    def result(self, complete: bool, stopped_at: str = "") -> Recording:
        """The loaded recording; ``stopped_at`` says what ended a prefix read early, if anything did."""
        if self.version is None:
            why = f"no session metadata before {stopped_at}" if stopped_at else "an MCAP file without handfusion session metadata"
            raise RecordingError(f"{self.path}: not a handfusion recording ({why})")
        streams = {}
        for name, spec in self.specs.items():
            parts = self.parts[name]
            ts = _readonly(np.concatenate([p[0] for p in parts]) if parts else np.empty(0), np.float64)
            fields = {}
            on_disk = bool(parts) and isinstance(parts[0][1], tuple)
            for k, (fname, (dtype, shape)) in enumerate(spec.fields.items()):
                if on_disk:
                    fields[fname] = FrameField(self.path, spec, fname, self.channels[name], [p[1] for p in parts])
                    continue
                a = np.concatenate([p[1][k] for p in parts]) if parts else np.empty((0, *shape))
                fields[fname] = _readonly(a, np.dtype(dtype))
            streams[name] = Stream(spec, ts, MappingProxyType(fields))
        return Recording(self.path, self.session, self.version, complete, MappingProxyType(streams))


def _read(path: Path, on_disk: frozenset = frozenset()) -> Recording:
    try:
        f = open(path, "rb")
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot read ({exc.strerror or exc})") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(len(_MAGIC))
        if size == 0:
            raise RecordingError(f"{path}: not a handfusion recording (empty file)")
        if head != _MAGIC:
            raise RecordingError(f"{path}: not a handfusion recording (not an MCAP file: wrong magic bytes)")
        if _summary_ok(f, size):
            try:
                return _read_indexed(f, path, size, on_disk)
            except RecordingError:
                raise
            except _PARSE_ERRORS:
                pass  # damaged in the middle: fall back to the readable prefix
        return _read_prefix(f, path, size)


def _summary_ok(f, size: int) -> bool:
    """Whether the file ends in a footer and magic whose summary CRC matches."""
    if size < 2 * len(_MAGIC) + _FOOTER_BYTES:
        return False
    f.seek(size - len(_MAGIC) - _FOOTER_BYTES)
    tail = f.read(len(_MAGIC) + _FOOTER_BYTES)
    opcode, length, summary_start, _, crc = struct.unpack_from("<BQQQI", tail)
    if opcode != 0x02 or length != 20 or tail[-len(_MAGIC) :] != _MAGIC or not (0 < summary_start < size):
        return False
    if crc:
        f.seek(summary_start)
        covered = size - len(_MAGIC) - 4 - summary_start
        if covered < 0 or zlib.crc32(f.read(covered)) != crc:
            return False
    return True


def _read_indexed(f, path: Path, size: int, on_disk: frozenset = frozenset()) -> Recording:
    """The normal path: metadata and chunks found through the summary's indexes, CRCs checked."""
    f.seek(0)
    reader = SeekingReader(f, validate_crcs=True, record_size_limit=size)
    summary = reader.get_summary()
    if summary is None or not summary.chunk_indexes:
        raise _Corrupt("no chunk index")
    collector = _Collector(path, on_disk)
    for record in reader.iter_metadata():
        collector.metadata_record(record)
    for channel in summary.channels.values():
        collector.channel(channel)
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        f.seek(index.chunk_start_offset)
        opcode, length = struct.unpack("<BQ", f.read(9))
        if opcode != Opcode.CHUNK or index.chunk_start_offset + 9 + length > size:
            raise _Corrupt(f"no chunk at offset {index.chunk_start_offset}")
        chunk = Chunk.read(ReadDataStream(f))
        collector.start_chunk(index.chunk_start_offset)
        for record in breakup_chunk(chunk, validate_crc=True):
            if isinstance(record, Message):
                collector.message(record)
    return collector.result(complete=True)


def _read_prefix(f, path: Path, size: int) -> Recording:
    """The fallback: records from the start, keeping every message up to the first damaged record."""
    f.seek(0)
    collector = _Collector(path)
    stopped_at = f"the file ends at byte {size} (cut short?)"
    try:
        for record in StreamReader(f, emit_chunks=True, record_size_limit=size).records:
            if isinstance(record, Metadata):
                collector.metadata_record(record)
            elif isinstance(record, Chunk):
                for inner in breakup_chunk(record, validate_crc=True):
                    _collect(collector, inner)
            elif isinstance(record, (Channel, Message)):  # written outside chunks (not by handfusion)
                _collect(collector, record)
            elif isinstance(record, (DataEnd, Footer)):
                stopped_at = ""  # the data section is whole; only the summary is missing or damaged
                break
    except RecordingError:
        raise
    except _PARSE_ERRORS as exc:
        if not isinstance(exc, EndOfFile) and f.tell() < size:  # stopped before the end: not just a cut
            detail = " ".join(str(exc).split())[:120]
            stopped_at = f"a damaged record ({type(exc).__name__}{': ' + detail if detail else ''})"
    return collector.result(complete=False, stopped_at=stopped_at)


def _collect(collector: _Collector, record) -> None:
    if isinstance(record, Channel):
        collector.channel(record)
    elif isinstance(record, Message):
        collector.message(record)
