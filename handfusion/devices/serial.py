"""A glove and an IMU board over a serial port (pyserial), speaking :mod:`.protocol`.

On open the source flushes what the port held, asks for the header (``$HFQ``) and waits for it:
the header gives the glove's channel count or the board's segments, so the streams are known
once :meth:`~.reader.ReaderSource.start` returns.  A device that sends samples but no header is
taken as its samples show, with an issue.  After that every line is checked: a line that fails
its checksum or does not parse is dropped and counted, with an issue naming the line number
and field; a re-sent header (a device reset) is fine; a header announcing another channel count
or other segments (a device swapped) is reported, and samples that no longer fit the session's
streams are dropped until the original device is back.
"""

from __future__ import annotations

import collections
import time

from ..io.recording.schema import StreamSpec
from ..wearable import DEFAULT_PLACEMENTS, SEGMENTS, ImuPlacement
from .protocol import GloveLine, Header, ImuLine, LineBuffer, ProtocolError, Query, format_query, parse_line, rate_from_times
from .reader import ReaderSource
from .samples import Sample, SourceError

#: Baud rate when a spec gives none.
DEFAULT_BAUD = 115200
#: Fields of an IMU stream, as a recording holds them.
IMU_FIELDS = {"gyro": ("float32", (3,)), "accel": ("float32", (3,)), "mag": ("float32", (3,))}
IMU_UNITS = {"gyro": "rad/s", "accel": "m/s^2", "mag": "uT"}


def _pyserial():
    try:
        import serial
    except ImportError:
        raise SourceError("serial devices need pyserial: pip install handfusion[devices]") from None
    return serial


def open_port(port: str, baudrate: int = DEFAULT_BAUD, timeout_s: float = 0.05):
    """The pyserial port ``port`` (a path, or a pyserial URL such as ``socket://host:port``), opened."""
    serial = _pyserial()
    kwargs = {} if "://" in port else {"exclusive": True}
    try:
        return serial.serial_for_url(port, baudrate=baudrate, timeout=timeout_s, write_timeout=timeout_s, **kwargs)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise SourceError(f"{port}: cannot open the serial port ({exc})") from None


class _SerialLineSource(ReaderSource):
    """A device speaking :mod:`.protocol` on a serial port; subclasses turn its lines into samples."""

    KIND = ""

    def __init__(
        self,
        port: str,
        baudrate: int = DEFAULT_BAUD,
        *,
        name: str | None = None,
        header_timeout_s: float = 2.0,
        read_timeout_s: float = 0.05,
        **reader_options,
    ):
        super().__init__(name or f"{self.KIND}=serial:{port}", **reader_options)
        self.port, self.baudrate = str(port), int(baudrate)
        self.header_timeout_s, self.read_timeout_s = float(header_timeout_s), float(read_timeout_s)
        self._buffer = LineBuffer()
        self._line_no = 0
        self._session: Header | None = None  # the header the session's streams were made from
        self._device: Header | None = None  # the header in force (the device's last)
        self._pending: list[tuple[int, GloveLine | ImuLine, float]] = []

    @property
    def header(self) -> Header | None:
        """The header the streams were made from (known once started)."""
        return self._session

    def _open(self, first: bool):
        handle = open_port(self.port, self.baudrate, self.read_timeout_s)
        self._buffer.reset()
        self.device_clock.reset()
        try:
            handle.reset_input_buffer()  # what the port held is from before: a partial line, old samples
            handle.write(format_query())
            if first:
                self._await_header(handle)
        except BaseException as exc:
            handle.close()
            if isinstance(exc, Exception) and not isinstance(exc, SourceError):
                raise SourceError(f"{self.port}: the serial port failed ({exc})") from None
            raise
        return handle

    def _close(self, handle) -> None:
        handle.close()

    def _await_header(self, handle) -> None:
        """Read until the device's header (asking again every 0.5 s), or take it from its samples."""
        start = asked = time.monotonic()
        while self._session is None and time.monotonic() - start < self.header_timeout_s:
            self._push(self._read(handle))
            if self._session is None and time.monotonic() - asked > 0.5:
                handle.write(format_query())
                asked = time.monotonic()
        if self._session is None:
            header = self._header_from_samples([line for _, line, _ in self._pending]) if self._pending else None
            if header is None:
                raise SourceError(
                    f"{self.port}: no handfusion {self.KIND} header or samples within {self.header_timeout_s:g} s "
                    "(is it the right port and baud rate? the line protocol is in docs/devices.md)"
                )
            self._note(f"{self.port}: sent no header; taken from its samples as {self._describe(header)}")
            self._configure(header)
            self._device = header
        self._push(self._flush_pending())

    def _flush_pending(self) -> list[Sample]:
        """The samples of the lines that came before the session's header, once it is known."""
        if self._session is None or not self._pending:
            return []
        pending, self._pending = self._pending, []
        return [s for n, line, host_t in pending for s in self._samples(n, line, host_t)]

    def _read(self, handle) -> list[Sample]:
        data = handle.read(max(1, handle.in_waiting))
        if not data:
            return []
        host_t = self._now()
        out: list[Sample] = []
        for line in self._buffer.feed(data):
            self._line_no += 1
            out += self._take(self._line_no, line, host_t)
        return out

    def _take(self, n: int, line: bytes, host_t: float) -> list[Sample]:
        try:
            message = parse_line(line, self._device)
        except ProtocolError as exc:
            self._drop(f"line {n}: {exc}")
            return []
        if isinstance(message, Header):
            self._on_header(n, message)
            return self._flush_pending()
        if isinstance(message, Query):
            self._drop(f"line {n}: the port echoes what the host sends")
            return []
        if self._session is None:
            self._pending.append((n, message, host_t))
            return []
        return self._samples(n, message, host_t)

    def _on_header(self, n: int, header: Header) -> None:
        if header.kind != self.KIND:
            if self._session is None:
                raise SourceError(f"{self.port}: the device announces itself as {header.kind}, not {self.KIND}")
            self._note(f"line {n}: the device now announces itself as {header.kind}; its lines are dropped")
            self._device = header
            return
        if self._session is None:
            self._configure(header)
        before = self._device
        self._device = header
        problem = self._mismatch(header)
        if problem:
            self._note(f"line {n}: {problem}")
        elif before is not None and (before.kind != self.KIND or self._mismatch(before)):
            self._note(f"line {n}: the device is again {self._describe(header)}; its samples are taken again")

    # -- per kind
    def _configure(self, header: Header) -> None:
        raise NotImplementedError

    def _mismatch(self, header: Header) -> str | None:
        """Why samples under ``header`` do not fit the session's streams (None: they fit)."""
        raise NotImplementedError

    def _describe(self, header: Header) -> str:
        raise NotImplementedError

    def _header_from_samples(self, lines) -> Header | None:
        raise NotImplementedError

    def _samples(self, n: int, line, host_t: float) -> list[Sample]:
        raise NotImplementedError


class SerialGloveSource(_SerialLineSource):
    """A stretch-sensing glove on a serial port: the ``glove`` stream, ``readings (S,)`` float32 pF.

    Metadata: ``{"glove": {"channels": S, "rate_hz", "device", "port"}}``.  ``rate_hz`` is used
    when the glove sends no header and its samples do not show a rate (default 60 Hz).
    """

    KIND = "glove"

    def __init__(self, port: str, baudrate: int = DEFAULT_BAUD, *, rate_hz: float = 60.0, **options):
        super().__init__(port, baudrate, **options)
        self.default_rate_hz = float(rate_hz)

    def _configure(self, header: Header) -> None:
        self._session = header
        self._streams = [StreamSpec("glove", {"readings": ("float32", (header.channels,))}, header.rate_hz, {"readings": "pF"})]
        self._metadata = {
            "glove": {
                "channels": header.channels,
                "rate_hz": header.rate_hz,
                "device": header.device or self.port,
                "port": self.port,
            }
        }

    def _mismatch(self, header: Header) -> str | None:
        if header.channels == self._session.channels:
            return None
        return (
            f"the glove now has {header.channels} channels, the session {self._session.channels} "
            "(another glove?); its samples are dropped until the first glove is back"
        )

    def _describe(self, header: Header) -> str:
        return f"a {header.channels}-channel glove at {header.rate_hz:g} Hz"

    def _header_from_samples(self, lines) -> Header | None:
        gloves = [line for line in lines if isinstance(line, GloveLine)]
        if not gloves:
            return None
        channels = collections.Counter(len(line.readings) for line in gloves).most_common(1)[0][0]
        rate = rate_from_times([line.device_time_s for line in gloves], self.default_rate_hz)
        return Header.glove(channels, rate, self.port)

    def _samples(self, n: int, line, host_t: float) -> list[Sample]:
        if not isinstance(line, GloveLine):
            self._drop(f"line {n}: an IMU sample on a glove port")
            return []
        if len(line.readings) != self._session.channels or self._device.kind != "glove":
            self._drop()  # reported at the header that changed the count
            return []
        t = self._stamp("glove", line.device_time_s, host_t)
        return [Sample("glove", t, {"readings": line.readings})]


class SerialImuSource(_SerialLineSource):
    """An IMU board on a serial port: one ``imu/<segment>`` stream per segment its header names,
    ``gyro`` rad/s, ``accel`` m/s², ``mag`` uT, each ``(3,)`` float32.

    Metadata: ``{"imus": {"rate_hz", "placements": [...], "device", "port"}}``, the placements
    of the board's segments from ``placements`` (default: the simulator's nominal ones).
    """

    KIND = "imu"

    def __init__(
        self, port: str, baudrate: int = DEFAULT_BAUD, *, placements=DEFAULT_PLACEMENTS, rate_hz: float = 100.0, **options
    ):
        super().__init__(port, baudrate, **options)
        self.placements: tuple[ImuPlacement, ...] = tuple(placements)
        self.default_rate_hz = float(rate_hz)
        self._segments: tuple[str, ...] = ()
        self._unknown_reported: set[str] = set()

    def _configure(self, header: Header) -> None:
        placed = {p.segment for p in self.placements}
        segments = tuple(s for s in header.segments if s in placed)
        unknown = [s for s in header.segments if s not in placed]
        if not segments:
            raise SourceError(
                f"{self.port}: the board's segments {', '.join(header.segments)} have no placement "
                f"(known: {', '.join(sorted(placed))})"
            )
        if unknown:
            self._note(f"segments without a placement are dropped: {', '.join(unknown)}")
            self._unknown_reported.update(unknown)
        self._session, self._segments = header, segments
        self._streams = [StreamSpec(f"imu/{s}", IMU_FIELDS, header.rate_hz, IMU_UNITS) for s in segments]
        self._metadata = {
            "imus": {
                "rate_hz": header.rate_hz,
                "placements": [p.to_dict() for p in self.placements if p.segment in segments],
                "device": header.device or self.port,
                "port": self.port,
            }
        }

    def _mismatch(self, header: Header) -> str | None:
        missing = [s for s in self._segments if s not in header.segments]
        added = [s for s in header.segments if s not in self._segments]
        if not missing and not added:
            return None
        parts = ([f"no longer carries {', '.join(missing)}"] if missing else []) + (
            [f"now also carries {', '.join(added)} (dropped: not in the session)"] if added else []
        )
        return f"the IMU board {' and '.join(parts)}"

    def _describe(self, header: Header) -> str:
        return f"an IMU board on {', '.join(header.segments)} at {header.rate_hz:g} Hz"

    def _header_from_samples(self, lines) -> Header | None:
        imus = [line for line in lines if isinstance(line, ImuLine)]
        seen = {line.segment for line in imus}
        segments = [s for s in SEGMENTS if s in seen] + sorted(seen - set(SEGMENTS))
        if not segments:
            return None
        rate = rate_from_times([line.device_time_s for line in imus if line.segment == segments[0]], self.default_rate_hz)
        return Header.imu(segments, rate, self.port)

    def _samples(self, n: int, line, host_t: float) -> list[Sample]:
        if not isinstance(line, ImuLine):
            self._drop(f"line {n}: a glove sample on an IMU port")
            return []
        if line.segment not in self._segments or self._device.kind != "imu":
            first = line.segment not in self._unknown_reported
            self._unknown_reported.add(line.segment)
            self._drop(f"line {n}: segment {line.segment!r} is not in the session's streams" if first else None)
            return []
        stream = f"imu/{line.segment}"
        t = self._stamp(stream, line.device_time_s, host_t)
        return [Sample(stream, t, {"gyro": line.gyro, "accel": line.accel, "mag": line.mag})]


__all__ = ["SerialGloveSource", "SerialImuSource", "open_port", "DEFAULT_BAUD"]
