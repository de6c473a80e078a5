"""An emulated serial device: :class:`SerialDeviceEmulator`, a glove or IMU board on a pseudo-terminal.

It owns what a USB-serial device does to its host: the protocol lines played in real time from
arrays or a recording, the header at power-up and in answer to a query, bytes lost when the
host reads too slowly, and the port vanishing and coming back (:meth:`~SerialDeviceEmulator.disconnect`,
:meth:`~SerialDeviceEmulator.reconnect`) at a stable path.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import tty
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ...io.recording.reader import Recording, read_recording
from ...wearable import SEGMENTS
from ..protocol import HEADER, Header, LineBuffer, ProtocolError, Query, format_glove, format_imu, parse_line, rate_from_times
from .playback import _Player


class SerialDeviceEmulator(_Player):
    """A serial device on a pseudo-terminal, reachable at the stable path :attr:`path` (a link
    to the current ``/dev/pts/N``, as ``/dev/serial/by-id`` links are), playing ``lines[i]`` at
    ``times_s[i]`` s.

    ``header`` is sent at power-up (:meth:`start`, :meth:`reconnect`) and in answer to a query
    (``None``: a device that never sends one); a header line among ``lines`` replaces it (a
    device swapped).  ``lines`` is a sequence of
    bytes or a function of the index.  While disconnected, due lines are lost, as they would be.
    Bytes the host does not read in time are lost when the pty's buffer is full (a UART's overrun).
    With ``hold_until_query`` the lines wait for the host's first header query (the host opens
    the port, flushes what it held and asks): a recording played whole, none of its first lines
    lost to the port's opening; those due before it then follow the header at once.
    """

    def __init__(
        self,
        header: Header | None,
        times_s,
        lines: Sequence[bytes] | Callable[[int], bytes],
        *,
        link: str | os.PathLike | None = None,
        speed: float = 1.0,
        hold_until_query: bool = False,
    ):
        super().__init__(times_s, speed)
        self.hold_until_query = hold_until_query
        if not callable(lines) and len(lines) != len(self.times_s):
            raise ValueError(f"{len(lines)} lines for {len(self.times_s)} times")
        self.header = header
        self._line = lines if callable(lines) else lines.__getitem__
        self._tmpdir = None
        if link is None:
            self._tmpdir = tempfile.mkdtemp(prefix="handfusion-tty-")
            link = os.path.join(self._tmpdir, "tty")
        self.path = str(link)
        self.queries = 0
        self._master = self._slave = None
        self._from_host = LineBuffer()

    # -- building
    @classmethod
    def glove(
        cls,
        times_s,
        readings,
        rate_hz: float | None = None,
        *,
        device: str = "emulated glove",
        device_clock_offset_s: float = 0.0,
        **options,
    ) -> SerialDeviceEmulator:
        """A glove sending ``readings (n, S)`` pF (NaN: missing) at ``times_s (n,)``; its clock reads ``times_s + device_clock_offset_s``."""
        readings = np.asarray(readings, np.float32)
        times = np.asarray(times_s, float)
        header = Header.glove(readings.shape[1], rate_hz or rate_from_times(times, 60.0), device)
        return cls(header, times, lambda i: format_glove(times[i] + device_clock_offset_s, readings[i]), **options)

    @classmethod
    def imu(
        cls,
        streams: Mapping[str, tuple],
        rate_hz: float | None = None,
        *,
        device: str = "emulated IMU board",
        device_clock_offset_s: float = 0.0,
        **options,
    ) -> SerialDeviceEmulator:
        """An IMU board sending, per segment, ``(times_s (n,), gyro, accel, mag)`` (each ``(n, 3)``,
        rad/s, m/s², uT) interleaved in time; its clock reads ``times_s + device_clock_offset_s``."""
        segments = [s for s in SEGMENTS if s in streams] + sorted(set(streams) - set(SEGMENTS))
        data = {s: [np.asarray(a, float if k == 0 else np.float32) for k, a in enumerate(streams[s])] for s in segments}
        times = np.concatenate([data[s][0] for s in segments])
        seg = np.concatenate([np.full(len(data[s][0]), k) for k, s in enumerate(segments)])
        row = np.concatenate([np.arange(len(data[s][0])) for s in segments])
        order = np.lexsort((seg, times))
        times, seg, row = times[order], seg[order], row[order]

        def line(i: int) -> bytes:
            t, gyro, accel, mag = data[segments[seg[i]]]
            return format_imu(segments[seg[i]], t[row[i]] + device_clock_offset_s, gyro[row[i]], accel[row[i]], mag[row[i]])

        first = data[segments[0]][0]
        return cls(Header.imu(segments, rate_hz or rate_from_times(first, 100.0), device), times, line, **options)

    @classmethod
    def from_recording(cls, recording, kind: str, **options) -> SerialDeviceEmulator:
        """The ``kind`` (``"glove"`` or ``"imu"``) device of a recording (a path or a :class:`Recording`)."""
        rec = recording if isinstance(recording, Recording) else read_recording(recording)
        name = Path(rec.path).name
        if kind == "glove":
            if "glove" not in rec.streams or not len(rec.streams["glove"]):
                raise ValueError(f"{name}: no glove samples to emulate")
            glove = rec.streams["glove"]
            return cls.glove(
                glove.timestamps, glove["readings"], glove.spec.rate_hz, device=f"emulated glove ({name})", **options
            )
        if kind == "imu":
            imus = {s: rec.streams[f"imu/{s}"] for s in SEGMENTS if f"imu/{s}" in rec.streams and len(rec.streams[f"imu/{s}"])}
            if not imus:
                raise ValueError(f"{name}: no IMU samples to emulate")
            rate = next(iter(imus.values())).spec.rate_hz
            streams = {s: (st.timestamps, st["gyro"], st["accel"], st["mag"]) for s, st in imus.items()}
            return cls.imu(streams, rate, device=f"emulated IMU board ({name})", **options)
        raise ValueError(f"kind must be glove or imu, got {kind!r}")

    # -- the device
    def start(self, at: float | None = None) -> SerialDeviceEmulator:
        with self._lock:
            self._plug()
        return super().start(at)

    def disconnect(self) -> None:
        """Unplug: the port vanishes (the host's reads fail, its path is gone); due lines are lost."""
        with self._lock:
            for fd in (self._master, self._slave):
                if fd is not None:
                    os.close(fd)
            self._master = self._slave = None
            if os.path.lexists(self.path):
                os.unlink(self.path)

    def reconnect(self) -> None:
        """Plug back in: a new pty at the same :attr:`path`; the device powers up and sends its header."""
        with self._lock:
            if self._master is None:
                self._plug()

    @property
    def connected(self) -> bool:
        return self._master is not None

    def inject(self, data: bytes) -> bool:
        """Write raw bytes now (garbage, a damaged line); False if they could not be written."""
        with self._lock:
            return self._write(data)

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing: bytes pass as they are
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = f"{self.path}.{os.getpid()}.new"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.path)
        self._from_host.reset()
        if self.header is not None:
            self._write(self.header.to_line())

    def _write(self, data: bytes) -> bool:
        if self._master is None:
            return False
        try:
            return os.write(self._master, data) == len(data)
        except (BlockingIOError, OSError):
            return False

    def _service(self) -> None:
        """Answer the host's header queries."""
        if self._master is None:
            return
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, OSError):
            return
        for line in self._from_host.feed(data):
            try:
                if isinstance(parse_line(line), Query):
                    self.queries += 1
                    if self.header is not None:
                        self._write(self.header.to_line())
            except ProtocolError:
                pass  # a device ignores what it does not understand

    def _holding(self) -> bool:
        return self.hold_until_query and self.queries == 0

    def _send(self, i: int) -> bool:
        line = self._line(i)
        if line.startswith(b"$" + HEADER + b","):
            try:
                self.header = parse_line(line)
            except ProtocolError:
                pass
        return self._write(line)

    def close(self) -> None:
        super().close()
        self.disconnect()
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
