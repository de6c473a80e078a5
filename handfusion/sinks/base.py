"""What every pose sink offers (``send(pose)``, ``close()``) and :class:`Fanout`, which feeds several
and keeps a failing one from ever stopping the tracker (pausing it and trying it again later).

``--osc`` / ``--websocket`` parse with :func:`handfusion.arguments.host_port`.
"""

from __future__ import annotations

import logging
import time
from typing import Protocol, runtime_checkable

from ..fusion.poses import FusedPose

log = logging.getLogger("handfusion.sinks")

#: Where the output streams listen or send unless told otherwise: this machine only.
DEFAULT_HOST = "127.0.0.1"


@runtime_checkable
class PoseSink(Protocol):
    """Takes one fused pose per tick.  ``send`` must return quickly (the tracker's thread calls it).

    A sink that also shows the raw streams (a viewer) may define ``start(metadata)``, called once
    with the session metadata before the first sample, and ``send_samples(samples)``, called with
    each batch of :class:`~handfusion.devices.samples.Sample` as it arrives; :class:`Fanout` calls
    them where they exist.
    """

    def send(self, pose: FusedPose) -> None: ...

    def close(self) -> None: ...


class ClosingSink:
    """``with sink: ...`` closes the sink at the end (the sinks' shared context manager)."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def sink_name(sink) -> str:
    return str(getattr(sink, "name", type(sink).__name__))


class Fanout(ClosingSink):
    """Sends each pose to every sink; a sink that raises is isolated, never the tracker's problem.

    A sink that fails ``max_failures`` times in a row is paused for ``retry_s`` (doubling on each
    further failure, up to ``max_retry_s``) and then tried again; every change of state is one line
    in :attr:`issues` and a logged warning.  ``clock``: seconds, monotonic (injectable for tests).
    """

    def __init__(self, sinks=(), max_failures: int = 3, retry_s: float = 5.0, max_retry_s: float = 60.0, clock=time.monotonic):
        if max_failures < 1 or not retry_s > 0 or not max_retry_s >= retry_s:
            raise ValueError(
                f"Fanout needs max_failures >= 1 and 0 < retry_s <= max_retry_s, got {max_failures}, {retry_s}, {max_retry_s}"
            )
        self.sinks = list(sinks)
        self.max_failures = max_failures
        self.retry_s = retry_s
        self.max_retry_s = max_retry_s
        self._clock = clock
        self._failures = [0] * len(self.sinks)
        self._paused_until = [None] * len(self.sinks)
        self._pause_s = [retry_s] * len(self.sinks)
        self.issues: list[str] = []
        self.sent = [0] * len(self.sinks)

    def _note(self, message: str) -> None:
        self.issues.append(message)
        log.warning(message)

    def active(self, index: int) -> bool:
        """Whether sink ``index`` is taking poses (not paused after repeated failures)."""
        return self._paused_until[index] is None

    def send(self, pose: FusedPose) -> None:
        self._each("send", pose)

    def start(self, metadata: dict) -> None:
        """The session metadata, to each sink that has ``start``."""
        self._each("start", metadata)

    def send_samples(self, samples) -> None:
        """A batch of raw samples, to each sink that has ``send_samples``."""
        if samples:
            self._each("send_samples", samples)

    def _each(self, method: str, value) -> None:
        now = None
        for i, sink in enumerate(self.sinks):
            call = getattr(sink, method, None)
            if call is None:
                continue
            if self._paused_until[i] is not None:
                now = self._clock() if now is None else now
                if now < self._paused_until[i]:
                    continue
            try:
                call(value)
            except Exception as exc:  # noqa: BLE001 - any sink error is isolated, by design
                self._failed(i, sink, exc)
                continue
            if self._paused_until[i] is not None:
                self._note(f"sink {sink_name(sink)}: working again")
                self._paused_until[i] = None
                self._pause_s[i] = self.retry_s
            self._failures[i] = 0
            if method == "send":
                self.sent[i] += 1

    def _failed(self, i: int, sink, exc: Exception) -> None:
        name = sink_name(sink)
        self._failures[i] += 1
        if self._paused_until[i] is not None:  # a retry that failed: wait longer
            self._pause_s[i] = min(2.0 * self._pause_s[i], self.max_retry_s)
            self._paused_until[i] = self._clock() + self._pause_s[i]
            self._note(f"sink {name}: still failing ({type(exc).__name__}: {exc}); next try in {self._pause_s[i]:.0f} s")
        elif self._failures[i] >= self.max_failures:
            self._paused_until[i] = self._clock() + self._pause_s[i]
            self._note(
                f"sink {name}: {self._failures[i]} failures in a row ({type(exc).__name__}: {exc}); paused for {self._pause_s[i]:.0f} s"
            )
        elif self._failures[i] == 1:
            self._note(f"sink {name}: {type(exc).__name__}: {exc}")

    def close(self) -> None:
        """Close every sink; an error closing one is noted and the others are still closed."""
        for sink in self.sinks:
            try:
                sink.close()
            except Exception as exc:  # noqa: BLE001
                self._note(f"sink {sink_name(sink)}: closing failed ({type(exc).__name__}: {exc})")
