"""What every live source hands on: timestamped :class:`Sample` s of the recording's streams.

A source (a serial glove, the IMUs, a depth camera, an emulator) produces samples of one or
more of the streams a recording holds (``glove``, ``imu/<segment>``, ``depth``; their fields as
in ``docs/recording.md``), stamped on one :class:`SessionClock` so the streams line up.  The
tracker, the recorder and the sinks only ever see samples, never a device.

A source never raises on device trouble once started: it reconnects, drops what it cannot
parse, and says so in its :class:`SourceStatus`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ..errors import SourceError as SourceError  # its home is errors; the sources import it from here
from ..io.recording.schema import StreamSpec


@dataclass(frozen=True, eq=False)
class Sample:
    """One sample of one stream.

    Attributes:
        stream: ``"glove"``, ``"imu/hand"``, ``"imu/forearm"``, ``"imu/upper_arm"`` or ``"depth"``.
        timestamp: s on the session clock.
        fields: per field of the stream's :class:`StreamSpec`, the per-sample array (glove
            ``readings (S,)`` pF; IMU ``gyro`` rad/s, ``accel`` m/s², ``mag`` uT, each ``(3,)``;
            depth ``depth (H, W)`` uint16 in the camera's depth unit).
    """

    stream: str
    timestamp: float
    fields: Mapping[str, np.ndarray]


@dataclass(frozen=True)
class SourceStatus:
    """How a source is doing: ``connected``; ``samples`` delivered; ``dropped`` lines or frames it
    could not use; ``reconnects``; ``issues``, one line each (newest last); ``finished``: a replay
    or an emulated device that has played everything it had."""

    connected: bool
    samples: int = 0
    dropped: int = 0
    reconnects: int = 0
    issues: tuple[str, ...] = ()
    finished: bool = False


class SessionClock:
    """Seconds since the session started, on the host's monotonic clock (shared by every source)."""

    def __init__(self, start: float | None = None):
        self.start = time.monotonic() if start is None else float(start)

    def now(self) -> float:
        return time.monotonic() - self.start


class Source(Protocol):
    """A live source of samples.

    ``streams`` and ``metadata`` are known once :meth:`start` returns (a camera's size and
    intrinsics, a glove's channel count); ``metadata`` is merged into the session metadata.
    """

    name: str

    @property
    def streams(self) -> Sequence[StreamSpec]: ...

    @property
    def metadata(self) -> dict: ...

    def start(self, clock: SessionClock) -> None:
        """Open the device; :class:`SourceError` if it cannot."""

    def poll(self, timeout_s: float = 0.0) -> list[Sample]:
        """The samples that arrived since the last call, in time order per stream (waits up to ``timeout_s`` for one)."""

    def status(self) -> SourceStatus: ...

    def close(self) -> None: ...
