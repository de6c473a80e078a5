"""BROAD-format trials: one IMU with an optical reference orientation, one HDF5 file per trial.

The Berlin Robust Orientation Estimation Assessment Dataset (Laidig, Caruso, Cereatti, Seel,
Data 6(7), 2021) stores per trial ``imu_gyr`` (N, 3) rad/s, ``imu_acc`` (N, 3) m/s^2, ``imu_mag``
(N, 3) uT, ``opt_quat`` (N, 4) wxyz sensor-to-ENU (NaN where the markers were not seen),
``movement`` (N,) bool (the samples that count for the error) and the attribute ``sampling_rate``
(Hz).  A file may carry ``imu_time`` (N,) s instead of relying on the rate alone.

:func:`load_trial` checks everything the benchmark relies on and raises
:class:`~handfusion.io.joint_files.InputError` with one line naming the file and the dataset.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .joint_files import InputError

#: The benchmark's groups of trials, by BROAD's trial names (``NN_disturbed_tapping_A`` ...).
GROUPS = ("undisturbed", "tapping_vibration", "magnetic")
#: More of the movement phase than this without a reference and the trial is not scored.
MAX_MISSING_REFERENCE = 0.2


@dataclass(frozen=True, eq=False)
class BroadTrial:
    """One trial: ``timestamps (n,)`` s, ``gyro``, ``accel``, ``mag`` ``(n, 3)`` rad/s, m/s^2, uT,
    ``reference (n, 4)`` wxyz sensor-to-ENU, unit (NaN where unseen), ``movement (n,)`` bool,
    ``rate_hz``; ``group`` one of :data:`GROUPS`."""

    name: str
    rate_hz: float
    timestamps: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    mag: np.ndarray
    reference: np.ndarray
    movement: np.ndarray
    group: str

    @property
    def scored(self) -> np.ndarray:
        """``(n,)`` bool: the movement samples with a reference, the ones the error is taken over."""
        return self.movement & np.isfinite(self.reference).all(axis=1)


def trial_group(name: str) -> str:
    """The group of a BROAD trial by its name: ``undisturbed``, ``tapping_vibration`` or ``magnetic``."""
    if "undisturbed" in name:
        return "undisturbed"
    if re.search(r"tapping|vibration", name):
        return "tapping_vibration"
    return "magnetic"


def _dataset(f, path, key: str, width: int | None, n: int | None) -> np.ndarray:
    if key not in f:
        raise InputError(f"{path}: dataset {key!r} is missing")
    value = np.asarray(f[key][()])
    shape = (n if n is not None else value.shape[0],) + ((width,) if width else ())
    if value.ndim != len(shape) or value.shape != shape:
        raise InputError(f"{path}: dataset {key!r} has shape {value.shape}, expected {shape}")
    return value


def load_trial(path) -> BroadTrial:
    """Read and check one BROAD-format trial (module docstring); :class:`InputError` names what is wrong.

    Refused: a file that is not HDF5, a missing dataset or rate, shapes that disagree, a clock that
    does not increase, non-finite IMU samples, a magnetometer that is constant (a dead sensor), a
    reference missing on more than :data:`MAX_MISSING_REFERENCE` of the movement phase or not unit
    length.  Shorter NaN runs in the reference are the benchmark's to skip (BROAD has some).
    """
    import h5py

    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputError(f"{path}: not a readable HDF5 file ({exc})") from None
    with f:
        gyro = _dataset(f, path, "imu_gyr", 3, None).astype(float)
        n = len(gyro)
        accel = _dataset(f, path, "imu_acc", 3, n).astype(float)
        mag = _dataset(f, path, "imu_mag", 3, n).astype(float)
        reference = _dataset(f, path, "opt_quat", 4, n).astype(float)
        movement = _dataset(f, path, "movement", None, n).astype(bool)
        if "imu_time" in f:
            t = _dataset(f, path, "imu_time", None, n).astype(float)
            rate = 1.0 / float(np.median(np.diff(t))) if n > 1 else math.nan
        else:
            rate = float(np.asarray(f.attrs.get("sampling_rate", math.nan)).reshape(-1)[0])
            t = np.arange(n) / rate
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(f"{path}: attribute 'sampling_rate' is missing or not a positive number of Hz")
    if n < 2 or not np.all(np.diff(t) > 0):
        k = int(np.argmax(np.diff(t) <= 0)) + 1 if n >= 2 else 0
        raise InputError(f"{path}: dataset 'imu_time': the clock does not increase at sample {k}")
    for key, value in (("imu_gyr", gyro), ("imu_acc", accel), ("imu_mag", mag)):
        bad = ~np.isfinite(value).all(axis=1)
        if bad.any():
            raise InputError(f"{path}: dataset {key!r}: {int(bad.sum())} samples are NaN or inf (first at {int(np.argmax(bad))})")
    if np.ptp(mag, axis=0).max() == 0.0:
        raise InputError(f"{path}: dataset 'imu_mag' is constant (a magnetometer that delivers nothing)")
    if not movement.any():
        raise InputError(f"{path}: dataset 'movement' marks no samples")
    seen = np.isfinite(reference).all(axis=1)
    missing = float(np.mean(~seen[movement]))
    if missing > MAX_MISSING_REFERENCE:
        raise InputError(f"{path}: dataset 'opt_quat' is NaN on {100 * missing:.0f} % of the movement phase")
    norm = np.linalg.norm(reference[seen], axis=1)
    if len(norm) and np.abs(norm - 1.0).max() > 1e-3:
        raise InputError(f"{path}: dataset 'opt_quat' is not unit quaternions (norm up to {norm.max():.3f})")
    return BroadTrial(path.stem, rate, t, gyro, accel, mag, reference, movement, trial_group(path.stem))


def trial_paths(directory) -> list[Path]:
    """The ``*.hdf5`` / ``*.h5`` files of ``directory``, sorted; :class:`InputError` if there are none."""
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError(f"{directory}: no such directory")
    paths = sorted(p for p in directory.iterdir() if p.suffix.lower() in (".hdf5", ".h5") and p.is_file())
    if not paths:
        raise InputError(f"{directory}: no BROAD trials (*.hdf5)")
    return paths
