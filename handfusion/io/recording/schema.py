"""The recording's format: stream specs, the batch layout of a message, and the checks on both.

This module owns what the bytes mean (``docs/recording.md`` documents them): the
:class:`StreamSpec` of a stream and its validation, :data:`SCHEMA_VERSION`, the MCAP profile,
topic and encoding names, the batch header, the CRC of the metadata record, and the decoding of
one message's bytes into read-only arrays.  The writer and the reader both build on it; neither
re-declares a constant of the layout.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from types import MappingProxyType

import numpy as np
from mcap.writer import CompressionType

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


def _metadata_crc(record: Mapping[str, str]) -> int:
    """CRC-32 of the metadata record's values, stored beside them under ``crc32``."""
    return zlib.crc32("\n".join(record[k] for k in ("schema_version", "streams", "session")).encode())


class _Corrupt(Exception):
    """A record that does not decode: the readable prefix ends before it."""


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
