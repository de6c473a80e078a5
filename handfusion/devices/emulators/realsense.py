"""An emulated depth camera: :class:`FakeRealSense`, a stand-in for the ``pyrealsense2`` module.

It owns the part of the librealsense API that :class:`~handfusion.devices.realsense.RealSenseSource`
and ``handfusion devices`` call (pipeline, config, context, device info, intrinsics, frames), with
librealsense's newest-frame-wins delivery, and the faults a test needs: frames stalling, the
camera unplugged and plugged back in.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ...io.recording.reader import Recording, read_recording


class FakeRealSense:
    """A stand-in for the ``pyrealsense2`` module: one depth camera playing ``frames (n, H, W)``
    uint16 at ``times_s`` (default ``k / fps``) after :meth:`start` (or the first pipeline start).

    It has what :class:`~handfusion.devices.realsense.RealSenseSource` and ``handfusion devices`` call:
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
