"""Depth cameras: pinhole intrinsics (:class:`CameraIntrinsics`) and a table of sensor families.

The bottom of the house beside :mod:`handfusion.conventions`: it imports only numpy and the standard
library, so the runtime estimator, the live devices and the simulator all share it.

Camera frame: x right, y down, z forward (mm).  Pixel ``(v, u)`` (row, column) has its centre at
image coordinates ``(u, v)``; its ray is ``((u - cx) / fx, (v - cy) / fy, 1)``.

:class:`CameraModel` values (``SR305``, ``SR300``, ``D435``, ``D415``, ``L515``, ``AZURE_KINECT_NFOV``,
``KINECT_V2``; all in ``CAMERA_MODELS``) give each sensor's family, resolution, nominal intrinsics,
depth unit and working range.  Every number's source is in ``docs/cameras.md``; most are nominal
(datasheet field of view, centred principal point), not any one unit's calibration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from types import MappingProxyType

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a depth camera.

    Attributes:
        width, height: image size in pixels.
        fx, fy: focal lengths in pixels.  cx, cy: principal point in pixels (pixel centres are at
            integer coordinates, so the image centre is ``((width - 1) / 2, (height - 1) / 2)``).
        depth_unit_mm: the step of one uint16 depth count (0.125 mm, as RealSense SR300/SR305).
        min_depth_mm, max_depth_mm: the working range; the sensor returns 0 outside it.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_unit_mm: float = 0.125
    min_depth_mm: float = 150.0
    max_depth_mm: float = 1000.0

    def __post_init__(self):
        if self.width < 1 or self.height < 1 or not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"camera needs a positive size and focal length, got {self}")
        if not (self.depth_unit_mm > 0 and 0 <= self.min_depth_mm < self.max_depth_mm):
            raise ValueError(f"camera needs depth_unit_mm > 0 and 0 <= min_depth_mm < max_depth_mm, got {self}")
        if self.max_depth_mm / self.depth_unit_mm > np.iinfo(np.uint16).max:
            raise ValueError(f"max_depth_mm {self.max_depth_mm} does not fit uint16 in steps of {self.depth_unit_mm} mm")

    @classmethod
    def sr300_like(cls, width: int = 320, height: int = 240, **kwargs) -> CameraIntrinsics:
        """SR300-class camera: fx = fy = 287.26 px at 320x240 (574.52 at 640x480), centred."""
        return cls(320, 240, 287.26, 287.26, 159.5, 119.5, **kwargs).scaled(width, height)

    @classmethod
    def from_fov(cls, width: int, height: int, horizontal_fov_rad: float, **kwargs) -> CameraIntrinsics:
        """Square pixels, centred principal point, the given horizontal field of view (rad)."""
        f = 0.5 * width / math.tan(0.5 * horizontal_fov_rad)
        return cls(width, height, f, f, 0.5 * (width - 1), 0.5 * (height - 1), **kwargs)

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        """The same camera resampled to ``width x height`` pixels (same field of view)."""
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(
            width,
            height,
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            self.depth_unit_mm,
            self.min_depth_mm,
            self.max_depth_mm,
        )

    def same_optics(self, other: CameraIntrinsics, rel_tol: float = 0.03) -> bool:
        """Whether ``other`` is this camera at some resolution: the same aspect ratio, and focal
        lengths and principal point, relative to the image's size, within ``rel_tol`` (of the size)."""
        if abs(self.width * other.height - other.width * self.height) > rel_tol * self.width * other.height:
            return False
        o = other.scaled(self.width, self.height)
        pairs = (
            (self.fx, o.fx, self.width),
            (self.cx, o.cx, self.width),
            (self.fy, o.fy, self.height),
            (self.cy, o.cy, self.height),
        )
        return all(abs(mine - theirs) <= rel_tol * size for mine, theirs, size in pairs)

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)``."""
        return (self.height, self.width)

    def project(self, points) -> np.ndarray:
        """``(..., 2)`` pixel coordinates ``(u, v)`` of ``points (..., 3)`` mm; NaN where z <= 0."""
        p = np.asarray(points, dtype=float)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(z > 0, 1.0 / z, np.nan)
        return np.stack([self.fx * p[..., 0] * inv + self.cx, self.fy * p[..., 1] * inv + self.cy], axis=-1)

    def ray_slopes(self, u, v) -> tuple[np.ndarray, np.ndarray]:
        """``(x/z, y/z)`` of the rays through pixel columns ``u`` and rows ``v`` (arrays of any shape, each its own)."""
        return (np.asarray(u) - self.cx) / self.fx, (np.asarray(v) - self.cy) / self.fy

    @cached_property
    def _ray_coordinates(self) -> tuple[np.ndarray, np.ndarray]:
        """``(W,)`` x/z and ``(H,)`` y/z of the pixel rays."""
        xs, ys = self.ray_slopes(np.arange(self.width), np.arange(self.height))
        xs.setflags(write=False)
        ys.setflags(write=False)
        return xs, ys

    def pixel_rays(self) -> np.ndarray:
        """``(H, W, 3)`` unit ray direction of every pixel."""
        xs, ys = self._ray_coordinates
        rays = np.empty(self.shape + (3,))
        rays[..., 0] = xs[None, :]
        rays[..., 1] = ys[:, None]
        rays[..., 2] = 1.0
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)

    def backproject(self, depth_mm) -> np.ndarray:
        """``(..., H, W, 3)`` mm: the point seen at every pixel of ``depth_mm (..., H, W)`` (z = depth)."""
        z = np.asarray(depth_mm, dtype=float)
        if z.shape[-2:] != self.shape:
            raise ValueError(f"depth image must end in {self.shape}, got {z.shape}")
        xs, ys = self._ray_coordinates
        return np.stack([z * xs, z * ys[:, None], z], axis=-1)


def intrinsics_from_metadata(metadata: dict) -> CameraIntrinsics:
    """The depth camera of a recording's session metadata (its ``camera`` entry); ValueError naming what is missing."""
    cam = dict(metadata.get("camera") or {})
    names = ("width", "height", "fx", "fy", "cx", "cy", "depth_unit_mm", "min_depth_mm", "max_depth_mm")
    missing = [n for n in names[:6] if n not in cam]
    if missing:
        raise ValueError(f"the recording's metadata has no camera {', '.join(missing)}")
    return CameraIntrinsics(**{n: cam[n] for n in names if n in cam})


FAMILIES = ("structured_light", "active_stereo", "time_of_flight")


@dataclass(frozen=True)
class CameraModel:
    """One depth sensor: its family and nominal intrinsics at its default resolution.

    Attributes:
        name: e.g. ``"RealSense SR305"``.
        family: ``"structured_light"``, ``"active_stereo"`` or ``"time_of_flight"``.
        intrinsics: nominal :class:`CameraIntrinsics` at the default resolution (they carry the
            depth unit and the working range).
        resolutions: ``((width, height), ...)`` the sensor offers, the default first.
    """

    name: str
    family: str
    intrinsics: CameraIntrinsics
    resolutions: tuple[tuple[int, int], ...]

    def __post_init__(self):
        if self.family not in FAMILIES:
            raise ValueError(f"CameraModel {self.name!r}: family must be one of {FAMILIES}, got {self.family!r}")
        if not self.resolutions or tuple(self.resolutions[0]) != (self.intrinsics.width, self.intrinsics.height):
            raise ValueError(
                f"CameraModel {self.name!r}: the first resolution must be the intrinsics' "
                f"{self.intrinsics.width}x{self.intrinsics.height}, got {self.resolutions!r}"
            )

    @property
    def resolution(self) -> tuple[int, int]:
        """``(width, height)`` of the default mode."""
        return (self.intrinsics.width, self.intrinsics.height)

    @property
    def depth_unit_mm(self) -> float:
        """The step of one uint16 depth count, mm."""
        return self.intrinsics.depth_unit_mm

    @property
    def working_range_mm(self) -> tuple[float, float]:
        """``(min, max)`` depth, mm, outside which the sensor returns 0."""
        return (self.intrinsics.min_depth_mm, self.intrinsics.max_depth_mm)

    def at(self, width: int, height: int) -> CameraIntrinsics:
        """The nominal intrinsics in the ``width x height`` mode (one of ``resolutions``)."""
        if (width, height) not in self.resolutions:
            raise ValueError(f"{self.name} offers {', '.join(f'{w}x{h}' for w, h in self.resolutions)}, not {width}x{height}")
        return self.intrinsics.scaled(width, height)


_DEG = math.pi / 180.0

# Sources for every number: docs/cameras.md.
SR305 = CameraModel(
    "RealSense SR305",
    "structured_light",
    CameraIntrinsics(640, 480, 476.007, 476.007, 313.683, 242.755, depth_unit_mm=0.125, max_depth_mm=1500.0),
    ((640, 480),),
)
SR300 = CameraModel(
    "RealSense SR300", "structured_light", CameraIntrinsics.sr300_like(640, 480, max_depth_mm=1500.0), ((640, 480), (320, 240))
)
D435 = CameraModel(
    "RealSense D435",
    "active_stereo",
    CameraIntrinsics.from_fov(848, 480, 87.0 * _DEG, depth_unit_mm=1.0, min_depth_mm=280.0, max_depth_mm=10000.0),
    ((848, 480), (1280, 720)),
)
D415 = CameraModel(
    "RealSense D415",
    "active_stereo",
    CameraIntrinsics.from_fov(848, 480, 65.0 * _DEG, depth_unit_mm=1.0, min_depth_mm=450.0, max_depth_mm=10000.0),
    ((848, 480), (1280, 720)),
)
L515 = CameraModel(
    "RealSense L515",
    "time_of_flight",
    CameraIntrinsics.from_fov(1024, 768, 70.0 * _DEG, depth_unit_mm=0.25, min_depth_mm=250.0, max_depth_mm=9000.0),
    ((1024, 768), (640, 480)),
)
AZURE_KINECT_NFOV = CameraModel(
    "Azure Kinect NFOV unbinned",
    "time_of_flight",
    CameraIntrinsics.from_fov(640, 576, 75.0 * _DEG, depth_unit_mm=1.0, min_depth_mm=500.0, max_depth_mm=3860.0),
    ((640, 576),),
)
KINECT_V2 = CameraModel(
    "Kinect v2",
    "time_of_flight",
    CameraIntrinsics(512, 424, 365.5, 365.5, 256.0, 212.0, depth_unit_mm=1.0, min_depth_mm=500.0, max_depth_mm=4500.0),
    ((512, 424),),
)

CAMERA_MODELS = MappingProxyType({m.name: m for m in (SR305, SR300, D435, D415, L515, AZURE_KINECT_NFOV, KINECT_V2)})

__all__ = [
    "AZURE_KINECT_NFOV",
    "CAMERA_MODELS",
    "D415",
    "D435",
    "FAMILIES",
    "KINECT_V2",
    "L515",
    "SR300",
    "SR305",
    "CameraIntrinsics",
    "CameraModel",
    "intrinsics_from_metadata",
]
