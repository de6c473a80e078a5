"""Writing a recording: :class:`RecordingWriter` appends batches of samples to a new MCAP file.

It owns the crash-safety rules: the session metadata and stream specs go to disk before any
data, and the open chunk is ended and flushed at least every ``flush_interval_s`` of wall-clock
time and of each stream's timestamps, so a writer killed mid-session leaves a file the reader
opens with everything but the last interval.  What the bytes mean is ``schema``'s.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from mcap.writer import Writer

from ...errors import RecordingError
from .schema import (
    _BATCH_HEADER,
    _CHUNK_BYTES,
    _COMPRESSION,
    _MAX_MESSAGE_BYTES,
    BATCH_ENCODING,
    METADATA_NAME,
    METADATA_TOPIC,
    PROFILE,
    SCHEMA_VERSION,
    StreamSpec,
    _cast,
    _le,
    _metadata_crc,
)


class _StreamState:
    __slots__ = ("spec", "channel", "dtypes", "last_t", "sequence", "chunk_first_t")

    def __init__(self, spec: StreamSpec, channel: int):
        self.spec = spec
        self.channel = channel
        self.dtypes = {f: _le(d) for f, (d, _) in spec.fields.items()}
        self.last_t = -math.inf
        self.sequence = 0
        self.chunk_first_t = None  # first timestamp buffered in the open chunk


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
