"""A recording played back as a live :class:`~handfusion.devices.samples.Source`.

Its samples keep the recording's own timestamps (so a replayed session still lines up with its
ground truth).  With ``realtime`` a sample is handed on once the session clock has reached it
(scaled by ``speed``); otherwise as fast as it is polled.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..devices.samples import Sample, SessionClock, SourceStatus
from ..io.recording.reader import Recording, read_recording

#: The streams a tracker consumes; a recording's ground truth and anything else stays behind.
INPUT_STREAMS = ("glove", "imu/hand", "imu/forearm", "imu/upper_arm", "depth")


class RecordingSource:
    """Replays a recording's input streams (:data:`INPUT_STREAMS`) in time order.

    Args:
        recording: a path or a loaded :class:`Recording`.
        realtime: pace the samples by the session clock (``speed`` times real time).
        batch_s: without ``realtime``, how many seconds of samples one :meth:`poll` returns.
        only: replay just these of :data:`INPUT_STREAMS` (e.g. ``("glove",)``).
    """

    def __init__(self, recording, realtime: bool = False, speed: float = 1.0, batch_s: float = 0.1, only=None):
        self.recording = recording if isinstance(recording, Recording) else read_recording(recording)
        if not speed > 0:
            raise ValueError(f"replay speed must be positive, got {speed}")
        self.name = f"replay:{Path(self.recording.path).name}"
        self.realtime, self.speed, self.batch_s = bool(realtime), float(speed), float(batch_s)
        unknown = sorted(set(only or ()) - set(INPUT_STREAMS))
        if unknown:
            raise ValueError(f"{self.name}: {unknown[0]!r} is not one of the input streams {', '.join(INPUT_STREAMS)}")
        names = [
            n
            for n in INPUT_STREAMS
            if n in self.recording.streams and len(self.recording.streams[n]) and (only is None or n in only)
        ]
        if not names:
            raise ValueError(f"{self.name}: the recording has none of the streams {', '.join(INPUT_STREAMS)}")
        self._names = names
        t = np.concatenate([np.asarray(self.recording.streams[n].timestamps, float) for n in names])
        kind = np.concatenate([np.full(len(self.recording.streams[n]), k) for k, n in enumerate(names)])
        index = np.concatenate([np.arange(len(self.recording.streams[n])) for n in names])
        order = np.lexsort((kind, t))  # ties: in INPUT_STREAMS order, as the batch tracker takes them
        self._t, self._kind, self._index = t[order], kind[order], index[order]
        self._next = 0
        self._clock: SessionClock | None = None

    @property
    def streams(self):
        return [self.recording.streams[n].spec for n in self._names]

    @property
    def metadata(self) -> dict:
        meta = dict(self.recording.metadata)
        meta.pop("truth", None)
        return meta

    @property
    def span_s(self) -> float:
        """Seconds from the first input sample to the last."""
        return float(self._t[-1] - self._t[0])

    @property
    def finished(self) -> bool:
        """True once every sample has been handed on."""
        return self._next >= len(self._t)

    def start(self, clock: SessionClock) -> None:
        self._clock = clock

    def _due(self) -> int:
        """Index one past the last sample due now."""
        if not self.realtime:
            if self._next >= len(self._t):
                return self._next
            return int(np.searchsorted(self._t, self._t[self._next] + self.batch_s, side="right"))
        clock = self._clock or SessionClock()
        return int(np.searchsorted(self._t, self._t[0] + clock.now() * self.speed, side="right"))

    def poll(self, timeout_s: float = 0.0) -> list[Sample]:
        stop = self._due()
        if stop <= self._next and self.realtime and not self.finished and timeout_s > 0:
            # Sleep until the next sample is due, or the timeout.
            wait = (self._t[self._next] - self._t[0]) / self.speed - (self._clock or SessionClock()).now()
            time.sleep(min(max(wait, 0.0), timeout_s))
            stop = self._due()
        out = []
        for i in range(self._next, stop):
            stream = self.recording.streams[self._names[self._kind[i]]]
            j = int(self._index[i])
            out.append(Sample(stream.spec.name, float(self._t[i]), {f: stream.fields[f][j] for f in stream.spec.fields}))
        self._next = max(self._next, stop)
        return out

    def status(self) -> SourceStatus:
        return SourceStatus(connected=not self.finished, samples=self._next, finished=self.finished)

    def close(self) -> None:
        self._next = len(self._t)
