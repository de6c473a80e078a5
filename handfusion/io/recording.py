"""Session recordings: every stream of a session in one crash-safe MCAP file.

A session has several streams (``glove``, ``imu/hand``, ``depth``, ``truth/glove``, ...), each
at its own rate, each sample a set of fixed-shape numeric fields with a float64 timestamp in
seconds.  :class:`RecordingWriter` appends batches as they arrive and ends an MCAP chunk (and
flushes it to the OS) at least every ``flush_interval_s`` of wall-clock time and of each stream's
timestamps, so a writer killed mid-session leaves a file that :func:`read_recording` opens with
everything but at most the last ``flush_interval_s``.  The layout is documented, byte by byte,
in ``docs/recording.md``; :data:`SCHEMA_VERSION` versions it.
"""

from __future__ import annotations

import json
import math
import os
import struct
import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from types import MappingProxyType

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from ..errors import RecordingError

#: Version of the layout in ``docs/recording.md``; readers refuse newer files.
SCHEMA_VERSION = 1

#: MCAP profile, metadata record name, and the channel repeating the session metadata.
PROFILE = "handfusion"
METADATA_NAME = "handfusion"
METADATA_TOPIC = "session/metadata"
#: Schema and message encoding of the data channels (the batch layout below).
BATCH_ENCODING = "handfusion.batch"

_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
_BATCH_HEADER = struct.Struct("<II")  # n samples, n fields
_MAX_MESSAGE_BYTES = 4 << 20  # larger batches are split into several messages
_CHUNK_BYTES = 8 << 20  # MCAP ends a chunk past this size even before the time rules do
_COMPRESSION = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD}


# --------------------------------------------------------------------------- stream specs


@dataclass(frozen=True)
class StreamSpec:
    """What one stream holds: named fixed-shape fields per sample, at a nominal rate.

    ``fields`` maps field name to ``(dtype, per-sample shape)``, e.g. ``{"depth": ("uint16",
    (240, 320))}``; its order is the order of the bytes in a message.  ``units`` maps field name
    to unit (``"rad/s"``, ``"mm"``, ...; ``""`` where none is given).  Dtypes are normalised to
    numpy names (``"<f4"`` becomes ``"float32"``); only bool, integer and float dtypes are allowed.
    """

    name: str
    fields: Mapping[str, tuple[str, tuple[int, ...]]]
    rate_hz: float
    units: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self):
        name = self.name
        if not isinstance(name, str) or not name or name != name.strip("/ ") or name.startswith("session/"):
            raise ValueError(f"stream name {name!r}: expected a non-empty name like 'imu/hand', not under 'session/'")
        fields = {}
        for fname, value in dict(self.fields).items():
            where = f"stream {name!r}, field {fname!r}"
            if not isinstance(fname, str) or not fname.isidentifier() or fname == "timestamps":
                raise ValueError(f"{where}: a field name must be a Python identifier other than 'timestamps'")
            try:
                dtype_text, shape = value
                dtype = np.dtype(dtype_text)
                shape = tuple(int(s) for s in shape)
            except (TypeError, ValueError):
                raise ValueError(f"{where}: expected (dtype, shape), got {value!r}") from None
            if dtype.kind not in "biuf":
                raise ValueError(f"{where}: dtype {dtype} is not bool, integer or float")
            if any(s < 1 for s in shape):
                raise ValueError(f"{where}: shape {shape} has a dimension below 1")
            fields[fname] = (dtype.name, shape)
        if not fields:
            raise ValueError(f"stream {name!r}: no fields")
        rate = float(self.rate_hz)
        if not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"stream {name!r}: rate_hz must be a positive number, got {self.rate_hz!r}")
        units = dict(self.units)
        unknown = sorted(set(units) - set(fields))
        if unknown:
            raise ValueError(f"stream {name!r}, field {unknown[0]!r}: has a unit but is not a field")
        units = {f: str(units.get(f, "")) for f in fields}
        object.__setattr__(self, "fields", MappingProxyType(fields))
        object.__setattr__(self, "rate_hz", rate)
        object.__setattr__(self, "units", MappingProxyType(units))

    def __hash__(self):
        return hash((self.name, tuple(self.fields.items()), self.rate_hz, tuple(self.units.items())))

    @cached_property
    def sample_nbytes(self) -> int:
        """Bytes of one sample's fields (timestamp excluded)."""
        return sum(np.dtype(d).itemsize * math.prod(s) for d, s in self.fields.values())

    def to_json(self) -> dict:
        """The spec as stored in the file (field order kept as a list)."""
        return {
            "name": self.name,
            "rate_hz": self.rate_hz,
            "fields": [{"name": f, "dtype": d, "shape": list(s), "unit": self.units[f]} for f, (d, s) in self.fields.items()],
        }

    @classmethod
    def from_json(cls, data: dict) -> StreamSpec:
        return cls(
            name=data["name"],
            fields={f["name"]: (f["dtype"], tuple(f["shape"])) for f in data["fields"]},
            rate_hz=data["rate_hz"],
            units={f["name"]: f["unit"] for f in data["fields"]},
        )


def _le(dtype_name: str) -> np.dtype:
    return np.dtype(dtype_name).newbyteorder("<")


def _cast(values: np.ndarray, dtype: np.dtype, where: str) -> np.ndarray:
    """``values`` as ``dtype`` if no value changes (floats may round to a narrower float)."""
    if values.dtype == dtype:
        return values
    if np.can_cast(values.dtype, dtype, "safe"):
        return values.astype(dtype)
    src, dst = values.dtype.kind, dtype.kind
    if (src in "iu" and dst in "iuf") or (src == "f" and dst == "f"):
        with np.errstate(all="ignore"):
            out = values.astype(dtype)
            ok = (np.isinf(out) <= np.isinf(values)) if src == "f" else (out.astype(values.dtype) == values)
        if ok.all():
            return out
        raise ValueError(f"{where}: values do not fit {dtype} (cast from {values.dtype} would change them)")
    raise ValueError(f"{where}: cannot cast {values.dtype} to {dtype} safely")


# --------------------------------------------------------------------------- writing


class _StreamState:
    __slots__ = ("spec", "channel", "dtypes", "last_t", "sequence", "chunk_first_t")

    def __init__(self, spec: StreamSpec, channel: int):
        self.spec = spec
        self.channel = channel
        self.dtypes = {f: _le(d) for f, (d, _) in spec.fields.items()}
        self.last_t = -math.inf
        self.sequence = 0
        self.chunk_first_t = None  # first timestamp buffered in the open chunk


def _metadata_crc(record: Mapping[str, str]) -> int:
    """CRC-32 of the metadata record's values, stored beside them under ``crc32``."""
    return zlib.crc32("\n".join(record[k] for k in ("schema_version", "streams", "session")).encode())


def _log_time_ns(t: float) -> int:
    return min(max(round(t * 1e9), 0), 2**64 - 1)


class RecordingWriter:
    """Appends batches of samples to a new recording at ``path`` (overwritten).

    The session ``metadata`` (a JSON-serialisable dict) and the stream specs are written and
    flushed before any data.  The open chunk is ended and flushed to the OS before its buffered
    data of any stream would span more than ``flush_interval_s`` seconds of timestamps, and after
    a write once ``flush_interval_s`` of wall-clock time has passed since the last flush (``clock``,
    seconds: ``time.monotonic`` unless a test gives its own).
    ``compression`` is ``"lz4"`` (default), ``"zstd"`` or ``"none"``; ``fsync=True`` also
    ``os.fsync``\\s at each flush (survives power loss, not only a killed process).  Not thread-safe.
    """

    def __init__(
        self,
        path,
        metadata: dict,
        streams: Sequence[StreamSpec],
        flush_interval_s: float = 0.5,
        *,
        compression: str = "lz4",
        fsync: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.path = Path(path)
        self._clock = clock
        self.flush_interval_s = float(flush_interval_s)
        if not (math.isfinite(self.flush_interval_s) and self.flush_interval_s > 0):
            raise ValueError(f"flush_interval_s must be a positive number of seconds, got {flush_interval_s!r}")
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {', '.join(_COMPRESSION)}, got {compression!r}")
        specs = list(streams)
        if not all(isinstance(s, StreamSpec) for s in specs):
            raise ValueError("streams must be StreamSpec objects")
        names = [s.name for s in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"stream names must be unique, got {names}")
        if not isinstance(metadata, dict):
            raise ValueError(f"{self.path}: metadata must be a dict, got {type(metadata).__name__}")
        try:
            session_json = json.dumps(metadata, allow_nan=False, ensure_ascii=False)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{self.path}: metadata is not JSON-serialisable ({exc})") from None
        streams_json = json.dumps([s.to_json() for s in specs])

        self._fsync = fsync
        self._closed = True
        try:
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot write ({exc.strerror})") from None
        self._closed = False
        self._writer = Writer(self._file, chunk_size=_CHUNK_BYTES, compression=_COMPRESSION[compression])
        self._streams: dict[str, _StreamState] = {}
        try:
            self._start(specs, metadata, session_json, streams_json)
        except BaseException:
            self._closed = True
            self._file.close()
            raise

    def _start(self, specs, metadata, session_json: str, streams_json: str) -> None:
        with self._io():
            self._writer.start(profile=PROFILE, library="handfusion")
            # 1. A Metadata record straight after the header, outside any chunk.
            record = {"schema_version": str(SCHEMA_VERSION), "streams": streams_json, "session": session_json}
            self._writer.add_metadata(METADATA_NAME, {**record, "crc32": str(_metadata_crc(record))})
            # 2. Schemas, channels and a repeat of the metadata as the first message: the first chunk.
            meta_channel = self._writer.register_channel(METADATA_TOPIC, "json", 0)
            for spec in specs:
                schema = self._writer.register_schema(
                    f"handfusion/{spec.name}",
                    BATCH_ENCODING,
                    json.dumps({"layout": BATCH_ENCODING, "schema_version": SCHEMA_VERSION, **spec.to_json()}).encode(),
                )
                channel = self._writer.register_channel(spec.name, BATCH_ENCODING, schema, {"rate_hz": repr(spec.rate_hz)})
                self._streams[spec.name] = _StreamState(spec, channel)
            payload = {"schema_version": SCHEMA_VERSION, "streams": json.loads(streams_json), "session": metadata}
            self._writer.add_message(meta_channel, 0, json.dumps(payload, allow_nan=False).encode(), 0)
            self._flush()

    # -- context manager
    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _io(self):
        return _WrapOSError(self.path)

    def write(self, stream: str, timestamps, /, **fields) -> None:
        """Append a batch: ``timestamps (n,)`` float64 s, each field ``(n, *shape)`` of its spec.

        A scalar timestamp writes one sample whose fields have the bare per-sample shape.
        Timestamps must be finite and non-decreasing within the stream.  Raises ``ValueError``
        naming the stream and field for an unknown stream, a missing or unknown field, a wrong
        shape or a dtype that cannot be cast without changing values.
        """
        if self._closed:
            raise ValueError(f"{self.path}: the recording is closed")
        state = self._streams.get(stream)
        if state is None:
            raise ValueError(f"unknown stream {stream!r} (streams: {', '.join(self._streams) or 'none'})")
        spec = state.spec
        ts = np.asarray(timestamps, dtype=np.float64)
        single = ts.ndim == 0
        ts = ts.reshape(1) if single else ts
        if ts.ndim != 1:
            raise ValueError(f"stream {stream!r}, timestamps: expected shape (n,), got {ts.shape}")
        n = len(ts)
        missing = [f for f in spec.fields if f not in fields]
        if missing:
            raise ValueError(f"stream {stream!r}, field {missing[0]!r}: missing")
        unknown = [f for f in fields if f not in spec.fields]
        if unknown:
            raise ValueError(
                f"stream {stream!r}, field {unknown[0]!r}: not a field of this stream (fields: {', '.join(spec.fields)})"
            )
        arrays = []
        for fname, (_, shape) in spec.fields.items():
            where = f"stream {stream!r}, field {fname!r}"
            a = np.asarray(fields[fname])
            if single:
                a = a[np.newaxis]
            if a.shape != (n, *shape):
                expected, got = (shape, a.shape[1:]) if single else ((n, *shape), a.shape)
                raise ValueError(f"{where}: expected shape {expected}, got {got}")
            arrays.append(np.ascontiguousarray(_cast(a, state.dtypes[fname], where)))
        if n == 0:
            return
        if not np.isfinite(ts).all():
            raise ValueError(f"stream {stream!r}, timestamps: not all finite")
        if ts[0] < state.last_t or (n > 1 and (np.diff(ts) < 0).any()):
            raise ValueError(
                f"stream {stream!r}, timestamps: must not decrease (last written {state.last_t}, batch starts {ts[0]})"
            )
        ts = np.ascontiguousarray(ts, "<f8")

        per_sample = 8 + spec.sample_nbytes
        max_n = max(1, (_MAX_MESSAGE_BYTES - _BATCH_HEADER.size) // per_sample)
        interval = self.flush_interval_s
        with self._io():
            i = 0
            while i < n:
                # A piece spans less than the flush interval and stays under the message size cap.
                j = n if n == 1 else min(n, i + max_n, max(i + 1, int(np.searchsorted(ts, ts[i] + interval, side="left"))))
                if state.chunk_first_t is not None and ts[j - 1] - state.chunk_first_t > interval:
                    self._flush()
                data = b"".join([_BATCH_HEADER.pack(j - i, len(arrays)), ts[i:j].data, *(a[i:j].data for a in arrays)])
                log_time = _log_time_ns(float(ts[i]))
                self._writer.add_message(state.channel, log_time, data, log_time, state.sequence & 0xFFFFFFFF)
                state.sequence += 1
                if state.chunk_first_t is None:
                    state.chunk_first_t = float(ts[i])
                i = j
            state.last_t = float(ts[-1])
            if self._clock() - self._last_flush >= interval:
                self._flush()

    def flush(self) -> None:
        """End the open chunk and hand everything to the OS now (``os.fsync`` too if asked)."""
        if not self._closed:
            with self._io():
                self._flush()

    def _flush(self) -> None:
        self._writer.flush()  # ends the chunk in progress and flushes the Python buffer
        if self._fsync:
            os.fsync(self._file.fileno())
        for state in self._streams.values():
            state.chunk_first_t = None
        self._last_flush = self._clock()

    def close(self) -> None:
        """Write the last chunk and the summary (indexes, statistics) and close the file."""
        if self._closed:
            return
        self._closed = True
        try:
            with self._io():
                self._writer.finish()
                self._file.flush()
                if self._fsync:
                    os.fsync(self._file.fileno())
        finally:
            self._file.close()


class _WrapOSError:
    def __init__(self, path: Path):
        self.path = path

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if isinstance(exc, OSError):
            raise RecordingError(f"{self.path}: cannot write ({exc.strerror or exc})") from None
        return False


# --------------------------------------------------------------------------- the loaded recording


class FrameField:
    """A stream field left on disk (``read_recording(path, on_disk=...)``): ``(n, *shape)`` samples
    decoded one chunk at a time as they are indexed, so a long depth stream never sits in memory.

    ``field[i]`` is one read-only sample; any other index (a slice, indices, a mask) and
    ``np.asarray(field)`` read the samples it names into one array.  The chunks are read again
    from the file, their CRCs checked; the one read last is kept (in-order access reads each once).
    """

    def __init__(self, path: Path, spec: StreamSpec, field_name: str, channel_id: int, parts: list[tuple[int, int, int]]):
        """``parts``: ``(chunk offset, ordinal of the message among this channel's in the chunk, samples)``."""
        dtype, shape = spec.fields[field_name]
        self._path, self._spec, self._channel, self._parts = path, spec, channel_id, parts
        self._k = list(spec.fields).index(field_name)
        self._starts = np.cumsum([0] + [n for _, _, n in parts])
        self.dtype = np.dtype(dtype)
        self.shape = (int(self._starts[-1]), *shape)
        self._cached: tuple[int, list] | None = None

    ndim = property(lambda self: len(self.shape))
    size = property(lambda self: math.prod(self.shape))
    nbytes = property(lambda self: self.size * self.dtype.itemsize)

    def __len__(self) -> int:
        return self.shape[0]

    def _chunk(self, offset: int) -> list:
        """This field of each of the channel's messages in the chunk at ``offset``."""
        if self._cached is None or self._cached[0] != offset:
            self._cached = None  # the old chunk's arrays go before the next is read
            with open(self._path, "rb") as f:
                f.seek(offset)
                opcode, _ = struct.unpack("<BQ", f.read(9))
                if opcode != Opcode.CHUNK:
                    raise RecordingError(f"{self._path}: no chunk at offset {offset} any more (the file changed?)")
                chunk = Chunk.read(ReadDataStream(f))
            messages = [
                r for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message) and r.channel_id == self._channel
            ]
            self._cached = (offset, [_readonly(_decode_batch(self._spec, m.data)[1][self._k], self.dtype) for m in messages])
        return self._cached[1]

    def __getitem__(self, index):
        if isinstance(index, (int, np.integer)):
            i = int(index) + (len(self) if index < 0 else 0)
            if not 0 <= i < len(self):
                raise IndexError(f"index {index} is out of range for {len(self)} samples")
            k = int(np.searchsorted(self._starts, i, side="right")) - 1
            offset, ordinal, _ = self._parts[k]
            return self._chunk(offset)[ordinal][i - self._starts[k]]
        rows = np.arange(len(self))[index]
        out = np.empty((len(rows), *self.shape[1:]), self.dtype)
        for j, i in enumerate(rows.reshape(-1)):
            out[j] = self[int(i)]
        return out.reshape(rows.shape + self.shape[1:])

    def __array__(self, dtype=None, copy=None):
        a = self[:]
        return a if dtype is None else a.astype(dtype)


@dataclass(frozen=True, eq=False)
class Stream:
    """One stream, loaded: ``timestamps (n,)`` float64 s and ``fields[name] (n, *shape)``, read-only
    (a :class:`FrameField` for a field left on disk)."""

    spec: StreamSpec
    timestamps: np.ndarray
    fields: Mapping[str, np.ndarray]

    def __getitem__(self, field_name: str) -> np.ndarray:
        try:
            return self.fields[field_name]
        except KeyError:
            raise KeyError(f"stream {self.spec.name!r} has no field {field_name!r} (fields: {', '.join(self.fields)})") from None

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def duration_s(self) -> float:
        """Last minus first timestamp (0 with fewer than 2 samples)."""
        return float(self.timestamps[-1] - self.timestamps[0]) if len(self.timestamps) > 1 else 0.0

    @property
    def rate_hz(self) -> float:
        """Measured rate, ``(n - 1) / duration_s``; NaN with fewer than 2 samples or zero duration."""
        d = self.duration_s
        return (len(self.timestamps) - 1) / d if d > 0 else math.nan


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


# --------------------------------------------------------------------------- reading


class _Corrupt(Exception):
    """A record that does not decode: the readable prefix ends before it."""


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


def _readonly(a: np.ndarray, dtype) -> np.ndarray:
    a = np.asarray(a, dtype=dtype)  # little-endian file order to native (a no-op on x86/ARM)
    if a.base is not None or not a.flags.writeable:
        a = a.copy()
    a.setflags(write=False)
    return a


def _decode_batch(spec: StreamSpec, data: bytes):
    """``(timestamps (n,), [field (n, *shape), ...])`` views of one message's bytes."""
    if len(data) < _BATCH_HEADER.size:
        raise _Corrupt(f"stream {spec.name!r}: message of {len(data)} bytes")
    n, n_fields = _BATCH_HEADER.unpack_from(data)
    if n_fields != len(spec.fields) or len(data) != _BATCH_HEADER.size + n * (8 + spec.sample_nbytes):
        raise _Corrupt(f"stream {spec.name!r}: message size does not match its header")
    offset = _BATCH_HEADER.size
    ts = np.frombuffer(data, "<f8", n, offset)
    offset += 8 * n
    arrays = []
    for dtype, shape in spec.fields.values():
        dt = _le(dtype)
        count = n * math.prod(shape)
        arrays.append(np.frombuffer(data, dt, count, offset).reshape(n, *shape))
        offset += count * dt.itemsize
    return ts, arrays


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


# --------------------------------------------------------------------------- summary text


def _abbreviate(value, width: int = 72) -> str:
    text = json.dumps(value, ensure_ascii=False) if not isinstance(value, str) else value
    return text if len(text) <= width else text[: width - 3] + "..."


def describe(recording: Recording) -> str:
    """A human summary: streams (samples, measured rate, duration, fields), metadata, completeness."""
    lines = [f"{recording.path}  (handfusion recording, schema version {recording.schema_version})", "streams:"]
    width = max((len(n) for n in recording.streams), default=0)
    for name, stream in recording.streams.items():
        rate = stream.rate_hz
        rate_text = f"{rate:8.2f} Hz" if math.isfinite(rate) else "     n/a Hz"
        lines.append(
            f"  {name:<{width}}  {len(stream):8d} samples  {rate_text}  {stream.duration_s:9.3f} s"
            f"  (nominal {stream.spec.rate_hz:g} Hz)"
        )
        fwidth = max(len(f) for f in stream.spec.fields)
        for fname, (dtype, shape) in stream.spec.fields.items():
            unit = stream.spec.units[fname]
            lines.append(f"      {fname:<{fwidth}}  {dtype:<7}  {str(shape):<12}  {unit or '-'}")
    lines.append("metadata:")
    if not recording.metadata:
        lines.append("  (none)")
    for key, value in recording.metadata.items():
        lines.append(f"  {key}: {_abbreviate(value)}")
    if recording.complete:
        lines.append("complete: yes")
    else:
        lines.append(f"complete: no (cut short — {recording.n_samples} samples kept)")
    return "\n".join(lines)


__all__ = [
    "SCHEMA_VERSION",
    "RecordingError",
    "StreamSpec",
    "RecordingWriter",
    "Stream",
    "Recording",
    "read_recording",
    "describe",
]
