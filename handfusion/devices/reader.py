"""What every live device source shares: a reader thread, a bounded queue, reconnection with
backoff, and the mapping of the device's clock onto the :class:`~.samples.SessionClock`.

A subclass opens its device (:meth:`ReaderSource._open`), reads what has arrived
(:meth:`ReaderSource._read`, returning samples, blocking a short while at most) and closes it;
any exception from reading counts as the device gone: the source reports ``connected=False``
and reopens with exponential backoff until it succeeds (``reconnects += 1``).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence

from ..io.recording.schema import StreamSpec
from .samples import Sample, SessionClock, SourceError, SourceStatus

#: Issues kept per source (the newest).
MAX_ISSUES = 32


class DeviceClock:
    """Maps a device's timestamps (s) onto the session clock.

    The offset (host receipt time minus device time) is taken at the first sample and the
    device's spacing kept after it.  A sample that arrives more than ``min_correction_s`` sooner
    after its device time than the anchor lowers the offset to it (the anchor was late).  The
    offset is re-anchored, with an issue, when the device clock runs backwards within a stream
    (a reset), jumps ahead by more than ``max_drift_s``, or when every sample for ``confirm_s``
    of host time arrives more than ``max_drift_s`` late (a slow clock; a shorter late run is a
    backlog after a stall of the host, and keeps the device's times).  Each stream's timestamps
    increase by at least ``min_step_s``.
    """

    def __init__(
        self, max_drift_s: float = 0.25, confirm_s: float = 1.0, min_correction_s: float = 1e-3, min_step_s: float = 1e-6
    ):
        self.max_drift_s = float(max_drift_s)
        self.confirm_s = float(confirm_s)
        self.min_correction_s = float(min_correction_s)
        self.min_step_s = float(min_step_s)
        self._offset: float | None = None
        self._late: tuple[float, float] | None = None  # (host time the late run began, its least offset)
        self._last_device: dict[str, float] = {}
        self._last: dict[str, float] = {}

    def reset(self) -> None:
        """A new connection: the next sample anchors the offset again (no issue); the streams' last times stay."""
        self._offset, self._late = None, None
        self._last_device.clear()

    def to_session(self, stream: str, device_time_s: float | None, host_time_s: float) -> tuple[float, str | None]:
        """The session time (s) of a sample received at ``host_time_s`` (session clock) stamped
        ``device_time_s`` by the device (``None``: the device has no clock, the host time is used),
        and an issue when the device clock was re-anchored."""
        issue = None
        if device_time_s is None or not math.isfinite(device_time_s):
            t = host_time_s
        else:
            issue = self._anchor(stream, device_time_s, host_time_s)
            self._last_device[stream] = device_time_s
            t = device_time_s + self._offset
        last = self._last.get(stream)
        if last is not None and t < last + self.min_step_s:
            t = last + self.min_step_s
        self._last[stream] = t
        return t, issue

    def _anchor(self, stream: str, device_time_s: float, host_time_s: float) -> str | None:
        """Update the offset for one sample; the issue when it was re-anchored."""
        offset = host_time_s - device_time_s
        previous = self._last_device.get(stream)
        if self._offset is None:
            self._offset = offset
            return None
        if previous is not None and device_time_s < previous:
            self._offset, self._late = offset, None
            return f"{stream}: device clock went back {previous - device_time_s:.6f} s; re-anchored to the host clock"
        if offset < self._offset - self.min_correction_s:
            jump = self._offset - offset
            self._offset, self._late = offset, None
            if jump > self.max_drift_s:
                return f"{stream}: device clock jumped {jump:.3f} s ahead of the host's; re-anchored"
            return None
        if offset <= self._offset + self.max_drift_s:
            self._late = None
            return None
        began, least = self._late or (host_time_s, offset)
        self._late = (began, min(least, offset))
        if host_time_s - began < self.confirm_s:
            return None
        lag = self._late[1] - self._offset
        self._offset, self._late = self._late[1], None
        return f"{stream}: samples arrived at least {lag:.3f} s late for {self.confirm_s:g} s (a slow device clock); re-anchored"


class ReaderSource:
    """Base of the live sources: one reader thread per source feeding a bounded queue.

    Subclasses set ``_streams`` and ``_metadata`` in their first :meth:`_open` and implement
    :meth:`_open`, :meth:`_read` and :meth:`_close`.  ``queue_size`` samples are kept for
    :meth:`poll`; past it the oldest are dropped (counted, with an issue).  Reopening waits
    ``retry_s[0]`` s, doubling up to ``retry_s[1]`` s.  A source counts as reconnected when its
    device opens again, or, with ``CONNECTED_ON_OPEN = False`` (a camera that may open and
    still send nothing), when samples flow again.  ``monotonic`` is the host clock (s) that
    :meth:`poll`'s timeout is counted on.
    """

    CONNECTED_ON_OPEN = True

    def __init__(
        self,
        name: str,
        *,
        queue_size: int = 4096,
        retry_s: tuple[float, float] = (0.05, 1.0),
        max_drift_s: float = 0.25,
        monotonic: Callable[[], float] = time.monotonic,
    ):
        self.name = name
        self._monotonic = monotonic
        self.queue_size = int(queue_size)
        self.retry_s = (float(retry_s[0]), float(retry_s[1]))
        self.device_clock = DeviceClock(max_drift_s)
        self._streams: list[StreamSpec] = []
        self._metadata: dict = {}
        self._clock: SessionClock | None = None
        self._queue: deque[Sample] = deque()
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._handle = None
        self._connected = False
        self._delivered = self._dropped = self._reconnects = 0
        self._issues: deque[str] = deque(maxlen=MAX_ISSUES)
        self._overflowing = False

    # ------------------------------------------------------------------ Source protocol

    @property
    def streams(self) -> Sequence[StreamSpec]:
        return list(self._streams)

    @property
    def metadata(self) -> dict:
        return dict(self._metadata)

    def start(self, clock: SessionClock) -> None:
        """Open the device (:class:`SourceError` if it cannot) and start the reader thread."""
        if self._thread is not None:
            raise SourceError(f"{self.name}: already started")
        self._clock = clock
        self._handle = self._open(first=True)
        self._connected = True
        self._thread = threading.Thread(target=self._run, name=f"handfusion source {self.name}", daemon=True)
        self._thread.start()

    def poll(self, timeout_s: float = 0.0) -> list[Sample]:
        """The samples that arrived since the last call (waits up to ``timeout_s`` s for one)."""
        deadline = self._monotonic() + max(0.0, float(timeout_s))
        with self._cond:
            while not self._queue and not self._stop.is_set():
                left = deadline - self._monotonic()
                if left <= 0 or not self._cond.wait(left):
                    break
            out = list(self._queue)
            self._queue.clear()
            self._delivered += len(out)
        return out

    @property
    def queued(self) -> int:
        """Samples waiting for :meth:`poll`."""
        with self._cond:
            return len(self._queue)

    def status(self) -> SourceStatus:
        with self._cond:
            return SourceStatus(self._connected, self._delivered, self._dropped, self._reconnects, tuple(self._issues))

    def close(self) -> None:
        """Stop the reader thread (promptly: reads block a short while at most) and close the device."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        if self._handle is not None:
            self._close_quietly(self._handle)
            self._handle = None
        self._connected = False

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ for subclasses

    def _open(self, first: bool):
        """Open the device and return its handle; raise (``SourceError`` or ``OSError``) if it cannot."""
        raise NotImplementedError

    def _read(self, handle) -> list[Sample]:
        """The samples that have arrived, after blocking a short while (~0.1 s) at most; raise when the device is gone."""
        raise NotImplementedError

    def _close(self, handle) -> None:
        raise NotImplementedError

    def _now(self) -> float:
        return self._clock.now()

    def _stamp(self, stream: str, device_time_s: float | None, host_time_s: float) -> float:
        """The session time of a sample, noting an issue when the device clock was re-anchored."""
        t, issue = self.device_clock.to_session(stream, device_time_s, host_time_s)
        if issue:
            self._note(issue)
        return t

    def _note(self, issue: str) -> None:
        with self._cond:
            self._issues.append(issue)

    def _drop(self, issue: str | None = None, count: int = 1) -> None:
        """Count ``count`` lines, packets or frames that could not be used, with an issue if given."""
        with self._cond:
            self._dropped += count
            if issue:
                self._issues.append(issue)

    def _set_connected(self, connected: bool, issue: str | None = None) -> None:
        """Mark the device lost or back (``reconnects += 1``); also for a source whose handle stays
        open across an outage (a UDP port)."""
        with self._cond:
            if connected and not self._connected:
                self._reconnects += 1
            self._connected = connected
            if issue:
                self._issues.append(issue)

    # ------------------------------------------------------------------ the reader thread

    def _push(self, samples: list[Sample]) -> None:
        if not samples:
            return
        with self._cond:
            self._queue.extend(samples)
            excess = len(self._queue) - self.queue_size
            if excess > 0:
                for _ in range(excess):
                    self._queue.popleft()
                self._dropped += excess
                if not self._overflowing:
                    self._issues.append("samples are not polled fast enough; the oldest are dropped")
            self._overflowing = excess > 0
            self._cond.notify_all()

    def _run(self) -> None:
        delay = self.retry_s[0]
        while not self._stop.is_set():
            if self._handle is None:
                if self._stop.wait(delay):
                    break
                delay = min(2.0 * delay, self.retry_s[1])
                try:
                    self._handle = self._open(first=False)
                except Exception:  # noqa: BLE001 - still gone: try again later
                    continue
                if self.CONNECTED_ON_OPEN:
                    self._set_connected(True, "reconnected")
                continue
            try:
                samples = self._read(self._handle)
            except Exception as exc:  # noqa: BLE001 - any failure of the device: reconnect, never crash
                if self._stop.is_set():
                    break
                self._close_quietly(self._handle)
                self._handle = None
                self.device_clock.reset()
                if self._connected:
                    self._set_connected(False, f"device lost ({_describe(exc)}); reconnecting")
                continue
            if samples and not self._connected:
                self._set_connected(True, "reconnected")
            if self._connected:
                delay = self.retry_s[0]
            self._push(samples)

    def _close_quietly(self, handle) -> None:
        try:
            self._close(handle)
        except Exception:  # noqa: BLE001 - closing a device that is already gone
            pass


def _describe(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


__all__ = ["DeviceClock", "ReaderSource", "MAX_ISSUES"]
