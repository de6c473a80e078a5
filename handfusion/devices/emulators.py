"""Stand-ins for the devices, so that every source can run (and be tested) without hardware.

- :class:`SerialDeviceEmulator`: a serial device on a pseudo-terminal that plays protocol lines
  (a glove's or an IMU board's, from arrays or a recording) in real time, answers the header
  query, and can be unplugged (:meth:`~SerialDeviceEmulator.disconnect`) and plugged back in.
- :class:`OscGloveSender`: a glove streaming OSC over UDP (loopback by default).
- :class:`FakeRealSense`: stands in for the ``pyrealsense2`` module with the calls
  :class:`~.realsense.RealSenseSource` makes; frames can stall or the camera vanish and return.

Each plays sample ``i`` at ``times_s[i]`` seconds after :meth:`start` (``at``: a
``time.monotonic()`` origin shared by several emulators, e.g. a session clock's ``start``).
"""

from __future__ import annotations

import math
import os
import shutil
import socket
import tempfile
import threading
import time
import tty
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..io.recording.reader import Recording, read_recording
from ..wearable import SEGMENTS
from .protocol import HEADER, Header, LineBuffer, ProtocolError, Query, format_glove, format_imu, parse_line, rate_from_times

# --------------------------------------------------------------------------- playback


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


# --------------------------------------------------------------------------- serial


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


# --------------------------------------------------------------------------- OSC


class OscGloveSender(_Player):
    """A glove streaming ``readings (n, S)`` pF over OSC/UDP to ``host:port``, one message
    ``address f f ... f`` per sample at ``times_s``.

    With ``bundle`` (default) each message goes in a bundle whose time tag is the sample's time
    on the glove's clock: ``times_s`` plus ``device_clock_offset_s`` (default: the wall clock at
    :meth:`start`, as an NTP-synced glove's).  :meth:`disconnect` stops sending (the glove goes
    out of range); :meth:`reconnect` resumes.
    """

    def __init__(
        self,
        port: int,
        times_s,
        readings,
        *,
        host: str = "127.0.0.1",
        address: str = "/glove/readings",
        bundle: bool = True,
        device_clock_offset_s: float | None = None,
        speed: float = 1.0,
    ):
        super().__init__(times_s, speed)
        self.readings = np.asarray(readings, np.float32)
        if self.readings.ndim != 2 or len(self.readings) != len(self.times_s):
            raise ValueError(f"readings must be (n, S) for {len(self.times_s)} times, got {self.readings.shape}")
        self.host, self.port, self.address, self.bundle = host, int(port), address, bool(bundle)
        self.device_clock_offset_s = device_clock_offset_s
        self._socket = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        self._connected = True

    def start(self, at: float | None = None) -> OscGloveSender:
        if self.device_clock_offset_s is None:
            self.device_clock_offset_s = time.time()
        return super().start(at)

    def disconnect(self) -> None:
        with self._lock:
            self._connected = False

    def reconnect(self) -> None:
        with self._lock:
            self._connected = True

    def device_time_s(self, i: int) -> float:
        """The glove's clock at sample ``i`` (the bundle's time tag), s."""
        return float(self.times_s[i]) + float(self.device_clock_offset_s or 0.0)

    def packet(self, i: int):
        """The OSC message or bundle of sample ``i``."""
        from pythonosc.osc_bundle_builder import OscBundleBuilder
        from pythonosc.osc_message_builder import OscMessageBuilder

        builder = OscMessageBuilder(self.address)
        for value in self.readings[i].tolist():
            builder.add_arg(value, "f")
        message = builder.build()
        if not self.bundle:
            return message
        bundle = OscBundleBuilder(self.device_time_s(i))
        bundle.add_content(message)
        return bundle.build()

    def _send(self, i: int) -> bool:
        if not self._connected:
            return False
        try:
            self.send_raw(self.packet(i).dgram)
        except OSError:
            return False
        return True

    def send_raw(self, data: bytes) -> None:
        """Send a datagram as it is (garbage, another glove's message)."""
        self._socket.sendto(data, (self.host, self.port))

    def close(self) -> None:
        super().close()
        self._socket.close()


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port nobody listens on now (for tests and emulated sessions)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


# --------------------------------------------------------------------------- RealSense


class FakeRealSense:
    """A stand-in for the ``pyrealsense2`` module: one depth camera playing ``frames (n, H, W)``
    uint16 at ``times_s`` (default ``k / fps``) after :meth:`start` (or the first pipeline start).

    It has what :class:`~.realsense.RealSenseSource` and ``handfusion devices`` call:
    ``pipeline()``, ``config()``, ``context()``, ``stream.depth``, ``format.z16``,
    ``camera_info.*``; ``wait_for_frames`` hands out the newest frame due (older undelivered ones
    are dropped, as librealsense does) and raises ``RuntimeError`` on timeout.
    Test controls: :meth:`stall` / :meth:`resume` (frames stop, the camera stays),
    :meth:`unplug` / :meth:`replug` (the camera vanishes: waits and starts fail).
    ``delivered`` lists the frame indices handed out.
    """

    stream = SimpleNamespace(depth="depth", color="color", infrared="infrared")
    format = SimpleNamespace(z16="z16")
    camera_info = SimpleNamespace(
        name="name",
        serial_number="serial_number",
        firmware_version="firmware_version",
        product_line="product_line",
        usb_type_descriptor="usb_type_descriptor",
    )

    def __init__(
        self,
        frames,
        fps: float = 30.0,
        *,
        fx: float,
        fy: float,
        ppx: float,
        ppy: float,
        depth_scale_m: float = 0.000125,
        times_s=None,
        name: str = "Intel RealSense SR305",
        serial: str = "000000000305",
        product_line: str = "SR300",
        timestamp_origin_ms: float = 1.0e6,
    ):
        self.frames = np.asarray(frames)
        if self.frames.ndim != 3 or self.frames.dtype != np.uint16:
            raise ValueError(f"frames must be (n, H, W) uint16, got {self.frames.shape} {self.frames.dtype}")
        self.fps = float(fps)
        self.times_s = np.arange(len(self.frames)) / self.fps if times_s is None else np.asarray(times_s, float)
        self.intrinsics = SimpleNamespace(
            width=self.frames.shape[2],
            height=self.frames.shape[1],
            fx=float(fx),
            fy=float(fy),
            ppx=float(ppx),
            ppy=float(ppy),
            model="brown_conrady",
            coeffs=[0.0] * 5,
        )
        self.depth_scale_m = float(depth_scale_m)
        self.info = {
            "name": name,
            "serial_number": serial,
            "firmware_version": "emulated",
            "product_line": product_line,
            "usb_type_descriptor": "3.2",
        }
        self.timestamp_origin_ms = float(timestamp_origin_ms)
        self.delivered: list[int] = []
        self.starts = 0
        self._t0: float | None = None
        self._stalled = False
        self._plugged = True
        self._skip_to = -1  # frames due up to here were never produced (a stall)
        self._lock = threading.Lock()

    @classmethod
    def from_recording(cls, recording, **options) -> FakeRealSense:
        """The depth camera of a recording (a path or :class:`Recording`): its frames, times and intrinsics."""
        rec = recording if isinstance(recording, Recording) else read_recording(recording)
        name = Path(rec.path).name
        if "depth" not in rec.streams or not len(rec.streams["depth"]):
            raise ValueError(f"{name}: no depth frames to emulate")
        cam = rec.metadata.get("camera") or {}
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in cam]
        if missing:
            raise ValueError(f"{name}: the metadata has no camera {', '.join(missing)}")
        depth = rec.streams["depth"]
        return cls(
            depth["depth"],
            depth.spec.rate_hz,
            fx=cam["fx"],
            fy=cam["fy"],
            ppx=cam["cx"],
            ppy=cam["cy"],
            depth_scale_m=cam.get("depth_unit_mm", 1.0) / 1000.0,
            times_s=depth.timestamps,
            name=f"emulated RealSense ({name})",
            **options,
        )

    # -- test controls
    def start(self, at: float | None = None) -> FakeRealSense:
        """Start the camera's clock (``at``: the ``time.monotonic()`` of ``times_s == 0``)."""
        self._t0 = time.monotonic() if at is None else float(at)
        return self

    def stall(self) -> None:
        with self._lock:
            self._stalled = True

    def resume(self) -> None:
        with self._lock:
            self._stalled = False
            self._skip_to = self._due() - 1

    def unplug(self) -> None:
        with self._lock:
            self._plugged = False

    def replug(self) -> None:
        with self._lock:
            self._plugged = True
            self._skip_to = self._due() - 1

    @property
    def finished(self) -> bool:
        """True once the last frame is due."""
        return self._t0 is not None and self._due() >= len(self.frames)

    def _due(self) -> int:
        """How many frames are due by now."""
        if self._t0 is None:
            return 0
        return int(np.searchsorted(self.times_s, time.monotonic() - self._t0, side="right"))

    # -- the pyrealsense2 calls
    def pipeline(self) -> _FakePipeline:
        return _FakePipeline(self)

    def config(self) -> _FakeConfig:
        return _FakeConfig()

    def context(self) -> SimpleNamespace:
        return SimpleNamespace(query_devices=lambda: [_FakeDevice(self)] if self._plugged else [])


class _FakeConfig:
    def __init__(self):
        self.serial = None
        self.streams = []

    def enable_device(self, serial: str) -> None:
        self.serial = serial

    def enable_stream(self, stream, width: int, height: int, fmt, fps: int) -> None:
        self.streams.append((stream, int(width), int(height), fmt, int(fps)))


class _FakeDevice:
    def __init__(self, camera: FakeRealSense):
        self._camera = camera

    def get_info(self, key: str) -> str:
        return self._camera.info[key]

    def supports(self, key: str) -> bool:
        return key in self._camera.info

    def first_depth_sensor(self) -> SimpleNamespace:
        return SimpleNamespace(get_depth_scale=lambda: self._camera.depth_scale_m)


class _FakeStreamProfile:
    def __init__(self, camera: FakeRealSense, fps: int):
        self._camera, self._fps = camera, fps

    def as_video_stream_profile(self) -> _FakeStreamProfile:
        return self

    def get_intrinsics(self) -> SimpleNamespace:
        return SimpleNamespace(**vars(self._camera.intrinsics))

    def fps(self) -> int:
        return self._fps


class _FakeProfile:
    def __init__(self, camera: FakeRealSense, fps: int):
        self._camera, self._fps = camera, fps

    def get_device(self) -> _FakeDevice:
        return _FakeDevice(self._camera)

    def get_stream(self, stream) -> _FakeStreamProfile:
        if stream != FakeRealSense.stream.depth:
            raise RuntimeError(f"profile has no {stream} stream")
        return _FakeStreamProfile(self._camera, self._fps)


class _FakeDepthFrame:
    def __init__(self, camera: FakeRealSense, k: int):
        self._camera, self._k = camera, k

    def __bool__(self) -> bool:
        return True

    def get_data(self) -> np.ndarray:
        data = self._camera.frames[self._k].view()
        data.setflags(write=False)
        return data

    def get_timestamp(self) -> float:
        return self._camera.timestamp_origin_ms + 1000.0 * float(self._camera.times_s[self._k])

    def get_frame_number(self) -> int:
        return self._k + 1

    def get_width(self) -> int:
        return self._camera.frames.shape[2]

    def get_height(self) -> int:
        return self._camera.frames.shape[1]


class _FakePipeline:
    def __init__(self, camera: FakeRealSense):
        self._camera = camera
        self._running = False
        self._last = -1

    def start(self, config: _FakeConfig | None = None) -> _FakeProfile:
        cam = self._camera
        with cam._lock:
            if not cam._plugged:
                raise RuntimeError("No device connected")
            fps = cam.fps
            if config is not None:
                if config.serial is not None and config.serial != cam.info["serial_number"]:
                    raise RuntimeError("No device connected")
                h, w = cam.frames.shape[1:]
                for _, width, height, _, rate in config.streams:
                    if (width, height) != (w, h):
                        raise RuntimeError("Couldn't resolve requests")
                    fps = rate
            if cam._t0 is None:
                cam._t0 = time.monotonic()
            cam.starts += 1
            self._running = True
            self._last = max(self._last, cam._skip_to, cam._due() - 1)  # a stream starts with the next frame
        return _FakeProfile(cam, int(round(fps)))

    def stop(self) -> None:
        self._running = False

    def wait_for_frames(self, timeout_ms: int = 5000) -> SimpleNamespace:
        cam = self._camera
        deadline = time.monotonic() + timeout_ms / 1000.0
        while True:
            with cam._lock:
                if not self._running:
                    raise RuntimeError("wait_for_frames cannot be called before start()")
                if not cam._plugged:
                    raise RuntimeError("Device disconnected")
                k = cam._due() - 1
                if not cam._stalled and k > max(self._last, cam._skip_to):
                    self._last = k
                    cam.delivered.append(k)
                    frame = _FakeDepthFrame(cam, k)
                    return SimpleNamespace(get_depth_frame=lambda: frame)  # noqa: B023 - returned: the loop ends here
                nxt = self._last + 1
                due_at = cam._t0 + cam.times_s[nxt] if nxt < len(cam.times_s) and not cam._stalled else math.inf
            now = time.monotonic()
            if now >= deadline:
                raise RuntimeError(f"Frame didn't arrive within {timeout_ms}")
            time.sleep(max(0.0, min(due_at - now, deadline - now, 0.005)))


__all__ = ["SerialDeviceEmulator", "OscGloveSender", "FakeRealSense", "free_udp_port"]
