"""The one place that pins the IMU estimator's frames and units.  Nothing else in
:mod:`handfusion.sensors.imu` re-declares them.

AHRS earth frame: imufusion's **NWU** convention, x magnetic north (horizontal), y west, z up.
The filter's quaternions are sensor-to-earth (they rotate sensor-frame vectors into NWU).

Camera frame (``handfusion.conventions``): x right, y down, z forward.  A level camera looking
magnetic north has north = +z, west = -x, up = -y; that is :data:`NWU_TO_CAMERA`, the *nominal*
earth-to-camera rotation (the simulator's world: gravity +y, the Earth's field north along +z).
A real camera has an unknown heading (and tilt) with respect to NWU; calibration
(:func:`~handfusion.sensors.imu.calibration.calibrate_arm`) estimates that rotation from confident
depth frames, starting from this nominal one.

Sensor frame: the IMU's own axes, whatever its mounting; gyro rad/s, accelerometer m/s^2 specific
force (+9.81 along the axis pointing up at rest), magnetometer uT.  imufusion wants deg/s, g and
any consistent field unit: :func:`to_imufusion_units` converts, nowhere else.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: imufusion's ``CONVENTION_*`` name used for every filter.
AHRS_CONVENTION = "NWU"
#: ``(3, 3)`` nominal earth (NWU) to camera rotation; columns are north, west, up in camera axes.
NWU_TO_CAMERA = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
NWU_TO_CAMERA.setflags(write=False)
#: Standard gravity (m/s^2) for converting specific force to g.
STANDARD_GRAVITY = 9.80665
_DEG_PER_RAD = 180.0 / math.pi


def to_imufusion_units(gyro, accel) -> tuple[np.ndarray, np.ndarray]:
    """``gyro (n, 3)`` rad/s -> deg/s and ``accel (n, 3)`` m/s^2 -> g, float64 C-contiguous."""
    return (np.ascontiguousarray(np.asarray(gyro, float) * _DEG_PER_RAD),
            np.ascontiguousarray(np.asarray(accel, float) / STANDARD_GRAVITY))  # fmt: skip


def earth_to_camera(rotations, earth_to_camera_rotation=NWU_TO_CAMERA) -> np.ndarray:
    """``(..., 3, 3)`` sensor-to-camera rotations from sensor-to-earth (NWU) ones."""
    return np.asarray(earth_to_camera_rotation, float) @ np.asarray(rotations, float)


def quaternion_wxyz_to_matrix(q) -> np.ndarray:
    """``(..., 3, 3)`` rotation matrices of ``(..., 4)`` quaternions (w, x, y, z), normalised first."""
    q = np.asarray(q, float)
    out = np.empty(q.shape[:-1] + (3, 3))
    # Compiled: the tracker converts one quaternion at a time, where numpy's calls cost 80 us.
    _matrix_kernel(np.ascontiguousarray(q).reshape(-1, 4), out.reshape(-1, 3, 3))
    return out


@njit(cache=True)
def _matrix_kernel(q, m):
    for i in range(q.shape[0]):
        inv = 1.0 / np.sqrt(q[i, 0] * q[i, 0] + q[i, 1] * q[i, 1] + q[i, 2] * q[i, 2] + q[i, 3] * q[i, 3])
        w, x, y, z = q[i, 0] * inv, q[i, 1] * inv, q[i, 2] * inv, q[i, 3] * inv
        m[i, 0, 0], m[i, 0, 1], m[i, 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        m[i, 1, 0], m[i, 1, 1], m[i, 1, 2] = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        m[i, 2, 0], m[i, 2, 1], m[i, 2, 2] = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
