"""Playback in real time, the part every emulator shares: item ``i`` is sent at ``times_s[i]``
seconds after :meth:`start`, on a thread.

It owns the clock of an emulated device (start origin, speed, a shared ``time.monotonic()``
origin for several devices, finishing and closing); what is sent and how is each emulator's.
"""

from __future__ import annotations

import threading
import time

import numpy as np


class _Player:
    """Plays items ``0..n-1`` at ``times_s`` after the start, on a thread; ``_send(i)`` sends one."""

    def __init__(self, times_s, speed: float = 1.0):
        self.times_s = np.asarray(times_s, float).reshape(-1)
        if len(self.times_s) and (not np.isfinite(self.times_s).all() or (np.diff(self.times_s) < 0).any()):
            raise ValueError("playback times must be finite and non-decreasing (s)")
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.speed = float(speed)
        self.sent: list[int] = []  # indices sent while connected
        self.lost: list[int] = []  # indices due while disconnected (or not written)
        self.finished_at: float | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._next = 0
        self._t0 = 0.0

    @property
    def finished(self) -> bool:
        """True once every item is due (sent or lost)."""
        return self.finished_at is not None

    def start(self, at: float | None = None):
        """Start playing (``at``: the ``time.monotonic()`` of ``times_s == 0``; default now)."""
        if self._thread is not None:
            raise RuntimeError("the emulator is already playing")
        self._t0 = time.monotonic() if at is None else float(at)
        self._thread = threading.Thread(target=self._run, name=f"handfusion {type(self).__name__}", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        n = len(self.times_s)
        while not self._stop.is_set():
            now = time.monotonic()
            with self._lock:
                self._service()
                if not self._holding():
                    due = int(np.searchsorted(self.times_s, (now - self._t0) * self.speed, side="right"))
                    for i in range(self._next, due):
                        (self.sent if self._send(i) else self.lost).append(i)
                    self._next = max(self._next, due)
            if self._next >= n and self.finished_at is None:
                self.finished_at = time.monotonic()
            wait = 0.005 if self._next >= n else self._t0 + self.times_s[self._next] / self.speed - time.monotonic()
            self._stop.wait(min(max(wait, 0.0), 0.005))

    def _service(self) -> None:
        """Called under the lock each turn of the playback loop (e.g. to answer the host)."""

    def _holding(self) -> bool:
        """True while due items are kept back (neither sent nor lost)."""
        return False

    def _send(self, i: int) -> bool:
        raise NotImplementedError

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
