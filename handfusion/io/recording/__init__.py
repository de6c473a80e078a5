"""Session recordings: every stream of a session in one crash-safe MCAP file.

A session has several streams (``glove``, ``imu/hand``, ``depth``, ``truth/glove``, ...), each
at its own rate, each sample a set of fixed-shape numeric fields with a float64 timestamp in
seconds.  :class:`RecordingWriter` appends batches as they arrive and ends an MCAP chunk (and
flushes it to the OS) at least every ``flush_interval_s`` of wall-clock time and of each stream's
timestamps, so a writer killed mid-session leaves a file that :func:`read_recording` opens with
everything but at most the last ``flush_interval_s``.  The layout is documented, byte by byte,
in ``docs/recording.md``; :data:`SCHEMA_VERSION` versions it.

Its parts, by concern: ``schema`` (stream specs, the batch layout, the format's constants),
``writer`` (:class:`RecordingWriter`), ``reader`` (:func:`read_recording`, :class:`Recording`),
``loaded`` (:class:`Stream`, :class:`FrameField`) and ``describe`` (the human summary).  The names
below are the package's public ones; import them from here.
"""

from ...errors import RecordingError
from .describe import describe
from .loaded import FrameField, Stream
from .reader import Recording, read_recording
from .schema import SCHEMA_VERSION, StreamSpec
from .writer import RecordingWriter

__all__ = [
    "SCHEMA_VERSION",
    "RecordingError",
    "StreamSpec",
    "RecordingWriter",
    "Stream",
    "FrameField",
    "Recording",
    "read_recording",
    "describe",
]
