"""An Intel RealSense depth camera (D4xx, SR305) through ``pyrealsense2``, imported when started.

The depth stream is configured as z16 at the requested size and rate; the intrinsics come from
the stream profile and the depth unit from the depth sensor, so the session metadata describes
the camera as it is.  Frame timestamps (ms, the camera's clock) are mapped onto the session
clock.  When frames stop (``wait_for_frames`` times out) or the camera vanishes, the pipeline is
stopped and started again with backoff.
"""

from __future__ import annotations

import time

import numpy as np

from ..io.recording.schema import StreamSpec
from .reader import ReaderSource
from .samples import Sample, SourceError

#: The depth range a camera reports when not given, mm, by product: SR300/SR305 0.2-1.5 m; D4xx up to 10 m.
DEPTH_RANGE_MM = {"SR300": (150.0, 1500.0), "D400": (100.0, 10000.0)}
_DEFAULT_RANGE_MM = (100.0, 10000.0)
#: Longest a read blocks, s (``close`` waits at most this long for the reader thread).
_WAIT_SLICE_S = 0.1


def import_pyrealsense2():
    """The ``pyrealsense2`` module, or a :class:`SourceError` saying how to install it."""
    try:
        import pyrealsense2
    except ImportError:
        raise SourceError("RealSense cameras need pyrealsense2: pip install handfusion[realsense]") from None
    return pyrealsense2


class RealSenseSource(ReaderSource):
    """The ``depth`` stream of a RealSense camera: ``depth (H, W)`` uint16 in the camera's depth unit.

    Args:
        serial: the camera's serial number (default: the first camera found).
        width, height, fps: the depth stream (default 640x480 at 30 Hz, which D4xx and SR305 support).
        backend: the ``pyrealsense2`` module, or a stand-in with the same calls
            (:class:`~.emulators.FakeRealSense`); default: ``pyrealsense2``, imported at start.
        frame_timeout_s: frames missing this long count as the camera lost (the pipeline restarts);
            ``first_frame_timeout_s`` after a start (a D4xx takes up to about 2 s for its first frame).
        min_depth_mm, max_depth_mm: the working range written to the metadata (default by product line).

    Metadata: ``{"camera": {"width", "height", "fx", "fy", "cx", "cy", "depth_unit_mm",
    "min_depth_mm", "max_depth_mm", "frame", "model", "serial"}}``, as recordings hold it.
    """

    CONNECTED_ON_OPEN = False  # a restarted pipeline may still send nothing

    def __init__(
        self,
        serial: str | None = None,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        *,
        backend=None,
        frame_timeout_s: float = 1.0,
        first_frame_timeout_s: float = 5.0,
        min_depth_mm: float | None = None,
        max_depth_mm: float | None = None,
        name: str | None = None,
        **reader_options,
    ):
        super().__init__(name or ("depth=realsense" + (f":{serial}" if serial else "")), **reader_options)
        self.serial = serial
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        self.frame_timeout_s = float(frame_timeout_s)
        self.first_frame_timeout_s = float(first_frame_timeout_s)
        self._last_frame_at, self._frame_limit_s = 0.0, self.first_frame_timeout_s
        self.depth_range_mm = (min_depth_mm, max_depth_mm)
        self._backend = backend
        self._rs = None
        self._last_frame_number: int | None = None

    def _open(self, first: bool):
        rs = self._rs = self._rs or self._backend or import_pyrealsense2()
        config = rs.config()
        if self.serial:
            config.enable_device(self.serial)
        config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        pipeline = rs.pipeline()
        try:
            profile = pipeline.start(config)
        except RuntimeError as exc:
            which = f"RealSense {self.serial}" if self.serial else "a RealSense camera"
            raise SourceError(f"cannot start {which} at {self.width}x{self.height} z16 {self.fps} Hz ({exc})") from None
        try:
            camera = self._camera(rs, profile)
        except BaseException:
            pipeline.stop()
            raise
        if first:
            self._streams = [
                StreamSpec(
                    "depth", {"depth": ("uint16", (camera["height"], camera["width"]))}, float(self.fps), {"depth": "depth_unit"}
                )
            ]
            self._metadata = {"camera": camera}
        elif camera != self._metadata["camera"]:
            self._note(
                f"the camera came back as {camera['model']} {camera['serial']} with other intrinsics; "
                "the session keeps the first camera's"
            )
        self._last_frame_number = None
        self._last_frame_at, self._frame_limit_s = time.monotonic(), self.first_frame_timeout_s
        self.device_clock.reset()
        return pipeline

    def _camera(self, rs, profile) -> dict:
        """The camera entry of the session metadata, read from the started pipeline's profile."""
        device = profile.get_device()
        intr = profile.get_stream(rs.stream.depth).as_video_stream_profile().get_intrinsics()
        # The scale is a float32 (0.001 reads 0.0010000000474974513): 7 significant digits are its own.
        depth_unit_mm = float(f"{float(device.first_depth_sensor().get_depth_scale()) * 1000.0:.7g}")
        if not depth_unit_mm > 0:
            raise SourceError(f"the camera reports a depth scale of {depth_unit_mm / 1000.0} m per unit")
        model = _info(rs, device, "name")
        lo, hi = DEPTH_RANGE_MM.get(_info(rs, device, "product_line"), _DEFAULT_RANGE_MM)
        lo = self.depth_range_mm[0] if self.depth_range_mm[0] is not None else lo
        hi = self.depth_range_mm[1] if self.depth_range_mm[1] is not None else hi
        hi = min(hi, depth_unit_mm * np.iinfo(np.uint16).max)  # what uint16 counts can hold
        return {
            "width": int(intr.width),
            "height": int(intr.height),
            "fx": float(intr.fx),
            "fy": float(intr.fy),
            "cx": float(intr.ppx),
            "cy": float(intr.ppy),
            "depth_unit_mm": depth_unit_mm,
            "min_depth_mm": float(lo),
            "max_depth_mm": float(hi),
            "frame": "x right, y down, z forward",
            "model": model,
            "serial": _info(rs, device, "serial_number"),
        }

    def _read(self, pipeline) -> list[Sample]:
        asked = time.monotonic()
        try:  # in short slices, so that close() is prompt
            frames = pipeline.wait_for_frames(int(_WAIT_SLICE_S * 1000))
        except RuntimeError as exc:  # a timeout, or the camera gone: the same to us until the limit
            if time.monotonic() - self._last_frame_at > self._frame_limit_s:
                raise TimeoutError(f"no frame for {self._frame_limit_s:g} s ({exc})") from None
            self._stop.wait(max(0.0, _WAIT_SLICE_S - (time.monotonic() - asked)))
            return []
        self._last_frame_at, self._frame_limit_s = time.monotonic(), self.frame_timeout_s
        host_t = self._now()
        depth = frames.get_depth_frame()
        if not depth:
            return []
        image = np.array(depth.get_data(), dtype=np.uint16, copy=True)  # the frame's memory goes back to librealsense
        shape = self._streams[0].fields["depth"][1]
        if image.shape != shape:
            self._drop(f"a frame of {image.shape[1]}x{image.shape[0]} px, the stream is {shape[1]}x{shape[0]}")
            return []
        number = int(depth.get_frame_number())
        if self._last_frame_number is not None and number > self._last_frame_number + 1:
            self._drop(count=number - self._last_frame_number - 1)  # frames the camera made but we did not get
        self._last_frame_number = number
        t = self._stamp("depth", float(depth.get_timestamp()) / 1000.0, host_t)
        return [Sample("depth", t, {"depth": image})]

    def _close(self, pipeline) -> None:
        pipeline.stop()


def _info(rs, device, key: str) -> str:
    """A camera_info field of ``device`` (``""`` when it has none)."""
    field = getattr(rs.camera_info, key)
    try:
        return str(device.get_info(field)) if device.supports(field) else ""
    except RuntimeError:
        return ""


def list_cameras(backend=None) -> list[dict]:
    """The RealSense cameras connected now: ``name``, ``serial``, ``product_line``, ``firmware``."""
    rs = backend or import_pyrealsense2()
    return [
        {
            "name": _info(rs, d, "name"),
            "serial": _info(rs, d, "serial_number"),
            "product_line": _info(rs, d, "product_line"),
            "firmware": _info(rs, d, "firmware_version"),
        }
        for d in rs.context().query_devices()
    ]


__all__ = ["RealSenseSource", "import_pyrealsense2", "list_cameras", "DEPTH_RANGE_MM"]
