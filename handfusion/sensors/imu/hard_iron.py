"""The magnetometer's hard iron, fitted from the motion itself: :func:`fit_hard_iron` and the
:class:`HardIronFit` it returns.

A field fixed in the world obeys ``m_{k+L} - h = R_rel (m_k - h)`` with ``R_rel`` the
gyro-integrated rotation over the lag, which is linear in the offset ``h``: least squares over the
session with Huber weights, shrunk in directions the motion hardly turned about, then gated so
that only a fit that makes the field a consistent sphere of the Earth's magnitude is applied
(step 1 of :mod:`.ahrs`, whose filter subtracts :attr:`HardIronFit.correction`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ._geometry import prefix_products, relative_step_rotations


@dataclass(frozen=True, eq=False)
class HardIronFit:
    """The magnetometer's hard iron: ``offset (3,)`` uT in the sensor frame, from ``n_pairs`` lagged
    pairs with ``rms_ut`` residual; ``observable`` is False where the motion was too small to tell.

    ``accepted``: whether the offset is subtracted (:attr:`correction`); the gate of
    :func:`fit_hard_iron` refuses a fit that would not make the field a consistent sphere of the
    Earth's magnitude, so an already calibrated magnetometer is left as it is.  ``field_ut``: the
    median field magnitude after the offset; ``spread_before`` / ``spread_after``: the magnitude's
    median absolute deviation relative to its median, without / with the offset; ``reason``: why
    the fit was refused (empty when accepted).
    """

    offset: np.ndarray
    rms_ut: float
    n_pairs: int
    observable: bool
    accepted: bool = False
    field_ut: float = math.nan
    spread_before: float = math.nan
    spread_after: float = math.nan
    reason: str = ""

    @property
    def correction(self) -> np.ndarray:
        """``(3,)`` uT subtracted from the magnetometer: the offset if accepted, else zero."""
        return self.offset if self.accepted else np.zeros(3)


#: The geomagnetic field's magnitude at the Earth's surface, uT (about 22 in the South Atlantic
#: anomaly to 67 near the magnetic poles): a hard-iron fit that leaves another magnitude is refused.
EARTH_FIELD_RANGE_UT = (22.0, 67.0)


def _relative_spread(norms: np.ndarray) -> tuple[float, float]:
    """Median of ``norms (n,)`` and their median absolute deviation relative to it."""
    median = float(np.median(norms))
    return median, float(np.median(np.abs(norms - median))) / max(median, 1e-12)


def _gate_hard_iron(
    fit: HardIronFit,
    mag: np.ndarray,
    field_ut: float | None,
    max_spread: float = 0.05,
    min_offset_ut: float = 3.0,
    spread_tolerance: float = 0.002,
) -> HardIronFit:
    """``fit`` with ``accepted`` set.  The offset must be larger than ``min_offset_ut`` (on BROAD's
    calibrated magnetometers the lagged pairs fit 0.2-2.3 uT of noise and gyro error, which only
    turns the heading), must not make the magnitude of ``mag (n, 3)`` uT less constant (its spread
    at most ``spread_tolerance`` above the raw one; a magnet that comes and goes passes for a large
    offset in the lagged pairs, but no single offset makes it a sphere), must leave it consistent
    (spread at most ``max_spread``) and of the Earth's magnitude (within 20 % of ``field_ut`` when
    known, else in :data:`EARTH_FIELD_RANGE_UT`).  The raw spread alone cannot tell: an IMU that
    turns little in the fit's window shows a 17 uT offset as 0.7 % of spread."""
    _, before = _relative_spread(np.linalg.norm(mag, axis=1))
    magnitude, after = _relative_spread(np.linalg.norm(mag - fit.offset, axis=1))
    low, high = EARTH_FIELD_RANGE_UT if field_ut is None else (0.8 * field_ut, 1.2 * field_ut)
    size = float(np.linalg.norm(fit.offset))
    reason = ""
    if not fit.observable:
        reason = "too little rotation"
    elif size < min_offset_ut:
        reason = f"{size:.1f} uT is within what the fit finds on a calibrated magnetometer"
    elif after > before + spread_tolerance:
        reason = f"the field's magnitude is less constant with it (spread {100 * before:.1f} % -> {100 * after:.1f} %)"
    elif after > max_spread:
        reason = f"no consistent sphere (magnitude spread {100 * after:.1f} % with it)"
    elif not low <= magnitude <= high:
        reason = f"it leaves a field of {magnitude:.1f} uT, outside {low:.0f}-{high:.0f} uT"
    return replace(fit, accepted=not reason, field_ut=magnitude, spread_before=before, spread_after=after, reason=reason)


def fit_hard_iron(
    gyro, mag, timestamps, lag_s: float = 0.5, min_rotation_deg: float = 0.5, valid=None, field_ut: float | None = None
) -> HardIronFit:
    """Estimate the magnetometer's hard iron from the motion (see the module docstring).

    Args:
        gyro: ``(n, 3)`` rad/s.  mag: ``(n, 3)`` uT.  timestamps: ``(n,)`` s, increasing.
        lag_s: seconds between the samples compared (long enough to rotate, short enough that
            the gyro's offset does not matter: 0.5 deg/s for 0.5 s is 0.25 deg).
        min_rotation_deg: directions the pairs rotated about by less than this on average are
            shrunk towards zero (ridge ``n_pairs * min_rotation^2``): there the gyro's own offset
            (0.5 deg/s is 0.25 deg per lag) would pass for rotation and the fit would be noise.
        valid: ``(n,)`` bool, samples to use (default: all finite ones).
        field_ut: the local field's known magnitude, uT (None: anything the Earth's field can be).

    With less than 3 deg of rotation on average about two axes the offset is left at zero
    (``observable`` False): a still IMU's hard iron cannot be told from the Earth's field.  The
    fit is then gated (:attr:`HardIronFit.accepted`, :func:`_gate_hard_iron`): on an already
    calibrated magnetometer the lagged pairs fit 1-2 uT of noise, and a magnet that comes and goes
    passes for tens of uT, which would make the heading worse.
    """
    gyro, mag, t = np.asarray(gyro, float), np.asarray(mag, float), np.asarray(timestamps, float)
    ok = np.isfinite(gyro).all(1) & np.isfinite(mag).all(1) & np.isfinite(t)
    if valid is not None:
        ok &= np.asarray(valid, bool)
    n = len(t)
    if ok.sum() < 3:
        return HardIronFit(np.zeros(3), math.nan, 0, False)
    dt_all = np.diff(t[ok])
    lag = max(1, int(round(lag_s / float(np.median(dt_all)))) if len(dt_all) else 1)
    if n <= lag:
        return HardIronFit(np.zeros(3), math.nan, 0, False)
    dt = np.diff(t, append=t[-1])
    # The step from sample k to k + 1 turns by the reading at k + 1 (a gyro reading describes the
    # interval that ends at it, as the AHRS integrates it).
    gyro_next = np.concatenate([gyro[1:], gyro[-1:]])
    bad_step = ~ok | ~np.concatenate([ok[1:], [False]]) | ~np.isfinite(dt) | (dt <= 0)
    bad_step[-1] = True
    steps = relative_step_rotations(np.where(bad_step[:, None], 0.0, gyro_next), np.where(bad_step, 0.0, dt))
    p = prefix_products(steps)  # p[k] = R_0^T R_k (sensor at 0 <- sensor at k)
    bad_before = np.concatenate([[0], np.cumsum(bad_step)])  # bad steps among 0..k-1
    k = np.arange(0, n - lag, max(1, lag // 10))  # pairs 0.05 s apart: they overlap, more add little
    use = ok[k] & ok[k + lag] & (bad_before[k + lag] - bad_before[k] == 0)
    k = k[use]
    if len(k) < 10:  # fewer than 10 usable pairs
        return HardIronFit(np.zeros(3), math.nan, int(len(k)), False)
    rel = np.swapaxes(p[k + lag], -1, -2) @ p[k]  # R_{k+L}^T R_k: world-fixed vectors from frame k to k+L
    a = np.eye(3) - rel  # (m, 3, 3)
    y = mag[k + lag] - np.einsum("mij,mj->mi", rel, mag[k])
    excitation = np.linalg.eigvalsh(np.einsum("mji,mjk->ik", a, a)) / len(k)  # mean squared rotation per axis
    if excitation[1] < math.radians(3.0) ** 2:  # fewer than two axes turned about: unobservable
        return HardIronFit(np.zeros(3), math.nan, int(len(k)), False)
    ridge = np.eye(3) * math.radians(min_rotation_deg) ** 2
    weights = np.ones(len(k))
    for _ in range(4):  # Huber IRLS: disturbance ramps and fast moves get down-weighted
        wa = a * weights[:, None, None]
        normal = np.einsum("mji,mjk->ik", wa, a) + ridge * weights.sum()
        h = np.linalg.solve(normal, np.einsum("mji,mj->i", wa, y))
        r = np.linalg.norm(y - np.einsum("mij,j->mi", a, h), axis=1)
        scale = max(1.4826 * float(np.median(r)), 1e-6)
        weights = np.minimum(1.0, 2.0 * scale / np.maximum(r, 1e-12))
    fit = HardIronFit(h, float(np.sqrt(np.mean(r**2))), int(len(k)), True)
    return _gate_hard_iron(fit, mag[ok], field_ut)
