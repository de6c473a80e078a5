"""The shoulder's motion from the upper-arm IMU: a small Kalman filter on its position, velocity and the
accelerometer's bias, corrected by the camera while it sees the hand.

The arm chain hangs the hand from the shoulder (:mod:`.arm`).  A seated user's trunk still sways, and
the chain anchored to the camera's last second then lags the hand by a good part of that.  The upper-arm IMU feels the shoulder's acceleration: its
specific force ``f`` turned into the camera frame by its AHRS orientation, gravity removed, less the
lever-arm terms of its offset ``r`` from the shoulder (sensor frame, mm)::

    a_shoulder = G (B f - g_up) - R_s (alpha x r + omega x (omega x r))

(``B`` sensor-to-earth, ``G`` earth-to-camera, ``R_s = G B`` sensor-to-camera, ``omega`` the gyro,
``alpha`` its rate of change).  Per camera axis the filter's state is ``p`` (mm), ``v`` (mm/s) and ``b``
(mm/s^2, what the world-frame acceleration reads too much: the accelerometer's bias and the AHRS's tilt
leaking gravity), driven by ``p'' = a_shoulder - b``.  A shoulder measurement (the camera's wrist minus
the chain's arm vector) corrects all three.

Integrated twice, what is left of ``b`` after the camera goes (it changes as the arm turns) runs away
within seconds (``docs/fusion.md``, "The shoulder").  So the acceleration bridges short gaps only: once no measurement has come for ``leak_after_s`` the state is drawn towards a target
(the tracker's: where the anchored arm chain puts the shoulder) as a damped spring
(``- w0^2 (p - target) - 2 zeta w0 (v - target')``), the acceleration left out.  While measured the
spring is off (a spring against measurements would be read as bias).

The three axes share one model and the measurements are isotropic, so one ``(3, 3)`` covariance serves
all three (the state is a ``(3, 3)`` array: rows ``p, v, b``, columns the camera axes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from scipy.linalg import expm

from ...wearable import STANDARD_GRAVITY

#: Gravity in the AHRS earth frame (NWU, :mod:`.frames`), m/s^2, as a specific force at rest reads it.
_UP_SPECIFIC_FORCE = np.array([0.0, 0.0, STANDARD_GRAVITY])


@dataclass(frozen=True)
class ShoulderFilterSettings:
    """The shoulder filter's model (mm, s).

    Attributes:
        accel_noise: white error of the acceleration it is driven by, mm/s^2/sqrt(Hz).
        bias_walk: random walk of the bias, mm/s^2/sqrt(s).
        bias_sd: the bias's sd at the start, mm/s^2.
        position_sd: the position's sd at the start (about the first measurement), mm.
        measurement_sd: a shoulder measurement's noise, mm.
        leak_rad_s, leak_damping: the spring's natural frequency ``w0`` (rad/s) and damping ratio.
        leak_after_s: the spring acts once no measurement has come for this long, s.
        max_step_s: a gap between IMU samples longer than this starts the filter again (the IMU's
            AHRS restarted or the stream broke), s.
    """

    accel_noise: float = 60.0
    bias_walk: float = 10.0
    bias_sd: float = 300.0
    position_sd: float = 20.0
    measurement_sd: float = 8.0
    leak_rad_s: float = 8.0
    leak_damping: float = 1.0
    leak_after_s: float = 0.3
    max_step_s: float = 0.1

    def __post_init__(self):
        for name in (f.name for f in fields(self)):  # every setting is a positive number
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"ShoulderFilterSettings.{name} must be a positive number, got {v!r}")


def shoulder_acceleration(timestamps, sensor_to_earth, earth_to_camera, gyro, accel, lever_mm) -> np.ndarray:
    """``(n, 3)`` mm/s^2: the shoulder's acceleration in the camera frame from the upper-arm IMU's samples.

    ``timestamps (n,)`` s; ``sensor_to_earth (n, 3, 3)`` the AHRS's orientations (NWU); ``earth_to_camera
    (3, 3)``; ``gyro (n, 3)`` rad/s and ``accel (n, 3)`` m/s^2 (specific force) in the sensor frame;
    ``lever_mm (3,)`` the IMU's offset from the shoulder in the sensor frame.  The angular acceleration is
    the gyro's backward difference (0 at the first sample)."""
    t = np.asarray(timestamps, float)
    b = np.asarray(sensor_to_earth, float)
    w = np.asarray(gyro, float)
    r = np.asarray(lever_mm, float)
    dt = np.diff(t, prepend=t[0] if len(t) else 0.0)
    alpha = np.zeros_like(w)
    if len(t) > 1:
        alpha[1:] = np.diff(w, axis=0) / np.maximum(dt[1:, None], 1e-6)
    lever = np.cross(alpha, r) + np.cross(w, np.cross(w, r))  # mm/s^2, sensor frame
    earth = np.einsum("nij,nj->ni", b, np.asarray(accel, float)) - _UP_SPECIFIC_FORCE  # m/s^2
    return 1000.0 * earth @ np.asarray(earth_to_camera, float).T - np.einsum("ij,njk,nk->ni", earth_to_camera, b, lever)


class ShoulderFilter:
    """The streaming filter (module docstring): :meth:`predict` per IMU sample, :meth:`update` per shoulder
    measurement, :attr:`position` between them.  Not started (:attr:`started` False) before the first
    measurement, and started again by :meth:`reset`."""

    def __init__(self, settings: ShoulderFilterSettings = ShoulderFilterSettings()):
        self.settings = settings
        self._transitions = {}  # (dt in us, leaking) -> (F (3, 3), G (3,), Q (3, 3))
        self.reset()

    def reset(self) -> None:
        """Forget the state: the next measurement starts the filter again."""
        self.state = np.zeros((3, 3))  # rows p (mm), v (mm/s), b (mm/s^2); columns the camera axes
        self.covariance = np.zeros((3, 3))
        self.started = False
        self.time = -math.inf  # s, the state's time
        self.last_measured = -math.inf  # s

    @property
    def position(self) -> np.ndarray:
        """``(3,)`` mm: the shoulder now (meaningless before :attr:`started`)."""
        return self.state[0]

    def _transition(self, dt: float, leaking: bool):
        key = (round(dt * 1e6), leaking)
        cached = self._transitions.get(key)
        if cached is None:
            cfg = self.settings
            w0 = cfg.leak_rad_s if leaking else 0.0
            a = np.array([[0.0, 1.0, 0.0], [-(w0**2), -2.0 * cfg.leak_damping * w0, -1.0], [0.0, 0.0, 0.0]])
            # The input (acceleration, and the spring's pull) enters the velocity: its gain is the
            # integral of exp(A s) over the step, from the augmented matrix's exponential.
            aug = np.zeros((4, 4))
            aug[:3, :3], aug[1, 3] = a, 1.0
            e = expm(aug * dt)
            q = cfg.accel_noise**2 * np.array([[dt**3 / 3, dt**2 / 2, 0.0], [dt**2 / 2, dt, 0.0], [0.0, 0.0, 0.0]])
            q[2, 2] = cfg.bias_walk**2 * dt
            cached = (e[:3, :3], e[:3, 3], q)
            if len(self._transitions) > 64:
                self._transitions.clear()
            self._transitions[key] = cached
        return cached

    def predict(self, t: float, acceleration, target=None, target_velocity=None) -> None:
        """Move the state to ``t`` s on the shoulder's ``acceleration (3,)`` mm/s^2 (None: not known, the
        bias taken for it).  ``target``, ``target_velocity`` ``(3,)`` mm, mm/s: where the spring pulls once
        unmeasured (None: no pull).  A step longer than ``max_step_s`` resets the filter."""
        if not self.started:
            self.time = t
            return
        dt = t - self.time
        if dt <= 0.0:
            return
        if dt > self.settings.max_step_s:
            self.reset()
            return
        leaking = target is not None and t - self.last_measured > self.settings.leak_after_s
        f, g, q = self._transition(dt, leaking)
        # Once drawn back, the acceleration is left out: its error over w0^2 (tilt leakage, the lever
        # arm's error as the arm swings) cost more than its motion gave.
        u = self.state[2] if acceleration is None or leaking else np.asarray(acceleration, float)
        if leaking:
            cfg = self.settings
            v_target = np.zeros(3) if target_velocity is None else np.asarray(target_velocity, float)
            u = u + cfg.leak_rad_s**2 * np.asarray(target, float) + 2.0 * cfg.leak_damping * cfg.leak_rad_s * v_target
        self.state = f @ self.state + np.outer(g, u)
        self.covariance = f @ self.covariance @ f.T + q
        self.time = t

    def update(self, t: float, shoulder_mm, sd_mm: float | None = None) -> None:
        """A measurement of the shoulder ``(3,)`` mm at the state's time (``t`` s; the first one starts the
        filter there), of noise ``sd_mm`` (default ``measurement_sd``)."""
        z = np.asarray(shoulder_mm, float)
        if not np.all(np.isfinite(z)):
            return
        cfg = self.settings
        r = (cfg.measurement_sd if sd_mm is None else float(sd_mm)) ** 2
        if not self.started:
            self.state = np.zeros((3, 3))
            self.state[0] = z
            self.covariance = np.diag([cfg.position_sd**2, (cfg.position_sd * cfg.leak_rad_s) ** 2, cfg.bias_sd**2])
            self.started, self.time, self.last_measured = True, t, t
            return
        p = self.covariance
        gain = p[:, 0] / (p[0, 0] + r)
        self.state = self.state + np.outer(gain, z - self.state[0])
        self.covariance = p - np.outer(gain, p[0])
        self.last_measured = max(self.last_measured, t)


def track_shoulder(
    timestamps,
    acceleration,
    measurement_times=(),
    measurements=None,
    target=None,
    settings: ShoulderFilterSettings = ShoulderFilterSettings(),
) -> np.ndarray:
    """``(n, 3)`` mm: the filter run over a recording's IMU samples (NaN before the first measurement).

    ``timestamps (n,)`` s and ``acceleration (n, 3)`` mm/s^2 (:func:`shoulder_acceleration`; a NaN row: not
    known); ``measurements (m, 3)`` mm at ``measurement_times (m,)`` s, each applied at the last sample at or
    before it; ``target (n, 3)`` mm or None: the spring's target at each sample."""
    t = np.asarray(timestamps, float)
    acc = np.asarray(acceleration, float)
    mt = np.asarray(measurement_times, float)
    z = np.zeros((0, 3)) if measurements is None else np.asarray(measurements, float)
    if len(mt) != len(z):
        raise ValueError(f"{len(mt)} measurement times for {len(z)} measurements")
    tgt = None if target is None else np.asarray(target, float)
    tgt_v = None if tgt is None else np.gradient(tgt, t, axis=0) if len(t) > 1 else np.zeros_like(tgt)
    # Each measurement at the last sample at or before it, in time order.
    at = np.searchsorted(t, mt, side="right") - 1
    order = np.argsort(mt, kind="stable")
    by_sample = {}
    for j in order:
        if at[j] >= 0:
            by_sample.setdefault(int(at[j]), []).append(j)
    f = ShoulderFilter(settings)
    out = np.full((len(t), 3), np.nan)
    for k in range(len(t)):  # the filter is sequential; each step is a few 3x3 products
        a = acc[k] if np.all(np.isfinite(acc[k])) else None
        f.predict(t[k], a, None if tgt is None else tgt[k], None if tgt_v is None else tgt_v[k])
        for j in by_sample.get(k, ()):
            f.update(t[k], z[j])
        if f.started:
            out[k] = f.position
    return out
