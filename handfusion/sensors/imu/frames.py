"""The one place that pins the IMU estimator's frames and units.  Nothing else in
:mod:`handfusion.sensors.imu` re-declares them.

AHRS earth frame: imufusion's **NWU** convention, x magnetic north (horizontal), y west, z up.
The filter's quaternions are sensor-to-earth (they rotate sensor-frame vectors into NWU), (w, x, y, z)
as :func:`~handfusion.hand.rotations.matrix_from_quaternion` takes them.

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
