"""A loaded stream: :class:`Stream` (timestamps and read-only fields) and :class:`FrameField`.

A :class:`FrameField` is a field left on disk (``read_recording(path, on_disk=...)``): it decodes
the chunks that hold the samples asked for, one chunk at a time, so a long depth stream never sits
in memory.  Finding the chunks and checking the file is the reader's work; this module owns only
what a caller holds afterwards.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from ...errors import RecordingError
from .schema import StreamSpec, _decode_batch, _readonly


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
